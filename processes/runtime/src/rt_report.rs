//! What a thread's real-time set-up achieved, and why the kernel refused a step, in words an
//! integrator can act on (NOTES section 6): the limits, capabilities and cgroup budget that
//! decide whether `SCHED_FIFO` and mlockall are allowed, read once at start.
//!
//! [`diagnose_fifo`] and [`diagnose_memory_lock`] are pure, so every branch is tested here;
//! [`RtFacts::read`] gathers their input from `/proc` and `/sys`.

use std::path::{Path, PathBuf};

use shared_types::samples::{RtRefusal, RtReport};

use crate::rt::{RtSetup, RtSetupError};

/// Capability numbers from `linux/capability.h`.
const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

/// The process's real-time permissions, as the kernel will judge a request.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RtFacts {
    /// Soft `RLIMIT_RTPRIO`.
    pub rtprio_limit: u64,
    /// Soft `RLIMIT_MEMLOCK` [bytes]; `None` when unlimited.
    pub memlock_limit: Option<u64>,
    /// The process's virtual size, what mlockall(MCL_CURRENT) must lock [bytes].
    pub virtual_bytes: Option<u64>,
    /// Effective `CAP_SYS_NICE`.
    pub cap_sys_nice: bool,
    /// Effective `CAP_IPC_LOCK`.
    pub cap_ipc_lock: bool,
    /// A seccomp filter applies to the process (`Seccomp: 2` in its status).
    pub seccomp_filtered: bool,
    /// `kernel.sched_rt_runtime_us` (-1: no throttling).
    pub system_budget_us: Option<i64>,
    /// The process's cgroup, where the kernel has RT group scheduling, and its
    /// `cpu.rt_runtime_us`.
    pub group_budget: Option<(PathBuf, i64)>,
}

impl RtFacts {
    /// Reads the facts of the calling process. A file that cannot be read leaves its fact
    /// unknown, never guessed.
    pub fn read() -> RtFacts {
        let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
        let cap_eff =
            status_field(&status, "CapEff:").and_then(|v| u64::from_str_radix(v, 16).ok());
        let has = |cap: u32| cap_eff.is_some_and(|bits| bits & (1 << cap) != 0);
        RtFacts {
            rtprio_limit: soft_limit(libc::RLIMIT_RTPRIO).unwrap_or(u64::MAX),
            memlock_limit: soft_limit(libc::RLIMIT_MEMLOCK),
            virtual_bytes: status_field(&status, "VmSize:")
                .and_then(|v| v.trim_end_matches(" kB").trim().parse::<u64>().ok())
                .map(|kib| kib * 1024),
            cap_sys_nice: has(CAP_SYS_NICE),
            cap_ipc_lock: has(CAP_IPC_LOCK),
            seccomp_filtered: status_field(&status, "Seccomp:") == Some("2"),
            system_budget_us: read_number(Path::new("/proc/sys/kernel/sched_rt_runtime_us")),
            group_budget: group_budget(),
        }
    }
}

fn status_field<'a>(status: &'a str, key: &str) -> Option<&'a str> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .map(str::trim)
}

/// A soft limit; `None` when unlimited.
fn soft_limit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given.
    if unsafe { libc::getrlimit(resource, &mut limit) } != 0
        || limit.rlim_cur == libc::RLIM_INFINITY
    {
        return None;
    }
    Some(limit.rlim_cur)
}

fn read_number(path: &Path) -> Option<i64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// The process's cpu cgroup and its `cpu.rt_runtime_us`, where that file exists (the kernel
/// has RT group scheduling).
fn group_budget() -> Option<(PathBuf, i64)> {
    let cgroups = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let mountinfo = std::fs::read_to_string("/proc/self/mountinfo").ok()?;
    let (mount, root, group) = cpu_cgroup(&cgroups, &mountinfo)?;
    let relative = group.strip_prefix(&root).unwrap_or(&group);
    let dir = mount.join(relative.trim_start_matches('/'));
    Some((
        PathBuf::from(group),
        read_number(&dir.join("cpu.rt_runtime_us"))?,
    ))
}

