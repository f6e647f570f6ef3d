//! The simulator's determinism contract: the same spec gives the same trace bit for bit; the
//! sensors' seed is the only randomness, so it changes a realistic run and not an ideal one.

use flexaxis::sim::{simulate, SimSpec, Trace, TRACE_HEADER};
use ipc_types::{Config, SensorModel};

fn spec(model: SensorModel, seed: u64) -> SimSpec {
    let mut s = SimSpec::from_config(&Config::default());
    s.sensors.model = model;
    s.sensors.seed = seed;
    s
}

/// First (row, column name) at which the traces differ in their bits, if any.
fn first_difference(a: &Trace, b: &Trace) -> Option<(usize, &'static str)> {
    assert_eq!(a.len(), b.len(), "traces of different lengths");
    let names: Vec<&'static str> = TRACE_HEADER.split(',').collect();
    (0..a.len()).find_map(|k| {
        let (ra, rb) = (a.row(k), b.row(k));
        (0..ra.len())
            .find(|&i| ra[i].to_bits() != rb[i].to_bits())
            .map(|i| (k, names[i]))
    })
}

fn trace(s: &SimSpec) -> Trace {
    simulate(s).expect("the default move runs").trace
}

#[test]
fn same_realistic_spec_gives_the_same_trace_bit_for_bit() {
    let s = spec(SensorModel::Realistic, 12345);
    let a = trace(&s);
    let b = trace(&s);
    assert_eq!(a.len(), 4501);
    assert_eq!(first_difference(&a, &b), None);
    // Another thread: no hidden global state (thread-local generators, statics).
    let c = std::thread::spawn(move || trace(&s)).join().unwrap();
    assert_eq!(first_difference(&a, &c), None);
}

#[test]
fn another_seed_gives_another_realistic_trace() {
    let a = trace(&spec(SensorModel::Realistic, 12345));
    let b = trace(&spec(SensorModel::Realistic, 12346));
    let diff = first_difference(&a, &b);
    // The noise enters through the accelerometer, hence into u_0 and (zero latency) into the
    // motor acceleration a1 at t_0 it causes; nothing before.
    assert!(matches!(diff, Some((0, "a1"))), "first difference {diff:?}");
    assert_ne!(a.u[0].to_bits(), b.u[0].to_bits());
    let du =
        a.u.iter()
            .zip(&b.u)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
    // Two independent 0.05 m/s^2 rms noises through m2h = 46 kg: force differences of a few N.
    assert!(du > 1.0, "largest force difference only {du} N");
}

#[test]
fn ideal_sensors_ignore_the_seed() {
    let a = trace(&spec(SensorModel::Ideal, 1));
    let b = trace(&spec(SensorModel::Ideal, 987_654_321));
    assert_eq!(first_difference(&a, &b), None);
}
