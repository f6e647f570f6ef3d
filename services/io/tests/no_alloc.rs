//! The hot path does not allocate: plant integration, drive, sensors and the backend over many
//! steady-state cycles, counted by a global allocator (one test in this binary, counted per
//! thread so the harness's own threads do not interfere).

use flexaxis_io::backend::{DriveBackend, SimulatedBackend};
use flexaxis_io::plant::{Drive, Plant};
use flexaxis_io::sensors::Sensors;
use flexaxis_rt::alloc_count::{allocations_on_this_thread, CountingAllocator};
use ipc_types::{PlantParams, SensorModel, SensorParams};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> u64 {
    allocations_on_this_thread()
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
    let mut backend = SimulatedBackend::single(
        params,
        Plant::at_rest(params, 0.0).state(),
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
        let r = backend.sample(0, t);
        checksum += r.x1 + r.a2 + r.laser.unwrap_or(0.0);
        backend.apply_forces_at(t + 2e-4, &[200.0 * ((k % 50) as f64 - 25.0)]);
    }
    let after = allocations();
    assert!(checksum.is_finite());
    assert_eq!(after - before, 0, "allocations in 5000 cycles");
}
