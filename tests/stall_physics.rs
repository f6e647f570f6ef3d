//! What a host stall does to the axis, on the virtual runtime (the three processes' own logic
//! on a simulated clock, `flexaxis_tests::virtual_runtime`): deterministic, whatever the host.
//!
//! A stall of the controller (2, 5 and 9 ms) or of the I/O process (the same, at several phases
//! of the move: the jerk of the start, constant acceleration, cruise, deceleration) during the
//! default move, with ideal sensors so the runtime can be compared with the offline simulator
//! (`flexaxis sim`) sample for sample, with the loop's nominal latency (the command computed
//! 300 us after the sample acts at the drive's next cycle, 500 us after it). Checked:
//! - the force never reaches the drive's limit, and stays within 1.5 x the offline run's peak
//!   plus what the drift during the stall explains (k2 |dx1| + k1 |dv1| at the stall's end:
//!   the position loop pulling the motor back to the plan);
//! - the motor is back within 50 um of the offline path 50 ms after the stall's end, and stays;
//! - the load never leaves the offline path by more than 0.5 mm.
//!
//! The jitter budget's own reaction (degrade, stop) would change the law and so the path: the
//! physics tests run with a budget that never reacts, to see what the stall itself does; the
//! budget's reaction to the same stalls, with the run's real budget, is checked apart
//! (`stalls_with_the_real_budget_never_hit_the_drive_limit`). The stalls use the tolerant timing
//! profile's watchdog and stale limits (100 ms, 50 ms), so a 9 ms I/O stall is ridden through
//! rather than faulted; the drive still runs every cycle of the stall by itself.

use flexaxis::faults::host::widen;
use flexaxis::sim::{simulate, SimResult, SimSpec};
use flexaxis_controller::budget::{self, BudgetLimits, LawBudget};
use flexaxis_io::PlantState;
use flexaxis_tests::virtual_runtime::{move_start_ns, phase_ns, Role, VirtualRuntime, MS};
use ipc_types::faults::Scenario;
use ipc_types::messages::AxisState;
use ipc_types::{Config, SensorModel};

/// The runtime's nominal loop latency: sample to force applied, s.
const NOMINAL_LATENCY_S: f64 = 500e-6;
/// How long after the move start the record runs, s (the move lasts about 0.95 s).
const RECORD_S: f64 = 1.5;

fn config() -> Config {
    let mut cfg =
        flexaxis::run::load_single_axis_launch(None).expect("the embedded launch file loads");
    cfg.sensors.model = SensorModel::Ideal;
    widen(&cfg)
}

/// A budget that never reacts: the stall's own physics, without the law change it would cause.
fn inert_budget(cfg: &Config) -> BudgetLimits {
    let mut b = budget::resolve(cfg, 10).expect("the budget resolves");
    let never = LawBudget {
        max_ns: u64::MAX,
        percentile_ns: u64::MAX,
    };
    b.accfb = never;
    b.industrial = never;
    b.max_consecutive_misses = u32::MAX;
    b
}

fn offline(cfg: &Config) -> SimResult {
    let mut spec = SimSpec::from_config(cfg);
    spec.latency_s = NOMINAL_LATENCY_S;
    spec.duration_s = RECORD_S;
    simulate(&spec).expect("the offline move simulates")
}

/// A run of the default move with `role` stalled for `stall_ms` from `at_s` after the move start.
struct StallRun {
    /// The plant at each sample instant of the record: (s after the move start, state).
    samples: Vec<(f64, PlantState)>,
    /// Every force the controller commanded during the record, N.
    forces: Vec<f64>,
    stall_to_s: f64,
    final_state: Option<AxisState>,
}

fn run(cfg: &Config, budget: BudgetLimits, role: Role, at_s: f64, stall_ms: f64) -> StallRun {
    let mut rt = VirtualRuntime::new(cfg, budget, Scenario::default());
    let start_cycle = move_start_ns(cfg);
    // The plan's index 0 is the sample instant of the cycle that started it.
    let t0 = start_cycle - phase_ns(cfg);
    let from = t0 + (at_s * 1e9) as u64;
    let to = from + (stall_ms * 1e6) as u64;
    if stall_ms > 0.0 {
        rt.stall(role, from, to);
    }
    rt.run_until(t0 + (RECORD_S * 1e9) as u64 + MS);
    let epoch_s = flexaxis_tests::virtual_runtime::EPOCH_NS as f64 * 1e-9;
    let t0_s = t0 as f64 * 1e-9 - epoch_s;
    let samples = rt
        .plant_states()
        .iter()
        .filter_map(|(t, s)| {
            let tau = t - t0_s;
            let k = (tau * 1e3).round();
            ((tau * 1e3 - k).abs() < 1e-6 && k >= 0.0).then_some((k * 1e-3, *s))
        })
        .collect();
    let forces = rt
        .rec
        .cycles
        .iter()
        .filter(|c| c.t_ns >= start_cycle && c.command.is_some_and(|(enable, _)| enable))
        .map(|c| c.telemetry.u)
        .collect();
    StallRun {
        samples,
        forces,
        stall_to_s: at_s + stall_ms * 1e-3,
        final_state: rt.axis().map(|a| a.state()),
    }
}

