//! Every unit `cell install` writes passes `systemd-analyze verify` (warnings included), and
//! the units keep the safety contract: perception restarts, the controller is notify-typed
//! with a watchdog and never bound to perception, nothing wipes iceoryx2's state.

use cell_integration::bin;
use std::path::Path;
use std::process::Command;

fn install() -> tempfile::TempDir {
    let root = tempfile::tempdir().unwrap();
    let out = Command::new(bin("cell"))
        .args(["install", "--root"])
        .arg(root.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cell install: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    root
}

fn units(root: &Path) -> Vec<std::path::PathBuf> {
    let dir = root.join("usr/lib/systemd/system");
    let mut units: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    units.sort();
    assert!(units.len() >= 9, "{units:?}");
    units
}

#[test]
fn every_unit_passes_systemd_analyze_verify() {
    let root = install();
    let ours = units(root.path());
    // verify --root resolves the targets every unit depends on (sysinit.target, ...) in the
    // root, so give it the host's.
    let host = Path::new("/lib/systemd/system");
    assert!(
        host.is_dir(),
        "no systemd units on this machine: make test installs systemd"
    );
    for entry in std::fs::read_dir(host).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "target" || e == "slice") {
            let _ = std::fs::copy(
                &p,
                root.path()
                    .join("usr/lib/systemd/system")
                    .join(p.file_name().unwrap()),
            );
        }
    }
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg(format!("--root={}", root.path().display()))
        .args(&ours)
        .output()
        .expect("systemd-analyze is missing: make test installs it (tools/install-deps.sh)");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify:\n{stderr}"
    );
}

fn unit(root: &Path, name: &str) -> String {
    std::fs::read_to_string(root.join("usr/lib/systemd/system").join(name)).unwrap()
}

#[test]
fn the_units_keep_the_safety_contract() {
    let root = install();
    let controller = unit(root.path(), "robotcell-controller.service");
    for needed in [
        "Type=notify",
        "WatchdogSec=",
        "LimitRTPRIO=",
        "LimitMEMLOCK=infinity",
        "AmbientCapabilities=CAP_SYS_NICE CAP_IPC_LOCK",
        "CPUAffinity=",
        "PartOf=robotcell.target",
    ] {
        assert!(controller.contains(needed), "controller lacks {needed}");
    }
    for forbidden in ["BindsTo=", "Requires="] {
        let used = controller.lines().any(|l| l.starts_with(forbidden));
        assert!(!used, "controller must not use {forbidden}");
    }
    // The bridge (streams across hosts) is optional: outside the target's set, and nothing
    // of the RT path waits for it.
    let target = unit(root.path(), "robotcell.target");
    assert!(!target.contains("robotcell-bridge"), "{target}");
    assert!(
        !controller.contains("bridge"),
        "the controller names the bridge"
    );
    let bridge = unit(root.path(), "robotcell-bridge.service");
    assert!(bridge.contains("Restart=always") && bridge.contains("cell-bridge --config"));
    for name in ["camera", "kinect", "screw-vision", "supervisor"] {
        let u = unit(root.path(), &format!("robotcell-{name}.service"));
        assert!(
            u.contains("Restart=always") && u.contains("StartLimitBurst="),
            "{name}"
        );
        assert!(u.contains("PartOf=robotcell.target"), "{name}");
    }
    assert!(unit(root.path(), "robotcell-camera.service").contains("DeviceAllow="));
    assert!(
        unit(root.path(), "robotcell-world-sim.service").contains("PartOf=robotcell-sim.target")
    );
    for path in units(root.path()) {
        let u = std::fs::read_to_string(&path).unwrap();
        for line in u.lines().filter(|l| !l.starts_with('#')) {
            assert!(
                !line.starts_with("PrivateTmp=") && !line.starts_with("DynamicUser="),
                "{}: {line}",
                path.display()
            );
            assert!(
                !line.starts_with("RemoveIPC=yes"),
                "{}: {line}",
                path.display()
            );
        }
    }
    for path in units(root.path()) {
        let u = std::fs::read_to_string(&path).unwrap();
        // Every unit runs on real time: none is handed the simulated clock.
        assert!(!u.contains("--clock"), "{}: names a clock", path.display());
    }
    assert!(root
        .path()
        .join("usr/lib/tmpfiles.d/robotcell.conf")
        .is_file());
    assert!(root.path().join("etc/robotcell/cell.toml").is_file());
}

