//! The layout of one line of `RUN_DIR/<process>.log.jsonl`: one JSON object per event,
//!
//! ```json
//! {"timestamp":"2026-12-16T01:35:53.123456Z","monotonic_ns":81234567890,"level":"INFO",
//!  "target":"flexaxis_io::process","process":"io","fields":{"message":"started","pid":4242}}
//! ```
//!
//! `timestamp` is UTC (RFC 3339), `monotonic_ns` CLOCK_MONOTONIC (the clock of the run's epoch
//! and of every message), `fields` the event's fields with their JSON types (a float that is
//! not finite is `null`, a `Debug` value its text). Events bridged from the `log` crate carry
//! their own target. Owns only the formatting: where the lines go is `crate::init`'s.

use serde_json::{Map, Value};
use std::fmt;
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::registry::LookupSpan;

/// Formats each event as one JSON line naming `process`.
#[derive(Debug, Clone)]
pub struct JsonLines {
    process: String,
}

impl JsonLines {
    pub fn new(process: &str) -> Self {
        Self {
            process: process.to_string(),
        }
    }
}

/// The prefix of the fields `tracing-log` adds to an event bridged from the `log` crate.
const LOG_FIELD_PREFIX: &str = "log.";

impl<S, N> FormatEvent<S, N> for JsonLines
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let mut fields = Map::new();
        event.record(&mut FieldsToJson(&mut fields));
        let bridged_target = match fields.remove("log.target") {
            Some(Value::String(t)) => Some(t),
            _ => None,
        };
        fields.retain(|k, _| !k.starts_with(LOG_FIELD_PREFIX));
        let meta = event.metadata();
        let mut timestamp = String::new();
        SystemTime.format_time(&mut Writer::new(&mut timestamp))?;
        let mut line = Map::new();
        line.insert("timestamp".into(), timestamp.into());
        line.insert("monotonic_ns".into(), flexaxis_rt::monotonic_ns().into());
        line.insert("level".into(), meta.level().as_str().into());
        line.insert(
            "target".into(),
            bridged_target
                .unwrap_or_else(|| meta.target().to_string())
                .into(),
        );
        line.insert("process".into(), self.process.clone().into());
        line.insert("fields".into(), Value::Object(fields));
        let text = serde_json::to_string(&Value::Object(line)).map_err(|_| fmt::Error)?;
        writeln!(writer, "{text}")
    }
}

/// Collects an event's fields with their JSON types.
struct FieldsToJson<'a>(&'a mut Map<String, Value>);

impl FieldsToJson<'_> {
    fn insert(&mut self, field: &Field, value: Value) {
        self.0.insert(field.name().to_string(), value);
    }
}

impl Visit for FieldsToJson<'_> {
    fn record_f64(&mut self, field: &Field, value: f64) {
        self.insert(field, value.into());
    }

    fn record_i64(&mut self, field: &Field, value: i64) {
        self.insert(field, value.into());
    }

    fn record_u64(&mut self, field: &Field, value: u64) {
        self.insert(field, value.into());
    }

    fn record_bool(&mut self, field: &Field, value: bool) {
        self.insert(field, value.into());
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        self.insert(field, value.into());
    }

    fn record_error(&mut self, field: &Field, value: &(dyn std::error::Error + 'static)) {
        let mut text = value.to_string();
        let mut source = value.source();
        while let Some(cause) = source {
            text.push_str(&format!(": {cause}"));
            source = cause.source();
        }
        self.insert(field, text.into());
    }

    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        self.insert(field, format!("{value:?}").into());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};
    use tracing_subscriber::layer::SubscriberExt;

    #[derive(Clone, Default)]
    struct Buffer(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Buffer {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[derive(Debug)]
    struct Outer(std::io::Error);
    impl fmt::Display for Outer {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "writing the summary")
        }
    }
    impl std::error::Error for Outer {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.0)
        }
    }

    #[test]
    fn an_event_is_one_json_line_with_its_typed_fields() {
        let buffer = Buffer::default();
        let sink = buffer.clone();
        let layer = tracing_subscriber::fmt::layer()
            .event_format(JsonLines::new("io"))
            .with_writer(move || sink.clone());
        let subscriber = tracing_subscriber::registry().with(layer);
        let error = Outer(std::io::Error::other("disk full"));
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(
                axis = "x",
                missed = 3u64,
                offset = -2i64,
                late_s = 0.25,
                nan = f64::NAN,
                torque_off = true,
                error = &error as &(dyn std::error::Error + 'static),
                "sub-ticks {} missed",
                3
            );
            tracing::info!(target: "flexaxis_io::process", "started");
        });
        let text = String::from_utf8(buffer.0.lock().unwrap().clone()).unwrap();
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2, "{text}");
        let w = &lines[0];
        assert_eq!(w["level"], "WARN");
        assert_eq!(w["process"], "io");
        assert_eq!(w["target"], module_path!());
        assert!(w["timestamp"].as_str().unwrap().ends_with('Z'), "{w}");
        assert!(w["monotonic_ns"].as_u64().unwrap() > 0);
        let f = &w["fields"];
        assert_eq!(f["message"], "sub-ticks 3 missed");
        assert_eq!(f["axis"], "x");
        assert_eq!(f["missed"], 3);
        assert_eq!(f["offset"], -2);
        assert_eq!(f["late_s"], 0.25);
        assert_eq!(f["nan"], Value::Null);
        assert_eq!(f["torque_off"], true);
        assert_eq!(f["error"], "writing the summary: disk full");
        assert_eq!(lines[1]["target"], "flexaxis_io::process");
        assert_eq!(
            lines[1]["fields"],
            serde_json::json!({"message": "started"})
        );
    }
}
