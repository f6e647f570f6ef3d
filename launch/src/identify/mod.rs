//! `flexaxis identify`: the identification sequence on the simulated backend and the estimates
//! it gives of one flexible axis's modal model.
//!
//! The sequence ([`run_sequence`]), on the offline closed loop of [`crate::sim`] with the law
//! and sensors of the launch file and the machine of `[identify] sim_plant` (else `[plant]`):
//! a jerk-limited move to each stroke point of `[identify]`, a rest, then a Schroeder multisine
//! force added to the law's command for `periods + 1` periods while the law holds the point
//! (the first period lets the transient decay); at the end the configured work cycle (the
//! move out and back). The estimates ([`estimate`]):
//! - m1, m2: least squares of the centre-of-gravity balance over every excitation and both moves
//!   (`flexaxis_trajectory::identify`, encoder through the exact second difference, the
//!   accelerometer's lag aligned);
//! - k and c at each point: the closed-loop frequency response excitation -> accelerometer
//!   (period averaging, coherence) fitted with the closed-loop model of the law that ran, with
//!   the masses just estimated (`flexaxis_controller::modal_fit`);
//! - k0 and the slope: the weighted line k(x) = k0 + slope alpha x through the points (alpha,
//!   the geometry of the diagonal, is taken from `[plant]`);
//! - zeta0 = c / (2 sqrt(k0 meq)) with c the points' weighted mean (the plant's damping is one
//!   constant c).
//!
//! Pure: no file, no clock. [`output`] writes what a user reads.

pub mod command;
pub mod output;

use flexaxis_controller::laws::Reference;
use flexaxis_controller::margin::MarginQuery;
use flexaxis_controller::modal_fit::{
    estimate_frf, fit_line, fit_stiffness, FitOptions, Frf, LineFit, Multisine, MultisineSpec,
    StiffnessFit,
};
use flexaxis_io::plant::PlantState;
use flexaxis_trajectory::identify::{
    balance_columns_sampled, fit_masses, fit_masses_iv, BalanceColumns, MassFit, Sampling,
};
use flexaxis_trajectory::Plan;
use ipc_types::{Config, MoveMode, PlantParams};

use crate::sim::{ClosedLoop, SimSpec};

/// The columns' moving average of the mass fit, samples.
pub const MASS_SMOOTH: usize = flexaxis_trajectory::work_cycle::MASS_SMOOTH;

/// What one stretch of the sequence recorded, at the controller's samples.
#[derive(Debug, Clone, Default)]
pub struct Stretch {
    pub x1_mes: Vec<f64>,
    pub a2_mes: Vec<f64>,
    /// Force applied (the law's command plus the excitation, saturated), N.
    pub u: Vec<f64>,
    /// The excitation, N.
    pub r: Vec<f64>,
    /// True load position, m (for the figures).
    pub x2: Vec<f64>,
}

impl Stretch {
    fn push(&mut self, s: &crate::sim::Sample, r: f64) {
        self.x1_mes.push(s.x1_mes);
        self.a2_mes.push(s.a2_mes);
        self.u.push(s.u);
        self.r.push(r);
        self.x2.push(s.state.x2);
    }
}

/// The sequence's records: the averaged periods of each point's excitation and the work cycle's
/// two moves.
#[derive(Debug, Clone)]
pub struct SequenceRecord {
    pub points: Vec<f64>,
    pub excitations: Vec<Stretch>,
    pub moves: Vec<Stretch>,
    pub multisine: Multisine,
    /// Samples the drive saturated (the excitation must stay within the drive).
    pub saturated_samples: usize,
    /// Largest departure of the motor from its point during an excitation, m.
    pub excursion_max_m: f64,
}

