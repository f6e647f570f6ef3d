//! The built-in fault catalogue: one scenario per fault kind, timed inside the first move
//! (the paper's 0 -> 0.9 m move lasts about 0.95 s: accelerating until ~0.47 s), with the
//! documented expected reaction. The EtherCAT rows run over the wire, on the virtual drive
//! (`Entry::on_wire`). `flexaxis faults --scenario NAME` runs one, `--all` all.
//! An entry holds what is the campaign's (onset, window, magnitude, expected reaction, the
//! README's text); what is the kind's (its name, magnitude unit and range, who injects it, how
//! the verdict classes it) is its row of `ipc_types::faults::KINDS`.

use ipc_types::faults::{Fault, FaultKind, Reaction, Scenario};

/// One catalogue entry: its name (the fault's name) and the reason for its expectation.
#[derive(Debug, Clone)]
pub struct Entry {
    pub scenario: Scenario,
    /// What detects it and why the reaction is the right one (README table).
    pub detected_by: &'static str,
    /// Detection time bound the design promises, as text.
    pub within: &'static str,
    /// It runs over the wire: `--backend ethercat --virtual` (root: a veth pair), the drive
    /// at the other end of the cable.
    pub on_wire: bool,
}

impl Entry {
    /// The same entry, run over the wire.
    fn on_wire(self) -> Self {
        Self {
            on_wire: true,
            ..self
        }
    }

    pub fn fault(&self) -> &Fault {
        &self.scenario.faults[0]
    }

    pub fn name(&self) -> &str {
        &self.fault().name
    }
}

// One row of the catalogue table: the arguments are its columns. The entry is named after its
// kind (the kinds table's name).
fn entry(
    kind: FaultKind,
    at_s: f64,
    duration_s: f64,
    magnitude: f64,
    expect: Reaction,
    detected_by: &'static str,
    within: &'static str,
) -> Entry {
    named(
        kind.name().to_string(),
        kind,
        (at_s, duration_s, magnitude),
        expect,
        detected_by,
        within,
    )
}

// A second entry of a kind whose reaction depends on the window: named `<kind>_<suffix>`.
#[allow(clippy::too_many_arguments)]
fn variant(
    kind: FaultKind,
    suffix: &str,
    at_s: f64,
    duration_s: f64,
    magnitude: f64,
    expect: Reaction,
    detected_by: &'static str,
    within: &'static str,
) -> Entry {
    named(
        format!("{}_{suffix}", kind.name()),
        kind,
        (at_s, duration_s, magnitude),
        expect,
        detected_by,
        within,
    )
}

fn named(
    name: String,
    kind: FaultKind,
    (at_s, duration_s, magnitude): (f64, f64, f64),
    expect: Reaction,
    detected_by: &'static str,
    within: &'static str,
) -> Entry {
    Entry {
        scenario: Scenario {
            faults: vec![Fault {
                name,
                kind,
                at_s,
                duration_s,
                magnitude,
                expect,
                axis: None,
            }],
        },
        detected_by,
        within,
        on_wire: kind.site() == ipc_types::faults::FaultSite::VirtualDrive,
    }
}

/// Every built-in scenario for the default configuration (drive watchdog 5 ms).
pub fn all() -> Vec<Entry> {
    all_for_watchdog(DEFAULT_WATCHDOG_S)
}

/// The drive watchdog of the embedded launch file, s.
pub const DEFAULT_WATCHDOG_S: f64 = 5e-3;

