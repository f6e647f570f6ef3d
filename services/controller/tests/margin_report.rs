//! The latency budget with the project's defaults, printed for the record:
//! `cargo test -p flexaxis-controller --test margin_report -- --ignored --nocapture`.
//! Ignored by default because it runs the full 270-scenario analysis (seconds, not ms); it
//! still asserts the ordering the physics demands.

use flexaxis_controller::margin::{latency_limit, scenarios, MarginQuery};
use ipc_types::{ControllerParams, LawKind, PlantParams, SensorModel, SensorParams};
use std::time::Instant;

#[test]
#[ignore = "full default analysis, run on demand"]
fn default_latency_budget() {
    let plant = PlantParams::default();
    let sc = scenarios(&plant, 10);
    let mut limits = Vec::new();
    for model in [SensorModel::Ideal, SensorModel::Realistic] {
        for law in [LawKind::Accfb, LawKind::Industrial] {
            let q = MarginQuery {
                plant,
                controller: ControllerParams::default(),
                sensors: SensorParams {
                    model,
                    ..SensorParams::default()
                },
                law,
            };
            let t = Instant::now();
            let m = latency_limit(&q, &sc, 0.02);
            let elapsed = t.elapsed();
            let l = m.latency_limit_s.expect("stable at zero latency");
            println!(
                "{:>10} {:>9}: limit {:8.1} us, worst {}, {} grid points, {:.2?}",
                law.name(),
                format!("{model:?}"),
                l * 1e6,
                m.worst_scenario,
                m.table.len(),
                elapsed
            );
            let tail: Vec<String> = m.table[m.table.len().saturating_sub(3)..]
                .iter()
                .map(|(lat, rho)| format!("{:.0} us: {rho:.6}", lat * 1e6))
                .collect();
            println!("{:>21}  worst rho near the limit: {}", "", tail.join(", "));
            limits.push(l);
        }
    }
    // [accfb ideal, industrial ideal, accfb realistic, industrial realistic]
    assert!(limits[0] < limits[1] && limits[2] < limits[3]);
    assert!(limits[2] < limits[0] && limits[3] < limits[1]);
}
