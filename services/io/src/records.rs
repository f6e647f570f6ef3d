//! What the I/O process leaves in a run folder besides its summary, as typed records: written by
//! the process and read by the launcher's tools (report, fault verdicts) through the same types.
//!
//! Owns the file names and the record layouts. It must not interpret them (what a transition
//! means for a verdict belongs to the verdict).

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The I/O process's drive transitions, one JSON record per line, in time order.
pub const IO_EVENTS_FILE: &str = "io_events.jsonl";

/// One drive transition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveTransitionRecord {
    /// Seconds since the run's epoch.
    pub t_s: f64,
    /// Always `drive` (the file may hold other kinds later: readers skip what they do not know).
    pub kind: String,
    /// Name of the machine axis whose drive it is (`x`, `y`, ...); lines written before there
    /// were several axes have none and read as `x`, the single axis's name.
    #[serde(default = "first_axis")]
    pub axis: String,
    /// `drive_logic::Transition::name`: `enabled`, `quick_stop`, `watchdog_tripped`, ...
    pub transition: String,
    /// The event's value (the drive's status bits at the transition).
    pub value: u64,
}

fn first_axis() -> String {
    "x".to_string()
}

impl DriveTransitionRecord {
    pub const KIND: &'static str = "drive";

    pub fn new(t_s: f64, axis: &str, transition: &str, value: u64) -> Self {
        Self {
            t_s,
            kind: Self::KIND.to_string(),
            axis: axis.to_string(),
            transition: transition.to_string(),
            value,
        }
    }
}

/// The drive transitions of the run folder `dir`, in file order; a missing file or a line that
/// is not a drive transition record yields nothing for it.
pub fn read_drive_transitions(dir: &Path) -> Vec<DriveTransitionRecord> {
    let text = std::fs::read_to_string(dir.join(IO_EVENTS_FILE)).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<DriveTransitionRecord>(l).ok())
        .filter(|r| r.kind == DriveTransitionRecord::KIND)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_through_the_file() {
        let dir = std::env::temp_dir().join(format!("fx_io_records_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = DriveTransitionRecord::new(0.079, "x", "enabled", 1);
        let b = DriveTransitionRecord::new(0.5575, "z", "quick_stop", 4);
        // A line of a single-axis run written before records named their axis.
        let old = r#"{"t_s":0.6,"kind":"drive","transition":"watchdog_tripped","value":28}"#;
        let text = format!(
            "{}\n{{\"kind\":\"other\"}}\nnot json\n{}\n{old}\n",
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
        std::fs::write(dir.join(IO_EVENTS_FILE), text).unwrap();
        let c = DriveTransitionRecord::new(0.6, "x", "watchdog_tripped", 28);
        assert_eq!(read_drive_transitions(&dir), vec![a, b, c]);
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(read_drive_transitions(&dir).is_empty());
    }
}
