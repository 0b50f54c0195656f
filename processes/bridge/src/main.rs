//! cell-bridge: carries the routes of `[bridge]` between this host's iceoryx2 and Zenoh.
//! The logic (wire checks, clock offset, import rules) is in the library; this wires ports.

use anyhow::Context;
use cell_bridge::offset::{OffsetTracker, Probe};
use cell_bridge::route::{ImportRoute, Reports, SamplePort};
use cell_bridge::wire;
use cell_runtime::cli::CellArgs;
use cell_runtime::node::CellNode;
use cell_runtime::ports::{Every, Publisher};
use cell_runtime::{cli, clock::monotonic_ns, notify, signals::Shutdown};
use clap::Parser;
use serde_json::json;
use shared_types::config::{BridgeConfig, BridgeDirection, ClockKind};
use shared_types::samples::Payload;
use shared_types::streams::{self, Stream, StreamSpec};
use shared_types::validate::SampleError;
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::Wait;

/// Carries streams between this host's shared memory and Zenoh, as `[[bridge.route]]` says.
#[derive(Debug, Parser)]
#[command(
    name = "cell-bridge",
    after_help = "Examples:\n  \
    cell-bridge --config /etc/robotcell/cell.toml   # the routes of its [[bridge.route]]\n  \
    cell-bridge --config deploy/config/cell.toml --iox-prefix cellb_   # another cell on this host"
)]
struct Args {
    /// The cell config (its `[bridge]` section) and the iceoryx2 root and prefix.
    #[command(flatten)]
    cell: CellArgs,
}

/// How often an importing route probes its peer's clock.
const PROBE_PERIOD: Duration = Duration::from_millis(100);
/// A probe answer older than this no longer counts: the peer may be gone [ns].
const PROBE_MAX_AGE_NS: u64 = 1_000_000_000;
/// How long the export loop sleeps when nothing was waiting.
const EXPORT_IDLE: Duration = Duration::from_micros(200);
/// Suffix of the key a route's exporter answers clock probes on.
const CLOCK_SUFFIX: &str = "clock";

fn main() -> ExitCode {
    cli::process_main::<Args>("cell-bridge", run)
}

fn run(args: Args) -> anyhow::Result<()> {
    let (config, ipc) = args.cell.load()?;
    if args.cell.clock() == ClockKind::Sim {
        anyhow::bail!("cell-bridge runs on --clock realtime only: the simulated clock is one machine's lockstep, and a network hop cannot join it");
    }
    if config.bridge.routes.is_empty() {
        anyhow::bail!(
            "{}: [bridge] has no [[bridge.route]]: nothing to carry",
            args.cell.config.display()
        );
    }
    let session = open_session(&config.bridge)?;
    let node = Rc::new(CellNode::create("bridge", &ipc)?);
    let mut routes = Routes::open(&session, &node, &config)?;
    let shutdown = Shutdown::install()?;
    notify::announce_ready(routes.ready_fields(&config.bridge));
    let prober = probe_clocks(&session, &routes.imports, &shutdown);
    routes.carry(&shutdown);
    drop(prober);
    notify::announce_summary(routes.summary());
    drop(routes);
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))?;
    Ok(())
}

/// Every route of `[bridge]`: exports with their clock-probe answerers, and imports.
struct Routes {
    exports: Vec<Export>,
    imports: Vec<Import>,
    answerers: Vec<zenoh::query::Queryable<()>>,
}

