//! The paper's robot on the virtual runtime (the three processes' own logic on one simulated
//! clock, `flexaxis_tests::virtual_runtime`): the coupled machine in the I/O loop, one
//! controller loop for X, Y and Z, the diagonal path streamed for every axis. Deterministic,
//! whatever the host.
//!
//! - Without faults the motors stay within 0.5 mm of the straight line (the bound; the
//!   offline simulator's machine gives the same) and every axis ends at its target.
//! - A fault injected on Y (its encoder jumps 50 mm mid-move; the drive's encoder check flags it
//!   at once): Y faults and its drive brakes on its own; X and Z stop with it (`machine_stop`),
//!   X reaching standstill when Y's drive does, so the motors stay on the line through the stop;
//!   the loads' (the tool's) distance from it is measured and bounded.
//!
//! Not every fault lets the others follow Y: a frozen encoder is found by plausibility after
//! `ENCODER_FROZEN_CYCLES` cycles, during which Y's loop, blind, pushes Y ahead of its
//! reference; its drive then brakes from a speed the controller never saw, and X, stopping in
//! the time Y's reference speed gives, ends its stop tens of ms before Y does.

use flexaxis::faults::host::widen;
use flexaxis_controller::budget;
use flexaxis_tests::virtual_runtime::{run_move_start_ns, DriveMark, VirtualRuntime, MS};
use ipc_types::faults::{Fault, FaultKind, Reaction, Scenario};
use ipc_types::machine::distance_from_line;
use ipc_types::machine_config::MachineConfig;
use ipc_types::messages::{AxisState, EventKind};
use ipc_types::run::RunDescription;

const ROBOT: &str = include_str!("../launch/robot.toml");

/// The robot with each axis's derived budget, the tolerant timing profile's watchdog and stale
/// limits (the virtual runtime has no host stalls, but the drive's watchdog is what a fault on
/// one axis must not trip on the others).
fn robot() -> RunDescription {
    let mut m = MachineConfig::from_toml_str(ROBOT).expect("the robot file loads");
    let widened = widen(&ipc_types::Config {
        runtime: m.runtime,
        budget: m.budget,
        ..ipc_types::Config::default()
    });
    m.runtime = widened.runtime;
    m.budget = widened.budget;
    let budgets: Vec<_> = (0..m.machine.axes.len())
        .map(|i| budget::resolve_axis(&m.machine, i, &m.budget, 10).expect("budget"))
        .collect();
    RunDescription::new(&m, &budgets).expect("a valid run")
}

/// The motors' and the loads' largest distance from the line over `states` after `from_s`, m.
fn off_line(run: &RunDescription, rt: &VirtualRuntime, from_s: f64, to_s: f64) -> (f64, f64) {
    let path = &run.machine.path;
    let u = path.direction();
    let io = rt.io().expect("the I/O process lives");
    let (mut motors, mut loads) = (0.0f64, 0.0f64);
    for (t, s) in &io.backend().machine_states {
        if *t < from_s || *t > to_s {
            continue;
        }
        let x1: Vec<f64> = s.iter().map(|s| s.x1).collect();
        let x2: Vec<f64> = s.iter().map(|s| s.x2).collect();
        motors = motors.max(distance_from_line(&x1, &path.start, &u));
        loads = loads.max(distance_from_line(&x2, &path.start, &u));
    }
    (motors, loads)
}

fn secs(t_ns: u64) -> f64 {
    t_ns.saturating_sub(flexaxis_tests::virtual_runtime::EPOCH_NS) as f64 * 1e-9
}

#[test]
fn the_robot_moves_on_the_diagonal_within_half_a_millimetre() {
    let run = robot();
    let start = run_move_start_ns(&run);
    let mut rt = VirtualRuntime::for_run(&run, Scenario::default());
    rt.run_until(start + 2500 * MS);
    let m = rt.machine().expect("the controller lives");
    for (i, a) in m.axes().iter().enumerate() {
        assert_eq!(a.state(), AxisState::Holding, "axis {i}");
    }
    assert!(
        rt.rec.events.iter().all(|e| !matches!(
            e.kind,
            EventKind::ControlledStop | EventKind::Fault | EventKind::Degraded
        )),
        "{:?}",
        rt.rec.events
    );
    let last = rt
        .io()
        .unwrap()
        .backend()
        .machine_states
        .last()
        .unwrap()
        .1
        .clone();
    for (i, s) in last.iter().enumerate() {
        let target = run.machine.path.target[i];
        assert!(
            (s.x2 - target).abs() < 1e-3,
            "axis {i} at {} (target {target})",
            s.x2
        );
    }
    let (motors, loads) = off_line(&run, &rt, secs(start), f64::INFINITY);
    assert!(motors < 0.5e-3, "motors {} mm off the line", motors * 1e3);
    // X's load swings on its spring under acceleration feedback: the tool is measured too.
    assert!(loads < 2e-3, "loads {} mm off the line", loads * 1e3);
    eprintln!(
        "diagonal: motors within {:.4} mm, loads within {:.4} mm of the line",
        motors * 1e3,
        loads * 1e3
    );
}

