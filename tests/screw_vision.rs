//! The real `cell-screw-vision` turns rendered camera frames into the hole table, and a
//! frame with a wrong size or a NaN q is rejected while the process keeps running.

use cell_camera::scene::{reference_scenario, truth_from_scenario};
use cell_camera::{RenderSetup, SimRenderer};
use cell_integration::{bin, event, is_running, workspace, Isolation, Proc};
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::{CellNode, IpcSettings};
use cell_runtime::ports::{Latest, Publisher};
use cell_vision_eval::trajectory::{flange_facing, reach};
use shared_types::config::CellConfig;
use shared_types::robot::Lwr4;
use shared_types::samples::{
    encoding, CameraImage, HoleState, ScrewTable, IMAGE_HEIGHT, IMAGE_WIDTH,
};
use shared_types::streams;
use std::time::{Duration, Instant};

const WAIT: Duration = Duration::from_secs(20);

struct Camera {
    renderer: SimRenderer,
    truth: shared_types::samples::WorldTruth,
    q: [f64; 7],
    publisher: Publisher<CameraImage>,
}

impl Camera {
    /// Publishes one frame; `spoil` may break it (sent unvalidated, as `cell chaos` would).
    fn send(&mut self, spoil: impl FnOnce(&mut CameraImage)) -> u64 {
        let (renderer, truth, q) = (&mut self.renderer, &self.truth, self.q);
        let t = monotonic_ns();
        self.publisher
            .publish_unvalidated(t, |img| {
                img.q_at_capture = q;
                img.width = IMAGE_WIDTH as u32;
                img.height = IMAGE_HEIGHT as u32;
                img.stride = IMAGE_WIDTH as u32;
                img.encoding = encoding::MONO8;
                renderer.render(truth, &q, t, &mut img.pixels).unwrap();
                spoil(img);
            })
            .unwrap()
    }
}

/// Waits for a table computed from the image with sequence `image_sequence`.
fn table_for(tables: &mut Latest<ScrewTable>, image_sequence: u64, vision: &Proc) -> ScrewTable {
    let deadline = Instant::now() + WAIT;
    loop {
        tables.poll(monotonic_ns());
        if let Some(t) = tables
            .sample()
            .filter(|t| t.image_sequence == image_sequence)
        {
            return *t;
        }
        assert!(is_running(vision.pid()), "cell-screw-vision died");
        assert!(
            Instant::now() < deadline,
            "no table for image {image_sequence}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn frames_become_a_hole_table_and_bad_frames_are_dropped() {
    let iso = Isolation::new("vision");
    let config_path = workspace().join("deploy/config/cell.toml");
    let cell: CellConfig = cell_runtime::config::load(&config_path).unwrap();
    let mut vision = Proc::start(&bin("cell-screw-vision"), &iso.cell_args(&config_path));
    vision.wait_for(WAIT, "ready event", |l| event(l, "ready"));

    // The reference flank (2 x 3 holes) seen from 22 cm, through the cell's own calibration.
    let mut scenario = reference_scenario();
    scenario.flank.centre_xz = [0.0, 0.7];
    scenario.truth.camera_in_flange = cell.calibration.camera_in_flange;
    scenario.truth.camera = cell.camera;
    let robot = Lwr4 {
        e_t_c: cell.calibration.camera_in_flange.to_pose(),
        ..Lwr4::default()
    };
    let target = flange_facing(&robot, scenario.flank.distance_m, 0.0, 0.7, 0.22);
    let q = reach(&robot, &target).expect("a posture facing the flank");
    let setup = RenderSetup::from_scenario(&scenario, &cell.calibration.tool_in_flange);
    let ipc = IpcSettings::new(&iso.root, &iso.prefix).unwrap();
    let node = CellNode::create("test_camera", &ipc).unwrap();
    let mut camera = Camera {
        renderer: SimRenderer::new(setup).unwrap(),
        truth: truth_from_scenario(&scenario, &[]).unwrap(),
        q,
        publisher: node.publisher(&streams::CAMERA_IMAGE).unwrap(),
    };
    let mut tables = node.latest(&streams::VISION_SCREWS, None).unwrap();
    // Let the reader connect before the first frame (history 1 covers a late one too).
    std::thread::sleep(Duration::from_millis(200));

    let mut last = 0;
    for _ in 0..3 {
        last = camera.send(|_| {});
        std::thread::sleep(Duration::from_millis(40));
    }
    let table = table_for(&mut tables, last, &vision);
    assert_eq!(table.hole_count, 6, "{table:?}");
    assert_eq!(table.q_at_capture, q);
    assert_eq!(table.target, -1);
    let empty = table.holes[..6]
        .iter()
        .filter(|h| h.state == HoleState::Empty as u32)
        .count();
    assert!(empty >= 3, "{table:?}");
    for (h, row) in table.holes[..6].iter().enumerate() {
        // Holes next to the tool's image (the camera looks past the tool) are Occluded.
        let state = HoleState::from_wire(row.state);
        assert!(
            matches!(state, Some(HoleState::Empty | HoleState::Occluded)),
            "row {h}: {row:?}"
        );
        let nearest = (0..6)
            .map(|id| {
                let p = scenario.flank.hole_position(id);
                let b = row.base_position;
                ((p[0] - b[0]).powi(2) + (p[1] - b[1]).powi(2) + (p[2] - b[2]).powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(nearest < 2e-3, "row {h} is {nearest} m from every hole");
    }

    let wrong_size = camera.send(|img| img.width = 640);
    vision.wait_for(WAIT, "a rejection of the 640-wide frame", |l| {
        event(l, "frames_rejected").filter(|e| e["total"].as_u64() >= Some(1))
    });
    let nan_q = camera.send(|img| img.q_at_capture[2] = f64::NAN);
    vision.wait_for(WAIT, "a rejection of the NaN frame", |l| {
        event(l, "frames_rejected").filter(|e| e["total"].as_u64() >= Some(2))
    });
    let good = camera.send(|_| {});
    let after = table_for(&mut tables, good, &vision);
    assert!(wrong_size < nan_q && nan_q < good);
    assert_eq!(after.hole_count, 6);
    assert_eq!(
        after.header.sequence,
        table.header.sequence + 1,
        "a bad frame made a table"
    );

    vision.signal(libc::SIGTERM);
    assert!(vision.wait_exit(WAIT).success());
}
