//! A node whose process died: `Liveness::list` (monitors) reports it and leaves it for
//! `Liveness::sweep` (the launcher, the cell's processes), which cleans it up.

use cell_runtime::liveness::Liveness;
use cell_runtime::node::{CellNode, IpcSettings};
use std::process::Command;

const CHILD: &str = "ROBOTCELL_TEST_NODE_CHILD";

/// In the child: create a node and die without dropping it, as `kill -9` would leave it.
#[test]
fn child_creates_a_node_and_aborts() {
    let Ok(spec) = std::env::var(CHILD) else {
        return;
    };
    let (root, prefix) = spec.split_once('|').unwrap();
    let node = CellNode::create("doomed", &IpcSettings::new(root, prefix).unwrap()).unwrap();
    std::mem::forget(node);
    std::process::abort();
}

#[test]
fn list_reports_a_dead_node_without_cleaning_it_and_sweep_cleans_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = format!("{}/", dir.path().display());
    let prefix = format!("lv{}_", std::process::id());
    let settings = IpcSettings::new(&root, &prefix).unwrap();
    let status = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_creates_a_node_and_aborts", "--nocapture"])
        .env(CHILD, format!("{root}|{prefix}"))
        .status()
        .unwrap();
    assert!(!status.success(), "the child aborts");

    let liveness = Liveness::new(&settings).unwrap();
    for _ in 0..2 {
        let listed = liveness.list();
        assert!(listed.alive.is_empty(), "{listed:?}");
        assert_eq!(listed.dead.len(), 1, "{listed:?}");
        assert_eq!(listed.dead[0].name, "doomed");
        assert!(!listed.dead[0].cleaned);
    }
    let swept = liveness.sweep();
    assert_eq!(swept.dead.len(), 1, "{swept:?}");
    assert!(swept.dead[0].cleaned);
    assert!(liveness.list().dead.is_empty(), "cleaned up by the sweep");
    let _ = cell_runtime::node::remove_shared_memory(&settings);
}
