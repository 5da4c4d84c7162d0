//! Peers refused by Zenoh's TLS listener, counted. Zenoh 1.10 reports a refused handshake (a
//! certificate no configured authority signed, none at all, the wrong name) only as a log
//! event of its TLS link — `tls_listener`'s accept error, `"<reason>. Hint: increase the
//! system open file limit."` — and has no API for it. This tracing layer, installed beside the
//! log's, sees only that crate's warnings, counts those and keeps the newest reason; the
//! remote role reads both into its health (`peers_refused`) and log. The pinned Zenoh version
//! is what this matches: `tests/tests/multiprocess/remote.rs` fails if it ever stops counting.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::Context;
use tracing_subscriber::Layer;

/// The crate whose events are read.
pub const TARGET: &str = "zenoh_link_tls";
/// What zenoh-link-tls 1.10 appends to a refused handshake.
const ACCEPT_ERROR_HINT: &str = "Hint: increase the system open file limit.";

static REFUSED: AtomicU64 = AtomicU64::new(0);
static LAST_REASON: Mutex<String> = Mutex::new(String::new());

/// Peers refused since the process started.
pub fn refused() -> u64 {
    REFUSED.load(Ordering::Relaxed)
}

/// Why the newest was refused (Zenoh's words, without the misleading hint).
pub fn last_reason() -> String {
    LAST_REASON.lock().map(|r| r.clone()).unwrap_or_default()
}

/// The layer; give it a filter of [`TARGET`] at WARN so it sees nothing else.
#[derive(Debug, Default)]
pub struct TlsRefusals;

struct Message(Option<String>);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = Some(format!("{value:?}"));
        }
    }
}

impl<S: Subscriber> Layer<S> for TlsRefusals {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let metadata = event.metadata();
        if *metadata.level() != Level::WARN || !metadata.target().starts_with(TARGET) {
            return;
        }
        let mut message = Message(None);
        event.record(&mut message);
        let Some(text) = message.0 else {
            return;
        };
        if let Some(reason) = text.strip_suffix(ACCEPT_ERROR_HINT) {
            REFUSED.fetch_add(1, Ordering::Relaxed);
            if let Ok(mut last) = LAST_REASON.lock() {
                *last = reason.trim_end().trim_end_matches('.').to_string();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::filter::Targets;
    use tracing_subscriber::layer::SubscriberExt;

    #[test]
    fn only_zenoh_tls_accept_errors_count() {
        let subscriber = tracing_subscriber::registry()
            .with(TlsRefusals.with_filter(Targets::new().with_target(TARGET, Level::WARN)));
        let before = refused();
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(
                target: "zenoh_link_tls::unicast",
                "invalid peer certificate: UnknownIssuer. Hint: increase the system open file limit."
            );
            // Another warning of the crate, another crate's, a lower level: not refusals.
            tracing::warn!(target: "zenoh_link_tls::unicast", "Error getting client cert common name: x");
            tracing::warn!(target: "zenoh_transport", "x. Hint: increase the system open file limit.");
            tracing::debug!(target: "zenoh_link_tls::unicast", "y. Hint: increase the system open file limit.");
        });
        assert_eq!(refused() - before, 1);
        assert_eq!(last_reason(), "invalid peer certificate: UnknownIssuer");
    }
}
