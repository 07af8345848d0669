//! The stack's log: `tracing` events, one line each on stderr, which the
//! supervisor writes to each child's log file and the systemd unit sends to
//! the journal. A process logs with its role as a field
//! ([`crate::common::log`]); a line reads `[role] message`, with the
//! level in front of the message when it is not INFO. iceoryx2 logs through
//! its `tracing` backend into the same stream, as `[iceoryx2] message`.
//!
//! The formatter is ours (a dozen lines) because tracing-subscriber's
//! formats put fields after the message, and the logs and tests read
//! `[role] message`.

use std::fmt;

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// Installs the subscriber (INFO and above); a second call does nothing.
pub fn init() {
    let _ = tracing_subscriber::fmt()
        .with_max_level(Level::INFO)
        .with_writer(std::io::stderr)
        .event_format(RoleLine)
        .try_init();
}

/// `[role] message` per event.
struct RoleLine;

#[derive(Default)]
struct Fields {
    role: Option<String>,
    /// iceoryx2 names the origin of each of its messages.
    origin: bool,
    message: String,
}

impl Visit for Fields {
    fn record_str(&mut self, field: &Field, value: &str) {
        match field.name() {
            "role" => self.role = Some(value.to_string()),
            "message" => self.message = value.to_string(),
            "origin" => self.origin = true,
            _ => {}
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        match field.name() {
            "role" => self.role = Some(format!("{value:?}")),
            "message" => self.message = format!("{value:?}"),
            "origin" => self.origin = true,
            _ => {}
        }
    }
}

impl<S, N> FormatEvent<S, N> for RoleLine
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let mut f = Fields::default();
        event.record(&mut f);
        let role = match (&f.role, f.origin) {
            (Some(r), _) => r.as_str(),
            (None, true) => "iceoryx2",
            (None, false) => event.metadata().target(),
        };
        write!(writer, "[{role}] ")?;
        let level = *event.metadata().level();
        if level != Level::INFO {
            write!(writer, "{level}: ")?;
        }
        writeln!(writer, "{}", f.message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_line_is_role_then_message_with_the_level_when_not_info() {
        let buf = Buf::default();
        let out = buf.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_writer(move || out.clone())
            .event_format(RoleLine)
            .finish();
        tracing::subscriber::with_default(subscriber, || {
            crate::common::log("ingest", "link up");
            tracing::warn!(role = "actuator", "ramping down");
            tracing::info!(origin = "Node::create", "{}", "stale node removed");
        });
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        assert_eq!(
            text,
            "[ingest] link up\n[actuator] WARN: ramping down\n[iceoryx2] stale node removed\n"
        );
    }
}
