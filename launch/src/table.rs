//! The paper's experiment matrix (`flexaxis sim --table`): both laws, both reference modes, both
//! jerks, plus the robustness set, each compared with what the paper reports (NOTES.md).
//!
//! Numbers are never tuned to match: where the simulation differs from the paper, the row says so.

use crate::machine_sim::{simulate_machine, MachineSpec, PathError};
use crate::sim::{simulate, SimError, SimSpec};
use crate::{machine_output, sim_output};
use flexaxis_trajectory::metrics::MoveMetrics;
use ipc_types::{LawKind, MoveMode, ProfileKind, SensorModel};
use serde_json::{json, Map, Value};

/// What the table runs: a single axis, or a machine whose flexible axes take the case's law,
/// mode and plant changes (its path the profile and jerk, every axis the sensor model). The
/// figures compared with the paper are the first flexible axis's (the paper's X).
#[derive(Debug, Clone)]
pub enum TableSpec {
    Single(SimSpec),
    Machine(MachineSpec),
}

impl TableSpec {
    fn flexible_controllers(&mut self) -> Vec<&mut ipc_types::ControllerParams> {
        match self {
            TableSpec::Single(s) => vec![&mut s.controller],
            TableSpec::Machine(m) => m
                .machine
                .axes
                .iter_mut()
                .filter(|a| a.plant.is_flexible())
                .map(|a| &mut a.controller)
                .collect(),
        }
    }

    fn with_case(&self, law: LawKind, mode: MoveMode, jerk: f64, profile: ProfileKind) -> Self {
        let mut t = self.clone();
        for c in t.flexible_controllers() {
            c.law = law;
        }
        match &mut t {
            TableSpec::Single(s) => {
                s.motion.mode = mode;
                s.motion.j_max = jerk;
                s.motion.profile = profile;
                s.sensors.model = SensorModel::Ideal;
            }
            TableSpec::Machine(m) => {
                for a in &mut m.machine.axes {
                    if a.plant.is_flexible() {
                        a.mode = mode;
                    }
                    a.sensors.model = SensorModel::Ideal;
                }
                m.machine.path.j_max = jerk;
                m.machine.path.profile = profile;
            }
        }
        t
    }

    fn set_profile(&mut self, profile: ProfileKind) {
        match self {
            TableSpec::Single(s) => s.motion.profile = profile,
            TableSpec::Machine(m) => m.machine.path.profile = profile,
        }
    }

    fn realistic_sensors(&mut self) {
        match self {
            TableSpec::Single(s) => s.sensors.model = SensorModel::Realistic,
            TableSpec::Machine(m) => {
                for a in &mut m.machine.axes {
                    a.sensors.model = SensorModel::Realistic;
                }
            }
        }
    }

    fn scale_plants(&mut self, fm1: f64, fm2: f64, fk: f64) {
        match self {
            TableSpec::Single(s) => s.plant = s.plant.scaled(fm1, fm2, fk),
            TableSpec::Machine(m) => {
                for a in &mut m.machine.axes {
                    if let ipc_types::machine::AxisPlant::Flexible { plant, .. } = &mut a.plant {
                        *plant = plant.scaled(fm1, fm2, fk);
                    }
                }
            }
        }
    }

    /// The first flexible axis's index (0 for a single axis).
    fn main_axis(&self) -> usize {
        match self {
            TableSpec::Single(_) => 0,
            TableSpec::Machine(m) => m
                .machine
                .axes
                .iter()
                .position(|a| a.plant.is_flexible())
                .unwrap_or(0),
        }
    }

    fn main_controller(&self) -> ipc_types::ControllerParams {
        match self {
            TableSpec::Single(s) => s.controller,
            TableSpec::Machine(m) => m.machine.axes[self.main_axis()].controller,
        }
    }

    pub fn law(&self) -> LawKind {
        self.main_controller().law
    }

