//! The hot-path `step`/`update` functions must not allocate: a counting global allocator over
//! 100 000 steady-state steps of each law, the velocity estimator and the bumpless switch.
//!
//! Only the measuring thread counts, whatever other threads of the harness do.

use flexaxis_controller::{
    BumplessSwitch, Law, Measurement, Reference, VelocityEstimator,
    DEFAULT_BUMPLESS_TIME_CONSTANT_S,
};
use flexaxis_rt::alloc_count::CountingAllocator;
use ipc_types::{ControllerParams, LawKind, SensorModel};
use std::hint::black_box;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn count(f: impl FnOnce()) -> u64 {
    flexaxis_rt::alloc_count::count(f).0
}

const STEPS: usize = 100_000;

fn inputs(i: usize) -> (Reference, Measurement) {
    let t = i as f64 * 1e-3;
    let r = Reference {
        x1: 0.1 * t.sin(),
        v1: 0.1 * t.cos(),
        a1: -0.1 * t.sin(),
    };
    let m = Measurement {
        x1: r.x1 + 1e-4,
        v1: r.v1,
        a2: 0.01 * (3.0 * t).sin(),
    };
    (r, m)
}

#[test]
fn hot_paths_do_not_allocate() {
    let p = ControllerParams {
        ki: 1e5,
        ..ControllerParams::default()
    };
    let mut accfb = Law::new(LawKind::Accfb, &p);
    let mut industrial = Law::new(LawKind::Industrial, &p);
    let mut vel = VelocityEstimator::new(SensorModel::Realistic, 200.0, p.period());
    let mut vel_ideal = VelocityEstimator::new(SensorModel::Ideal, 200.0, p.period());
    let mut switch = BumplessSwitch::new(LawKind::Accfb, &p, DEFAULT_BUMPLESS_TIME_CONSTANT_S);

    // The counter must see an allocation when there is one, or this test proves nothing.
    assert!(count(|| drop(black_box(vec![1u8; 64]))) >= 1);

    let n = count(|| {
        let mut sum = 0.0;
        for i in 0..STEPS {
            let (r, m) = inputs(i);
            sum += accfb.step(&r, &m);
            sum += industrial.step(&r, &m);
            sum += vel.update(m.x1, m.v1, false);
            sum += vel_ideal.update(m.x1, m.v1, i % 7 != 0);
            let u = switch.step(&r, &m);
            if i % 1000 == 999 {
                let to = match switch.kind() {
                    LawKind::Accfb => LawKind::Industrial,
                    LawKind::Industrial => LawKind::Accfb,
                };
                switch.switch_to(to, u, &r, &m);
            }
            sum += u;
        }
        black_box(sum);
    });
    assert_eq!(n, 0, "{n} allocations in {STEPS} steps");
}
