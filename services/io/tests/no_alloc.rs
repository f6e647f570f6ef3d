//! The hot path does not allocate: plant integration, drive, sensors and the backend (one axis,
//! and the three coupled axes of `launch/robot.toml`) over many steady-state cycles, counted by a global allocator (one test in this binary, counted per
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

    // The three coupled axes of launch/robot.toml (realistic sensors), sampled together.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/robot.toml");
    let robot = ipc_types::machine_config::MachineConfig::load(&path).unwrap();
    let mut machine = flexaxis_io::io_loop::simulated_machine_backend(&robot.machine, 0.0).unwrap();
    let mut readings = [backend.sample(0, 5.0); 3];
    let before = allocations();
    for k in 0..5000 {
        let t = k as f64 * 1e-3;
        machine.sample_all(t, &mut readings);
        checksum += readings.iter().map(|r| r.x1 + r.a2).sum::<f64>();
        let u = 20.0 * ((k % 50) as f64 - 25.0);
        machine.apply_forces_at(t + 2e-4, &[u, 0.5 * u, 0.1 * u]);
        machine.set_holding_brake(2, k % 1000 > 900);
    }
    let after = allocations();
    assert!(checksum.is_finite());
    assert_eq!(
        after - before,
        0,
        "allocations in 5000 cycles of three axes"
    );
}