    pub fn mode(&self) -> MoveMode {
        match self {
            TableSpec::Single(s) => s.motion.mode,
            TableSpec::Machine(m) => m.machine.axes[self.main_axis()].mode,
        }
    }

    pub fn profile(&self) -> ProfileKind {
        match self {
            TableSpec::Single(s) => s.motion.profile,
            TableSpec::Machine(m) => m.machine.path.profile,
        }
    }

    pub fn jerk(&self) -> f64 {
        match self {
            TableSpec::Single(s) => s.motion.j_max,
            TableSpec::Machine(m) => m.machine.path.j_max,
        }
    }

    fn run(&self) -> Result<RowResult, SimError> {
        Ok(match self {
            TableSpec::Single(s) => {
                let r = simulate(s)?;
                RowResult {
                    metrics: r.metrics(),
                    metrics_json: sim_output::metrics_object(&r),
                    saturated_samples: r.saturated_samples,
                    path_error: None,
                }
            }
            TableSpec::Machine(m) => {
                let r = simulate_machine(m)?;
                let i = self.main_axis();
                RowResult {
                    metrics: r.metrics(i),
                    metrics_json: machine_output::metrics_object(&r),
                    saturated_samples: r.saturated_samples[i],
                    path_error: Some(r.path_error()),
                }
            }
        })
    }
}

/// What a run gives a row.
pub struct RowResult {
    /// The paper's X axis.
    pub metrics: MoveMetrics,
    /// As `metrics.json` writes it.
    pub metrics_json: Map<String, Value>,
    pub saturated_samples: usize,
    /// A machine's distance from its straight path.
    pub path_error: Option<PathError>,
}

/// What the paper reports for a case, and which metric it is compared with.
#[derive(Debug, Clone, Copy)]
pub enum PaperFigure {
    /// "Rise time", read as m_settle_0.2, s.
    RiseTime(f64),
    /// "Near-steady state" of the load, read as l_settle_0.5, s.
    LoadSettle(f64),
    /// Load oscillation amplitude stays under this, m (compared with res_amp).
    LoadAmplitudeBelow(f64),
    /// Load oscillation "up to" this, m (compared with res_amp).
    LoadAmplitudeUpTo(f64),
}

impl PaperFigure {
    fn describe(&self) -> String {
        match *self {
            PaperFigure::RiseTime(t) => format!("rise time {t} s"),
            PaperFigure::LoadSettle(t) => format!("near-steady load at {t} s"),
            PaperFigure::LoadAmplitudeBelow(a) => format!("load oscillation < {} mm", a * 1e3),
            PaperFigure::LoadAmplitudeUpTo(a) => format!("load oscillation up to {} mm", a * 1e3),
        }
    }

    /// Verdict of the simulation against the figure, with the simulated number.
    fn verdict(&self, m: &MoveMetrics) -> String {
        let rel = |sim: Option<f64>, paper: f64, what: &str| match sim {
            None => format!("differs: {what} never reached"),
            Some(s) => {
                let d = (s - paper) / paper * 100.0;
                if d.abs() <= 10.0 {
                    format!("agrees: {what} {s:.3} s ({d:+.0} %)")
                } else {
                    format!("differs: {what} {s:.3} s ({d:+.0} %)")
                }
            }
        };
        match *self {
            PaperFigure::RiseTime(t) => rel(m.m_settle_0_2, t, "m_settle_0.2"),
            PaperFigure::LoadSettle(t) => rel(m.l_settle_0_5, t, "l_settle_0.5"),
            PaperFigure::LoadAmplitudeBelow(a) => match m.res_amp {
                Some(r) if r < a => format!("agrees: res_amp {:.3} mm", r * 1e3),
                Some(r) => format!("differs: res_amp {:.3} mm", r * 1e3),
                None => "differs: no residual window".into(),
            },
            PaperFigure::LoadAmplitudeUpTo(a) => match m.res_amp {
                Some(r) if r <= a * 1.5 && r >= a / 3.0 => {
                    format!("agrees: res_amp {:.3} mm", r * 1e3)
                }
                Some(r) => format!("differs: res_amp {:.3} mm", r * 1e3),
                None => "differs: no residual window".into(),
            },
        }
    }
}

