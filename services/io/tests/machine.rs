//! The machine of several axes against the one-axis plant, closed forms, the energy balance of
//! a varying stiffness and the mode of Eq. 3; no allocation while stepping; construction errors.

use flexaxis_io::machine::{Machine, MachineError};
use flexaxis_io::plant::{Plant, PlantState, MAX_SUBSTEP};
use flexaxis_rt::alloc_count::{count, CountingAllocator};
use ipc_types::machine::{AxisPlant, RigidParams, StiffnessLaw, MAX_AXES};
use ipc_types::PlantParams;
use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use std::cell::Cell;
use std::f64::consts::PI;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn rigid(mass: f64, viscous: f64) -> AxisPlant {
    AxisPlant::Rigid(RigidParams {
        mass,
        viscous,
        force_limit: 5000.0,
        stroke_min: 0.0,
        stroke_max: 1.0,
    })
}

fn own_load(plant: PlantParams) -> AxisPlant {
    AxisPlant::Flexible {
        plant,
        stiffness: StiffnessLaw::OwnLoad,
    }
}

fn coupled(plant: PlantParams, source: usize, origin: f64, offset: f64) -> AxisPlant {
    AxisPlant::Flexible {
        plant,
        stiffness: StiffnessLaw::Coupled {
            source,
            origin,
            offset,
        },
    }
}

fn at(x: f64, v: f64) -> PlantState {
    PlantState {
        x1: x,
        v1: v,
        x2: x,
        v2: v,
    }
}

/// A force profile that changes every sample: a sine, a square wave and a ramp, N.
fn profile(t: f64) -> f64 {
    3000.0 * (2.0 * PI * 1.3 * t).sin()
        + if (t * 4.0) as i64 % 2 == 0 {
            800.0
        } else {
            -1200.0
        }
        - 500.0 * t
}

#[test]
fn one_own_load_axis_follows_the_plant_bit_for_bit() {
    let params = PlantParams::default();
    let initial = PlantState {
        x1: 0.1012,
        v1: 0.2,
        x2: 0.1,
        v2: -0.1,
    };
    let mut plant = Plant::new(params, initial);
    let mut machine = Machine::new(&[own_load(params)], &[initial]).unwrap();
    let ts = 1e-3;
    let mut u_prev = 0.0;
    // 4.5 s, the standard record; each period split as the simulator does with a latency
    // (0.2 ms of the previous force, 0.8 ms of the new), the brake engaged for the last 0.5 s.
    for k in 0..4500 {
        let t = k as f64 * ts;
        if k == 4000 {
            plant.set_brake(flexaxis_io::plant::HOLDING_BRAKE);
            machine.set_brake(0, flexaxis_io::plant::HOLDING_BRAKE);
        }
        let u = profile(t);
        plant.advance(u_prev, 0.2e-3);
        machine.advance(&[u_prev], 0.2e-3);
        plant.advance(u, 0.8e-3);
        machine.advance(&[u], 0.8e-3);
        u_prev = u;
        assert_eq!(machine.state(0), plant.state(), "step {k}");
    }
    assert_eq!(machine.energy(), plant.energy());
    assert_eq!(
        machine.stiffness(0),
        Some(params.stiffness(plant.state().x2))
    );
}

#[test]
fn rigid_axis_under_constant_force_follows_the_closed_form() {
    let (m, c, u) = (80.0, 200.0, 500.0);
    let mut machine = Machine::at_rest(&[rigid(m, c)], &[0.0]).unwrap();
    let tau = m / c;
    let mut worst_v = 0.0_f64;
    let mut worst_x = 0.0_f64;
    for k in 1..=3000 {
        machine.advance(&[u], 1e-3);
        let t = k as f64 * 1e-3;
        let decay = 1.0 - (-t / tau).exp();
        let v = u / c * decay;
        let x = u / c * (t - tau * decay);
        let s = machine.state(0);
        assert_eq!(
            (s.x1, s.v1),
            (s.x2, s.v2),
            "a rigid axis's load is its motor"
        );
        worst_v = worst_v.max((s.v1 - v).abs());
        worst_x = worst_x.max((s.x1 - x).abs());
    }
    eprintln!("rigid axis over 3 s: worst error v {worst_v:.2e} m/s, x {worst_x:.2e} m");
    assert!(worst_v < 1e-9, "velocity error {worst_v:e}");
    assert!(worst_x < 1e-9, "position error {worst_x:e}");
    assert_eq!(machine.stiffness(0), None);
}

