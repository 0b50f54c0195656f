//! Scenario files, `deploy/scenarios/*.toml`: one simulated experiment (DESIGN section 5).
//!
//! A scenario holds the *true* world: the flank and its hole grid, the operator's script, the
//! sensor noise and lighting, and the true extrinsics (E_T_C, B_T_K) and intrinsics, which
//! may differ from the coarse values of `cell.toml`. Only the simulation (world_sim and the
//! `sim` sources of camera and kinect) and the tests read it; the controller never does.
//! Every run of a scenario is repeatable from its seed.

use crate::config::{check_number, CameraConfig, CheckConfig, ConfigError, PoseConfig};
use serde::{Deserialize, Serialize};

/// `[scenario]`: what this run is.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSection {
    /// Name in logs and summaries.
    pub name: String,
    /// Seed of every random draw (noise, dropouts, wrong tracks).
    pub seed: u64,
    /// Longest the run may take before it counts as failed [s].
    pub timeout_s: f64,
}

/// `[robot]`: the simulated arm.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// Joint positions at start [rad].
    pub start_q: [f64; 7],
}

/// `[flank]`: the true flank, a plane perpendicular to base Y with a grid of holes.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FlankSection {
    /// True signed position of the flank surface along base Y [m] (the robot stands at the
    /// origin, so screws protrude towards Y = 0).
    pub distance_m: f64,
    /// Hole grid rows (along base Z).
    pub rows: u32,
    /// Hole grid columns (along base X).
    pub cols: u32,
    /// Distance between neighbouring holes [m].
    pub pitch_m: f64,
    /// Centre of the grid on the flank, as base (x, z) [m].
    pub centre_xz: [f64; 2],
    /// Hole diameter [m].
    pub hole_diameter_m: f64,
    /// Screw diameter [m] (4 mm in the paper).
    pub screw_diameter_m: f64,
    /// How far an inserted screw's tip stands out of the flank towards the robot [m].
    pub screw_protrusion_m: f64,
}

/// Largest hole grid a scenario may have (the hole tables' capacity).
pub const MAX_GRID_HOLES: usize = crate::samples::MAX_HOLES;

impl FlankSection {
    /// Number of holes.
    pub fn hole_count(&self) -> usize {
        (self.rows * self.cols) as usize
    }

    /// Centre of hole `id` on the flank surface, frame B [m]. Ids run row by row from the
    /// top-left hole as the robot sees it (smallest x, largest z).
    pub fn hole_position(&self, id: usize) -> [f64; 3] {
        let (row, col) = (id as u32 / self.cols, id as u32 % self.cols);
        let x = self.centre_xz[0] + (col as f64 - (self.cols - 1) as f64 / 2.0) * self.pitch_m;
        let z = self.centre_xz[1] - (row as f64 - (self.rows - 1) as f64 / 2.0) * self.pitch_m;
        [x, self.distance_m, z]
    }

    /// Unit normal of the flank surface pointing towards the robot, frame B.
    pub fn normal_towards_robot(&self) -> [f64; 3] {
        [0.0, -self.distance_m.signum(), 0.0]
    }

    /// Tip of the screw in hole `id`: out of the flank towards the robot [m].
    pub fn screw_tip(&self, id: usize) -> [f64; 3] {
        let [x, y, z] = self.hole_position(id);
        let n = self.normal_towards_robot();
        [x, y + n[1] * self.screw_protrusion_m, z]
    }
}

impl CheckConfig for FlankSection {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(
            &format!("{key}.distance_m"),
            self.distance_m.abs(),
            0.2,
            1.5,
        )
        .map_err(|e| {
            ConfigError::new(
                format!("{key}.distance_m"),
                format!("|distance| {}", e.problem),
            )
        })?;
        let holes = self.hole_count();
        if holes == 0 || holes > MAX_GRID_HOLES {
            return Err(ConfigError::new(
                format!("{key}.rows"),
                format!("rows x cols = {holes} holes; 1 to {MAX_GRID_HOLES} allowed"),
            ));
        }
        check_number(
            &format!("{key}.hole_diameter_m"),
            self.hole_diameter_m,
            0.002,
            0.05,
        )?;
        check_number(
            &format!("{key}.screw_diameter_m"),
            self.screw_diameter_m,
            0.001,
            self.hole_diameter_m,
        )?;
        let min_pitch = 2.0 * self.hole_diameter_m;
        check_number(&format!("{key}.pitch_m"), self.pitch_m, min_pitch, 0.5)?;
        check_number(
            &format!("{key}.screw_protrusion_m"),
            self.screw_protrusion_m,
            0.002,
            0.1,
        )?;
        for (i, &v) in self.centre_xz.iter().enumerate() {
            check_number(&format!("{key}.centre_xz[{i}]"), v, -1.5, 2.0)?;
        }
        Ok(())
    }
}

