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
}
