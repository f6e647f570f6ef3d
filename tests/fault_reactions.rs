//! Fault reactions on a virtual runtime: the documented reaction of every sensor, frame, timing
//! and process fault of the catalogue (`flexaxis::faults::catalogue`), checked deterministically
//! without the host's scheduler.
//!
//! [`VirtualRuntime`] composes the same pure logic the three processes run, on a simulated clock:
//! - the I/O process: `IoLoop` on the configuration's `SimulatedBackend` and `DriveLogic`, woken
//!   on its sub-tick grid as `flexaxis_io::process::run` does (`Periodic` semantics: a late
//!   wake-up skips the deadlines it passed), with the injected I/O sleep of
//!   `IoLoop::injected_delay_ns` between the wake-up and the sub-tick, and the scenario's
//!   `IoFaults` (sensor and frame faults);
//! - the controller process: `AxisController` with the budget of `budget::resolve`, woken at
//!   `epoch + k Ts + phase` as `flexaxis_controller::process` does: receive everything, sleep the
//!   injected controller latency/jitter (`DelaySchedule`), then compute and send;
//! - the trajectory process as a stub: it sends Enable, streams the plan (`work_cycle::chunks`
//!   of the configured move) and sends StartPlan, then only waits, as the real one does while
//!   the controller plays the plan;
//! - the launcher's process faults: kill (the process runs no more), freeze (no step in
//!   `[onset, onset + duration)`, then it resumes late with whatever its channels hold) and
//!   restart (kill, then a fresh instance with fresh subscribers after [`RESTART_GAP_NS`]; a
//!   new I/O process simulates a new plant at rest at `move.start`, as the real one does);
//! - the iceoryx2 channels as FIFOs of the services' subscriber buffers
//!   (`ipc_types::services`): sensor frames and drive commands keep the newest 2 (safe
//!   overflow drops the oldest), history 0 (a new subscriber sees only what comes after it).
//!
//! Every step of every process runs at an exact simulated instant, in time order; computing takes
//! no time. What it does not model: the scheduler (so no `cpu_hog`, no host stalls, no compute
//! time), iceoryx2 itself, process boundaries (start-up, READY, node clean-up), the launcher's
//! recorder. The real multi-process campaign (`flexaxis faults --all`) covers those, and the
//! faults this file cannot emulate: `cpu_hog`, `kill_launcher`, `second_publisher`,
//! `malformed_request`, `out_of_order_request` and the configuration faults
//! (`move_outside_stroke`, `limit_non_positive`, `limit_nan`, `infeasible_plan`, also checked by
//! the configuration and planner unit tests). The EtherCAT rows (`cable_pulled`,
//! `frames_lost`, `drive_fault`, `working_counter_error`, `drive_watchdog`) need the wire: the
//! campaign runs them over a veth pair on the virtual drive (root), and the virtual drive's
//! own tests (`services/virtual-drive/tests/bus.rs`) check each switch and its timing.
//!
//! The observed reaction is classified as `flexaxis::faults::verdict` does (the most severe of
//! degraded, controlled_stop, fault and a drive watchdog trip over
//! `[onset, onset + duration + SETTLE_S]`), except that budget events count for every fault:
//! without a host there are no host stalls to excuse. The load excursion |x2 - x2_ref| takes the
//! true plant at each controller cycle and that cycle's reference.

use flexaxis::faults::catalogue::{self, Entry};
use flexaxis::faults::inject::SETTLE_S;
use flexaxis::faults::verdict::RIDE_THROUGH_EXCURSION_M;
use flexaxis_controller::axis::{ACCEL_STUCK_CYCLES, ENCODER_FROZEN_CYCLES};
use flexaxis_controller::budget::{self, BudgetLimits};
use flexaxis_io::drive_logic::{DriveState, StopCause};
use flexaxis_io::DriveBackend;
use flexaxis_tests::virtual_runtime::{
    move_start_ns, Cycle, DriveMark, Event, Record, VirtualRuntime,
};
use ipc_types::faults::{Fault, FaultKind, Reaction, Scenario};
use ipc_types::messages::{AxisState, EventKind, LawCode};
use ipc_types::{Config, LawKind};
use std::sync::OnceLock;

