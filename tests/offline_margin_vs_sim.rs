//! The stability margin of `flexaxis_controller::margin` (a linear sampled model) against the
//! nonlinear offline simulator: just below the latency limit a perturbation of the load decays,
//! just above it grows.
//!
//! The margin model linearises k at the rest position x0; the simulated plant's k(x2) varies by
//! |dk/dx2| * 1e-4 m = 7 N/m out of ~9.6e4 N/m for the 0.1 mm perturbation used here, which moves
//! the limit by far less than the 10 % either side tested.

use flexaxis::sim::{ClosedLoop, SimSpec};
use flexaxis_controller::margin::{latency_limit, spectral_radius, MarginQuery, Scenario};
use flexaxis_controller::Reference;
use flexaxis_io::PlantState;
use ipc_types::{
    ControllerParams, LawKind, MoveParams, PlantParams, SensorModel, SensorParams,
};

/// Rest position of the linearisation, m (mid-stroke).
const X0: f64 = 0.45;
/// Initial load perturbation, m.
const PERTURBATION: f64 = 1e-4;
/// Window at the end of the run over which the envelope is taken, s.
const ENVELOPE_WINDOW_S: f64 = 0.5;

fn spec(law: LawKind, sensors: SensorParams, latency_s: f64) -> SimSpec {
    SimSpec {
        plant: PlantParams::default(),
        sensors,
        controller: ControllerParams {
            law,
            ..ControllerParams::default()
        },
        motion: MoveParams {
            start: X0,
            target: X0,
            ..MoveParams::default()
        },
        latency_s,
        duration_s: 1.0,
    }
}

/// max |x2 - x0| over the last `ENVELOPE_WINDOW_S` of a hold at x0 started with x2 = x0 + 1e-4 m.
fn final_envelope(spec: &SimSpec, duration_s: f64) -> f64 {
    let initial = PlantState {
        x1: X0,
        v1: 0.0,
        x2: X0 + PERTURBATION,
        v2: 0.0,
    };
    let mut lp = ClosedLoop::new(spec, initial).expect("valid latency");
    let hold = Reference {
        x1: X0,
        v1: 0.0,
        a1: 0.0,
    };
    let dt = spec.controller.period();
    let steps = (duration_s / dt).round() as usize;
    let window_start = steps - (ENVELOPE_WINDOW_S / dt).round() as usize;
    let mut envelope = 0.0f64;
    for k in 0..=steps {
        let s = lp.step(&hold);
        assert!(s.state.x2.is_finite(), "diverged to NaN at sample {k}");
        if k >= window_start {
            envelope = envelope.max((s.state.x2 - X0).abs());
        }
    }
    envelope
}

/// For one law and sensor model: the limit of the single nominal scenario at x0, then the
/// nonlinear loop at 0.9 and 1.1 times it.
fn check(law: LawKind, sensors: SensorParams, duration_s: f64) {
    let q = MarginQuery {
        plant: PlantParams::default(),
        controller: ControllerParams {
            law,
            ..ControllerParams::default()
        },
        sensors,
        law,
    };
    let scenario = Scenario {
        name: format!("nominal x0={X0}"),
        plant: PlantParams::default(),
        x0: X0,
    };
    let margin = latency_limit(&q, std::slice::from_ref(&scenario), 50e-3);
    assert!(!margin.beyond_range, "{law:?}: no limit below 50 ms");
    let limit = margin
        .latency_limit_s
        .unwrap_or_else(|| panic!("{law:?}: unstable at zero latency"));
    let mut ratios = [0.0; 2];
    for (i, factor) in [0.9, 1.1].into_iter().enumerate() {
        let latency = factor * limit;
        let rho = spectral_radius(&q, X0, latency);
        let envelope = final_envelope(&spec(law, sensors, latency), duration_s);
        ratios[i] = envelope / PERTURBATION;
        eprintln!(
            "{law:?} {:?}: limit {:.1} us; at {factor} x limit = {:.1} us rho = {rho:.6}, \
             envelope over the last {ENVELOPE_WINDOW_S} s of {duration_s} s / initial = {:.4}",
            sensors.model,
            limit * 1e6,
            latency * 1e6,
            ratios[i]
        );
    }
    assert!(
        ratios[0] < 1.0,
        "{law:?} {:?}: at 0.9 x the limit the perturbation did not decay: ratio {}",
        sensors.model,
        ratios[0]
    );
    assert!(
        ratios[1] > 1.0,
        "{law:?} {:?}: at 1.1 x the limit the perturbation did not grow: ratio {}",
        sensors.model,
        ratios[1]
    );
}

fn ideal() -> SensorParams {
    SensorParams {
        model: SensorModel::Ideal,
        ..SensorParams::default()
    }
}

/// Realistic structure (difference velocity through the low-pass, accelerometer one sample
/// late) but linear: no noise and a negligible quantum.
fn realistic_linear() -> SensorParams {
    SensorParams {
        model: SensorModel::Realistic,
        accel_noise_rms: 0.0,
        encoder_resolution: 1e-12,
        ..SensorParams::default()
    }
}

#[test]
fn accfb_ideal_decays_below_and_grows_above_the_limit() {
    check(LawKind::Accfb, ideal(), 5.0);
}

#[test]
fn industrial_ideal_decays_below_and_grows_above_the_limit() {
    check(LawKind::Industrial, ideal(), 5.0);
}

#[test]
fn accfb_realistic_linear_decays_below_and_grows_above_the_limit() {
    check(LawKind::Accfb, realistic_linear(), 5.0);
}

#[test]
fn industrial_realistic_linear_decays_below_and_grows_above_the_limit() {
    check(LawKind::Industrial, realistic_linear(), 5.0);
}
