//! The hot path does not allocate: plant integration, drive, sensors and the backend over many
//! steady-state cycles, counted by a global allocator (one test in this binary, counted per
//! thread so the harness's own threads do not interfere).

use flexaxis_io::backend::{DriveBackend, SimulatedBackend};
use flexaxis_io::plant::{Drive, Plant};
use flexaxis_io::sensors::Sensors;
use ipc_types::{PlantParams, SensorModel, SensorParams};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn steady_state_cycles_do_not_allocate() {
    let params = PlantParams::default();
    let sensors = Sensors::new(
        SensorParams {
            model: SensorModel::Realistic,
            accel_delay_samples: 5,
            ..SensorParams::default()
        },
        0.9,
    );
    let mut backend = SimulatedBackend::new(
        Plant::at_rest(params, 0.0),
        sensors,
        Drive::from_params(&params),
        0.0,
    );
    let probe = allocations();
    let counted = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations() > probe, "the counter must see an allocation");
    drop(counted);

    let before = allocations();
    let mut checksum = 0.0;
    for k in 0..5000 {
        let t = k as f64 * 1e-3;
        let r = backend.sample(t);
        checksum += r.x1 + r.a2 + r.laser.unwrap_or(0.0);
        backend.apply_force_at(t + 2e-4, 200.0 * ((k % 50) as f64 - 25.0));
    }
    let after = allocations();
    assert!(checksum.is_finite());
    assert_eq!(after - before, 0, "allocations in 5000 cycles");
}
