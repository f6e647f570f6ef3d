//! The JSON forms of the runtime's messages once they leave shared memory: the channels of
//! `run.mcap` and the payloads the Zenoh bridge publishes are the same objects, defined once
//! here with their JSON schemas (a reader of one reads the other).
//!
//! It owns the field names and types (an interface: users' layouts and scripts depend on them);
//! it must not write files nor talk to a network.

use crate::messages::{AxisEvent, AxisState, EventKind, LawCode, Telemetry};
use serde::{Deserialize, Serialize};

/// A law code's name in the trace and the JSON forms.
pub fn law_name(code: u8) -> &'static str {
    LawCode::from_code("law", code).map_or("unknown", |l| match l {
        LawCode::Accfb => "accfb",
        LawCode::Industrial => "industrial",
        LawCode::StopRamp => "stop",
    })
}

/// An axis state code's name in the trace and the JSON forms.
pub fn state_name(code: u8) -> &'static str {
    AxisState::from_code("axis_state", code).map_or("unknown", AxisState::name)
}

/// A recorded event: one line of `events.jsonl`, one `/events` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedEvent {
    /// The controller's sequence number (gaps are events lost).
    pub seq: u64,
    /// The axis it happened on, by name (`x` for a single axis and for older files).
    #[serde(default = "first_axis")]
    pub axis: String,
    /// From the run's epoch, s.
    pub t_s: f64,
    pub cycle: u64,
    /// What happened (its name in the file).
    pub kind: EventKind,
    pub value: f64,
    pub limit: f64,
}

impl RecordedEvent {
    /// `e` as recorded (None for an unknown kind: validate first); `names` are the axes'.
    pub fn of(e: &AxisEvent, epoch_ns: u64, names: &[String]) -> Option<Self> {
        Some(Self {
            axis: names
                .get(e.axis as usize)
                .cloned()
                .unwrap_or_else(|| format!("axis{}", e.axis)),
            seq: e.seq,
            t_s: (e.t_ns.saturating_sub(epoch_ns)) as f64 * 1e-9,
            cycle: e.cycle,
            kind: e.kind().ok()?,
            value: e.value,
            limit: e.limit,
        })
    }
}

fn first_axis() -> String {
    "x".to_string()
}

/// JSON types a schema names.
#[derive(Debug, Clone, Copy)]
pub enum Json {
    /// A float: `null` stands for NaN or infinity (JSON has neither).
    Number,
    Integer,
    NullableInteger,
    Boolean,
    String,
    NullableString,
    Object,
}

impl Json {
    pub fn schema(self) -> serde_json::Value {
        use serde_json::json;
        match self {
            Json::Number => json!({"type": ["number", "null"]}),
            Json::Integer => json!({"type": "integer", "minimum": 0}),
            Json::NullableInteger => json!({"type": ["integer", "null"], "minimum": 0}),
            Json::Boolean => json!({"type": "boolean"}),
            Json::String => json!({"type": "string"}),
            Json::NullableString => json!({"type": ["string", "null"]}),
            Json::Object => json!({"type": ["object", "null"]}),
        }
    }
}

/// A JSON schema (draft 2020-12) of an object with `fields`, all required.
pub fn object_schema(title: &str, fields: &[(&str, Json)]) -> Vec<u8> {
    let properties: serde_json::Map<String, serde_json::Value> = fields
        .iter()
        .map(|(name, ty)| (name.to_string(), ty.schema()))
        .collect();
    let required: Vec<&str> = fields.iter().map(|(n, _)| *n).collect();
    serde_json::to_vec(&serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": required,
    }))
    .expect("a schema serializes")
}

/// `/axis/<name>/state`: the trace's columns of one axis, under their names.
#[derive(Debug, Serialize)]
pub struct StateMessage<'a> {
    axis: &'a str,
    seq: u64,
    cycle: u64,
    t: f64,
    x1: f64,
    v1: f64,
    a1: f64,
    x2: f64,
    v2: f64,
    a2: f64,
    u: f64,
    x1_ref: f64,
    v1_ref: f64,
    a1_ref: f64,
    x2_ref: f64,
    laser: f64,
    laser_valid: u8,
    law: &'static str,
    axis_state: &'static str,
    plan_id: u32,
    plan_index: u32,
    wake_latency_ns: u64,
    compute_ns: u64,
    period_ns: u64,
    sensor_age_ns: u64,
    e2e_ns: u64,
    held_cmd_age_ns: u64,
    loop_latency_ns: u64,
    fresh: u8,
    drive_status: u32,
    sample_t: f64,
}

pub const STATE_FIELDS: &[(&str, Json)] = &[
    ("axis", Json::String),
    ("seq", Json::Integer),
    ("cycle", Json::Integer),
    ("t", Json::Number),
    ("x1", Json::Number),
    ("v1", Json::Number),
    ("a1", Json::Number),
    ("x2", Json::Number),
    ("v2", Json::Number),
    ("a2", Json::Number),
    ("u", Json::Number),
    ("x1_ref", Json::Number),
    ("v1_ref", Json::Number),
    ("a1_ref", Json::Number),
    ("x2_ref", Json::Number),
    ("laser", Json::Number),
    ("laser_valid", Json::Integer),
    ("law", Json::String),
    ("axis_state", Json::String),
    ("plan_id", Json::Integer),
    ("plan_index", Json::Integer),
    ("wake_latency_ns", Json::Integer),
    ("compute_ns", Json::Integer),
    ("period_ns", Json::Integer),
    ("sensor_age_ns", Json::Integer),
    ("e2e_ns", Json::Integer),
    ("held_cmd_age_ns", Json::Integer),
    ("loop_latency_ns", Json::Integer),
    ("fresh", Json::Integer),
    ("drive_status", Json::Integer),
    ("sample_t", Json::Number),
];

