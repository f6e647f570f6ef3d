//! The sensors of NOTES.md: motor encoder, load accelerometer and the verification laser, each
//! ideal or realistic.
//!
//! Owns what a sensor makes of the true state at a sample instant: quantisation, delay, noise,
//! bias and the laser's window. It must not integrate the plant or estimate anything (the
//! velocity estimate from the encoder belongs to the controller).

use ipc_types::{SensorModel, SensorParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::plant::PlantState;

/// What the sensors report at one sample instant t_k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorReading {
    /// Encoder position x1, m (quantised in the realistic model).
    pub x1: f64,
    /// Drive-reported motor velocity, m/s: the true x1' in the ideal model. The realistic
    /// encoder gives position only: then 0.0 with `v1_valid = false` (never NaN).
    pub v1: f64,
    /// Whether `v1` is a measurement.
    pub v1_valid: bool,
    /// Load acceleration x2'', m/s^2 (delayed, noisy and biased in the realistic model).
    pub a2: f64,
    /// Load position x2, m, only inside the laser's window; `None` outside.
    pub laser: Option<f64>,
}

/// Motor encoder: position rounded to the nearest multiple of its resolution.
#[derive(Debug, Clone, Copy)]
pub struct Encoder {
    resolution: f64,
}

impl Encoder {
    /// # Panics
    /// If `resolution` is not finite and > 0 (the configuration check refuses it first).
    pub fn new(resolution: f64) -> Self {
        assert!(
            resolution.is_finite() && resolution > 0.0,
            "sensors.encoder_resolution = {resolution}: must be finite and > 0"
        );
        Self { resolution }
    }

    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// `x` rounded to the nearest multiple of the resolution (halves away from zero), m.
    #[inline]
    pub fn quantise(&self, x: f64) -> f64 {
        (x / self.resolution).round() * self.resolution
    }
}

/// Load accelerometer: the true value `delay` samples late, plus a bias and white Gaussian noise.
///
/// The delay line holds `delay + 1` values and starts filled with 0, the true acceleration of a
/// plant at rest: a plant started in motion reads 0 (plus bias and noise) for the first `delay`
/// samples.
#[derive(Debug, Clone)]
pub struct Accelerometer {
    line: Vec<f64>,
    head: usize,
    noise_rms: f64,
    bias: f64,
    rng: ChaCha8Rng,
}

