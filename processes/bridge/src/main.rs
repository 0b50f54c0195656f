//! cell-bridge: carries the routes of `[bridge]` between this host's iceoryx2 and Zenoh.
//! The logic (wire checks, clock offset, import rules) is in the library; this wires ports.

use anyhow::Context;
use cell_bridge::import::local_source_time;
use cell_bridge::offset::{OffsetTracker, Probe};
use cell_bridge::wire;
use cell_runtime::cli::CellArgs;
use cell_runtime::node::CellNode;
use cell_runtime::ports::{Every, PublishError, Publisher};
use cell_runtime::{cli, clock::monotonic_ns, notify, signals::Shutdown};
use clap::Parser;
use serde_json::json;
use shared_types::config::{BridgeConfig, BridgeDirection, ClockKind};
use shared_types::samples::Payload;
use shared_types::streams::{self, Stream, StreamSpec};
use shared_types::validate::SampleError;
use std::collections::BTreeMap;
use std::process::ExitCode;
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
    let bridge = &config.bridge;
    if bridge.routes.is_empty() {
        anyhow::bail!(
            "{}: [bridge] has no [[bridge.route]]: nothing to carry",
            args.cell.config.display()
        );
    }
    let session = open_session(bridge)?;
    let node = CellNode::create("bridge", &ipc)?;
    let bound_ns = (bridge.max_clock_uncertainty_ms * 1e6).round() as u64;
    let mut exports = Vec::new();
    let mut imports = Vec::new();
    let mut answerers = Vec::new();
    for (i, route) in bridge.routes.iter().enumerate() {
        let spec =
            streams::find(&route.stream).expect("the config check knows every route's stream");
        let key = route.key_expr(&config.cell.name);
        let what = format!(
            "bridge.route[{i}] ({} {:?} {key})",
            spec.name, route.direction
        );
        match route.direction {
            BridgeDirection::Export => {
                exports
                    .push(Export::open(&session, &node, spec, &key).with_context(|| what.clone())?);
                answerers.push(answer_clock_probes(&session, &key).with_context(|| what.clone())?);
            }
            BridgeDirection::Import => {
                imports.push(
                    Import::open(&session, &node, spec, &key, bound_ns)
                        .with_context(|| what.clone())?,
                );
            }
        }
    }
    let shutdown = Shutdown::install()?;
    notify::announce_ready(json!({
        "listen": bridge.listen, "connect": bridge.connect,
        "export": exports.iter().map(|e| &e.key).collect::<Vec<_>>(),
        "import": imports.iter().map(|i| &i.key).collect::<Vec<_>>(),
    }));
    let prober = probe_clocks(&session, &imports, &shutdown);
    let mut next_report = monotonic_ns();
    let mut reports = Reports::default();
    while shutdown.requested().is_none() {
        let mut moved = 0;
        for e in &mut exports {
            moved += e.port.forward(&e.publisher);
        }
        for i in &mut imports {
            moved += i.drain(&node);
        }
        if monotonic_ns() >= next_report {
            reports.report(&imports, monotonic_ns());
            notify::watchdog();
            next_report = monotonic_ns() + 5_000_000_000;
        }
        if moved == 0 {
            std::thread::sleep(EXPORT_IDLE);
        }
    }
    drop(prober);
    let exported: BTreeMap<_, _> = exports
        .iter()
        .map(|e| (e.key.clone(), e.port.sent()))
        .collect();
    let imported: BTreeMap<_, _> = imports
        .iter()
        .map(|i| (i.key.clone(), i.summary()))
        .collect();
    notify::announce_summary(json!({"exported": exported, "imported": imported}));
    drop(answerers);
    session
        .close()
        .wait()
        .map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))?;
    Ok(())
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
trait ImportPort {
    /// Whether the bytes hold a valid payload (finite, in range), before anything is sent.
    fn validate(&mut self, bytes: &[u8]) -> Result<(), SampleError>;
    fn publish(&mut self, bytes: &[u8], source_time_ns: u64) -> Result<u64, PublishError>;
}

struct TypedImport<T: Payload> {
    publisher: Publisher<T>,
    /// An aligned copy, for bytes the network left unaligned.
    scratch: Box<T>,
}

