//! Cost of the offline simulator: one default move (accfb, motor reference, J = 500 m/s^3,
//! 4.5 s = 4501 samples, 20 RK4 sub-steps each) with ideal and with realistic sensors, and the
//! whole `sim --table` matrix. Real-time factor = 4.5 s / time per move.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use flexaxis::sim::{simulate, SimSpec};
use flexaxis::table;
use ipc_types::{Config, SensorModel};

fn default_spec() -> SimSpec {
    SimSpec::from_config(&Config::default())
}

fn simulate_move(c: &mut Criterion) {
    let ideal = default_spec();
    assert_eq!(simulate(&ideal).unwrap().trace.len(), 4501);
    c.bench_function("simulate default move (ideal sensors)", |b| {
        b.iter(|| simulate(black_box(&ideal)).unwrap())
    });
    let mut realistic = default_spec();
    realistic.sensors.model = SensorModel::Realistic;
    c.bench_function("simulate default move (realistic sensors)", |b| {
        b.iter(|| simulate(black_box(&realistic)).unwrap())
    });
}

fn table_run(c: &mut Criterion) {
    let base = table::TableSpec::Single(default_spec());
    let mut group = c.benchmark_group("table");
    group.sample_size(10);
    group.bench_function("table::run (whole matrix)", |b| {
        b.iter(|| table::run(black_box(&base)))
    });
    group.finish();
}

// Criterion's HTML plots draw text through plotters, whose font features this workspace sets
// for its own figures (no system fonts): the plotting panics, so report numbers only.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = simulate_move, table_run
}
criterion_main!(benches);
