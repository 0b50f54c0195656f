//! `cell top`, the live terminal monitor, against a running simulated cell (paced to the
//! wall, so the cell's rates are its own and a kill lands in a known mode).
//! - `cell top --once --json` sees every stream of the table at its rate, within 20 %; after
//!   the camera is killed, camera/image's publisher is dead and vision/screws over budget.
//! - The terminal UI, driven in tmux: started before the cell it says it is waiting, picks
//!   the cell up, shows the stream table and the mode, and `q` exits 0.
//! - With `--allow-rearm`, `r` then `y` re-arms a cell latched by a camera kill in SA once the
//!   launcher has restarted the camera, as `cell rearm` does.

use cell_integration::{bin, shipped_config, start_scenario, started_pid, Isolation, Proc};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The shipped config with restarts held back for a minute, so a killed camera stays dead
/// while the test looks.
fn config_without_quick_restarts(iso: &Isolation) -> PathBuf {
    let shipped = std::fs::read_to_string(shipped_config()).unwrap();
    assert!(shipped.contains("restart_delay_ms = 500\n"));
    let path = iso.dir.path().join("cell.toml");
    std::fs::write(
        &path,
        shipped.replace("restart_delay_ms = 500\n", "restart_delay_ms = 60000\n"),
    )
    .unwrap();
    path
}

fn start_paced_cell(iso: &Isolation, config: &Path) -> (Proc, i32) {
    let mut cell = start_scenario(
        iso,
        "three_screws",
        config,
        &["--no-tap", "--pace", "realtime"],
    );
    let camera = cell.wait_for(Duration::from_secs(60), "camera start", |l| {
        started_pid(l)
            .filter(|(n, _)| n == "camera")
            .map(|(_, p)| p)
    });
    (cell, camera)
}

