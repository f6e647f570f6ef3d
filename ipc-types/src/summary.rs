//! What the real-time processes count, as they write it at the end of a run
//! (`controller_summary.json`, `io_summary.json`) and as the launcher, the report, the fault
//! verdicts and the tests read it back: one type per file, written and read by the same code.
//!
//! The top level of each file is the single-axis summary of the FIRST axis (the keys a
//! single-axis run always had); `axes` holds every axis by name, in the machine's order.
//! Counters of the machine's containers (one frame and one command for all axes) are the
//! machine's. It must not compute anything: the processes fill it, the launcher reads it.

use indexmap::IndexMap;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use std::path::Path;

/// The controller's file in the run folder.
pub const CONTROLLER_SUMMARY_FILE: &str = "controller_summary.json";
/// The I/O process's file in the run folder.
pub const IO_SUMMARY_FILE: &str = "io_summary.json";

/// Why a summary could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: String,
        source: serde_json::Error,
    },
}

/// `controller_summary.json`: the controller loop's counters and every axis's final state.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSummary {
    pub cycles: u64,
    pub missed_deadlines: u64,
    pub commands: u64,
    pub telemetry_not_delivered: u64,
    pub frames_accepted: u64,
    pub frames_rejected: u64,
    pub frame_gaps: u64,
    pub chunks_rejected: u64,
    pub requests_rejected: u64,
    /// Cycles in which only some axes commanded: nothing was sent.
    pub commands_withdrawn: u64,
    /// Stops of every axis along the path because one axis stopped or faulted.
    pub machine_stops: u64,
    pub latency_samples_dropped: u64,
    /// SIGINT/SIGTERM from someone other than the launcher while it lived, ignored.
    pub ignored_stop_signals: u64,
    /// The first axis's final state (`idle`, `fault`, ...).
    pub final_state: String,
    /// The first axis's final law (`accfb`, `industrial`).
    pub final_law: String,
    pub axes: IndexMap<String, ControllerAxisSummary>,
}

/// One axis of [`ControllerSummary`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerAxisSummary {
    pub final_state: String,
    pub final_law: String,
    pub frames_rejected: u64,
    pub chunks_rejected: u64,
}

/// `io_summary.json`: the I/O loop's counters, every drive and every axis's final truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoSummary {
    pub sub_ticks: u64,
    pub missed_sub_ticks: u64,
    pub frames_published: u64,
    pub frames_missed: u64,
    pub publish_failures: u64,
    /// Sample instants at which the hardware gave nothing new (a failed bus exchange).
    #[serde(default)]
    pub stale_samples: u64,
    /// Sample instants the I/O loop woke too late for on hardware that samples when asked.
    #[serde(default)]
    pub late_samples: u64,
    pub commands: CommandCounts,
    /// The first axis's drive.
    pub drive: DriveSummary,
    /// The first axis's true plant state at the end (simulation only).
    pub final_plant: Option<PlantTruth>,
    pub axes: IndexMap<String, IoAxisSummary>,
    pub faults: FaultSummary,
    pub events_dropped: u64,
    pub ignored_stop_signals: u64,
    pub latency_dropped: u64,
    /// The fieldbus's counters, on a backend with one (EtherCAT).
    #[serde(default)]
    pub bus: Option<BusCounts>,
}

/// What the master counted on its fieldbus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusCounts {
    /// Process-data exchanges (one at every sample, one more when a target changes).
    pub exchanges: u64,
    /// Exchanges that got no answer after every resend (frames lost, the cable pulled).
    pub failed_exchanges: u64,
    /// Exchanges answered with a working counter the ring does not give (a device that did
    /// not process its data): their inputs are not used.
    pub wkc_errors: u64,
}

/// The drive commands the I/O process received (one container for every axis).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandCounts {
    pub received: u64,
    pub accepted: u64,
    pub rejected: u64,
    /// Rejections by reason (the reason's name), only the reasons that occurred.
    pub rejected_by_kind: IndexMap<String, u64>,
    /// Rejected slots by axis name, only the axes that had any.
    pub rejected_by_axis: IndexMap<String, u64>,
    pub rejected_container: u64,
    pub seq_gaps: u64,
    /// The first axis's drive's ignored commands (enable=1 while latched off).
    pub ignored: u64,
    pub receive_failures: u64,
    pub stream_restarts: u64,
}

/// One drive's final state and counters.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSummary {
    /// `disabled`, `enabled`, `quick_stopping`, `torque_off`.
    pub state: String,
    /// One key for every way a run ends: no torque (disabled, or the latched torque off of a
    /// watchdog trip) and the holding brake engaged.
    pub torque_off: bool,
    pub status_bits: u32,
    pub fault_bits: u32,
    pub enables: u64,
    pub quick_stops: u64,
    pub watchdog_trips: u64,
    pub latch_clears: u64,
    pub saturations: u64,
    pub last_cmd_seq: u64,
    /// N.
    pub applied_force: f64,
    /// Commands with enable=1 ignored while the drive was latched off.
    pub ignored: u64,
    /// This axis's command slots rejected.
    pub rejected_slots: u64,
}

