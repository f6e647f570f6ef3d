//! The paper's robot offline: X flexible with its stiffness following the Y load (Eq. 3), Y
//! rigid under its PI loop, on one straight path. Along a straight line Eq. 3 is the alpha
//! model of Eq. 7 (alpha = Dy / Dx), so the coupled machine must reproduce the single-axis
//! model of the same X move, up to what Y's tracking error does to X's stiffness; and one
//! time law on the path keeps the tool on the line.

use flexaxis::machine_sim::{simulate_machine, MachineResult, MachineSpec, StopSpec};
use flexaxis::sim::{simulate, SimResult, SimSpec};
use ipc_types::machine_config::MachineConfig;
use ipc_types::Config;

/// X and Y of the paper's robot, the diagonal 0 -> (0.9, 0.4) m.
fn xy(mode: &str, profile: &str) -> String {
    xy_to(mode, profile, 0.4)
}

/// X and Y, the line 0 -> (0.9, y) m.
fn xy_to(mode: &str, profile: &str, y: f64) -> String {
    format!(
        r#"
[[axis]]
name = "x"
model = "flexible"
[axis.plant]
stiffness_from = "y"
[axis.controller]
law = "accfb"

[[axis]]
name = "y"
model = "rigid"

[move]
mode = "{mode}"
profile = "{profile}"
smooth_ms = 20.0
j_max = 500.0
[move.start]
x = 0.0
y = 0.0
[move.target]
x = 0.9
y = {y}
"#
    )
}

fn machine_run(text: &str) -> MachineResult {
    let m = MachineConfig::from_toml_str(text).unwrap();
    simulate_machine(&MachineSpec {
        machine: m.machine,
        latency_s: 0.0,
        duration_s: 4.5,
        stop: None,
    })
    .unwrap()
}

/// The single-axis alpha model of the machine's X move: alpha = Dy / Dx, the X projection of
/// the path's limits.
fn alpha_model(r: &MachineResult, alpha: f64) -> SimResult {
    let m = &r.spec.machine;
    let limits = m.path.effective_limits(&m.axes);
    let ux = m.path.direction()[0];
    let x = &m.axes[0];
    let mut cfg = Config::default();
    cfg.plant.alpha = alpha;
    cfg.motion.mode = x.mode;
    cfg.motion.profile = m.path.profile;
    cfg.motion.smooth_ms = m.path.smooth_ms;
    cfg.motion.start = 0.0;
    cfg.motion.target = 0.9;
    cfg.motion.v_max = limits.v_max * ux;
    cfg.motion.a_max = limits.a_max * ux;
    cfg.motion.j_max = limits.j_max * ux;
    cfg.controller.law = x.controller.law;
    cfg.validate().unwrap();
    simulate(&SimSpec::from_config(&cfg)).unwrap()
}

fn within_percent(what: &str, a: Option<f64>, b: Option<f64>, pct: f64) {
    let (a, b) = (a.expect(what), b.expect(what));
    assert!(
        (a - b).abs() <= pct / 100.0 * b.abs(),
        "{what}: machine {a} s vs alpha model {b} s"
    );
}

/// Runs the diagonal and its alpha model; every time metric of X within 1 %, except (motor
/// mode) the load's settle times: there the load rings after the move (4.6 mm peak to peak),
/// and the models differ in what sets X's stiffness during the move: the alpha model takes
/// alpha times X's own lagging, ringing load, the machine Y's load, which tracks its path
/// within 40 um. The residual differs by about 3 % in amplitude, and the time its decaying
/// envelope crosses 0.5 mm jumps by a half period with it: those are checked through the
/// residual amplitude instead (5 %).
fn compare(mode: &str, profile: &str) -> (MachineResult, SimResult) {
    let r = machine_run(&xy(mode, profile));
    let single = alpha_model(&r, 0.4 / 0.9);
    let (m, s) = (r.metrics(0), single.metrics());
    let mut times = vec![
        ("t_ref_end", m.t_ref_end, s.t_ref_end),
        ("m_t95", m.m_t95, s.m_t95),
        ("l_t95", m.l_t95, s.l_t95),
        ("m_settle_0.05", m.m_settle_0_05, s.m_settle_0_05),
        ("m_settle_0.2", m.m_settle_0_2, s.m_settle_0_2),
        ("m_settle_0.5", m.m_settle_0_5, s.m_settle_0_5),
        ("l_reach_0.2", m.l_reach_0_2, s.l_reach_0_2),
        ("l_reach_0.5", m.l_reach_0_5, s.l_reach_0_5),
    ];
    if mode == "load" {
        times.extend([
            ("l_settle_0.05", m.l_settle_0_05, s.l_settle_0_05),
            ("l_settle_0.2", m.l_settle_0_2, s.l_settle_0_2),
            ("l_settle_0.5", m.l_settle_0_5, s.l_settle_0_5),
        ]);
    } else {
        let (a, b) = (m.res_amp.unwrap(), s.res_amp.unwrap());
        assert!((a - b).abs() < 0.05 * b, "res_amp {a} m vs {b} m");
    }
    for (what, a, b) in times {
        within_percent(what, a, b, 1.0);
    }
    (r, single)
}