/// One row of the table.
pub struct Case {
    pub group: &'static str,
    pub variant: String,
    pub spec: TableSpec,
    pub paper: Vec<PaperFigure>,
}

fn paper_figures(law: LawKind, mode: MoveMode, jerk: f64) -> Vec<PaperFigure> {
    let high = jerk >= 500.0;
    match (mode, law) {
        (MoveMode::Motor, LawKind::Accfb) => {
            vec![PaperFigure::RiseTime(if high { 1.05 } else { 1.15 })]
        }
        (MoveMode::Motor, LawKind::Industrial) => {
            vec![PaperFigure::RiseTime(if high { 1.25 } else { 1.39 })]
        }
        (MoveMode::Load, LawKind::Accfb) => vec![
            PaperFigure::LoadSettle(1.0),
            // The paper: < 0.2 mm "with an appropriate jerk" (50 m/s^3), within +-0.5 mm otherwise.
            PaperFigure::LoadAmplitudeBelow(if high { 0.5e-3 } else { 0.2e-3 }),
        ],
        (MoveMode::Load, LawKind::Industrial) => vec![
            PaperFigure::LoadSettle(1.15),
            PaperFigure::LoadAmplitudeUpTo(3e-3),
        ],
    }
}

/// The matrix and the robustness set built on `base` (the configured plant, gains and move).
///
/// Load-reference rows use the jerk-continuous profile: the plain 7-segment load profile is
/// refused by the planner's force check (NOTES.md), which the table reports in its own rows.
pub fn cases(base: &TableSpec) -> Vec<Case> {
    let mut out = Vec::new();
    let spec_for = |law: LawKind, mode: MoveMode, jerk: f64| {
        let profile = match mode {
            MoveMode::Motor => ProfileKind::Scurve,
            MoveMode::Load => ProfileKind::Smooth,
        };
        base.with_case(law, mode, jerk, profile)
    };
    for mode in [MoveMode::Motor, MoveMode::Load] {
        for jerk in [500.0, 50.0] {
            for law in [LawKind::Industrial, LawKind::Accfb] {
                out.push(Case {
                    group: "matrix",
                    variant: "nominal".into(),
                    spec: spec_for(law, mode, jerk),
                    paper: paper_figures(law, mode, jerk),
                });
            }
        }
    }
    for law in [LawKind::Industrial, LawKind::Accfb] {
        for jerk in [500.0, 50.0] {
            let mut s = spec_for(law, MoveMode::Load, jerk);
            s.set_profile(ProfileKind::Scurve);
            out.push(Case {
                group: "scurve-load",
                variant: "plain 7-segment load profile".into(),
                spec: s,
                paper: vec![],
            });
        }
    }
    let variants: [(&str, f64, f64, f64, bool); 7] = [
        ("plant masses -25 %", 0.75, 0.75, 1.0, false),
        ("plant masses +25 %", 1.25, 1.25, 1.0, false),
        ("load mass -25 %", 1.0, 0.75, 1.0, false),
        ("load mass +25 %", 1.0, 1.25, 1.0, false),
        ("stiffness -15 %", 1.0, 1.0, 0.85, false),
        ("stiffness +15 %", 1.0, 1.0, 1.15, false),
        ("realistic sensors", 1.0, 1.0, 1.0, true),
    ];
    for mode in [MoveMode::Motor, MoveMode::Load] {
        for law in [LawKind::Industrial, LawKind::Accfb] {
            for (name, fm1, fm2, fk, realistic) in variants {
                let mut s = spec_for(law, mode, 50.0);
                s.scale_plants(fm1, fm2, fk);
                if realistic {
                    s.realistic_sensors();
                }
                out.push(Case {
                    group: "robustness",
                    variant: name.into(),
                    spec: s,
                    paper: vec![],
                });
            }
        }
    }
    out
}

