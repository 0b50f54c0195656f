//! `cell run` supervises like systemd: a killed perception process restarts while the
//! controller-role process lives on; SIGTERM stops and reaps every child; a SIGKILLed
//! launcher leaves no orphan.

use cell_integration::{bin, event, is_running, workspace, Isolation, Proc};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(60);

fn started(line: &str, name: &str) -> Option<i32> {
    let rest = line.split(&format!("started {name} (pid ")).nth(1)?;
    rest.trim_end_matches(')').parse().ok()
}

fn launch(iso: &Isolation) -> Proc {
    let mut args = vec!["run".to_string()];
    args.extend(iso.cell_args(&workspace().join("tests/fixtures/probe_cell.toml")));
    Proc::start(&bin("cell"), &args)
}

fn wait_gone(pid: i32) {
    let deadline = Instant::now() + LONG;
    while is_running(pid) {
        assert!(Instant::now() < deadline, "pid {pid} still running");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn perception_restarts_the_controller_lives_on_and_sigterm_reaps_all() {
    let iso = Isolation::new("launch");
    let mut cell = launch(&iso);
    let watch = cell.wait_for(LONG, "watch start", |l| started(l, "probe-watch"));
    let publisher = cell.wait_for(LONG, "publisher start", |l| started(l, "probe-publisher"));
    cell.wait_for(LONG, "frames", |l| {
        event(l, "progress").filter(|v| v["received"].as_u64() > Some(5))
    });

    // SAFETY: the publisher is a child of our child, started for this test.
    unsafe { libc::kill(publisher, libc::SIGKILL) };
    cell.wait_for(LONG, "restart notice", |l| {
        l.contains("probe-publisher exited (signal 9); restarting")
            .then_some(())
    });
    let again = cell.wait_for(LONG, "publisher restart", |l| started(l, "probe-publisher"));
    assert_ne!(again, publisher);
    cell.wait_for(LONG, "frames resuming", |l| event(l, "resumed"));
    assert!(
        is_running(watch),
        "the controller-role process must outlive perception"
    );

    cell.signal(libc::SIGTERM);
    let status = cell.wait_exit(LONG);
    cell.rest();
    assert!(
        status.success(),
        "cell run exited with {status}:\n{}",
        cell.seen.join("\n")
    );
    assert!(
        cell.seen
            .iter()
            .any(|l| l.contains("stopped probe-watch (exit code")),
        "{}",
        cell.seen.join("\n")
    );
    assert!(!is_running(watch) && !is_running(again));
}

#[test]
fn a_sigkilled_launcher_leaves_no_orphan() {
    let iso = Isolation::new("orphan");
    let mut cell = launch(&iso);
    let watch = cell.wait_for(LONG, "watch start", |l| started(l, "probe-watch"));
    let publisher = cell.wait_for(LONG, "publisher start", |l| started(l, "probe-publisher"));
    cell.wait_for(LONG, "frames", |l| event(l, "progress"));
    cell.signal(libc::SIGKILL);
    cell.wait_exit(LONG);
    wait_gone(watch);
    wait_gone(publisher);
}
