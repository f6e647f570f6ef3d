//! The fault campaign on the wire: the faults of a scenario that the virtual drive injects
//! (site [`FaultSite::VirtualDrive`]: cable pulled, frames lost, drive fault, working-counter
//! error), thrown at their onset after the first move's start, and the bus that carries them
//! ([`FaultedBus`], what the wire server serves in a fault run).
//!
//! Owns when a fault fires and which switch of [`VirtualBus`] it throws; what a switch does is
//! the bus's. It must not read files or clocks: the start comes from a
//! [`ipc_types::faults::StartClock`] (its own thread polls the run folder) and time is passed in.

use ipc_types::faults::{FaultKind, FaultSite, Scenario, ScenarioError, StartClock};
use serde::{Deserialize, Serialize};

use crate::bus::{Disposition, VirtualBus};
use crate::server::FrameEndpoint;

/// One wire fault of the scenario.
#[derive(Debug, Clone)]
struct Planned {
    name: String,
    kind: FaultKind,
    start_ns: u64,
    duration_ns: u64,
    magnitude: f64,
    axis: usize,
    thrown_at_ns: Option<u64>,
}

/// A fault the virtual drive threw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThrownFault {
    pub name: String,
    pub kind: String,
    /// When, CLOCK_MONOTONIC ns.
    pub at_ns: u64,
    /// What the bus answered (`ok`, or why the switch could not be thrown).
    pub result: String,
}

/// The wire faults of a scenario and their progress.
#[derive(Debug)]
pub struct WireFaults {
    planned: Vec<Planned>,
    clock: StartClock,
    thrown: Vec<ThrownFault>,
}

impl WireFaults {
    /// The faults of `scenario` at the virtual drive's site, timed from `clock`'s start; axis
    /// names resolve against `axis_names` (the run's).
    pub fn new(
        scenario: &Scenario,
        clock: StartClock,
        axis_names: &[&str],
    ) -> Result<Self, ScenarioError> {
        let axes = scenario.axis_indices(axis_names)?;
        let planned: Vec<Planned> = scenario
            .faults
            .iter()
            .zip(axes)
            .filter(|(f, _)| f.kind.site() == FaultSite::VirtualDrive)
            .map(|(f, axis)| Planned {
                name: f.name.clone(),
                kind: f.kind,
                start_ns: f.start_ns(),
                duration_ns: f.end_ns().saturating_sub(f.start_ns()),
                magnitude: f.magnitude,
                axis,
                thrown_at_ns: None,
            })
            .collect();
        let thrown = Vec::with_capacity(planned.len());
        Ok(Self {
            planned,
            clock,
            thrown,
        })
    }

    /// Whether the scenario has any fault for the wire.
    pub fn is_empty(&self) -> bool {
        self.planned.is_empty()
    }

    /// Throws on `bus` every fault whose onset has come at `now_ns`. A fault is thrown once.
    pub fn throw_due(&mut self, bus: &mut VirtualBus, now_ns: u64) {
        let t0 = self.clock.t0_ns();
        if t0 == 0 {
            return;
        }
        let since = now_ns.saturating_sub(t0);
        for p in self.planned.iter_mut() {
            if p.thrown_at_ns.is_some() || since < p.start_ns {
                continue;
            }
            p.thrown_at_ns = Some(now_ns);
            // Whole numbers by validation (`Magnitude::integer`).
            let count = p.magnitude as u64;
            let result = match p.kind {
                FaultKind::CablePulled => {
                    bus.pull_cable(now_ns, p.duration_ns);
                    Ok(())
                }
                FaultKind::FramesLost => {
                    bus.drop_next_frames(count);
                    Ok(())
                }
                FaultKind::DriveFault => bus
                    .raise_drive_fault(p.axis, p.magnitude as u16, now_ns)
                    .map_err(|e| e.to_string()),
                FaultKind::WorkingCounterError => {
                    bus.corrupt_next_working_counters(count);
                    Ok(())
                }
                other => Err(format!("`{}` is not a fault of the wire", other.name())),
            };
            self.thrown.push(ThrownFault {
                name: p.name.clone(),
                kind: p.kind.name().to_string(),
                at_ns: now_ns,
                result: result.err().unwrap_or_else(|| "ok".into()),
            });
        }
    }

    /// The faults thrown so far, in order.
    pub fn thrown(&self) -> &[ThrownFault] {
        &self.thrown
    }
}

/// The run's bus with its wire faults: what the server serves in a fault run. Due faults are
/// thrown before each frame and each poll.
#[derive(Debug)]
pub struct FaultedBus {
    pub bus: VirtualBus,
    pub faults: Option<WireFaults>,
}

impl FrameEndpoint for FaultedBus {
    fn process(&mut self, frame: &mut [u8], now_ns: u64) -> Disposition {
        if let Some(f) = self.faults.as_mut() {
            f.throw_due(&mut self.bus, now_ns);
        }
        self.bus.process(frame, now_ns)
    }

    fn poll(&mut self, now_ns: u64) {
        if let Some(f) = self.faults.as_mut() {
            f.throw_due(&mut self.bus, now_ns);
        }
        self.bus.poll(now_ns);
    }
}
