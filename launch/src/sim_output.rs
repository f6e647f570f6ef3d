//! What `flexaxis sim` leaves in its folder: `trace.csv`, `metrics.json` and the figures.

use crate::plots::{self, Panel, Series};
use crate::sim::{SimResult, Trace};
use anyhow::Context;
use serde_json::{json, Map, Value};
use std::path::Path;

/// Metrics as a JSON object with the NOTES.md keys at the top level.
pub fn metrics_object(result: &SimResult) -> Map<String, Value> {
    let mut m = Map::new();
    for (key, value) in result.metrics().entries() {
        m.insert(key, value.map_or(Value::Null, |v| json!(v)));
    }
    m
}

fn params_value(result: &SimResult) -> Value {
    let s = &result.spec;
    json!({
        "law": s.controller.law.name(),
        "mode": s.motion.mode.name(),
        "profile": s.motion.profile.name(),
        "jerk": s.motion.j_max,
        "smooth_ms": s.motion.smooth_ms,
        "sensors": s.sensors.model,
        "latency_s": s.latency_s,
        "jitter": s.jitter,
        "jitter_switching_hz": result.jitter_switching_hz,
        "seed": s.sensors.seed,
        "duration_s": s.duration_s,
        "plant": s.plant,
        "sensor_params": s.sensors,
        "controller": s.controller,
        "move": s.motion,
        "plan_duration_s": result.plan_duration_s,
        "plan_peak_force": result.plan_peak_force,
        "saturated_samples": result.saturated_samples,
    })
}

/// Writes trace, metrics and plots of `main` (and overlays `compare`, the other law, if given).
pub fn write_run(dir: &Path, main: &SimResult, compare: Option<&SimResult>) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let trace_path = dir.join("trace.csv");
    std::fs::write(&trace_path, main.trace.to_csv())
        .with_context(|| format!("writing {}", trace_path.display()))?;
    let mut metrics = metrics_object(main);
    metrics.insert("params".into(), params_value(main));
    if let Some(other) = compare {
        let name = format!("trace_{}.csv", other.spec.controller.law.name());
        std::fs::write(dir.join(&name), other.trace.to_csv())
            .with_context(|| format!("writing {name}"))?;
        let mut o = metrics_object(other);
        o.insert("params".into(), params_value(other));
        metrics.insert("compare".into(), Value::Object(o));
    }
    let metrics_path = dir.join("metrics.json");
    std::fs::write(
        &metrics_path,
        serde_json::to_string_pretty(&Value::Object(metrics))? + "\n",
    )
    .with_context(|| format!("writing {}", metrics_path.display()))?;

    let mut runs = vec![main];
    runs.extend(compare);
    write_figures(dir, &runs)
}

fn points(t: &[f64], y: &[f64], scale: f64, offset: f64) -> Vec<(f64, f64)> {
    t.iter()
        .zip(y)
        .map(|(&t, &y)| (t, (y - offset) * scale))
        .collect()
}

fn points_in(t: &[f64], y: &[f64], scale: f64, offset: f64, t0: f64) -> Vec<(f64, f64)> {
    t.iter()
        .zip(y)
        .filter(|(&t, _)| t >= t0)
        .map(|(&t, &y)| (t, (y - offset) * scale))
        .collect()
}

fn describe(r: &SimResult) -> String {
    let s = &r.spec;
    format!(
        "{} reference, {} profile, J = {} m/s^3, {} sensors, latency {} us{}",
        s.motion.mode.name(),
        s.motion.profile.name(),
        s.motion.j_max,
        match s.sensors.model {
            ipc_types::SensorModel::Ideal => "ideal",
            ipc_types::SensorModel::Realistic => "realistic",
        },
        s.latency_s * 1e6,
        if s.jitter.amplitude_s > 0.0 {
            format!(
                " + {} jitter of {} us",
                match s.jitter.pattern {
                    crate::sim::JitterPattern::Random => "random",
                    crate::sim::JitterPattern::Switching => "switching",
                },
                s.jitter.amplitude_s * 1e6
            )
        } else {
            String::new()
        }
    )
}

/// One run of one axis as its figures need it.
pub struct FigureRun<'a> {
    pub trace: &'a Trace,
    /// Legend of its measured series (the law's name).
    pub label: String,
    pub color: plotters::style::RGBColor,
    /// The move's target, m.
    pub target: f64,
    pub force_limit: f64,
    /// When the reference ended, s.
    pub t_ref_end: f64,
    /// What the titles say of the run.
    pub what: String,
}

impl<'a> FigureRun<'a> {
    fn of(r: &'a SimResult) -> Self {
        let law = r.spec.controller.law;
        Self {
            trace: &r.trace,
            label: law.name().to_string(),
            color: plots::law_color(law),
            target: r.spec.motion.target,
            force_limit: r.spec.plant.force_limit,
            t_ref_end: r.metrics().t_ref_end.unwrap_or(r.plan_duration_s),
            what: describe(r),
        }
    }
}

