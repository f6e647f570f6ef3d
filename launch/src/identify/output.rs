//! What `flexaxis identify` leaves in its folder: `identified.toml` (the launch file with the
//! estimates in `[plant]` and `[controller]`, ready to run), `identify.json` (every value with
//! its 95 % interval and its fit's residual; the truth and errors when the machine was
//! simulated from `[identify] sim_plant`), the figures `identify_frf.png` (measured and fitted
//! frequency responses), `identify_stiffness.png` (k at the points and the line) and, with a
//! simulated truth, `identify_residual.png` (the accfb load-mode move before and after), and
//! `identify_report.md`.

use super::{load_move_residual, simulated_plant, Identification};
use crate::plots::{write_png, Panel, Series, ACCFB, GREY, INDUSTRIAL, LIMIT, REFERENCE};
use anyhow::Context;
use ipc_types::Config;
use serde_json::json;
use std::fmt::Write as _;
use std::path::Path;

/// The accfb load-mode move's residual vibration, m, with the model of the launch file
/// (`before`), with the identified one (`after`), and with a model equal to the machine
/// (`nominal`): what the identification is for.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct ResidualComparison {
    pub nominal_m: f64,
    pub before_m: f64,
    pub after_m: f64,
}

/// Writes the folder's files; returns the residual comparison when the machine was a
/// simulated truth.
pub fn write(
    dir: &Path,
    cfg: &Config,
    id: &Identification,
) -> anyhow::Result<Option<ResidualComparison>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let toml = toml::to_string(&id.identified).context("serialising identified.toml")?;
    std::fs::write(
        dir.join("identified.toml"),
        format!("# Identified by `flexaxis identify`: [plant] and [controller] masses estimated; see identify.json.\n{toml}"),
    )?;
    let truth = cfg.identify.sim_plant.map(|_| simulated_plant(cfg));
    let mut traces = None;
    let comparison = match &truth {
        Some(t) => {
            let mut nominal_cfg = *cfg;
            nominal_cfg.plant = cfg.identify.sim_plant.expect("a simulated truth");
            nominal_cfg.controller.m1 = t.m1;
            nominal_cfg.controller.m2 = t.m2;
            let (nominal_m, tn) = load_move_residual(&nominal_cfg, t)?;
            let (before_m, tb) = load_move_residual(cfg, t)?;
            let (after_m, ta) = load_move_residual(&id.identified, t)?;
            traces = Some((tn, tb, ta));
            Some(ResidualComparison {
                nominal_m,
                before_m,
                after_m,
            })
        }
        None => None,
    };
    let value = |v: (f64, f64), truth: Option<f64>| {
        let mut o = json!({"value": v.0, "ci95": v.1});
        if let Some(t) = truth {
            o["truth"] = json!(t);
            o["error"] = json!(v.0 / t - 1.0);
            o["inside_ci95"] = json!((v.0 - t).abs() <= v.1);
        }
        o
    };
    let zeta_truth = cfg.identify.sim_plant.map(|p| p.zeta0);
    let m = &id.masses;
    let report = json!({
        "m1": value((m.m1, m.m1_ci95), truth.map(|t| t.m1)),
        "m2": value((m.m2, m.m2_ci95), truth.map(|t| t.m2)),
        "masses_method": "instrumental variables on the excitations (instruments: the regressors from the other periods' samples)",
        "masses_least_squares": {"m1": id.masses_ls.m1, "m1_ci95": id.masses_ls.m1_ci95, "m2": id.masses_ls.m2, "m2_ci95": id.masses_ls.m2_ci95, "rows": id.masses_ls.rows, "note": "plain least squares over the excitations and the work cycle: biased towards the controller's masses by the sensor noise the law feeds back"},
        "masses_residual_rms_n": m.residual_rms_n,
        "masses_rows": m.rows,
        "k0": value(id.k0, truth.map(|t| t.k0)),
        "stiffness_slope": value(id.stiffness_slope, truth.map(|t| t.stiffness_slope)),
        "line_chi2_per_dof": id.line.chi2_per_dof,
        "c": value(id.c, truth.map(|t| t.c)),
        "zeta0": value(id.zeta0, zeta_truth),
        "points": id.points.iter().map(|p| json!({
            "x0": p.x0,
            "k": value((p.fit.k, p.fit.k_ci95), truth.map(|t| t.stiffness(p.x0))),
            "c": value((p.fit.c, p.fit.c_ci95), truth.map(|t| t.c)),
            "load_mode_hz": p.fit.natural_frequency_hz,
            "damping_ratio": p.fit.damping_ratio,
            "lines_used": p.fit.lines_used,
            "chi2_per_dof": p.fit.chi2_per_dof,
            "residual_rel_rms": p.fit.residual_rel_rms,
        })).collect::<Vec<_>>(),
        "law": cfg.controller.law.name(),
        "sensors": format!("{:?}", cfg.sensors.model).to_lowercase(),
        "identify": cfg.identify,
        "residual_vibration": comparison,
    });
    std::fs::write(
        dir.join("identify.json"),
        serde_json::to_string_pretty(&report)? + "\n",
    )?;
    write_figures(dir, id, traces, cfg.motion.target)?;
    write_report(dir, cfg, id, &report, comparison)?;
    Ok(comparison)
}

