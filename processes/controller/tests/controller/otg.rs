//! The jerk-limited stop, and rsruckig against the official `ruckig` crate (C++ via cxx).
//!
//! Stop bound per joint, from velocity v0 and acceleration a0 (|a0| <= a): one feasible stop
//! ramps the acceleration to 0 in |a0|/j (|v| grows by at most a0^2/(2j)), then brakes from rest
//! acceleration in (|v0| + a0^2/(2j))/a + a/j. The time-optimal, time-synchronised stop is no
//! slower than the slowest joint's feasible stop, and `update` reports Finished one tick after.

use cell_controller::otg::{JointState, Otg, OtgStatus};
use proptest::prelude::*;
use rsruckig::prelude::*;
use shared_types::robot::{JointLimits, JointVector};

const DT: f64 = 1e-3;

fn stop_bound(v0: f64, a0: f64, a: f64, j: f64) -> f64 {
    a0.abs() / j + (v0.abs() + a0 * a0 / (2.0 * j)) / a + a / j
}

/// Velocities and accelerations from which every joint can stop within its velocity limit.
fn moving_state() -> impl Strategy<Value = (JointVector, JointVector)> {
    let l = JointLimits::lwr4();
    (
        proptest::array::uniform7(-1.0..1.0f64),
        proptest::array::uniform7(-1.0..1.0f64),
        any::<bool>(),
    )
        .prop_map(move |(u, w, accelerating)| {
            let a0 =
                JointVector::from_fn(|i, _| if accelerating { w[i] * l.a_max[i] } else { 0.0 });
            let v0 = JointVector::from_fn(|i, _| {
                let headroom = l.v_max[i] - a0[i] * a0[i] / (2.0 * l.j_max[i]);
                u[i] * headroom
            });
            (v0, a0)
        })
}

proptest! {
    #[test]
    fn stop_reaches_standstill_in_bound_and_within_limits((v0, a0) in moving_state()) {
        let l = JointLimits::lwr4();
        let q0 = JointVector::from([0.1, 0.7, -0.1, -1.3, 0.1, 0.9, 0.2]);
        let mut otg = Otg::new(&l, DT, &q0);
        otg.reset(&JointState { q: q0, q_dot: v0, q_ddot: a0 });
        let bound = (0..7).map(|i| stop_bound(v0[i], a0[i], l.a_max[i], l.j_max[i])).fold(0.0, f64::max);
        let (mut previous, mut ticks) = (otg.state(), 0usize);
        while otg.stop().unwrap() == OtgStatus::Working {
            ticks += 1;
            prop_assert!(ticks as f64 * DT <= bound + DT, "{} ticks > bound {} s", ticks, bound);
            let s = otg.state();
            for i in 0..7 {
                prop_assert!(s.q_dot[i].abs() <= l.v_max[i] * (1.0 + 1e-9), "joint {} velocity {}", i, s.q_dot[i]);
                prop_assert!(s.q_ddot[i].abs() <= l.a_max[i] * (1.0 + 1e-9), "joint {} acceleration {}", i, s.q_ddot[i]);
                let jerk = (s.q_ddot[i] - previous.q_ddot[i]) / DT;
                prop_assert!(jerk.abs() <= l.j_max[i] * (1.0 + 1e-6), "joint {} jerk {}", i, jerk);
            }
            previous = s;
        }
        prop_assert!((ticks + 1) as f64 * DT <= bound + DT);
        let held = otg.state();
        prop_assert!(held.q_dot.amax() < 1e-9 && held.q_ddot.amax() < 1e-9, "{:?}", held);
        prop_assert_eq!(otg.stop().unwrap(), OtgStatus::Finished);
        prop_assert!((otg.state().q - held.q).amax() < 1e-12);
    }

    /// Same inputs to both libraries: equal durations and equal states over the first ticks.
    #[test]
    fn rsruckig_matches_official_ruckig(
        p0 in proptest::array::uniform7(-1.0..1.0f64), v0 in proptest::array::uniform7(-1.0..1.0f64),
        a0 in proptest::array::uniform7(-1.0..1.0f64), pf in proptest::array::uniform7(-1.0..1.0f64),
        vf in proptest::array::uniform7(-1.0..1.0f64), case in 0..3usize,
    ) {
        // (position, Time), (position, None), (velocity, None): the three set-ups that agree; the
        // velocity interface with Time synchronisation does not (see the regression test below).
        let (velocity, sync) = [(false, 0), (false, 1), (true, 1)][case];
        let l = JointLimits::lwr4();
        let scale = |u: [f64; 7], m: &JointVector| -> Vec<f64> { (0..7).map(|i| u[i] * m[i]).collect() };
        let limits = [l.v_max.as_slice().to_vec(), l.a_max.as_slice().to_vec(), l.j_max.as_slice().to_vec()];
        let state = [p0.to_vec(), scale(v0, &(l.v_max * 0.9)), scale(a0, &(l.a_max * 0.9)), pf.to_vec(), scale(vf, &(l.v_max * 0.9))];
        let (ours_duration, ours) = run_rsruckig(&state, &limits, velocity, sync);
        let (theirs_duration, theirs) = run_official(&state, &limits, velocity, sync);
        prop_assert!((ours_duration - theirs_duration).abs() <= 1e-9 * (1.0 + theirs_duration), "{} vs {}", ours_duration, theirs_duration);
        for (k, (a, b)) in ours.iter().zip(theirs.iter()).enumerate() {
            let diff = a.iter().zip(b.iter()).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
            prop_assert!(diff < 1e-9, "tick {}: {:?} vs {:?}", k, a, b);
        }
    }
}

