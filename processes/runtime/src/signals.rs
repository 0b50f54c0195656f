//! SIGINT and SIGTERM through signal-hook; iceoryx2's own handlers stay off
//! (`SignalHandlingMode::Disabled`, NOTES section 4).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};

/// The one flag of the process, so that a wait deep in the runtime (the simulated clock's)
/// can see a signal without being handed the [`Shutdown`].
static FLAG: OnceLock<Arc<AtomicUsize>> = OnceLock::new();

/// True once SIGINT or SIGTERM arrived at a process that installed [`Shutdown`].
pub fn requested_anywhere() -> bool {
    FLAG.get().is_some_and(|f| f.load(Ordering::Relaxed) != 0)
}

/// Set once SIGINT or SIGTERM arrives; cheap to poll from any loop, RT included.
#[derive(Debug, Clone)]
pub struct Shutdown {
    signal: Arc<AtomicUsize>,
}

impl Shutdown {
    /// Installs the handlers for SIGINT and SIGTERM.
    pub fn install() -> std::io::Result<Shutdown> {
        let signal = Arc::clone(FLAG.get_or_init(|| Arc::new(AtomicUsize::new(0))));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_usize(sig, Arc::clone(&signal), sig as usize)?;
        }
        Ok(Shutdown { signal })
    }

    /// The signal that asked us to stop, if one did.
    pub fn requested(&self) -> Option<i32> {
        match self.signal.load(Ordering::Relaxed) {
            0 => None,
            sig => Some(sig as i32),
        }
    }

    /// Asks for shutdown from inside the process (as a signal would).
    pub fn request(&self, sig: i32) {
        self.signal.store(sig as usize, Ordering::Relaxed);
    }
}

/// The stuck-sensor fault switch of a sensor process (`--stuck-on-sigusr1`, for `cell chaos`): each
/// SIGUSR1 turns it over. While stuck, the process stays alive and keeps publishing, but only
/// the data it held when it got stuck, with that data's capture time.
#[derive(Debug)]
pub struct StuckSwitch {
    /// SIGUSR1 arrived since the last look (`None`: the switch is not installed).
    signal: Option<Arc<std::sync::atomic::AtomicBool>>,
    stuck: bool,
}

impl StuckSwitch {
    /// Listens for SIGUSR1 when `enabled`; otherwise never sticks.
    pub fn install(enabled: bool) -> std::io::Result<StuckSwitch> {
        let signal = match enabled {
            true => {
                let flag = Arc::new(std::sync::atomic::AtomicBool::new(false));
                signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&flag))?;
                Some(flag)
            }
            false => None,
        };
        Ok(StuckSwitch {
            signal,
            stuck: false,
        })
    }

    /// Whether the sensor is stuck now, after any SIGUSR1 since the last call; says so in the
    /// log when that changes.
    pub fn stuck(&mut self) -> bool {
        if self
            .signal
            .as_ref()
            .is_some_and(|f| f.swap(false, Ordering::Relaxed))
        {
            self.stuck = !self.stuck;
            match self.stuck {
                true => tracing::warn!("SIGUSR1: stuck sensor from now on, repeating held data"),
                false => tracing::warn!("SIGUSR1: no longer stuck, live data again"),
            }
        }
        self.stuck
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_raised_sigterm_is_seen() {
        let s = super::Shutdown::install().unwrap();
        assert_eq!(s.requested(), None);
        // SAFETY: raising a signal we installed a handler for.
        unsafe { libc::raise(libc::SIGTERM) };
        assert_eq!(s.requested(), Some(libc::SIGTERM));
    }

    #[test]
    fn each_sigusr1_turns_the_stuck_switch_over() {
        let mut off = super::StuckSwitch::install(false).unwrap();
        let mut on = super::StuckSwitch::install(true).unwrap();
        assert!(!on.stuck());
        // SAFETY: raising a signal the switch installed a handler for.
        unsafe { libc::raise(libc::SIGUSR1) };
        assert!(on.stuck() && on.stuck(), "stuck until the next SIGUSR1");
        assert!(!off.stuck(), "a switch not installed never sticks");
        // SAFETY: as above.
        unsafe { libc::raise(libc::SIGUSR1) };
        assert!(!on.stuck());
    }
}
