//! Scenario runs that several tests assert on. On simulated time a run is deterministic, so a
//! run of one scenario, config and argument list by one set of binaries is made once and kept
//! beside those binaries (under target/); every test (in any test binary, at the same time or later)
//! that asks for it reads that run's summary, log and recording. A file lock makes the first
//! asker run it while the others wait.

use crate::{bin_dir, run_scenario_file, Isolation, ScenarioRun};
use std::hash::{Hash, Hasher};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant, UNIX_EPOCH};

/// A shared run: what `cell run` left, and what was in /dev/shm under its prefix after it.
pub struct SharedRun {
    pub run: ScenarioRun,
    /// The run's `--out` folder (summary.json, cell.mcap when the tap was on).
    pub out: PathBuf,
    /// The shared-memory files left under the run's prefix once it had exited.
    pub shm_left: Vec<String>,
}

/// What the run depends on: the scenario and config files' text, the arguments, and every
/// binary of the cell by size and modification time (a rebuild makes a new run).
fn key(scenario: &Path, config: &Path, extra: &[&str]) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    std::fs::read(scenario).unwrap().hash(&mut h);
    std::fs::read(config).unwrap().hash(&mut h);
    extra.hash(&mut h);
    let mut binaries: Vec<_> = std::fs::read_dir(bin_dir())
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with("cell"))
        .filter_map(|e| {
            let meta = e.metadata().ok()?;
            let modified = meta.modified().ok()?.duration_since(UNIX_EPOCH).ok()?;
            meta.is_file()
                .then(|| (e.file_name(), meta.len(), modified.as_nanos()))
        })
        .collect();
    binaries.sort();
    binaries.hash(&mut h);
    h.finish()
}

/// Holds an exclusive `flock` on a file until dropped (closing the file releases it).
pub(crate) struct Lock {
    _file: std::fs::File,
}

impl Lock {
    pub(crate) fn take(path: &Path) -> Lock {
        let file = std::fs::File::create(path).unwrap();
        // SAFETY: flock on a file descriptor this struct owns.
        let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) };
        assert_eq!(r, 0, "flock {}", path.display());
        Lock { _file: file }
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// The run of `cell run --scenario SCENARIO --config CONFIG EXTRA...` on simulated time: made
/// by the first test that asks, read back by the others.
pub fn shared_run(scenario: &Path, config: &Path, extra: &[&str]) -> SharedRun {
    assert!(
        !extra.iter().any(|a| a.contains("realtime")),
        "only runs on simulated time are deterministic enough to share"
    );
    let name = scenario.file_stem().unwrap().to_string_lossy().to_string();
    // Beside the binaries that made them (target/checked/shared-runs under `make test`).
    let root = bin_dir().join("shared-runs");
    std::fs::create_dir_all(&root).unwrap();
    let dir = root.join(format!("{name}-{:016x}", key(scenario, config, extra)));
    let _lock = Lock::take(&dir.with_extension("lock"));
    let out = dir.join("out");
    let done = dir.join("status");
    if !done.is_file() {
        let start = Instant::now();
        let iso = Isolation::new(&format!("shared_{name}"));
        let run = run_scenario_file(
            &iso,
            scenario,
            config,
            extra,
            Duration::from_secs(600),
            |_| {},
        );
        let shm_left = iso.shm_files();
        let _ = std::fs::remove_dir_all(&dir);
        copy_dir(&iso.dir.path().join("out"), &out);
        std::fs::write(dir.join("log.txt"), &run.log).unwrap();
        std::fs::write(dir.join("shm_left.txt"), shm_left.join("\n")).unwrap();
        // Written last: a run cut short leaves no status, and the next asker runs it again.
        std::fs::write(&done, run.status.into_raw().to_string()).unwrap();
        let _ = writeln!(
            std::io::stderr(),
            "shared run {name} {extra:?}: made in {:.1} s, kept in {}",
            start.elapsed().as_secs_f64(),
            dir.display()
        );
    } else {
        let _ = writeln!(
            std::io::stderr(),
            "shared run {name} {extra:?}: read back from {}",
            dir.display()
        );
    }
    let raw: i32 = std::fs::read_to_string(&done)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let shm = std::fs::read_to_string(dir.join("shm_left.txt")).unwrap();
    SharedRun {
        run: ScenarioRun {
            summary: serde_json::from_str(&summary).unwrap(),
            log: std::fs::read_to_string(dir.join("log.txt")).unwrap(),
            status: ExitStatus::from_raw(raw),
        },
        out,
        shm_left: shm.lines().map(str::to_string).collect(),
    }
}

/// The arguments of the recorded three_screws run that several tests read: the tap on, and
/// every process logging JSON lines (which the log tests parse).
pub const RECORDED_THREE_SCREWS: &[&str] = &["--log-format", "json"];

/// The shared three_screws run on the shipped config, recorder on, JSON logs.
pub fn recorded_three_screws() -> SharedRun {
    shared_run(
        &crate::shipped_scenario("three_screws"),
        &crate::shipped_config(),
        RECORDED_THREE_SCREWS,
    )
}