/// From `/proc/self/cgroup` and `/proc/self/mountinfo`: the mount point of the hierarchy that
/// holds the cpu controller (v1 `cpu`, else the v2 unified one), that mount's root, and the
/// process's cgroup in it.
fn cpu_cgroup(cgroups: &str, mountinfo: &str) -> Option<(PathBuf, String, String)> {
    let v1 = cgroups.lines().find_map(|l| {
        let mut parts = l.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        controllers.split(',').any(|c| c == "cpu").then_some(path)
    });
    let v2 = cgroups.lines().find_map(|l| l.strip_prefix("0::"));
    let (path, fstype) = match v1 {
        Some(path) => (path, "cgroup"),
        None => (v2?, "cgroup2"),
    };
    let mount = mountinfo.lines().find_map(|l| {
        // id parent major:minor root mountpoint options ... - fstype source superoptions
        let (left, right) = l.split_once(" - ")?;
        let mut fields = left.split(' ');
        let root = fields.nth(3)?;
        let point = fields.next()?;
        let mut right = right.split(' ');
        let (fs, super_options) = (right.next()?, right.nth(1).unwrap_or(""));
        let is_cpu = fs == "cgroup2" || super_options.split(',').any(|o| o == "cpu");
        (fs == fstype && is_cpu).then(|| (PathBuf::from(point), root.to_string()))
    })?;
    Some((mount.0, mount.1, path.to_string()))
}

/// Why `SCHED_FIFO` at `priority` was refused with `errno`.
pub fn diagnose_fifo(errno: i32, priority: i32, facts: &RtFacts) -> RtRefusal {
    if errno == libc::EINVAL {
        return RtRefusal::PriorityOutOfRange;
    }
    if errno != libc::EPERM {
        return RtRefusal::Other;
    }
    if !facts.cap_sys_nice && facts.rtprio_limit < priority.max(0) as u64 {
        return RtRefusal::RtprioLimit;
    }
    if facts.system_budget_us == Some(0) {
        return RtRefusal::NoSystemBudget;
    }
    match facts.group_budget {
        Some((_, 0)) => RtRefusal::NoGroupBudget,
        _ => RtRefusal::Other,
    }
}

/// Why mlockall was refused with `errno`. The kernel answers EPERM only to a process without
/// `CAP_IPC_LOCK` whose `RLIMIT_MEMLOCK` is 0; an EPERM under any other limit came from a
/// seccomp filter.
pub fn diagnose_memory_lock(errno: i32, facts: &RtFacts) -> RtRefusal {
    if errno == libc::EPERM {
        return match facts.memlock_limit {
            Some(0) if !facts.cap_ipc_lock => RtRefusal::MemlockLimit,
            _ if facts.seccomp_filtered => RtRefusal::MemlockBlocked,
            _ => RtRefusal::Other,
        };
    }
    if errno != libc::ENOMEM {
        return RtRefusal::Other;
    }
    let limited = match (facts.memlock_limit, facts.virtual_bytes) {
        _ if facts.cap_ipc_lock => false,
        (None, _) => false,
        (Some(limit), Some(size)) => limit < size,
        (Some(_), None) => true,
    };
    if limited {
        RtRefusal::MemlockLimit
    } else {
        RtRefusal::MemoryCgroupLimit
    }
}

/// The calling thread's policy, priority and CPUs, with the set-up's refusals diagnosed.
pub fn report(setup: &RtSetup, facts: &RtFacts) -> RtReport {
    let mut policy = 0;
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pthread_self is the calling thread; both out-pointers are valid.
    unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    RtReport {
        policy: policy.max(0) as u32,
        priority: param.sched_priority,
        fifo_refusal: match setup.fifo {
            Err(RtSetupError::Fifo { priority, errno }) => diagnose_fifo(errno, priority, facts),
            _ => RtRefusal::None,
        } as u32,
        memory_locked: u32::from(setup.memory.is_ok()),
        memory_refusal: match setup.memory {
            Err(RtSetupError::LockMemory(errno)) => diagnose_memory_lock(errno, facts),
            _ => RtRefusal::None,
        } as u32,
        reserved: 0,
        cpus: cpu_mask(),
    }
}

/// The calling thread's CPU affinity, the first 64 CPUs.
fn cpu_mask() -> u64 {
    // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity fills it.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return 0;
        }
        (0..64)
            .filter(|&i| libc::CPU_ISSET(i, &set))
            .fold(0, |m, i| m | 1 << i)
    }
}

