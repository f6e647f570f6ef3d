//! The run description survives its file form: the robot's machine (coupled stiffness, rigid
//! axes), a single-axis file (its infinite "no limit" axis limits), and refuses inconsistent
//! descriptions naming the field.

use ipc_types::budget::BudgetLimits;
use ipc_types::machine_config::MachineConfig;
use ipc_types::run::{RunDescription, RunDescriptionError};
use ipc_types::Config;

fn budgets(n: usize) -> Vec<BudgetLimits> {
    (0..n)
        .map(|i| BudgetLimits::from_margins(Some(2.7e-3 + i as f64 * 1e-4), Some(13e-3), 2.0))
        .collect()
}

fn robot() -> MachineConfig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../launch/robot.toml");
    MachineConfig::load(std::path::Path::new(path)).unwrap()
}

#[test]
fn the_robot_round_trips() {
    let cfg = robot();
    let d = RunDescription::new(&cfg, &budgets(3)).unwrap();
    let back = RunDescription::from_toml_str(&d.to_toml_string(), "run.toml").unwrap();
    assert_eq!(back, d);
    assert_eq!(back.axis_count(), 3);
    assert_eq!(back.names().collect::<Vec<_>>(), ["x", "y", "z"]);
    assert!(back.single.is_none());
    // Rigid Y: its own stroke and force limit, not the default plant's.
    let y = &cfg.machine.axes[1];
    assert_eq!(
        back.axes[1].limits.force_limit,
        y.plant.force_limit() * (1.0 + 1e-9)
    );
}

#[test]
fn a_single_axis_file_round_trips_with_its_infinite_limits() {
    let cfg = MachineConfig::from_single(&Config::default());
    assert!(cfg.machine.axes[0].limits.v_max.is_infinite());
    let d = RunDescription::new(&cfg, &budgets(1)).unwrap();
    let back = RunDescription::from_toml_str(&d.to_toml_string(), "run.toml").unwrap();
    assert_eq!(back, d);
    assert_eq!(back.single, Some(Config::default()));
    assert!(back.machine.axes[0].limits.v_max.is_infinite());
}

#[test]
fn inconsistent_descriptions_are_refused_naming_the_field() {
    let cfg = robot();
    let err = RunDescription::new(&cfg, &budgets(2)).unwrap_err();
    assert!(
        matches!(err, RunDescriptionError::Invalid { field: "axes", .. }),
        "{err}"
    );
    let mut d = RunDescription::new(&cfg, &budgets(3)).unwrap();
    d.machine.path.target.pop();
    let text = d.to_toml_string();
    let err = RunDescription::from_toml_str(&text, "run.toml").unwrap_err();
    assert!(err.to_string().contains("machine.path"), "{err}");
    let err = RunDescription::from_toml_str("runtime = 3", "run.toml").unwrap_err();
    assert!(matches!(err, RunDescriptionError::Parse { .. }), "{err}");
}