impl Accelerometer {
    /// Noise N(0, noise_rms^2) from a ChaCha8 generator seeded with `seed`: the same seed gives the
    /// same sequence, bit for bit.
    ///
    /// # Panics
    /// If `noise_rms` is not finite and >= 0, or `bias` is not finite.
    pub fn new(delay_samples: u32, noise_rms: f64, bias: f64, seed: u64) -> Self {
        assert!(
            noise_rms.is_finite() && noise_rms >= 0.0,
            "sensors.accel_noise_rms = {noise_rms}: must be finite and >= 0"
        );
        assert!(
            bias.is_finite(),
            "sensors.accel_bias = {bias}: must be finite"
        );
        Self {
            line: vec![0.0; delay_samples as usize + 1],
            head: 0,
            noise_rms,
            bias,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Delay, whole samples.
    pub fn delay_samples(&self) -> usize {
        self.line.len() - 1
    }

    /// Pushes the true acceleration at this sample and returns the output: the true value of
    /// `delay` samples ago + bias + noise, m/s^2. One call per sample; does not allocate.
    #[inline]
    pub fn measure(&mut self, a_true: f64) -> f64 {
        let n = self.line.len();
        self.line[self.head] = a_true;
        // The slot after the newest holds the oldest value: written n - 1 = delay samples ago.
        let oldest = self.line[(self.head + 1) % n];
        self.head = (self.head + 1) % n;
        let z: f64 = self.rng.sample(StandardNormal);
        oldest + self.bias + self.noise_rms * z
    }
}

/// Laser: the exact load position inside a window centred on the move's target, nothing outside.
#[derive(Debug, Clone, Copy)]
pub struct Laser {
    centre: f64,
    window: f64,
    lo: f64,
    hi: f64,
}

impl Laser {
    /// # Panics
    /// If `window` is not finite and > 0, or `centre` is not finite.
    pub fn new(centre: f64, window: f64) -> Self {
        assert!(
            window.is_finite() && window > 0.0,
            "sensors.laser_window = {window}: must be finite and > 0"
        );
        let mut laser = Self {
            centre: 0.0,
            window,
            lo: 0.0,
            hi: 0.0,
        };
        laser.set_centre(centre);
        laser
    }

    /// Moves the window to centre on `centre` (the next move's target), m.
    ///
    /// # Panics
    /// If `centre` is not finite.
    pub fn set_centre(&mut self, centre: f64) {
        assert!(
            centre.is_finite(),
            "laser centre = {centre}: must be finite"
        );
        self.centre = centre;
        self.lo = centre - 0.5 * self.window;
        self.hi = centre + 0.5 * self.window;
    }

    pub fn centre(&self) -> f64 {
        self.centre
    }

    pub fn window(&self) -> f64 {
        self.window
    }

    /// The window [centre - window/2, centre + window/2] as computed in f64, m, both ends
    /// inclusive.
    pub fn bounds(&self) -> (f64, f64) {
        (self.lo, self.hi)
    }

    /// `Some(x2)` iff x2 lies in [`Laser::bounds`]; `None` outside (and for NaN).
    #[inline]
    pub fn measure(&self, x2: f64) -> Option<f64> {
        (self.lo..=self.hi).contains(&x2).then_some(x2)
    }
}

/// All three sensors under one model.
#[derive(Debug, Clone)]
pub struct Sensors {
    model: SensorModel,
    encoder: Encoder,
    accelerometer: Accelerometer,
    laser: Laser,
}

impl Sensors {
    /// Sensors of `params` with the laser window centred on `laser_centre`, m. Preallocates the
    /// accelerometer's delay line (`params.accel_delay_samples + 1` values).
    ///
    /// `velocity_cutoff_hz` is not used here: the velocity filter is the controller's.
    ///
    /// # Panics
    /// On a parameter that `Config::validate` refuses (see [`Encoder::new`],
    /// [`Accelerometer::new`], [`Laser::new`]).
    pub fn new(params: SensorParams, laser_centre: f64) -> Self {
        Self {
            model: params.model,
            encoder: Encoder::new(params.encoder_resolution),
            accelerometer: Accelerometer::new(
                params.accel_delay_samples,
                params.accel_noise_rms,
                params.accel_bias,
                params.seed,
            ),
            laser: Laser::new(laser_centre, params.laser_window),
        }
    }

    pub fn model(&self) -> SensorModel {
        self.model
    }

    pub fn laser(&self) -> &Laser {
        &self.laser
    }

    pub fn set_laser_centre(&mut self, x: f64) {
        self.laser.set_centre(x);
    }

    /// Samples the sensors at t_k given the true state and true load acceleration (m/s^2) there.
    /// Call exactly once per sample: the accelerometer's delay counts calls. Does not allocate.
    ///
    /// Ideal: true x1, x1' (valid) and x2'', no noise, no delay. Realistic: quantised x1, no
    /// velocity, accelerometer delayed, biased and noisy. The laser is windowed in both.
    pub fn sample(&mut self, state: &PlantState, a2_true: f64) -> SensorReading {
        let laser = self.laser.measure(state.x2);
        match self.model {
            SensorModel::Ideal => SensorReading {
                x1: state.x1,
                v1: state.v1,
                v1_valid: true,
                a2: a2_true,
                laser,
            },
            SensorModel::Realistic => SensorReading {
                x1: self.encoder.quantise(state.x1),
                v1: 0.0,
                v1_valid: false,
                a2: self.accelerometer.measure(a2_true),
                laser,
            },
        }
    }
}