type Traces = (Vec<(f64, f64)>, Vec<(f64, f64)>, Vec<(f64, f64)>);

fn write_figures(
    dir: &Path,
    id: &Identification,
    traces: Option<Traces>,
    target: f64,
) -> anyhow::Result<()> {
    let db = |h: realfft::num_complex::Complex64| 20.0 * h.norm().log10();
    let mut panels = Vec::new();
    for p in &id.points {
        let f = &p.frf.freq_hz;
        panels.push(Panel {
            title: format!(
                "x = {:.3} m: excitation -> accelerometer; fit k = {:.4e} N/m, load mode {:.2} Hz",
                p.x0, p.fit.k, p.fit.natural_frequency_hz
            ),
            x_label: "frequency [Hz]".into(),
            y_label: "|a2 / r| [dB (m/s^2)/N]".into(),
            series: vec![
                Series::new(
                    "measured",
                    f.iter().zip(&p.frf.h).map(|(&f, &h)| (f, db(h))).collect(),
                    ACCFB,
                    2,
                ),
                Series::new(
                    "closed-loop model, fitted",
                    f.iter()
                        .zip(&p.fit.model_h)
                        .map(|(&f, &h)| (f, db(h)))
                        .collect(),
                    INDUSTRIAL,
                    2,
                ),
            ],
            log_x: true,
            y_range: None,
        });
    }
    write_png(&dir.join("identify_frf.png"), 1000, 260, &panels)?;
    let xs: Vec<f64> = id.points.iter().map(|p| p.x0).collect();
    let (x_lo, x_hi) = (xs[0], xs[xs.len() - 1]);
    let line = |x: f64| id.line.k0 + id.line.gradient * x;
    let mut series = vec![
        Series::new(
            "k at each point (fit)",
            id.points.iter().map(|p| (p.x0, p.fit.k)).collect(),
            ACCFB,
            3,
        ),
        Series::new(
            "k0 + slope alpha x (line fit)",
            vec![(x_lo, line(x_lo)), (x_hi, line(x_hi))],
            REFERENCE,
            2,
        ),
    ];
    for p in &id.points {
        series.push(Series::new(
            "",
            vec![
                (p.x0, p.fit.k - p.fit.k_ci95),
                (p.x0, p.fit.k + p.fit.k_ci95),
            ],
            GREY,
            1,
        ));
    }
    write_png(
        &dir.join("identify_stiffness.png"),
        900,
        380,
        &[Panel {
            title: "Stiffness along the stroke (95 % intervals)".into(),
            x_label: "load position [m]".into(),
            y_label: "k [N/m]".into(),
            series,
            log_x: false,
            y_range: None,
        }],
    )?;
    if let Some((tn, tb, ta)) = traces {
        let near = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
            v.iter().map(|&(t, x)| (t, (x - target) * 1e3)).collect()
        };
        write_png(
            &dir.join("identify_residual.png"),
            1000,
            380,
            &[Panel {
                title: "accfb load-mode move on the machine: load - target".into(),
                x_label: "t [s]".into(),
                y_label: "x2 - target [mm]".into(),
                series: vec![
                    Series::new("model = machine (nominal)", near(&tn), GREY, 2),
                    Series::new("launch file's model (before)", near(&tb), INDUSTRIAL, 2),
                    Series::new("identified model (after)", near(&ta), LIMIT, 2),
                ],
                log_x: false,
                y_range: Some((-2.0, 2.0)),
            }],
        )?;
    }
    Ok(())
}