impl<T: Payload> ImportPort for TypedImport<T> {
    fn validate(&mut self, bytes: &[u8]) -> Result<(), SampleError> {
        match bytemuck::try_from_bytes::<T>(bytes) {
            Ok(payload) => payload.validate(),
            Err(_) => {
                bytemuck::bytes_of_mut(&mut *self.scratch).copy_from_slice(bytes);
                self.scratch.validate()
            }
        }
    }
    fn publish(&mut self, bytes: &[u8], source_time_ns: u64) -> Result<u64, PublishError> {
        self.publisher.publish_imported(source_time_ns, |s| {
            bytemuck::bytes_of_mut(s).copy_from_slice(bytes)
        })
    }
}

/// Opens the typed publisher of one import route.
type OpenPort = fn(&CellNode) -> anyhow::Result<Box<dyn ImportPort>>;

/// What one import route has seen.
#[derive(Default)]
struct ImportCounters {
    imported: u64,
    refused: BTreeMap<&'static str, u64>,
    held: BTreeMap<&'static str, u64>,
    invalid: u64,
    /// Times the peer's publisher started again (its sequence went back).
    peer_restarts: u64,
    last_warning_ns: u64,
}

impl ImportCounters {
    /// At most one warning a second per route.
    fn warn(&mut self, key: &str, what: &dyn std::fmt::Display) {
        let now = monotonic_ns();
        if now.saturating_sub(self.last_warning_ns) >= 1_000_000_000 {
            self.last_warning_ns = now;
            tracing::warn!("{key}: sample refused: {what} (counted; at most one warning a second)");
        }
    }
}

/// One import route. iceoryx2's ports stay on the main thread; Zenoh's receive threads only
/// queue samples, and the probe thread only touches the offset.
struct Import {
    key: String,
    spec: &'static StreamSpec,
    bound_ns: u64,
    port: Box<dyn ImportPort>,
    /// Opens `port` again: a new publisher, which readers see as a restart.
    open_port: OpenPort,
    /// The sequence of the last sample taken from the peer.
    last_sequence: Option<u64>,
    subscriber: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
    offset: Arc<Mutex<OffsetTracker>>,
    counters: ImportCounters,
}

