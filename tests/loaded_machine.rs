//! A loaded machine. The paper's experiment runs while a CPU-bound process spins
//! beside it (its own test binary, so no other cell shares the machine). The controller's loop
//! statistics must show no fault halt, a 1 kHz rate and overruns under 1 % of the ticks; the
//! hog must really have taken CPU, or the test proves nothing.

use cell_integration::{
    first_fault_halt, retry_once_after_machine_stall, run_scenario_with, shipped_config, Attempt,
    Isolation,
};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// A busy shell loop, killed and reaped by its pid on drop.
struct Hog(Child);

impl Hog {
    fn start() -> Hog {
        Hog(Command::new("sh")
            .args(["-c", "while :; do :; done"])
            .spawn()
            .expect("starting the CPU hog"))
    }

    /// CPU time it has used [s], from /proc/PID/stat (utime + stime).
    fn cpu_s(&self) -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.0.id())).unwrap();
        // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
        let rest = &stat[stat.rfind(')').unwrap() + 2..];
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
        ticks as f64 / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
    }
}

impl Drop for Hog {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// On real time: a hog on simulated time would prove nothing.
#[test]
#[ignore = "long tier: a full real-time run beside a CPU hog"]
fn a_cpu_hog_beside_the_cell_causes_no_fault_halt_in_real_time() {
    retry_once_after_machine_stall("loaded_machine", |k| loaded_run(&format!("loaded{k}")));
}

fn loaded_run(name: &str) -> Attempt<()> {
    let iso = Isolation::new(name);
    let hog = Hog::start();
    let start = Instant::now();
    let run = run_scenario_with(
        &iso,
        "three_screws",
        &shipped_config(),
        &["--clock", "realtime", "--no-tap"],
        Duration::from_secs(600),
        |_| {},
    );
    let (wall, hog_cpu) = (start.elapsed().as_secs_f64(), hog.cpu_s());
    drop(hog);
    let (summary, log) = (&run.summary, &run.log);
    if let Some(halted) = first_fault_halt(summary, start, log) {
        return halted;
    }
    assert_eq!(summary["clock"], "realtime", "{summary}");
    assert!(
        hog_cpu >= 0.25 * wall,
        "the hog used {hog_cpu:.1} s of CPU in {wall:.1} s: the machine was not loaded"
    );
    assert_eq!(
        summary["fault_halts"].as_array().unwrap().len(),
        0,
        "false fault halt under load:\n{summary}\n{log}"
    );
    let rate = summary["controller"]["rate_hz"].as_f64().unwrap();
    assert!((rate - 1000.0).abs() <= 10.0, "rate {rate} Hz\n{summary}");
    let controller = &summary["wall"]["controller"];
    let ticks = summary["duration_s"].as_f64().unwrap() * 1000.0;
    let overruns = controller["overruns"].as_f64().unwrap();
    assert!(
        overruns <= 0.01 * ticks,
        "{overruns} overruns in {ticks} ticks\n{summary}"
    );
    assert_eq!(summary["screws_touched"], 3, "{summary}\n{log}");
    assert_eq!(summary["collisions"], 0, "{summary}\n{log}");
    eprintln!(
        "loaded machine: hog {:.0} % of a CPU; controller {controller}",
        100.0 * hog_cpu / wall
    );
    Attempt::Done(())
}