#[test]
fn x_coupled_to_a_still_y_is_a_constant_stiffness_plant() {
    let params = PlantParams::default();
    let (y, origin, offset) = (0.4, 0.05, 2000.0);
    let k = params.k0 + params.stiffness_slope * (y - origin) + offset;
    let mut plant = Plant::new(
        PlantParams {
            k0: k,
            alpha: 0.0,
            ..params
        },
        at(0.3, 0.0),
    );
    let mut machine = Machine::new(
        &[coupled(params, 1, origin, offset), rigid(120.0, 30.0)],
        &[at(0.3, 0.0), at(y, 0.0)],
    )
    .unwrap();
    assert_eq!(machine.stiffness(0), Some(k));
    let mut worst = 0.0_f64;
    for step in 0..3000 {
        let u = profile(step as f64 * 1e-3);
        plant.advance(u, 1e-3);
        machine.advance(&[u, 0.0], 1e-3);
        let (a, b) = (machine.state(0), plant.state());
        worst = worst.max((a.x1 - b.x1).abs()).max((a.x2 - b.x2).abs());
        assert_eq!(machine.state(1), at(y, 0.0), "Y must stay still");
    }
    eprintln!("coupled X with Y still at {y} m vs constant-k plant over 3 s: {worst:.2e} m");
    assert!(worst < 1e-12, "difference {worst:e} m");
}

/// The power the energy of an undamped machine changes at: sum u v1 + 1/2 (dk/dt) (x1 - x2)^2.
fn power(m: &Machine, forces: &[f64]) -> f64 {
    let speeds: Vec<f64> = m.states().iter().map(|s| s.v2).collect();
    m.axes()
        .iter()
        .zip(m.states())
        .zip(forces)
        .map(|((a, s), u)| {
            u * s.v1
                + match a {
                    AxisPlant::Flexible { plant, stiffness } => {
                        let e = s.x1 - s.x2;
                        0.5 * stiffness.stiffness_rate(plant, s.v2, &speeds) * e * e
                    }
                    AxisPlant::Rigid(_) => 0.0,
                }
        })
        .sum()
}

/// An undamped machine: X's stiffness follows Y's load (Eq. 3), Y is rigid without friction,
/// Z's stiffness follows its own load (Eq. 7).
fn undamped_machine() -> Vec<AxisPlant> {
    let p = PlantParams {
        c: 0.0,
        ..PlantParams::default()
    };
    vec![coupled(p, 1, 0.0, 0.0), rigid(120.0, 0.0), own_load(p)]
}

struct Balance {
    /// E(T) - E(0) of the machine stepped at 1 ms, J.
    delta_e: f64,
    /// Trapezoid of the power over 1 us steps of the same motion, J.
    work: f64,
    /// Of which the stiffness's work, J.
    stiffness_work: f64,
    /// Sound bound on |delta_e - work| (see `energy_balance`), J.
    tolerance: f64,
}

