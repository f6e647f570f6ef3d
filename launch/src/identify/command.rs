//! The `flexaxis identify` command: the sequence on the simulated backend (or the masses of a
//! recorded run with `--from`), the estimates, the folder, one line per value on stdout.

use super::output;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args, Debug)]
pub struct IdentifyArgs {
    /// Launch file of one flexible axis (its `[identify]` section sets the sequence); default:
    /// the embedded one.
    #[arg(value_name = "LAUNCH.toml", conflicts_with = "from")]
    pub launch: Option<PathBuf>,
    /// Output folder.
    #[arg(long, value_name = "DIR", default_value = "runs/identify")]
    pub out: PathBuf,
    /// Estimate what a recorded run allows instead: the modal masses from the moves of
    /// RUN_DIR (its trace.csv and config.toml), written to DIR.
    #[arg(long, value_name = "RUN_DIR")]
    pub from: Option<PathBuf>,
}

pub fn run(args: IdentifyArgs) -> anyhow::Result<ExitCode> {
    if let Some(run_dir) = &args.from {
        return from_run(run_dir, &args.out);
    }
    let cfg = crate::run::load_single_axis_launch(args.launch.as_deref())?;
    cfg.validate().context("configuration refused")?;
    let seq = super::run_sequence(&cfg)?;
    let id = super::estimate(&cfg, &seq)?;
    let comparison = output::write(&args.out, &cfg, &id)?;
    let m = &id.masses;
    println!(
        "m1 = {:.2} +- {:.2} kg, m2 = {:.2} +- {:.2} kg ({} rows)",
        m.m1, m.m1_ci95, m.m2, m.m2_ci95, m.rows
    );
    for p in &id.points {
        println!(
            "x = {:.3} m: k = {:.4e} +- {:.2e} N/m, load mode {:.3} Hz, damping ratio {:.4} ({} lines, chi2/dof {:.2})",
            p.x0, p.fit.k, p.fit.k_ci95, p.fit.natural_frequency_hz, p.fit.damping_ratio, p.fit.lines_used, p.fit.chi2_per_dof
        );
    }
    println!(
        "k0 = {:.4e} +- {:.2e} N/m, stiffness_slope = {:.4e} +- {:.2e} N/m^2, zeta0 = {:.4} +- {:.4}",
        id.k0.0, id.k0.1, id.stiffness_slope.0, id.stiffness_slope.1, id.zeta0.0, id.zeta0.1
    );
    if let Some(c) = comparison {
        println!(
            "accfb load-mode residual vibration: {:.3} mm before, {:.3} mm after, {:.3} mm nominal",
            c.before_m * 1e3,
            c.after_m * 1e3,
            c.nominal_m * 1e3
        );
    }
    println!("wrote {}", args.out.join("identified.toml").display());
    Ok(ExitCode::SUCCESS)
}