/// One insertion of the operator's script.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Insertion {
    /// The hole.
    pub hole: u32,
    /// When the hand starts moving to it [s from start].
    pub at_s: f64,
}

/// `[operator]`: the hand's script. The hand moves on minimum-jerk paths: from its rest
/// position to a point `hand_standoff_m` behind each hole, pauses `dwell_s` (the screw goes in
/// at the middle of the pause), and moves back to rest.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorSection {
    /// Where the hand waits between insertions, frame B [m] (away from the flank).
    pub hand_rest: [f64; 3],
    /// How far behind the flank surface (base +Y) the hand point stays at a hole [m].
    pub hand_standoff_m: f64,
    /// Duration of each move [s].
    pub move_s: f64,
    /// Pause at the hole [s].
    pub dwell_s: f64,
    /// The insertions, in time order.
    #[serde(rename = "insert")]
    pub insertions: Vec<Insertion>,
    /// Holes that hold an untightened screw before the start (put in before the arm looked).
    #[serde(default)]
    pub in_place: Vec<u32>,
}

impl OperatorSection {
    /// When the screw of insertion `i` goes in [s].
    pub fn insertion_time(&self, i: usize) -> f64 {
        self.insertions[i].at_s + self.move_s + self.dwell_s / 2.0
    }

    /// Screws the cell has to serve: those in place at the start and those inserted.
    pub fn screw_count(&self) -> usize {
        self.in_place.len() + self.insertions.len()
    }
}

/// `[noise]`: how imperfect the sensors are.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSection {
    /// Kinect joint noise, standard deviation per axis [m] (15 mm by default).
    pub kinect_sigma_m: f64,
    /// Kinect latency from the true pose to the published sample [ms].
    pub kinect_latency_ms: f64,
    /// Probability that a skeleton frame is dropped.
    pub kinect_dropout: f64,
    /// Probability per frame that a wrong track (another body part or person) starts.
    pub kinect_wrong_track: f64,
    /// Camera sensor noise, standard deviation [grey levels].
    pub camera_sigma: f64,
}

/// `[lighting]`: the flank's illumination in the camera image.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LightingSection {
    /// Overall brightness factor (1 = nominal, 0.3 = dim).
    pub gain: f64,
    /// Brightness change across the image, as a fraction (0 = uniform).
    pub gradient: f64,
    /// Slow brightness variation over time, as a fraction.
    pub flicker: f64,
}

/// `[truth]`: the true calibration, which the cell config only approximates.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TruthSection {
    /// True E_T_C.
    pub camera_in_flange: PoseConfig,
    /// True B_T_K.
    pub kinect_in_base: PoseConfig,
    /// True intrinsics.
    pub camera: CameraConfig,
}

/// What a glitching skeleton stream does, every second frame (`[kinect_glitch] pattern`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GlitchPattern {
    /// The frame says no user is tracked: valid and invalid samples alternate.
    Flicker,
    /// The hand joint sits `teleport_m` away along base X: the hand jumps back and forth
    /// between two points.
    Teleport,
}

/// `[kinect_glitch]` (optional): bad skeleton input on purpose, on top of `[noise]`, to show
/// what the arm does with it. Draws nothing from the seed, so a run
/// with a glitch meets the same noise as the run without.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct KinectGlitchSection {
    /// What every second frame becomes.
    pub pattern: GlitchPattern,
    /// When the glitch begins, from the Kinect's first frame [s].
    #[serde(default)]
    pub from_s: f64,
    /// How far the hand jumps, along base X [m] (`teleport` only).
    #[serde(default)]
    pub teleport_m: f64,
}

impl CheckConfig for KinectGlitchSection {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_number(&format!("{key}.from_s"), self.from_s, 0.0, 3600.0)?;
        match self.pattern {
            GlitchPattern::Teleport => {
                check_number(&format!("{key}.teleport_m"), self.teleport_m, 0.001, 2.0)
            }
            GlitchPattern::Flicker if self.teleport_m != 0.0 => Err(ConfigError::new(
                format!("{key}.teleport_m"),
                "only pattern = \"teleport\" moves the hand",
            )),
            GlitchPattern::Flicker => Ok(()),
        }
    }
}