fn top_once(iso: &Isolation, config: &Path) -> Value {
    let out = Command::new(bin("cell"))
        .arg("top")
        .args(iso.cell_args(config))
        .args(["--once", "--json", "--wait", "60"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cell top --once: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn stream<'a>(snapshot: &'a Value, name: &str) -> &'a Value {
    snapshot["streams"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == name)
        .unwrap_or_else(|| panic!("no {name} in {snapshot}"))
}

#[test]
fn once_json_sees_every_stream_at_its_rate_and_then_the_killed_camera_in_real_time() {
    let iso = Isolation::new("top_once");
    let config = config_without_quick_restarts(&iso);
    let (mut cell, camera) = start_paced_cell(&iso, &config);
    cell.wait_for(Duration::from_secs(60), "HA", |l| {
        l.contains(" -> HA").then_some(())
    });

    let snapshot = top_once(&iso, &config);
    assert_eq!(snapshot["clock"]["kind"], "sim", "{snapshot}");
    assert_eq!(snapshot["waiting"], false);
    let streams = snapshot["streams"].as_array().unwrap();
    assert_eq!(streams.len(), shared_types::streams::STREAMS.len());
    for s in streams {
        let (name, table) = (&s["name"], s["table_rate_hz"].as_f64().unwrap());
        if name == "operator/rearm" {
            // Published by `cell rearm` on request: no cell process, no rate.
            assert_eq!(s["publisher_alive"], Value::Null, "{s}");
            continue;
        }
        assert_eq!(s["publisher_alive"], true, "{s}");
        let rate = s["rate_hz"].as_f64().unwrap_or(0.0);
        println!("{name}: {rate:.1} Hz (table {table} Hz)");
        assert!(
            (rate - table).abs() <= 0.2 * table,
            "{name}: {rate} Hz against the table's {table} Hz\n{s}"
        );
        assert_ne!(s["level"], "over", "{s}");
    }
    assert!(snapshot["controller"]["ticks"].as_u64().unwrap() > 0);
    assert!(snapshot["processes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|p| p["name"] == "camera" && p["alive"] == true && p["pid"] == camera));

    // SAFETY: the camera is a child of our child, started for this test.
    unsafe { libc::kill(camera, libc::SIGKILL) };
    std::thread::sleep(Duration::from_millis(300));
    let after = top_once(&iso, &config);
    let image = stream(&after, "camera/image");
    assert_eq!(image["publisher_alive"], false, "{image}");
    let screws = stream(&after, "vision/screws");
    assert_eq!(screws["level"], "over", "{screws}");
    assert!(
        screws["age_ms"].as_f64().unwrap() > screws["budget_ms"].as_f64().unwrap(),
        "{screws}"
    );
    println!(
        "after the kill: camera/image publisher dead, vision/screws {} ms old (budget {} ms)",
        screws["age_ms"], screws["budget_ms"]
    );
    assert_eq!(stream(&after, "robot/state")["level"], "fresh");
}

/// A tmux server of the test's own (its socket in the test's directory), killed on drop.
struct Tmux {
    socket: PathBuf,
}

impl Tmux {
    /// A server of the test's own running `command` in a detached 140x45 session `top`.
    fn start(iso: &Isolation, command: &str) -> Tmux {
        let tmux = Tmux {
            socket: iso.dir.path().join("tmux.sock"),
        };
        tmux.run(&[
            "new-session",
            "-d",
            "-s",
            "top",
            "-x",
            "140",
            "-y",
            "45",
            command,
        ]);
        tmux
    }

    fn run(&self, args: &[&str]) -> String {
        let out = Command::new("tmux")
            .arg("-S")
            .arg(&self.socket)
            .args(args)
            .output()
            .expect("tmux (tools/install-deps.sh installs it)");
        assert!(out.status.success(), "tmux {args:?}: {out:?}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn pane(&self) -> String {
        self.run(&["capture-pane", "-p", "-t", "top"])
    }

    /// Waits up to `timeout` for the pane to show every one of `texts`.
    fn wait_for_pane(&self, texts: &[&str], timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let pane = self.pane();
            if texts.iter().all(|t| pane.contains(t)) {
                return pane;
            }
            assert!(
                Instant::now() < deadline,
                "the pane never showed {texts:?}:\n{pane}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    /// Kills the server and waits until it is gone: `kill-server` returns before the server
    /// (and the `cell top` in its pane) have exited.
    fn drop(&mut self) {
        let server = Command::new("tmux")
            .arg("-S")
            .arg(&self.socket)
            .args(["display-message", "-p", "#{pid}"])
            .output()
            .ok()
            .and_then(|o| {
                String::from_utf8_lossy(&o.stdout)
                    .trim()
                    .parse::<i32>()
                    .ok()
            });
        let _ = Command::new("tmux")
            .arg("-S")
            .arg(&self.socket)
            .arg("kill-server")
            .output();
        let deadline = Instant::now() + Duration::from_secs(10);
        while server.is_some_and(cell_integration::is_running) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

#[test]
fn the_terminal_ui_waits_for_the_cell_shows_it_and_quits_on_q_in_real_time() {
    let iso = Isolation::new("top_tmux");
    let config = shipped_config();
    let exit_file = iso.dir.path().join("top.exit");
    let tmux = Tmux::start(&iso, &top_command(&iso, &config, &[], &exit_file));
    let waiting = tmux.wait_for_pane(&["waiting for the cell"], Duration::from_secs(30));
    assert!(waiting.contains(&iso.prefix), "{waiting}");

    let (mut cell, _) = start_paced_cell(&iso, &config);
    cell.wait_for(Duration::from_secs(60), "HA", |l| {
        l.contains(" -> HA").then_some(())
    });
    let pane = tmux.wait_for_pane(
        &[
            "robot/state",
            "vision/screws",
            "asks for",
            "clock: simulated",
        ],
        Duration::from_secs(30),
    );
    println!("{pane}");
    let mode_line = pane.lines().find(|l| l.contains("│mode ")).unwrap();
    assert!(
        ["Halt", "HA", "SA", "CT"]
            .iter()
            .any(|m| mode_line.contains(&format!("│mode {m} "))),
        "{mode_line}"
    );
    for s in shared_types::streams::STREAMS {
        assert!(pane.contains(s.name), "{} missing:\n{pane}", s.name);
    }
    tmux.run(&["send-keys", "-t", "top", "q"]);
    let deadline = Instant::now() + Duration::from_secs(10);
    let code = loop {
        match std::fs::read_to_string(&exit_file) {
            Ok(code) if code.ends_with('\n') => break code,
            _ => {}
        }
        assert!(Instant::now() < deadline, "cell top did not exit on q");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(code.trim(), "0", "cell top's exit status");
    drop(cell);
}

/// `cell top ARGS` as one shell command line for tmux, writing its exit status to `exit_file`.
fn top_command(iso: &Isolation, config: &Path, extra: &[&str], exit_file: &Path) -> String {
    let mut top = vec![bin("cell").display().to_string(), "top".into()];
    top.extend(iso.cell_args(config));
    top.extend(extra.iter().map(|s| s.to_string()));
    format!(
        "{}; echo $? > {}",
        top.iter()
            .map(|a| format!("'{a}'"))
            .collect::<Vec<_>>()
            .join(" "),
        exit_file.display()
    )
}

#[test]
fn r_then_y_rearms_a_latched_cell_once_its_inputs_are_healthy_in_real_time() {
    let iso = Isolation::new("top_rearm");
    let config = shipped_config();
    let (mut cell, camera) = start_paced_cell(&iso, &config);
    let exit_file = iso.dir.path().join("top.exit");
    let command = top_command(&iso, &config, &["--allow-rearm"], &exit_file);
    let tmux = Tmux::start(&iso, &command);
    cell.wait_for(Duration::from_secs(60), "SA", |l| {
        l.contains(" -> SA").then_some(())
    });
    // SAFETY: the camera is a child of our child, started for this test.
    unsafe { libc::kill(camera, libc::SIGKILL) };
    cell.wait_for(Duration::from_secs(60), "the halt", |l| {
        l.contains("FAULT HALT: VisionStale").then_some(())
    });
    cell.wait_for(Duration::from_secs(60), "the camera's restart", |l| {
        started_pid(l).filter(|(n, p)| n == "camera" && *p != camera)
    });
    tmux.wait_for_pane(
        &["FAULT HALT LATCHED: VisionStale"],
        Duration::from_secs(30),
    );
    // The restarted camera's images reach vision again before the operator re-arms.
    std::thread::sleep(Duration::from_secs(2));
    tmux.run(&["send-keys", "-t", "top", "r"]);
    let prompt = tmux.wait_for_pane(&["re-arm, clearing VisionStale?"], Duration::from_secs(10));
    println!("{prompt}");
    // The camera is back: no input of the controller is unhealthy.
    assert!(prompt.contains("every input is healthy"), "{prompt}");
    tmux.run(&["send-keys", "-t", "top", "y"]);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let pane = tmux.pane();
        if pane.contains("re-armed: the latch is clear") {
            assert!(pane.contains("no halt latched"), "{pane}");
            break;
        }
        assert!(!pane.contains("re-arm refused"), "{pane}");
        assert!(Instant::now() < deadline, "no re-arm:\n{pane}");
        std::thread::sleep(Duration::from_millis(100));
    }
    cell.wait_for(
        Duration::from_secs(10),
        "the launcher sees the arming",
        |l| l.contains("controller armed").then_some(()),
    );
    tmux.run(&["send-keys", "-t", "top", "q"]);
}