/// The start-up log: a line of what runs, then for each refused step a line of its errno and
/// the facts behind the diagnosis, and one of its remedy; each line short enough for a journal.
pub fn describe(report: &RtReport, setup: &RtSetup, facts: &RtFacts) -> Vec<String> {
    let mut lines = vec![format!(
        "{} priority {}, memory {}, CPUs {}",
        report.policy_name(),
        report.priority,
        if report.memory_locked == 1 {
            "locked"
        } else {
            "not locked"
        },
        report.cpu_list()
    )];
    if let Err(e) = setup.fifo {
        let refusal = RtRefusal::from_wire(report.fifo_refusal).unwrap_or(RtRefusal::Other);
        let evidence = match (&facts.group_budget, refusal) {
            (Some((group, us)), RtRefusal::NoGroupBudget) => {
                format!("cgroup {}, cpu.rt_runtime_us {us}", group.display())
            }
            _ => format!(
                "RLIMIT_RTPRIO {}, CAP_SYS_NICE {}",
                facts.rtprio_limit, facts.cap_sys_nice
            ),
        };
        lines.push(format!("{e}: {evidence}"));
        lines.push(format!("to allow it: {}", refusal.remedy()));
    }
    if let Err(e) = setup.memory {
        let refusal = RtRefusal::from_wire(report.memory_refusal).unwrap_or(RtRefusal::Other);
        let limit = facts
            .memlock_limit
            .map_or_else(|| "unlimited".to_string(), |b| format!("{} KiB", b / 1024));
        let size = facts
            .virtual_bytes
            .map_or_else(|| "?".into(), |b| format!("{} MiB", b >> 20));
        lines.push(format!(
            "{e}: RLIMIT_MEMLOCK {limit}, CAP_IPC_LOCK {}, seccomp {}, process size {size}",
            facts.cap_ipc_lock, facts.seccomp_filtered,
        ));
        lines.push(format!("to allow it: {}", refusal.remedy()));
    }
    lines
}

/// Logs once what the calling thread's set-up achieved (a warning naming each refused step,
/// why and what fixes it), and returns the report.
pub fn announce(setup: &RtSetup) -> RtReport {
    let facts = RtFacts::read();
    let report = report(setup, &facts);
    let lines = describe(&report, setup, &facts);
    if setup.fifo.is_ok() && setup.memory.is_ok() {
        tracing::info!("real-time set-up: {}", lines[0]);
    } else {
        tracing::warn!("real-time set-up incomplete: {}", lines[0]);
        for line in &lines[1..] {
            tracing::warn!("real-time set-up: {line}");
        }
    }
    if let Err(e) = setup.timer_slack {
        tracing::warn!("{e}");
    }
    report
}