impl Routes {
    fn open(
        session: &zenoh::Session,
        node: &Rc<CellNode>,
        config: &shared_types::config::CellConfig,
    ) -> anyhow::Result<Routes> {
        let bridge = &config.bridge;
        let bound_ns = (bridge.max_clock_uncertainty_ms * 1e6).round() as u64;
        let mut routes = Routes {
            exports: Vec::new(),
            imports: Vec::new(),
            answerers: Vec::new(),
        };
        for (i, route) in bridge.routes.iter().enumerate() {
            let spec =
                streams::find(&route.stream).expect("the config check knows every route's stream");
            let key = route.key_expr(&config.cell.name);
            let what = || {
                format!(
                    "bridge.route[{i}] ({} {:?} {key})",
                    spec.name, route.direction
                )
            };
            match route.direction {
                BridgeDirection::Export => {
                    let export = Export::open(session, node, spec, &key).with_context(what)?;
                    routes.exports.push(export);
                    let answerer = answer_clock_probes(session, &key).with_context(what)?;
                    routes.answerers.push(answerer);
                }
                BridgeDirection::Import => {
                    let import = Import::open(session, node.clone(), spec, &key, bound_ns)
                        .with_context(what)?;
                    routes.imports.push(import);
                }
            }
        }
        Ok(routes)
    }

    fn ready_fields(&self, bridge: &BridgeConfig) -> serde_json::Value {
        json!({
            "listen": bridge.listen, "connect": bridge.connect,
            "export": self.exports.iter().map(|e| &e.key).collect::<Vec<_>>(),
            "import": self.imports.iter().map(|i| &i.route.key).collect::<Vec<_>>(),
        })
    }

    /// Moves samples both ways until shutdown, with a report every 5 s.
    fn carry(&mut self, shutdown: &Shutdown) {
        let mut next_report = monotonic_ns();
        let mut reports = Reports::default();
        while shutdown.requested().is_none() {
            let mut moved = 0;
            for e in &mut self.exports {
                moved += e.port.forward(&e.publisher);
            }
            for i in &mut self.imports {
                moved += i.drain();
            }
            if monotonic_ns() >= next_report {
                report(&mut reports, &self.imports, monotonic_ns());
                notify::watchdog();
                next_report = monotonic_ns() + 5_000_000_000;
            }
            if moved == 0 {
                std::thread::sleep(EXPORT_IDLE);
            }
        }
    }

    fn summary(&self) -> serde_json::Value {
        let exported: BTreeMap<_, _> = self
            .exports
            .iter()
            .map(|e| (e.key.clone(), e.port.sent()))
            .collect();
        let imported: BTreeMap<_, _> = self
            .imports
            .iter()
            .map(|i| (i.route.key.clone(), i.route.summary(i.estimate())))
            .collect();
        json!({"exported": exported, "imported": imported})
    }
}

/// Opens the Zenoh session: peer mode, no multicast scouting, the config's endpoints only.
fn open_session(bridge: &BridgeConfig) -> anyhow::Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("Zenoh config {key} = {value}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(
        &mut c,
        "listen/endpoints",
        serde_json::to_string(&bridge.listen)?,
    )?;
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&bridge.connect)?,
    )?;
    // Peers come and go (a Kinect PC reboots): keep retrying, never give up at start-up.
    set(&mut c, "connect/exit_on_failure", "false".into())?;
    set(&mut c, "listen/exit_on_failure", "true".into())?;
    zenoh::open(c).wait().map_err(|e| {
        anyhow::anyhow!(
            "cannot open the Zenoh session (listen on {:?}: is the port taken?): {e}",
            bridge.listen
        )
    })
}