fn config() -> &'static Config {
    static CFG: OnceLock<Config> = OnceLock::new();
    CFG.get_or_init(|| {
        flexaxis::run::load_single_axis_launch(None).expect("the embedded launch file loads")
    })
}

fn budget_limits() -> BudgetLimits {
    static B: OnceLock<BudgetLimits> = OnceLock::new();
    *B.get_or_init(|| budget::resolve(config(), 10).expect("the default budget resolves"))
}

// ---- the verdict ----

/// Event kinds that count as detecting a fault (`verdict.rs`'s list).
const DETECTING: [EventKind; 11] = [
    EventKind::SensorStale,
    EventKind::SensorRejected,
    EventKind::AccelFault,
    EventKind::EncoderFault,
    EventKind::DriveWatchdog,
    EventKind::Fault,
    EventKind::Degraded,
    EventKind::ControlledStop,
    EventKind::BudgetMaxExceeded,
    EventKind::BudgetPercentileExceeded,
    EventKind::DeadlineMisses,
];

#[derive(Debug)]
struct Observed {
    reaction: Reaction,
    /// First detecting event (or drive trip) after the onset: (s after the onset, what).
    detected: Option<(f64, String)>,
    /// When the event that decided the reaction happened, s after the onset.
    reacted_after_s: Option<f64>,
    peak_excursion_m: Option<f64>,
    peak_after_s: Option<f64>,
}

/// A fault's run: the runtime with its scenario, from the epoch to the end of the observation.
struct FaultRun {
    fault: Fault,
    onset_ns: u64,
    end_ns: u64,
    rec: Record,
    io_drive_state: Option<DriveState>,
    /// Drive commands the I/O loop's gate refused.
    io_rejected_commands: u64,
    final_state: Option<AxisState>,
}

impl FaultRun {
    fn new(fault: Fault) -> Self {
        let t0 = move_start_ns(config());
        let onset_ns = t0 + fault.start_ns();
        let end_ns = onset_ns + ((fault.duration_s + SETTLE_S) * 1e9).round() as u64;
        let mut rt = VirtualRuntime::new(
            config(),
            budget_limits(),
            Scenario {
                faults: vec![fault.clone()],
            },
        );
        rt.run_until(end_ns);
        Self {
            fault,
            onset_ns,
            end_ns,
            io_drive_state: rt.io().map(|io| io.drive(0).state()),
            io_rejected_commands: rt.io().map_or(0, |io| io.gate().rejects.total()),
            final_state: rt.axis().map(|a| a.state()),
            rec: rt.rec,
        }
    }

    fn since_onset_s(&self, t_ns: u64) -> f64 {
        (t_ns as f64 - self.onset_ns as f64) * 1e-9
    }

    fn in_window(&self, t_ns: u64) -> bool {
        t_ns >= self.onset_ns && t_ns <= self.end_ns
    }

    fn window_events(&self) -> impl Iterator<Item = &Event> {
        self.rec.events.iter().filter(|e| self.in_window(e.t_ns))
    }

    fn first_event(&self, kind: EventKind) -> Option<u64> {
        self.window_events()
            .find(|e| e.kind == kind)
            .map(|e| e.t_ns)
    }

    fn first_trip(&self) -> Option<u64> {
        self.rec
            .drive
            .iter()
            .find(|(t, m)| self.in_window(*t) && *m == DriveMark::WatchdogTripped)
            .map(|(t, _)| *t)
    }

    fn observe(&self) -> Observed {
        let mut reaction = Reaction::Continue;
        let mut decided = None;
        for (kind, r) in [
            (EventKind::Degraded, Reaction::Degrade),
            (EventKind::ControlledStop, Reaction::ControlledStop),
            (EventKind::Fault, Reaction::Fault),
        ] {
            if let Some(t) = self.first_event(kind) {
                reaction = r;
                decided = Some(t);
            }
        }
        let trip = self.first_trip();
        if let Some(t) = trip {
            reaction = Reaction::DriveQuickStop;
            decided = Some(t);
        }
        let detected = self
            .window_events()
            .filter(|e| DETECTING.contains(&e.kind))
            .map(|e| (e.t_ns, e.kind.name().to_string()))
            .chain(trip.map(|t| (t, "drive watchdog".to_string())))
            .min_by_key(|e| e.0)
            .map(|(t, what)| (self.since_onset_s(t), what));
        let peak = self
            .rec
            .cycles
            .iter()
            .filter(|c| self.in_window(c.t_ns))
            .filter_map(|c| c.x2.map(|x2| ((x2 - c.x2_ref).abs(), c.t_ns)))
            .reduce(|a, b| if b.0 > a.0 { b } else { a });
        Observed {
            reaction,
            detected,
            reacted_after_s: decided.map(|t| self.since_onset_s(t)),
            peak_excursion_m: peak.map(|p| p.0),
            peak_after_s: peak.map(|p| self.since_onset_s(p.1)),
        }
    }

