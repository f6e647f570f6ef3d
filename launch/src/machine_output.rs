//! What `flexaxis sim` leaves for a machine of several axes: `trace.csv` (the first axis's
//! columns as a single-axis trace, then `<name>.<column>` for the others), `metrics.json` (the
//! first axis's keys at the top level, every axis under `"axes"`, the path error under
//! `"path_error"`), `<name>_positions.png`, `<name>_zoom.png`, `<name>_force.png` per axis and
//! `path.png` (the path in the plane of the first two moving axes, and its distance from the
//! straight line).

use crate::machine_sim::{distance_from_line, MachineResult};
use crate::plots::{self, Panel, Series};
use crate::sim::TRACE_HEADER;
use crate::sim_output::{write_axis_figures, FigureRun};
use anyhow::Context;
use serde_json::{json, Map, Value};
use std::fmt::Write as _;
use std::path::Path;

/// `trace.csv` of a machine run.
pub fn trace_csv(r: &MachineResult) -> String {
    let names: Vec<&str> = r.names().collect();
    let mut s = String::with_capacity(r.traces[0].len() * 200 * names.len());
    s.push_str(TRACE_HEADER);
    let columns: Vec<&str> = TRACE_HEADER.split(',').skip(1).collect();
    for name in &names[1..] {
        for c in &columns {
            write!(s, ",{name}.{c}").expect("write to String");
        }
    }
    s.push('\n');
    for k in 0..r.traces[0].len() {
        for (i, tr) in r.traces.iter().enumerate() {
            let row = tr.row(k);
            // The time column once, from the first axis.
            let from = if i == 0 { 0 } else { 1 };
            for (j, v) in row[from..].iter().enumerate() {
                if i > 0 || j > 0 {
                    s.push(',');
                }
                write!(s, "{v}").expect("write to String");
            }
        }
        s.push('\n');
    }
    s
}

fn axis_metrics(r: &MachineResult, i: usize) -> Map<String, Value> {
    let mut m = Map::new();
    for (key, value) in r.metrics(i).entries() {
        m.insert(key, value.map_or(Value::Null, |v| json!(v)));
    }
    m.insert("plan_peak_force".into(), json!(r.plan.peak_force[i]));
    m.insert("saturated_samples".into(), json!(r.saturated_samples[i]));
    m
}

/// `metrics.json` of a machine run, as a JSON object.
pub fn metrics_object(r: &MachineResult) -> Map<String, Value> {
    let mut top = axis_metrics(r, 0);
    let axes: Map<String, Value> = r
        .names()
        .enumerate()
        .map(|(i, n)| (n.to_string(), Value::Object(axis_metrics(r, i))))
        .collect();
    top.insert("axes".into(), Value::Object(axes));
    top.insert("path_error".into(), json!(r.path_error()));
    if let Some(stop) = r.spec.stop {
        top.insert("stop".into(), json!(stop));
        top.insert(
            "path_error_stop".into(),
            json!(r.path_error_from(stop.at_s)),
        );
    }
    top.insert(
        "params".into(),
        json!({
            "latency_s": r.spec.latency_s,
            "duration_s": r.spec.duration_s,
            "path_length": r.plan.length,
            "plan_duration_s": r.plan.t_end,
            "machine": r.spec.machine,
        }),
    );
    top
}

/// Writes trace, metrics and figures of `main`, overlaying `compare` (the other law on the
/// flexible axes) if given.
pub fn write_machine_run(
    dir: &Path,
    main: &MachineResult,
    compare: Option<&MachineResult>,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    std::fs::write(dir.join("trace.csv"), trace_csv(main)).context("writing trace.csv")?;
    let mut metrics = metrics_object(main);
    if let Some(other) = compare {
        // Named by the other law as a single-axis run names it.
        let name = format!(
            "trace_{}.csv",
            other.spec.machine.axes[0].controller.law.name()
        );
        std::fs::write(dir.join(&name), trace_csv(other))
            .with_context(|| format!("writing {name}"))?;
        metrics.insert("compare".into(), Value::Object(metrics_object(other)));
    }
    std::fs::write(
        dir.join("metrics.json"),
        serde_json::to_string_pretty(&Value::Object(metrics))? + "\n",
    )
    .context("writing metrics.json")?;
    let mut runs = vec![main];
    runs.extend(compare);
    for (i, axis) in main.spec.machine.axes.iter().enumerate() {
        let figures: Vec<FigureRun> = runs
            .iter()
            .map(|r| {
                let a = &r.spec.machine.axes[i];
                // Runs differ by the law of the flexible axes: a rigid axis's curves are named
                // and coloured by it.
                let flexible_law = r
                    .spec
                    .machine
                    .axes
                    .iter()
                    .find(|a| a.plant.is_flexible())
                    .map_or(a.controller.law, |f| f.controller.law);
                FigureRun {
                    trace: &r.traces[i],
                    label: if a.plant.is_flexible() {
                        a.controller.law.name().to_string()
                    } else {
                        format!(
                            "{} (flexible axes {})",
                            a.controller.law.name(),
                            flexible_law.name()
                        )
                    },
                    color: plots::law_color(flexible_law),
                    target: r.spec.machine.path.target[i],
                    force_limit: a.plant.force_limit(),
                    t_ref_end: r.metrics(i).t_ref_end.unwrap_or(r.plan.t_end),
                    what: format!(
                        "axis {}, {} {}, {} reference",
                        a.name,
                        if a.plant.is_flexible() {
                            "flexible"
                        } else {
                            "rigid"
                        },
                        a.controller.law.name(),
                        a.mode.name()
                    ),
                }
            })
            .collect();
        write_axis_figures(dir, &format!("{}_", axis.name), &figures)?;
    }
    write_path_figure(dir, &runs)
}