/// A whole scenario file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// `[scenario]`.
    pub scenario: ScenarioSection,
    /// `[robot]`.
    pub robot: RobotSection,
    /// `[flank]`.
    pub flank: FlankSection,
    /// `[operator]`.
    pub operator: OperatorSection,
    /// `[noise]`.
    pub noise: NoiseSection,
    /// `[lighting]`.
    pub lighting: LightingSection,
    /// `[truth]`.
    pub truth: TruthSection,
    /// `[kinect_glitch]`, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kinect_glitch: Option<KinectGlitchSection>,
}

fn check_probability(key: &str, p: f64) -> Result<(), ConfigError> {
    check_number(key, p, 0.0, 1.0)
}

impl CheckConfig for Scenario {
    fn check(&self, _key: &str) -> Result<(), ConfigError> {
        check_number("scenario.timeout_s", self.scenario.timeout_s, 1.0, 3600.0)?;
        for (i, &q) in self.robot.start_q.iter().enumerate() {
            check_number(
                &format!("robot.start_q[{i}]"),
                q,
                -core::f64::consts::PI,
                core::f64::consts::PI,
            )?;
        }
        self.flank.check("flank")?;
        self.check_operator()?;
        let n = &self.noise;
        check_number("noise.kinect_sigma_m", n.kinect_sigma_m, 0.0, 0.2)?;
        check_number("noise.kinect_latency_ms", n.kinect_latency_ms, 0.0, 1000.0)?;
        check_probability("noise.kinect_dropout", n.kinect_dropout)?;
        check_probability("noise.kinect_wrong_track", n.kinect_wrong_track)?;
        check_number("noise.camera_sigma", n.camera_sigma, 0.0, 64.0)?;
        let l = &self.lighting;
        check_number("lighting.gain", l.gain, 0.05, 4.0)?;
        check_number("lighting.gradient", l.gradient, 0.0, 0.9)?;
        check_number("lighting.flicker", l.flicker, 0.0, 0.5)?;
        self.truth
            .camera_in_flange
            .check("truth.camera_in_flange")?;
        self.truth.kinect_in_base.check("truth.kinect_in_base")?;
        self.truth.camera.check("truth.camera")?;
        self.kinect_glitch
            .map_or(Ok(()), |g| g.check("kinect_glitch"))
    }
}

impl Scenario {
    fn check_operator(&self) -> Result<(), ConfigError> {
        let o = &self.operator;
        for (i, &v) in o.hand_rest.iter().enumerate() {
            check_number(&format!("operator.hand_rest[{i}]"), v, -3.0, 3.0)?;
        }
        check_number("operator.hand_standoff_m", o.hand_standoff_m, 0.0, 0.3)?;
        check_number("operator.move_s", o.move_s, 0.1, 30.0)?;
        check_number("operator.dwell_s", o.dwell_s, 0.0, 30.0)?;
        if o.screw_count() == 0 {
            return Err(ConfigError::new(
                "operator.insert",
                "the script inserts no screw and none is in place",
            ));
        }
        for (i, &hole) in o.in_place.iter().enumerate() {
            let key = format!("operator.in_place[{i}]");
            self.check_hole(&key, hole)?;
            if o.in_place[..i].contains(&hole) {
                return Err(ConfigError::new(
                    key,
                    format!("hole {hole} is listed twice"),
                ));
            }
        }
        let mut previous_end = f64::NEG_INFINITY;
        for (i, ins) in o.insertions.iter().enumerate() {
            let key = format!("operator.insert[{i}]");
            self.check_hole(&format!("{key}.hole"), ins.hole)?;
            if o.in_place.contains(&ins.hole) {
                return Err(ConfigError::new(
                    format!("{key}.hole"),
                    format!(
                        "hole {} already holds a screw (operator.in_place)",
                        ins.hole
                    ),
                ));
            }
            if o.insertions[..i].iter().any(|p| p.hole == ins.hole) {
                return Err(ConfigError::new(
                    format!("{key}.hole"),
                    format!("hole {} is filled twice", ins.hole),
                ));
            }
            check_number(
                &format!("{key}.at_s"),
                ins.at_s,
                0.0,
                self.scenario.timeout_s,
            )?;
            if ins.at_s < previous_end {
                return Err(ConfigError::new(
                    format!("{key}.at_s"),
                    format!("starts at {} s, before the previous insertion's hand is back ({previous_end} s)", ins.at_s),
                ));
            }
            previous_end = ins.at_s + 2.0 * o.move_s + o.dwell_s;
        }
        Ok(())
    }

