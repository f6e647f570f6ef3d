//! The modal-mass estimate (`flexaxis_trajectory::identify`) against the plant it models: the
//! RK4 two-mass plant of `flexaxis-io` driven by a multisine force held over each 1 ms period,
//! sampled as the controller samples it (encoder x1, accelerometer x2'' at the sample instant,
//! the force it applied). Checked: the masses come back within 0.5 % from exact samples for any
//! plausible plant (proptest over masses, stiffness, damping), and within 3 %, inside their 95 %
//! intervals, from samples with a 1 um encoder and 0.05 m/s^2 rms accelerometer noise.

use flexaxis_io::plant::{Plant, PlantState};
use flexaxis_trajectory::identify::identify_masses;
use ipc_types::PlantParams;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT: f64 = 1e-3;
/// The columns' moving average with noisy sensors, samples (15 ms: the twice-differentiated
/// encoder's quantization noise would otherwise bias m1 low, as noise in a regressor does).
const SMOOTH: usize = 15;

/// (x1, a2, u) of `seconds` of a multisine excitation (2-40 Hz, amplitude `force` N).
fn record(params: PlantParams, seconds: f64, force: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut plant = Plant::new(params, PlantState::default());
    let freqs = [2.0, 3.7, 5.9, 8.3, 11.0, 15.5, 21.0, 29.0, 40.0];
    let n = (seconds / DT) as usize;
    let (mut x1, mut a2, mut u) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..n {
        let t = k as f64 * DT;
        let f: f64 = freqs
            .iter()
            .enumerate()
            .map(|(i, hz)| (2.0 * std::f64::consts::PI * hz * t + i as f64).sin())
            .sum::<f64>()
            * force
            / freqs.len() as f64;
        let s = plant.state();
        x1.push(s.x1);
        a2.push(Plant::accelerations(&params, &s, f).1);
        u.push(f);
        plant.advance(f, DT);
    }
    (x1, a2, u)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn exact_samples_give_the_masses_within_half_a_percent(
        m1 in 20.0f64..120.0,
        m2 in 10.0f64..90.0,
        k0 in 2e5f64..2e6,
        c in 0.0f64..400.0,
    ) {
        let params = PlantParams { m1, m2, k0, c, stiffness_slope: 0.0, ..PlantParams::default() };
        let (x1, a2, u) = record(params, 2.0, 500.0);
        let f = identify_masses(&x1, &a2, &u, DT, 1).unwrap();
        prop_assert!((f.m1 / m1 - 1.0).abs() < 5e-3, "m1 {} for {m1}: {f:?}", f.m1);
        prop_assert!((f.m2 / m2 - 1.0).abs() < 5e-3, "m2 {} for {m2}: {f:?}", f.m2);
    }
}

#[test]
fn noisy_sensors_give_the_masses_within_3_percent_inside_their_intervals() {
    let truth = PlantParams::default();
    let (x1, a2, u) = record(truth, 4.0, 3000.0);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let encoder = 1e-6;
    let x1: Vec<f64> = x1.iter().map(|x| (x / encoder).round() * encoder).collect();
    let a2: Vec<f64> = a2
        .iter()
        .map(|a| a + 0.05 * 3f64.sqrt() * rng.random_range(-1.0..1.0))
        .collect();
    let f = identify_masses(&x1, &a2, &u, DT, SMOOTH).unwrap();
    for (name, est, ci, m) in [
        ("m1", f.m1, f.m1_ci95, truth.m1),
        ("m2", f.m2, f.m2_ci95, truth.m2),
    ] {
        assert!((est / m - 1.0).abs() < 0.03, "{name} {est} for {m}: {f:?}");
        assert!(
            (est - m).abs() <= ci,
            "{name} {est} +- {ci} misses {m}: {f:?}"
        );
    }
}

#[test]
fn delayed_sensors_and_force_are_aligned_exactly() {
    // The force acts 1.4 periods after its sample and the accelerometer lags one sample, as a
    // realistic drive and sensor do: aligned by `Sampling`, the masses come back as from
    // aligned samples.
    let truth = PlantParams {
        stiffness_slope: 0.0,
        ..PlantParams::default()
    };
    let (delay_periods, accel_delay) = (1.4f64, 1usize);
    let n = 3000;
    let mut plant = Plant::new(truth, PlantState::default());
    let freqs = [2.0, 5.9, 8.3, 15.5, 29.0];
    let u: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 * DT;
            freqs
                .iter()
                .enumerate()
                .map(|(i, hz)| 600.0 * (2.0 * std::f64::consts::PI * hz * t + i as f64).sin())
                .sum()
        })
        .collect();
    let (d, f) = (delay_periods.floor() as usize, delay_periods.fract());
    let acting = |j: isize| if j >= 0 { u[j as usize] } else { 0.0 };
    let (mut x1, mut a2_true) = (Vec::new(), Vec::new());
    for k in 0..n {
        let s = plant.state();
        // Over [t_k, t_k + f dt) the force of sample k - d - 1 still acts, then that of k - d.
        let (old, new) = (
            acting(k as isize - d as isize - 1),
            acting(k as isize - d as isize),
        );
        x1.push(s.x1);
        a2_true.push(Plant::accelerations(&truth, &s, old).1);
        plant.advance(old, f * DT);
        plant.advance(new, (1.0 - f) * DT);
    }
    let a2: Vec<f64> = (0..n)
        .map(|k| {
            if k >= accel_delay {
                a2_true[k - accel_delay]
            } else {
                0.0
            }
        })
        .collect();
    let sampling = flexaxis_trajectory::identify::Sampling {
        dt: DT,
        smooth: 1,
        accel_delay,
        force_delay_s: delay_periods * DT,
    };
    let fit =
        flexaxis_trajectory::identify::identify_masses_sampled(&x1, &a2, &u, &sampling).unwrap();
    assert!((fit.m1 / truth.m1 - 1.0).abs() < 5e-3, "{fit:?}");
    assert!((fit.m2 / truth.m2 - 1.0).abs() < 5e-3, "{fit:?}");
    // Ignoring the delays biases the estimate.
    let naive = identify_masses(&x1, &a2, &u, DT, 1).unwrap();
    assert!(
        (naive.m2 / truth.m2 - 1.0).abs() > 5.0 * (fit.m2 / truth.m2 - 1.0).abs(),
        "{naive:?} vs {fit:?}"
    );
}
