//! A Debian 12 tree booted by systemd-nspawn, with the cell's Debian package installed: the
//! cell under a real systemd. The bootstrapped tree is made once (debootstrap, under a lock)
//! and kept in `target/nspawn/`; each test boots a copy of it, and apt's downloads are kept
//! beside it, so only the first run fetches packages.

use crate::workspace;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What this machine lacks to boot a container: root, systemd-nspawn, debootstrap, nsenter.
pub fn missing_prerequisites() -> Vec<String> {
    let mut missing = Vec::new();
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        missing.push("root".to_string());
    }
    for tool in ["systemd-nspawn", "debootstrap", "nsenter"] {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !found {
            missing.push(tool.to_string());
        }
    }
    missing
}

/// Runs `command` to the end; panics with its output when it fails.
pub fn run(command: &mut Command) -> String {
    let out = command
        .output()
        .unwrap_or_else(|e| panic!("cannot start {command:?}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "{command:?} failed ({}):\n{text}",
        out.status
    );
    text
}

fn nspawn_dir() -> PathBuf {
    workspace().join("target/nspawn")
}

/// The cached bootstrapped tree (`debootstrap --variant=minbase` of bookworm with systemd and
/// dbus, apt's lists fetched), made once under a lock.
pub fn base_tree() -> PathBuf {
    let dir = nspawn_dir();
    std::fs::create_dir_all(&dir).unwrap();
    let _lock = crate::shared_run::Lock::take(&dir.join("bookworm.lock"));
    let tree = dir.join("bookworm");
    let done = dir.join("bookworm.done");
    if !done.exists() {
        let _ = std::fs::remove_dir_all(&tree);
        println!(
            "bootstrapping a Debian 12 tree in {} (once)",
            tree.display()
        );
        run(Command::new("debootstrap")
            .args([
                "--variant=minbase",
                "--include=systemd,systemd-sysv,dbus",
                "bookworm",
            ])
            .arg(&tree)
            .arg("http://deb.debian.org/debian"));
        std::fs::write(tree.join("etc/hostname"), "robotcell-test\n").unwrap();
        std::fs::write(done, "").unwrap();
    }
    tree
}

/// A copy of the base tree with the package installed by apt, booted by systemd-nspawn. Drop
/// powers it off and removes the copy.
pub struct Container {
    pub tree: PathBuf,
    nspawn: Option<Child>,
    init_pid: i32,
    started: Instant,
}

impl Container {
    /// Copies the base tree to `tree`, installs `deb` in it with apt (its Depends fetched from
    /// Debian, kept in target/nspawn/apt-archives), and boots it.
    pub fn install_and_boot(tree: &Path, deb: &Path) -> Container {
        let started = Instant::now();
        let base = base_tree();
        run(Command::new("cp").arg("-a").arg(&base).arg(tree));
        let archives = nspawn_dir().join("apt-archives");
        std::fs::create_dir_all(archives.join("partial")).unwrap();
        let package = format!("/root/{}", deb.file_name().unwrap().to_string_lossy());
        std::fs::copy(deb, tree.join(package.trim_start_matches('/'))).unwrap();
        let apt = format!(
            "apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
             apt-get install -y -qq --no-install-recommends {package}"
        );
        let log = run(Command::new("systemd-nspawn")
            .args(["-q", "--register=no", "--keep-unit", "-D"])
            .arg(tree)
            .arg(format!(
                "--bind={}:/var/cache/apt/archives",
                archives.display()
            ))
            .args(["sh", "-c", &apt]));
        let setting_up = log.lines().filter(|l| l.starts_with("Setting up")).count();
        println!(
            "{:7.1} s  apt-get install {package}: {setting_up} packages set up",
            started.elapsed().as_secs_f64(),
        );
        let console = std::fs::File::create(tree.with_extension("console.log")).unwrap();
        let nspawn = Command::new("systemd-nspawn")
            .args([
                "-q",
                "--register=no",
                "--keep-unit",
                "--console=pipe",
                // nspawn drops CAP_IPC_LOCK (and filters mlock); the controller's unit
                // needs it to lock its memory (docs/src/deploying/realtime-host.md).
                "--capability=CAP_IPC_LOCK",
                "-b",
                "-D",
            ])
            .arg(tree)
            .stdin(Stdio::null())
            .stdout(console.try_clone().unwrap())
            .stderr(console)
            .spawn()
            .expect("systemd-nspawn starts");
        let mut container = Container {
            tree: tree.to_path_buf(),
            init_pid: 0,
            nspawn: Some(nspawn),
            started,
        };
        container.init_pid = container.wait_for_init();
        // Early in the boot systemctl says "offline" (no /run/systemd/system yet) or cannot
        // reach the bus; once it answers, --wait holds until the boot has finished.
        let state = container.wait_for(
            Duration::from_secs(90),
            "a booted systemd",
            "systemctl is-system-running --wait 2>&1",
            |out| {
                let state = out.trim();
                matches!(state, "running" | "degraded").then(|| state.to_string())
            },
        );
        container.say(&format!("booted: {state}"));
        container
    }

    /// The container's systemd: the child of systemd-nspawn.
    fn wait_for_init(&mut self) -> i32 {
        let nspawn = self.nspawn.as_ref().unwrap().id() as i32;
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            for entry in std::fs::read_dir("/proc").unwrap().flatten() {
                let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
                    continue;
                };
                let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
                    continue;
                };
                // The fields after the command's closing parenthesis: state, ppid, ...
                let after = &stat[stat.rfind(')').unwrap() + 2..];
                let ppid: i32 = after.split(' ').nth(1).unwrap().parse().unwrap();
                // nspawn's children include its short-lived outer child; init is the one
                // that has exec'd systemd.
                let comm = std::fs::read_to_string(format!("/proc/{pid}/comm")).unwrap_or_default();
                if ppid == nspawn && comm.trim() == "systemd" {
                    return pid;
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        panic!(
            "systemd-nspawn started no init within 60 s: {}",
            self.console()
        );
    }

    /// Prints a line of the test's timeline.
    pub fn say(&self, what: &str) {
        println!("{:7.1} s  {what}", self.started.elapsed().as_secs_f64());
    }

    /// The container's console so far (systemd's boot messages).
    pub fn console(&self) -> String {
        std::fs::read_to_string(self.tree.with_extension("console.log")).unwrap_or_default()
    }

    /// Runs `script` with sh inside the container (as root); its output, whatever its status.
    pub fn sh(&self, script: &str) -> String {
        self.sh_status(script).1
    }

    /// Runs `script` with sh inside the container; whether it succeeded, and its output.
    pub fn sh_status(&self, script: &str) -> (bool, String) {
        let out = Command::new("nsenter")
            .args([
                "-t",
                &self.init_pid.to_string(),
                "-m",
                "-u",
                "-i",
                "-n",
                "-p",
            ])
            .args(["-r", "-w", "--", "sh", "-c", script])
            .output()
            .expect("nsenter runs");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        (out.status.success(), text)
    }

    /// Polls `script` until `done` accepts its output; panics after `timeout` with `what`.
    pub fn wait_for<T>(
        &self,
        timeout: Duration,
        what: &str,
        script: &str,
        done: impl Fn(&str) -> Option<T>,
    ) -> T {
        let deadline = Instant::now() + timeout;
        let mut last = String::new();
        while Instant::now() < deadline {
            last = self.sh(script);
            if let Some(v) = done(&last) {
                return v;
            }
            std::thread::sleep(Duration::from_millis(250));
        }
        panic!(
            "no {what} within {timeout:?}; last:\n{last}\njournal:\n{}",
            self.journal("")
        );
    }

    /// The journal of `unit` (all units when empty), message text only.
    pub fn journal(&self, unit: &str) -> String {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!("-u {unit}")
        };
        self.sh(&format!(
            "journalctl --no-pager -o cat {unit} | tail -n 400"
        ))
    }

    /// A unit's property (`systemctl show -p NAME --value`).
    pub fn property(&self, unit: &str, name: &str) -> String {
        self.sh(&format!("systemctl show -p {name} --value {unit}"))
            .trim()
            .to_string()
    }
}

impl Drop for Container {
    fn drop(&mut self) {
        if let Some(mut nspawn) = self.nspawn.take() {
            // SIGTERM asks systemd-nspawn for an orderly power-off of the container.
            crate::terminate_and_reap(&mut nspawn, Duration::from_secs(30));
        }
        let _ = std::fs::remove_dir_all(&self.tree);
        let _ = std::fs::remove_file(self.tree.with_extension("console.log"));
    }
}
