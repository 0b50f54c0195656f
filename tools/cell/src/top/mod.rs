//! `cell top`: a live monitor of a running cell in the terminal. It attaches as a
//! read-only subscriber in the tool slots the stream table reserves, on the cell's own clock,
//! and shows every stream's liveness, rate and age against its budget, the controller and
//! its latch, the screw table and the cell's processes.

mod model;
mod ui;
mod watch;

use anyhow::{Context, Result};
use cell_runtime::cli::CellArgs;
use cell_runtime::clock::{follow_cell, monotonic_ns, now_ns, running_sim_clock};
use cell_runtime::liveness::Liveness;
use cell_runtime::node::IpcSettings;
use cell_runtime::signals::Shutdown;
use model::Snapshot;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use shared_types::config::CellConfig;
use std::time::Duration;
use ui::UiState;
use watch::{CellWatch, WINDOW_NS};

/// Arguments of `cell top`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Examples:\n  cell top                                   # the cell of deploy/config/cell.toml\n  cell top --iox-root /tmp/rc/iox/ --iox-prefix rc_\n  cell top --once --json                     # one snapshot for scripts, after 1 s of cell time\n  cell top --json --interval-ms 500          # a snapshot per line, no terminal UI\n  cell top --allow-rearm                     # `r` asks for a re-arm, as `cell rearm` does\n\nKeys: q quits, p pauses the display, r re-arms (with --allow-rearm; y confirms).\nA simulated cell is watched on its simulated clock; the header says which clock."
)]
pub struct TopArgs {
    #[command(flatten)]
    cell: CellArgs,
    /// Print one snapshot and exit: the screen as text, or JSON with --json. The monitor
    /// watches one second of cell time first, so rates cover a whole window.
    #[arg(long)]
    once: bool,
    /// Print snapshots as JSON, one per line, instead of drawing the terminal UI.
    #[arg(long)]
    json: bool,
    /// Refresh period [ms of wall time]. The default drains every stream before its buffer
    /// can fill (the shortest, 128 samples at 1 kHz, lasts 128 ms).
    #[arg(long, default_value_t = 100)]
    interval_ms: u64,
    /// With --once: how long to wait for the cell to appear before giving up [s].
    #[arg(long, default_value_t = 30.0)]
    wait: f64,
    /// Let `r` ask the controller to clear its fault latch.
    #[arg(long)]
    allow_rearm: bool,
}

/// Runs the monitor; exit 0 on `q`, a signal or a printed snapshot, 2 when `--once` found
/// no cell.
pub fn run(args: TopArgs) -> Result<i32> {
    let (config, ipc) = args.cell.load()?;
    anyhow::ensure!(args.interval_ms > 0, "--interval-ms must be at least 1 ms");
    let shutdown = Shutdown::install()?;
    let mut monitor = Monitor {
        args: &args,
        config,
        ipc,
        watch: None,
    };
    if args.once {
        return monitor.once();
    }
    if args.json {
        return monitor.json_lines(&shutdown);
    }
    let mut terminal = ratatui::init();
    let result = monitor.terminal_ui(&mut terminal, &shutdown);
    ratatui::restore();
    result
}

struct Monitor<'a> {
    args: &'a TopArgs,
    config: CellConfig,
    ipc: IpcSettings,
    watch: Option<CellWatch>,
}

