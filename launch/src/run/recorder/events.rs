//! The run's events on disk and in memory: `events.jsonl` written as they arrive, `events.json`
//! built from it at the end, and the bounded [`EventSummary`] the launcher keeps meanwhile.
//!
//! It owns the format of both files; it must not keep every event in memory, however long the
//! run (the files hold them all).

use ipc_types::messages::EventKind;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

/// Every accepted event, one JSON object per line, appended as it arrives.
pub const EVENTS_JSONL: &str = "events.jsonl";
/// The same events as one JSON array (without `seq`), written at the end of the run.
pub const EVENTS_JSON: &str = "events.json";
/// Events kept in memory in full, from the first (the report's table shows 200 of them).
pub const EVENTS_KEPT: usize = 1000;
/// Events of one control cycle kept while looking for what caused a reaction (a cycle emits at
/// most `MAX_EVENTS_PER_CYCLE` + 1 of them).
const CYCLE_KEPT: usize = 64;

pub use ipc_types::json_forms::RecordedEvent;

/// One element of `events.json`: the fields it has always had.
#[derive(Serialize)]
struct ArrayElement {
    t_s: f64,
    cycle: u64,
    kind: &'static str,
    value: f64,
    limit: f64,
}

impl From<&RecordedEvent> for ArrayElement {
    fn from(e: &RecordedEvent) -> Self {
        Self {
            t_s: e.t_s,
            cycle: e.cycle,
            kind: e.kind.name(),
            value: e.value,
            limit: e.limit,
        }
    }
}

/// Appends events to `events.jsonl`.
pub struct EventWriter {
    out: BufWriter<File>,
}

impl EventWriter {
    pub fn create(path: &Path) -> std::io::Result<Self> {
        Ok(Self {
            out: BufWriter::new(File::create(path)?),
        })
    }

    pub fn append(&mut self, e: &RecordedEvent) -> std::io::Result<()> {
        serde_json::to_writer(&mut self.out, e)?;
        self.out.write_all(b"\n")
    }

    /// Hands the buffered lines to the kernel: from then on they survive a SIGKILL of the
    /// launcher (not a power cut; no fsync).
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

/// The events of an `events.jsonl`, in file order, read one line at a time. A line that does
/// not parse (the last one of a launcher killed while writing it) is skipped and counted.
pub struct EventLines {
    lines: std::io::Lines<BufReader<File>>,
    /// Lines skipped because they did not parse.
    pub unreadable: u64,
    /// The read error that ended the iteration early, if any.
    pub error: Option<std::io::Error>,
}

impl EventLines {
    pub fn open(path: &Path) -> std::io::Result<Self> {
        Ok(Self {
            lines: BufReader::new(File::open(path)?).lines(),
            unreadable: 0,
            error: None,
        })
    }
}

impl Iterator for EventLines {
    type Item = RecordedEvent;

    fn next(&mut self) -> Option<RecordedEvent> {
        loop {
            match self.lines.next()? {
                Ok(line) if line.trim().is_empty() => {}
                Ok(line) => match serde_json::from_str(&line) {
                    Ok(e) => return Some(e),
                    Err(_) => self.unreadable += 1,
                },
                Err(e) => {
                    self.error = Some(e);
                    return None;
                }
            }
        }
    }
}

/// Writes `json` (a pretty-printed JSON array, as `events.json` has always been) from the lines
/// of `jsonl`, one event at a time. Returns the events written and the lines skipped.
pub fn write_json_array(jsonl: &Path, json: &Path) -> std::io::Result<(u64, u64)> {
    let mut lines = EventLines::open(jsonl)?;
    let mut out = BufWriter::new(File::create(json)?);
    let mut n = 0u64;
    {
        let mut ser = serde_json::Serializer::with_formatter(
            &mut out,
            serde_json::ser::PrettyFormatter::new(),
        );
        use serde::Serializer as _;
        // The serializer wants borrowed elements; each one lives for one step of the sequence.
        ser.collect_seq(lines.by_ref().map(|e| {
            n += 1;
            Owned(e)
        }))?;
    }
    if let Some(e) = lines.error.take() {
        return Err(e);
    }
    out.write_all(b"\n")?;
    out.flush()?;
    Ok((n, lines.unreadable))
}

struct Owned(RecordedEvent);

impl Serialize for Owned {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        ArrayElement::from(&self.0).serialize(s)
    }
}

fn is_stop(kind: EventKind) -> bool {
    matches!(kind, EventKind::ControlledStop | EventKind::Fault)
}

fn is_degraded(kind: EventKind) -> bool {
    kind == EventKind::Degraded
}