impl<'a> StateMessage<'a> {
    pub fn of(axis: &'a str, t: &Telemetry, epoch_ns: u64) -> Self {
        let since = |ns: u64| ns.saturating_sub(epoch_ns) as f64 * 1e-9;
        let truth = |v: f64| if t.truth_valid == 1 { v } else { f64::NAN };
        Self {
            axis,
            seq: t.seq,
            cycle: t.cycle,
            t: since(t.t_ns),
            x1: t.x1,
            v1: t.v1_est,
            a1: f64::NAN,
            x2: truth(t.x2_true),
            v2: truth(t.v2_true),
            a2: t.a2,
            u: t.u,
            x1_ref: t.x1_ref,
            v1_ref: t.v1_ref,
            a1_ref: t.a1_ref,
            x2_ref: t.x2_ref,
            laser: if t.laser_valid == 1 {
                t.laser
            } else {
                f64::NAN
            },
            laser_valid: t.laser_valid,
            law: law_name(t.law),
            axis_state: state_name(t.axis_state),
            plan_id: t.plan_id,
            plan_index: t.plan_index,
            wake_latency_ns: t.wake_latency_ns,
            compute_ns: t.compute_ns,
            period_ns: t.period_ns,
            sensor_age_ns: t.sensor_age_ns,
            e2e_ns: t.e2e_ns,
            held_cmd_age_ns: t.held_cmd_age_ns,
            loop_latency_ns: t.loop_latency_ns,
            fresh: t.fresh,
            drive_status: t.drive_status,
            sample_t: since(t.sample_ns),
        }
    }
}

/// `/events`: the fields of an `events.jsonl` line.
pub const EVENT_FIELDS: &[(&str, Json)] = &[
    ("seq", Json::Integer),
    ("axis", Json::String),
    ("t_s", Json::Number),
    ("cycle", Json::Integer),
    ("kind", Json::String),
    ("value", Json::Number),
    ("limit", Json::Number),
];

/// A finished move ([`crate::messages::MoveDone`]) as the Zenoh bridge publishes it on
/// `flexaxis/<machine>/moves` (`null`: never reached). `run.mcap`'s `/moves` has the whole
/// moves-file entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MoveDoneMessage {
    pub axis: String,
    /// When the move's record closed, from the run's t = 0, s.
    pub t: f64,
    pub index: u64,
    pub cycle: u64,
    pub direction: String,
    pub start: f64,
    pub target: f64,
    pub m_settle_0_2_s: Option<f64>,
    pub l_settle_0_5_s: Option<f64>,
    pub res_amp_m: Option<f64>,
    pub e1_max_m: Option<f64>,
    pub u_max_n: Option<f64>,
    pub plan_id: u32,
    pub samples: u32,
    pub completed: bool,
    /// The drift watch's mass estimates and their 95 % half-widths, kg (`null`: none).
    pub m1_est_kg: Option<f64>,
    pub m2_est_kg: Option<f64>,
    pub m1_ci95_kg: Option<f64>,
    pub m2_ci95_kg: Option<f64>,
    /// The estimate departs from the controller's value by more than `drift_warn`.
    pub m1_drift: bool,
    pub m2_drift: bool,
}

impl MoveDoneMessage {
    pub fn of(m: &crate::messages::MoveDone, epoch_ns: u64, names: &[String]) -> Self {
        let reached = |v: f64| (!v.is_nan()).then_some(v);
        Self {
            axis: names
                .get(m.axis as usize)
                .cloned()
                .unwrap_or_else(|| format!("axis{}", m.axis)),
            t: m.t_ns.saturating_sub(epoch_ns) as f64 * 1e-9,
            index: m.index,
            cycle: m.cycle,
            direction: m.direction_name().to_string(),
            start: m.start,
            target: m.target,
            m_settle_0_2_s: reached(m.m_settle_0_2_s),
            l_settle_0_5_s: reached(m.l_settle_0_5_s),
            res_amp_m: reached(m.res_amp_m),
            e1_max_m: reached(m.e1_max_m),
            u_max_n: reached(m.u_max_n),
            plan_id: m.plan_id,
            samples: m.samples,
            completed: m.completed == 1,
            m1_est_kg: reached(m.m1_est_kg),
            m2_est_kg: reached(m.m2_est_kg),
            m1_ci95_kg: reached(m.m1_ci95_kg),
            m2_ci95_kg: reached(m.m2_ci95_kg),
            m1_drift: m.model_drift & crate::messages::moves::DRIFT_M1 != 0,
            m2_drift: m.model_drift & crate::messages::moves::DRIFT_M2 != 0,
        }
    }
}

/// The fields of a [`MoveDoneMessage`], for its schema.
pub const MOVE_DONE_FIELDS: &[(&str, Json)] = &[
    ("axis", Json::String),
    ("t", Json::Number),
    ("index", Json::Integer),
    ("cycle", Json::Integer),
    ("direction", Json::String),
    ("start", Json::Number),
    ("target", Json::Number),
    ("m_settle_0_2_s", Json::Number),
    ("l_settle_0_5_s", Json::Number),
    ("res_amp_m", Json::Number),
    ("e1_max_m", Json::Number),
    ("u_max_n", Json::Number),
    ("plan_id", Json::Integer),
    ("samples", Json::Integer),
    ("completed", Json::Boolean),
    ("m1_est_kg", Json::Number),
    ("m2_est_kg", Json::Number),
    ("m1_ci95_kg", Json::Number),
    ("m2_ci95_kg", Json::Number),
    ("m1_drift", Json::Boolean),
    ("m2_drift", Json::Boolean),
];