/// Energy balance over `periods` ms from `initial` under constant `forces`.
///
/// The power is integrated along a 1 us trajectory (one RK4 step each) started from the same
/// state. The tolerance is a worst-case bound of three errors, none of them measured from the
/// two results themselves (so a wrong coupling cannot widen it):
/// - the trapezoid's, T h^2 / 12 |P''| at some point: twice T h^2 / 12 max |P''|, with P'' from
///   the samples' second differences;
/// - rounding along the 1 us trajectory: each of its n steps rounds every state component and
///   every power sample, moving the energy and the sum by at most a few eps of their terms, so
///   4 eps n (E(0) + E(T) + integral |P|); measured errors are 10 to 100 times smaller, as the
///   roundings do not all add up;
/// - the 1 ms steps' own error, taken as the same amount again: their 100 sub-steps round 100
///   times less, and RK4's energy error for the mode, (w h)^6 / 72 of E per sub-step with
///   w h = 5.6e-3, is 4e-16 of E per sub-step. RK4's truncation at 1 us is 1e8 times smaller.
fn energy_balance(initial: &[PlantState], forces: &[f64], periods: usize) -> Balance {
    let axes = undamped_machine();
    let mut coarse = Machine::new(&axes, initial).unwrap();
    let mut fine = coarse.clone();
    let e0 = coarse.energy();
    for _ in 0..periods {
        coarse.advance(forces, 1e-3);
    }
    let h = 1e-6;
    let n = periods * 1000;
    let mut p = Vec::with_capacity(n + 1);
    let mut ps = Vec::with_capacity(n + 1);
    // With no force the power is the stiffness's alone.
    let stiffness_power = |m: &Machine| power(m, &[0.0; 3]);
    p.push(power(&fine, forces));
    ps.push(stiffness_power(&fine));
    for _ in 0..n {
        fine.advance(forces, h);
        p.push(power(&fine, forces));
        ps.push(stiffness_power(&fine));
    }
    let trapezoid = |f: &[f64]| h * (f.iter().sum::<f64>() - 0.5 * (f[0] + f[f.len() - 1]));
    let work = trapezoid(&p);
    let stiffness_work = trapezoid(&ps);
    let abs_work = h * p.iter().map(|v| v.abs()).sum::<f64>();
    let p2 = p
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).abs() / (h * h))
        .fold(0.0, f64::max);
    let t = n as f64 * h;
    let e1 = coarse.energy();
    let rounding = 4.0 * f64::EPSILON * n as f64 * (e0.abs() + e1.abs() + abs_work);
    let tolerance = 2.0 * t * h * h / 12.0 * p2 + 2.0 * rounding;
    Balance {
        delta_e: e1 - e0,
        work,
        stiffness_work,
        tolerance,
    }
}

#[test]
fn energy_balance_needs_the_work_of_the_changing_stiffness() {
    // No force: only the stiffness works. X deflected 5 mm, Y crossing the stroke at 2 m/s.
    let b = energy_balance(
        &[
            PlantState {
                x1: 0.305,
                v1: 0.0,
                x2: 0.3,
                v2: 0.0,
            },
            at(0.1, 2.0),
            at(0.5, 0.0),
        ],
        &[0.0; 3],
        20,
    );
    let err = (b.delta_e - b.work).abs();
    eprintln!(
        "stiffness work {:.6e} J, dE {:.6e} J, error {err:.2e} J, tolerance {:.2e} J",
        b.stiffness_work, b.delta_e, b.tolerance
    );
    assert!(err <= b.tolerance, "error {err:e} J > {:e} J", b.tolerance);
    assert!(
        b.stiffness_work.abs() > 1e4 * b.tolerance,
        "the stiffness's work {:e} J must dominate the tolerance {:e} J",
        b.stiffness_work,
        b.tolerance
    );
}

fn flexible_state() -> impl Strategy<Value = PlantState> {
    (0.0..0.9_f64, -5e-3..5e-3_f64, -1.5..1.5_f64, -0.3..0.3_f64).prop_map(|(x, e, v, dv)| {
        PlantState {
            x1: x + e,
            v1: v + dv,
            x2: x,
            v2: v,
        }
    })
}

