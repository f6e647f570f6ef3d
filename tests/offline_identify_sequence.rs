//! `flexaxis identify`'s sequence and estimates (`flexaxis::identify`) on the perturbed machine
//! of #12: the controller and planner believe the nominal model of `[plant]` while the
//! simulated machine (`[identify] sim_plant`) has m1 +15 %, m2 -20 %, k0 +10 %, a stiffness
//! slope -25 % and zeta0 0.03, measured by realistic sensors (1 um encoder, accelerometer one
//! sample late with 0.05 m/s^2 noise). Checked for three noise seeds: masses and k0 within 3 %,
//! the slope within 10 %, zeta0 within 30 %, each inside its 95 % interval; and with the
//! identified model the accfb load-mode move's residual vibration drops back to the nominal
//! case's (a model equal to the machine).

use flexaxis::identify::{estimate, load_move_residual, run_sequence, simulated_plant};
use ipc_types::Config;

fn perturbed(seed: u64) -> Config {
    let text = include_str!("../launch/identify_perturbed.toml");
    let mut cfg = Config::from_toml_str(text).expect("the perturbed launch file parses");
    cfg.sensors.seed = seed;
    cfg.validate().expect("the perturbed launch file is valid");
    cfg
}

#[test]
fn the_perturbed_machine_is_identified_within_the_tolerances_and_inside_the_intervals() {
    for seed in [1, 2, 3] {
        let cfg = perturbed(seed);
        let truth = simulated_plant(&cfg);
        let seq = run_sequence(&cfg).expect("the sequence runs");
        assert_eq!(
            seq.saturated_samples, 0,
            "the excitation stays within the drive"
        );
        let id = estimate(&cfg, &seq).expect("the estimates");
        let zeta_truth = cfg.identify.sim_plant.unwrap().zeta0;
        let checks = [
            ("m1", id.masses.m1, id.masses.m1_ci95, truth.m1, 0.03),
            ("m2", id.masses.m2, id.masses.m2_ci95, truth.m2, 0.03),
            ("k0", id.k0.0, id.k0.1, truth.k0, 0.03),
            (
                "stiffness_slope",
                id.stiffness_slope.0,
                id.stiffness_slope.1,
                truth.stiffness_slope,
                0.10,
            ),
            ("zeta0", id.zeta0.0, id.zeta0.1, zeta_truth, 0.30),
        ];
        for (name, est, ci, t, tol) in checks {
            eprintln!(
                "seed {seed}: {name} = {est:.6e} +- {ci:.2e} (truth {t:.6e}, {:+.3} %)",
                (est / t - 1.0) * 1e2
            );
            assert!(
                (est / t - 1.0).abs() < tol,
                "seed {seed}: {name} {est} vs {t}: beyond {tol}"
            );
            assert!(
                (est - t).abs() <= ci,
                "seed {seed}: {name} {est} +- {ci} misses the truth {t}"
            );
        }
        if seed == 1 {
            let mut nominal = cfg;
            nominal.plant = cfg.identify.sim_plant.unwrap();
            nominal.controller.m1 = truth.m1;
            nominal.controller.m2 = truth.m2;
            let (nominal_m, _) = load_move_residual(&nominal, &truth).unwrap();
            let (before_m, _) = load_move_residual(&cfg, &truth).unwrap();
            let (after_m, _) = load_move_residual(&id.identified, &truth).unwrap();
            eprintln!(
                "residual vibration: before {:.4} mm, after {:.4} mm, nominal {:.4} mm",
                before_m * 1e3,
                after_m * 1e3,
                nominal_m * 1e3
            );
            assert!(
                before_m > 10.0 * nominal_m,
                "the model error shows: {before_m} vs {nominal_m}"
            );
            assert!(
                after_m <= 1.5 * nominal_m + 5e-6,
                "after {after_m} m vs nominal {nominal_m} m"
            );
        }
    }
}

#[test]
fn a_sequence_that_would_saturate_the_drive_is_refused_before_it_runs() {
    let mut cfg = perturbed(1);
    cfg.identify.rms_n = 2500.0;
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("identify.rms_n"), "{e}");
}
