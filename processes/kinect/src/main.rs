//! cell-kinect: publishes kinect/skeleton from the sim Kinect or a UDP skeleton bridge.
use anyhow::Context;
use cell_kinect::cli::{Args, Source};
use cell_kinect::sim::{HandTruth, KinectSimSetup, SimFrame, SkeletonSim};
use cell_kinect::{udp, RateLimit};
use cell_runtime::clock::{monotonic_ns, Clock, Ticker};
use cell_runtime::process::Process;
use cell_runtime::sim_clock::Rank;
use cell_runtime::{cli, node::CellNode, notify, ports::Publisher, signals::Shutdown};
use serde_json::json;
use shared_types::{samples::KinectSkeleton, scenario::Scenario, streams};
use std::{net::UdpSocket, process::ExitCode, time::Duration};

/// What the skeletons are made from.
enum Input {
    /// The scenario's hand, seen through the simulated Kinect.
    Sim(Box<Scenario>),
    /// Datagrams of a real Kinect's bridge.
    Udp(UdpSocket),
}

fn main() -> ExitCode {
    cli::process_main::<Args>("cell-kinect", run)
}

fn run(args: Args) -> anyhow::Result<()> {
    let cell = Process::start(&args.cell, "kinect")?;
    let input = match args.source {
        Source::Sim => Input::Sim(Box::new(cli::sim_scenario(args.scenario.as_deref())?.1)),
        Source::Udp => {
            cli::device_needs_realtime(args.cell.clock(), "udp")?;
            Input::Udp(bind(&args.udp_bind)?)
        }
    };
    let mut out = cell
        .node
        .publisher(&streams::KINECT_SKELETON)
        .context("opening kinect/skeleton")?;
    let bound = match &input {
        Input::Udp(socket) => socket.local_addr().ok().map(|a| a.to_string()),
        Input::Sim(_) => None,
    };
    notify::announce_ready(json!({"source": format!("{:?}", args.source), "udp": bound}));
    let summary = match input {
        Input::Udp(socket) => run_udp(&socket, &mut out, &cell.shutdown)?,
        Input::Sim(s) => {
            let clock = cell.join_clock(Rank::Kinect, &[])?;
            run_sim(
                &cell.node,
                &s,
                &mut out,
                &cell.shutdown,
                clock,
                args.stuck_on_sigusr1,
            )?
        }
    };
    cell.stopped(Some(summary));
    Ok(())
}

fn bind(addr: &str) -> anyhow::Result<UdpSocket> {
    let socket = UdpSocket::bind(addr).with_context(|| format!("cannot bind UDP {addr}"))?;
    socket.set_read_timeout(Some(Duration::from_millis(100)))?;
    Ok(socket)
}

fn run_udp(
    socket: &UdpSocket,
    out: &mut Publisher<KinectSkeleton>,
    stop: &Shutdown,
) -> anyhow::Result<serde_json::Value> {
    let (mut buf, mut warn) = (
        vec![0u8; udp::MAX_DATAGRAM + 1],
        RateLimit::new(1_000_000_000),
    );
    let (mut published, mut rejected) = (0u64, 0u64);
    while stop.requested().is_none() {
        let Ok(len) = socket.recv(&mut buf) else {
            continue;
        };
        let now = monotonic_ns();
        match udp::parse_datagram(&buf[..len], now) {
            Ok(p) => match out.publish(p.capture_ns, |s| *s = p.skeleton) {
                Ok(_) => published += 1,
                Err(e) => tracing::warn!("kinect/skeleton not sent: {e}"),
            },
            Err(e) => {
                rejected += 1;
                if let Some(held) = warn.allow(now) {
                    tracing::warn!(
                        "datagram rejected: {e} ({held} more rejected since the last warning)"
                    );
                }
            }
        }
    }
    Ok(json!({"published": published, "rejected": rejected}))
}

fn run_sim(
    node: &CellNode,
    s: &Scenario,
    out: &mut Publisher<KinectSkeleton>,
    stop: &Shutdown,
    mut clock: Clock,
    stuck_on_sigusr1: bool,
) -> anyhow::Result<serde_json::Value> {
    let mut stuck = cell_runtime::signals::StuckSwitch::install(stuck_on_sigusr1)?;
    let mut sim = SkeletonSim::new(KinectSimSetup::from_scenario(s))?;
    let mut truth = node
        .every(&streams::WORLD_TRUTH)
        .context("opening world/truth")?;
    let mut timer = Ticker::new(streams::KINECT_SKELETON.spec.period_ns());
    let mut published = 0u64;
    // The skeleton a stuck Kinect repeats, with its capture time.
    let mut held: Option<(KinectSkeleton, u64)> = None;
    while stop.requested().is_none() {
        let now = timer.wait(&mut clock)?.now_ns;
        truth.drain(now, |t| {
            let (time_ns, present) = (t.header.source_time_ns, t.hand_present == 1);
            sim.push_truth(HandTruth {
                time_ns,
                hand: t.hand,
                present,
            });
        });
        let mut skeleton: KinectSkeleton = bytemuck::Zeroable::zeroed();
        let dropped = sim.step(now, &mut skeleton) == SimFrame::Dropped;
        let is_stuck = stuck.stuck();
        if !is_stuck {
            held = None;
        }
        let (skeleton, capture_ns) = match (is_stuck, held) {
            (true, Some(h)) => h,
            _ if dropped => continue,
            (true, None) => *held.insert((skeleton, sim.capture_time(now))),
            (false, _) => (skeleton, sim.capture_time(now)),
        };
        match out.publish(capture_ns, |k| *k = skeleton) {
            Ok(_) => published += 1,
            Err(e) => tracing::warn!("kinect/skeleton not sent: {e}"),
        }
    }
    let c = sim.counters();
    Ok(json!({"published": published, "dropped": c.dropped,
        "untracked": c.untracked, "wrong_tracks": c.wrong_tracks}))
}
