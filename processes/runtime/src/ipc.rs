//! Where one cell's shared state lives: the iceoryx2 root and prefix, and the simulated
//! clock's segment. Command line first, then the environment (`ROBOTCELL_IOX_ROOT`,
//! `ROBOTCELL_IOX_PREFIX`), then `[ipc]` of cell.toml, then the defaults. Two cells, or two
//! tests, with different settings never see each other.

use shared_types::config::{check_ipc_prefix, check_ipc_root, ConfigError, IpcConfig};
use std::path::PathBuf;

/// Environment variable that overrides the iceoryx2 root path.
pub const ENV_ROOT: &str = "ROBOTCELL_IOX_ROOT";
/// Environment variable that overrides the iceoryx2 prefix.
pub const ENV_PREFIX: &str = "ROBOTCELL_IOX_PREFIX";
/// Root path when nothing else says.
pub const DEFAULT_ROOT: &str = "/tmp/robotcell/";
/// Prefix when nothing else says.
pub const DEFAULT_PREFIX: &str = "rc_";

/// Where one cell's iceoryx2 state lives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcSettings {
    /// Root directory of node and service files, ending in `/`.
    pub root_path: String,
    /// Prefix of every shared-memory file.
    pub prefix: String,
}

impl IpcSettings {
    /// Resolves command line > environment > config > defaults, and checks the result.
    pub fn resolve(
        cli_root: Option<&str>,
        cli_prefix: Option<&str>,
        config: Option<&IpcConfig>,
    ) -> Result<IpcSettings, ConfigError> {
        let env_root = std::env::var(ENV_ROOT).ok();
        let env_prefix = std::env::var(ENV_PREFIX).ok();
        let root = cli_root
            .map(str::to_string)
            .or(env_root)
            .or_else(|| config.map(|c| c.root_path.clone()))
            .unwrap_or_else(|| DEFAULT_ROOT.to_string());
        let prefix = cli_prefix
            .map(str::to_string)
            .or(env_prefix)
            .or_else(|| config.map(|c| c.prefix.clone()))
            .unwrap_or_else(|| DEFAULT_PREFIX.to_string());
        IpcSettings::new(&root, &prefix)
    }

    /// Checked settings from explicit values.
    pub fn new(root_path: &str, prefix: &str) -> Result<IpcSettings, ConfigError> {
        check_ipc_root("ipc.root_path", root_path)?;
        check_ipc_prefix("ipc.prefix", prefix)?;
        let mut root_path = root_path.to_string();
        if !root_path.ends_with('/') {
            root_path.push('/');
        }
        Ok(IpcSettings {
            root_path,
            prefix: prefix.to_string(),
        })
    }

    /// The simulated clock's segment of this cell: in /dev/shm, named by the cell's prefix.
    pub fn sim_clock_path(&self) -> PathBuf {
        PathBuf::from(format!("/dev/shm/{}sim_clock", self.prefix))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_settings_are_checked_and_normalised() {
        let s = IpcSettings::new("/tmp/rc-test", "t_1").unwrap();
        assert_eq!(s.root_path, "/tmp/rc-test/");
        assert!(IpcSettings::new("tmp", "p").is_err());
        assert_eq!(
            IpcSettings::new("/tmp/x", "a b").unwrap_err().key,
            "ipc.prefix"
        );
    }

    #[test]
    fn the_command_line_wins_over_the_config() {
        let config = IpcConfig {
            root_path: "/run/robotcell/iox/".into(),
            prefix: "cell_".into(),
        };
        let s = IpcSettings::resolve(Some("/tmp/cli/"), Some("cli_"), Some(&config)).unwrap();
        assert_eq!(s, IpcSettings::new("/tmp/cli/", "cli_").unwrap());
    }
}
