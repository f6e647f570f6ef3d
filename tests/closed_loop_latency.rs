//! The controller's per-cycle logic (`AxisController`) closing the loop on the simulated plant
//! with an injected sensor-to-actuation latency: the jitter budget's degradation to the
//! industrial loop is what keeps the axis stable when the latency exceeds what acceleration
//! feedback tolerates.
//!
//! Loop: frames are sampled at t_k = T0 + k Ts (`SimulatedBackend::sample`), the controller
//! runs at t_k (sensor age 0), its command takes effect at t_k + L (`apply_force_at`), and the
//! drive's echo in the next frames (last_cmd_seq / _t_ns / _applied_ns) lets the controller
//! measure the end-to-end latency L that its budget checks. Realistic sensors (quantised
//! encoder, differenced velocity, delayed noisy accelerometer): their accfb margin over the
//! model-error set is 2.69 ms, the budget's 2.7 ms. The move is the default one (motor mode,
//! S-curve 0 -> 0.9 m, 2 m/s, 4 m/s^2, 500 m/s^3) built by `flexaxis_trajectory::Plan::build`.

use flexaxis_controller::axis::{AxisConfig, AxisController, CycleTiming};
use flexaxis_controller::budget::BudgetLimits;
use flexaxis_controller::margin::{latency_limit, spectral_radius, MarginQuery, Scenario};
use flexaxis_io::{Drive, DriveBackend, Plant, Sensors, SimulatedBackend};
use flexaxis_trajectory::Plan;
use ipc_types::messages::{
    AxisState, ControlRequest, ControlRequestKind, DriveCommand, DriveStatus, EventKind, LawCode,
    Limits, PlanChunk, RefPoint, SensorFrame, Telemetry, PLAN_CHUNK_LEN,
};
use ipc_types::{ControllerParams, LawKind, MoveParams, PlantParams, SensorModel, SensorParams};
use std::collections::VecDeque;

const T0: u64 = 1_000_000_000;
const TS: u64 = 1_000_000;
/// Cycles held before the move starts (the degradation, if any, happens while holding).
const HOLD: u64 = 300;

fn sensors() -> SensorParams {
    SensorParams {
        model: SensorModel::Realistic,
        ..SensorParams::default()
    }
}

fn config(budget: BudgetLimits) -> AxisConfig {
    let plant = PlantParams::default();
    AxisConfig {
        controller: ControllerParams::default(),
        sensors: sensors(),
        limits: Limits::from_plant(&plant),
        budget,
        stop_decel: 4.0,
        sensor_stale_ns: 2_000_000,
        max_stale_cycles: 5,
        plan_capacity: 20_000,
    }
}

fn margins_budget() -> BudgetLimits {
    BudgetLimits::from_margins(Some(2.7e-3), Some(13e-3), 2.0)
}

/// A budget no latency of these tests breaks: the controller never degrades.
fn no_budget() -> BudgetLimits {
    BudgetLimits::from_margins(Some(10.0), Some(10.0), 1.0)
}

fn sec(t_ns: u64) -> f64 {
    (t_ns - T0) as f64 * 1e-9
}

/// The default move as the trajectory process sends it: chunks of 64 RefPoints.
fn plan_chunks(plan_id: u32) -> (Plan, Vec<PlanChunk>) {
    let m = MoveParams::default();
    let plan = Plan::build(&m, &PlantParams::default(), 1e-3).expect("the default move plans");
    let total = plan.len();
    let chunks = plan
        .samples
        .chunks(PLAN_CHUNK_LEN)
        .enumerate()
        .map(|(i, part)| {
            let first = i * PLAN_CHUNK_LEN;
            let mut c = PlanChunk {
                seq: i as u64 + 1,
                t_ns: T0,
                dt: plan.dt,
                start: plan.start,
                target: plan.target,
                plan_id,
                first_index: first as u32,
                count: part.len() as u32,
                total_len: total as u32,
                mode: 0,
                last: u8::from(first + part.len() == total),
                ..PlanChunk::default()
            };
            for (dst, s) in c.samples.iter_mut().zip(part) {
                *dst = RefPoint {
                    x1: s.x1,
                    v1: s.v1,
                    a1: s.a1,
                    x2: s.x2,
                };
            }
            c
        })
        .collect();
    (plan, chunks)
}

