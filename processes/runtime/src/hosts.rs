//! One cell config split across hosts: each host keeps the processes it runs and gets its own
//! `[bridge]`. `cell bench bridge` and the tests build two "hosts" on one machine this way, and an
//! integrator can start a Kinect PC's config from the cell's.

use shared_types::config::{
    BridgeConfig, BridgeDirection, BridgeRoute, ProcessConfig, ProcessRole,
};

/// The `[[launcher.process]]` name of the bridge a split host's `cell run` starts.
pub const BRIDGE_PROCESS: &str = "bridge";

/// `cell_toml` with only the `[[launcher.process]]` entries named in `processes`, and `bridge`
/// as its `[bridge]` section. A bridge with routes is a process of the host too
/// ([`BRIDGE_PROCESS`], restarted like perception), so the host's `cell run` carries its
/// streams. The result still has to pass `cell check` like any config.
pub fn host_config(
    cell_toml: &str,
    processes: &[&str],
    bridge: &BridgeConfig,
) -> anyhow::Result<String> {
    let mut config: toml::Table = toml::from_str(cell_toml)?;
    let list = config
        .get_mut("launcher")
        .and_then(|l| l.get_mut("process"))
        .and_then(|p| p.as_array_mut())
        .ok_or_else(|| anyhow::anyhow!("the config has no [[launcher.process]] list to split"))?;
    list.retain(|p| {
        p.get("name")
            .and_then(|n| n.as_str())
            .is_some_and(|n| processes.contains(&n))
    });
    let kept: Vec<_> = list
        .iter()
        .filter_map(|p| p.get("name")?.as_str())
        .collect();
    if let Some(missing) = processes.iter().find(|p| !kept.contains(p)) {
        anyhow::bail!("the config has no [[launcher.process]] named {missing:?}");
    }
    if !bridge.routes.is_empty() {
        list.push(toml::Value::try_from(ProcessConfig {
            name: BRIDGE_PROCESS.into(),
            binary: "cell-bridge".into(),
            args: Vec::new(),
            role: ProcessRole::Perception,
            takes_scenario: false,
        })?);
    }
    config.insert("bridge".into(), toml::Value::try_from(bridge)?);
    Ok(toml::to_string(&config)?)
}

/// A TCP port on 127.0.0.1 that nobody listens on now.
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// The bridges of two hosts on one machine (`cell bench bridge`, the tests): `a` listens on
/// `a_port` and carries `a_routes`; `b` listens on `b_port`, connects to `a`, and carries the
/// same streams the other way.
pub struct BridgePair {
    /// The listening side's `[bridge]`.
    pub a: BridgeConfig,
    /// The connecting side's `[bridge]`.
    pub b: BridgeConfig,
    /// Where `a` listens.
    pub a_port: u16,
    /// Where `b` listens.
    pub b_port: u16,
}

impl BridgePair {
    /// Both on free loopback ports.
    pub fn new(a_routes: Vec<BridgeRoute>) -> std::io::Result<BridgePair> {
        let (a_port, b_port) = (free_loopback_port()?, free_loopback_port()?);
        let b_routes = a_routes
            .iter()
            .map(|r| {
                let direction = match r.direction {
                    BridgeDirection::Export => BridgeDirection::Import,
                    BridgeDirection::Import => BridgeDirection::Export,
                };
                BridgeRoute {
                    direction,
                    ..r.clone()
                }
            })
            .collect();
        let a = BridgeConfig {
            listen: vec![format!("tcp/127.0.0.1:{a_port}")],
            routes: a_routes,
            ..BridgeConfig::default()
        };
        let b = BridgeConfig {
            listen: vec![format!("tcp/127.0.0.1:{b_port}")],
            connect: vec![format!("tcp/127.0.0.1:{a_port}")],
            routes: b_routes,
            ..BridgeConfig::default()
        };
        Ok(BridgePair {
            a,
            b,
            a_port,
            b_port,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::config::{BridgeDirection, BridgeRoute};

    const CELL: &str = r#"
[cell]
name = "c"
[[launcher.process]]
name = "kinect"
[[launcher.process]]
name = "controller"
"#;

    #[test]
    fn a_host_keeps_its_processes_and_gets_its_bridge() {
        let bridge = BridgeConfig {
            listen: vec!["tcp/127.0.0.1:7000".into()],
            routes: vec![BridgeRoute::new("kinect/skeleton", BridgeDirection::Export)],
            ..BridgeConfig::default()
        };
        let text = host_config(CELL, &["kinect"], &bridge).unwrap();
        let out: toml::Table = toml::from_str(&text).unwrap();
        let names: Vec<_> = out["launcher"]["process"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap())
            .collect();
        assert_eq!(names, ["kinect", BRIDGE_PROCESS]);
        let back: BridgeConfig = out["bridge"].clone().try_into().unwrap();
        assert_eq!(back, bridge, "{text}");
    }

    #[test]
    fn a_process_the_config_lacks_is_named() {
        let e = host_config(CELL, &["kinect", "camera"], &BridgeConfig::default()).unwrap_err();
        assert!(e.to_string().contains("\"camera\""), "{e}");
    }
}
