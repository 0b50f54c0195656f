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

/// Start-up is finished: READY=1 to systemd, and `{"event": "ready", ..fields}` on stdout
/// for the launcher and the tests.
pub fn announce_ready(fields: serde_json::Value) {
    ready();
    announce("ready", fields);
}

/// Shutting down: STOPPING=1 to systemd, and the process's `{"event": "summary", ..fields}`.
pub fn announce_summary(fields: serde_json::Value) {
    stopping();
    announce("summary", fields);
}

/// One event line on stdout: `{"event": event}` with the members of `fields` added.
pub fn announce(event: &str, fields: serde_json::Value) {
    let mut line = serde_json::Map::new();
    line.insert("event".into(), event.into());
    if let serde_json::Value::Object(members) = fields {
        line.extend(members);
    }
    println!("{}", serde_json::Value::Object(line));
}

/// The unit's WatchdogSec, when systemd expects WATCHDOG=1 from us.
pub fn watchdog_interval() -> Option<Duration> {
    sd_notify::watchdog_enabled()
}