fn write_report(
    dir: &Path,
    cfg: &Config,
    id: &Identification,
    report: &serde_json::Value,
    comparison: Option<ResidualComparison>,
) -> anyhow::Result<()> {
    let mut s = String::new();
    writeln!(s, "# Identification\n")?;
    writeln!(
        s,
        "Law `{}`, {:?} sensors, {} stroke points, multisine {}-{} Hz at {} N rms, {} periods of {} samples averaged per point; the work cycle out and back.\n",
        cfg.controller.law.name(),
        cfg.sensors.model,
        id.points.len(),
        cfg.identify.f_lo_hz,
        cfg.identify.f_hi_hz,
        cfg.identify.rms_n,
        cfg.identify.periods,
        cfg.identify.period_samples
    )?;
    writeln!(s, "| value | estimate | 95 % | truth | error |")?;
    writeln!(s, "|---|---|---|---|---|")?;
    for key in ["m1", "m2", "k0", "stiffness_slope", "c", "zeta0"] {
        let v = &report[key];
        let num = |k: &str| v[k].as_f64().map_or("-".into(), |x| format!("{x:.5e}"));
        let err = v["error"].as_f64().map_or("-".into(), |e| {
            format!(
                "{:+.2} %{}",
                e * 1e2,
                if v["inside_ci95"] == true {
                    ""
                } else {
                    " (outside the interval)"
                }
            )
        });
        writeln!(
            s,
            "| {key} | {} | +- {} | {} | {err} |",
            num("value"),
            num("ci95"),
            num("truth")
        )?;
    }
    writeln!(
        s,
        "\n| x [m] | k [N/m] | load mode [Hz] | damping ratio | lines | chi2/dof |"
    )?;
    writeln!(s, "|---|---|---|---|---|---|")?;
    for p in &id.points {
        writeln!(
            s,
            "| {:.3} | {:.4e} +- {:.2e} | {:.3} | {:.4} | {} | {:.2} |",
            p.x0,
            p.fit.k,
            p.fit.k_ci95,
            p.fit.natural_frequency_hz,
            p.fit.damping_ratio,
            p.fit.lines_used,
            p.fit.chi2_per_dof
        )?;
    }
    if let Some(c) = comparison {
        writeln!(
            s,
            "\nResidual vibration of the accfb load-mode move on this machine: {:.3} mm with the launch file's model (before), {:.3} mm with the identified one (after), {:.3} mm with a model equal to the machine.",
            c.before_m * 1e3,
            c.after_m * 1e3,
            c.nominal_m * 1e3
        )?;
    }
    writeln!(s, "\nFiles: `identified.toml` (run it: `flexaxis run {}/identified.toml`), `identify.json`, `identify_frf.png`, `identify_stiffness.png`{}.", dir.display(), if comparison.is_some() { ", `identify_residual.png`" } else { "" })?;
    std::fs::write(dir.join("identify_report.md"), s)?;
    Ok(())
}