impl Monitor<'_> {
    /// Attaches once a node runs under the prefix; until then the snapshot says "waiting".
    fn poll(&mut self) -> Result<Snapshot> {
        if self.watch.is_none() {
            let nodes = Liveness::new(&self.ipc)?.list();
            if nodes.alive.is_empty() {
                return Ok(Snapshot::waiting(&self.ipc.root_path, &self.ipc.prefix));
            }
            follow_cell(self.args.cell.clock, &self.ipc).context("joining the cell's clock")?;
            self.watch = Some(CellWatch::attach(
                self.config.clone(),
                self.ipc.clone(),
                self.args.allow_rearm,
            )?);
        }
        let watch = self.watch.as_mut().expect("attached above");
        if watch.clock_stopped() && new_sim_cell(&self.ipc) {
            // A process lives on one simulated clock; a new run has a new one.
            restart_self(!self.args.once && !self.args.json)?;
        }
        watch.poll();
        Ok(watch.snapshot())
    }

    fn once(&mut self) -> Result<i32> {
        let deadline = monotonic_ns() + (self.args.wait.max(0.0) * 1e9) as u64;
        let mut snapshot = self.poll()?;
        while snapshot.waiting && monotonic_ns() < deadline {
            std::thread::sleep(Duration::from_millis(50));
            snapshot = self.poll()?;
        }
        if snapshot.waiting {
            eprintln!(
                "cell top: no cell runs under prefix '{}' in root '{}' (waited {} s)",
                self.ipc.prefix, self.ipc.root_path, self.args.wait
            );
            self.print(&snapshot)?;
            return Ok(2);
        }
        // One window of cell time, so every rate covers it; a stopped clock ends it early.
        let start = now_ns();
        let wall_limit = monotonic_ns() + 10 * WINDOW_NS + deadline.saturating_sub(monotonic_ns());
        while now_ns() < start + WINDOW_NS && monotonic_ns() < wall_limit {
            std::thread::sleep(Duration::from_millis(20));
            snapshot = self.poll()?;
            if snapshot.clock.stopped {
                break;
            }
        }
        self.print(&snapshot)?;
        Ok(0)
    }

    fn print(&self, snapshot: &Snapshot) -> Result<()> {
        match self.args.json {
            true => println!("{}", serde_json::to_string(snapshot)?),
            false => println!("{}", ui::as_text(snapshot, &UiState::default())?),
        }
        Ok(())
    }

    fn json_lines(&mut self, shutdown: &Shutdown) -> Result<i32> {
        while shutdown.requested().is_none() {
            let snapshot = self.poll()?;
            println!("{}", serde_json::to_string(&snapshot)?);
            std::thread::sleep(Duration::from_millis(self.args.interval_ms));
        }
        Ok(0)
    }

    fn terminal_ui(
        &mut self,
        terminal: &mut ratatui::DefaultTerminal,
        shutdown: &Shutdown,
    ) -> Result<i32> {
        let mut ui = UiState {
            allow_rearm: self.args.allow_rearm,
            ..UiState::default()
        };
        let mut shown = self.poll()?;
        let mut asked: Option<u64> = None;
        while shutdown.requested().is_none() {
            let snapshot = self.poll()?;
            if let (Some(refused_before), Some(c)) = (asked, &snapshot.controller) {
                ui.message = match (&c.halt_latched, c.refused_rearms > refused_before) {
                    (None, _) => Some("re-armed: the latch is clear".into()),
                    (Some(_), true) => Some(format!("re-arm refused: {}", c.last_refusal)),
                    (Some(_), false) => ui.message.take(),
                };
                if c.halt_latched.is_none() || c.refused_rearms > refused_before {
                    asked = None;
                }
            }
            if !ui.paused {
                shown = snapshot;
            }
            terminal.draw(|frame| ui::draw(frame, &shown, &ui))?;
            if !event::poll(Duration::from_millis(self.args.interval_ms))? {
                continue;
            }
            let Event::Key(key) = event::read()? else {
                continue;
            };
            if key.kind != KeyEventKind::Press {
                continue;
            }
            match key.code {
                KeyCode::Char('q') | KeyCode::Esc => break,
                KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => break,
                KeyCode::Char('p') => ui.paused = !ui.paused,
                KeyCode::Char('r') => ui.confirm_rearm_or_say_why(&shown),
                KeyCode::Char('y') if ui.confirm_rearm.is_some() => {
                    ui.confirm_rearm = None;
                    let watch = self.watch.as_mut().expect("a latch was shown");
                    ui.message = Some(match watch.request_rearm()? {
                        Some(latch) => {
                            asked = shown.controller.as_ref().map(|c| c.refused_rearms);
                            format!(
                                "re-arm requested, clearing {latch:?}; waiting for the controller"
                            )
                        }
                        None => "not halted any more: nothing to re-arm".into(),
                    });
                }
                KeyCode::Char('n') if ui.confirm_rearm.is_some() => {
                    ui.confirm_rearm = None;
                    ui.message = Some("re-arm cancelled".into());
                }
                _ => {}
            }
        }
        Ok(0)
    }
}

impl UiState {
    /// `r`: opens the confirmation line, or says why not.
    fn confirm_rearm_or_say_why(&mut self, snapshot: &Snapshot) {
        let latch = snapshot
            .controller
            .as_ref()
            .and_then(|c| c.halt_latched.clone());
        match (self.allow_rearm, latch) {
            (false, _) => {
                self.message = Some("re-arming is off: start cell top with --allow-rearm".into())
            }
            (true, None) => self.message = Some("not halted: nothing to re-arm".into()),
            (true, Some(latch)) => {
                self.message = None;
                self.confirm_rearm = Some((latch, snapshot.unhealthy_inputs()));
            }
        }
    }
}

/// A simulated clock with a live owner other than the one this process follows.
fn new_sim_cell(ipc: &IpcSettings) -> bool {
    let followed = cell_runtime::clock::simulated().map(|c| c.owner_pid());
    running_sim_clock(ipc).is_some_and(|c| c.owner_pid() != 0 && Some(c.owner_pid()) != followed)
}

/// Runs this command again in this process, to follow a new simulated clock.
fn restart_self(terminal_ui: bool) -> Result<()> {
    use std::os::unix::process::CommandExt;
    if terminal_ui {
        ratatui::restore();
    }
    let error = std::process::Command::new(std::env::current_exe()?)
        .args(std::env::args_os().skip(1))
        .exec();
    Err(error).context("re-running cell top for the new cell")
}
