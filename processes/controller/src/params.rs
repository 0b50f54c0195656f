//! Every tunable of the controller in one plain struct (the TOML config maps onto it).

use crate::damped::DampingParams;
use crate::hand_approach::{flank_facing_rotation, HandApproachParams};
use crate::law::Gains;
use crate::screw_approach::ScrewApproachParams;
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
        }
    }
}
