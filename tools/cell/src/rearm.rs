//! `cell rearm`: the operator's reset. Asks the controller to clear its fault latch; the
//! controller honours it only while every input is healthy, and never restarts motion from a
//! restart or a reset on its own (ISO 13850).

use anyhow::{Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::{follow_cell, monotonic_ns, now_ns};
use cell_runtime::node::CellNode;
use shared_types::samples::HaltReason;
use shared_types::streams;
use std::time::Duration;

/// Arguments of `cell rearm`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell rearm --config deploy/config/cell.toml\n  cell rearm --iox-root /run/robotcell/iox/ --timeout 2\n\nA simulated cell running under the same root and prefix is re-armed on its own clock."
)]
pub struct RearmArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// How long to wait for the controller to confirm [s].
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
}

/// Sends one request and reports whether the latch cleared (exit 0) or why not (exit 1).
pub fn run(args: RearmArgs) -> Result<i32> {
    let (_, ipc) = args.cell.load()?;
    // A simulated cell judges the request's age on its own clock.
    follow_cell(args.cell.clock, &ipc)?;
    let node = CellNode::create(&format!("rearm-{}", std::process::id()), &ipc)?;
    let mut status = node
        .latest(&streams::CONTROLLER_STATUS, None)
        .context("opening controller/status")?;
    let mut request = node
        .publisher(&streams::OPERATOR_REARM)
        .context("opening operator/rearm")?;
    let deadline = monotonic_ns() + (args.timeout.max(0.1) * 1e9) as u64;
    // The request names the latch the operator clears: the one the controller reports now.
    let latch = loop {
        status.poll(now_ns());
        if let Some(s) = status.sample() {
            break s.latched();
        }
        if monotonic_ns() >= deadline {
            eprintln!(
                "cell: no controller/status within {} s: is the controller running?",
                args.timeout
            );
            return Ok(1);
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let Some(latch) = latch else {
        println!("not halted: nothing to re-arm");
        return Ok(0);
    };
    eprintln!("cell: re-arming, clearing {latch:?}");
    let sent = now_ns();
    request.publish(sent, |r| r.fill(latch))?;
    let mut last = None;
    while monotonic_ns() < deadline {
        status.poll(now_ns());
        if let Some(s) = status.sample().filter(|s| s.header.source_time_ns > sent) {
            if s.halt_latched == 0 {
                println!("re-armed");
                return Ok(0);
            }
            last = HaltReason::from_wire(s.halt_reason);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    match last {
        Some(reason) => eprintln!(
            "cell: re-arm refused: the controller stays halted ({reason:?}): an input is unhealthy or the arm still moves; fix that and re-arm again"
        ),
        None => eprintln!(
            "cell: no controller/status within {} s: is the controller running?",
            args.timeout
        ),
    }
    Ok(1)
}
