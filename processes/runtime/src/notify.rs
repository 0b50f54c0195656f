//! sd_notify READY, WATCHDOG and STOPPING. Each is a no-op outside systemd (no
//! NOTIFY_SOCKET). Each call allocates, so call them from a non-RT thread only.

use std::time::Duration;

use sd_notify::NotifyState;

fn send(state: NotifyState) {
    if let Err(e) = sd_notify::notify(&[state]) {
        tracing::warn!("sd_notify failed: {e}");
    }
}

/// Start-up is finished (Type=notify units become active).
pub fn ready() {
    send(NotifyState::Ready);
}

/// Feeds the watchdog; call only when the loop it stands for has made progress.
pub fn watchdog() {
    send(NotifyState::Watchdog);
}

/// The process is shutting down.
pub fn stopping() {
    send(NotifyState::Stopping);
}

/// The unit's WatchdogSec, when systemd expects WATCHDOG=1 from us.
pub fn watchdog_interval() -> Option<Duration> {
    sd_notify::watchdog_enabled()
}
