//! Every tunable of the controller in one plain struct (the TOML config maps onto it).

use crate::damped::DampingParams;
use crate::hand_approach::{flank_facing_rotation, HandApproachParams};
use crate::law::Gains;
use crate::screw_approach::ScrewApproachParams;
use crate::target::TargetBounds;
use crate::tightening::TighteningParams;
use nalgebra::Rotation3;
use shared_types::robot::Lwr4;

/// Controller parameters. `Default` is a consistent simulated cell, not a calibrated one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerParams {
    /// Robot model: limits, `E_T_tool`, `E_T_C`.
    pub robot: Lwr4,
    /// Control period `dt` [s] (FRI runs at 1 ms).
    pub period: f64,
    /// `lambda_1`, `lambda_2` of eq. 6.
    pub gains: Gains,
    /// Variable damping of the inverse.
    pub damping: DampingParams,
    /// Fraction of the joint velocity limits the law may command, in (0, 1].
    pub velocity_fraction: f64,
    /// Desired flange rotation `B_R_E*` of eq. 3, shared by HA and SA.
    pub b_r_e_star: Rotation3<f64>,
    /// Hand approaching (eqs. 9-15).
    pub hand: HandApproachParams,
    /// Screw approaching (eqs. 16-23).
    pub screw: ScrewApproachParams,
    /// Collaborative tightening (eqs. 24-27).
    pub tightening: TighteningParams,
    /// Task-error norm under which HA and SA report convergence.
    pub converged: f64,
    /// SA error norm at which the supervisor hands over to CT (`supervisor.sa_done_error`):
    /// the controller starts CT only after its own SA got there.
    pub sa_done: f64,
    /// The robot/state staleness budget [s]: how old a measurement may be, and so how far
    /// behind the commands a robot that follows them may appear.
    pub state_budget: f64,
    /// What an SA target must be (flank plane, reach).
    pub target: TargetBounds,
    /// The cell was started for replay: samples flagged replayed are taken as input.
    pub accept_replayed_input: bool,
}

impl Default for ControllerParams {
    fn default() -> Self {
        Self {
            robot: Lwr4::default(),
            period: 1e-3,
            gains: Gains::default(),
            damping: DampingParams::default(),
            velocity_fraction: 0.5,
            b_r_e_star: flank_facing_rotation(),
            hand: HandApproachParams::default(),
            screw: ScrewApproachParams::default(),
            tightening: TighteningParams::default(),
            converged: 1e-3,
            sa_done: 2e-3,
            state_budget: 0.04,
            target: TargetBounds::new(-0.6, 0.008, 0.16, &flank_facing_rotation()),
            accept_replayed_input: false,
        }
    }
}

impl ControllerParams {
    /// The parameters of the cell described by `config` (`deploy/config/cell.toml`): its
    /// calibration (E_T_tool, E_T_C), gains, hand workspace and tightening pose.
    pub fn from_config(config: &shared_types::config::CellConfig) -> Self {
        use nalgebra::Vector3;
        let c = &config.controller;
        let defaults = ControllerParams::default();
        let robot = Lwr4::from_config(config);
        let s = &config.supervisor;
        let t = &config.tightening;
        let b_r_e_star = facing_the_flank(config.flank.distance_m);
        ControllerParams {
            robot,
            period: 1.0 / c.rate_hz,
            gains: Gains {
                task: c.task_gain,
                joint_limits: c.joint_limit_gain,
            },
            damping: DampingParams {
                lambda_max: c.damping_max,
                epsilon: c.damping_epsilon,
                ..defaults.damping
            },
            velocity_fraction: c.velocity_fraction,
            b_r_e_star,
            hand: HandApproachParams {
                c_x_h_star: Vector3::from(c.hand_in_camera),
                workspace: crate::hand_approach::HandWorkspace {
                    min: Vector3::from(s.hand_workspace_min),
                    max: Vector3::from(s.hand_workspace_max),
                },
            },
            screw: ScrewApproachParams {
                e_z_s_star: c.screw_standoff_m,
                min_depth: c.screw_min_depth_m,
            },
            tightening: TighteningParams {
                approach: Vector3::from(t.approach),
                retreat: t.retreat_m,
                dwell_ticks: (t.dwell_s * c.rate_hz).round() as u32,
                reached: t.reached_error,
            },
            converged: c.converged_error,
            sa_done: s.sa_done_error,
            state_budget: config
                .staleness_budget_ns(shared_types::streams::ROBOT_STATE.spec)
                .map_or(defaults.state_budget, |ns| ns as f64 / 1e9),
            target: TargetBounds::new(
                config.flank.distance_m,
                config.vision.hole_diameter_m,
                c.screw_standoff_m,
                &b_r_e_star,
            ),
            accept_replayed_input: c.accept_replayed_input,
        }
    }
}

/// `B_R_E*` for a flank at signed position `distance_m` along base Y: the tool axis z_E points
/// at the flank (the default rotation faces -Y; a flank on +Y turns it half a turn about z_B).
pub fn facing_the_flank(distance_m: f64) -> Rotation3<f64> {
    let towards_minus_y = flank_facing_rotation();
    if distance_m < 0.0 {
        towards_minus_y
    } else {
        Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), core::f64::consts::PI)
            * towards_minus_y
    }
}
