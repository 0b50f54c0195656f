//! Streams across hosts: cell-bridge carries a stream between two hosts over Zenoh. Here the
//! hosts are two iceoryx2 roots and prefixes on one machine, the bridges peers on 127.0.0.1,
//! and the test's own Zenoh session plays a peer that sends garbage and foreign layouts.

use cell_integration::hosts::{shipped_processes_but, write_config, write_config_for, BridgePair};
use cell_integration::{bin, event, Isolation, Proc};
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::config::{BridgeDirection, BridgeRoute};
use shared_types::samples::{KinectSkeleton, SKELETON_JOINTS};
use shared_types::streams::KINECT_SKELETON;
use std::path::Path;
use std::time::{Duration, Instant};
use zenoh::Wait;

fn skeleton(i: usize) -> KinectSkeleton {
    let mut s: KinectSkeleton = bytemuck::Zeroable::zeroed();
    s.tracked = 1;
    s.user_id = 1;
    for (j, p) in s.joints.iter_mut().enumerate() {
        *p = [0.1 * j as f64, 0.2 + i as f64 * 1e-3, 1.5];
    }
    s.confidence = [0.9; SKELETON_JOINTS];
    s
}

/// Host A (the Kinect PC) exports kinect/skeleton; host B imports it.
/// The bridges come first: fields drop in order, and an isolation's clean-up comes after its
/// children are reaped.
struct TwoHosts {
    bridge_a: Proc,
    bridge_b: Proc,
    a: Isolation,
    b: Isolation,
    a_port: u16,
    b_port: u16,
}

fn start_bridge(iso: &Isolation, config: &Path) -> Proc {
    let mut p = Proc::start(&bin("cell-bridge"), &iso.cell_args(config));
    p.wait_for(Duration::from_secs(20), "bridge ready", |l| {
        event(l, "ready")
    });
    p
}

fn two_hosts(test: &str) -> TwoHosts {
    let (a, b) = (
        Isolation::new(&format!("{test}_a")),
        Isolation::new(&format!("{test}_b")),
    );
    let pair = BridgePair::new(vec![BridgeRoute::new(
        "kinect/skeleton",
        BridgeDirection::Export,
    )])
    .unwrap();
    let a_config = write_config(a.dir.path(), "host_a", &["kinect"], &pair.a);
    let b_config = write_config_for(
        b.dir.path(),
        "host_b",
        &shipped_processes_but(&["kinect"]),
        &pair.b,
    );
    let (a_port, b_port) = (pair.a_port, pair.b_port);
    let bridge_a = start_bridge(&a, &a_config);
    let bridge_b = start_bridge(&b, &b_config);
    TwoHosts {
        a,
        b,
        a_port,
        b_port,
        bridge_a,
        bridge_b,
    }
}

fn summary(p: &mut Proc) -> serde_json::Value {
    p.signal(libc::SIGTERM);
    let status = p.wait_exit(Duration::from_secs(10));
    assert!(
        status.success(),
        "bridge exited with {status}: {:?}",
        p.seen
    );
    p.rest();
    p.seen
        .iter()
        .find_map(|l| event(l, "summary"))
        .expect("a summary line")
}