#[test]
fn energy_changes_by_the_work_of_forces_and_stiffness() {
    let mut runner = TestRunner::new(ProptestConfig {
        failure_persistence: None,
        ..ProptestConfig::with_cases(64)
    });
    let worst = Cell::new(0.0_f64);
    let cases = (
        flexible_state(),
        (0.0..0.4_f64, -2.0..2.0_f64),
        flexible_state(),
        prop::array::uniform3(-5000.0..5000.0_f64),
    );
    runner
        .run(&cases, |(x, y, z, forces)| {
            let b = energy_balance(&[x, at(y.0, y.1), z], &forces, 10);
            let err = (b.delta_e - b.work).abs();
            worst.set(worst.get().max(err / b.tolerance));
            prop_assert!(
                err <= b.tolerance,
                "dE {:e} J, work {:e} J (stiffness {:e} J): error {:e} J > {:e} J",
                b.delta_e,
                b.work,
                b.stiffness_work,
                err,
                b.tolerance
            );
            Ok(())
        })
        .unwrap();
    eprintln!(
        "energy balance over 10 ms, 64 cases: worst error / tolerance {:.3}",
        worst.get()
    );
}

/// Measured damped frequency, Hz, of X's free vibration with Y still at `y`, from the zero
/// crossings of x1 - x2 over 2 s.
fn x_frequency_with_y_at(params: PlantParams, y: f64) -> f64 {
    let d = 1e-5;
    let m = params.m1 + params.m2;
    // Centre of mass at rest at 0.3 m: only the mode moves.
    let x = PlantState {
        x1: 0.3 + d * params.m2 / m,
        v1: 0.0,
        x2: 0.3 - d * params.m1 / m,
        v2: 0.0,
    };
    let mut machine = Machine::new(
        &[coupled(params, 1, 0.0, 0.0), rigid(120.0, 30.0)],
        &[x, at(y, 0.0)],
    )
    .unwrap();
    let mut crossings = Vec::new();
    let mut e_prev = d;
    let n = (2.0 / MAX_SUBSTEP) as usize;
    for i in 1..=n {
        machine.advance(&[0.0, 0.0], MAX_SUBSTEP);
        let s = machine.state(0);
        let e = s.x1 - s.x2;
        if e_prev > 0.0 && e <= 0.0 || e_prev < 0.0 && e >= 0.0 {
            crossings.push(MAX_SUBSTEP * ((i - 1) as f64 + e_prev / (e_prev - e)));
        }
        e_prev = e;
    }
    assert!(
        crossings.len() >= 20,
        "only {} zero crossings",
        crossings.len()
    );
    let half_period =
        (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
    0.5 / half_period
}

#[test]
fn y_position_moves_x_mode_as_eq3_says() {
    let params = PlantParams::default();
    let meq = params.meq();
    let mut measured = [0.0; 2];
    for (f, y) in measured.iter_mut().zip([0.0, 0.4]) {
        let k = params.k0 + params.stiffness_slope * y;
        let wn = (k / meq).sqrt();
        let zeta = params.c / (2.0 * (k * meq).sqrt());
        let fd = wn * (1.0 - zeta * zeta).sqrt() / (2.0 * PI);
        *f = x_frequency_with_y_at(params, y);
        let err = (*f - fd).abs() / fd;
        eprintln!(
            "Y at {y} m: k = {k:.4e} N/m, Fn = {:.4} Hz, fd expected {fd:.4} Hz, measured {f:.4} Hz, \
             relative error {err:.2e}",
            wn / (2.0 * PI)
        );
        assert!(err < 5e-3, "Y at {y}: frequency error {err:e}");
    }
    // Eq. 3 and 4: Fn goes as sqrt(k); the 0.4 m of Y lower it by 29 %. Fn from the measured
    // damped frequency with the zeta of Eq. 4.
    let undamped = |f: f64, y: f64| {
        let k = params.k0 + params.stiffness_slope * y;
        let zeta = params.c / (2.0 * (k * meq).sqrt());
        f / (1.0 - zeta * zeta).sqrt()
    };
    let ratio = undamped(measured[1], 0.4) / undamped(measured[0], 0.0);
    let k_ratio = (params.k0 + params.stiffness_slope * 0.4) / params.k0;
    let ratio_err = (ratio - k_ratio.sqrt()).abs() / k_ratio.sqrt();
    eprintln!(
        "Fn(0.4) / Fn(0) = {ratio:.6}, sqrt(k(0.4) / k(0)) = {:.6}, relative error {ratio_err:.2e}",
        k_ratio.sqrt()
    );
    assert!(ratio_err < 5e-3, "frequency ratio error {ratio_err:e}");
}

#[test]
fn advance_does_not_allocate() {
    let params = PlantParams::default();
    let axes = [
        coupled(params, 1, 0.0, 0.0),
        rigid(120.0, 30.0),
        rigid(60.0, 20.0),
    ];
    let mut machine = Machine::at_rest(&axes, &[0.0, 0.0, 0.3]).unwrap();
    machine.set_brake(2, flexaxis_io::plant::HOLDING_BRAKE);
    let (probe, _) = count(|| std::hint::black_box(vec![1u8; 16]));
    assert!(probe > 0, "the counter must see an allocation");

    let mut out = [(0.0, 0.0); 3];
    let (allocations, checksum) = count(|| {
        let mut checksum = 0.0;
        for k in 0..1000 {
            let t = k as f64 * 1e-3;
            let forces = [profile(t), 300.0 * (2.0 * PI * t).sin(), 100.0];
            machine.advance(&forces, 1e-3);
            machine.accelerations(machine.states(), &forces, &mut out);
            checksum += machine.energy() + machine.stiffness(0).unwrap_or(0.0) + out[0].1;
        }
        checksum
    });
    eprintln!("1000 steps of 3 axes: {allocations} allocations, checksum {checksum:.6e}");
    assert!(checksum.is_finite());
    assert_eq!(allocations, 0, "allocations in 1000 steps");
}

#[test]
fn construction_errors_name_the_limit_and_the_axis() {
    let p = PlantParams::default();
    let many = vec![rigid(10.0, 1.0); MAX_AXES + 1];
    let err = Machine::at_rest(&many, &[0.0; MAX_AXES + 1]).unwrap_err();
    assert_eq!(err, MachineError::TooManyAxes { count: 17, max: 16 });
    assert!(err.to_string().contains("16"), "{err}");
    assert!(Machine::at_rest(&many[..MAX_AXES], &[0.0; MAX_AXES]).is_ok());

    let err =
        Machine::at_rest(&[rigid(10.0, 1.0), coupled(p, 1, 0.0, 0.0)], &[0.0; 2]).unwrap_err();
    assert_eq!(err, MachineError::CoupledToItself { axis: 1 });
    assert!(err.to_string().contains("axis 1"), "{err}");

    let err =
        Machine::at_rest(&[coupled(p, 5, 0.0, 0.0), rigid(10.0, 1.0)], &[0.0; 2]).unwrap_err();
    assert_eq!(
        err,
        MachineError::CouplingOutOfRange {
            axis: 0,
            coupled_to: 5,
            count: 2
        }
    );
    assert!(err.to_string().contains("axis 0"), "{err}");
    assert!(err.to_string().contains("axis 5"), "{err}");

    let err = Machine::at_rest(&[rigid(10.0, 1.0)], &[0.0; 2]).unwrap_err();
    assert_eq!(err, MachineError::LengthMismatch { axes: 1, states: 2 });

    let split = PlantState {
        x1: 0.1,
        v1: 0.0,
        x2: 0.2,
        v2: 0.0,
    };
    let err = Machine::new(&[own_load(p), rigid(10.0, 1.0)], &[split, split]).unwrap_err();
    assert!(
        matches!(err, MachineError::RigidStateSplit { axis: 1, .. }),
        "{err}"
    );

    // Any axis may be a source, rigid or flexible.
    assert!(Machine::at_rest(&[coupled(p, 1, 0.0, 0.0), own_load(p)], &[0.0, 0.2]).is_ok());
}
