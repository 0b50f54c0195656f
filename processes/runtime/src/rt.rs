//! Real-time set-up (NOTES section 6): locked memory, SCHED_FIFO where permitted, pre-faulted
//! stack, fine timer slack, and sleeps to absolute CLOCK_MONOTONIC deadlines (the periodic
//! schedule on top of them is [`crate::clock::Ticker`]).
//!
//! Nothing here allocates after set-up; [`sleep_until`] and [`LatencyHistogram::record`] are
//! safe to call inside the loop.

use shared_types::samples::LATENCY_BUCKETS;

/// A set-up step that failed; the process may run on without it, but must say so.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RtSetupError {
    /// mlockall failed (errno); [`crate::rt_report`] says why and what fixes it.
    #[error("mlockall failed (errno {0})")]
    LockMemory(i32),
    /// SCHED_FIFO was refused (errno); [`crate::rt_report`] says why and what fixes it.
    #[error("SCHED_FIFO priority {priority} refused (errno {errno})")]
    Fifo {
        /// The priority asked for.
        priority: i32,
        /// errno.
        errno: i32,
    },
    /// prctl(PR_SET_TIMERSLACK) failed (errno).
    #[error("PR_SET_TIMERSLACK failed (errno {0})")]
    TimerSlack(i32),
    /// sched_setaffinity refused the CPU (errno).
    #[error("cannot pin to CPU {cpu} (errno {errno})")]
    Affinity {
        /// The CPU asked for.
        cpu: usize,
        /// errno.
        errno: i32,
    },
}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

/// Locks current and future pages in RAM, so no page fault stalls the loop.
pub fn lock_memory() -> Result<(), RtSetupError> {
    // SAFETY: plain syscall.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(RtSetupError::LockMemory(errno()));
    }
    Ok(())
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1-98; ros2_control uses 50).
pub fn set_fifo_priority(priority: i32) -> Result<(), RtSetupError> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self is the calling thread; param lives across the call.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(RtSetupError::Fifo {
            priority,
            errno: rc,
        });
    }
    Ok(())
}

/// Sets the calling thread's timer slack [ns]; SCHED_OTHER's default is 50 us.
pub fn set_timer_slack_ns(slack_ns: u64) -> Result<(), RtSetupError> {
    // SAFETY: plain prctl with an integer argument.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, slack_ns as libc::c_ulong, 0, 0, 0) } != 0 {
        return Err(RtSetupError::TimerSlack(errno()));
    }
    Ok(())
}

/// Pins the calling thread to one CPU (`CPUAffinity=` does the same for a whole unit).
pub fn pin_to_cpu(cpu: usize) -> Result<(), RtSetupError> {
    // SAFETY: a zeroed cpu_set_t is empty; CPU_SET and sched_setaffinity get valid pointers.
    let rc = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if cpu >= 8 * core::mem::size_of::<libc::cpu_set_t>() {
            return Err(RtSetupError::Affinity {
                cpu,
                errno: libc::EINVAL,
            });
        }
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if rc != 0 {
        return Err(RtSetupError::Affinity {
            cpu,
            errno: errno(),
        });
    }
    Ok(())
}

/// Touches `bytes` of stack below the caller, so the loop never faults a stack page in.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(remaining: usize) {
        let mut buf = [0u8; CHUNK];
        // black_box keeps the writes and the recursion from being optimised away.
        std::hint::black_box(&mut buf);
        if remaining > CHUNK {
            touch(remaining - CHUNK);
        }
    }
    touch(bytes);
}

/// What [`setup_rt_thread`] achieved; [`crate::rt_report::announce`] logs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSetup {
    /// mlockall result.
    pub memory: Result<(), RtSetupError>,
    /// SCHED_FIFO result.
    pub fifo: Result<(), RtSetupError>,
    /// Timer slack result.
    pub timer_slack: Result<(), RtSetupError>,
}