/// What the launcher keeps of the events while the run goes on, bounded whatever its length:
/// counts per kind, the first [`EVENTS_KEPT`] events, the first event of each kind, and every
/// event of the cycle of the first stop or fault and of the cycle of the first degradation
/// (what the run's outcome names as the first cause). The rest is in `events.jsonl` only.
#[derive(Debug, Clone)]
pub struct EventSummary {
    /// Events accepted.
    pub total: u64,
    /// Counts by kind, by name (as `recorder_summary.json` has them).
    pub by_kind: BTreeMap<String, u64>,
    first: Vec<RecordedEvent>,
    capacity: usize,
    first_of_kind: BTreeMap<EventKind, RecordedEvent>,
    reactions: Vec<RecordedEvent>,
    cycle: Vec<RecordedEvent>,
    stop_cycle: Option<u64>,
    degraded_cycle: Option<u64>,
}

impl Default for EventSummary {
    fn default() -> Self {
        Self::new(EVENTS_KEPT)
    }
}

impl EventSummary {
    /// A summary keeping the first `capacity` events in full.
    pub fn new(capacity: usize) -> Self {
        Self {
            total: 0,
            by_kind: BTreeMap::new(),
            first: Vec::new(),
            capacity,
            first_of_kind: BTreeMap::new(),
            reactions: Vec::new(),
            cycle: Vec::new(),
            stop_cycle: None,
            degraded_cycle: None,
        }
    }

    /// Takes the next event (in sequence order).
    pub fn push(&mut self, e: RecordedEvent) {
        self.total += 1;
        *self.by_kind.entry(e.kind.name().to_string()).or_insert(0) += 1;
        self.first_of_kind
            .entry(e.kind)
            .or_insert_with(|| e.clone());
        if self.cycle.first().is_some_and(|c| c.cycle != e.cycle) {
            self.cycle.clear();
        }
        if self.cycle.len() < CYCLE_KEPT {
            self.cycle.push(e.clone());
        }
        let mut first_reaction = false;
        if is_stop(e.kind) && self.stop_cycle.is_none() {
            self.stop_cycle = Some(e.cycle);
            first_reaction = true;
        }
        if is_degraded(e.kind) && self.degraded_cycle.is_none() {
            self.degraded_cycle = Some(e.cycle);
            first_reaction = true;
        }
        let keep = |reactions: &mut Vec<RecordedEvent>, e: &RecordedEvent| {
            if reactions.len() < 2 * CYCLE_KEPT && reactions.last().is_none_or(|l| l.seq < e.seq) {
                reactions.push(e.clone());
            }
        };
        if first_reaction {
            // The cycle so far, this event included: a cause may come before its reaction.
            for c in &self.cycle {
                keep(&mut self.reactions, c);
            }
        } else if self.stop_cycle == Some(e.cycle) || self.degraded_cycle == Some(e.cycle) {
            keep(&mut self.reactions, &e);
        }
        if self.first.len() < self.capacity {
            self.first.push(e);
        }
    }

    /// The first events, in order (at most the capacity).
    pub fn first(&self) -> &[RecordedEvent] {
        &self.first
    }

    /// The first event of `kind`, however late it came.
    pub fn first_of(&self, kind: EventKind) -> Option<&RecordedEvent> {
        self.first_of_kind.get(&kind)
    }

