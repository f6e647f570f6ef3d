//! The machine launch file: both forms parse to one machine, every bad value is refused naming
//! its axis and key.

use ipc_types::machine::{AxisPlant, StiffnessLaw, MAX_AXES};
use ipc_types::machine_config::MachineConfig;
use ipc_types::{Config, ConfigError, LawKind, MoveMode};

const ROBOT: &str = include_str!("../../launch/robot.toml");

fn refused(text: &str, needle: &str) {
    let e = MachineConfig::from_toml_str(text).expect_err(text);
    assert!(e.to_string().contains(needle), "{e}\n  expected: {needle}");
}

#[test]
fn a_single_axis_file_is_a_machine_of_one_axis_x() {
    let text = "[move]\ntarget = 0.5\nmode = \"load\"\nprofile = \"smooth\"\n";
    let m = MachineConfig::from_toml_str(text).unwrap();
    let cfg = Config::from_toml_str(text).unwrap();
    assert_eq!(m.single, Some(cfg));
    assert_eq!(m.machine.axes.len(), 1);
    let x = &m.machine.axes[0];
    assert_eq!(x.name, "x");
    assert_eq!(x.mode, MoveMode::Load);
    assert_eq!(
        x.plant,
        AxisPlant::Flexible {
            plant: cfg.plant.params(),
            stiffness: StiffnessLaw::OwnLoad
        }
    );
    assert_eq!(m.machine.path.target, vec![0.5]);
    assert_eq!(m.machine.path.length(), 0.5);
    // The move's limits are the path's, unchanged.
    let l = m.machine.path.effective_limits(&m.machine.axes);
    assert_eq!((l.v_max, l.a_max, l.j_max), (2.0, 4.0, 500.0));
    // A bad single-axis file is refused as before.
    refused("[plant]\nm1 = -1.0\n", "plant.m1");
}