#[test]
fn a_skeleton_crosses_with_its_sequence_and_source_time_and_a_dead_bridge_goes_stale_in_real_time()
{
    let mut h = two_hosts("br_cross");
    let node_a =
        CellNode::create("kinect", &IpcSettings::new(&h.a.root, &h.a.prefix).unwrap()).unwrap();
    let node_b =
        CellNode::create("reader", &IpcSettings::new(&h.b.root, &h.b.prefix).unwrap()).unwrap();
    let mut out = node_a.publisher(&KINECT_SKELETON).unwrap();
    let mut every = node_b.every(&KINECT_SKELETON).unwrap();
    let mut sent = Vec::new();
    let mut got: Vec<KinectSkeleton> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    // Until 60 samples came through (the first ones wait for the clock offset).
    let mut i = 0;
    while got.len() < 60 {
        assert!(
            Instant::now() < deadline,
            "{} of {} samples crossed",
            got.len(),
            sent.len()
        );
        let now = cell_runtime::clock::monotonic_ns();
        let s = skeleton(i);
        out.publish(now - 5_000_000, |k| *k = s).unwrap();
        sent.push((now - 5_000_000, now));
        i += 1;
        std::thread::sleep(Duration::from_millis(10));
        every.drain(cell_runtime::clock::monotonic_ns(), |k| got.push(*k));
    }
    for k in &got {
        let seq = k.header.sequence as usize;
        let (source, published) = sent[seq];
        // Same host: the offset is about 0, known to within the configured 2 ms.
        let moved = k.header.source_time_ns as i64 - source as i64;
        assert!(
            moved.abs() < 2_000_000,
            "seq {seq}: source time moved by {moved} ns"
        );
        assert!(
            k.header.publish_time_ns >= published,
            "seq {seq}: publish time not the import's"
        );
        let want = skeleton(seq);
        assert_eq!(
            k.joints, want.joints,
            "seq {seq}: payload changed on the way"
        );
    }
    let seqs: Vec<u64> = got.iter().map(|k| k.header.sequence).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    println!(
        "{} of {} crossed; first imported seq {}",
        got.len(),
        sent.len(),
        seqs[0]
    );

    // The Kinect process on A starts again and numbers from 0: B's readers still take its
    // samples (B's bridge opens a new publisher, which they see as a restart).
    drop(out);
    let mut out = node_a.publisher(&KINECT_SKELETON).unwrap();
    let (mut after, deadline) = (0, Instant::now() + Duration::from_secs(10));
    while after < 10 {
        assert!(
            Instant::now() < deadline,
            "{after} samples crossed after the publisher restarted"
        );
        out.publish(cell_runtime::clock::monotonic_ns(), |k| *k = skeleton(2))
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
        every.drain(cell_runtime::clock::monotonic_ns(), |_| after += 1);
    }

    // A's bridge dies: B's stream goes stale within the skeleton budget, like a dead publisher.
    let mut latest = node_b
        .latest(&KINECT_SKELETON, KINECT_SKELETON.spec.staleness_budget_ns())
        .unwrap();
    let budget = Duration::from_nanos(KINECT_SKELETON.spec.staleness_budget_ns().unwrap());
    for _ in 0..5 {
        out.publish(cell_runtime::clock::monotonic_ns(), |k| *k = skeleton(0))
            .unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        latest.poll(cell_runtime::clock::monotonic_ns()).is_fresh(),
        "fresh before the kill"
    );
    h.bridge_a.signal(libc::SIGKILL);
    let killed = Instant::now();
    while latest.poll(cell_runtime::clock::monotonic_ns()).is_fresh() {
        out.publish(cell_runtime::clock::monotonic_ns(), |k| *k = skeleton(0))
            .unwrap();
        assert!(
            killed.elapsed() < 3 * budget,
            "still fresh {:?} after the kill",
            killed.elapsed()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let stale_after = killed.elapsed();
    println!("stale {stale_after:?} after A's bridge was killed (budget {budget:?})");
    assert!(
        stale_after <= budget + Duration::from_millis(50),
        "{stale_after:?}"
    );
    let b = summary(&mut h.bridge_b);
    let imported = &b["imported"]["robotcell/sim-cell/kinect/skeleton"];
    assert!(imported["imported"].as_u64().unwrap() >= 70, "{b}");
    assert_eq!(imported["peer_restarts"].as_u64(), Some(1), "{b}");
}

#[test]
fn bench_bridge_reports_both_paths_for_a_skeleton_and_a_frame_in_real_time() {
    let config = cell_integration::shipped_config();
    let out = std::process::Command::new(bin("cell"))
        .args([
            "bench",
            "bridge",
            "--json",
            "--samples",
            "20",
            "--config",
            &config.display().to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    println!("{report}");
    let streams = report["streams"].as_array().unwrap();
    let names: Vec<_> = streams
        .iter()
        .map(|s| s["stream"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["kinect/skeleton", "camera/image"]);
    for (s, spec) in streams.iter().zip([
        KINECT_SKELETON.spec,
        shared_types::streams::CAMERA_IMAGE.spec,
    ]) {
        assert_eq!(
            s["sample_bytes"].as_u64(),
            Some(spec.payload_bytes as u64),
            "{s}"
        );
        assert_eq!(s["lost"].as_u64(), Some(0), "{s}");
        assert_eq!(s["corrupt"].as_u64(), Some(0), "{s}");
        for k in [
            "local_p50_us",
            "local_p99_us",
            "bridge_p50_us",
            "bridge_p99_us",
        ] {
            let v = s[k].as_f64().unwrap();
            assert!(v.is_finite() && v > 0.0, "{k} = {v}: {s}");
        }
        assert!(
            s["local_p50_us"].as_f64() <= s["local_p99_us"].as_f64(),
            "{s}"
        );
    }
}

#[test]
fn garbage_and_other_layouts_are_refused_counted_and_survived_in_real_time() {
    let mut h = two_hosts("br_garbage");
    let key = "robotcell/sim-cell/kinect/skeleton";
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    let peers = format!(
        "[\"tcp/127.0.0.1:{}\", \"tcp/127.0.0.1:{}\"]",
        h.a_port, h.b_port
    );
    c.insert_json5("connect/endpoints", &peers).unwrap();
    let session = zenoh::open(c).wait().unwrap();
    let rogue = session.declare_publisher(key).wait().unwrap();
    let node_b =
        CellNode::create("reader", &IpcSettings::new(&h.b.root, &h.b.prefix).unwrap()).unwrap();
    let mut every = node_b.every(&KINECT_SKELETON).unwrap();
    // Let the peers find each other.
    std::thread::sleep(Duration::from_millis(1500));
    let size = KINECT_SKELETON.spec.payload_bytes;
    // This build's attachment, and the same with the layout version one lower.
    let this_layout = cell_bridge::wire::attachment(KINECT_SKELETON.spec);
    let (stem, version) = this_layout
        .rsplit_once(".v")
        .map(|(s, v)| (s, v.split(' ').next().unwrap()))
        .unwrap();
    let older: u32 = version.parse::<u32>().unwrap().saturating_sub(1);
    let old_layout = format!("{stem}.v{older} {size}");
    assert_ne!(old_layout, this_layout);
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut garbage = |n: usize| -> Vec<u8> {
        (0..n)
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                rng as u8
            })
            .collect()
    };
    let mut sent_bad = 0u64;
    for round in 0..40 {
        let bytes = garbage(if round % 2 == 0 { size } else { round * 37 });
        rogue.put(bytes.clone()).wait().unwrap(); // no attachment
        rogue
            .put(bytes.clone())
            .attachment(garbage(24))
            .wait()
            .unwrap();
        rogue
            .put(bytes.clone())
            .attachment(old_layout.clone())
            .wait()
            .unwrap();
        // The right attachment on random bytes: wrong size, or a header no publisher stamps,
        // or fields the validation refuses.
        rogue
            .put(bytes)
            .attachment(this_layout.clone())
            .wait()
            .unwrap();
        sent_bad += 4;
    }
    std::thread::sleep(Duration::from_millis(500));
    let mut leaked = 0;
    every.drain(cell_runtime::clock::monotonic_ns(), |_| leaked += 1);
    assert_eq!(leaked, 0, "garbage reached shared memory");
    // The bridge is still there and still carries real samples.
    assert!(h.bridge_b.try_exit().is_none(), "the importing bridge died");
    let node_a =
        CellNode::create("kinect", &IpcSettings::new(&h.a.root, &h.a.prefix).unwrap()).unwrap();
    let mut out = node_a.publisher(&KINECT_SKELETON).unwrap();
    let mut got = 0;
    let deadline = Instant::now() + Duration::from_secs(10);
    while got < 10 {
        assert!(
            Instant::now() < deadline,
            "no real sample after the garbage"
        );
        let now = cell_runtime::clock::monotonic_ns();
        out.publish(now, |k| *k = skeleton(1)).unwrap();
        std::thread::sleep(Duration::from_millis(10));
        every.drain(cell_runtime::clock::monotonic_ns(), |_| got += 1);
    }
    let b = summary(&mut h.bridge_b);
    let route = &b["imported"][key];
    let refused: u64 = route["refused"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    let invalid = route["invalid"].as_u64().unwrap();
    let held: u64 = route["held_back"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    println!(
        "{sent_bad} bad samples: {refused} refused, {invalid} invalid, {held} held back; {route}"
    );
    // Every bad sample is accounted for: refused on the wire, held back before the clock
    // offset was known, or refused by validation.
    assert!(refused + invalid + held >= sent_bad, "{route}");
    assert!(route["refused"]["type"].as_u64().unwrap() >= 40, "{route}");
    assert!(
        route["refused"]["no_attachment"].as_u64().unwrap() >= 40,
        "{route}"
    );
    drop(rogue);
    session.close().wait().unwrap();
}