/// What a run recorded.
struct Run {
    telemetry: Vec<Telemetry>,
    events: Vec<(u64, EventKind)>,
    /// True load position at each cycle, m.
    x2: Vec<f64>,
    /// Cycle index of the move start.
    start: usize,
    target: f64,
    force_limit: f64,
}

impl Run {
    fn has(&self, k: EventKind) -> bool {
        self.events.iter().any(|&(_, e)| e == k)
    }

    /// Telemetry and x2 from `t0` s after the move start to the end.
    fn after(&self, t0: f64) -> impl Iterator<Item = (&Telemetry, f64)> {
        let from = self.start + (t0 * 1e3).round() as usize;
        self.telemetry[from..]
            .iter()
            .zip(self.x2[from..].iter().copied())
    }

    /// Largest |x2 - target| from `t0` s after the move start, m.
    fn load_error_after(&self, t0: f64) -> f64 {
        self.after(t0)
            .map(|(_, x2)| (x2 - self.target).abs())
            .fold(0.0, f64::max)
    }

    /// Time after the move start from which |x2 - target| <= tol until the end, s.
    fn load_settle(&self, tol: f64) -> Option<f64> {
        let last_out = self.x2[self.start..]
            .iter()
            .rposition(|x| (x - self.target).abs() > tol);
        match last_out {
            None => Some(0.0),
            Some(i) if self.start + i + 1 < self.x2.len() => Some((i + 1) as f64 * 1e-3),
            Some(_) => None,
        }
    }

    /// Largest |x1_ref - x1| over [t0, t1) s after the move start, m.
    fn motor_error(&self, t0: f64, t1: f64) -> f64 {
        let a = self.start + (t0 * 1e3).round() as usize;
        let b = (self.start + (t1 * 1e3).round() as usize).min(self.telemetry.len());
        self.telemetry[a..b]
            .iter()
            .map(|t| (t.x1_ref - t.x1).abs())
            .fold(0.0, f64::max)
    }

    /// Largest |x1_ref - x1| over cycles [a, b) of the run (hold included), m.
    fn motor_error_cycles(&self, a: usize, b: usize) -> f64 {
        self.telemetry[a..b]
            .iter()
            .map(|t| (t.x1_ref - t.x1).abs())
            .fold(0.0, f64::max)
    }

    fn u_max(&self) -> f64 {
        self.telemetry.iter().map(|t| t.u.abs()).fold(0.0, f64::max)
    }

    fn law_at_end(&self) -> LawCode {
        self.telemetry.last().unwrap().law().unwrap()
    }
}

/// On `plant` (the controller and the plan keep the nominal model), holds `HOLD` cycles, starts
/// the default move and records `record_s` seconds from its
/// start, every command acting `latency_ns` after its frame's sample instant.
fn run(plant: PlantParams, latency_ns: u64, budget: BudgetLimits, record_s: f64) -> Run {
    let (plan, chunks) = plan_chunks(1);
    let mut backend = SimulatedBackend::single(
        plant,
        Plant::at_rest(plant, plan.start).state(),
        Sensors::new(sensors(), plan.target),
        Drive::from_params(&plant),
        0.0,
    );
    let mut ax = AxisController::new(config(budget));
    let cycles = HOLD + (record_s * 1e3).round() as u64;
    let mut pending: VecDeque<(u64, DriveCommand)> = VecDeque::new();
    let mut applied: Option<(DriveCommand, u64)> = None;
    let mut out = Run {
        telemetry: Vec::new(),
        events: Vec::new(),
        x2: Vec::new(),
        start: HOLD as usize,
        target: plan.target,
        force_limit: plant.force_limit,
    };
    let mut previous_woke = 0;
    for k in 0..cycles {
        let t = T0 + k * TS;
        // Commands whose instant has come act from that instant, in order.
        while let Some(&(at, c)) = pending.front() {
            if at > t {
                break;
            }
            let force = if c.enabled() { c.force } else { 0.0 };
            backend.apply_forces_at(sec(at), &[force]);
            applied = Some((c, at));
            pending.pop_front();
        }
        let reading = backend.sample(0, sec(t));
        let truth = backend.truth(0).expect("simulated");
        let mut f = SensorFrame {
            seq: k + 1,
            t_ns: t,
            x1: reading.x1,
            v1: reading.v1,
            a2: reading.a2,
            laser: reading.laser.unwrap_or(0.0),
            applied_force: backend.force(0),
            x2_true: truth.x2,
            v2_true: truth.v2,
            drive_status: DriveStatus::ENABLED,
            ..SensorFrame::default()
        };
        f.set_flags(reading.v1_valid, reading.laser.is_some(), true);
        if let Some((c, at)) = applied {
            f.last_cmd_seq = c.seq;
            f.last_cmd_t_ns = c.t_ns;
            f.last_cmd_applied_ns = at;
        }

        ax.begin_cycle(t);
        ax.on_frame(&f);
        let request = match k {
            0 => Some(ControlRequestKind::Enable),
            HOLD => Some(ControlRequestKind::StartPlan { plan_id: 1 }),
            _ => None,
        };
        if k == 1 {
            for c in &chunks {
                ax.on_chunk(c);
            }
        }
        if let Some(kind) = request {
            ax.on_request(&ControlRequest::new(k + 1, t, k + 1, kind));
        }
        let timing = CycleTiming {
            sample_ns: t,
            scheduled_ns: t,
            woke_ns: t,
            missed: 0,
            previous_woke_ns: previous_woke,
            now_ns: t,
        };
        previous_woke = t;
        let o = ax.cycle(&timing);
        for r in o.replies {
            assert!(r.accepted(), "cycle {k}: request refused {r:?}");
        }
        for e in o.events {
            out.events.push((k, e.kind().unwrap()));
        }
        out.telemetry.push(o.telemetry);
        out.x2.push(truth.x2);
        if let Some(c) = o.command {
            pending.push_back((t + latency_ns, c));
        }
    }
    out
}

