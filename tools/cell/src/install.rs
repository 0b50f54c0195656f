//! `cell install --root DIR`: lays the cell out under a root folder for packaging: binaries in
//! `usr/lib/robotcell/bin`, systemd units, tmpfiles.d and sysusers.d, the config and scenario
//! in `etc/robotcell`. The unit files are those of `deploy/systemd/`, built into the binary.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Arguments of `cell install`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell install --root pkg/ && systemd-analyze verify --root=pkg/ pkg/usr/lib/systemd/system/robotcell*"
)]
pub struct InstallArgs {
    /// The root folder to fill (created if missing).
    #[arg(long)]
    root: PathBuf,
    /// The cell config to install (default: the shipped deploy/config/cell.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The scenario the simulated cell runs (default: the shipped three_screws.toml).
    #[arg(long)]
    scenario: Option<PathBuf>,
}

macro_rules! deploy_file {
    ($path:literal) => {
        (
            $path,
            include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/", $path)),
        )
    };
}

/// Every unit of `deploy/systemd/`.
const UNITS: [(&str, &str); 12] = [
    deploy_file!("systemd/robotcell.target"),
    deploy_file!("systemd/robotcell-sim.target"),
    deploy_file!("systemd/robotcell-controller.service"),
    deploy_file!("systemd/robotcell-supervisor.service"),
    deploy_file!("systemd/robotcell-screw-vision.service"),
    deploy_file!("systemd/robotcell-camera.service"),
    deploy_file!("systemd/robotcell-kinect.service"),
    deploy_file!("systemd/robotcell-world-sim.service"),
    deploy_file!("systemd/robotcell-tap.service"),
    deploy_file!("systemd/robotcell-blackbox.service"),
    deploy_file!("systemd/robotcell-bridge.service"),
    deploy_file!("systemd/robotcell-cleanup.service"),
];
const TMPFILES: (&str, &str) = deploy_file!("systemd/tmpfiles.d/robotcell.conf");
const SYSUSERS: (&str, &str) = deploy_file!("systemd/sysusers.d/robotcell.conf");
const ENVIRONMENT: (&str, &str) = deploy_file!("systemd/environment");
const CONFIG: (&str, &str) = deploy_file!("config/cell.toml");
const SCENARIO: (&str, &str) = deploy_file!("scenarios/three_screws.toml");

// The binaries a cell needs, found beside the `cell` binary.
use cell_runtime::man::BINARIES;

fn write(root: &Path, relative: &str, text: &str) -> Result<()> {
    let path = root.join(relative);
    std::fs::create_dir_all(path.parent().expect("a relative path has a parent"))?;
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

fn read_or(path: &Option<PathBuf>, shipped: &str) -> Result<String> {
    match path {
        Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display())),
        None => Ok(shipped.to_string()),
    }
}

/// Fills `--root`.
pub fn run(args: InstallArgs) -> Result<i32> {
    let root = &args.root;
    let exe = std::env::current_exe()?;
    let dir = exe.parent().context("the cell binary has no directory")?;
    let bin = root.join("usr/lib/robotcell/bin");
    std::fs::create_dir_all(&bin)?;
    for name in BINARIES {
        let from = dir.join(name);
        std::fs::copy(&from, bin.join(name)).with_context(|| {
            format!(
                "copying {} (build it first: cargo build --release --workspace)",
                from.display()
            )
        })?;
    }
    for (path, text) in UNITS {
        let name = Path::new(path)
            .file_name()
            .expect("units have names")
            .to_string_lossy();
        write(root, &format!("usr/lib/systemd/system/{name}"), text)?;
    }
    write(root, "usr/lib/tmpfiles.d/robotcell.conf", TMPFILES.1)?;
    write(root, "usr/lib/sysusers.d/robotcell.conf", SYSUSERS.1)?;
    write(root, "etc/robotcell/environment", ENVIRONMENT.1)?;
    write(
        root,
        "etc/robotcell/cell.toml",
        &read_or(&args.config, CONFIG.1)?,
    )?;
    write(
        root,
        "etc/robotcell/scenario.toml",
        &read_or(&args.scenario, SCENARIO.1)?,
    )?;
    println!("installed the cell under {}", root.display());
    Ok(0)
}