/// The masses of a recorded run: every stretch of trace.csv where a plan was played, sampled
/// regularly, through the same kernel as the drift watch (force delayed by the median
/// end-to-end latency, the accelerometer's lag aligned).
fn from_run(run_dir: &std::path::Path, out: &std::path::Path) -> anyhow::Result<ExitCode> {
    use flexaxis_trajectory::identify::{
        balance_columns_sampled, fit_masses, BalanceColumns, Sampling,
    };
    let cfg_path = run_dir.join("config.toml");
    let cfg = ipc_types::Config::load(&cfg_path)
        .with_context(|| format!("{} (a single-axis run folder)", cfg_path.display()))?;
    let trace_path = run_dir.join("trace.csv");
    let text = std::fs::read_to_string(&trace_path)
        .with_context(|| format!("reading {}", trace_path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .context("trace.csv is empty")?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("trace.csv has no column `{name}`"))
    };
    let (ix1, ia2, iu, iplan, isample, ie2e) = (
        col("x1")?,
        col("a2")?,
        col("u")?,
        col("plan_id")?,
        col("sample_t")?,
        col("e2e_ns")?,
    );
    let dt = cfg.controller.params().period();
    let mut stretches: Vec<[Vec<f64>; 3]> = Vec::new();
    let mut e2e = Vec::new();
    let mut last_t: Option<f64> = None;
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |j: usize| f.get(j).and_then(|s| s.parse::<f64>().ok());
        let (Some(x1), Some(a2), Some(u), Some(plan), Some(t)) =
            (num(ix1), num(ia2), num(iu), num(iplan), num(isample))
        else {
            anyhow::bail!(
                "trace.csv line {}: a column is missing or not a number",
                i + 2
            );
        };
        if plan == 0.0 {
            last_t = None;
            continue;
        }
        if let Some(e) = num(ie2e).filter(|&e| e > 0.0) {
            e2e.push(e);
        }
        let regular = last_t.is_some_and(|l| {
            ((t - l) - dt).abs() <= flexaxis_trajectory::work_cycle::MASS_SAMPLE_TOLERANCE * dt
        });
        if !regular {
            stretches.push([Vec::new(), Vec::new(), Vec::new()]);
        }
        let s = stretches.last_mut().expect("pushed above");
        s[0].push(x1);
        s[1].push(a2);
        s[2].push(u);
        last_t = Some(t);
    }
    e2e.sort_by(f64::total_cmp);
    let sampling = Sampling {
        dt,
        smooth: super::MASS_SMOOTH,
        accel_delay: cfg.sensors.params().accel_lag_samples(),
        force_delay_s: e2e.get(e2e.len() / 2).map_or(0.0, |e| e * 1e-9),
    };
    let mut columns = BalanceColumns::default();
    let min_rows = 4 * super::MASS_SMOOTH;
    for s in stretches.iter().filter(|s| s[0].len() >= min_rows) {
        columns.append(balance_columns_sampled(&s[0], &s[1], &s[2], &sampling)?);
    }
    let fit = fit_masses(&columns, super::MASS_SMOOTH)
        .with_context(|| format!("the masses of {}", run_dir.display()))?;
    std::fs::create_dir_all(out)?;
    let mut identified = cfg;
    identified.controller.m1 = fit.m1;
    identified.controller.m2 = fit.m2;
    identified.plant.m1 = fit.m1;
    identified.plant.m2 = fit.m2;
    std::fs::write(
        out.join("identified.toml"),
        format!(
            "# Masses identified by `flexaxis identify --from {}`; the rest is the run's.\n{}",
            run_dir.display(),
            toml::to_string(&identified)?
        ),
    )?;
    let json = serde_json::json!({
        "from": run_dir.display().to_string(),
        "m1": {"value": fit.m1, "ci95": fit.m1_ci95, "controller": cfg.controller.m1},
        "m2": {"value": fit.m2, "ci95": fit.m2_ci95, "controller": cfg.controller.m2},
        "masses_residual_rms_n": fit.residual_rms_n,
        "masses_rows": fit.rows,
        "force_delay_s": sampling.force_delay_s,
        "stretches": stretches.iter().filter(|s| s[0].len() >= min_rows).count(),
        "not_estimated": "k, the stiffness slope and zeta0 need an excitation: run `flexaxis identify LAUNCH.toml`",
    });
    std::fs::write(
        out.join("identify.json"),
        serde_json::to_string_pretty(&json)? + "\n",
    )?;
    println!(
        "m1 = {:.2} +- {:.2} kg (controller {}), m2 = {:.2} +- {:.2} kg (controller {}), from {} rows of {}",
        fit.m1, fit.m1_ci95, cfg.controller.m1, fit.m2, fit.m2_ci95, cfg.controller.m2, fit.rows, run_dir.display()
    );
    println!("wrote {}", out.join("identified.toml").display());
    Ok(ExitCode::SUCCESS)
}
