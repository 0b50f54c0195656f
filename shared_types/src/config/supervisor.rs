//! `[supervisor]`: the mode state machine of Fig. 2 and the hand validation.

use super::*;

/// `[supervisor]`: the mode state machine of Fig. 2 and the hand validation of Sect. IV-A.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Skeleton joint that is the operating hand (index into the OpenNI order; 8 = right hand).
    pub hand_joint: usize,
    /// Smallest joint confidence accepted.
    pub min_confidence: f64,
    /// Lower corner of the realistic hand positions projected on the flank, frame B [m].
    pub hand_workspace_min: [f64; 3],
    /// Upper corner of the realistic hand positions, frame B [m].
    pub hand_workspace_max: [f64; 3],
    /// Farthest the raw hand may be from the flank plane and still count as working on it [m].
    pub max_hand_from_flank_m: f64,
    /// Fastest plausible hand motion; faster jumps are tracker errors [m/s].
    pub max_hand_speed_m_s: f64,
    /// Time constant of the low-pass filter on the validated hand point [s] (0 = none).
    pub hand_filter_tau_s: f64,
    /// How long a new hand must stay valid before HA starts [s].
    pub hand_confirm_s: f64,
    /// SA hands over to CT when the controller's SA error falls below this, or when the
    /// target screw is occluded by the tool.
    pub sa_done_error: f64,
    /// Hole tables, of images with a place in view, after which the place the operator
    /// worked at counts as looked over (the supervisor's look-over).
    pub look_over_images: u32,
    /// Longest the arm looks for one place before giving it up [s]; 0 turns the look-over
    /// off.
    pub look_over_s: f64,
    /// Shortest stay of the hand at one place that counts as working there [s].
    pub look_over_stay_s: f64,
    /// SCHED_FIFO priority of the supervisor's loop, below the controller's: supervisor/mode
    /// is critical, and on a loaded 2-core VM a SCHED_OTHER supervisor was once starved past
    /// its 120 ms budget. It uses well under 1 % of a core, so it cannot starve anyone.
    #[serde(default = "default_supervisor_priority")]
    pub rt_priority: i32,
}

fn default_supervisor_priority() -> i32 {
    40
}

impl CheckConfig for SupervisorConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        let joints = crate::samples::SKELETON_JOINTS as f64;
        check_number(
            &join(key, "hand_joint"),
            self.hand_joint as f64,
            0.0,
            joints - 1.0,
        )?;
        check_number(&join(key, "min_confidence"), self.min_confidence, 0.0, 1.0)?;
        for i in 0..3 {
            let (lo, hi) = (self.hand_workspace_min[i], self.hand_workspace_max[i]);
            check_number(&format!("{key}.hand_workspace_min[{i}]"), lo, -5.0, 5.0)?;
            check_number(&format!("{key}.hand_workspace_max[{i}]"), hi, -5.0, 5.0)?;
            if lo >= hi {
                let problem = format!("axis {i}: min {lo} must be below max {hi}");
                return Err(ConfigError::new(join(key, "hand_workspace_min"), problem));
            }
        }
        check_number(
            &join(key, "max_hand_from_flank_m"),
            self.max_hand_from_flank_m,
            0.0,
            2.0,
        )?;
        check_number(
            &join(key, "max_hand_speed_m_s"),
            self.max_hand_speed_m_s,
            0.1,
            20.0,
        )?;
        check_number(
            &join(key, "hand_filter_tau_s"),
            self.hand_filter_tau_s,
            0.0,
            5.0,
        )?;
        check_number(&join(key, "hand_confirm_s"), self.hand_confirm_s, 0.0, 5.0)?;
        check_number(&join(key, "sa_done_error"), self.sa_done_error, 1e-6, 1.0)?;
        check_number(
            &join(key, "look_over_images"),
            self.look_over_images.into(),
            1.0,
            1000.0,
        )?;
        check_number(&join(key, "look_over_s"), self.look_over_s, 0.0, 600.0)?;
        check_number(
            &join(key, "look_over_stay_s"),
            self.look_over_stay_s,
            0.0,
            60.0,
        )?;
        check_number(
            &join(key, "rt_priority"),
            self.rt_priority.into(),
            1.0,
            98.0,
        )
    }
}
