//! Sensor models: encoder quantisation, accelerometer delay, noise statistics and determinism,
//! laser window.

use flexaxis_io::plant::PlantState;
use flexaxis_io::sensors::{Accelerometer, Encoder, Laser, Sensors};
use ipc_types::{SensorModel, SensorParams};
use proptest::prelude::*;

fn realistic(delay: u32, rms: f64, bias: f64, seed: u64) -> SensorParams {
    SensorParams {
        model: SensorModel::Realistic,
        accel_delay_samples: delay,
        accel_noise_rms: rms,
        accel_bias: bias,
        seed,
        ..SensorParams::default()
    }
}

fn state(x1: f64, v1: f64, x2: f64) -> PlantState {
    PlantState {
        x1,
        v1,
        x2,
        v2: 0.0,
    }
}

/// The next f64 above / below a positive finite `x`.
fn up(x: f64) -> f64 {
    f64::from_bits(x.to_bits() + 1)
}
fn down(x: f64) -> f64 {
    f64::from_bits(x.to_bits() - 1)
}

proptest! {
    #[test]
    fn encoder_error_is_at_most_half_a_quantum(x in -2.0..2.0f64, res in 1e-8..1e-3f64) {
        let enc = Encoder::new(res);
        let q = enc.quantise(x);
        // Rounding of x / res and of the product adds a few ulp of x.
        prop_assert!((q - x).abs() <= 0.5 * res + 4.0 * f64::EPSILON * x.abs());
        let n = q / res;
        prop_assert!((n - n.round()).abs() < 1e-6, "not a multiple: {n}");
    }
}

#[test]
fn encoder_rounds_to_nearest() {
    let enc = Encoder::new(1e-6);
    assert_eq!(enc.quantise(0.0), 0.0);
    assert_eq!(enc.quantise(3.4e-6), 3e-6);
    assert_eq!(enc.quantise(3.6e-6), 4e-6);
    assert_eq!(enc.quantise(-3.6e-6), -4e-6);
}

#[test]
fn ideal_sensors_report_the_truth_at_t_k() {
    let mut s = Sensors::new(SensorParams::default(), 0.9);
    let r = s.sample(&state(0.123456789, 1.7, 0.5), 3.25);
    assert_eq!(r.x1, 0.123456789);
    assert_eq!(r.v1, 1.7);
    assert!(r.v1_valid);
    assert_eq!(r.a2, 3.25);
    assert_eq!(r.laser, None);
    let r = s.sample(&state(0.9, 0.0, 0.905), -1.0);
    assert_eq!(r.a2, -1.0, "no delay in the ideal model");
    assert_eq!(r.laser, Some(0.905));
}

#[test]
fn realistic_encoder_quantises_and_gives_no_velocity() {
    let mut s = Sensors::new(realistic(1, 0.0, 0.0, 1), 0.9);
    let r = s.sample(&state(0.123_456_789, 1.7, 0.5), 0.0);
    assert!((r.x1 - 0.123_457).abs() < 1e-15);
    assert_eq!(r.v1, 0.0);
    assert!(!r.v1_valid);
}

#[test]
fn accelerometer_delay_is_exactly_the_configured_samples() {
    for delay in [0u32, 1, 3, 7] {
        let bias = 0.125;
        let mut s = Sensors::new(realistic(delay, 0.0, bias, 1), 0.9);
        let truth: Vec<f64> = (0..30).map(|k| (k as f64).powi(2) + 1.0).collect();
        for (k, &a) in truth.iter().enumerate() {
            let r = s.sample(&state(0.0, 0.0, 0.0), a);
            let expected = if k >= delay as usize {
                truth[k - delay as usize]
            } else {
                0.0
            };
            assert_eq!(r.a2, expected + bias, "delay {delay}, sample {k}");
        }
    }
}

#[test]
fn accelerometer_noise_has_the_configured_rms_and_zero_mean() {
    let rms = 0.05;
    let n = 100_000;
    let mut acc = Accelerometer::new(1, rms, 0.0, 42);
    let (mut sum, mut sum2) = (0.0, 0.0);
    for _ in 0..n {
        let y = acc.measure(0.0);
        sum += y;
        sum2 += y * y;
    }
    let mean = sum / n as f64;
    let std = (sum2 / n as f64 - mean * mean).sqrt();
    eprintln!("noise over {n} samples: mean {mean:.3e}, std {std:.5} (rms {rms})");
    assert!((std - rms).abs() < 0.05 * rms, "std {std}");
    assert!(mean.abs() < 4.0 * rms / (n as f64).sqrt(), "mean {mean}");
}

#[test]
fn noise_is_deterministic_per_seed() {
    let run = |seed| {
        let mut s = Sensors::new(realistic(1, 0.05, 0.01, seed), 0.9);
        (0..1000)
            .map(|k| {
                s.sample(&state(k as f64 * 1e-4, 0.0, 0.0), (k as f64).sin())
                    .a2
                    .to_bits()
            })
            .collect::<Vec<u64>>()
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn laser_sees_only_inside_its_inclusive_window() {
    let mut laser = Laser::new(0.9, 0.02);
    let (lo, hi) = laser.bounds();
    assert!((lo - 0.89).abs() < 1e-15 && (hi - 0.91).abs() < 1e-15);
    assert_eq!(laser.measure(0.9), Some(0.9));
    assert_eq!(laser.measure(lo), Some(lo));
    assert_eq!(laser.measure(hi), Some(hi));
    assert_eq!(laser.measure(down(lo)), None);
    assert_eq!(laser.measure(up(hi)), None);
    assert_eq!(laser.measure(0.0), None);
    assert_eq!(laser.measure(f64::NAN), None);
    laser.set_centre(0.1);
    assert_eq!(laser.measure(0.9), None);
    assert_eq!(laser.measure(0.1 + 0.009), Some(0.109));
}

#[test]
fn sensors_move_the_laser_window() {
    let mut s = Sensors::new(SensorParams::default(), 0.9);
    assert_eq!(s.sample(&state(0.0, 0.0, 0.0), 0.0).laser, None);
    s.set_laser_centre(0.0);
    assert_eq!(s.sample(&state(0.0, 0.0, 0.0), 0.0).laser, Some(0.0));
}