/// A row's outcome: a run, or the planner's refusal.
pub struct Row {
    pub case: Case,
    pub outcome: Result<RowResult, SimError>,
}

pub fn run(base: &TableSpec) -> Vec<Row> {
    cases(base)
        .into_iter()
        .map(|case| {
            let outcome = case.spec.run();
            Row { case, outcome }
        })
        .collect()
}

fn opt(v: Option<f64>, scale: f64, digits: usize) -> String {
    match v {
        Some(x) => format!("{:.*}", digits, x * scale),
        None => "never".into(),
    }
}

/// The markdown table.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::new();
    s.push_str("| group | variant | law | mode | profile | J [m/s^3] | m_settle_0.2 [s] | l_settle_0.5 [s] | l_settle_0.2 [s] | res_amp [mm] | res_pp [mm] | e1_max [mm] | u_max [kN] | path error motors / loads [mm] | paper | vs paper |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for row in rows {
        let sp = &row.case.spec;
        let head = format!(
            "| {} | {} | {} | {} | {} | {} ",
            row.case.group,
            row.case.variant,
            sp.law().name(),
            sp.mode().name(),
            sp.profile().name(),
            sp.jerk()
        );
        let paper = row
            .case
            .paper
            .iter()
            .map(|p| p.describe())
            .collect::<Vec<_>>()
            .join("; ");
        match &row.outcome {
            Ok(r) => {
                let m = &r.metrics;
                let verdict = row
                    .case
                    .paper
                    .iter()
                    .map(|p| p.verdict(m))
                    .collect::<Vec<_>>()
                    .join("; ");
                s.push_str(&format!(
                    "{head}| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                    opt(m.m_settle_0_2, 1.0, 3),
                    opt(m.l_settle_0_5, 1.0, 3),
                    opt(m.l_settle_0_2, 1.0, 3),
                    opt(m.res_amp, 1e3, 3),
                    opt(m.res_pp, 1e3, 3),
                    opt(m.e1_max, 1e3, 3),
                    opt(m.u_max, 1e-3, 2),
                    r.path_error.map_or("-".into(), |e| {
                        format!("{:.3} / {:.3}", e.motor_max * 1e3, e.load_max * 1e3)
                    }),
                    if paper.is_empty() { "-".into() } else { paper },
                    if verdict.is_empty() {
                        "-".into()
                    } else {
                        verdict
                    },
                ));
            }
            Err(e) => {
                s.push_str(&format!(
                    "{head}| refused | | | | | | | | {} | {} |\n",
                    if paper.is_empty() { "-".into() } else { paper },
                    e.to_string().replace('|', "/")
                ));
            }
        }
    }
    s
}

pub fn json(rows: &[Row]) -> Value {
    Value::Array(
        rows.iter()
            .map(|row| {
                let sp = &row.case.spec;
                let mut v = json!({
                    "group": row.case.group,
                    "variant": row.case.variant,
                    "law": sp.law().name(),
                    "mode": sp.mode().name(),
                    "profile": sp.profile().name(),
                    "jerk": sp.jerk(),
                    "paper": row.case.paper.iter().map(|p| p.describe()).collect::<Vec<_>>(),
                });
                match &row.outcome {
                    Ok(r) => {
                        v["metrics"] = Value::Object(r.metrics_json.clone());
                        v["vs_paper"] = json!(row
                            .case
                            .paper
                            .iter()
                            .map(|p| p.verdict(&r.metrics))
                            .collect::<Vec<_>>());
                        v["saturated_samples"] = json!(r.saturated_samples);
                        if let Some(e) = r.path_error {
                            v["path_error"] = json!(e);
                        }
                    }
                    Err(e) => v["refused"] = json!(e.to_string()),
                }
                v
            })
            .collect(),
    )
}
