//! The Kinect sim source: a 30 Hz skeleton in frame K built from world/truth's hand, with
//! the imperfections the paper reports for OpenNI (section IV-A): gaussian joint noise,
//! latency, dropouts, and now and then a wrong track.
//!
//! Pure: truth samples and the time come in; a seeded ChaCha RNG (the scenario seed) makes
//! every run repeatable. Nothing is allocated per frame.

use crate::body::body_around_hand;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use shared_types::config::{check_number, ConfigError, PoseConfig};
use shared_types::robot::Pose;
use shared_types::samples::{KinectSkeleton, SkeletonJoint as J, SKELETON_JOINTS};
use shared_types::scenario::{GlitchPattern, KinectGlitchSection, Scenario};

/// Truth samples kept for the latency: 128 at world/truth's 100 Hz cover 1.28 s, more than
/// the longest latency a scenario may ask for (1 s).
pub const HISTORY: usize = 128;
/// Shortest and longest wrong track [s].
pub const WRONG_TRACK_S: (f64, f64) = (0.5, 2.0);
/// Confidence OpenNI reports for a well-tracked joint, and for one it is unsure of.
pub const CONFIDENCE: (f32, f32) = (1.0, 0.5);
/// Where a bystander stands relative to the operator, along base X [m] (a wrong person).
const BYSTANDER_OFFSET_M: f64 = 0.8;

/// The imperfections of the sim Kinect (scenario `[noise]`) and the true `B_T_K`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinectSimSetup {
    /// Seed of every draw.
    pub seed: u64,
    /// Joint noise per axis [m].
    pub sigma_m: f64,
    /// Latency from the true pose to the published sample [ns].
    pub latency_ns: u64,
    /// Probability that a frame is dropped.
    pub dropout: f64,
    /// Probability per frame that a wrong track starts.
    pub wrong_track: f64,
    /// True `B_T_K`.
    pub kinect_in_base: PoseConfig,
    /// Bad input on purpose (scenario `[kinect_glitch]`), if any.
    pub glitch: Option<KinectGlitchSection>,
}

impl KinectSimSetup {
    /// The setup of a scenario.
    pub fn from_scenario(s: &Scenario) -> KinectSimSetup {
        KinectSimSetup {
            seed: s.scenario.seed,
            sigma_m: s.noise.kinect_sigma_m,
            latency_ns: (s.noise.kinect_latency_ms * 1e6).round() as u64,
            dropout: s.noise.kinect_dropout,
            wrong_track: s.noise.kinect_wrong_track,
            kinect_in_base: s.truth.kinect_in_base,
            glitch: s.kinect_glitch,
        }
    }

    fn check(&self) -> Result<(), ConfigError> {
        use shared_types::config::CheckConfig;
        check_number("noise.kinect_sigma_m", self.sigma_m, 0.0, 0.2)?;
        check_number(
            "noise.kinect_latency_ms",
            self.latency_ns as f64 / 1e6,
            0.0,
            1000.0,
        )?;
        check_number("noise.kinect_dropout", self.dropout, 0.0, 1.0)?;
        check_number("noise.kinect_wrong_track", self.wrong_track, 0.0, 1.0)?;
        if let Some(g) = self.glitch {
            g.check("kinect_glitch")?;
        }
        self.kinect_in_base.check("truth.kinect_in_base")
    }
}

/// One true hand sample, from world/truth.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HandTruth {
    /// When it was true [ns] (world/truth's source time).
    pub time_ns: u64,
    /// The hand point, frame B [m].
    pub hand: [f64; 3],
    /// Whether the hand is where the Kinect can see it.
    pub present: bool,
}

/// What a frame came to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimFrame {
    /// A skeleton to publish (tracked or not).
    Publish,
    /// A dropout: nothing is published this frame.
    Dropped,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum WrongTrack {
    /// The tracker took another body part of the operator for the right hand.
    BodyPart { until_ns: u64, joint: J },
    /// The tracker follows another person.
    Bystander { until_ns: u64 },
}

/// Counters of the sim's imperfections.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimCounters {
    /// Frames dropped entirely.
    pub dropped: u64,
    /// Frames published with tracked = 0 (dropout, no hand or no truth old enough).
    pub untracked: u64,
    /// Wrong tracks started.
    pub wrong_tracks: u64,
}

/// The sim Kinect (see the module docs).
#[derive(Debug, Clone)]
pub struct SkeletonSim {
    setup: KinectSimSetup,
    k_t_b: Pose,
    noise: Normal<f64>,
    rng: ChaCha8Rng,
    history: [HandTruth; HISTORY],
    newest: usize,
    len: usize,
    wrong: Option<WrongTrack>,
    user_id: u32,
    counters: SimCounters,
    /// The first frame's time, from which `[kinect_glitch] from_s` counts [ns].
    first_ns: Option<u64>,
    /// Frames published under the glitch so far.
    glitched: u64,
}

impl SkeletonSim {
    /// A sim Kinect; fails on a setup value out of range.
    pub fn new(setup: KinectSimSetup) -> Result<SkeletonSim, ConfigError> {
        setup.check()?;
        let noise = Normal::new(0.0, setup.sigma_m)
            .map_err(|e| ConfigError::new("noise.kinect_sigma_m", e.to_string()))?;
        Ok(SkeletonSim {
            k_t_b: setup.kinect_in_base.to_pose().inverse(),
            noise,
            rng: ChaCha8Rng::seed_from_u64(setup.seed ^ 0x4B1E_C700_0000_0004),
            history: [HandTruth::default(); HISTORY],
            newest: 0,
            len: 0,
            wrong: None,
            user_id: 1,
            counters: SimCounters::default(),
            first_ns: None,
            glitched: 0,
            setup,
        })
    }

