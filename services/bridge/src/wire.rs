//! The payloads of the status and command queryables (JSON). Telemetry and events are the JSON
//! forms of `run.mcap` ([`ipc_types::json_forms`]).

use ipc_types::messages::{LawCode, SupervisorCommandKind};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One axis as the last telemetry record showed it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AxisStatus {
    pub name: String,
    pub axis_state: String,
    pub law: String,
    /// Motor position, m.
    pub x1: f64,
    /// Load position reference, m.
    pub x2_ref: f64,
    /// Commanded force, N.
    pub u: f64,
    pub seq: u64,
    /// From the run's t = 0, s.
    pub t: f64,
    /// The jitter budget's per-sample maximum of each law, us.
    pub budget_accfb_max_us: f64,
    pub budget_industrial_max_us: f64,
}

/// Percentiles of one latency over the newest records.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencyFigures {
    pub samples: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// What the bridge has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BridgeCounts {
    /// Telemetry records read from shared memory.
    pub records_read: u64,
    /// Records shared memory lost before the bridge read them (sequence gaps).
    pub records_lost_ipc: u64,
    /// Records left out by `telemetry_every`.
    pub records_decimated: u64,
    /// Messages (records and events) handed to Zenoh.
    pub published: u64,
    /// Messages dropped because the bridge's queue was full (the network too slow).
    pub dropped_queue_full: u64,
    /// Messages Zenoh refused to send.
    pub put_errors: u64,
    pub events_read: u64,
    /// Finished moves read from the trajectory process.
    pub moves_read: u64,
    pub status_queries: u64,
    pub commands_accepted: u64,
    /// Commands sent to the telemetry session (not authenticated).
    pub commands_refused_unauthenticated: u64,
    /// Commands that were not a valid request.
    pub commands_refused_malformed: u64,
    /// Commands the launcher or the trajectory supervisor refused, or did not answer.
    pub commands_refused_by_runtime: u64,
}

/// The answer of `flexaxis/<machine>/status`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Status {
    pub machine: String,
    pub run_dir: String,
    /// CLOCK_MONOTONIC ns of the run's t = 0 (a monitor on the same host measures delivery
    /// latency against it).
    pub run_epoch_ns: u64,
    /// CLOCK_MONOTONIC ns when this answer was made.
    pub now_ns: u64,
    pub axes: Vec<AxisStatus>,
    /// The controller's latencies over the newest records (every axis's), by metric.
    pub latency: BTreeMap<String, LatencyFigures>,
    /// The newest events, oldest first (at most [`STATUS_EVENTS`]).
    pub recent_events: Vec<ipc_types::json_forms::RecordedEvent>,
    /// Each axis's last finished move.
    pub last_moves: Vec<ipc_types::json_forms::MoveDoneMessage>,
    pub counts: BridgeCounts,
    /// Whether commands are taken, and on which (authenticated) endpoints.
    pub commands_enabled: bool,
    pub command_endpoints: Vec<String>,
    pub telemetry_every: u32,
}

/// Events a status carries.
pub const STATUS_EVENTS: usize = 10;

/// A supervision command as a monitor sends it:
/// `{"command": "stop" | "hold" | "start_cycles", "cycles": N | "set_law", "law": "accfb"}`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CommandRequest {
    StartCycles { cycles: u32 },
    Hold,
    Stop,
    SetLaw { law: String },
}

/// The JSON object, before it is checked: every field named, none other allowed.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCommand {
    command: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    cycles: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    law: Option<String>,
}

impl Serialize for CommandRequest {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let (command, cycles, law) = match self {
            CommandRequest::StartCycles { cycles } => ("start_cycles", Some(*cycles), None),
            CommandRequest::Hold => ("hold", None, None),
            CommandRequest::Stop => ("stop", None, None),
            CommandRequest::SetLaw { law } => ("set_law", None, Some(law.clone())),
        };
        RawCommand {
            command: command.into(),
            cycles,
            law,
        }
        .serialize(s)
    }
}

/// Why a command payload was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CommandError {
    #[error("not a command: {0} (expected {{\"command\": \"stop\" | \"hold\" | \"start_cycles\" with \"cycles\" | \"set_law\" with \"law\"}})")]
    Malformed(String),
    #[error("cycles = {0}: must be 1 ..= {max}", max = u32::MAX)]
    Cycles(u32),
    #[error("law = {0:?}: must be accfb or industrial")]
    Law(String),
}