    /// The run's events (kind @ ms after the onset), for failure messages.
    fn events_text(&self) -> String {
        let mut parts: Vec<String> = Vec::new();
        for e in self.rec.events.iter().take(40) {
            parts.push(format!(
                "{}({:.0})@{:.1}ms",
                e.kind.name(),
                e.value,
                self.since_onset_s(e.t_ns) * 1e3
            ));
        }
        for (t, m) in self
            .rec
            .drive
            .iter()
            .filter(|(t, _)| *t >= self.onset_ns)
            .take(10)
        {
            parts.push(format!("drive {m:?}@{:.1}ms", self.since_onset_s(*t) * 1e3));
        }
        parts.join(", ")
    }

    /// The axis state of the last cycle before `t_ns`.
    fn state_before(&self, t_ns: u64) -> Option<AxisState> {
        self.rec
            .cycles
            .iter()
            .rev()
            .find(|c| c.t_ns < t_ns)
            .map(|c| c.state)
    }
}

/// Detection and reaction bounds a fault kind promises, s after the onset, derived from the
/// configuration (`None`: nothing may be detected).
struct Bounds {
    detect_s: Option<f64>,
    react_s: Option<f64>,
}

fn bounds(cfg: &Config, f: &Fault) -> Bounds {
    use FaultKind::*;
    let ts = 1.0 / cfg.controller.rate_hz;
    let watchdog = cfg.runtime.watchdog_ms * 1e-3;
    // The sample at the onset reaches the controller within its phase; one cycle of slack.
    let cycles = |n: u32| (n as f64 + 2.0) * ts;
    let within = |s: f64| Bounds {
        detect_s: Some(s),
        react_s: Some(s),
    };
    match f.kind {
        // 20 cycles in which the force changes by more than 1 N: not every cycle of a move does.
        AccelStuck | AccelDropout => within(2.0 * cycles(ACCEL_STUCK_CYCLES)),
        AccelSaturated | AccelNan | EncoderJump => within(cycles(0)),
        EncoderFrozen => within(cycles(ENCODER_FROZEN_CYCLES)),
        AccelBias | AccelNoise | LaserOutOfRange | KillTrajectory | FreezeTrajectory
        | RestartTrajectory => Bounds {
            detect_s: None,
            react_s: None,
        },
        // The first cycle without a fresh frame is stale; the drive's watchdog (no command for
        // watchdog_ms) and the controller's stale limit (as many cycles) decide the reaction.
        FramesDropped | KillIo | FreezeIo | RestartIo => Bounds {
            detect_s: Some(cycles(0)),
            react_s: Some(watchdog + cycles(0)),
        },
        FramesRepeated => Bounds {
            detect_s: Some(cycles(0)),
            react_s: None,
        },
        // A constant extra latency shows in the first frame (or command) it delays; the budget
        // must hand over before the stale frames it causes would fault the axis, which takes
        // the measured end-to-end latency to come back in a (delayed) frame.
        FramesDelayed | IoLatency | ControllerLatency => Bounds {
            detect_s: Some(f.magnitude + cycles(0)),
            react_s: Some(watchdog + cycles(0)),
        },
        // A random one: some time in its window.
        IoJitter | ControllerJitter => within(f.duration_s),
        KillController | FreezeController | RestartController => within(watchdog + cycles(0)),
        _ => panic!("{}: not emulated in this harness", f.name),
    }
}

// ---- checks ----