const TICKS: usize = 50;

fn run_rsruckig(
    state: &[Vec<f64>; 5],
    limits: &[Vec<f64>; 3],
    velocity: bool,
    sync: usize,
) -> (f64, Vec<Vec<f64>>) {
    let mut otg = Ruckig::<7, ThrowErrorHandler>::new(None, DT);
    let mut input = InputParameter::new(None);
    let mut output = OutputParameter::new(None);
    input.synchronization = [Synchronization::Time, Synchronization::None][sync];
    if velocity {
        input.control_interface = ControlInterface::Velocity;
    }
    for i in 0..7 {
        input.current_position[i] = state[0][i];
        input.current_velocity[i] = state[1][i];
        input.current_acceleration[i] = state[2][i];
        input.target_position[i] = state[3][i];
        input.target_velocity[i] = state[4][i];
        input.max_velocity[i] = limits[0][i];
        input.max_acceleration[i] = limits[1][i];
        input.max_jerk[i] = limits[2][i];
    }
    let mut samples = Vec::new();
    for _ in 0..TICKS {
        otg.update(&input, &mut output).unwrap();
        samples.push(
            [
                output.new_position.to_vec(),
                output.new_velocity.to_vec(),
                output.new_acceleration.to_vec(),
            ]
            .concat(),
        );
        output.pass_to_input(&mut input);
    }
    (output.trajectory.get_duration(), samples)
}

fn run_official(
    state: &[Vec<f64>; 5],
    limits: &[Vec<f64>; 3],
    velocity: bool,
    sync: usize,
) -> (f64, Vec<Vec<f64>>) {
    let mut otg = ruckig::Ruckig::new_direct(7, DT);
    let mut input = ruckig::InputParameter::new(7);
    let mut output = ruckig::OutputParameter::new_direct(7);
    input.synchronization = [ruckig::Synchronization::Time, ruckig::Synchronization::None][sync];
    if velocity {
        input.control_interface = ruckig::ControlInterface::Velocity;
    }
    input.current_position = state[0].clone();
    input.current_velocity = state[1].clone();
    input.current_acceleration = state[2].clone();
    input.target_position = state[3].clone();
    input.target_velocity = state[4].clone();
    input.target_acceleration = vec![0.0; 7];
    input.max_velocity = limits[0].clone();
    input.max_acceleration = limits[1].clone();
    input.max_jerk = limits[2].clone();
    let mut samples = Vec::new();
    for _ in 0..TICKS {
        let result = otg.update(&mut input, &mut output);
        assert!(
            matches!(result, ruckig::Result::Working | ruckig::Result::Finished),
            "{result:?}"
        );
        samples.push(
            [
                output.new_position.clone(),
                output.new_velocity.clone(),
                output.new_acceleration.clone(),
            ]
            .concat(),
        );
        output.pass_to_input(&mut input);
    }
    (output.trajectory().get_duration(), samples)
}

/// rsruckig 3.0.1 bug found by the cross-check: velocity interface + Time synchronisation gives a
/// non-limiting joint a first tick whose acceleration jumps by 0.13 rad/s^2 in 1 ms (jerk 129 >
/// 50 rad/s^3); the official library keeps it at j dt = 0.05. `Otg` therefore uses
/// `Synchronization::None`. If this test fails, rsruckig was fixed: revisit that choice.
#[test]
fn rsruckig_velocity_time_sync_breaks_the_jerk_limit() {
    let l = JointLimits::lwr4();
    let mut state: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; 7]);
    state[1][2] = -0.5384509625066696 * 0.9 * l.v_max[2];
    state[2][2] = -0.32774134768816177 * 0.9 * l.a_max[2];
    state[4][2] = -0.5426411270791657 * 0.9 * l.v_max[2];
    state[4][6] = -0.7550986701588407 * 0.9 * l.v_max[6];
    let limits = [
        l.v_max.as_slice().to_vec(),
        l.a_max.as_slice().to_vec(),
        l.j_max.as_slice().to_vec(),
    ];
    let jerk = |samples: &Vec<Vec<f64>>| (samples[0][14 + 2] - state[2][2]).abs() / DT;
    let (_, ours) = run_rsruckig(&state, &limits, true, 0);
    let (_, theirs) = run_official(&state, &limits, true, 0);
    assert!(
        jerk(&theirs) <= l.j_max[2] * (1.0 + 1e-6),
        "official: {}",
        jerk(&theirs)
    );
    assert!(
        jerk(&ours) > 2.0 * l.j_max[2],
        "rsruckig now keeps the jerk limit: {}",
        jerk(&ours)
    );
}
