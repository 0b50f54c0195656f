//! The simulated cell runs on world_sim's clock, in lockstep.
//! - Two runs of the experiment give the same summary, `wall` aside, to the last digit (one
//!   of them is the shared run, `cell_integration::shared_run`, that other tests read too).
//! - Pausing every process of the cell three times for 1.5 s, while it runs, changes nothing:
//!   3 of 3, no fault halt, the same summary as an unpaused run.
//! - The other shipped scenarios pass on simulated time (long tier).
//! - A participant that stops reporting is dropped after the stall budget, and the launcher
//!   says so.

use cell_integration::{
    is_running, run_scenario, run_scenario_with, shared_run, shipped_config, shipped_scenario,
    start_scenario, started_pid, Isolation, Proc, ScenarioRun,
};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

const TIMEOUT: Duration = Duration::from_secs(600);

fn assert_clean_sim_run(run: &ScenarioRun) {
    assert_eq!(run.summary["clock"], "sim", "{}", run.summary);
    run.assert_all_touched(3, 2.0);
    assert_eq!(run.fault_halts(), vec![], "{}\n{}", run.summary, run.log);
    assert!(run.status.success(), "{}\n{}", run.status, run.log);
}

#[test]
fn two_runs_of_the_experiment_are_the_same_run() {
    let config = shipped_config();
    let first = shared_run(&shipped_scenario("three_screws"), &config, &["--no-tap"]).run;
    let b = Isolation::new("det_b");
    let second = run_scenario_with(&b, "three_screws", &config, &["--no-tap"], TIMEOUT, |_| {});
    assert_clean_sim_run(&first);
    assert_eq!(
        first.cell_facts(),
        second.cell_facts(),
        "two runs of one scenario differ outside `wall`"
    );
    let wall = &first.summary["wall"];
    eprintln!(
        "simulated {:.2} s in {:.2} s of wall time (x{:.2})",
        first.summary["duration_s"], wall["duration_s"], wall["realtime_factor"]
    );
}

/// The state letter of `/proc/PID/stat` (`T` when stopped), if the process exists.
fn process_state(pid: i32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat[stat.rfind(')')? + 1..].trim_start().chars().next()
}

/// Reads every line the launcher printed before it was stopped.
fn drain(cell: &mut Proc) {
    while cell.next_line(Duration::ZERO).is_some() {}
}

/// Stops (SIGSTOP) every process of the cell at three moments drawn from `seed`, each for
/// 1.5 s, then lets them go on (SIGCONT). Each pause must find every process running, stop
/// each of them (`T` in /proc), and be followed by the cell moving on: a pause that came
/// after the run ended would prove nothing.
fn pause_three_times(cell: &mut Proc, processes: usize, seed: u64) {
    let mut pids = vec![cell.pid()];
    cell.wait_for(Duration::from_secs(60), "every process started", |line| {
        if let Some((_, pid)) = started_pid(line) {
            pids.push(pid);
        }
        (pids.len() == processes + 1).then_some(())
    });
    let mut state = seed | 1;
    let mut draw = || {
        // xorshift64: a moment 0.5-2.5 s after the previous pause.
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        Duration::from_millis(500 + state % 2000)
    };
    for k in 0..3 {
        let gap = draw();
        std::thread::sleep(gap);
        for &pid in &pids {
            assert!(is_running(pid), "pause {k}: pid {pid} is not running");
            // SAFETY: the launcher is our child and the rest are its children, all started
            // for this test; signalled by pid.
            unsafe { libc::kill(pid, libc::SIGSTOP) };
        }
        std::thread::sleep(Duration::from_millis(100));
        for &pid in &pids {
            assert_eq!(
                process_state(pid),
                Some('T'),
                "pause {k}: pid {pid} did not stop"
            );
        }
        drain(cell);
        std::thread::sleep(Duration::from_millis(1400));
        for &pid in &pids {
            // SAFETY: as above.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
        eprintln!("pause {k}: every process stopped for 1.5 s, {gap:?} after the last one");
    }
    // The cell still had work to do after the last pause: it changes mode again.
    cell.wait_for(
        Duration::from_secs(120),
        "a mode change after the last pause (did the run end before it?)",
        |l| l.contains("mode ").then_some(()),
    );
}

#[test]
fn pausing_the_whole_cell_changes_nothing() {
    let paused = Isolation::new("paused");
    let config = shipped_config();
    let processes = cell_runtime::config::load::<shared_types::config::CellConfig>(&config)
        .unwrap()
        .launcher
        .processes
        .len();
    let seed = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    eprintln!("pause moments drawn from seed {seed}");
    let reference = shared_run(&shipped_scenario("three_screws"), &config, &["--no-tap"]).run;
    let run = run_scenario_with(
        &paused,
        "three_screws",
        &config,
        &["--no-tap"],
        TIMEOUT,
        |cell| pause_three_times(cell, processes, seed),
    );
    assert_clean_sim_run(&run);
    assert_eq!(
        run.cell_facts(),
        reference.cell_facts(),
        "the paused run differs from an unpaused one"
    );
}

#[test]
#[ignore = "long tier: two more full scenario runs of behaviour the fast tier covers"]
fn the_noisy_and_the_dim_scenarios_pass_on_simulated_time() {
    for name in ["noisy_kinect", "dim_light"] {
        let iso = Isolation::new(name);
        let run = run_scenario(&iso, name, &shipped_config(), TIMEOUT);
        assert_eq!(run.summary["clock"], "sim", "{name}: {}", run.summary);
        run.assert_all_touched(3, 2.0);
        assert!(run.status.success(), "{name}: {}\n{}", run.status, run.log);
    }
}

#[test]
fn a_participant_that_stops_reporting_is_dropped_and_the_launcher_says_so() {
    let iso = Isolation::new("stall");
    let config = iso.dir.path().join("stall.toml");
    let text = std::fs::read_to_string(shipped_config()).unwrap();
    std::fs::write(
        &config,
        format!("{text}\n[sim]\nstall_timeout_ms = 300.0\n"),
    )
    .unwrap();
    let mut cell = start_scenario(&iso, "three_screws", &config, &["--no-tap"]);
    let vision = cell.wait_for(Duration::from_secs(60), "screw_vision's start", |line| {
        started_pid(line).filter(|(name, _)| name == "screw_vision")
    });
    cell.wait_for(Duration::from_secs(120), "HA", |l| {
        l.contains("-> HA").then_some(())
    });
    // SAFETY: screw_vision is a child of our child, started for this test.
    unsafe { libc::kill(vision.1, libc::SIGSTOP) };
    let line = cell.wait_for(Duration::from_secs(60), "the drop", |l| {
        (l.contains("screw_vision") && l.contains("dropped from the simulated clock"))
            .then(|| l.to_string())
    });
    // SAFETY: as above.
    unsafe { libc::kill(vision.1, libc::SIGCONT) };
    eprintln!("{line}");
}
