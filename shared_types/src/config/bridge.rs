//! `[bridge]`: the streams `cell-bridge` carries to and from other hosts.

use super::*;

/// `[bridge]`: what `cell-bridge` carries between this host's shared memory and Zenoh
/// for other hosts. Absent, the bridge has nothing to do and the rest of the cell never reads it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Zenoh endpoints the bridge listens on (`tcp/ADDR:PORT`). The default is loopback only:
    /// any other address is there because the config names it.
    pub listen: Vec<String>,
    /// Zenoh endpoints of the peers (or router) it connects to.
    pub connect: Vec<String>,
    /// Largest uncertainty of the clock offset to the exporting peer (half the best round
    /// trip of the last few probes) under which the bridge imports into a stream that can
    /// halt the controller [ms]. Above it, or while no probe came back, such samples are
    /// held back and counted.
    pub max_clock_uncertainty_ms: f64,
    /// `[[bridge.route]]`: one stream each.
    #[serde(rename = "route")]
    pub routes: Vec<BridgeRoute>,
}

/// The Zenoh endpoint a bridge listens on unless its config says otherwise.
pub const BRIDGE_DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            listen: vec![BRIDGE_DEFAULT_LISTEN.into()],
            connect: Vec::new(),
            max_clock_uncertainty_ms: 2.0,
            routes: Vec::new(),
        }
    }
}

/// Which way a route carries a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BridgeDirection {
    /// From this host's shared memory to Zenoh.
    Export,
    /// From Zenoh into this host's shared memory.
    Import,
}

/// `[[bridge.route]]`: one stream of the table, one way.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeRoute {
    /// The stream's name in the table, e.g. `kinect/skeleton`.
    pub stream: String,
    /// Which way.
    pub direction: BridgeDirection,
    /// The Zenoh key expression; default `robotcell/<cell name>/<stream>`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<String>,
}

impl BridgeRoute {
    /// A route on the default key.
    pub fn new(stream: &str, direction: BridgeDirection) -> BridgeRoute {
        BridgeRoute {
            stream: stream.into(),
            direction,
            key: None,
        }
    }

    /// The route's key expression, given the cell's name.
    pub fn key_expr(&self, cell_name: &str) -> String {
        match &self.key {
            Some(k) => k.clone(),
            None => format!("robotcell/{cell_name}/{}", self.stream),
        }
    }
}

/// Why an endpoint string is not one the bridge can use: `tcp/HOST:PORT`, or `tls/HOST:PORT`
/// for a bridge built with its `tls` feature.
pub fn check_bridge_endpoint(key: &str, endpoint: &str) -> Result<(), ConfigError> {
    let addr = endpoint
        .strip_prefix("tcp/")
        .or_else(|| endpoint.strip_prefix("tls/"));
    let Some(addr) = addr else {
        return Err(ConfigError::new(
            key,
            format!("{endpoint:?}: expected tcp/HOST:PORT or tls/HOST:PORT (Zenoh's other transports are not built)"),
        ));
    };
    let port = addr
        .rsplit_once(':')
        .map(|(host, port)| (host, port.parse::<u16>()));
    match port {
        Some((host, Ok(_))) if !host.is_empty() => Ok(()),
        _ => Err(ConfigError::new(
            key,
            format!("{endpoint:?}: expected PROTOCOL/HOST:PORT with a port number"),
        )),
    }
}

impl BridgeConfig {
    /// Checks the bridge against the stream table and the processes this host launches
    /// (`local`): an export needs a local publisher, an import must not have one.
    pub fn check_routes(&self, key: &str, local: &[&str]) -> Result<(), ConfigError> {
        for (i, r) in self.routes.iter().enumerate() {
            let rkey = format!("{key}.route[{i}]");
            let Some(spec) = streams::find(&r.stream) else {
                let known: Vec<&str> = streams::STREAMS.iter().map(|s| s.name).collect();
                return Err(ConfigError::new(
                    join(&rkey, "stream"),
                    format!(
                        "{:?}: no such stream; known: {}",
                        r.stream,
                        known.join(", ")
                    ),
                ));
            };
            let published_here = local.contains(&spec.publisher);
            match r.direction {
                BridgeDirection::Export if !published_here => {
                    return Err(ConfigError::new(
                        rkey,
                        format!("exports {} but its publisher, {}, is not among this host's [[launcher.process]] entries", spec.name, spec.publisher),
                    ))
                }
                BridgeDirection::Import if published_here => {
                    return Err(ConfigError::new(
                        rkey,
                        format!("imports {} but this host's {} publishes it too; two publishers would interleave", spec.name, spec.publisher),
                    ))
                }
                _ => {}
            }
            if let Some(k) = &r.key {
                let bad = k.is_empty()
                    || k.starts_with('/')
                    || k.ends_with('/')
                    || k.contains(['*', '$', '?', '#', ' ', '\\'])
                    || k.contains("//");
                if bad {
                    return Err(ConfigError::new(
                        join(&rkey, "key"),
                        format!(
                            "{k:?}: not a plain Zenoh key (chunks joined by '/', no wildcards)"
                        ),
                    ));
                }
            }
            if self.routes[..i].iter().any(|o| o.stream == r.stream) {
                return Err(ConfigError::new(
                    join(&rkey, "stream"),
                    format!("{} has a route already", r.stream),
                ));
            }
        }
        Ok(())
    }
}

impl CheckConfig for BridgeConfig {
    fn check(&self, key: &str) -> Result<(), ConfigError> {
        for (i, e) in self.listen.iter().enumerate() {
            check_bridge_endpoint(&format!("{key}.listen[{i}]"), e)?;
        }
        for (i, e) in self.connect.iter().enumerate() {
            check_bridge_endpoint(&format!("{key}.connect[{i}]"), e)?;
        }
        check_number(
            &join(key, "max_clock_uncertainty_ms"),
            self.max_clock_uncertainty_ms,
            0.01,
            1000.0,
        )
    }
}
