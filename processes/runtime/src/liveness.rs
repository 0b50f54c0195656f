//! Liveness: finding nodes whose process died (`kill -9`) and cleaning up after them.
//!
//! iceoryx2 has no background thread: a dead process is noticed only when someone lists the
//! nodes (NOTES section 4). [`Liveness::sweep`] does that, removes the dead node's resources,
//! and so fires the dead-publisher event that wakes [`crate::ports::DataWait`]ers. Call it
//! from a non-RT thread every few tens of milliseconds; a list costs about 160 us.

use crate::node::{CellNode, IpcSettings, NodeCreateError};
pub use crate::procfs::{process_alive, process_stopped};
use iceoryx2::config::Config as IoxConfig;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

/// A node whose process is gone.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadNode {
    /// The node's name (the process name, e.g. `camera`), or `?` if unreadable.
    pub name: String,
    /// The dead process id, or 0 if unreadable.
    pub pid: i32,
    /// Whether its resources were removed.
    pub cleaned: bool,
}

/// A live node, as seen by a sweep.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AliveNode {
    /// The node's name.
    pub name: String,
    /// Its process id.
    pub pid: i32,
}

/// What one sweep saw.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Sweep {
    /// Nodes alive now.
    pub alive: Vec<AliveNode>,
    /// Nodes found dead (and cleaned up) by this sweep.
    pub dead: Vec<DeadNode>,
}

impl Sweep {
    /// True if a live node of that name exists.
    pub fn is_alive(&self, name: &str) -> bool {
        self.alive.iter().any(|n| n.name == name)
    }
}

/// Lists the nodes of one cell (one root path and prefix).
#[derive(Debug, Clone)]
pub struct Liveness {
    config: IoxConfig,
}

impl Liveness {
    /// A sweeper for the cell under `settings`.
    pub fn new(settings: &IpcSettings) -> Result<Liveness, NodeCreateError> {
        Ok(Liveness {
            config: settings.iceoryx_config()?,
        })
    }

    /// A sweeper for the cell a node belongs to.
    pub fn of(node: &CellNode) -> Result<Liveness, NodeCreateError> {
        Liveness::new(node.settings())
    }

    /// Lists every node, cleaning up the dead ones. Allocates: not for the RT thread.
    pub fn sweep(&self) -> Sweep {
        self.list_nodes(true)
    }

    /// Lists every node and leaves the dead ones as they are (`cleaned` is false): for
    /// monitors, which must not change the cell they look at.
    pub fn list(&self) -> Sweep {
        self.list_nodes(false)
    }

    fn list_nodes(&self, clean: bool) -> Sweep {
        let mut sweep = Sweep::default();
        let listed = Node::<ipc::Service>::list(&self.config, |state| {
            match state {
                NodeState::Alive(view) => {
                    let (name, pid) = describe(view.details());
                    sweep.alive.push(AliveNode { name, pid });
                }
                NodeState::Dead(view) => {
                    let (name, pid) = describe(view.details());
                    let cleaned = clean && view.try_remove_stale_resources().is_ok();
                    sweep.dead.push(DeadNode { name, pid, cleaned });
                }
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
            }
            CallbackProgression::Continue
        });
        if let Err(e) = listed {
            tracing::warn!("listing iceoryx2 nodes failed: {e:?}");
        }
        sweep
    }
}

fn describe(details: &Option<iceoryx2::node::NodeDetails>) -> (String, i32) {
    match details {
        Some(d) => (d.name().as_str().to_string(), d.process_id().value()),
        None => ("?".to_string(), 0),
    }
}

#[cfg(test)]
mod process_tests {
    #[test]
    fn this_process_is_alive_and_a_reaped_child_is_not() {
        assert!(super::process_alive(std::process::id() as i32));
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id() as i32;
        child.wait().unwrap();
        assert!(!super::process_alive(pid));
        assert!(!super::process_alive(0));
    }

    #[test]
    fn a_stopped_child_is_alive_and_stopped_until_it_continues() {
        let mut child = std::process::Command::new("sleep")
            .arg("30")
            .spawn()
            .unwrap();
        let pid = child.id() as i32;
        let waited = |want: bool| {
            (0..200).any(|_| {
                std::thread::sleep(std::time::Duration::from_millis(5));
                super::process_stopped(pid) == want
            })
        };
        assert!(!super::process_stopped(pid));
        // SAFETY: signalling the child this test started.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        assert!(waited(true) && super::process_alive(pid));
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
        assert!(waited(false));
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(!super::process_stopped(pid));
    }

    #[test]
    fn an_unreaped_child_is_a_zombie_not_alive() {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id() as i32;
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while super::process_alive(pid) && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(!super::process_alive(pid), "a zombie counts as dead");
        child.wait().unwrap();
    }
}