/// A typed every-sample reader whose samples go out as raw bytes.
trait ExportPort {
    /// Puts every waiting sample on `publisher`; how many.
    fn forward(&mut self, publisher: &zenoh::pubsub::Publisher<'static>) -> usize;
    fn sent(&self) -> u64;
}

struct TypedExport<T: Payload> {
    reader: Every<T>,
    attachment: String,
    sent: u64,
    failed: u64,
}

impl<T: Payload> ExportPort for TypedExport<T> {
    fn forward(&mut self, publisher: &zenoh::pubsub::Publisher<'static>) -> usize {
        let (attachment, sent, failed) = (&self.attachment, &mut self.sent, &mut self.failed);
        self.reader.drain(cell_runtime::clock::now_ns(), |s| {
            match publisher
                .put(bytemuck::bytes_of(s))
                .attachment(attachment.as_bytes())
                .wait()
            {
                Ok(()) => *sent += 1,
                Err(e) => {
                    *failed += 1;
                    tracing::warn!("{}: not sent to Zenoh: {e}", publisher.key_expr());
                }
            }
        })
    }
    fn sent(&self) -> u64 {
        self.sent
    }
}

struct Export {
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    port: Box<dyn ExportPort>,
}

impl Export {
    fn open(
        session: &zenoh::Session,
        node: &CellNode,
        spec: &'static StreamSpec,
        key: &str,
    ) -> anyhow::Result<Export> {
        fn typed<T: Payload + 'static>(
            node: &CellNode,
            s: &Stream<T>,
        ) -> anyhow::Result<Box<dyn ExportPort>> {
            let reader = node.every(s)?;
            Ok(Box::new(TypedExport {
                reader,
                attachment: wire::attachment(s.spec),
                sent: 0,
                failed: 0,
            }))
        }
        let mut port = None;
        macro_rules! pick {
            ($h:ident) => {
                if port.is_none() && streams::$h.spec.name == spec.name {
                    port = Some(typed(node, &streams::$h)?);
                }
            };
        }
        shared_types::for_each_stream!(pick);
        let publisher = session
            .declare_publisher(key.to_string())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow::anyhow!("Zenoh publisher: {e}"))?;
        Ok(Export {
            key: key.into(),
            publisher,
            port: port.expect("every stream has a typed handle"),
        })
    }
}

/// Answers clock probes of the importers of `key`: this host's clock, 8 bytes LE.
fn answer_clock_probes(
    session: &zenoh::Session,
    key: &str,
) -> anyhow::Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(format!("{key}/{CLOCK_SUFFIX}"))
        .callback(|query| {
            let now = monotonic_ns().to_le_bytes();
            if let Err(e) = query.reply(query.key_expr().clone(), now.to_vec()).wait() {
                tracing::warn!("clock probe not answered: {e}");
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("Zenoh queryable: {e}"))
}

/// A typed publisher that takes raw bytes from the wire.
struct TypedImport<T: Payload> {
    node: Rc<CellNode>,
    stream: &'static Stream<T>,
    publisher: Publisher<T>,
    /// An aligned copy, for bytes the network left unaligned.
    scratch: Box<T>,
}

impl<T: Payload> SamplePort for TypedImport<T> {
    fn validate(&mut self, bytes: &[u8]) -> Result<(), SampleError> {
        match bytemuck::try_from_bytes::<T>(bytes) {
            Ok(payload) => payload.validate(),
            Err(_) => {
                bytemuck::bytes_of_mut(&mut *self.scratch).copy_from_slice(bytes);
                self.scratch.validate()
            }
        }
    }
    fn publish(&mut self, bytes: &[u8], source_time_ns: u64) -> Result<(), String> {
        let sent = self.publisher.publish_imported(source_time_ns, |s| {
            bytemuck::bytes_of_mut(s).copy_from_slice(bytes)
        });
        sent.map(|_| ()).map_err(|e| e.to_string())
    }
    fn reopen(&mut self) -> Result<(), String> {
        self.publisher = self
            .node
            .publisher(self.stream)
            .map_err(|e| e.to_string())?;
        Ok(())
    }
}

/// One import route: its rules ([`ImportRoute`]), its Zenoh subscriber and its publisher.
/// iceoryx2's ports stay on the main thread; Zenoh's receive threads only queue samples, and
/// the probe thread only touches the offset.
struct Import {
    route: ImportRoute,
    port: Box<dyn SamplePort>,
    subscriber: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
    offset: Arc<Mutex<OffsetTracker>>,
}

impl Import {
    fn open(
        session: &zenoh::Session,
        node: Rc<CellNode>,
        spec: &'static StreamSpec,
        key: &str,
        bound_ns: u64,
    ) -> anyhow::Result<Import> {
        fn typed<T: Payload + 'static>(
            node: &Rc<CellNode>,
            stream: &'static Stream<T>,
        ) -> anyhow::Result<Box<dyn SamplePort>> {
            Ok(Box::new(TypedImport {
                node: node.clone(),
                stream,
                publisher: node.publisher(stream)?,
                scratch: bytemuck::zeroed_box(),
            }))
        }
        let mut port = None;
        macro_rules! pick {
            ($h:ident) => {
                if port.is_none() && streams::$h.spec.name == spec.name {
                    port = Some(typed(&node, &streams::$h)?);
                }
            };
        }
        shared_types::for_each_stream!(pick);
        let subscriber = session
            .declare_subscriber(key.to_string())
            .wait()
            .map_err(|e| anyhow::anyhow!("Zenoh subscriber: {e}"))?;
        Ok(Import {
            route: ImportRoute::new(key, spec, bound_ns),
            port: port.expect("every stream has a typed handle"),
            subscriber,
            offset: Arc::default(),
        })
    }

    fn estimate(&self) -> Option<cell_bridge::offset::Estimate> {
        let offset = self.offset.lock().ok()?;
        offset.estimate(monotonic_ns(), PROBE_MAX_AGE_NS)
    }

    /// Takes every queued sample through the route's rules; how many were queued.
    fn drain(&mut self) -> usize {
        let mut n = 0;
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            n += 1;
            let bytes = sample.payload().to_bytes();
            let attachment = sample.attachment().map(|a| a.to_bytes());
            let estimate = self.estimate();
            let now = monotonic_ns();
            let port = self.port.as_mut();
            self.route
                .take(port, attachment.as_deref(), &bytes, estimate, now);
        }
        n
    }
}