    /// The imperfections so far.
    pub fn counters(&self) -> SimCounters {
        self.counters
    }

    /// Records a truth sample; samples must come in time order (older ones are ignored).
    pub fn push_truth(&mut self, truth: HandTruth) {
        if self.len > 0 && truth.time_ns <= self.history[self.newest].time_ns {
            return;
        }
        self.newest = (self.newest + 1) % HISTORY;
        self.history[self.newest] = truth;
        self.len = (self.len + 1).min(HISTORY);
    }

    /// The newest truth at least the latency old at `now_ns`.
    pub fn delayed_truth(&self, now_ns: u64) -> Option<HandTruth> {
        let cutoff = now_ns.checked_sub(self.setup.latency_ns)?;
        (0..self.len)
            .map(|back| self.history[(self.newest + HISTORY - back) % HISTORY])
            .find(|t| t.time_ns <= cutoff)
    }

    /// The frame at `now_ns` into `out` (every field but the header); says whether to
    /// publish it. `out.header` is the publisher's to stamp; the capture instant to stamp
    /// is `now_ns - latency` ([`SkeletonSim::capture_time`]).
    pub fn step(&mut self, now_ns: u64, out: &mut KinectSkeleton) -> SimFrame {
        self.first_ns.get_or_insert(now_ns);
        let dropout = self.rng.random_bool(self.setup.dropout);
        if dropout && self.rng.random_bool(0.5) {
            self.counters.dropped += 1;
            return SimFrame::Dropped;
        }
        self.update_wrong_track(now_ns);
        out.reserved = 0;
        out.user_id = self.user_id;
        let truth = self.delayed_truth(now_ns).filter(|t| t.present && !dropout);
        let Some(truth) = truth else {
            self.counters.untracked += 1;
            untracked(out);
            return SimFrame::Publish;
        };
        let mut body = body_around_hand(&Point3::from(truth.hand));
        let mut confidence = [CONFIDENCE.0; SKELETON_JOINTS];
        match self.wrong {
            Some(WrongTrack::BodyPart { joint, .. }) => {
                body[J::RightHand as usize] = body[joint as usize];
                confidence[J::RightHand as usize] = CONFIDENCE.1;
            }
            Some(WrongTrack::Bystander { .. }) => {
                let shift = Vector3::x() * BYSTANDER_OFFSET_M;
                let elsewhere = Point3::new(truth.hand[0], truth.hand[1] - 0.3, 1.0) + shift;
                body = body_around_hand(&elsewhere);
                confidence = [CONFIDENCE.1; SKELETON_JOINTS];
            }
            None => {}
        }
        for (slot, p) in out.joints.iter_mut().zip(&body) {
            let k = self.k_t_b * p;
            *slot = [0, 1, 2].map(|i| k[i] + self.noise.sample(&mut self.rng));
        }
        out.confidence = confidence;
        out.tracked = 1;
        self.glitch(now_ns, out);
        SimFrame::Publish
    }

    /// `[kinect_glitch]`: every second tracked frame from `from_s` on, after every draw, so the
    /// noise is that of the same run without the glitch.
    fn glitch(&mut self, now_ns: u64, out: &mut KinectSkeleton) {
        let Some(g) = self.setup.glitch else { return };
        let since_first = now_ns.saturating_sub(self.first_ns.unwrap_or(now_ns));
        if (since_first as f64 / 1e9) < g.from_s {
            return;
        }
        self.glitched += 1;
        if self.glitched % 2 == 1 {
            return;
        }
        match g.pattern {
            GlitchPattern::Flicker => untracked(out),
            GlitchPattern::Teleport => {
                let jump = self.k_t_b.rotation * (Vector3::x() * g.teleport_m);
                let hand = &mut out.joints[J::RightHand as usize];
                *hand = [0, 1, 2].map(|i| hand[i] + jump[i]);
            }
        }
    }

    /// The capture instant of the frame stepped at `now_ns`: the latency earlier.
    pub fn capture_time(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.setup.latency_ns)
    }

    fn update_wrong_track(&mut self, now_ns: u64) {
        let until = |w: &WrongTrack| match *w {
            WrongTrack::BodyPart { until_ns, .. } | WrongTrack::Bystander { until_ns } => until_ns,
        };
        if self.wrong.is_some_and(|w| now_ns >= until(&w)) {
            // The tracker re-acquires the operator under a new id.
            self.wrong = None;
            self.user_id += 1;
        }
        if self.wrong.is_none() && self.rng.random_bool(self.setup.wrong_track) {
            let span = self.rng.random_range(WRONG_TRACK_S.0..WRONG_TRACK_S.1);
            let until_ns = now_ns + (span * 1e9) as u64;
            self.wrong = Some(match self.rng.random_bool(0.5) {
                true => {
                    let parts = [J::LeftHand, J::Head, J::RightElbow, J::Torso];
                    WrongTrack::BodyPart {
                        until_ns,
                        joint: parts[self.rng.random_range(0..parts.len())],
                    }
                }
                false => WrongTrack::Bystander { until_ns },
            });
            self.user_id += 1;
            self.counters.wrong_tracks += 1;
        }
    }
}

/// A frame with no user tracked: no joints, no confidence.
fn untracked(out: &mut KinectSkeleton) {
    out.tracked = 0;
    out.joints = [[0.0; 3]; SKELETON_JOINTS];
    out.confidence = [0.0; SKELETON_JOINTS];
}

#[cfg(test)]
mod tests;
