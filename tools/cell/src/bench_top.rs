//! `cell bench top`: what watching a cell costs it. Runs the scenario on real time without
//! and with `cell top` attached (its sampling loop at the display's refresh, printing JSON
//! instead of drawing), in one invocation on one machine, and prints the controller's
//! wake-up p99, overruns and compute p99 side by side.

use crate::own_cell::OwnCell;
use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::Stdio;

/// Arguments of `cell bench top`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell bench top --json\n  cell bench top --duration 60 --runs 3\n\nEach run is real time: budget about 2 x runs x duration seconds."
)]
pub struct BenchTopArgs {
    /// The scenario each run plays (on real time).
    #[arg(long, default_value = "deploy/scenarios/three_screws.toml")]
    scenario: PathBuf,
    /// The cell config.
    #[arg(long, default_value = "deploy/config/cell.toml")]
    config: PathBuf,
    /// Seconds of each run.
    #[arg(long, default_value_t = 30.0)]
    duration: f64,
    /// Runs of each variant (without, with `cell top`).
    #[arg(long, default_value_t = 1)]
    runs: usize,
    /// `cell top`'s refresh period [ms].
    #[arg(long, default_value_t = 100)]
    interval_ms: u64,
    /// Print one JSON line.
    #[arg(long)]
    json: bool,
}

/// One run: the controller's loop figures from the run's summary, and how many snapshots
/// the monitor took.
fn one_run(args: &BenchTopArgs, with_top: bool, k: usize) -> Result<Value> {
    let cell = OwnCell::new(&format!("bt{k}_{}_", with_top as u8))?;
    let out = tempfile::tempdir()?;
    let mut run = cell.command_on("run", &args.config, "realtime")?;
    run.arg("--scenario")
        .arg(&args.scenario)
        .arg("--out")
        .arg(out.path())
        .args(["--no-tap", "--duration", &args.duration.to_string()])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(out.path().join("run.log"))?);
    let mut child = run.spawn().context("starting cell run")?;
    let top = match with_top {
        false => None,
        true => {
            let mut top = cell.command_on("top", &args.config, "realtime")?;
            top.args(["--json", "--interval-ms", &args.interval_ms.to_string()])
                .stdout(Stdio::piped())
                .stderr(Stdio::null());
            let mut top = top.spawn().context("starting cell top")?;
            let lines = BufReader::new(top.stdout.take().expect("piped"));
            // Snapshots taken after the cell was picked up.
            let counter = std::thread::spawn(move || {
                lines
                    .lines()
                    .map_while(Result::ok)
                    .filter(|l| l.contains("\"waiting\":false"))
                    .count()
            });
            Some((top, counter))
        }
    };
    let status = child.wait()?;
    let snapshots = match top {
        Some((mut top, counter)) => {
            let cpu_s = cpu_seconds(top.id());
            // Our own child, by its handle.
            let _ = top.kill();
            let _ = top.wait();
            Some((counter.join().unwrap_or(0), cpu_s))
        }
        None => None,
    };
    cell.remove_shared_memory()?;
    let log = std::fs::read_to_string(out.path().join("run.log")).unwrap_or_default();
    let summary: Value = std::fs::read_to_string(out.path().join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .with_context(|| format!("cell run ({status}) left no summary:\n{log}"))?;
    let c = &summary["wall"]["controller"];
    Ok(json!({
        "wakeup_p99_us": c["wakeup_p99_us"],
        "overruns": c["overruns"],
        "compute_p99_us": c["step_p99_us"],
        "fault_halts": summary["fault_halts"],
        "top_snapshots": snapshots.map(|(n, _)| n),
        "top_cpu_s": snapshots.and_then(|(_, cpu)| cpu),
    }))
}

/// User plus system CPU time of process `pid` so far [s], from /proc.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf only reads a system constant.
    let per_second = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / per_second)
}

fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    crate::stats::percentile(&v, 0.5)
}

/// Runs both variants, alternating, and prints the figures.
pub fn run(args: BenchTopArgs) -> Result<i32> {
    if args.runs == 0 || args.duration <= 0.0 {
        bail!("--runs must be at least 1 and --duration positive");
    }
    let mut runs: [Vec<Value>; 2] = [Vec::new(), Vec::new()];
    for k in 0..args.runs {
        for (i, with_top) in [false, true].into_iter().enumerate() {
            eprintln!(
                "bench top: run {}/{} {} cell top ({} s of real time)",
                k + 1,
                args.runs,
                if with_top { "with" } else { "without" },
                args.duration
            );
            runs[i].push(one_run(&args, with_top, k)?);
        }
    }
    let variant = |v: &[Value]| {
        let field = |name: &str| median(v.iter().filter_map(|r| r[name].as_f64()));
        json!({
            "wakeup_p99_us": field("wakeup_p99_us"),
            "overruns": field("overruns"),
            "compute_p99_us": field("compute_p99_us"),
            "runs": v,
        })
    };
    let (without, with) = (variant(&runs[0]), variant(&runs[1]));
    let ratio = |name: &str| {
        with[name].as_f64().unwrap_or(f64::NAN) / without[name].as_f64().unwrap_or(f64::NAN)
    };
    let report = json!({
        "scenario": args.scenario.display().to_string(),
        "clock": "realtime",
        "duration_s": args.duration,
        "interval_ms": args.interval_ms,
        "without_top": without,
        "with_top": with,
        "wakeup_p99_ratio": ratio("wakeup_p99_us"),
        "compute_p99_ratio": ratio("compute_p99_us"),
        "top_cpu_share": median(with["runs"].as_array().into_iter().flatten()
            .filter_map(|r| r["top_cpu_s"].as_f64())) / args.duration,
    });
    if args.json {
        println!("{report}");
    } else {
        for (name, v) in [("without cell top", &without), ("with cell top", &with)] {
            println!(
                "{name:>17}: wake-up p99 < {} us, overruns {}, compute p99 {:.1} us (medians of {} runs)",
                v["wakeup_p99_us"],
                v["overruns"],
                v["compute_p99_us"].as_f64().unwrap_or(f64::NAN),
                args.runs
            );
        }
    }
    Ok(0)
}