/// Logs each import route's counters, clock offset and round trip ([`Reports`] says at
/// which level).
fn report(reports: &mut Reports, imports: &[Import], now_ns: u64) {
    let states = imports
        .iter()
        .map(|i| i.route.report_state(i.estimate()))
        .collect();
    let info = reports.at_info(states, now_ns);
    for i in imports {
        let line = i.route.describe(i.estimate());
        match info {
            true => tracing::info!("{}: {line}", i.route.key),
            false => tracing::debug!("{}: {line}", i.route.key),
        }
    }
}

/// Probes each import route's peer clock every [`PROBE_PERIOD`] until shutdown.
fn probe_clocks(session: &zenoh::Session, imports: &[Import], stop: &Shutdown) -> ProbeThread {
    let routes: Vec<_> = imports
        .iter()
        .map(|i| (format!("{}/{CLOCK_SUFFIX}", i.route.key), i.offset.clone()))
        .collect();
    let (session, stop) = (session.clone(), stop.clone());
    let handle = std::thread::spawn(move || {
        while stop.requested().is_none() {
            for (key, state) in &routes {
                let sent_ns = monotonic_ns();
                let Ok(replies) = session.get(key.as_str()).timeout(PROBE_PERIOD).wait() else {
                    continue;
                };
                while let Ok(reply) = replies.recv() {
                    let received_ns = monotonic_ns();
                    let Ok(sample) = reply.result() else { continue };
                    let Ok(peer) = <[u8; 8]>::try_from(sample.payload().to_bytes().as_ref()) else {
                        continue;
                    };
                    if let Ok(mut offset) = state.lock() {
                        offset.add(Probe {
                            sent_ns,
                            peer_ns: u64::from_le_bytes(peer),
                            received_ns,
                        });
                    }
                }
            }
            std::thread::sleep(PROBE_PERIOD);
        }
    });
    ProbeThread(Some(handle))
}

struct ProbeThread(Option<std::thread::JoinHandle<()>>);

impl Drop for ProbeThread {
    fn drop(&mut self) {
        if let Some(h) = self.0.take() {
            let _ = h.join();
        }
    }
}
