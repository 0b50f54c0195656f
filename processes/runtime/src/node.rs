//! Nodes: one iceoryx2 node per process, under the cell's own root path and prefix.
//!
//! [`IpcSettings`] decides where the cell's shared state lives: command line first, then the
//! environment (`ROBOTCELL_IOX_ROOT`, `ROBOTCELL_IOX_PREFIX`), then `[ipc]` of cell.toml, then
//! the defaults. Two cells, or two tests, with different settings never see each other.

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::prelude::*;

pub use crate::ipc::{IpcSettings, DEFAULT_PREFIX, DEFAULT_ROOT, ENV_PREFIX, ENV_ROOT};

impl IpcSettings {
    /// The iceoryx2 configuration for these settings.
    pub fn iceoryx_config(&self) -> Result<IoxConfig, NodeCreateError> {
        let mut config = IoxConfig::default();
        let root = Path::new(self.root_path.as_bytes())
            .map_err(|_| NodeCreateError::BadSettings("root path"))?;
        config.global.set_root_path(&root);
        config.global.prefix = FileName::new(self.prefix.as_bytes())
            .map_err(|_| NodeCreateError::BadSettings("prefix"))?;
        Ok(config)
    }
}

/// Why a node could not be created.
#[derive(Debug, thiserror::Error)]
pub enum NodeCreateError {
    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid node name {0:?}")]
    BadName(String),
    /// The root path or prefix is not acceptable to iceoryx2.
    #[error("the {0} is not acceptable to iceoryx2")]
    BadSettings(&'static str),
    /// The root directory could not be created.
    #[error("cannot create the iceoryx2 root {path}: {source}")]
    Root {
        /// The root path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// iceoryx2 refused to create the node.
    #[error("iceoryx2 could not create node {name:?}: {reason}")]
    Iceoryx {
        /// The node name.
        name: String,
        /// iceoryx2's error, as text.
        reason: String,
    },
}

/// The one iceoryx2 node of a process. Ports come from [`crate::ports`].
#[derive(Debug)]
pub struct CellNode {
    pub(crate) node: Node<ipc::Service>,
    pub(crate) settings: IpcSettings,
    name: String,
}

impl CellNode {
    /// Creates the node `name` (e.g. `camera`) under `settings`. Creating a node also cleans
    /// up the resources of dead nodes, so a restarted process needs no manual cleanup.
    pub fn create(name: &str, settings: &IpcSettings) -> Result<CellNode, NodeCreateError> {
        quiet_iceoryx_logs();
        std::fs::create_dir_all(&settings.root_path).map_err(|source| NodeCreateError::Root {
            path: settings.root_path.clone(),
            source,
        })?;
        let config = settings.iceoryx_config()?;
        let node_name = NodeName::new(name).map_err(|_| NodeCreateError::BadName(name.into()))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| NodeCreateError::Iceoryx {
                name: name.into(),
                reason: format!("{e:?}"),
            })?;
        Ok(CellNode {
            node,
            settings: settings.clone(),
            name: name.to_string(),
        })
    }

    /// The node's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The settings it was created with.
    pub fn settings(&self) -> &IpcSettings {
        &self.settings
    }
}

/// iceoryx2 logs at Info by default; the cell wants its warnings only, unless `IOX2_LOG_LEVEL`
/// says otherwise.
fn quiet_iceoryx_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// Removes the shared-memory files of a cell whose processes have all exited: every
/// `/dev/shm` entry named by its prefix followed by iceoryx2's 40-hex-digit config hash. Its
/// root path is the caller's to remove too (NOTES section 4: never one without the other).
/// For tests and one-shot tools with a prefix of their own; never for a running cell.
pub fn remove_shared_memory(settings: &IpcSettings) -> std::io::Result<usize> {
    let mut removed = 0;
    for entry in std::fs::read_dir("/dev/shm")? {
        let name = entry?.file_name();
        let Some(rest) = name
            .to_str()
            .and_then(|n| n.strip_prefix(settings.prefix.as_str()))
        else {
            continue;
        };
        let hashed = rest.len() > 40 && rest.as_bytes()[..40].iter().all(u8::is_ascii_hexdigit);
        if hashed && std::fs::remove_file(std::path::Path::new("/dev/shm").join(&name)).is_ok() {
            removed += 1;
        }
    }
    if std::fs::remove_file(settings.sim_clock_path()).is_ok() {
        removed += 1;
    }
    Ok(removed)
}