/// Why identification failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyRunError {
    #[error("the identification sequence: {0}")]
    Sim(#[from] crate::sim::SimError),
    #[error("the identification sequence: a move cannot be planned: {0}")]
    Plan(#[from] flexaxis_trajectory::PlanError),
    #[error("the excitation: {0}")]
    Excitation(flexaxis_controller::modal_fit::FitError),
    #[error("the masses: {0}")]
    Masses(#[from] flexaxis_trajectory::identify::IdentifyError),
    #[error("the stiffness at x = {x0:.3} m: {source}")]
    Stiffness {
        x0: f64,
        source: flexaxis_controller::modal_fit::FitError,
    },
    #[error("the stiffness line: {0}")]
    Line(flexaxis_controller::modal_fit::FitError),
    #[error("the excitation saturated the drive on {0} samples: lower `identify.rms_n`")]
    Saturated(usize),
}

/// The machine the sequence runs on: `[identify] sim_plant`, else `[plant]`.
pub fn simulated_plant(cfg: &Config) -> PlantParams {
    cfg.identify.sim_plant.unwrap_or(cfg.plant).params()
}

fn accel_delay(cfg: &Config) -> usize {
    cfg.sensors.params().accel_lag_samples()
}

/// The loop of `spec` at rest at `x`.
fn at_rest(spec: &SimSpec, x: f64) -> Result<ClosedLoop, IdentifyRunError> {
    let rest = PlantState {
        x1: x,
        v1: 0.0,
        x2: x,
        v2: 0.0,
    };
    Ok(ClosedLoop::new(spec, rest)?)
}

/// Runs the sequence of `cfg` (see the module doc).
pub fn run_sequence(cfg: &Config) -> Result<SequenceRecord, IdentifyRunError> {
    let id = &cfg.identify;
    let model = cfg.plant.params();
    let mut spec = SimSpec::from_config(cfg);
    spec.plant = simulated_plant(cfg);
    let dt = spec.controller.period();
    let multisine = Multisine::new(MultisineSpec {
        period_samples: id.period_samples as usize,
        sample_rate_hz: spec.controller.rate_hz,
        f_lo_hz: id.f_lo_hz,
        f_hi_hz: id.f_hi_hz,
        rms_n: id.rms_n,
        ..MultisineSpec::default()
    })
    .map_err(IdentifyRunError::Excitation)?;
    let points = id.stroke_points(&cfg.plant);
    let start = cfg.motion.start;
    let mut closed = at_rest(&spec, start)?;
    let mut here = start;
    let hold = |x: f64| Reference {
        x1: x,
        v1: 0.0,
        a1: 0.0,
    };
    let move_to = |closed: &mut ClosedLoop, from: f64, to: f64, record: Option<&mut Stretch>| {
        let motion = ipc_types::MoveParams {
            mode: MoveMode::Motor,
            start: from,
            target: to,
            ..cfg.motion.params()
        };
        let plan = Plan::build(&motion, &model, dt)?;
        let mut record = record;
        for k in 0..plan.len() {
            let r = plan.at(k);
            let s = closed.step(&Reference {
                x1: r.x1,
                v1: r.v1,
                a1: r.a1,
            });
            if let Some(rec) = record.as_deref_mut() {
                rec.push(&s, 0.0);
            }
        }
        Ok::<_, IdentifyRunError>(())
    };
    let n = multisine.period_samples();
    let mut excitations = Vec::with_capacity(points.len());
    let mut excursion_max_m: f64 = 0.0;
    for &x0 in &points {
        if (x0 - here).abs() > 1e-9 {
            move_to(&mut closed, here, x0, None)?;
            here = x0;
        }
        for _ in 0..(id.settle_s / dt).round() as usize {
            closed.step(&hold(x0));
        }
        let mut rec = Stretch::default();
        for k in 0..(id.periods as usize + 1) * n {
            let r = multisine.value(k);
            closed.set_excitation(r);
            let s = closed.step(&hold(x0));
            if k >= n {
                rec.push(&s, r);
                excursion_max_m = excursion_max_m.max((s.state.x1 - x0).abs());
            }
        }
        closed.set_excitation(0.0);
        excitations.push(rec);
    }
    // The work cycle: to the move's start, then out and back, recorded.
    if (here - start).abs() > 1e-9 {
        move_to(&mut closed, here, start, None)?;
    }
    let settle = (id.settle_s / dt).round() as usize;
    let mut moves = Vec::new();
    for (from, to) in [(start, cfg.motion.target), (cfg.motion.target, start)] {
        let mut rec = Stretch::default();
        move_to(&mut closed, from, to, Some(&mut rec))?;
        for _ in 0..settle {
            let s = closed.step(&hold(to));
            rec.push(&s, 0.0);
        }
        moves.push(rec);
    }
    Ok(SequenceRecord {
        points,
        excitations,
        moves,
        multisine,
        saturated_samples: closed.saturated_samples,
        excursion_max_m,
    })
}

/// One stroke point's estimate.
#[derive(Debug, Clone)]
pub struct PointEstimate {
    pub x0: f64,
    pub frf: Frf,
    pub fit: StiffnessFit,
}

/// Everything estimated, with the intervals.
#[derive(Debug, Clone)]
pub struct Identification {
    /// By instrumental variables (the estimate used).
    pub masses: MassFit,
    /// By plain least squares, for comparison.
    pub masses_ls: MassFit,
    pub points: Vec<PointEstimate>,
    pub line: LineFit,
    pub k0: (f64, f64),
    pub stiffness_slope: (f64, f64),
    /// The constant damping c, N s/m, and zeta0.
    pub c: (f64, f64),
    pub zeta0: (f64, f64),
    /// The configuration with the estimates in `[plant]` and `[controller]`.
    pub identified: Config,
}

/// Each sample replaced by the mean of the same phase in the other periods: the periodic
/// response without this period's sensor noise.
fn leave_one_period_out(v: &[f64], n: usize) -> Vec<f64> {
    let periods = v.len() / n;
    let mut sum = vec![0.0; n];
    for (i, x) in v.iter().enumerate() {
        sum[i % n] += x;
    }
    v.iter()
        .enumerate()
        .map(|(i, x)| (sum[i % n] - x) / (periods - 1) as f64)
        .collect()
}

/// The masses from the excitations by instrumental variables: the instruments are the
/// regressors of the same kernel computed from the other periods' samples (the periodic
/// response, free of this period's sensor noise: `flexaxis_trajectory::identify::fit_masses_iv`),
/// and by plain least squares over the excitations and the work cycle (for comparison: biased
/// towards the controller's masses by the sensor noise the law feeds back).
pub fn estimate_masses(
    cfg: &Config,
    seq: &SequenceRecord,
) -> Result<(MassFit, MassFit), IdentifyRunError> {
    let sampling = Sampling {
        dt: cfg.controller.params().period(),
        smooth: MASS_SMOOTH,
        accel_delay: accel_delay(cfg),
        force_delay_s: 0.0,
    };
    let mut columns = BalanceColumns::default();
    let (mut z1, mut z2) = (Vec::new(), Vec::new());
    let n = seq.multisine.period_samples();
    for s in &seq.excitations {
        columns.append(balance_columns_sampled(
            &s.x1_mes, &s.a2_mes, &s.u, &sampling,
        )?);
        let z = balance_columns_sampled(
            &leave_one_period_out(&s.x1_mes, n),
            &leave_one_period_out(&s.a2_mes, n),
            &s.u,
            &sampling,
        )?;
        z1.extend(z.a1);
        z2.extend(z.a2);
    }
    let iv = fit_masses_iv(&columns, &z1, &z2, MASS_SMOOTH)?;
    for s in &seq.moves {
        columns.append(balance_columns_sampled(
            &s.x1_mes, &s.a2_mes, &s.u, &sampling,
        )?);
    }
    let ls = fit_masses(&columns, MASS_SMOOTH)?;
    Ok((iv, ls))
}

/// The estimates of the module doc from the sequence's records.
pub fn estimate(cfg: &Config, seq: &SequenceRecord) -> Result<Identification, IdentifyRunError> {
    if seq.saturated_samples > 0 {
        return Err(IdentifyRunError::Saturated(seq.saturated_samples));
    }
    let (masses, masses_ls) = estimate_masses(cfg, seq)?;
    let model = cfg.plant.params();
    let mut points = Vec::with_capacity(seq.points.len());
    for (&x0, s) in seq.points.iter().zip(&seq.excitations) {
        let frf = estimate_frf(&seq.multisine, &s.r, &s.a2_mes)
            .map_err(|source| IdentifyRunError::Stiffness { x0, source })?;
        let fit_with = |m1: f64, m2: f64| {
            let base = MarginQuery {
                plant: PlantParams {
                    m1,
                    m2,
                    k0: model.stiffness(x0),
                    stiffness_slope: 0.0,
                    ..model
                },
                controller: cfg.controller.params(),
                sensors: cfg.sensors.params(),
                law: cfg.controller.law,
            };
            fit_stiffness(&frf, &base, x0, &FitOptions::default())
                .map_err(|source| IdentifyRunError::Stiffness { x0, source })
        };
        let mut fit = fit_with(masses.m1, masses.m2)?;
        // The fit holds the masses fixed: their uncertainty reaches k and c through the
        // model (the load mode's frequency is about sqrt(k / m2)). Propagated by refitting
        // with each mass one half-width off.
        let by_m1 = fit_with(masses.m1 + masses.m1_ci95, masses.m2)?;
        let by_m2 = fit_with(masses.m1, masses.m2 + masses.m2_ci95)?;
        fit.k_ci95 =
            (fit.k_ci95.powi(2) + (by_m1.k - fit.k).powi(2) + (by_m2.k - fit.k).powi(2)).sqrt();
        fit.c_ci95 =
            (fit.c_ci95.powi(2) + (by_m1.c - fit.c).powi(2) + (by_m2.c - fit.c).powi(2)).sqrt();
        points.push(PointEstimate { x0, frf, fit });
    }
    let xs: Vec<f64> = points.iter().map(|p| p.x0).collect();
    let ks: Vec<f64> = points.iter().map(|p| p.fit.k).collect();
    let cis: Vec<f64> = points.iter().map(|p| p.fit.k_ci95).collect();
    let line = fit_line(&xs, &ks, &cis).map_err(IdentifyRunError::Line)?;
    let alpha = model.alpha;
    let stiffness_slope = (line.gradient / alpha, line.gradient_ci95 / alpha.abs());
    // The damping is one constant: the inverse-variance mean of the points' c.
    let (mut sw, mut swc) = (0.0, 0.0);
    for p in &points {
        let w = (1.96 / p.fit.c_ci95.max(1e-9)).powi(2);
        sw += w;
        swc += w * p.fit.c;
    }
    let c = (swc / sw, 1.96 / sw.sqrt());
    let meq = ipc_types::params::equivalent_mass(masses.m1, masses.m2);
    let zeta = c.0 / (2.0 * (line.k0 * meq).sqrt());
    let rel = ((c.1 / c.0).powi(2) + (0.5 * line.k0_ci95 / line.k0).powi(2)).sqrt();
    let mut identified = *cfg;
    identified.plant.m1 = masses.m1;
    identified.plant.m2 = masses.m2;
    identified.plant.k0 = line.k0;
    identified.plant.stiffness_slope = stiffness_slope.0;
    identified.plant.zeta0 = zeta;
    identified.controller.m1 = masses.m1;
    identified.controller.m2 = masses.m2;
    Ok(Identification {
        masses,
        masses_ls,
        points,
        k0: (line.k0, line.k0_ci95),
        line,
        stiffness_slope,
        c,
        zeta0: (zeta, zeta * rel),
        identified,
    })
}

/// The residual vibration of the accfb load-mode move (the configured one in `mode = load`,
/// `profile = smooth`),
/// with the controller and planner believing `model` while the machine is `truth`: the load's
/// largest departure from the target after the reference's end, m, and the trace for figures.
pub fn load_move_residual(
    model: &Config,
    truth: &PlantParams,
) -> Result<(f64, Vec<(f64, f64)>), IdentifyRunError> {
    let mut spec = SimSpec::from_config(model);
    spec.controller.law = ipc_types::LawKind::Accfb;
    spec.motion.mode = MoveMode::Load;
    // A load reference needs a jerk-continuous profile (its inversion differentiates twice).
    spec.motion.profile = ipc_types::ProfileKind::Smooth;
    let dt = spec.controller.period();
    let plan = Plan::build(&spec.motion, &model.plant.params(), dt)?;
    spec.plant = *truth;
    let start = spec.motion.start;
    let mut closed = at_rest(&spec, start)?;
    let samples = plan.len() + (1.5 / dt) as usize;
    let mut residual: f64 = 0.0;
    let mut trace = Vec::with_capacity(samples);
    for k in 0..samples {
        let r = plan.at(k);
        let s = closed.step(&Reference {
            x1: r.x1,
            v1: r.v1,
            a1: r.a1,
        });
        if k >= plan.len() {
            residual = residual.max((s.state.x2 - spec.motion.target).abs());
        }
        trace.push((s.t, s.state.x2));
    }
    Ok((residual, trace))
}