fn summary(name: &str, r: &Run) {
    eprintln!(
        "{name}: law at end {:?}, first events {:?}, max|x2-D| after 2.5 s {:.3} mm, after 3.5 s \
         {:.3} mm, l_settle_0.5 {:?} s, l_settle_1 {:?} s, u_max {:.0} N, e1 max [1.5,2) s \
         {:.3} mm, [3.5,4) s {:.3} mm, e2e {} ns",
        r.law_at_end(),
        &r.events[..r.events.len().min(8)],
        r.load_error_after(2.5) * 1e3,
        r.load_error_after(3.5) * 1e3,
        r.load_settle(0.5e-3),
        r.load_settle(1e-3),
        r.u_max(),
        r.motor_error(1.5, 2.0) * 1e3,
        r.motor_error(3.5, 4.0) * 1e3,
        r.telemetry.last().unwrap().e2e_ns,
    );
}

#[test]
fn small_latency_runs_acceleration_feedback_to_the_target() {
    let r = run(PlantParams::default(), 200_000, margins_budget(), 4.0);
    summary("L = 200 us", &r);
    assert_eq!(r.telemetry.last().unwrap().e2e_ns, 200_000, "measured e2e");
    assert!(!r.has(EventKind::Degraded), "{:?}", r.events);
    assert!(r.has(EventKind::PlanCompleted));
    assert_eq!(r.law_at_end(), LawCode::Accfb);
    assert_eq!(
        r.telemetry.last().unwrap().axis_state().unwrap(),
        AxisState::Holding
    );
    let err = r.load_error_after(2.5);
    assert!(err < 0.5e-3, "|x2 - 0.9| after 2.5 s: {err} m");
    assert!(r.u_max() < r.force_limit);
}

#[test]
fn latency_over_the_accfb_budget_degrades_and_the_axis_stays_stable() {
    // 1.6 ms: over the accfb maximum (1.35 ms), far below the industrial one (6.5 ms).
    let r = run(PlantParams::default(), 1_600_000, margins_budget(), 4.0);
    summary("L = 1.6 ms", &r);
    assert_eq!(r.telemetry.last().unwrap().e2e_ns, 1_600_000);
    assert!(r.has(EventKind::BudgetMaxExceeded));
    assert!(r.has(EventKind::Degraded), "{:?}", r.events);
    let degraded_at = r
        .events
        .iter()
        .find(|&&(_, e)| e == EventKind::Degraded)
        .unwrap()
        .0;
    assert!(
        degraded_at < 5,
        "as soon as the first command's latency is known: cycle {degraded_at}"
    );
    assert_eq!(
        r.events
            .iter()
            .filter(|&&(_, e)| e == EventKind::Degraded)
            .count(),
        1
    );
    assert!(!r.has(EventKind::ControlledStop) && !r.has(EventKind::Fault));
    assert!(r.has(EventKind::PlanCompleted));
    assert_eq!(r.law_at_end(), LawCode::Industrial);
    let err = r.load_error_after(3.5);
    assert!(err < 1e-3, "|x2 - 0.9| at the end of 4 s: {err} m");
    assert!(r.u_max() < r.force_limit, "u_max {}", r.u_max());
}