/// The offline state at sample `t` s after the move start.
fn offline_at(off: &SimResult, t: f64) -> Option<(f64, f64, f64)> {
    let k = (t * 1e3).round() as usize;
    let tr = &off.trace;
    (k < tr.t.len()).then(|| (tr.x1[k], tr.v1[k], tr.x2[k]))
}

struct Deviation {
    /// Largest |x2 - x2_offline| over the record, m.
    load: f64,
    /// Largest |x1 - x1_offline| from 50 ms after the stall's end on, m.
    motor_after: f64,
    /// |x1 - x1_offline| and |v1 - v1_offline| at the stall's end (or the first sample after).
    at_end: (f64, f64),
    samples: usize,
}

fn deviation(r: &StallRun, off: &SimResult) -> Deviation {
    let mut d = Deviation {
        load: 0.0,
        motor_after: 0.0,
        at_end: (0.0, 0.0),
        samples: 0,
    };
    let mut end_seen = false;
    for (t, s) in &r.samples {
        let Some((x1, v1, x2)) = offline_at(off, *t) else {
            continue;
        };
        d.samples += 1;
        d.load = d.load.max((s.x2 - x2).abs());
        if !end_seen && *t >= r.stall_to_s - 1e-9 {
            end_seen = true;
            d.at_end = ((s.x1 - x1).abs(), (s.v1 - v1).abs());
        }
        if *t >= r.stall_to_s + 0.050 {
            d.motor_after = d.motor_after.max((s.x1 - x1).abs());
        }
    }
    d
}

fn check(role: Role, at_s: f64, stall_ms: f64) {
    let cfg = config();
    let off = offline(&cfg);
    let u_max_off = off.trace.u.iter().fold(0.0f64, |m, u| m.max(u.abs()));
    let r = run(&cfg, inert_budget(&cfg), role, at_s, stall_ms);
    let d = deviation(&r, &off);
    let u_max = r.forces.iter().fold(0.0f64, |m, u| m.max(u.abs()));
    let gains = cfg.controller.params();
    let explained = gains.k2 * d.at_end.0 + gains.k1 * d.at_end.1;
    let what = format!(
        "{role:?} stall of {stall_ms} ms at {at_s} s: u_max {u_max:.0} N (offline {u_max_off:.0} N, \
         drift explains {explained:.0} N), load off the offline path by up to {:.1} um, motor {:.2} um \
         50 ms after the stall ({} samples; at the stall's end dx1 {:.1} um, dv1 {:.1} mm/s)",
        d.load * 1e6,
        d.motor_after * 1e6,
        d.samples,
        d.at_end.0 * 1e6,
        d.at_end.1 * 1e3
    );
    eprintln!("{what}");
    assert!(
        d.samples > 1400,
        "the record covers the move at every sample: {what}"
    );
    assert!(u_max < cfg.plant.force_limit, "drive limit reached: {what}");
    assert!(
        u_max <= 1.5 * u_max_off + explained,
        "force beyond 1.5 x the offline peak plus the stall's drift: {what}"
    );
    assert!(
        d.motor_after < 50e-6,
        "the motor is not back on the offline path 50 ms after the stall: {what}"
    );
    assert!(d.load < 0.5e-3, "the load left the offline path: {what}");
    assert_eq!(
        r.final_state,
        Some(AxisState::Holding),
        "the move ends holding: {what}"
    );
}

/// Phases of the default move (4 m/s^2 reached after 8 ms of jerk, cruise at 2 m/s from about
/// 0.5 s, deceleration from about 0.45 s before the end).
const PHASES: [(&str, f64); 4] = [
    ("jerk", 0.003),
    ("acceleration", 0.2),
    ("cruise", 0.5),
    ("deceleration", 0.8),
];

#[test]
fn without_a_stall_the_runtime_is_the_offline_simulator() {
    let cfg = config();
    let off = offline(&cfg);
    let r = run(&cfg, inert_budget(&cfg), Role::Controller, 0.0, 0.0);
    let d = deviation(&r, &off);
    assert!(d.samples > 1400);
    // Same law, same plant, same latency: they differ only by the drive cycle's rounding.
    assert!(
        d.load < 1e-6 && d.motor_after < 1e-6,
        "load {} m, motor {} m",
        d.load,
        d.motor_after
    );
}

