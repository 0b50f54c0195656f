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

/// Set to `stdout` (as the tests do), it asks a process for its machine events as JSON lines
/// on stdout too, besides its log: the channel for a program that starts a process and waits
/// for its `ready`.
pub const EVENTS_ENV: &str = "ROBOTCELL_EVENTS";

/// Start-up is finished: READY=1 to systemd, and the `ready` event with `fields`.
pub fn announce_ready(fields: serde_json::Value) {
    ready();
    announce("ready", fields);
}

/// Shutting down: STOPPING=1 to systemd, and the process's `summary` event.
pub fn announce_summary(fields: serde_json::Value) {
    stopping();
    announce("summary", fields);
}

/// A machine event: a log line `EVENT key=value ...` with an `event` field, and, when
/// [`EVENTS_ENV`] asks for it, `{"event": EVENT, ..fields}` on stdout.
pub fn announce(event: &str, fields: serde_json::Value) {
    let members = match fields {
        serde_json::Value::Object(members) => members,
        _ => serde_json::Map::new(),
    };
    tracing::info!(event, "{event}{}", describe(&members));
    let mut line = serde_json::Map::new();
    line.insert("event".into(), event.into());
    line.extend(members);
    event_line(serde_json::Value::Object(line));
}

/// `event` as a JSON line on stdout, when [`EVENTS_ENV`] asks for the events there.
pub fn event_line(event: serde_json::Value) {
    if std::env::var_os(EVENTS_ENV).is_some_and(|v| v == "stdout") {
        println!("{event}");
    }
}

/// ` key=value` for each member that says something (nulls left out).
fn describe(members: &serde_json::Map<String, serde_json::Value>) -> String {
    members
        .iter()
        .filter(|(_, v)| !v.is_null())
        .map(|(k, v)| match v {
            serde_json::Value::String(s) => format!(" {k}={s}"),
            other => format!(" {k}={other}"),
        })
        .collect()
}

/// The unit's WatchdogSec, when systemd expects WATCHDOG=1 from us.
pub fn watchdog_interval() -> Option<Duration> {
    sd_notify::watchdog_enabled()
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_event_reads_as_key_value_pairs_without_nulls() {
        let fields = serde_json::json!({"source": "Sim", "udp": null, "frames": 3});
        let serde_json::Value::Object(members) = fields else {
            unreachable!()
        };
        assert_eq!(super::describe(&members), " frames=3 source=Sim");
    }
}
