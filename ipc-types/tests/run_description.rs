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

/// The robot on EtherCAT: X's drive and terminal channels by position, Y and Z by name.
const ROBOT_ON_ETHERCAT: &str = r#"
[io]
backend = "ethercat"
[io.ethercat]
interface = "veth-fx0"

[[axis]]
name = "x"
[axis.plant]
stiffness_from = "y"
[axis.drive]
position = 1
counts_per_metre = 5e5
[axis.sensors.ethercat.accelerometer]
position = 4
channel = 0
scale = 1.5e-3
offset = -0.02
[axis.sensors.ethercat.laser]
position = 4
channel = 1
scale = 1e-6

[[axis]]
name = "y"
model = "rigid"
[axis.plant]
force_limit = 5000.0
[axis.drive]
subdevice = "AKD-Y"
rated_torque = 20.0

[[axis]]
name = "z"
model = "rigid"
[axis.drive]
subdevice = "AKD-Z"

[move.start]
x = 0.0
y = 0.0
z = 0.3
[move.target]
x = 0.9
y = 0.4
"#;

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

#[test]
fn the_io_backend_and_each_axis_devices_round_trip() {
    use ipc_types::ethercat::{IoBackend, SubDeviceAddress};
    let cfg = MachineConfig::from_toml_str(ROBOT_ON_ETHERCAT).unwrap();
    let d = RunDescription::new(&cfg, &budgets(3)).unwrap();
    let text = d.to_toml_string();
    let back = RunDescription::from_toml_str(&text, "run.toml").unwrap();
    assert_eq!(back, d);
    assert_eq!(back.io.backend, IoBackend::Ethercat);
    assert_eq!(back.io.interface(), Some("veth-fx0"));
    let x = &back.io.axes[0];
    assert_eq!(x.drive.address(), Some(SubDeviceAddress::Position(1)));
    assert_eq!(x.drive.counts_per_metre, 5e5);
    assert_eq!(x.sensors.accelerometer.unwrap().offset, -0.02);
    assert_eq!(x.sensors.laser.unwrap().channel, 1);
    let y = &back.io.axes[1].drive;
    assert_eq!(
        y.address().map(|a| a.to_string()).as_deref(),
        Some("SubDevice \"AKD-Y\"")
    );
    assert_eq!(y.rated_torque, 20.0);
    assert!(back.io.axes[2].sensors.is_empty());

    // A description whose io section lost an axis, or the ethercat backend its interface, is
    // refused naming the field.
    let mut broken = d.clone();
    broken.io.axes.pop();
    let err = RunDescription::from_toml_str(&broken.to_toml_string(), "run.toml").unwrap_err();
    assert!(
        matches!(
            err,
            RunDescriptionError::Invalid {
                field: "io.axes",
                ..
            }
        ),
        "{err}"
    );
    let mut broken = d.clone();
    broken.io.ethercat.interface = None;
    let err = RunDescription::from_toml_str(&broken.to_toml_string(), "run.toml").unwrap_err();
    assert!(
        matches!(
            err,
            RunDescriptionError::Invalid {
                field: "io.ethercat.interface",
                ..
            }
        ),
        "{err}"
    );
    let mut broken = d;
    broken.io.axes[2].drive.subdevice = None;
    let err = RunDescription::from_toml_str(&broken.to_toml_string(), "run.toml").unwrap_err();
    assert!(err.to_string().contains("z"), "{err}");
}

#[test]
fn a_sim_run_description_carries_the_default_io() {
    let cfg = robot();
    let d = RunDescription::new(&cfg, &budgets(3)).unwrap();
    assert_eq!(d.io.backend, ipc_types::ethercat::IoBackend::Sim);
    assert_eq!(d.io.axes.len(), 3);
    assert!(!d.to_toml_string().contains("interface"));
}
