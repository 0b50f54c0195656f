//! `cell calibrate`: measures E,sa_T_E* (eq. 26), the constant relative pose from where SA
//! ends to the pose that puts the tool on the screw, the way an operator teaches it on a real
//! cell: run SA onto a screw, then jog the tool onto the screw and record the difference. It
//! teaches on several screws and keeps the mean, since where SA ends scatters from screw to
//! screw (docs/src/calibration.md).
//!
//! In simulation world/truth stands in for the operator's eyes (the screw's true position);
//! the controller itself never reads truth. On a real cell: run SA, jog the arm in T1 until
//! the bit seats on the screw, and put the flange translation between the two poses, in the
//! SA-end flange frame, into `[tightening] approach` (docs/src/calibration.md).

mod hand_eye;
mod sighting;

use crate::launcher::{clock_of, Session, StartOptions};
use crate::own_cell::OwnCell;
use anyhow::{bail, Context, Result};
use cell_runtime::cli::CellArgs;
use hand_eye::Sighting;
use nalgebra::{Point3, Vector3};
use shared_types::config::CellConfig;
use shared_types::config::{CheckConfig, PoseConfig};
use shared_types::robot::{link_frames, JointVector};
use shared_types::samples::{Mode, ScrewTable, WorldTruth};
use shared_types::scenario::Scenario;
use shared_types::streams;
use sighting::Sighter;
use std::path::PathBuf;

/// How far past the screw tip the taught pose presses the bit [m]: a seated bit, well inside
/// the sprung holder's travel.
const PRESS_M: f64 = 0.001;

/// Arguments of `cell calibrate`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell calibrate --scenario deploy/scenarios/calibration_error.toml --camera-mount --out calibrated.toml\n  cell run --scenario deploy/scenarios/calibration_error.toml --config calibrated.toml\n  cell calibrate --screws 1 --out one_screw.toml   # the paper's single teaching"
)]
pub struct CalibrateArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// The simulated cell to teach in.
    #[arg(long, default_value = "deploy/scenarios/three_screws.toml")]
    scenario: PathBuf,
    /// Where to write the config with the measured `[tightening] approach`.
    #[arg(long)]
    out: PathBuf,
    /// Screws to teach on; the approach is their mean (at most the scenario's screws).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    screws: u32,
    /// First fit the camera mount E_T_C to the holes seen along a run (hand-eye), then
    /// teach the approach with it (docs/src/calibration.md).
    #[arg(long)]
    camera_mount: bool,
    /// Fit and write only the camera mount, keeping the config's approach.
    #[arg(long, conflicts_with = "camera_mount")]
    only_camera_mount: bool,
}

/// One screw taught: the true hole it was, and the approach that seats the tool on it.
#[derive(Debug, Clone, Copy)]
struct Taught {
    hole: u32,
    approach: Vector3<f64>,
}

/// What one run with CT held still measured.
struct TeachingRun {
    taught: Vec<Taught>,
    sightings: Vec<Sighting>,
}

/// `cell calibrate`: fits the camera mount if asked, then teaches the approach.
pub fn run(args: CalibrateArgs) -> Result<i32> {
    let (config, ipc) = args.cell.load()?;
    let scenario: Scenario = cell_runtime::config::load(&args.scenario)?;
    if args.only_camera_mount {
        let run = teaching_run(&args, &config, &ipc, &scenario, true)?;
        let mounted = with_fitted_mount(config, &run.sightings)?;
        let text = format!(
            "# Written by `cell calibrate --only-camera-mount --scenario {}`: [calibration]\n# camera_in_flange fitted to the holes seen along the run.\n{}",
            args.scenario.display(),
            toml::to_string(&mounted)?
        );
        write(&args.out, &text)?;
        return Ok(0);
    }
    let config = match args.camera_mount {
        true => mount_in_own_cell(&args)?,
        false => config,
    };
    let run = teaching_run(&args, &config, &ipc, &scenario, false)?;
    let taught = run.taught;
    let n = taught.len() as f64;
    let approach = taught.iter().map(|t| t.approach).sum::<Vector3<f64>>() / n;
    // The largest lateral (x_E, y_E) distance of one screw's approach from the mean: how much
    // a single teaching would have been off.
    let spread = taught
        .iter()
        .map(|t| (t.approach - approach).xy().norm())
        .fold(0.0, f64::max);
    let holes: Vec<String> = taught.iter().map(|t| t.hole.to_string()).collect();
    let mut calibrated = config;
    calibrated.tightening.approach = approach.into();
    let text = format!(
        "# Written by `cell calibrate --scenario {}`: [tightening] approach = E,sa_T_E* (eq. 26),\n# the mean over holes {} (lateral spread {:.2} mm){}.\n{}",
        args.scenario.display(),
        holes.join(", "),
        spread * 1e3,
        if args.camera_mount { ", after fitting [calibration] camera_in_flange" } else { "" },
        toml::to_string(&calibrated)?
    );
    write(&args.out, &text)?;
    println!(
        "E,sa_T_E* = ({:.5}, {:.5}, {:.5}) m, the mean over holes {} (lateral spread {:.2} mm); written to {}",
        approach.x,
        approach.y,
        approach.z,
        holes.join(", "),
        spread * 1e3,
        args.out.display()
    );
    Ok(0)
}

