//! `cell rearm`: the operator's reset. Asks the controller to clear its fault latch; the
//! controller honours it only while every input is healthy, and never restarts motion from a
//! restart or a reset on its own (ISO 13850).

use anyhow::{Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::monotonic_ns;
use cell_runtime::node::CellNode;
use shared_types::samples::HaltReason;
use shared_types::streams;
use std::time::Duration;

/// Arguments of `cell rearm`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell rearm --config deploy/config/cell.toml\n  cell rearm --iox-root /run/robotcell/iox/ --timeout 2"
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
    let node = CellNode::create(&format!("rearm-{}", std::process::id()), &ipc)?;
    let mut status = node
        .latest(&streams::CONTROLLER_STATUS, None)
        .context("opening controller/status")?;
    let mut request = node
        .publisher(&streams::OPERATOR_REARM)
        .context("opening operator/rearm")?;
    let deadline = monotonic_ns() + (args.timeout.max(0.1) * 1e9) as u64;
    let sent = monotonic_ns();
    request.publish(sent, |r| {
        r.requester_pid = std::process::id();
        r.reserved = 0;
    })?;
    let mut last = None;
    while monotonic_ns() < deadline {
        status.poll(monotonic_ns());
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
            "cell: re-arm refused: the controller stays halted ({reason:?}); fix that input first"
        ),
        None => eprintln!(
            "cell: no controller/status within {} s: is the controller running?",
            args.timeout
        ),
    }
    Ok(1)
}
