//! The Debian package under a real systemd. `tools/make-deb.sh` packages the binaries under
//! test; a bootstrapped Debian 12 tree (cached in target/nspawn/) installs the package with apt
//! and boots with systemd-nspawn. Then, with a timeline printed: both targets start, `cell
//! rearm` as the robotcell user arms the cell and a screw is touched; the controller, stopped
//! (SIGSTOP) in SA, is braked on the robot side and restarted by its watchdog, and comes back
//! latched in AwaitingRearm; a killed camera is restarted and counted; another user cannot
//! open the cell; a stop, then a clean start and stop, leave no shared memory of the cell.
//! Needs root, systemd-nspawn and debootstrap (`tools/install-deps.sh nspawn`): where one is
//! missing the test says which and is skipped by name.

use cell_integration::container::{missing_prerequisites, run, Container};
use cell_integration::{bin_dir, workspace};
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

const CELL: &str = "/usr/lib/robotcell/bin/cell";
const CELL_ARGS: &str = "--config /etc/robotcell/cell.toml --iox-root /run/robotcell/iox/";

/// `tools/make-deb.sh` on the binaries under test; the package's path.
fn package() -> PathBuf {
    let bins = bin_dir();
    let profile = bins.file_name().unwrap().to_string_lossy().into_owned();
    run(Command::new(workspace().join("tools/make-deb.sh")).arg(&profile));
    let debs: Vec<PathBuf> = std::fs::read_dir(workspace().join("target/debian"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "deb"))
        .collect();
    assert_eq!(debs.len(), 1, "one package in target/debian: {debs:?}");
    debs[0].clone()
}

/// `cell top --once --json` as the robotcell user.
fn top(c: &Container) -> Option<serde_json::Value> {
    let out = c.sh(&format!(
        "runuser -u robotcell -- {CELL} top --once --json --wait 5 {CELL_ARGS} 2>/dev/null"
    ));
    out.lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
}

/// Every file in /dev/shm and under the cell's iceoryx2 root (its empty folders are
/// tmpfiles.d's and stay).
fn robotcell_shm(c: &Container) -> Vec<String> {
    c.sh("find /dev/shm /run/robotcell/iox -type f 2>/dev/null")
        .lines()
        .map(str::to_string)
        .collect()
}

fn units_active(c: &Container) -> Vec<String> {
    c.sh("systemctl list-units 'robotcell*' --no-legend --plain --all")
        .lines()
        .map(str::to_string)
        .collect()
}