fn entry(name: &str) -> Entry {
    catalogue::find(name).unwrap_or_else(|| panic!("no catalogue entry {name}"))
}

/// Runs catalogue entry `name` and checks its documented reaction; returns the run for
/// fault-specific checks.
fn check(name: &str) -> FaultRun {
    let fault = entry(name).fault().clone();
    let run = FaultRun::new(fault.clone());
    let o = run.observe();
    let cfg = config();
    eprintln!(
        "{name}: expect {}, observed {}, detected {:?}, reacted after {:?} s, peak |x2 - x2_ref| \
         {:?} m at {:?} s",
        fault.expect.name(),
        o.reaction.name(),
        o.detected,
        o.reacted_after_s,
        o.peak_excursion_m,
        o.peak_after_s,
    );
    let ctx = || format!("{name}: observed {o:?}; events: {}", run.events_text());
    assert_eq!(
        run.state_before(run.onset_ns),
        Some(AxisState::Moving),
        "{name}: the fault must hit a moving axis; {}",
        ctx()
    );
    assert_eq!(o.reaction, fault.expect, "{name}: reaction; {}", ctx());
    let b = bounds(cfg, &fault);
    match (b.detect_s, &o.detected) {
        (None, None) => {}
        (None, Some(_)) => panic!("{name}: nothing should be detected; {}", ctx()),
        (Some(_), None) => panic!("{name}: never detected; {}", ctx()),
        (Some(max), Some((t, _))) => {
            assert!(
                *t <= max,
                "{name}: detected after {t} s > {max} s; {}",
                ctx()
            )
        }
    }
    if let (Some(max), Some(t)) = (b.react_s, o.reacted_after_s) {
        assert!(t <= max, "{name}: reacted after {t} s > {max} s; {}", ctx());
    }
    if matches!(fault.expect, Reaction::Continue | Reaction::Degrade) {
        let ex = o.peak_excursion_m.expect("the load is observed");
        assert!(
            ex < RIDE_THROUGH_EXCURSION_M,
            "{name}: peak load excursion {ex} m; {}",
            ctx()
        );
        assert!(
            run.first_event(EventKind::PlanCompleted).is_some(),
            "{name}: the move completes; {}",
            ctx()
        );
    }
    run
}

/// Acceleration is never fed back from the detection on: the law is industrial and no command
/// says acceleration feedback.
fn check_accel_never_fed_back(run: &FaultRun) {
    let detected = run
        .first_event(EventKind::AccelFault)
        .unwrap_or_else(|| panic!("{}: no accel_fault; {}", run.fault.name, run.events_text()));
    for c in run.rec.cycles.iter().filter(|c| c.t_ns >= detected) {
        assert_eq!(
            c.law,
            LawKind::Industrial,
            "{}: law at {} ms after the onset",
            run.fault.name,
            run.since_onset_s(c.t_ns) * 1e3
        );
        assert_ne!(
            c.command.map(|(_, law)| law),
            Some(LawCode::Accfb),
            "{}: an accfb command at {} ms after the onset",
            run.fault.name,
            run.since_onset_s(c.t_ns) * 1e3
        );
    }
}

/// The drive never enables again after the onset.
fn check_drive_never_reenabled(run: &FaultRun) {
    let again = run
        .rec
        .drive
        .iter()
        .find(|(t, m)| *t > run.onset_ns && *m == DriveMark::Enabled);
    assert!(
        again.is_none(),
        "{}: the drive enabled again at {:?}; {}",
        run.fault.name,
        again,
        run.events_text()
    );
    assert_ne!(run.io_drive_state, Some(DriveState::Enabled));
}

/// Commands sent from `from_ns` on: (enable, law).
fn commands_from(run: &FaultRun, from_ns: u64) -> Vec<(bool, LawCode)> {
    run.rec
        .cycles
        .iter()
        .filter(|c| c.t_ns >= from_ns)
        .filter_map(|c| c.command)
        .collect()
}

// ---- the tests ----

