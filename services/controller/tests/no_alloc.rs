//! The hot-path `step`/`update` functions must not allocate: a counting global allocator over
//! 100 000 steady-state steps of each law, the velocity estimator and the bumpless switch.
//!
//! Only the measuring thread counts, whatever other threads of the harness do.

use flexaxis_controller::{
    BumplessSwitch, Law, Measurement, Reference, VelocityEstimator,
    DEFAULT_BUMPLESS_TIME_CONSTANT_S,
};
use ipc_types::{ControllerParams, LawKind, SensorModel};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;

struct Counting;

// Per thread: only the measured thread counts (the test harness's own threads may allocate
// meanwhile, e.g. while it waits on a slow test).
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn note_allocation() {
    let _ = ARMED.try_with(|armed| {
        if armed.get() {
            let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f`.
fn count(f: impl FnOnce()) -> usize {
    ALLOCATIONS.with(|n| n.set(0));
    ARMED.with(|a| a.set(true));
    f();
    ARMED.with(|a| a.set(false));
    ALLOCATIONS.with(|n| n.get())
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
