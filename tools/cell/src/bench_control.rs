//! `cell bench control`: the cost of the control path (medians), against its goals
//! (FK + Jacobian at or under 0.4 us, an SA step at or under 5 us).

use anyhow::Result;

/// Arguments of `cell bench control`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell bench control --json\n  cell bench control --iterations 300000"
)]
pub struct BenchControlArgs {
    /// Print one JSON line instead of a table.
    #[arg(long)]
    json: bool,
    /// Calls per stage, split into batches; the report gives the batch medians.
    #[arg(long, default_value_t = 60_000)]
    iterations: usize,
}

/// Runs the benchmark.
pub fn run(args: BenchControlArgs) -> Result<i32> {
    anyhow::ensure!(args.iterations >= 100, "--iterations must be at least 100");
    if cfg!(debug_assertions) {
        eprintln!("cell: warning: a debug build; run the release binary for meaningful figures");
    }
    let r = cell_controller::bench::run(args.iterations);
    if args.json {
        println!(
            "{}",
            serde_json::json!({"fk_jacobian_ns": r.fk_jacobian_ns, "ha_step_ns": r.ha_step_ns,
                "sa_step_ns": r.sa_step_ns, "otg_update_ns": r.otg_update_ns})
        );
    } else {
        println!("FK + Jacobian: {:8.0} ns  (goal <= 400)", r.fk_jacobian_ns);
        println!("HA step:       {:8.0} ns", r.ha_step_ns);
        println!("SA step:       {:8.0} ns  (goal <= 5000)", r.sa_step_ns);
        println!("OTG update:    {:8.0} ns", r.otg_update_ns);
    }
    Ok(0)
}