#[test]
#[ignore = "long tier: builds the package, boots a Debian 12 container under systemd-nspawn (needs root)"]
fn the_package_runs_the_cell_under_systemd_in_a_container_in_real_time() {
    let missing = missing_prerequisites();
    if !missing.is_empty() {
        println!(
            "SKIPPED the_package_runs_the_cell_under_systemd_in_a_container_in_real_time: \
             this machine lacks {} (tools/install-deps.sh nspawn, as root)",
            missing.join(", ")
        );
        return;
    }
    let deb = package();
    let tree = workspace().join(format!("target/nspawn/run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tree);
    let c = Container::install_and_boot(&tree, &deb);

    let start = c.sh("systemctl start robotcell-sim.target robotcell.target 2>&1; echo rc=$?");
    assert!(start.contains("rc=0"), "{start}\n{}", c.journal(""));
    let cell_started = std::time::Instant::now();
    let services = c.wait_for(
        Duration::from_secs(30),
        "every service active",
        "systemctl list-units 'robotcell*.service' --no-legend --plain",
        |out| {
            let lines: Vec<&str> = out.lines().collect();
            // robotcell-cleanup.service is a oneshot that stays "active exited".
            let up = |l: &&str| l.contains(" active running") || l.contains(" active exited");
            (lines.len() >= 7 && lines.iter().all(up)).then_some(lines.len())
        },
    );
    c.say(&format!("{services} units active: {:?}", units_active(&c)));
    let iox = c.sh("stat -c '%A %U %n' /run/robotcell /run/robotcell/iox");
    c.say(&format!("iceoryx2 root: {}", iox.replace('\n', "; ")));

    // What the controller says of its real-time set-up, in its journal and in `cell top`.
    let setup = c.wait_for(
        Duration::from_secs(10),
        "the controller's real-time set-up in its journal",
        "journalctl --no-pager -o cat -u robotcell-controller | grep 'real-time set-up'",
        |out| out.lines().next().map(str::to_string),
    );
    c.say(&format!("controller: {setup}"));
    let realtime = c.wait_for(
        Duration::from_secs(10),
        "cell top's real-time view",
        "true",
        |_| {
            top(&c)
                .map(|s| s["controller"]["realtime"].clone())
                .filter(|r| r.is_object())
        },
    );
    c.say(&format!("cell top: {realtime}"));
    // With the unit's capabilities and the container's CAP_IPC_LOCK, the whole set-up holds.
    assert_eq!(realtime["policy"], "SCHED_FIFO", "{setup}");
    assert_eq!(realtime["memory_locked"], true, "{setup}");
    let policy = realtime["policy"].as_str().unwrap_or_default();
    assert!(
        setup.contains(&format!("{policy} priority {}", realtime["priority"])),
        "{setup}"
    );
    for refused in realtime["refused"].as_array().into_iter().flatten() {
        assert!(
            setup.contains(&format!("{} ", refused["step"].as_str().unwrap())),
            "{setup}"
        );
        assert!(
            !refused["remedy"].as_str().unwrap_or_default().is_empty(),
            "{refused}"
        );
    }

    // Re-arm as the cell's user and see a screw touched on the robot side.
    let rearm = c.sh(&format!(
        "runuser -u robotcell -- {CELL} rearm {CELL_ARGS} 2>&1"
    ));
    c.say(&format!(
        "cell rearm: {}",
        rearm.lines().last().unwrap_or("")
    ));
    let touch = c.wait_for(
        Duration::from_secs(180),
        "a touch in world_sim's journal",
        "journalctl --no-pager -o cat -u robotcell-world-sim | grep 'touched the screw'",
        |out| out.lines().next().map(str::to_string),
    );
    c.say(&format!("touched: {touch}"));

    // The controller frozen in SA: the robot side brakes, the watchdog restarts it, and it
    // comes back latched until a re-arm.
    c.wait_for(Duration::from_secs(180), "SA", "true", |_| {
        top(&c).filter(|s| s["supervisor"]["mode"] == "SA")
    });
    let brakes_before = c.journal("robotcell-world-sim").matches("braking").count();
    c.sh("systemctl kill -s STOP robotcell-controller");
    c.say("SIGSTOP to the controller in SA");
    c.wait_for(
        Duration::from_secs(10),
        "the robot-side brake",
        "journalctl --no-pager -o cat -u robotcell-world-sim",
        |out| (out.matches("braking").count() > brakes_before).then_some(()),
    );
    c.say("world_sim: no fresh robot/command within the watchdog budget: braking");
    let restarts = c.wait_for(
        Duration::from_secs(20),
        "the controller's watchdog restart",
        "systemctl show -p NRestarts --value robotcell-controller",
        |out| out.trim().parse::<u32>().ok().filter(|&n| n >= 1),
    );
    let watchdog = c
        .journal("robotcell-controller")
        .lines()
        .rfind(|l| l.contains("atchdog"))
        .unwrap_or("")
        .to_string();
    c.say(&format!("controller restarted ({restarts}): {watchdog}"));
    let latch = c.wait_for(Duration::from_secs(30), "AwaitingRearm", "true", |_| {
        top(&c)
            .map(|s| s["controller"]["halt_latched"].clone())
            .filter(|l| l == "AwaitingRearm")
    });
    c.say(&format!("the new controller is latched: {latch}"));

    // A killed camera comes back, and systemd counts it.
    c.sh("systemctl kill -s KILL robotcell-camera");
    let camera = c.wait_for(
        Duration::from_secs(10),
        "the camera's restart",
        "systemctl show -p NRestarts,ActiveState robotcell-camera",
        |out| {
            let restarted = out
                .lines()
                .find_map(|l| l.strip_prefix("NRestarts="))
                .and_then(|n| n.trim().parse::<u32>().ok())
                .is_some_and(|n| n >= 1);
            (restarted && out.contains("ActiveState=active")).then(|| out.replace('\n', " "))
        },
    );
    c.say(&format!("camera restarted: {camera}"));

    // Another user of the container cannot open the cell's services.
    c.sh("useradd --no-create-home intruder 2>/dev/null || true");
    let (opened, intruder) = c.sh_status(&format!(
        "runuser -u intruder -- {CELL} top --once --json --wait 3 {CELL_ARGS} 2>&1"
    ));
    c.say(&format!(
        "another user (exit {}): {}",
        if opened { "0" } else { "non-zero" },
        intruder.lines().last().unwrap_or("")
    ));
    assert!(
        !opened && !intruder.contains("\"controller\":{"),
        "another user read the cell:\n{intruder}"
    );

    // What a person reads of a minute of the cell in the journal: short lines.
    std::thread::sleep(Duration::from_secs(60).saturating_sub(cell_started.elapsed()));
    let journal = c.sh("journalctl --no-pager -o cat -u 'robotcell*'");
    let longest = journal
        .lines()
        .max_by_key(|l| l.chars().count())
        .unwrap_or_default();
    c.say(&format!(
        "journal of {:.0} s of the cell: {} lines, the longest {} characters: {longest}",
        cell_started.elapsed().as_secs_f64(),
        journal.lines().count(),
        longest.chars().count()
    ));
    assert!(longest.chars().count() <= 200, "{journal}");

    // Stops leave no shared memory of the cell behind. systemctl returns once the targets
    // have stopped; robotcell-cleanup.service stops after every unit of the cell.
    let stop_cell = || {
        c.sh("systemctl stop robotcell.target robotcell-sim.target");
        c.wait_for(
            Duration::from_secs(20),
            "robotcell-cleanup.service stopped",
            "systemctl is-active robotcell-cleanup.service",
            |out| (out.trim() != "active" && out.trim() != "deactivating").then_some(()),
        );
    };
    stop_cell();
    let after_stop = robotcell_shm(&c);
    c.say(&format!(
        "stopped; robotcell-cleanup: {:?}; shared memory left: {after_stop:?}",
        c.journal("robotcell-cleanup")
            .lines()
            .filter(|l| l.starts_with("removed") || l.starts_with("cell cleanup"))
            .collect::<Vec<_>>()
    ));
    c.sh("systemctl start robotcell-sim.target robotcell.target");
    std::thread::sleep(Duration::from_secs(5));
    stop_cell();
    let after_clean = robotcell_shm(&c);
    c.say(&format!(
        "a clean start and stop; shared memory left: {after_clean:?}"
    ));
    assert!(after_stop.is_empty(), "left after the stop: {after_stop:?}");
    assert!(
        after_clean.is_empty(),
        "left after a clean start and stop: {after_clean:?}"
    );
}
