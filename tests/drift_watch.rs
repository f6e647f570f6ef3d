//! The drift watch on the virtual runtime (the processes' own logic on a simulated clock,
//! `flexaxis_tests::virtual_runtime`): the trajectory supervisor's move record
//! (`MoveRecorder::watch_masses`) estimates the modal masses from the telemetry of the default
//! move, and `MassCheck::judge` compares them with the controller's. Checked: a plant whose m2
//! is 25 % off the controller's is flagged `model_drift` on m2 (and the estimate is the plant's
//! within 5 %); the nominal plant is not flagged; a 5 ms controller stall inside the move (lost
//! cycles, a stretch break) leaves the verdicts as they are.

use flexaxis::faults::host::widen;
use flexaxis_controller::budget::{self, BudgetLimits, LawBudget};
use flexaxis_tests::virtual_runtime::{move_start_ns, phase_ns, Role, VirtualRuntime, MS};
use flexaxis_trajectory::identify::{MassCheck, MassVerdict};
use flexaxis_trajectory::work_cycle::{MassEstimate, MoveRecorder};
use ipc_types::faults::Scenario;
use ipc_types::{Config, SensorModel};

fn config(sensors: SensorModel, plant_m2_factor: f64) -> Config {
    let mut cfg =
        flexaxis::run::load_single_axis_launch(None).expect("the embedded launch file loads");
    cfg.sensors.model = sensors;
    cfg.plant.m2 = cfg.controller.m2 * plant_m2_factor;
    widen(&cfg)
}

/// A budget that never reacts: the law stays the one configured for the whole move.
fn inert_budget(cfg: &Config) -> BudgetLimits {
    let mut b = budget::resolve(cfg, 3).expect("the budget resolves");
    let never = LawBudget {
        max_ns: u64::MAX,
        percentile_ns: u64::MAX,
    };
    b.accfb = never;
    b.industrial = never;
    b.max_consecutive_misses = u32::MAX;
    b
}

/// The drift watch's verdict on the default move of `cfg`, with the controller stalled for
/// `stall_ms` 0.3 s into the move.
fn watch(cfg: &Config, stall_ms: u64) -> MassCheck {
    let mut rt = VirtualRuntime::new(cfg, inert_budget(cfg), Scenario::default());
    let t0 = move_start_ns(cfg) - phase_ns(cfg);
    if stall_ms > 0 {
        let from = t0 + 300 * MS;
        rt.stall(Role::Controller, from, from + stall_ms * MS);
    }
    rt.run_until(t0 + 1500 * MS);
    let first = rt
        .rec
        .telemetry
        .iter()
        .find(|t| t.plan_id != 0)
        .expect("the move started");
    let accel_delay = cfg.sensors.params().accel_lag_samples();
    let mut recorder = MoveRecorder::new(
        first.plan_id,
        cfg.motion.target,
        cfg.controller.params().period(),
        4.5,
    )
    .watch_masses(accel_delay);
    for t in &rt.rec.telemetry {
        recorder.push(t);
    }
    let report = recorder.report();
    match report.masses {
        MassEstimate::Fit(f) => MassCheck::judge(
            &f,
            cfg.controller.m1,
            cfg.controller.m2,
            cfg.controller.drift_warn,
        ),
        other => panic!("no estimate from {} samples: {other:?}", report.samples),
    }
}

#[test]
fn a_plant_whose_m2_is_25_percent_off_is_flagged_and_the_nominal_one_is_not() {
    for sensors in [SensorModel::Ideal, SensorModel::Realistic] {
        for factor in [0.75, 1.25] {
            let cfg = config(sensors, factor);
            for stall_ms in [0, 5] {
                let c = watch(&cfg, stall_ms);
                eprintln!(
                    "{sensors:?} plant m2 x{factor}, stall {stall_ms} ms: m1 {:.1} +- {:.1} kg, m2 {:.1} +- {:.1} kg ({} rows)",
                    c.m1_kg, c.m1_ci95_kg, c.m2_kg, c.m2_ci95_kg, c.rows
                );
                assert_eq!(
                    c.verdict,
                    MassVerdict::ModelDrift,
                    "{sensors:?} m2 x{factor}, stall {stall_ms} ms: {c:?}"
                );
                assert_eq!(c.drifted, vec!["m2".to_string()], "{c:?}");
                assert!(
                    (c.m2_kg / cfg.plant.m2 - 1.0).abs() < 0.05,
                    "{sensors:?} m2 x{factor}: {} kg for {} kg ({c:?})",
                    c.m2_kg,
                    cfg.plant.m2
                );
            }
        }
        let nominal = config(sensors, 1.0);
        for stall_ms in [0, 5] {
            let c = watch(&nominal, stall_ms);
            assert_eq!(c.verdict, MassVerdict::Ok, "{sensors:?} nominal: {c:?}");
        }
    }
}
