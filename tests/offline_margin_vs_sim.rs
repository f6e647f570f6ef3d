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
use ipc_types::{ControllerParams, LawKind, MoveParams, PlantParams, SensorModel, SensorParams};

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
        jitter: flexaxis::sim::Jitter::NONE,
        duration_s: 1.0,
    }
}

/// What a perturbed hold did.
struct Response {
    /// max(|x1 - x0|, |x2 - x0|) over the last `ENVELOPE_WINDOW_S`, m.
    envelope: f64,
    /// Samples the drive saturated.
    saturated: usize,
}

/// A hold at x0 started with x2 = x0 + 1e-4 m, run for `duration_s`.
///
/// The envelope takes the motor as well as the load: an unstable loop may grow at a frequency
/// far above the load mode, where the spring filters it out of x2, and then saturate the drive.
fn perturbed_hold(spec: &SimSpec, duration_s: f64) -> Response {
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
            envelope = envelope
                .max((s.state.x1 - X0).abs())
                .max((s.state.x2 - X0).abs());
        }
    }
    Response {
        envelope,
        saturated: lp.saturated_samples,
    }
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
    let dt = q.controller.period();
    let mut ratios = [0.0; 2];
    for (i, factor) in [0.9, 1.1].into_iter().enumerate() {
        let latency = factor * limit;
        let rho = spectral_radius(&q, X0, latency);
        let r = perturbed_hold(&spec(law, sensors, latency), duration_s);
        let ratio = r.envelope / PERTURBATION;
        ratios[i] = ratio;
        // Linear prediction: the dominant mode scales by rho per sample; the window ends at
        // duration_s, so ln(ratio) ~ N ln(rho) up to the mode's share of the initial state.
        let predicted = (duration_s / dt) * rho.ln();
        eprintln!(
            "{law:?} {:?}: limit {:.1} us; at {factor} x limit ({:.1} us) rho = {rho:.6}, \
             envelope / initial = {ratio:.4e} (ln {:.2}, linear prediction ln {predicted:.2}), \
             {} samples saturated",
            sensors.model,
            limit * 1e6,
            latency * 1e6,
            ratio.ln(),
            r.saturated,
        );
        if r.saturated == 0 {
            // Without saturation the simulated loop is the linear one: its rate must match.
            let share = ratio.ln() / predicted;
            assert!(
                (0.6..1.4).contains(&share),
                "{law:?} {:?} at {factor} x limit: ln(envelope ratio) {:.3} vs linear {predicted:.3}",
                sensors.model,
                ratio.ln()
            );
        }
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

/// The simulator's timing is the margin model's (its module doc): with L = d Ts + f Ts, the plant
/// sees u_(k-d-1) over [t_k, t_k + f Ts) and u_(k-d) over [t_k + f Ts, t_(k+1)). Replaying the
/// simulator's own forces through a bare plant with that schedule must give its states; the
/// nearest other reading (the whole latency rounded up to d + 1 samples) must not.
#[test]
fn simulator_latency_convention_is_the_margin_models() {
    let ts = ControllerParams::default().period();
    let (d, f) = (1isize, 0.3);
    let latency = (d as f64 + f) * ts;
    let spec = spec(LawKind::Accfb, ideal(), latency);
    let initial = PlantState {
        x1: X0,
        v1: 0.0,
        x2: X0 + PERTURBATION,
        v2: 0.0,
    };
    let mut lp = ClosedLoop::new(&spec, initial).unwrap();
    // A 0.1 mm step of the reference so that the forces (~550 N) really move the motor.
    let step = Reference {
        x1: X0 + 1e-4,
        v1: 0.0,
        a1: 0.0,
    };
    let samples: Vec<_> = (0..200).map(|_| lp.step(&step)).collect();
    let u = |j: isize| if j < 0 { 0.0 } else { samples[j as usize].u };
    let replay = |schedule: &dyn Fn(isize) -> [(f64, f64); 2]| {
        let mut plant = flexaxis_io::Plant::new(spec.plant, initial);
        let mut worst = 0.0f64;
        for (k, s) in samples.iter().enumerate() {
            let r = plant.state();
            worst = worst
                .max((r.x1 - s.state.x1).abs())
                .max((r.x2 - s.state.x2).abs());
            for (force, h) in schedule(k as isize) {
                plant.advance(force, h);
            }
        }
        worst
    };
    let margin_model = replay(&|k| [(u(k - d - 1), f * ts), (u(k - d), (1.0 - f) * ts)]);
    let whole_samples = replay(&|k| [(u(k - d - 1), f * ts), (u(k - d - 1), (1.0 - f) * ts)]);
    let moved = samples
        .iter()
        .map(|s| (s.state.x1 - X0).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "latency convention: replay with the margin's schedule differs by {margin_model:.3e} m, \
         with d + 1 whole samples by {whole_samples:.3e} m; motor moved {moved:.3e} m"
    );
    assert!(moved > 5e-5, "the forces must move the motor: {moved:e} m");
    assert!(
        margin_model < 1e-13,
        "simulator and margin timing differ by {margin_model:e} m"
    );
    assert!(
        whole_samples > 1e-9,
        "the replay cannot tell the schedules apart ({whole_samples:e} m)"
    );
}