/// Every built-in scenario, one per [`FaultKind`] (plus short/long variants where the reaction
/// depends on the length), for a drive watchdog of `watchdog_s`: the faults whose reaction is
/// the watchdog's (long frame loss, freezes, the down-time of a restart) last at least three
/// watchdog times, so that the watchdog certainly fires.
pub fn all_for_watchdog(watchdog_s: f64) -> Vec<Entry> {
    use FaultKind::*;
    use Reaction::*;
    let beyond_watchdog = |at_least: f64| at_least.max(3.0 * watchdog_s);
    vec![
        entry(AccelStuck, 0.1, 0.0, 0.0, Degrade,
            "controller plausibility: a2 bit-identical for 20 cycles while the applied force changes",
            "20-30 ms"),
        entry(AccelDropout, 0.1, 0.0, 0.0, Degrade,
            "controller plausibility (a silent accelerometer reads a constant 0)", "20-30 ms"),
        entry(AccelSaturated, 0.1, 0.0, 490.0, Degrade,
            "drive sensor check: reading at the +-50 g rail -> ACCELEROMETER flag, a2 = 0", "1 sample"),
        entry(AccelBias, 0.1, 0.0, 2.0, Continue,
            "not detectable (a plausible reading); tolerated: static force error m2 b = 92 N",
            "-"),
        entry(AccelNoise, 0.1, 0.3, 5.0, Continue,
            "not detectable (plausible); tolerated: m2 x 5 m/s^2 = 230 N rms of force noise", "-"),
        entry(AccelNan, 0.1, 0.0, 0.0, Degrade,
            "drive sensor check: NaN -> ACCELEROMETER flag, a2 = 0", "1 sample"),
        entry(EncoderJump, 0.1, 0.0, 0.02, Fault,
            "drive sensor check: step beyond 10 m/s x Ts -> ENCODER flag (latched) -> controller Fault",
            "1 sample"),
        entry(EncoderFrozen, 0.1, 0.0, 0.0, Fault,
            "controller plausibility: count bit-identical for 10 cycles while |v_ref| > 0.01 m/s",
            "10 ms"),
        entry(LaserOutOfRange, 0.1, 0.0, 0.0, Continue,
            "not needed: the laser only verifies (laser_valid = 0, moves.json has no laser metrics)",
            "-"),
        variant(FramesDropped, "short", 0.1, 0.002, 0.0, Degrade,
            "controller: sensor_stale (no fresh frame), no command for 2 cycles; the drive then reports holding a 3 ms old command: jitter budget (2 ms > accfb maximum)",
            "1 cycle (stale), 3 cycles (budget)"),
        variant(FramesDropped, "long", 0.1, beyond_watchdog(0.1), 0.0, Fault,
            "controller: no fresh frame for 0.8 x watchdog_ms -> Fault, disables the drive (before the drive's watchdog, the backstop, would trip)",
            "0.8 x watchdog_ms"),
        entry(FramesDelayed, 0.1, 0.3, 0.0008, Degrade,
            "controller jitter budget: used 1.3 ms old (< stale 2 ms), end-to-end ~1.5 ms > accfb maximum 1.35 ms",
            "~5 ms (the end-to-end latency comes back in a delayed frame)"),
        entry(FramesRepeated, 0.1, 0.3, 0.0, Continue,
            "controller sequence gate: the copy is rejected (repeated_sequence), counted", "1 cycle"),
        entry(IoLatency, 0.1, 0.3, 0.001, Degrade,
            "controller jitter budget: the I/O process does every cycle's work 1 ms late, so frames come late (stale) and the drive holds commands longer than the accfb maximum",
            "~5 ms"),
        entry(IoJitter, 0.1, 0.3, 0.0009, Degrade,
            "controller jitter budget (a sample over the accfb maximum)", "1 window"),
        entry(ControllerLatency, 0.1, 0.05, 0.0012, Degrade,
            "controller jitter budget: frame age at use 1.5 ms > accfb maximum (the 1.2 ms compute overruns the period: the loop skips one in six)",
            "1 cycle"),
        entry(ControllerJitter, 0.1, 0.3, 0.0015, Degrade,
            "controller jitter budget (a sample over the accfb maximum)", "1 window"),
        entry(CpuHog, 0.1, 0.5, 0.0, Continue,
            "none needed: SCHED_FIFO 90 is not preempted by a normal-priority hog (degrades when FIFO is refused)",
            "-"),
        entry(KillIo, 0.1, 0.0, 0.0, Fault,
            "controller: no fresh frame for 0.8 x watchdog_ms -> Fault (the drive dies with its process)",
            "0.8 x watchdog_ms"),
        entry(KillController, 0.1, 0.0, 0.0, DriveQuickStop,
            "drive watchdog: no command for watchdog_ms -> quick stop, torque off, latched", "watchdog_ms"),
        entry(KillTrajectory, 0.1, 0.0, 0.0, Continue,
            "none needed: the controller plays the plan it holds to its end, then holds", "-"),
        entry(FreezeIo, 0.1, beyond_watchdog(0.05), 0.0, DriveQuickStop,
            "the drive (a device of its own) gets no command from its frozen master: its watchdog trips after watchdog_ms and it quick-stops; the controller faults on stale frames at 0.8 x watchdog_ms",
            "0.8 x watchdog_ms (controller), watchdog_ms (drive)"),
        entry(FreezeController, 0.1, beyond_watchdog(0.05), 0.0, DriveQuickStop,
            "drive watchdog (watchdog_ms); on waking the controller sees WATCHDOG_TRIPPED, faults and sends enable = 0: it never resumes",
            "watchdog_ms"),
        entry(FreezeTrajectory, 0.1, 0.2, 0.0, Continue,
            "none needed: the controller never waits on the trajectory process", "-"),
        entry(RestartIo, 0.1, beyond_watchdog(0.05), 0.0, Fault,
            "controller: stale frames, then the new drive's frames restart at seq 1 (rejected as stale sequence)",
            "watchdog_ms"),
        entry(RestartController, 0.1, beyond_watchdog(0.05), 0.0, DriveQuickStop,
            "drive watchdog during the gap; the new controller starts Idle (enable = 0) and never resumes the move",
            "watchdog_ms"),
        entry(RestartTrajectory, 0.1, beyond_watchdog(0.05), 0.0, Continue,
            "none needed: the controller finishes the plan it holds", "-"),
        entry(KillLauncher, 0.1, 0.0, 0.0, Shutdown,
            "children: PR_SET_PDEATHSIG (SIGTERM); shared memory: removed by the last child on its way out (and by the next launcher's stale-namespace clean-up)",
            "1 s"),
        entry(MoveOutsideStroke, 0.0, 0.0, 0.3, Refuse,
            "launcher configuration check (and the planner's validate_move)", "before start"),
        entry(LimitNonPositive, 0.0, 0.0, 0.0, Refuse,
            "launcher configuration check (and the planner's validate_move)", "before start"),
        entry(LimitNan, 0.0, 0.0, 0.0, Refuse,
            "launcher configuration check (and the planner's validate_move)", "before start"),
        entry(InfeasiblePlan, 0.0, 0.0, 500.0, Refuse,
            "trajectory drive-limit check: StartCycles refused with the planner's reason", "before motion"),
        entry(SecondPublisher, 0.1, 0.0, 5000.0, Refuse,
            "iceoryx2: the drive-command service admits one publisher", "at once"),
        entry(MalformedRequest, 0.1, 0.0, 0.0, Refuse,
            "trajectory: SupervisorCommand validation (bad kind code, reserved bytes) -> BadRequest",
            "at once"),
        entry(OutOfOrderRequest, 0.1, 0.0, 0.0, Refuse,
            "trajectory: sequence gate (stale seq) -> ignored, counted", "at once"),
        // Over the wire: the EtherCAT backend on the virtual drive.
        entry(CablePulled, 0.1, beyond_watchdog(0.05), 0.0, DriveQuickStop,
            "master: the exchanges time out, no frame is published (stale_samples); the controller faults on stale frames at 0.8 x watchdog_ms, but its disable cannot reach the drive: the drive's sync-manager watchdog (0x8130) quick-stops the axis",
            "0.8 x watchdog_ms (controller), watchdog_ms (drive)"),
        entry(FramesLost, 0.1, 0.0, 1.0, Degrade,
            "master: the lost frame is resent after the PDU timeout (one controller period), so that sample comes a cycle late; the controller's jitter budget catches the late frame",
            "1 cycle"),
        entry(DriveFault, 0.1, 0.0, f64::from(0x2310u16), Fault,
            "drive: statusword fault bit and 0x603F = 0x2310 (over current), its fault reaction brakes at quick_stop_decel; master: DRIVE flag -> controller Fault, disables the drive",
            "1 cycle"),
        entry(WorkingCounterError, 0.1, 0.0, 3.0, Degrade,
            "master: the working counter is not the ring's, so the inputs of that exchange are not used; of 3 such answers one is a sample's (two exchanges a cycle: the sample, the new command), which is not published (stale_samples): the controller sends no command that cycle and the drive then holds a 2 ms old command: jitter budget",
            "1 cycle"),
        named("drive_watchdog".into(), FreezeIo, (0.1, beyond_watchdog(0.05), 0.0), DriveQuickStop,
            "the drive on the wire (a device of its own) gets no frame from its frozen master: its sync-manager watchdog trips after watchdog_ms (0x8130) and it quick-stops; the controller faults on stale frames at 0.8 x watchdog_ms",
            "watchdog_ms").on_wire(),
    ]
}

/// The entry named `name`.
pub fn find(name: &str) -> Option<Entry> {
    all().into_iter().find(|e| e.name() == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_is_covered_and_every_entry_validates() {
        let all = all();
        for k in FaultKind::ALL {
            assert!(
                all.iter().any(|e| e.fault().kind == k),
                "no catalogue entry for {}",
                k.name()
            );
        }
        for e in &all {
            e.scenario
                .validate()
                .unwrap_or_else(|err| panic!("{}: {err}", e.name()));
        }
        // What runs on the wire: every fault of the virtual drive's site, and the freeze
        // of the master whose reaction is the drive's own watchdog.
        for e in &all {
            let wire_site = e.fault().kind.site() == ipc_types::faults::FaultSite::VirtualDrive;
            assert!(!wire_site || e.on_wire, "{} needs the wire", e.name());
        }
        assert!(all
            .iter()
            .any(|e| e.on_wire && e.fault().kind == FaultKind::FreezeIo));
        let mut names: Vec<_> = all.iter().map(|e| e.name().to_string()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), all.len(), "names are unique");
    }
}