impl Import {
    fn open(
        session: &zenoh::Session,
        node: &CellNode,
        spec: &'static StreamSpec,
        key: &str,
        bound_ns: u64,
    ) -> anyhow::Result<Import> {
        fn typed<T: Payload + 'static>(
            node: &CellNode,
            s: &Stream<T>,
        ) -> anyhow::Result<Box<dyn ImportPort>> {
            Ok(Box::new(TypedImport {
                publisher: node.publisher(s)?,
                scratch: bytemuck::zeroed_box(),
            }))
        }
        let mut open_port: Option<OpenPort> = None;
        macro_rules! pick {
            ($h:ident) => {
                if open_port.is_none() && streams::$h.spec.name == spec.name {
                    open_port = Some(|node| typed(node, &streams::$h));
                }
            };
        }
        shared_types::for_each_stream!(pick);
        let open_port = open_port.expect("every stream has a typed handle");
        let subscriber = session
            .declare_subscriber(key.to_string())
            .wait()
            .map_err(|e| anyhow::anyhow!("Zenoh subscriber: {e}"))?;
        Ok(Import {
            key: key.into(),
            spec,
            bound_ns,
            port: open_port(node)?,
            open_port,
            last_sequence: None,
            subscriber,
            offset: Arc::default(),
            counters: ImportCounters::default(),
        })
    }

    fn estimate(&self) -> Option<cell_bridge::offset::Estimate> {
        let offset = self.offset.lock().ok()?;
        offset.estimate(monotonic_ns(), PROBE_MAX_AGE_NS)
    }

    /// Publishes every queued sample that passes; how many were queued.
    fn drain(&mut self, node: &CellNode) -> usize {
        let mut n = 0;
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            n += 1;
            let bytes = sample.payload().to_bytes();
            let attachment = sample.attachment().map(|a| a.to_bytes());
            let c = &mut self.counters;
            let header = match wire::check(self.spec, attachment.as_deref(), &bytes) {
                Ok(h) => h,
                Err(r) => {
                    *c.refused.entry(r.kind()).or_default() += 1;
                    c.warn(&self.key, &r);
                    continue;
                }
            };
            let estimate = self
                .offset
                .lock()
                .ok()
                .and_then(|o| o.estimate(monotonic_ns(), PROBE_MAX_AGE_NS));
            let source = match local_source_time(self.spec, &header, estimate, self.bound_ns) {
                Ok(t) => t,
                Err(h) => {
                    *c.held.entry(h.kind()).or_default() += 1;
                    c.warn(&self.key, &h);
                    continue;
                }
            };
            if let Err(e) = self.port.validate(&bytes) {
                c.invalid += 1;
                c.warn(&self.key, &e);
                continue;
            }
            if self
                .last_sequence
                .is_some_and(|last| header.sequence <= last)
                && !self.restart_port(node)
            {
                continue;
            }
            self.last_sequence = Some(header.sequence);
            let c = &mut self.counters;
            match self.port.publish(&bytes, source) {
                Ok(_) => c.imported += 1,
                Err(e) => {
                    c.invalid += 1;
                    c.warn(&self.key, &e);
                }
            }
        }
        n
    }

    /// The peer's publisher restarted and numbers from 0 again. Readers here refuse a sequence
    /// that goes back from one publisher, so this host's publisher starts again too: readers
    /// see a new publisher, as they would after a local restart. False when it cannot be opened.
    fn restart_port(&mut self, node: &CellNode) -> bool {
        self.counters.peer_restarts += 1;
        tracing::info!(
            "{}: the peer's publisher started again; so does this host's",
            self.key
        );
        match (self.open_port)(node) {
            Ok(port) => {
                self.port = port;
                true
            }
            Err(e) => {
                self.counters.invalid += 1;
                self.counters.warn(&self.key, &e);
                false
            }
        }
    }

    /// The report line: counters, then the clock estimate.
    fn describe(&self) -> String {
        let (c, e) = (&self.counters, self.estimate());
        let refused: u64 = c.refused.values().sum();
        let held: u64 = c.held.values().sum();
        let clock = e.map_or("no clock estimate yet".to_string(), |e| {
            format!(
                "offset {:.1} us, round trip {:.1} us",
                e.offset_ns as f64 / 1e3,
                e.round_trip_ns as f64 / 1e3
            )
        });
        format!(
            "imported {}, refused {refused}, held back {held}, invalid {}, peer restarts {}; {clock}",
            c.imported, c.invalid, c.peer_restarts
        )
    }

    fn summary(&self) -> serde_json::Value {
        let (c, e) = (&self.counters, self.estimate());
        json!({
            "imported": c.imported, "refused": c.refused, "held_back": c.held,
            "invalid": c.invalid, "peer_restarts": c.peer_restarts,
            "clock_offset_ns": e.map(|e| e.offset_ns), "round_trip_ns": e.map(|e| e.round_trip_ns),
        })
    }
}

/// Probes each import route's peer clock every [`PROBE_PERIOD`] until shutdown.
fn probe_clocks(session: &zenoh::Session, imports: &[Import], stop: &Shutdown) -> ProbeThread {
    let routes: Vec<_> = imports
        .iter()
        .map(|i| (format!("{}/{CLOCK_SUFFIX}", i.key), i.offset.clone()))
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

/// What the last report of each import route said, so that the next one logs at INFO only
/// when something changed (a refusal, a bad sample, a peer restart, the clock estimate coming
/// or going) and at least once a minute; at DEBUG otherwise.
#[derive(Default)]
struct Reports {
    last: Vec<(u64, u64, u64, bool)>,
    last_info_ns: Option<u64>,
}

impl Reports {
    const HEARTBEAT_NS: u64 = 60_000_000_000;

    /// Logs each import route's counters, clock offset and round trip.
    fn report(&mut self, imports: &[Import], now_ns: u64) {
        let now: Vec<_> = imports
            .iter()
            .map(|i| {
                let c = &i.counters;
                let refused = c.refused.values().sum::<u64>() + c.held.values().sum::<u64>();
                (refused, c.invalid, c.peer_restarts, i.estimate().is_some())
            })
            .collect();
        let changed = now != self.last;
        let heartbeat = self
            .last_info_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= Self::HEARTBEAT_NS);
        self.last = now;
        if changed || heartbeat {
            self.last_info_ns = Some(now_ns);
        }
        for i in imports {
            let line = i.describe();
            match changed || heartbeat {
                true => tracing::info!("{}: {line}", i.key),
                false => tracing::debug!("{}: {line}", i.key),
            }
        }
    }
}