/// positions.png, zoom.png and force.png for one or more runs of the same move.
pub fn write_figures(dir: &Path, runs: &[&SimResult]) -> anyhow::Result<()> {
    let runs: Vec<FigureRun> = runs.iter().map(|r| FigureRun::of(r)).collect();
    write_axis_figures(dir, "", &runs)
}

/// `{prefix}positions.png`, `{prefix}zoom.png` and `{prefix}force.png` of one axis, for one or
/// more runs of its move.
pub fn write_axis_figures(dir: &Path, prefix: &str, runs: &[FigureRun]) -> anyhow::Result<()> {
    let first = &runs[0];
    let tr = first.trace;
    let target = first.target;
    let what = &first.what;

    let mut motor = vec![Series::new(
        "reference x1_ref",
        points(&tr.t, &tr.x1_ref, 1.0, 0.0),
        plots::REFERENCE,
        3,
    )];
    let mut load = vec![Series::new(
        "reference x2_ref",
        points(&tr.t, &tr.x2_ref, 1.0, 0.0),
        plots::REFERENCE,
        3,
    )];
    for r in runs {
        let c = r.color;
        motor.push(Series::new(
            format!("{} x1", r.label),
            points(&r.trace.t, &r.trace.x1, 1.0, 0.0),
            c,
            1,
        ));
        load.push(Series::new(
            format!("{} x2", r.label),
            points(&r.trace.t, &r.trace.x2, 1.0, 0.0),
            c,
            1,
        ));
    }
    plots::write_png(
        &dir.join(format!("{prefix}positions.png")),
        1100,
        420,
        &[
            Panel {
                title: format!("Motor position ({what})"),
                x_label: "t [s]".into(),
                y_label: "x1 [m]".into(),
                series: motor,
                log_x: false,
                y_range: None,
            },
            Panel {
                title: "Load position".into(),
                x_label: "t [s]".into(),
                y_label: "x2 [m]".into(),
                series: load,
                log_x: false,
                y_range: None,
            },
        ],
    )?;

    // Zoom on the residual vibration: from shortly before the reference ends to the record's end.
    let t_ref_end = first.t_ref_end;
    let t0 = (t_ref_end - 0.1).max(0.0);
    // Scale the zoom to the residual after the reference has ended, not to the approach.
    let residual_mm = runs
        .iter()
        .flat_map(|r| {
            r.trace
                .t
                .iter()
                .zip(r.trace.x2.iter().zip(&r.trace.x1))
                .filter(|(&t, _)| t >= t_ref_end)
                .map(|(_, (&x2, &x1))| ((x2 - target).abs().max((x1 - target).abs())) * 1e3)
        })
        .fold(0.0f64, f64::max);
    let half = (residual_mm * 1.5).max(0.05);
    let zoom_range = Some((-half, half));
    let mut zoom_load = vec![Series::new(
        "x2_ref - D",
        points_in(&tr.t, &tr.x2_ref, 1e3, target, t0),
        plots::REFERENCE,
        3,
    )];
    let mut zoom_motor = vec![Series::new(
        "x1_ref - D",
        points_in(&tr.t, &tr.x1_ref, 1e3, target, t0),
        plots::REFERENCE,
        3,
    )];
    for r in runs {
        let c = r.color;
        zoom_load.push(Series::new(
            format!("{} x2 - D", r.label),
            points_in(&r.trace.t, &r.trace.x2, 1e3, target, t0),
            c,
            1,
        ));
        zoom_motor.push(Series::new(
            format!("{} x1 - D", r.label),
            points_in(&r.trace.t, &r.trace.x1, 1e3, target, t0),
            c,
            1,
        ));
    }
    plots::write_png(
        &dir.join(format!("{prefix}zoom.png")),
        1100,
        380,
        &[
            Panel {
                title: format!("Residual vibration of the load near the target D = {target} m"),
                x_label: "t [s]".into(),
                y_label: "x2 - D [mm]".into(),
                series: zoom_load,
                log_x: false,
                y_range: zoom_range,
            },
            Panel {
                title: "Motor near the target".into(),
                x_label: "t [s]".into(),
                y_label: "x1 - D [mm]".into(),
                series: zoom_motor,
                log_x: false,
                y_range: zoom_range,
            },
        ],
    )?;

    let mut force = Vec::new();
    for r in runs {
        force.push(Series::new(
            format!("{} u", r.label),
            points(&r.trace.t, &r.trace.u, 1e-3, 0.0),
            r.color,
            1,
        ));
    }
    let limit = first.force_limit * 1e-3;
    let t_end = *tr.t.last().unwrap_or(&1.0);
    force.push(Series::new(
        "drive limit",
        vec![(0.0, limit), (t_end, limit)],
        plots::GREY,
        1,
    ));
    force.push(Series::new(
        "",
        vec![(0.0, -limit), (t_end, -limit)],
        plots::GREY,
        1,
    ));
    plots::write_png(
        &dir.join(format!("{prefix}force.png")),
        1100,
        380,
        &[Panel {
            title: format!("Motor force ({what})"),
            x_label: "t [s]".into(),
            y_label: "u [kN]".into(),
            series: force,
            log_x: false,
            y_range: None,
        }],
    )?;
    Ok(())
}
