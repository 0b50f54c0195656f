//! cell-kinect: publishes kinect/skeleton from the sim Kinect or a UDP skeleton bridge.
use anyhow::Context;
use cell_kinect::cli::{Args, Source};
use cell_kinect::sim::{HandTruth, KinectSimSetup, SimFrame, SkeletonSim};
use cell_kinect::{udp, RateLimit};
use cell_runtime::clock::{monotonic_ns, Clock, Ticker};
use cell_runtime::{node::CellNode, notify, ports::Publisher, signals::Shutdown, sim_clock::Rank};
use clap::Parser;
use serde_json::json;
use shared_types::config::ClockKind;
use shared_types::{samples::KinectSkeleton, scenario::Scenario, streams};
use std::{net::UdpSocket, process::ExitCode, time::Duration};

fn main() -> ExitCode {
    cell_runtime::cli::process_main("cell-kinect", || run(Args::parse()))
}

fn run(args: Args) -> anyhow::Result<()> {
    let (_config, ipc) = args.cell.load()?;
    let scenario: Option<Scenario> = args
        .scenario
        .as_deref()
        .map(cell_runtime::config::load)
        .transpose()?;
    if args.source == Source::Udp && args.cell.clock() == ClockKind::Sim {
        anyhow::bail!("--source udp bridges a real Kinect: it runs on --clock realtime only");
    }
    let socket = match args.source {
        Source::Udp => Some(bind(&args.udp_bind)?),
        Source::Sim => None,
    };
    let node = CellNode::create("kinect", &ipc)?;
    let mut out = node
        .publisher(&streams::KINECT_SKELETON)
        .context("opening kinect/skeleton")?;
    let shutdown = Shutdown::install()?;
    notify::ready();
    let bound = socket
        .as_ref()
        .and_then(|s| s.local_addr().ok())
        .map(|a| a.to_string());
    println!(
        "{}",
        json!({"event": "ready", "source": format!("{:?}", args.source), "udp": bound})
    );
    let summary = match (socket, scenario) {
        (Some(socket), _) => run_udp(&socket, &mut out, &shutdown)?,
        (None, Some(s)) => {
            let clock = Clock::join(args.cell.clock(), &ipc, "kinect", Rank::Kinect, &[])?;
            run_sim(&node, &s, &mut out, &shutdown, clock)?
        }
        (None, None) => anyhow::bail!("--source sim needs --scenario"),
    };
    notify::stopping();
    println!("{summary}");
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
    Ok(json!({"event": "summary", "published": published, "rejected": rejected}))
}

fn run_sim(
    node: &CellNode,
    s: &Scenario,
    out: &mut Publisher<KinectSkeleton>,
    stop: &Shutdown,
    mut clock: Clock,
) -> anyhow::Result<serde_json::Value> {
    let mut sim = SkeletonSim::new(KinectSimSetup::from_scenario(s))?;
    let mut truth = node
        .every(&streams::WORLD_TRUTH)
        .context("opening world/truth")?;
    let mut timer = Ticker::new(streams::KINECT_SKELETON.spec.period_ns());
    let mut published = 0u64;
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
        if sim.step(now, &mut skeleton) == SimFrame::Dropped {
            continue;
        }
        match out.publish(sim.capture_time(now), |k| *k = skeleton) {
            Ok(_) => published += 1,
            Err(e) => tracing::warn!("kinect/skeleton not sent: {e}"),
        }
    }
    let c = sim.counters();
    Ok(
        json!({"event": "summary", "published": published, "dropped": c.dropped,
        "untracked": c.untracked, "wrong_tracks": c.wrong_tracks}),
    )
}
