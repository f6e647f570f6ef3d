//! Property: with acceleration feedback in motor mode (ideal sensors, zero latency) any move
//! inside the stroke at any jerk in [20, 1000] m/s^3 ends on its target and never asks more of
//! the drive than it has.

use flexaxis::sim::{simulate, SimSpec};
use ipc_types::{Config, LawKind, MoveMode, ProfileKind};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    #[test]
    fn accfb_motor_moves_end_on_target_within_the_force_limit(
        target in 0.0..=1.0f64,
        jerk in 20.0..=1000.0f64,
    ) {
        let mut s = SimSpec::from_config(&Config::default());
        s.controller.law = LawKind::Accfb;
        s.motion.mode = MoveMode::Motor;
        s.motion.profile = ProfileKind::Scurve;
        s.motion.target = target;
        s.motion.j_max = jerk;
        let r = simulate(&s).map_err(|e| TestCaseError::fail(format!("refused: {e}")))?;
        let end = r.trace.len() - 1;
        let miss = (r.trace.x1[end] - target).abs();
        let u_max = r.trace.u.iter().fold(0.0f64, |a, u| a.max(u.abs()));
        eprintln!("target {target:.4} m, J {jerk:.1}: miss {miss:.2e} m, max |u| {u_max:.0} N");
        prop_assert!(miss < 1e-5, "x1 ends {} m from the target", miss);
        prop_assert!(u_max <= s.plant.force_limit, "|u| reached {} N", u_max);
    }
}
