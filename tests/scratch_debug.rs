use flexaxis_controller::budget;
use flexaxis_tests::virtual_runtime::{move_start_ns, VirtualRuntime};
use ipc_types::faults::Scenario;

#[test]
fn dump() {
    let cfg = flexaxis::run::load_launch(None).unwrap();
    let b = budget::resolve(&cfg, 10).unwrap();
    let name = std::env::var("FAULT").unwrap_or("io_jitter".into());
    let e = flexaxis::faults::catalogue::find(&name).unwrap();
    let f = e.fault().clone();
    let mut rt = VirtualRuntime::new(
        &cfg,
        b,
        Scenario {
            faults: vec![f.clone()],
        },
    );
    let t0 = move_start_ns(&cfg);
    let onset = t0 + f.start_ns();
    rt.run_until(onset + 400_000_000);
    for c in rt
        .rec
        .cycles
        .iter()
        .filter(|c| c.t_ns >= onset - 5_000_000 && c.t_ns <= onset + 120_000_000)
    {
        let t = &c.telemetry;
        println!("{:8.3} {:?} {:?} idx {:5} x1 {:.5} x1r {:.5} x2 {:?} x2r {:.5} ex {:.2}mm u {:7.0} age {:5} e2e {:5} held {:5} loop {:5}",
            (c.t_ns as f64 - onset as f64)*1e-6, c.state, c.law, t.plan_index, t.x1, t.x1_ref, c.x2.map(|x| (x*1e5).round()/1e5), c.x2_ref,
            c.x2.map_or(0.0, |x| (x - c.x2_ref)*1e3), t.u, t.sensor_age_ns/1000, t.e2e_ns/1000, t.held_cmd_age_ns/1000, t.loop_latency_ns/1000);
    }
}