#[test]
fn the_papers_robot_parses() {
    let m = MachineConfig::from_toml_str(ROBOT).unwrap();
    assert!(m.single.is_none());
    let names: Vec<_> = m.machine.axes.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["x", "y", "z"]);
    let [x, y, z] = &m.machine.axes[..] else {
        unreachable!()
    };
    match x.plant {
        AxisPlant::Flexible {
            stiffness:
                StiffnessLaw::Coupled {
                    source,
                    origin,
                    offset,
                },
            plant,
        } => {
            assert_eq!((source, origin, offset), (1, 0.0, 0.0));
            assert_eq!(plant.k0, 1.27e5);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(x.controller.law, LawKind::Accfb);
    assert_eq!(y.controller.law, LawKind::Industrial);
    assert!(y.controller.ki > 0.0, "the paper's PI");
    assert_eq!(y.controller.m1, 120.0);
    assert_eq!(z.controller.m1, 30.0);
    assert_eq!(m.machine.path.start, vec![0.0, 0.0, 0.315]);
    assert_eq!(m.machine.path.target, vec![0.9, 0.4, 0.315]);
    let l = m.machine.path.length();
    assert!((l - (0.81f64 + 0.16).sqrt()).abs() < 1e-15);
    let u = m.machine.path.direction();
    assert_eq!(u[2], 0.0, "Z holds");
}

/// The robot file with one line replaced.
fn robot_with(old: &str, new: &str) -> String {
    assert!(ROBOT.contains(old), "{old}");
    ROBOT.replacen(old, new, 1)
}

#[test]
fn bad_machine_values_are_refused_naming_axis_and_key() {
    refused(
        &robot_with("mass = 120.0", "mass = -3.0"),
        "[[axis]] `y`: invalid `plant.mass` = -3",
    );
    refused(&robot_with("mass = 120.0", "m1 = 3.0"), "m1");
    refused(
        &robot_with("stiffness_from = \"y\"", "stiffness_from = \"w\""),
        "plant.stiffness_from",
    );
    refused(
        &robot_with("stiffness_from = \"y\"", "stiffness_from = \"x\""),
        "another axis",
    );
    refused(
        &robot_with("y = 0.4", "y = 0.7"),
        "invalid `move.target.y` = 0.7: must be inside the stroke [0, 0.5] m",
    );
    refused(
        &robot_with("z = 0.315\n[move.target]", "[move.target]"),
        "move.start.z",
    );
    refused(&robot_with("x = 0.9", "x = 0.9\nw = 0.1"), "move.target.w");
    refused(&robot_with("name = \"z\"", "name = \"y\""), "unique");
    refused(
        &robot_with("name = \"z\"", "name = \"Z axis\""),
        "axis[2].name",
    );
    refused(
        &robot_with(
            "force_limit = 2000.0\nstroke_max = 0.5",
            "force_limit = 2000.0\nstroke_max = 0.5\n[axis.controller]\nlaw = \"accfb\"",
        ),
        "[[axis]] `z`: invalid `controller.law`",
    );
    refused(
        &robot_with("mode = \"motor\"", "mode = { y = \"load\" }"),
        "move.mode.y",
    );
    refused(
        &robot_with(
            "stiffness_from = \"y\"",
            "stiffness_from = \"y\"\nstiffness_offset = -1.0e5",
        ),
        "over the stroke of `y`",
    );
    refused(
        &robot_with("law = \"accfb\"", "law = \"accfb\"\nrate_hz = 500.0"),
        "one loop computes every axis",
    );
    refused(&format!("[plant]\nm1 = 3.0\n{ROBOT}"), "plant");
    refused(&robot_with("a_max = 4.0", "a_max = 0.0"), "move.a_max");
    refused(
        &robot_with(
            "[axis.sensors]",
            "[axis.limits]\nv_max = -1.0\n[axis.sensors]",
        ),
        "limits.v_max",
    );
    let many: String = (0..=MAX_AXES)
        .map(|i| format!("[[axis]]\nname = \"a{i}\"\nmodel = \"rigid\"\n"))
        .collect::<String>()
        + "[move.start]\n";
    refused(&many, "1 to 16");
}

#[test]
fn per_axis_mode_and_limits() {
    let text = robot_with("mode = \"motor\"", "mode = { x = \"load\" }")
        .replacen("profile = \"scurve\"", "profile = \"smooth\"", 1)
        .replacen(
            "[axis.controller]\nlaw = \"accfb\"",
            "[axis.controller]\nlaw = \"accfb\"\n[axis.limits]\nv_max = 1.0",
            1,
        );
    let m = MachineConfig::from_toml_str(&text).unwrap();
    assert_eq!(m.machine.axes[0].mode, MoveMode::Load);
    assert_eq!(m.machine.axes[1].mode, MoveMode::Motor);
    // X moves at 0.9 / L of the path speed: its own 1 m/s caps the path at L / 0.9 m/s.
    let l = m.machine.path.effective_limits(&m.machine.axes);
    let len = m.machine.path.length();
    assert!((l.v_max - len / 0.9).abs() < 1e-12, "{}", l.v_max);
    assert_eq!(l.a_max, 4.0);
    let e = ConfigError::Axis {
        axis: "y".into(),
        inner: Box::new(ConfigError::Parse {
            message: "m".into(),
        }),
    };
    assert!(e.to_string().starts_with("[[axis]] `y`: "));
}

/// The plant a margin analysis linearises over spans the coupled stiffness exactly.
#[test]
fn the_stiffness_span_of_a_coupled_axis_is_its_source_stroke() {
    let text = robot_with(
        "stiffness_from = \"y\"",
        "stiffness_from = \"y\"\nstiffness_origin = 0.1\nstiffness_offset = 2.0e3",
    );
    let m = MachineConfig::from_toml_str(&text).unwrap().machine;
    let x = &m.axes[0];
    let span = x.stiffness_span_plant(&m).unwrap();
    assert_eq!((span.stroke_min, span.stroke_max), (0.0, 0.5));
    let AxisPlant::Flexible { plant, stiffness } = x.plant else {
        unreachable!()
    };
    for y in [0.0, 0.13, 0.5] {
        let mut loads = [0.0; MAX_AXES];
        loads[1] = y;
        let k = stiffness.stiffness(&plant, 0.77, &loads);
        assert!(
            (span.stiffness(y) - k).abs() < 1e-9,
            "{y}: {} vs {k}",
            span.stiffness(y)
        );
        assert!((k - (1.27e5 - 1.56e5 * (y - 0.1) + 2.0e3)).abs() < 1e-9);
    }
    assert!(m.axes[1].stiffness_span_plant(&m).is_none(), "rigid");
}

#[test]
fn a_zenoh_table_is_set_aside_for_the_bridge_in_either_form() {
    let robot = include_str!("../../launch/robot.toml");
    let single = include_str!("../../launch/launch.toml");
    let zenoh = "\n[zenoh]\nmachine = \"m\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
    for text in [robot, single] {
        let without = MachineConfig::from_toml_str(text).unwrap();
        let with = MachineConfig::from_toml_str(&format!("{text}{zenoh}")).unwrap();
        assert_eq!(format!("{without:?}"), format!("{with:?}"));
    }
    // Anything else unknown is still refused.
    refused(
        &format!("{single}\n[zenoh_typo]\nmachine = \"m\"\n"),
        "zenoh_typo",
    );
}