#[test]
fn baseline_without_faults_shows_only_the_move() {
    let cfg = config();
    let t0 = move_start_ns(cfg);
    let end = t0 + ((0.1 + SETTLE_S) * 1e9) as u64;
    let mut rt = VirtualRuntime::new(cfg, budget_limits(), Scenario::default());
    rt.run_until(end);
    let kinds: Vec<EventKind> = rt.rec.events.iter().map(|e| e.kind).collect();
    assert_eq!(
        kinds,
        [EventKind::PlanStarted, EventKind::PlanCompleted],
        "events {:?}",
        rt.rec.events
    );
    assert_eq!(
        rt.rec.events[0].t_ns, t0,
        "the move starts at the faults' t0"
    );
    assert!(
        rt.rec.replies.iter().all(|r| r.accepted()),
        "{:?}",
        rt.rec.replies
    );
    assert_eq!(rt.rec.replies.len(), 2);
    let axis = rt.axis().unwrap();
    assert_eq!(axis.state(), AxisState::Holding);
    assert_eq!(axis.law(), LawKind::Accfb);
    assert_eq!(
        axis.frame_gate().gaps,
        0,
        "every frame reached the controller"
    );
    assert_eq!(rt.frames_lost(), 0);
    let io = rt.io().unwrap();
    assert_eq!(io.drive(0).state(), DriveState::Enabled);
    assert_eq!(rt.commands_lost(), 0);
    assert_eq!(io.drive(0).counters().watchdog_trips, 0);
    let peak = rt
        .rec
        .cycles
        .iter()
        .filter(|c| c.t_ns >= t0)
        .filter_map(|c| c.x2.map(|x2| (x2 - c.x2_ref).abs()))
        .fold(0.0, f64::max);
    let x2 = io.backend().truth(0).unwrap().x2;
    eprintln!("baseline: peak |x2 - x2_ref| {peak} m, x2 at the end {x2} m");
    assert!(peak < RIDE_THROUGH_EXCURSION_M, "peak {peak}");
    assert!((x2 - cfg.motion.target).abs() < 5e-3, "x2 at the end {x2}");
}

/// Every catalogue entry is either checked here or named in the module doc as covered elsewhere.
#[test]
fn every_catalogue_entry_is_accounted_for() {
    const ELSEWHERE: [&str; 14] = [
        "cable_pulled",
        "frames_lost",
        "drive_fault",
        "working_counter_error",
        "drive_watchdog",
        "cpu_hog",
        "kill_launcher",
        "second_publisher",
        "malformed_request",
        "out_of_order_request",
        "move_outside_stroke",
        "limit_non_positive",
        "limit_nan",
        "infeasible_plan",
    ];
    let here: Vec<&str> = CHECKED.to_vec();
    for e in catalogue::all() {
        let n = e.name();
        assert!(
            here.contains(&n) ^ ELSEWHERE.contains(&n),
            "catalogue entry {n}: add a test here or to the list of faults covered elsewhere"
        );
    }
}

const CHECKED: [&str; 26] = [
    "accel_stuck",
    "accel_dropout",
    "accel_saturated",
    "accel_bias",
    "accel_noise",
    "accel_nan",
    "encoder_jump",
    "encoder_frozen",
    "laser_out_of_range",
    "frames_dropped_short",
    "frames_dropped_long",
    "frames_delayed",
    "frames_repeated",
    "io_latency",
    "io_jitter",
    "controller_latency",
    "controller_jitter",
    "kill_io",
    "kill_controller",
    "kill_trajectory",
    "freeze_io",
    "freeze_controller",
    "freeze_trajectory",
    "restart_io",
    "restart_controller",
    "restart_trajectory",
];

#[test]
fn accel_stuck() {
    check_accel_never_fed_back(&check("accel_stuck"));
}

#[test]
fn accel_dropout() {
    check_accel_never_fed_back(&check("accel_dropout"));
}

#[test]
fn accel_saturated() {
    check_accel_never_fed_back(&check("accel_saturated"));
}

#[test]
fn accel_bias() {
    check("accel_bias");
}

#[test]
fn accel_noise() {
    check("accel_noise");
}

#[test]
fn accel_nan() {
    check_accel_never_fed_back(&check("accel_nan"));
}

#[test]
fn encoder_jump() {
    let run = check("encoder_jump");
    assert!(run.first_event(EventKind::EncoderFault).is_some());
}