/// `path.png`: the path in the plane of the first two moving axes (motor and load, every run),
/// and the distance of the motors and the loads from the straight line over time.
fn write_path_figure(dir: &Path, runs: &[&MachineResult]) -> anyhow::Result<()> {
    let first = runs[0];
    let path = &first.spec.machine.path;
    let u = path.direction();
    let (a, b) = match (path.plane(), u.len()) {
        (Some(plane), _) => plane,
        (None, 0) => return Ok(()),
        (None, _) => (0, 0),
    };
    let names: Vec<&str> = first.names().collect();
    let mut plane = vec![Series::new(
        "straight path",
        vec![
            (path.start[a], path.start[b]),
            (path.target[a], path.target[b]),
        ],
        plots::REFERENCE,
        3,
    )];
    let mut deviation = Vec::new();
    for r in runs {
        let law = r.spec.machine.axes[0].controller.law;
        let c = plots::law_color(law);
        let (ta, tb) = (&r.traces[a], &r.traces[b]);
        plane.push(Series::new(
            format!("{} motors", law.name()),
            ta.x1.iter().zip(&tb.x1).map(|(&x, &y)| (x, y)).collect(),
            c,
            1,
        ));
        plane.push(Series::new(
            format!("{} loads", law.name()),
            ta.x2.iter().zip(&tb.x2).map(|(&x, &y)| (x, y)).collect(),
            plots::lighter(c),
            1,
        ));
        let n = r.traces.len();
        let mut p = vec![0.0; n];
        let mut dist = |x: &dyn Fn(usize, usize) -> f64| -> Vec<(f64, f64)> {
            (0..r.traces[0].len())
                .map(|k| {
                    for (i, v) in p.iter_mut().enumerate() {
                        *v = x(i, k);
                    }
                    (
                        r.traces[0].t[k],
                        distance_from_line(&p, &path.start, &u) * 1e3,
                    )
                })
                .collect()
        };
        let motors = dist(&|i, k| r.traces[i].x1[k]);
        let loads = dist(&|i, k| r.traces[i].x2[k]);
        deviation.push(Series::new(format!("{} motors", law.name()), motors, c, 1));
        deviation.push(Series::new(
            format!("{} loads", law.name()),
            loads,
            plots::lighter(c),
            1,
        ));
    }
    if let Some(stop) = first.spec.stop {
        let top = deviation
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .fold(0.0f64, f64::max);
        deviation.push(Series::new(
            "stop along the path",
            vec![(stop.at_s, 0.0), (stop.at_s, top)],
            plots::GREY,
            2,
        ));
    }
    let e = first.path_error();
    plots::write_png(
        &dir.join("path.png"),
        1100,
        420,
        &[
            Panel {
                title: format!("Path in the {}{} plane", names[a], names[b]),
                x_label: format!("{} [m]", names[a]),
                y_label: format!("{} [m]", names[b]),
                series: plane,
                log_x: false,
                y_range: None,
            },
            Panel {
                title: format!(
                    "Distance from the straight path (max: motors {:.3} mm, loads {:.3} mm)",
                    e.motor_max * 1e3,
                    e.load_max * 1e3
                ),
                x_label: "t [s]".into(),
                y_label: "distance [mm]".into(),
                series: deviation,
                log_x: false,
                y_range: None,
            },
        ],
    )
}
