//! Streams across hosts, the recorder on another host. Host B runs the whole cell (on real
//! time, since the bridge cannot join simulated time) with its local tap, and its bridge
//! exports every stream it publishes but the raw camera frames. Host A runs only its bridge and
//! `cell tap`. A's recording must validate, and hold every robot/state sample of B's, or
//! count the missing ones in its metadata; what it holds must be the same bytes.
//! The arm's progress does not matter here: a fault halt of B's cell still publishes every
//! stream.

use cell_integration::hosts::{shipped_processes_but, write_config, write_config_for, BridgePair};
use cell_integration::{bin, event, start_scenario, workspace, Isolation, Proc};
use cell_recorder::read::{for_each_raw, RecordingReadError};
use shared_types::config::{BridgeDirection, BridgeRoute};
use shared_types::samples::SampleHeader;
use shared_types::streams::{self, STREAMS};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Sequence -> payload after the header, of every robot/state sample in `file`; and the
/// file's tap counts.
fn robot_states(file: &Path) -> (BTreeMap<u64, Vec<u8>>, BTreeMap<String, String>) {
    let header = std::mem::size_of::<SampleHeader>();
    let mut states = BTreeMap::new();
    let summary =
        for_each_raw::<RecordingReadError>(file, &|s| s == streams::ROBOT_STATE.spec.name, |s| {
            let seq = u64::from_le_bytes(s.data[..8].try_into().unwrap());
            states.insert(seq, s.data[header..].to_vec());
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    let counts = summary.counts().cloned().expect("the tap's counts");
    (states, counts)
}

#[test]
fn a_tap_on_another_host_records_what_the_cell_published_in_real_time() {
    let (a, b) = (Isolation::new("rrec_a"), Isolation::new("rrec_b"));
    // Every stream B's processes publish, but the raw frames. B is the pair's exporting
    // side (its `a`), A the importing one.
    let cell_processes = shipped_processes_but(&[]);
    let carried: Vec<&str> = STREAMS
        .iter()
        .filter(|s| cell_processes.iter().any(|p| p == s.publisher))
        .filter(|s| s.name != streams::CAMERA_IMAGE.spec.name)
        .map(|s| s.name)
        .collect();
    let routes = carried
        .iter()
        .map(|s| BridgeRoute::new(s, BridgeDirection::Export));
    let pair = BridgePair::new(routes.collect()).unwrap();
    let b_config = write_config_for(b.dir.path(), "cell_host", &cell_processes, &pair.a);
    let a_config = write_config(a.dir.path(), "recorder_host", &[], &pair.b);

    let mut bridge_a = Proc::start(&bin("cell-bridge"), &a.cell_args(&a_config));
    bridge_a.wait_for(Duration::from_secs(20), "A's bridge ready", |l| {
        event(l, "ready")
    });
    let remote = a.dir.path().join("remote.mcap");
    let mut tap_args = vec![
        "tap".to_string(),
        "--out".into(),
        remote.display().to_string(),
        "--streams".into(),
        carried.join(","),
        "--progress-s".into(),
        "0".into(),
    ];
    tap_args.extend(a.cell_args(&a_config));
    let mut tap_a = Proc::start(&bin("cell"), &tap_args);
    std::thread::sleep(Duration::from_millis(1000));

    // B: 15 s of the cell with its own tap (out/cell.mcap), its bridge a process of its own.
    let mut cell_b = start_scenario(
        &b,
        "three_screws",
        &b_config,
        &["--clock", "realtime", "--duration", "15"],
    );
    cell_b.wait_exit(Duration::from_secs(120));
    cell_b.rest();
    let b_log = cell_b.seen.join("\n");
    assert!(b_log.contains("started bridge"), "{b_log}");
    std::thread::sleep(Duration::from_millis(500));
    tap_a.signal(libc::SIGTERM);
    assert!(
        tap_a.wait_exit(Duration::from_secs(30)).success(),
        "{:?}",
        tap_a.seen
    );
    bridge_a.signal(libc::SIGTERM);
    assert!(bridge_a.wait_exit(Duration::from_secs(10)).success());
    bridge_a.rest();
    let bridge_summary = bridge_a.seen.iter().find_map(|l| event(l, "summary"));

    // The independent reader accepts the remote recording.
    let validator = std::process::Command::new(cell_integration::mcap_python())
        .arg(workspace().join("tools/recorder/validate_mcap.py"))
        .arg(&remote)
        .output()
        .expect("the mcap reader's python");
    assert!(
        validator.status.success(),
        "validate_mcap.py: {}{}",
        String::from_utf8_lossy(&validator.stdout),
        String::from_utf8_lossy(&validator.stderr)
    );

    let (local, _) = robot_states(&b.dir.path().join("out/cell.mcap"));
    let (far, counts) = robot_states(&remote);
    let count = |k: &str| counts[&format!("robot/state/{k}")].parse::<u64>().unwrap();
    let (first, last) = (*far.keys().next().unwrap(), *far.keys().last().unwrap());
    let span = last - first + 1;
    let local_in_span = local.range(first..=last).count() as u64;
    println!(
        "robot/state: host A recorded {} (seq {first}..={last}), counted {} skipped; host B's \
         tap {} of the same span ({} in all); A's bridge: {bridge_summary:?}",
        far.len(),
        count("skipped"),
        local_in_span,
        local.len()
    );
    assert!(
        far.len() > 5000,
        "only {} robot/state samples crossed",
        far.len()
    );
    // Every sample of the span is in A's file or counted as dropped in its metadata.
    assert_eq!(count("received"), far.len() as u64, "{counts:?}");
    assert_eq!(far.len() as u64 + count("skipped"), span, "{counts:?}");
    // What crossed is what B's cell published, byte for byte after the header.
    let mut compared = 0;
    for (seq, payload) in &far {
        if let Some(here) = local.get(seq) {
            assert_eq!(payload, here, "robot/state seq {seq} changed on the way");
            compared += 1;
        }
    }
    assert!(
        compared * 10 >= far.len() * 9,
        "only {compared} of {} in both files",
        far.len()
    );
}