impl CommandRequest {
    pub fn parse(payload: &[u8]) -> Result<Self, CommandError> {
        let raw: RawCommand =
            serde_json::from_slice(payload).map_err(|e| CommandError::Malformed(e.to_string()))?;
        let extra = |what: &str| {
            CommandError::Malformed(format!("`{what}` does not go with `{}`", raw.command))
        };
        Ok(match (raw.command.as_str(), raw.cycles, raw.law.clone()) {
            ("stop", None, None) => CommandRequest::Stop,
            ("hold", None, None) => CommandRequest::Hold,
            ("start_cycles", Some(cycles), None) => CommandRequest::StartCycles { cycles },
            ("start_cycles", None, _) => {
                return Err(CommandError::Malformed(
                    "start_cycles needs `cycles`".into(),
                ))
            }
            ("set_law", None, Some(law)) => CommandRequest::SetLaw { law },
            ("set_law", _, None) => {
                return Err(CommandError::Malformed("set_law needs `law`".into()))
            }
            ("stop" | "hold" | "start_cycles", _, Some(_)) => return Err(extra("law")),
            ("stop" | "hold" | "set_law", Some(_), _) => return Err(extra("cycles")),
            (other, _, _) => {
                return Err(CommandError::Malformed(format!(
                    "unknown command `{other}`"
                )))
            }
        })
    }

    /// The supervisor command it asks for, validated.
    pub fn kind(&self) -> Result<SupervisorCommandKind, CommandError> {
        Ok(match self {
            CommandRequest::StartCycles { cycles: 0 } => return Err(CommandError::Cycles(0)),
            CommandRequest::StartCycles { cycles } => {
                SupervisorCommandKind::StartCycles { cycles: *cycles }
            }
            CommandRequest::Hold => SupervisorCommandKind::Hold,
            CommandRequest::Stop => SupervisorCommandKind::Stop,
            CommandRequest::SetLaw { law } => SupervisorCommandKind::SetLaw {
                law: match law.as_str() {
                    "accfb" => LawCode::Accfb,
                    "industrial" => LawCode::Industrial,
                    _ => return Err(CommandError::Law(law.clone())),
                },
            },
        })
    }
}

/// The answer to a command.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandReply {
    pub accepted: bool,
    /// `ok`, `not_authenticated`, `malformed`, `commands_disabled`, `timeout`, or the
    /// runtime's reply reason.
    pub reason: String,
    pub detail: String,
}

impl CommandReply {
    pub fn refused(reason: &str, detail: impl Into<String>) -> Self {
        Self {
            accepted: false,
            reason: reason.into(),
            detail: detail.into(),
        }
    }

    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_and_validate() {
        let ok = |s: &str| CommandRequest::parse(s.as_bytes()).unwrap().kind().unwrap();
        assert_eq!(ok(r#"{"command":"stop"}"#), SupervisorCommandKind::Stop);
        assert_eq!(ok(r#"{"command":"hold"}"#), SupervisorCommandKind::Hold);
        assert_eq!(
            ok(r#"{"command":"start_cycles","cycles":3}"#),
            SupervisorCommandKind::StartCycles { cycles: 3 }
        );
        assert_eq!(
            ok(r#"{"command":"set_law","law":"industrial"}"#),
            SupervisorCommandKind::SetLaw {
                law: LawCode::Industrial
            }
        );
        let bad = |s: &str| CommandRequest::parse(s.as_bytes()).and_then(|c| c.kind().map(|_| ()));
        assert!(matches!(bad("stop"), Err(CommandError::Malformed(_))));
        assert!(matches!(
            bad(r#"{"command":"reset"}"#),
            Err(CommandError::Malformed(_))
        ));
        for malformed in [
            r#"{"command":"stop","force":1}"#,
            r#"{"command":"stop","cycles":1}"#,
            r#"{"command":"start_cycles"}"#,
            r#"{"command":"set_law"}"#,
            r#"{"command":"hold","law":"accfb"}"#,
        ] {
            assert!(
                matches!(bad(malformed), Err(CommandError::Malformed(_))),
                "{malformed}"
            );
        }
        assert_eq!(
            bad(r#"{"command":"start_cycles","cycles":0}"#),
            Err(CommandError::Cycles(0))
        );
        assert!(matches!(
            bad(r#"{"command":"set_law","law":"stop"}"#),
            Err(CommandError::Law(_))
        ));
    }

    #[test]
    fn a_request_round_trips() {
        let r = CommandRequest::StartCycles { cycles: 7 };
        let text = serde_json::to_vec(&r).unwrap();
        assert_eq!(CommandRequest::parse(&text).unwrap(), r);
    }
}