#[test]
fn a_fault_on_y_stops_x_and_y_on_the_path() {
    let run = robot();
    let start = run_move_start_ns(&run);
    let scenario = Scenario {
        faults: vec![Fault {
            name: "y encoder jump".into(),
            kind: FaultKind::EncoderJump,
            at_s: 0.3,
            duration_s: 0.0,
            magnitude: 0.05,
            expect: Reaction::Fault,
            axis: Some("y".into()),
        }],
    };
    let mut rt = VirtualRuntime::for_run(&run, scenario);
    rt.run_until(start + 2500 * MS);
    let m = rt.machine().expect("the controller lives");
    let states: Vec<AxisState> = m.axes().iter().map(|a| a.state()).collect();
    assert_eq!(
        states,
        [AxisState::Stopped, AxisState::Fault, AxisState::Stopped],
        "{:?}",
        rt.rec.events
    );
    // Y's encoder fault, then X and Z stopping with it, in the same cycle.
    let fault = rt
        .rec
        .events
        .iter()
        .find(|e| e.kind == EventKind::EncoderFault)
        .expect("Y's encoder fault");
    assert_eq!(fault.axis, 1);
    for axis in [0, 2] {
        let joined = rt
            .rec
            .events
            .iter()
            .find(|e| e.kind == EventKind::MachineStop && e.axis == axis)
            .unwrap_or_else(|| panic!("axis {axis} did not stop with Y"));
        assert_eq!(joined.t_ns, fault.t_ns);
        assert_eq!(joined.value, 1.0, "the cause is axis y");
    }
    // Y's drive took its power stage off at standstill (the controller's disable); X's and Z's
    // stayed on, holding where the stop ended.
    let y_off = rt
        .rec
        .drives
        .iter()
        .find(|(_, axis, m)| {
            *axis == 1 && *m == DriveMark::State(flexaxis_io::drive_logic::DriveState::Disabled)
        })
        .map(|(t, ..)| *t)
        .expect("Y's drive disabled");
    let io = rt.io().unwrap();
    assert!(io.drive(0).state() == flexaxis_io::drive_logic::DriveState::Enabled);
    // X's reference reaches standstill when Y's drive does (within a few drive cycles: Y's
    // drive brakes from its true speed, X from Y's reference speed at the fault).
    let x_stopped = rt
        .rec
        .telemetry
        .iter()
        .filter(|t| t.axis == 0 && t.t_ns > fault.t_ns)
        .find(|t| t.axis_state == AxisState::Stopped.code())
        .map(|t| t.t_ns)
        .expect("X stopped");
    let gap_ms = (x_stopped as f64 - y_off as f64) * 1e-6;
    assert!(gap_ms.abs() < 5.0, "X stopped {gap_ms} ms from Y's drive");
    // Through the stop the motors stay near the line; Y's quick stop at 10 m/s^2 makes X brake
    // at 10 |v_x| / |v_y| = 22.5 m/s^2, which swings X's load on its spring.
    let (motors, loads) = off_line(&run, &rt, secs(fault.t_ns), secs(x_stopped) + 0.5);
    eprintln!(
        "stop after Y's fault at t = {:.3} s: X stopped {gap_ms:.2} ms from Y's drive; motors within {:.4} mm, loads within {:.4} mm of the line",
        secs(fault.t_ns),
        motors * 1e3,
        loads * 1e3
    );
    assert!(motors < 1e-3, "motors {} mm off the line", motors * 1e3);
    assert!(loads < 10e-3, "loads {} mm off the line", loads * 1e3);
}