/// A plant's true state (m, m/s).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantTruth {
    pub x1: f64,
    pub v1: f64,
    pub x2: f64,
    pub v2: f64,
}

/// One axis of [`IoSummary`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IoAxisSummary {
    pub drive: DriveSummary,
    pub final_plant: Option<PlantTruth>,
    pub sensor_checks: SensorChecks,
}

/// The drive's own checks of an axis's sensors: readings it flagged and replaced.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorChecks {
    pub accel_flagged: u64,
    pub encoder_flagged: u64,
}

/// What the I/O process injected (`flexaxis run --faults`) and flagged.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSummary {
    pub injected: Vec<InjectedFault>,
    pub loop_delays: u64,
    pub delayed_frames_overflow: u64,
    /// The first axis's flagged accelerometer readings.
    pub accel_flagged: u64,
    /// The first axis's flagged encoder readings.
    pub encoder_flagged: u64,
    /// The monotonic instant the scenario's times count from, ns (0: no scenario).
    pub t0_ns: u64,
}

/// One armed fault of the scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InjectedFault {
    pub name: String,
    /// The fault kind's name.
    pub kind: String,
    pub hits: u64,
    /// The axis a sensor fault acts on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<String>,
}

impl ControllerSummary {
    pub fn load(path: &Path) -> Result<Self, SummaryError> {
        read(path)
    }

    pub fn save(&self, path: &Path) -> Result<(), SummaryError> {
        write(path, self)
    }
}

impl IoSummary {
    pub fn load(path: &Path) -> Result<Self, SummaryError> {
        read(path)
    }

    pub fn save(&self, path: &Path) -> Result<(), SummaryError> {
        write(path, self)
    }

    /// Every axis's drive by name; a summary written without `axes` has its one top-level
    /// drive under no name.
    pub fn drives(&self) -> Vec<(&str, &DriveSummary)> {
        if self.axes.is_empty() {
            vec![("", &self.drive)]
        } else {
            self.axes
                .iter()
                .map(|(n, a)| (n.as_str(), &a.drive))
                .collect()
        }
    }
}

fn read<T: DeserializeOwned>(path: &Path) -> Result<T, SummaryError> {
    let text = std::fs::read_to_string(path).map_err(|source| SummaryError::Io {
        path: path.display().to_string(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| SummaryError::Json {
        path: path.display().to_string(),
        source,
    })
}

fn write<T: Serialize>(path: &Path, value: &T) -> Result<(), SummaryError> {
    let json = |source| SummaryError::Json {
        path: path.display().to_string(),
        source,
    };
    let text = serde_json::to_string_pretty(value).map_err(json)? + "\n";
    std::fs::write(path, text).map_err(|source| SummaryError::Io {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn io_summary() -> IoSummary {
        let drive = DriveSummary {
            state: "disabled".into(),
            torque_off: true,
            status_bits: 8,
            enables: 1,
            quick_stops: 1,
            last_cmd_seq: 3757,
            ..DriveSummary::default()
        };
        let mut axes = IndexMap::new();
        for name in ["x", "y", "z"] {
            axes.insert(
                name.to_string(),
                IoAxisSummary {
                    drive: drive.clone(),
                    final_plant: Some(PlantTruth {
                        x1: 0.315,
                        x2: 0.315,
                        ..PlantTruth::default()
                    }),
                    sensor_checks: SensorChecks::default(),
                },
            );
        }
        IoSummary {
            drive,
            axes,
            faults: FaultSummary {
                injected: vec![InjectedFault {
                    name: "enc".into(),
                    kind: "encoder_jump".into(),
                    hits: 3,
                    axis: Some("y".into()),
                }],
                ..FaultSummary::default()
            },
            ..IoSummary::default()
        }
    }

    #[test]
    fn io_summary_round_trips_through_its_file_and_keeps_the_axis_order() {
        let dir = std::env::temp_dir().join(format!("flexaxis-summary-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(IO_SUMMARY_FILE);
        let mut s = io_summary();
        s.axes.move_index(2, 0); // z, x, y: not alphabetical
        s.save(&path).unwrap();
        let back = IoSummary::load(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(back, s);
        let names: Vec<_> = back.drives().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["z", "x", "y"]);
    }

    #[test]
    fn an_unknown_key_is_refused_with_its_name() {
        let mut v = serde_json::to_value(ControllerSummary::default()).unwrap();
        v["cycels"] = 3.into();
        let err = serde_json::from_value::<ControllerSummary>(v).unwrap_err();
        assert!(err.to_string().contains("cycels"), "{err}");
    }

    #[test]
    fn a_missing_file_names_its_path() {
        let err =
            ControllerSummary::load(Path::new("/nonexistent/controller_summary.json")).unwrap_err();
        assert!(
            err.to_string()
                .contains("/nonexistent/controller_summary.json"),
            "{err}"
        );
    }
}
