//! `[cell]` and `[ipc]`: which cell this is, and where its shared state lives.

use super::*;

/// `[cell]`: which cell this is.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CellSection {
    /// A name for logs and recordings.
    pub name: String,
}

/// `[ipc]`: where this cell's iceoryx2 state lives. The command line and the environment
/// (`ROBOTCELL_IOX_ROOT`, `ROBOTCELL_IOX_PREFIX`) override it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IpcConfig {
    /// Absolute directory of the iceoryx2 root (node and service files).
    pub root_path: String,
    /// Prefix of every shared-memory file, so two cells on one machine never collide.
    pub prefix: String,
}

/// Longest iceoryx2 prefix we accept (it becomes part of file names in /dev/shm).
pub const MAX_PREFIX_LEN: usize = 32;

impl CheckConfig for IpcConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        check_ipc_root(&join(key, "root_path"), &self.root_path)?;
        check_ipc_prefix(&join(key, "prefix"), &self.prefix)
    }
}

/// Checks an iceoryx2 root path: absolute, no `..`, at most 200 bytes.
pub fn check_ipc_root(key: &str, root: &str) -> Result<(), ConfigError> {
    if !root.starts_with('/') || root.split('/').any(|c| c == "..") || root.len() > 200 {
        return Err(ConfigError::new(
            key,
            format!("{root:?} must be an absolute path without '..'"),
        ));
    }
    Ok(())
}

/// Checks an iceoryx2 prefix: 1 to 32 of `[A-Za-z0-9_-]`.
pub fn check_ipc_prefix(key: &str, prefix: &str) -> Result<(), ConfigError> {
    let ok = (1..=MAX_PREFIX_LEN).contains(&prefix.len())
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if !ok {
        return Err(ConfigError::new(
            key,
            format!("{prefix:?} must be 1 to 32 of [A-Za-z0-9_-]"),
        ));
    }
    Ok(())
}