#[test]
fn controller_stalls_of_2_5_and_9_ms() {
    for ms in [2.0, 5.0, 9.0] {
        for (_, at) in PHASES {
            check(Role::Controller, at, ms);
        }
    }
}

#[test]
fn io_stalls_of_2_5_and_9_ms_at_each_phase_of_the_move() {
    for ms in [2.0, 5.0, 9.0] {
        for (_, at) in PHASES {
            check(Role::Io, at, ms);
        }
    }
}

/// With the run's own budget the same stalls make the documented reactions (a stall beyond
/// acceleration feedback's maximum degrades it; one beyond the industrial loop's stops the
/// axis), and never put the force at the drive's limit.
#[test]
fn stalls_with_the_real_budget_never_hit_the_drive_limit() {
    let cfg = config();
    let real = budget::resolve(&cfg, 10).expect("the budget resolves");
    for role in [Role::Controller, Role::Io] {
        for ms in [2.0, 5.0, 9.0] {
            for (phase, at) in PHASES {
                let r = run(&cfg, real, role, at, ms);
                let u_max = r.forces.iter().fold(0.0f64, |m, u| m.max(u.abs()));
                assert!(
                    u_max < 0.5 * cfg.plant.force_limit,
                    "{role:?} {ms} ms at {phase}: u_max {u_max} N"
                );
                let expect = if ms * 1e6 > real.industrial.max_ns as f64 {
                    AxisState::Stopped
                } else {
                    AxisState::Holding
                };
                assert_eq!(r.final_state, Some(expect), "{role:?} {ms} ms at {phase}");
            }
        }
    }
}

/// The latencies the budget checks are on the scale the margin analysis uses (a command's age
/// when it starts to act): with a constant extra controller latency every checked quantity reads
/// the loop's latency, the frame's age at use within one drive cycle below the others; a
/// controller stall of S reads about S (the drive held one command S longer).
#[test]
fn the_budget_reads_a_constant_latency_and_a_stall_on_one_scale() {
    use ipc_types::faults::{Fault, FaultKind, Reaction};
    let cfg = config();
    let drive_cycle_ns = (1e9 / cfg.runtime.drive_rate_hz) as u64;
    let period_ns = (1e9 / cfg.controller.rate_hz) as u64;
    // 0.4 ms more computation: 0.7 ms from sample to command, still inside the period.
    let extra_s = 0.4e-3;
    let scenario = Scenario {
        faults: vec![Fault {
            name: "slow compute".into(),
            kind: FaultKind::ControllerLatency,
            at_s: 0.1,
            duration_s: 0.3,
            magnitude: extra_s,
            expect: Reaction::Continue,
            axis: None,
        }],
    };
    let mut rt = VirtualRuntime::new(&cfg, inert_budget(&cfg), scenario);
    let onset = move_start_ns(&cfg) + 100 * MS;
    rt.run_until(onset + 400 * MS);
    let l_ns = phase_ns(&cfg) + (extra_s * 1e9) as u64;
    let steady: Vec<_> = rt
        .rec
        .cycles
        .iter()
        .filter(|c| c.t_ns > onset + 10 * MS && c.t_ns < onset + 290 * MS)
        .filter(|c| c.telemetry.fresh == 1)
        .map(|c| c.telemetry)
        .collect();
    assert!(steady.len() > 250, "{} cycles", steady.len());
    for t in &steady {
        let held = t.held_cmd_age_ns.saturating_sub(period_ns);
        for (name, v) in [
            ("e2e", t.e2e_ns),
            ("held - Ts", held),
            ("loop", t.loop_latency_ns),
        ] {
            assert!(
                v >= l_ns && v <= l_ns + drive_cycle_ns,
                "{name} {v} ns for a latency of {l_ns} ns (cycle {})",
                t.cycle
            );
        }
        assert!(
            t.sensor_age_ns <= l_ns && t.sensor_age_ns + drive_cycle_ns >= l_ns,
            "frame age at use {} ns for {l_ns} ns",
            t.sensor_age_ns
        );
    }

    for stall_ms in [2u64, 5, 9] {
        let mut rt = VirtualRuntime::new(&cfg, inert_budget(&cfg), Scenario::default());
        let from = move_start_ns(&cfg) + 200 * MS;
        rt.stall(Role::Controller, from, from + stall_ms * MS);
        rt.run_until(from + 100 * MS);
        let seen = rt
            .rec
            .cycles
            .iter()
            .filter(|c| c.t_ns >= from)
            .map(|c| c.telemetry.loop_latency_ns)
            .max()
            .unwrap();
        let s = stall_ms * MS;
        assert!(
            seen >= s && seen <= s + period_ns + drive_cycle_ns,
            "a {stall_ms} ms controller stall reads {seen} ns"
        );
    }
}