/// Full set-up for the calling (control) thread: lock memory, pre-fault `stack_bytes` of stack,
/// SCHED_FIFO at `priority`, 1 ns timer slack. Never fails: a refused step is reported.
pub fn setup_rt_thread(priority: i32, stack_bytes: usize) -> RtSetup {
    let memory = lock_memory();
    prefault_stack(stack_bytes);
    RtSetup {
        memory,
        fifo: set_fifo_priority(priority),
        timer_slack: set_timer_slack_ns(1),
    }
}

/// Sleeps until `deadline_ns` on CLOCK_MONOTONIC, resuming after signals (EINTR).
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: ts is a valid absolute time; a null remainder is allowed with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

/// A log2 histogram of latencies: bucket i counts [2^i, 2^(i+1)) us; bucket 0 also holds
/// everything under 1 us and the last bucket everything above its range.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LatencyHistogram {
    /// Counts per bucket.
    pub buckets: [u32; LATENCY_BUCKETS],
    /// Samples recorded.
    pub count: u64,
    /// Largest sample [ns].
    pub max_ns: u64,
}

impl LatencyHistogram {
    /// The bucket of a latency.
    pub fn bucket_of(ns: u64) -> usize {
        let us = ns / 1000;
        if us == 0 {
            return 0;
        }
        (63 - us.leading_zeros() as usize).min(LATENCY_BUCKETS - 1)
    }

    /// Adds one sample.
    pub fn record(&mut self, ns: u64) {
        let b = &mut self.buckets[Self::bucket_of(ns)];
        *b = b.saturating_add(1);
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// An upper bound of the `p` quantile (0-1) [ns]: the top of the bucket that holds it,
    /// capped at the largest sample seen.
    pub fn quantile_upper_ns(&self, p: f64) -> u64 {
        Self::quantile_of(&self.buckets, p).min(self.max_ns)
    }

    /// The same bound from a bare bucket array, as `controller/status` carries it.
    pub fn quantile_of(buckets: &[u32; LATENCY_BUCKETS], p: f64) -> u64 {
        let total: u64 = buckets.iter().map(|&c| u64::from(c)).sum();
        if total == 0 {
            return 0;
        }
        let rank = (p.clamp(0.0, 1.0) * total as f64).ceil().max(1.0) as u64;
        let mut seen = 0;
        for (i, &c) in buckets.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                return (1u64 << (i + 1)) * 1000;
            }
        }
        u64::MAX
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_log2_microseconds() {
        assert_eq!(LatencyHistogram::bucket_of(0), 0);
        assert_eq!(LatencyHistogram::bucket_of(999), 0);
        assert_eq!(LatencyHistogram::bucket_of(1_000), 0);
        assert_eq!(LatencyHistogram::bucket_of(2_000), 1);
        assert_eq!(LatencyHistogram::bucket_of(3_999), 1);
        assert_eq!(LatencyHistogram::bucket_of(100_000), 6);
        assert_eq!(LatencyHistogram::bucket_of(u64::MAX), LATENCY_BUCKETS - 1);
    }

    #[test]
    fn quantiles_bound_the_samples() {
        let mut h = LatencyHistogram::default();
        for _ in 0..99 {
            h.record(50_000);
        }
        h.record(5_000_000);
        assert_eq!(h.count, 100);
        assert_eq!(h.max_ns, 5_000_000);
        assert_eq!(h.quantile_upper_ns(0.5), 64_000);
        assert_eq!(h.quantile_upper_ns(0.99), 64_000);
        assert_eq!(h.quantile_upper_ns(1.0), 5_000_000);
    }

    #[test]
    fn set_up_reports_instead_of_failing() {
        // Whether SCHED_FIFO is permitted depends on the machine; either way it must not panic
        // and a refusal must carry the priority asked for.
        let r = set_fifo_priority(10);
        match r {
            Err(RtSetupError::Fifo { priority, .. }) => assert_eq!(priority, 10),
            Err(other) => panic!("unexpected {other:?}"),
            Ok(()) => {
                // Back to SCHED_OTHER, so the rest of the test binary is not real-time.
                let param = libc::sched_param { sched_priority: 0 };
                // SAFETY: plain call on the current thread.
                unsafe {
                    libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param)
                };
            }
        }
        prefault_stack(256 * 1024);
        assert!(set_timer_slack_ns(1).is_ok());
    }
}