/// Warns of a refused `SCHED_FIFO` on a thread that asks for nothing else: what `thread` was
/// refused and why, then the remedy, a line each.
pub fn warn_fifo_refused(thread: &str, e: RtSetupError) {
    match e {
        RtSetupError::Fifo { priority, errno } => {
            let refusal = diagnose_fifo(errno, priority, &RtFacts::read());
            tracing::warn!("{thread}: {e} ({refusal:?}); running without it");
            tracing::warn!("{thread}: to allow it: {}", refusal.remedy());
        }
        other => tracing::warn!("{thread}: {other}; running without it"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unprivileged() -> RtFacts {
        RtFacts {
            rtprio_limit: 50,
            memlock_limit: Some(8 << 20),
            virtual_bytes: Some(600 << 20),
            system_budget_us: Some(950_000),
            group_budget: Some(("/system.slice/robotcell-controller.service".into(), 950_000)),
            ..RtFacts::default()
        }
    }

    #[test]
    fn a_refused_priority_names_the_limit_the_budget_or_the_range() {
        let mut facts = unprivileged();
        assert_eq!(
            diagnose_fifo(libc::EPERM, 60, &facts),
            RtRefusal::RtprioLimit
        );
        facts.cap_sys_nice = true;
        assert_eq!(diagnose_fifo(libc::EPERM, 60, &facts), RtRefusal::Other);
        facts.group_budget.as_mut().unwrap().1 = 0;
        assert_eq!(
            diagnose_fifo(libc::EPERM, 60, &facts),
            RtRefusal::NoGroupBudget
        );
        facts.system_budget_us = Some(0);
        assert_eq!(
            diagnose_fifo(libc::EPERM, 60, &facts),
            RtRefusal::NoSystemBudget
        );
        assert_eq!(
            diagnose_fifo(libc::EINVAL, 120, &facts),
            RtRefusal::PriorityOutOfRange
        );
        assert_eq!(diagnose_fifo(libc::ESRCH, 50, &facts), RtRefusal::Other);
        // Within the limit, the group budget is what is left to blame.
        let mut within = unprivileged();
        within.group_budget.as_mut().unwrap().1 = 0;
        assert_eq!(
            diagnose_fifo(libc::EPERM, 50, &within),
            RtRefusal::NoGroupBudget
        );
    }

    #[test]
    fn a_refused_lock_names_the_limit_or_the_memory_cgroup() {
        let mut facts = unprivileged();
        assert_eq!(
            diagnose_memory_lock(libc::ENOMEM, &facts),
            RtRefusal::MemlockLimit
        );
        facts.memlock_limit = None;
        assert_eq!(
            diagnose_memory_lock(libc::ENOMEM, &facts),
            RtRefusal::MemoryCgroupLimit
        );
        facts.memlock_limit = Some(1 << 40);
        assert_eq!(
            diagnose_memory_lock(libc::ENOMEM, &facts),
            RtRefusal::MemoryCgroupLimit
        );
        facts.memlock_limit = Some(8 << 20);
        facts.cap_ipc_lock = true;
        assert_eq!(
            diagnose_memory_lock(libc::ENOMEM, &facts),
            RtRefusal::MemoryCgroupLimit
        );
        assert_eq!(diagnose_memory_lock(libc::EAGAIN, &facts), RtRefusal::Other);
        // EPERM: a zero limit, else a seccomp filter (a container without CAP_IPC_LOCK).
        let mut facts = unprivileged();
        facts.memlock_limit = Some(0);
        assert_eq!(
            diagnose_memory_lock(libc::EPERM, &facts),
            RtRefusal::MemlockLimit
        );
        facts.memlock_limit = Some(8 << 20);
        assert_eq!(diagnose_memory_lock(libc::EPERM, &facts), RtRefusal::Other);
        facts.seccomp_filtered = true;
        assert_eq!(
            diagnose_memory_lock(libc::EPERM, &facts),
            RtRefusal::MemlockBlocked
        );
    }

    #[test]
    fn the_cpu_cgroup_is_found_in_v1_and_in_v2() {
        let mountinfo = "\
25 30 0:22 / /sys/fs/cgroup rw - tmpfs tmpfs rw,mode=755
26 25 0:23 / /sys/fs/cgroup/cpu,cpuacct rw - cgroup cgroup rw,cpu,cpuacct
27 25 0:24 / /sys/fs/cgroup/cpuset rw - cgroup cgroup rw,cpuset
28 25 0:25 / /sys/fs/cgroup/unified rw - cgroup2 cgroup2 rw
";
        let v1 = "3:cpuset:/\n2:cpu,cpuacct:/system.slice/a.service\n0::/system.slice/a.service\n";
        assert_eq!(
            cpu_cgroup(v1, mountinfo),
            Some((
                "/sys/fs/cgroup/cpu,cpuacct".into(),
                "/".into(),
                "/system.slice/a.service".into()
            ))
        );
        let v2_only = "0::/system.slice/b.service\n";
        let v2_mount = "30 25 0:26 / /sys/fs/cgroup rw - cgroup2 cgroup2 rw\n";
        assert_eq!(
            cpu_cgroup(v2_only, v2_mount),
            Some((
                "/sys/fs/cgroup".into(),
                "/".into(),
                "/system.slice/b.service".into()
            ))
        );
        // A container sees its part of the hierarchy mounted at its root.
        let nested = "26 25 0:23 /machine/c1 /sys/fs/cgroup/cpu rw - cgroup cgroup rw,cpu\n";
        let (_, root, group) = cpu_cgroup("1:cpu:/machine/c1/system.slice\n", nested).unwrap();
        assert_eq!(group.strip_prefix(&root), Some("/system.slice"));
        assert_eq!(cpu_cgroup("garbage", mountinfo), None);
    }

    #[test]
    fn the_report_of_this_thread_is_consistent_with_its_set_up() {
        let facts = RtFacts::read();
        let setup = RtSetup {
            memory: Err(RtSetupError::LockMemory(libc::ENOMEM)),
            fifo: Err(RtSetupError::Fifo {
                priority: 50,
                errno: libc::EPERM,
            }),
            timer_slack: Ok(()),
        };
        let report = report(&setup, &facts);
        assert_eq!(report.policy, 0, "the test thread is not real-time");
        assert_eq!(report.memory_locked, 0);
        assert_ne!(report.memory_refusal, 0);
        assert_ne!(report.fifo_refusal, 0);
        assert_ne!(report.cpus, 0, "a thread runs on at least one CPU");
        let lines = describe(&report, &setup, &facts);
        assert!(
            lines[0].starts_with("SCHED_OTHER priority 0, memory not locked, CPUs "),
            "{lines:?}"
        );
        assert!(
            lines[1].contains("SCHED_FIFO priority 50 refused"),
            "{lines:?}"
        );
        assert!(lines[2].starts_with("to allow it: "), "{lines:?}");
        assert!(lines[3].contains("RLIMIT_MEMLOCK"), "{lines:?}");
        assert_eq!(lines.len(), 5, "{lines:?}");
        for line in &lines {
            assert!(
                line.len() <= 150,
                "a journal line of {}: {line}",
                line.len()
            );
        }
    }
}
