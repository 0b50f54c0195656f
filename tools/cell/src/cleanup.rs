//! `cell cleanup`: removes a stopped cell's shared memory: every /dev/shm file of its prefix
//! (iceoryx2's services, and the prefix's node counter, `<prefix><hash>_node.<version>.global_mgmt`,
//! which iceoryx2 keeps past every node by design) and the simulated clock's segment. It
//! first sweeps the cell's nodes (which removes what dead ones left) and refuses while any
//! node lives. robotcell-cleanup.service runs it before the cell starts and after it stops.

use anyhow::Result;
use cell_runtime::cli::CellArgs;
use cell_runtime::liveness::Liveness;

/// Arguments of `cell cleanup`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Example:\n  cell cleanup --config /etc/robotcell/cell.toml --iox-root /run/robotcell/iox/\n\nExits 1 and removes nothing while a process of the cell still runs (it names them)."
)]
pub struct CleanupArgs {
    #[command(flatten)]
    cell: CellArgs,
}

/// Sweeps, then removes the prefix's files if no node lives.
pub fn run(args: CleanupArgs) -> Result<i32> {
    let (_, ipc) = args.cell.load()?;
    let sweep = Liveness::new(&ipc)?.sweep();
    for dead in &sweep.dead {
        let what = if dead.cleaned {
            "removed what it left"
        } else {
            "could not remove what it left"
        };
        println!("dead node {} (pid {}): {what}", dead.name, dead.pid);
    }
    if !sweep.alive.is_empty() {
        let alive: Vec<String> = sweep
            .alive
            .iter()
            .map(|n| format!("{} (pid {})", n.name, n.pid))
            .collect();
        eprintln!(
            "cell cleanup: the cell of prefix {} still runs: {}; nothing removed",
            ipc.prefix,
            alive.join(", ")
        );
        return Ok(1);
    }
    let removed = cell_runtime::node::remove_shared_memory(&ipc)?;
    println!("{}", removed_message(removed, &ipc.prefix));
    Ok(0)
}

/// What a clean-up of the cell's shared memory says it did.
pub fn removed_message(removed: usize, prefix: &str) -> String {
    let files = cell_runtime::log::plural(removed, "shared-memory file");
    format!("removed {files} of prefix {prefix}")
}