/// systemd gives each unit the time between SIGTERM and SIGKILL that `cell run` gives the same
/// process: the recorder its longer one, to finish its file.
#[test]
fn the_units_stop_timeouts_are_the_launchers() {
    let root = install();
    let config: shared_types::config::CellConfig =
        toml::from_str(&std::fs::read_to_string(cell_integration::shipped_config()).unwrap())
            .unwrap();
    let timeout_ms = |name: &str| -> u64 {
        let u = unit(root.path(), name);
        let value = u
            .lines()
            .find_map(|l| l.strip_prefix("TimeoutStopSec="))
            .unwrap_or_else(|| panic!("{name} has no TimeoutStopSec"));
        let seconds: u64 = value.trim_end_matches('s').parse().unwrap();
        seconds * 1000
    };
    let launcher = &config.launcher;
    assert_eq!(
        timeout_ms("robotcell-tap.service"),
        launcher.tool_stop_timeout_ms
    );
    for name in [
        "camera",
        "kinect",
        "screw-vision",
        "supervisor",
        "world-sim",
    ] {
        let unit = format!("robotcell-{name}.service");
        assert_eq!(timeout_ms(&unit), launcher.stop_timeout_ms, "{unit}");
    }
}

/// Even if someone edits a unit to pass `--clock sim`, the controller refuses to start: systemd
/// sets INVOCATION_ID for every unit, and no process takes the simulated clock under it.
#[test]
fn the_controller_refuses_the_simulated_clock_under_systemd() {
    let iso = cell_integration::Isolation::new("systemd_sim");
    let mut args = iso.cell_args(&cell_integration::shipped_config());
    args.extend(["--clock".to_string(), "sim".to_string()]);
    let out = Command::new(bin("cell-controller"))
        .args(&args)
        .env("INVOCATION_ID", "0123456789abcdef0123456789abcdef")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("refusing the simulated clock under systemd"),
        "{stderr}"
    );
}

/// The Debian package (tools/cell/Cargo.toml, `[package.metadata.deb]`) ships the binaries
/// and units `cell install` lays out, to the same folder for the binaries.
#[test]
fn the_package_ships_what_cell_install_lays_out() {
    let root = install();
    let names = |dir: &Path| -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    let manifest: toml::Value = toml::from_str(
        &std::fs::read_to_string(cell_integration::workspace().join("tools/cell/Cargo.toml"))
            .unwrap(),
    )
    .unwrap();
    let assets = manifest["package"]["metadata"]["deb"]["assets"]
        .as_array()
        .unwrap();
    let mut packaged: Vec<String> = assets
        .iter()
        .filter_map(|a| a.as_array())
        .filter(|a| a[1].as_str() == Some("usr/lib/robotcell/bin/"))
        .map(|a| {
            a[0].as_str()
                .unwrap()
                .trim_start_matches("target/release/")
                .to_string()
        })
        .collect();
    packaged.sort();
    assert_eq!(packaged, names(&root.path().join("usr/lib/robotcell/bin")));
    // The units: the package takes deploy/systemd's by glob, cell install has each built in.
    let deploy = cell_integration::workspace().join("deploy/systemd");
    let shipped: Vec<String> = names(&deploy)
        .into_iter()
        .filter(|n| n.ends_with(".service") || n.ends_with(".target"))
        .collect();
    assert_eq!(shipped, names(&root.path().join("usr/lib/systemd/system")));
    // The Debian changelog's newest entry is the workspace's version.
    let changelog =
        std::fs::read_to_string(cell_integration::workspace().join("deploy/debian/changelog"))
            .unwrap();
    let newest = changelog.lines().next().unwrap_or("");
    assert!(
        newest.starts_with(&format!("robotcell ({}) ", env!("CARGO_PKG_VERSION"))),
        "deploy/debian/changelog starts with {newest:?}"
    );
}
