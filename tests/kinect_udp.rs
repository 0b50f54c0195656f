//! The real `cell-kinect --source udp` publishes valid skeleton datagrams on
//! kinect/skeleton, rejects malformed ones (garbage, unknown joint, NaN, wrong types,
//! oversized) without dying, counts them, and refuses a port that is already taken.

use cell_integration::{bin, event, workspace, Isolation, Proc};
use cell_runtime::node::{CellNode, IpcSettings};
use shared_types::streams;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(60);
/// The joint names of the documented datagram format.
const JOINTS: [&str; 15] = cell_kinect::udp::JOINT_NAMES;

fn skeleton(user_id: u32) -> serde_json::Value {
    let joints: serde_json::Map<String, serde_json::Value> = JOINTS
        .iter()
        .enumerate()
        .map(|(i, n)| {
            (
                n.to_string(),
                serde_json::json!([0.02 * i as f64, -0.2, 1.5]),
            )
        })
        .collect();
    serde_json::json!({"user_id": user_id, "tracked": true, "joints": joints})
}

#[test]
fn valid_datagrams_arrive_and_malformed_ones_are_rejected() {
    let iso = Isolation::new("kudp");
    let config = workspace().join("deploy/config/cell.toml");
    let mut args: Vec<String> = ["--source", "udp", "--udp-bind", "127.0.0.1:0"]
        .map(String::from)
        .into();
    args.extend(iso.cell_args(&config));
    let mut kinect = Proc::start(&bin("cell-kinect"), &args);
    let ready = kinect.wait_for(LONG, "ready", |l| event(l, "ready"));
    let addr = ready["udp"]
        .as_str()
        .expect("the bound address")
        .to_string();

    let node =
        CellNode::create("test", &IpcSettings::new(&iso.root, &iso.prefix).unwrap()).unwrap();
    let mut skeletons = node.every(&streams::KINECT_SKELETON).unwrap();
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let send = |bytes: &[u8]| {
        socket.send_to(bytes, &addr).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut unknown_joint = skeleton(901);
    unknown_joint["joints"]["left_thumb"] = serde_json::json!([0.0, 0.0, 1.0]);
    let mut wrong_type = skeleton(902);
    wrong_type["tracked"] = serde_json::json!("yes");
    let nan = br#"{"user_id": 903, "tracked": true, "joints": {"head": [NaN, 0, 1]}}"#.to_vec();
    let mut oversized = serde_json::to_vec(&skeleton(904)).unwrap();
    oversized.resize(5000, b' ');
    let mut out_of_range = skeleton(905);
    out_of_range["joints"]["head"] = serde_json::json!([0.0, 0.0, 1e6]);
    let bad: Vec<Vec<u8>> = vec![
        b"garbage \x00\xff".to_vec(),
        serde_json::to_vec(&unknown_joint).unwrap(),
        nan,
        serde_json::to_vec(&wrong_type).unwrap(),
        oversized,
        serde_json::to_vec(&out_of_range).unwrap(),
    ];
    send(&serde_json::to_vec(&skeleton(11)).unwrap());
    for b in &bad {
        send(b);
    }
    send(&serde_json::to_vec(&skeleton(12)).unwrap());

    let mut users = Vec::new();
    let deadline = Instant::now() + LONG;
    while users.len() < 2 && Instant::now() < deadline {
        skeletons.drain(cell_runtime::clock::monotonic_ns(), |s| {
            users.push((s.user_id, s.tracked, s.joints[8]))
        });
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(200));
    skeletons.drain(cell_runtime::clock::monotonic_ns(), |s| {
        users.push((s.user_id, s.tracked, s.joints[8]))
    });
    let ids: Vec<u32> = users.iter().map(|u| u.0).collect();
    assert_eq!(ids, vec![11, 12], "only the valid datagrams arrive");
    assert_eq!(users[0].1, 1);
    assert_eq!(users[0].2, [0.16, -0.2, 1.5], "right_hand, in frame K");

    // The port is taken: a second bridge on it exits non-zero and says why.
    let taken = Command::new(bin("cell-kinect"))
        .args(["--source", "udp", "--udp-bind", &addr])
        .args(iso.cell_args(&config))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert!(!taken.status.success());
    let message = String::from_utf8_lossy(&taken.stderr);
    assert!(
        message.contains("cannot bind UDP") && message.contains(&addr),
        "{message}"
    );

    kinect.signal(libc::SIGTERM);
    assert!(
        kinect.wait_exit(LONG).success(),
        "the bridge kept running and exits cleanly"
    );
    kinect.rest();
    let summary = kinect
        .seen
        .iter()
        .find_map(|l| event(l, "summary"))
        .expect("a summary");
    assert_eq!(summary["published"], 2, "{summary}");
    assert_eq!(summary["rejected"], bad.len(), "{summary}");
}