/// The accfb latency margin of the nominal plant alone (stroke ends and middle), s.
fn nominal_margin() -> f64 {
    let scenarios: Vec<Scenario> = [0.0, 0.45, 0.9]
        .iter()
        .map(|&x0| Scenario {
            name: format!("nominal x0={x0}"),
            plant: PlantParams::default(),
            x0,
        })
        .collect();
    latency_limit(&accfb_query(PlantParams::default()), &scenarios, 50e-3)
        .latency_limit_s
        .expect("accfb is stable at zero latency")
}

fn accfb_query(plant: PlantParams) -> MarginQuery {
    MarginQuery {
        plant,
        controller: ControllerParams::default(),
        sensors: sensors(),
        law: LawKind::Accfb,
    }
}

/// Without the controller's degradation, acceleration feedback at a latency beyond the margin
/// of the simulated plant diverges: the motor error grows (or the axis leaves its stroke and
/// faults). With the budget, the same latency degrades to the industrial loop and stays stable.
fn diverges_without_and_holds_with_the_budget(plant: PlantParams, latency_ns: u64, name: &str) {
    let latency_s = latency_ns as f64 * 1e-9;
    let q = accfb_query(plant);
    for x0 in [0.0, 0.45, 0.9] {
        let rho = spectral_radius(&q, x0, latency_s);
        eprintln!("{name}: rho(accfb, x0 = {x0}, L = {latency_s}) = {rho:.5}");
        assert!(
            rho > 1.0,
            "x0 {x0}: rho {rho}: the linear model says unstable"
        );
    }
    let r = run(plant, latency_ns, no_budget(), 4.0);
    summary(&format!("{name}, no budget"), &r);
    assert!(!r.has(EventKind::Degraded));
    // From rest (encoder quantum) to a limit cycle held by the force limit.
    let early = r.motor_error_cycles(0, 20);
    let late = r.motor_error(3.5, 4.0);
    eprintln!(
        "{name}, no budget: motor error first 20 cycles {:.4} mm, [3.5, 4) s {:.4} mm",
        early * 1e3,
        late * 1e3
    );
    assert!(
        late > 100.0 * early.max(1e-6),
        "motor error first 20 cycles {early} m, [3.5, 4) s {late} m"
    );
    assert!(r.u_max() >= r.force_limit, "saturates: u_max {}", r.u_max());

    let r = run(plant, latency_ns, margins_budget(), 4.0);
    summary(&format!("{name}, budget"), &r);
    assert!(r.has(EventKind::Degraded));
    assert!(!r.has(EventKind::Fault), "{:?}", r.events);
    assert_eq!(r.law_at_end(), LawCode::Industrial);
    assert!(r.u_max() < r.force_limit, "u_max {}", r.u_max());
    let late = r.motor_error(3.5, 4.0);
    assert!(late < 0.05e-3, "motor error at the end {late} m");
    let state = r.telemetry.last().unwrap().axis_state().unwrap();
    assert!(
        matches!(state, AxisState::Holding | AxisState::Stopped),
        "{state:?}"
    );
}

#[test]
fn without_degradation_acceleration_feedback_diverges_beyond_the_nominal_margin() {
    let margin = nominal_margin();
    eprintln!("nominal plant accfb margin {:.3} ms", margin * 1e3);
    assert!(margin > 3.0e-3 && margin < 4.0e-3, "{margin}");
    diverges_without_and_holds_with_the_budget(PlantParams::default(), 4_000_000, "nominal, 4 ms");
}

/// The budget's 2.69 ms margin is set by the worst model error (m1 x 0.75, m2 x 1.25, k x 1.15):
/// that plant diverges at 3.2 ms, a latency the nominal plant would still survive.
#[test]
fn without_degradation_a_plant_with_model_errors_diverges_at_3_2_ms() {
    let plant = PlantParams::default().scaled(0.75, 1.25, 1.15);
    diverges_without_and_holds_with_the_budget(plant, 3_200_000, "m1x0.75 m2x1.25 kx1.15, 3.2 ms");
}