    fn check_hole(&self, key: &str, hole: u32) -> Result<(), ConfigError> {
        let n = self.flank.hole_count();
        if hole as usize >= n {
            return Err(ConfigError::new(
                key,
                format!("hole {hole} does not exist; the grid has {n}"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flank() -> FlankSection {
        FlankSection {
            distance_m: -0.6,
            rows: 2,
            cols: 3,
            pitch_m: 0.05,
            centre_xz: [0.0, 0.5],
            hole_diameter_m: 0.008,
            screw_diameter_m: 0.004,
            screw_protrusion_m: 0.02,
        }
    }

    #[test]
    fn holes_lie_on_the_flank_in_a_centred_grid() {
        let f = flank();
        assert_eq!(f.hole_count(), 6);
        assert_eq!(f.hole_position(0), [-0.05, -0.6, 0.525]);
        assert_eq!(f.hole_position(5), [0.05, -0.6, 0.475]);
        let tip = f.screw_tip(4);
        assert!((tip[1] + 0.58).abs() < 1e-12 && tip[0] == 0.0, "{tip:?}");
    }

    #[test]
    fn grids_are_checked() {
        let mut f = flank();
        assert!(f.check("flank").is_ok());
        f.pitch_m = 0.01;
        assert_eq!(f.check("flank").unwrap_err().key, "flank.pitch_m");
        f = flank();
        f.rows = 11;
        assert_eq!(f.check("flank").unwrap_err().key, "flank.rows");
    }

    fn three_screws() -> Scenario {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/scenarios/three_screws.toml"
        );
        toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    #[test]
    fn screws_in_place_are_checked_and_counted() {
        let mut s = three_screws();
        assert_eq!(s.operator.screw_count(), 3);
        s.operator.in_place = vec![1, 5];
        assert!(s.check("").is_ok());
        assert_eq!(s.operator.screw_count(), 5);
        s.operator.in_place = vec![1, 1];
        assert_eq!(s.check("").unwrap_err().key, "operator.in_place[1]");
        s.operator.in_place = vec![6];
        assert_eq!(s.check("").unwrap_err().key, "operator.in_place[0]");
        // Hole 4 is the first insertion's.
        s.operator.in_place = vec![4];
        assert_eq!(s.check("").unwrap_err().key, "operator.insert[0].hole");
        s.operator.in_place = vec![1];
        s.operator.insertions.clear();
        assert!(s.check("").is_ok(), "a screw in place is work enough");
        s.operator.in_place.clear();
        assert_eq!(s.check("").unwrap_err().key, "operator.insert");
    }

    #[test]
    fn a_kinect_glitch_is_optional_parsed_and_checked() {
        assert_eq!(three_screws().kinect_glitch, None);
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/scenarios/three_screws.toml"
        );
        let text = std::fs::read_to_string(path).unwrap();
        let with = |glitch: &str| -> Result<Scenario, String> {
            let s: Scenario = toml::from_str(&format!("{text}\n[kinect_glitch]\n{glitch}\n"))
                .map_err(|e| e.to_string())?;
            s.check("").map_err(|e| e.to_string())?;
            Ok(s)
        };
        let teleport = with("pattern = \"teleport\"\nfrom_s = 4.5\nteleport_m = 0.3").unwrap();
        let expected = KinectGlitchSection {
            pattern: GlitchPattern::Teleport,
            from_s: 4.5,
            teleport_m: 0.3,
        };
        assert_eq!(teleport.kinect_glitch, Some(expected));
        assert!(with("pattern = \"flicker\"").is_ok());
        let e = with("pattern = \"teleport\"").unwrap_err();
        assert!(e.contains("kinect_glitch.teleport_m"), "{e}");
        let e = with("pattern = \"flicker\"\nteleport_m = 0.2").unwrap_err();
        assert!(e.contains("only pattern = \"teleport\""), "{e}");
        let e = with("pattern = \"freeze\"").unwrap_err();
        assert!(e.contains("freeze") && e.contains("flicker"), "{e}");
        let e = with("pattern = \"flicker\"\nfrom_s = -1.0").unwrap_err();
        assert!(e.contains("kinect_glitch.from_s"), "{e}");
    }
}
