//! Ports between two nodes of one process, each test under its own root path and prefix.

use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::{Freshness, PublishError, Rejection, Wake};
use shared_types::samples::{RobotState, SkeletonJoint};
use shared_types::streams;
use shared_types::validate::SampleError;
use std::time::Duration;

/// A test's root directory; on drop (after the test's nodes, declared later) it removes the
/// test's shared-memory files too, so no run leaves iceoryx2 state in /dev/shm.
struct Isolated {
    _dir: tempfile::TempDir,
    settings: IpcSettings,
}

impl Drop for Isolated {
    fn drop(&mut self) {
        let _ = cell_runtime::node::remove_shared_memory(&self.settings);
    }
}

fn isolated(test: &str) -> (Isolated, IpcSettings) {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("t{}_{}", std::process::id(), test);
    let settings = IpcSettings::new(dir.path().to_str().unwrap(), &prefix).unwrap();
    let guard = Isolated {
        _dir: dir,
        settings: settings.clone(),
    };
    (guard, settings)
}

fn fill_state(q0: f64) -> impl FnOnce(&mut RobotState) {
    move |s: &mut RobotState| {
        s.q = [q0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        s.q_dot = [0.0; 7];
        s.status = 0;
    }
}

#[test]
fn latest_returns_the_newest_sample_with_its_age_and_goes_stale() {
    let (_dir, settings) = isolated("latest");
    let a = CellNode::create("pub", &settings).unwrap();
    let b = CellNode::create("sub", &settings).unwrap();
    let mut publisher = a.publisher(&streams::ROBOT_STATE).unwrap();
    let mut latest = b.latest(&streams::ROBOT_STATE, Some(20_000_000)).unwrap();
    assert_eq!(latest.poll(monotonic_ns()), Freshness::NoData);
    for i in 0..5 {
        publisher
            .publish(monotonic_ns(), fill_state(i as f64 * 0.1))
            .unwrap();
    }
    assert!(latest.poll(monotonic_ns()).is_fresh());
    assert_eq!(latest.sample().unwrap().q[0], 0.4);
    assert_eq!(latest.sample().unwrap().header.sequence, 4);
    std::thread::sleep(Duration::from_millis(30));
    assert!(
        matches!(latest.poll(monotonic_ns()), Freshness::Stale { age_ns } if age_ns > 20_000_000)
    );
}

#[test]
fn invalid_samples_are_counted_and_never_replace_a_good_one() {
    let (_dir, settings) = isolated("invalid");
    let a = CellNode::create("pub", &settings).unwrap();
    let b = CellNode::create("sub", &settings).unwrap();
    let mut publisher = a.publisher(&streams::ROBOT_STATE).unwrap();
    let mut latest = b.latest(&streams::ROBOT_STATE, None).unwrap();
    publisher.publish(monotonic_ns(), fill_state(0.2)).unwrap();
    // The checked path refuses to send a NaN at all ...
    let refused = publisher.publish(monotonic_ns(), fill_state(f64::NAN));
    assert!(matches!(
        refused,
        Err(PublishError::Invalid(SampleError::NotFinite {
            field: "q",
            index: 0
        }))
    ));
    // ... and a reader drops one that was sent anyway.
    publisher
        .publish_unvalidated(monotonic_ns(), fill_state(f64::NAN))
        .unwrap();
    latest.poll(monotonic_ns());
    assert_eq!(latest.sample().unwrap().q[0], 0.2);
    assert_eq!(latest.counters().invalid, 1);
    assert!(matches!(
        latest.last_rejection(),
        Some(Rejection::Invalid(_))
    ));
}

#[test]
fn every_sample_arrives_in_order_and_the_waiter_wakes() {
    let (_dir, settings) = isolated("every");
    let a = CellNode::create("pub", &settings).unwrap();
    let b = CellNode::create("sub", &settings).unwrap();
    let mut publisher = a.publisher(&streams::KINECT_SKELETON).unwrap();
    let mut every = b.every(&streams::KINECT_SKELETON).unwrap();
    let wait = b.data_wait(&streams::KINECT_SKELETON).unwrap();
    assert_eq!(wait.wait(Duration::from_millis(5)), Wake::Deadline);
    for i in 0..6 {
        publisher
            .publish(monotonic_ns(), |k| {
                *k = bytemuck::Zeroable::zeroed();
                k.tracked = 1;
                k.joints[SkeletonJoint::RightHand as usize] = [i as f64, 0.0, 1.0];
            })
            .unwrap();
    }
    assert_eq!(wait.wait(Duration::from_secs(5)), Wake::Data);
    let mut seen = Vec::new();
    every.drain(monotonic_ns(), |k| {
        seen.push(k.joints[SkeletonJoint::RightHand as usize][0])
    });
    assert_eq!(seen, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(every.counters().skipped, 0);
}

#[test]
fn one_kilohertz_streams_refuse_a_waiter() {
    let (_dir, settings) = isolated("nowait");
    let b = CellNode::create("sub", &settings).unwrap();
    assert!(b.data_wait(&streams::ROBOT_STATE).is_err());
}

#[test]
fn cells_with_different_prefixes_do_not_see_each_other() {
    let (_d1, one) = isolated("cell_one");
    let (_d2, two) = isolated("cell_two");
    let a = CellNode::create("pub", &one).unwrap();
    let b = CellNode::create("sub", &two).unwrap();
    let mut publisher = a.publisher(&streams::ROBOT_STATE).unwrap();
    let mut latest = b.latest(&streams::ROBOT_STATE, None).unwrap();
    publisher.publish(monotonic_ns(), fill_state(0.1)).unwrap();
    assert_eq!(latest.poll(monotonic_ns()), Freshness::NoData);
}