    /// Every event kept, in sequence order: the first ones and those of the first reactions'
    /// cycles. What finds the first cause in the whole history finds it here.
    pub fn kept(&self) -> Vec<RecordedEvent> {
        let mut v: Vec<RecordedEvent> = self.first.iter().chain(&self.reactions).cloned().collect();
        v.sort_by_key(|e| e.seq);
        v.dedup_by_key(|e| e.seq);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const KINDS: [&str; 6] = [
        "sensor_stale",
        "budget_max_exceeded",
        "degraded",
        "law_changed",
        "controlled_stop",
        "fault",
    ];

    fn named(kind: &str) -> EventKind {
        *EventKind::ALL
            .iter()
            .find(|k| k.name() == kind)
            .unwrap_or_else(|| panic!("no event kind {kind}"))
    }

    fn event(seq: u64, cycle: u64, kind: &str, value: f64) -> RecordedEvent {
        RecordedEvent {
            seq,
            axis: "x".into(),
            t_s: cycle as f64 * 1e-3 + 1.0 / 3.0,
            cycle,
            kind: named(kind),
            value,
            limit: 1_346_191.0,
        }
    }

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!(
            "flexaxis-events-test-{name}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Events with awkward floats (17 significant digits, tiny, huge, negative zero).
    fn arb_event() -> impl Strategy<Value = RecordedEvent> {
        (
            1u64..u64::MAX,
            0.0f64..1e6,
            any::<u64>(),
            prop::sample::select(KINDS.to_vec()),
            prop::num::f64::NORMAL | prop::num::f64::ZERO | prop::num::f64::SUBNORMAL,
            prop::num::f64::NORMAL,
        )
            .prop_map(|(seq, t_s, cycle, kind, value, limit)| RecordedEvent {
                seq,
                axis: "x".into(),
                t_s,
                cycle,
                kind: named(kind),
                value,
                limit,
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn jsonl_round_trip_and_the_array_of_today(events in prop::collection::vec(arb_event(), 0..40)) {
            let dir = temp_dir("round-trip");
            let (jsonl, json) = (dir.join(EVENTS_JSONL), dir.join(EVENTS_JSON));
            let mut w = EventWriter::create(&jsonl).unwrap();
            for e in &events {
                w.append(e).unwrap();
            }
            w.flush().unwrap();
            let mut lines = EventLines::open(&jsonl).unwrap();
            let back: Vec<RecordedEvent> = lines.by_ref().collect();
            prop_assert_eq!(lines.unreadable, 0);
            prop_assert_eq!(back.len(), events.len());
            for (a, b) in events.iter().zip(&back) {
                // Bit for bit, not approximately.
                prop_assert_eq!(a.t_s.to_bits(), b.t_s.to_bits());
                prop_assert_eq!(a.value.to_bits(), b.value.to_bits());
                prop_assert_eq!(a.limit.to_bits(), b.limit.to_bits());
                prop_assert_eq!(a, b);
            }
            // events.json: byte for byte what the report wrote from its in-memory list before.
            prop_assert_eq!(write_json_array(&jsonl, &json).unwrap(), (events.len() as u64, 0));
            let before: Vec<ArrayElement> = events.iter().map(ArrayElement::from).collect();
            let expected = serde_json::to_string_pretty(&before).unwrap() + "\n";
            prop_assert_eq!(std::fs::read_to_string(&json).unwrap(), expected);
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }

    #[test]
    fn a_line_cut_off_by_a_kill_is_skipped_and_counted() {
        let dir = temp_dir("torn");
        let jsonl = dir.join(EVENTS_JSONL);
        let mut w = EventWriter::create(&jsonl).unwrap();
        w.append(&event(1, 10, "plan_started", 1.0)).unwrap();
        w.append(&event(2, 11, "sensor_stale", 2.5e6)).unwrap();
        w.flush().unwrap();
        drop(w);
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&jsonl)
            .unwrap();
        f.write_all(br#"{"seq":3,"t_s":0.0"#).unwrap();
        let mut lines = EventLines::open(&jsonl).unwrap();
        let got: Vec<u64> = lines.by_ref().map(|e| e.seq).collect();
        assert_eq!(got, [1, 2]);
        assert_eq!(lines.unreadable, 1);
        assert_eq!(
            write_json_array(&jsonl, &dir.join(EVENTS_JSON)).unwrap(),
            (2, 1)
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn counts_and_first_events_are_kept_bounded() {
        let mut s = EventSummary::new(3);
        for i in 1..=10_000u64 {
            s.push(event(i, i, KINDS[(i % 2) as usize], 0.0));
        }
        s.push(event(10_001, 10_001, "plan_started", 7.0));
        assert_eq!(s.total, 10_001);
        assert_eq!(s.by_kind["sensor_stale"], 5000);
        assert_eq!(s.by_kind["budget_max_exceeded"], 5000);
        assert_eq!(s.by_kind["plan_started"], 1);
        assert_eq!(
            s.first().iter().map(|e| e.seq).collect::<Vec<_>>(),
            [1, 2, 3]
        );
        assert_eq!(
            s.first_of(EventKind::PlanStarted).map(|e| e.value),
            Some(7.0)
        );
        assert_eq!(s.first_of(EventKind::SensorStale).map(|e| e.seq), Some(2));
        assert_eq!(s.kept().len(), 3, "no reaction: only the first events");
    }

    proptest! {
        /// Whatever came before, the summary holds the first stop or fault, the first
        /// degradation and every event of their cycles, as the whole history does.
        #[test]
        fn the_first_reactions_and_their_cycles_are_kept(
            steps in prop::collection::vec((0u64..3, prop::collection::vec(0usize..KINDS.len(), 1..5)), 1..300),
            capacity in 0usize..20,
        ) {
            let mut all = Vec::new();
            let (mut seq, mut cycle) = (0u64, 0u64);
            for (advance, kinds) in steps {
                cycle += advance + 1;
                for k in kinds {
                    seq += 1;
                    all.push(event(seq, cycle, KINDS[k], seq as f64));
                }
            }
            let mut s = EventSummary::new(capacity);
            for e in &all {
                s.push(e.clone());
            }
            let kept = s.kept();
            prop_assert!(kept.windows(2).all(|w| w[0].seq < w[1].seq));
            prop_assert_eq!(&kept[..capacity.min(all.len())], &all[..capacity.min(all.len())]);
            let first_cycle = |f: fn(EventKind) -> bool| all.iter().find(|e| f(e.kind)).map(|e| e.cycle);
            for c in [first_cycle(is_stop), first_cycle(is_degraded)].into_iter().flatten() {
                let whole: Vec<&RecordedEvent> = all.iter().filter(|e| e.cycle == c).collect();
                let here: Vec<&RecordedEvent> = kept.iter().filter(|e| e.cycle == c).collect();
                prop_assert_eq!(here, whole);
            }
            prop_assert!(kept.len() <= capacity + 2 * CYCLE_KEPT);
            prop_assert_eq!(s.total, all.len() as u64);
        }
    }
}