fn write(path: &std::path::Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The config with its camera mount fitted to `sightings` (hand-eye).
fn with_fitted_mount(mut config: CellConfig, sightings: &[Sighting]) -> Result<CellConfig> {
    let start = config.calibration.camera_in_flange.to_pose();
    let fit =
        hand_eye::solve(&config.camera, &start, sightings).context("fitting the camera mount")?;
    let moved = start.inverse() * fit.e_t_c;
    println!(
        "E_T_C fitted to {} hole sightings ({} rejected), {:.2} px rms: moved {:.2} mm and {:.3} deg from the config's",
        fit.kept,
        fit.rejected,
        fit.rms_px,
        moved.translation.vector.norm() * 1e3,
        moved.rotation.angle().to_degrees()
    );
    config.calibration.camera_in_flange = PoseConfig::from_pose(&fit.e_t_c);
    config.check("config").context("the fitted camera mount")?;
    Ok(config)
}

/// Runs `cell calibrate --only-camera-mount` as a child in a cell of its own (a process joins
/// one simulated clock for its life) and loads the config it wrote.
fn mount_in_own_cell(args: &CalibrateArgs) -> Result<CellConfig> {
    let own = OwnCell::new("cm")?;
    let dir = tempfile::tempdir()?;
    let mounted = dir.path().join("mount.toml");
    let mut cmd = own.command("calibrate", &args.cell.config)?;
    cmd.arg("--only-camera-mount")
        .arg("--scenario")
        .arg(&args.scenario)
        .arg("--out")
        .arg(&mounted)
        .args(["--screws", &args.screws.to_string()]);
    let output = own.output(&mut cmd)?;
    let said = String::from_utf8_lossy(&output.stdout);
    print!(
        "{}",
        said.lines()
            .filter(|l| l.starts_with("E_T_C"))
            .map(|l| format!("{l}\n"))
            .collect::<String>()
    );
    if !output.status.success() {
        bail!(
            "fitting the camera mount failed: {}{}",
            said,
            String::from_utf8_lossy(&output.stderr)
        );
    }
    Ok(cell_runtime::config::load(&mounted)?)
}

/// Runs SA onto `--screws` screws with CT held still, and teaches the touch on each; with
/// `sight`, also detects the holes in every `SIGHT_EVERY`th image for the hand-eye fit.
fn teaching_run(
    args: &CalibrateArgs,
    config: &CellConfig,
    ipc: &cell_runtime::node::IpcSettings,
    scenario: &Scenario,
    sight: bool,
) -> Result<TeachingRun> {
    let wanted = (args.screws as usize).min(scenario.operator.screw_count());
    // While teaching, CT must not move towards the screw: approach zero holds the SA-end pose.
    let mut teaching = config.clone();
    teaching.tightening.approach = [0.0; 3];
    let dir = tempfile::tempdir()?;
    let teaching_path = dir.path().join("teaching.toml");
    std::fs::write(&teaching_path, toml::to_string(&teaching)?)?;
    let options = StartOptions {
        arm: true,
        tap: None,
        clock: clock_of(&args.cell, &teaching)?,
        pace_realtime: false,
    };
    let mut session = Session::start(&teaching_path, &teaching, ipc, &args.scenario, options)?;
    let mut state = session.node.latest(&streams::ROBOT_STATE, None)?;
    let mut truth = session.node.latest(&streams::WORLD_TRUTH, None)?;
    let mut screws = session.node.latest(&streams::VISION_SCREWS, None)?;
    let mut sighter = match sight {
        true => Some(Sighter::new(
            config,
            session.node.latest(&streams::CAMERA_IMAGE, None)?,
        )?),
        false => None,
    };
    let deadline = session.t0_ns() + (scenario.scenario.timeout_s * 1e9) as u64;
    let mut taught: Vec<Taught> = Vec::new();
    let mut in_ct = false;
    let end = loop {
        if let Some(reason) = session.step()? {
            break Err(reason);
        }
        let now = session.now_ns();
        state.poll(now);
        truth.poll(now);
        screws.poll(now);
        if let Some(sighter) = sighter.as_mut() {
            sighter.look(now, truth.sample())?;
        }
        let ct = session
            .observer
            .last_status
            .filter(|s| s.mode == Mode::CollaborativeTightening as u32);
        if let (Some(status), Some(s), false) = (ct, state.sample(), in_ct) {
            let (table, world) = (screws.sample(), truth.sample());
            let screw = teach_one(config, scenario, status.target_hole, &s.q, table, world)?;
            println!(
                "taught on hole {}: ({:.5}, {:.5}, {:.5}) m",
                screw.hole, screw.approach.x, screw.approach.y, screw.approach.z
            );
            taught.push(screw);
        }
        in_ct = ct.is_some();
        if taught.len() >= wanted {
            break Ok(());
        }
        if now > deadline {
            break Err(format!(
                "{} of {wanted} screws taught before the scenario's timeout",
                taught.len()
            ));
        }
        session.wait_poll();
    };
    session.stop("taught");
    session.finish();
    if let Err(reason) = end {
        bail!("calibration failed: {reason}");
    }
    Ok(TeachingRun {
        taught,
        sightings: sighter.map(|s| s.sightings).unwrap_or_default(),
    })
}

/// Teaches on the screw SA ended on: vision numbers holes its own way, so the taught screw is
/// the true hole nearest to where vision placed the SA target `target_hole`.
fn teach_one(
    config: &CellConfig,
    scenario: &Scenario,
    target_hole: i32,
    q_sa: &[f64; 7],
    table: Option<&ScrewTable>,
    truth: Option<&WorldTruth>,
) -> Result<Taught> {
    let truth = truth.context("no world/truth: calibrate needs the simulated cell")?;
    let table = table.context("no vision/screws")?;
    let seen = table.holes[..table.hole_count as usize]
        .iter()
        .find(|h| h.id as i32 == target_hole)
        .context("the SA target is not in the hole table")?;
    let seen = Vector3::from(seen.base_position);
    let nearest = truth.holes[..truth.hole_count as usize]
        .iter()
        .min_by(|a, b| {
            let da = (Vector3::from(a.position) - seen).norm();
            let db = (Vector3::from(b.position) - seen).norm();
            da.total_cmp(&db)
        })
        .context("world/truth has no holes")?;
    let hole_position = Vector3::from(nearest.position);
    Ok(Taught {
        hole: nearest.id,
        approach: taught_approach(config, scenario, q_sa, &hole_position),
    })
}

/// The flange translation, in the SA-end flange frame, that seats the tool tip `PRESS_M` past
/// the true screw tip with the SA-end orientation kept (CT translates only, eq. 26).
fn taught_approach(
    config: &CellConfig,
    scenario: &Scenario,
    q_sa: &[f64; 7],
    hole: &Vector3<f64>,
) -> Vector3<f64> {
    let b_t_e = link_frames(&JointVector::from(*q_sa)).flange();
    let towards_robot = Vector3::from(scenario.flank.normal_towards_robot());
    let tip = hole + towards_robot * scenario.flank.screw_protrusion_m;
    let seated_tip = tip - towards_robot * PRESS_M;
    let e_p_tool = Vector3::from(config.calibration.tool_in_flange.translation);
    let flange_target = seated_tip - b_t_e.rotation * e_p_tool;
    b_t_e.rotation.inverse()
        * (Point3::from(flange_target) - Point3::from(b_t_e.translation.vector))
}
