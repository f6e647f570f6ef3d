//! The jitter margin of `flexaxis_controller::jitter` (a sufficient small-gain bound) against
//! the nonlinear offline simulator with a time-varying latency (`flexaxis sim --jitter-us`):
//! below the bound the loop is stable for random jitter (every seed of a set) and for the
//! switching pattern; the switching pattern reaching above the constant-delay margin grows.
//!
//! One scenario: the nominal plant held at mid-stroke, ideal sensors (the check is about the
//! loop, not the sensors), both margins of that scenario alone. Deterministic: the random
//! pattern is seeded, the switching one is a square wave.
//!
//! **Stable / grows.** A hold at x0 started with the load 0.1 mm off; the envelope is
//! max(|x1 - x0|, |x2 - x0|) over a window (the motor as well: an unstable loop may grow at a
//! frequency the spring filters out of x2). Stable: the last second's envelope is below half the
//! first quarter second's. Grows: the last second's envelope is above twice the first quarter
//! second's (a loop that saturates the drive within the first quarter second would read about 1).

use flexaxis::sim::{ClosedLoop, Jitter, JitterPattern, SimSpec};
use flexaxis_controller::jitter::jitter_limit;
use flexaxis_controller::margin::{latency_limit, MarginQuery, Scenario};
use flexaxis_controller::Reference;
use flexaxis_io::PlantState;
use ipc_types::{ControllerParams, LawKind, MoveParams, PlantParams, SensorModel, SensorParams};

/// Rest position of the hold, m (mid-stroke).
const X0: f64 = 0.45;
/// Initial load perturbation, m.
const PERTURBATION: f64 = 1e-4;
/// Length of each run, s.
const DURATION_S: f64 = 4.0;
/// Seeds of the random pattern.
const SEEDS: [u64; 8] = [1, 2, 3, 4, 5, 6, 7, 8];

fn ideal() -> SensorParams {
    SensorParams {
        model: SensorModel::Ideal,
        ..SensorParams::default()
    }
}

fn query(law: LawKind) -> MarginQuery {
    MarginQuery {
        plant: PlantParams::default(),
        controller: ControllerParams {
            law,
            ..ControllerParams::default()
        },
        sensors: ideal(),
        law,
    }
}

/// (constant-delay margin, jitter margin) of the nominal plant at x0, s.
fn margins(law: LawKind) -> (f64, f64) {
    let q = query(law);
    let sc = [Scenario {
        name: format!("nominal x0={X0}"),
        plant: PlantParams::default(),
        x0: X0,
    }];
    let c = latency_limit(&q, &sc, 50e-3).latency_limit_s.unwrap();
    let j = jitter_limit(&q, &sc, c).jitter_limit_s.unwrap();
    (c, j)
}

fn spec(law: LawKind, jitter: Jitter) -> SimSpec {
    SimSpec {
        plant: PlantParams::default(),
        sensors: ideal(),
        controller: ControllerParams {
            law,
            ..ControllerParams::default()
        },
        motion: MoveParams {
            start: X0,
            target: X0,
            ..MoveParams::default()
        },
        latency_s: 0.0,
        jitter,
        duration_s: DURATION_S,
    }
}

/// Envelopes over the first quarter second and the last second of a perturbed hold.
fn envelopes(spec: &SimSpec) -> (f64, f64) {
    let initial = PlantState {
        x1: X0,
        v1: 0.0,
        x2: X0 + PERTURBATION,
        v2: 0.0,
    };
    let mut lp = ClosedLoop::new(spec, initial).expect("valid spec");
    let hold = Reference {
        x1: X0,
        v1: 0.0,
        a1: 0.0,
    };
    let dt = spec.controller.period();
    let steps = (spec.duration_s / dt).round() as usize;
    let second = (1.0 / dt).round() as usize;
    let (mut first, mut last) = (0.0f64, 0.0f64);
    for k in 0..steps {
        let s = lp.step(&hold);
        assert!(s.state.x1.is_finite() && s.state.x2.is_finite());
        let e = (s.state.x1 - X0).abs().max((s.state.x2 - X0).abs());
        if k < second / 4 {
            first = first.max(e);
        }
        if k >= steps - second {
            last = last.max(e);
        }
    }
    (first, last)
}

fn jitter(amplitude_s: f64, pattern: JitterPattern, seed: u64) -> Jitter {
    Jitter {
        amplitude_s,
        pattern,
        seed,
    }
}

fn check(law: LawKind) {
    let (constant, jm) = margins(law);
    eprintln!(
        "{law:?}: constant-delay margin {:.1} us, jitter margin {:.1} us ({:.2} x)",
        constant * 1e6,
        jm * 1e6,
        jm / constant
    );
    assert!(jm <= constant && jm > 0.2 * constant);
    for seed in SEEDS {
        let (first, last) = envelopes(&spec(law, jitter(0.9 * jm, JitterPattern::Random, seed)));
        eprintln!(
            "  random 0.9 x jitter margin, seed {seed}: last / first {:.3e}",
            last / first
        );
        assert!(
            last < 0.5 * first,
            "{law:?} random jitter {:.1} us seed {seed}: last {last:e} vs first {first:e}",
            0.9 * jm * 1e6
        );
    }
    let (first, last) = envelopes(&spec(law, jitter(0.9 * jm, JitterPattern::Switching, 0)));
    eprintln!(
        "  switching 0.9 x jitter margin: last / first {:.3e}",
        last / first
    );
    assert!(
        last < 0.5 * first,
        "{law:?} switching jitter {:.1} us: last {last:e} vs first {first:e}",
        0.9 * jm * 1e6
    );
    let j = 1.2 * constant;
    let (first, last) = envelopes(&spec(law, jitter(j, JitterPattern::Switching, 0)));
    eprintln!(
        "  switching 1.2 x constant-delay margin: last / first {:.3e}",
        last / first
    );
    assert!(
        last > 2.0 * first,
        "{law:?} switching jitter {:.1} us: last {last:e} vs first {first:e}",
        j * 1e6
    );
}

#[test]
fn accfb_is_stable_below_the_jitter_margin_and_switching_above_the_constant_margin_grows() {
    check(LawKind::Accfb);
}

#[test]
fn industrial_is_stable_below_the_jitter_margin_and_switching_above_the_constant_margin_grows() {
    check(LawKind::Industrial);
}

#[test]
fn the_jitter_amplitude_is_validated() {
    for bad in [-1e-6, 0.2, f64::NAN, f64::INFINITY] {
        let s = spec(LawKind::Accfb, jitter(bad, JitterPattern::Random, 0));
        let initial = PlantState {
            x1: X0,
            v1: 0.0,
            x2: X0,
            v2: 0.0,
        };
        let e = ClosedLoop::new(&s, initial).err().expect("refused");
        assert!(e.to_string().contains("`jitter`"), "{e}");
    }
}