#[test]
fn the_coupled_diagonal_is_the_alpha_model_in_motor_mode_and_stays_on_the_line() {
    let (r, single) = compare("motor", "scurve");
    // The references are the same move.
    let dx: f64 = r.traces[0]
        .x1_ref
        .iter()
        .zip(&single.trace.x1_ref)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(dx < 1e-9, "X reference differs by {dx} m");
    let e = r.path_error();
    assert!(
        e.motor_max < 0.5e-3,
        "motors {:.4} mm from the line at t = {} s",
        e.motor_max * 1e3,
        e.motor_at_t
    );
    // Y's PI tracks: its own error stays well inside the path tolerance.
    let ey = r.metrics(1).e1_max.unwrap();
    assert!(ey < 0.5e-3, "Y error {ey} m");
    // It reaches its target.
    let y_end = *r.traces[1].x1.last().unwrap();
    assert!((y_end - 0.4).abs() < 50e-6, "Y ends at {y_end} m");
}

#[test]
fn the_coupled_diagonal_is_the_alpha_model_in_load_mode() {
    let (r, _) = compare("load", "smooth");
    // In load mode the loads follow the line (the X motor leads by the spring's deflection).
    let e = r.path_error();
    assert!(
        e.load_max < 0.5e-3,
        "loads {:.4} mm from the line at t = {} s",
        e.load_max * 1e3,
        e.load_at_t
    );
}

/// Largest |x2| difference of X between a machine run and a single-axis run, m.
fn load_difference(r: &MachineResult, s: &SimResult) -> f64 {
    r.traces[0]
        .x2
        .iter()
        .zip(&s.trace.x2)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

/// The X stiffness the machine integrates follows Y: on the line to (0.9, 0.2) m, X moves as
/// the alpha model with alpha = 0.2 / 0.9, not as the default alpha = 0.444 of its own plant
/// table.
#[test]
fn x_feels_where_y_is() {
    let r = machine_run(&xy_to("motor", "scurve", 0.2));
    let coupled = load_difference(&r, &alpha_model(&r, 0.2 / 0.9));
    let own_alpha = load_difference(&r, &alpha_model(&r, 0.444));
    assert!(
        coupled * 5.0 < own_alpha,
        "X load differs by {coupled} m from the alpha = 0.222 model and by {own_alpha} m from alpha = 0.444"
    );
}

/// A stop mid-move (what a fault on any axis does): every axis brakes on one time law from its
/// reference, all reach rest together short of the target, and the tool stays on the line.
#[test]
fn a_stop_mid_move_keeps_every_axis_on_the_path() {
    let m = MachineConfig::from_toml_str(&xy("motor", "scurve")).unwrap();
    let decel = m.runtime.stop_decel;
    let r = simulate_machine(&MachineSpec {
        machine: m.machine,
        latency_s: 0.0,
        duration_s: 4.5,
        stop: Some(StopSpec { at_s: 0.3, decel }),
    })
    .unwrap();
    let k0 = 300;
    let (x, y) = (&r.traces[0], &r.traces[1]);
    // The references brake together at the path's deceleration and end at rest together.
    let speed = |k: usize| (x.v1_ref[k].powi(2) + y.v1_ref[k].powi(2)).sqrt();
    let v0 = speed(k0);
    let t_stop = v0 / decel;
    let k_end = k0 + (t_stop * 1e3).ceil() as usize;
    assert!(v0 > 0.5, "stopped at speed: {v0} m/s");
    assert_eq!((x.v1_ref[k_end], y.v1_ref[k_end]), (0.0, 0.0));
    assert!(speed(k_end - 2) > 0.0);
    let a = (x.a1_ref[k0 + 10].powi(2) + y.a1_ref[k0 + 10].powi(2)).sqrt();
    assert!((a - decel).abs() < 1e-9, "path deceleration {a} m/s^2");
    // Short of the target, where the closed form puts it: s0 + v0^2 / (2 d) along the line.
    let x_end = x.x1_ref[k0] + x.v1_ref[k0] * t_stop / 2.0;
    assert!((x.x1_ref[k_end] - x_end).abs() < 1e-12);
    assert!(x_end < 0.6, "stopped short of the target: {x_end} m");
    // On the line all the while, reference and motors.
    let u = r.spec.machine.path.direction();
    for k in k0..x.len() {
        let d = (x.x1_ref[k] * u[1] - y.x1_ref[k] * u[0]).abs();
        assert!(d < 1e-12, "reference {d} m off the line at k = {k}");
    }
    let e = r.path_error_from(0.3);
    assert!(
        e.motor_max < 0.5e-3,
        "motors {} mm off the line",
        e.motor_max * 1e3
    );
    // And at rest at the end of the record.
    assert!(x.v1.last().unwrap().abs() < 1e-4 && y.v1.last().unwrap().abs() < 1e-4);
}
