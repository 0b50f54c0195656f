//! What the controller's port tests share: an iceoryx2 root and prefix of their own.

use cell_runtime::node::IpcSettings;

/// A test's own iceoryx2 root and prefix. Declared before the test's nodes, it outlives them
/// and then removes the test's shared-memory files, even when the test fails.
pub struct Isolated {
    /// The settings to create nodes with.
    pub ipc: IpcSettings,
    _dir: tempfile::TempDir,
}

impl Isolated {
    /// A fresh root and a prefix `TAG<pid>_`.
    pub fn new(tag: &str) -> Isolated {
        let dir = tempfile::tempdir().unwrap();
        let prefix = format!("{tag}{}_", std::process::id());
        let ipc = IpcSettings::new(dir.path().to_str().unwrap(), &prefix).unwrap();
        Isolated { ipc, _dir: dir }
    }
}

impl Drop for Isolated {
    fn drop(&mut self) {
        let _ = cell_runtime::node::remove_shared_memory(&self.ipc);
    }
}