#[test]
fn encoder_frozen() {
    let run = check("encoder_frozen");
    assert!(run.first_event(EventKind::EncoderFault).is_some());
}

#[test]
fn laser_out_of_range() {
    check("laser_out_of_range");
}

#[test]
fn frames_dropped_short() {
    check("frames_dropped_short");
}

#[test]
fn frames_dropped_long() {
    check("frames_dropped_long");
}

#[test]
fn frames_delayed() {
    check("frames_delayed");
}

#[test]
fn frames_repeated() {
    let run = check("frames_repeated");
    assert!(run.first_event(EventKind::SensorRejected).is_some());
}

#[test]
fn io_latency() {
    check("io_latency");
}

#[test]
fn io_jitter() {
    check("io_jitter");
}

#[test]
fn controller_latency() {
    check("controller_latency");
}

#[test]
fn controller_jitter() {
    check("controller_jitter");
}

/// The I/O process's faults: the controller faults on stale frames.
fn check_stale_fault(run: &FaultRun) {
    let stale = run.first_event(EventKind::SensorStale);
    let fault = run.first_event(EventKind::Fault);
    assert!(
        stale.is_some() && fault.is_some() && stale <= fault,
        "{}: a Fault on stale frames; {}",
        run.fault.name,
        run.events_text()
    );
}

#[test]
fn kill_io() {
    check_stale_fault(&check("kill_io"));
}

#[test]
fn freeze_io() {
    let run = check("freeze_io");
    check_stale_fault(&run);
    assert_eq!(run.final_state, Some(AxisState::Fault));
    check_drive_never_reenabled(&run);
}

#[test]
fn restart_io() {
    let run = check("restart_io");
    check_stale_fault(&run);
    assert_eq!(run.final_state, Some(AxisState::Fault));
    check_drive_never_reenabled(&run);
}

#[test]
fn kill_controller() {
    let run = check("kill_controller");
    check_drive_never_reenabled(&run);
    assert_eq!(
        run.io_drive_state,
        Some(DriveState::TorqueOff),
        "torque off, latched"
    );
}

#[test]
fn freeze_controller() {
    let run = check("freeze_controller");
    check_drive_never_reenabled(&run);
    let thaw = run.onset_ns + (run.fault.duration_s * 1e9).round() as u64;
    let after = commands_from(&run, thaw);
    assert!(!after.is_empty(), "the woken controller commands again");
    assert!(
        after.iter().all(|&(enable, _)| !enable),
        "the woken controller must not resume: {after:?}"
    );
    assert_eq!(run.final_state, Some(AxisState::Fault));
    assert!(
        run.rec
            .events
            .iter()
            .any(|e| e.kind == EventKind::DriveWatchdog && e.t_ns >= thaw),
        "it saw WATCHDOG_TRIPPED: {}",
        run.events_text()
    );
    assert!(!matches!(
        run.io_drive_state,
        Some(DriveState::Enabled | DriveState::QuickStopping(StopCause::Disable))
    ));
}

#[test]
fn restart_controller() {
    let run = check("restart_controller");
    check_drive_never_reenabled(&run);
    let fresh: Vec<&Cycle> = run.rec.cycles.iter().filter(|c| c.instance == 1).collect();
    assert!(!fresh.is_empty(), "the new controller runs");
    assert!(fresh.iter().all(|c| c.state == AxisState::Idle));
    assert!(fresh
        .iter()
        .all(|c| c.command.is_none_or(|(enable, _)| !enable)));
    // Its numbering restarts at 1: after a watchdog time of silence the drive takes it as a new
    // command stream, and its enable = 0 acknowledges the latch.
    assert_eq!(
        run.io_rejected_commands,
        0,
        "the drive refused commands of the new controller; drive marks {:?}",
        run.rec
            .drive
            .iter()
            .filter(|(t, _)| *t > run.onset_ns)
            .collect::<Vec<_>>()
    );
    assert_eq!(
        run.io_drive_state,
        Some(DriveState::Disabled),
        "latch acknowledged"
    );
}

#[test]
fn kill_trajectory() {
    check("kill_trajectory");
}

#[test]
fn freeze_trajectory() {
    check("freeze_trajectory");
}

#[test]
fn restart_trajectory() {
    check("restart_trajectory");
}
