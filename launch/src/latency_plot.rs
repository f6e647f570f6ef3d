//! Latency distribution figures: a run's `latency.png` and a soak's `wake_distributions.png`.
//! Each metric's HdrHistogram, as the processes logged it (`*.hlog`), is drawn from its own
//! buckets as latency against 1/(1-percentile), both axes logarithmic, ending at the metric's
//! sample count; each law's jitter budget is drawn as the envelope its samples must stay under.
//!
//! It only reads and draws: it must not judge a run against its budget (the controller and the
//! soak's verdict do).

use crate::soak::hlog::{self, HlogError};
use hdrhistogram::Histogram;
use ipc_types::budget::{BudgetLimits, LawBudget};
use ipc_types::LawKind;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// Points per decade of 1/(1-percentile) on a plotted curve.
pub const POINTS_PER_DECADE: u32 = 20;

/// Metrics of a run folder's `latency.png`, as `<process>_<metric>.hlog`; the controller's
/// `period` and `compute` are left out (neither is a latency of a sample).
pub const RUN_METRICS: [(&str, &str); 7] = [
    ("controller", "loop"),
    ("controller", "e2e"),
    ("controller", "sensor_age"),
    ("controller", "wake"),
    ("io", "e2e"),
    ("io", "wake"),
    ("io", "bus_rtt"),
];

/// One point of a percentile curve: `one_in` samples had a latency of at least `latency_ns`
/// (`one_in` = 1/(1-percentile), 1 at the minimum, the sample count at the maximum).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    pub one_in: f64,
    pub latency_ns: u64,
}

/// The percentile curve of `h` from its recorded buckets: at each `one_in` = x of a log-spaced
/// grid (`points_per_decade` a decade from 1) below the sample count n, the largest latency
/// that at least n/x samples reached; then the maximum at x = n. Empty for an empty histogram.
pub fn percentile_curve(h: &Histogram<u64>, points_per_decade: u32) -> Vec<CurvePoint> {
    let n = h.len();
    if n == 0 {
        return Vec::new();
    }
    let step = 1.0 / f64::from(points_per_decade.max(1));
    let grid = (0u32..)
        .map(|k| 10f64.powf(f64::from(k) * step))
        .take_while(|&x| x < n as f64);
    let mut buckets = h
        .iter_recorded()
        .map(|b| (b.value_iterated_to(), b.count_at_value()));
    let mut current = buckets.next();
    let mut below = 0u64;
    let mut points = Vec::new();
    for one_in in grid {
        // Ranks from 1 (the smallest sample); the sample of rank r has n - r + 1 samples at or
        // above it, so the largest one with at least n/x is rank floor(n + 1 - n/x).
        let rank = ((n as f64 + 1.0 - n as f64 / one_in).floor() as u64).clamp(1, n);
        while let Some((value, count)) = current {
            if below + count >= rank {
                points.push(CurvePoint {
                    one_in,
                    latency_ns: value,
                });
                break;
            }
            below += count;
            current = buckets.next();
        }
    }
    points.push(CurvePoint {
        one_in: n as f64,
        latency_ns: h.max(),
    });
    points
}

/// One curve of a figure.
pub struct Distribution {
    pub label: String,
    pub histogram: Histogram<u64>,
    pub color: RGBColor,
    pub width: u32,
}

/// The budget of one axis ("" for the only axis of a run).
#[derive(Debug, Clone, PartialEq)]
pub struct AxisBudget {
    pub axis: String,
    pub limits: BudgetLimits,
}

/// A figure of distributions against the budget of both laws.
pub struct DistributionFigure {
    pub title: String,
    pub curves: Vec<Distribution>,
    /// Every axis's budget; per law the tightest is drawn (the curves of a machine are the
    /// largest over its axes). Empty draws no budget.
    pub budgets: Vec<AxisBudget>,
}

#[derive(Debug, thiserror::Error)]
pub enum LatencyPlotError {
    #[error("drawing {path}: {message}")]
    Draw { path: PathBuf, message: String },
    #[error(transparent)]
    Hlog(#[from] HlogError),
}

/// Every log of [`RUN_METRICS`] the run folder holds, merged over its intervals, labelled with
/// its sample count (and how many of its intervals could not be read).
pub fn run_distributions(dir: &Path) -> Result<Vec<Distribution>, LatencyPlotError> {
    // Apart from the laws' colours, which the budget lines use.
    const COLORS: [RGBColor; 7] = [
        RGBColor(0, 0, 0),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    let mut curves = Vec::new();
    for ((process, metric), color) in RUN_METRICS.into_iter().zip(COLORS) {
        let path = dir.join(format!("{process}_{metric}.hlog"));
        if !path.exists() {
            continue;
        }
        let log = hlog::read(&path)?;
        let histogram = log.merged();
        if histogram.is_empty() {
            continue;
        }
        let unreadable = match log.unreadable {
            0 => String::new(),
            k => format!(", {k} unreadable interval(s)"),
        };
        curves.push(Distribution {
            label: format!(
                "{process} {metric} ({} samples{unreadable})",
                histogram.len()
            ),
            histogram,
            color,
            // The loop latency is what the budget checks.
            width: if metric == "loop" { 3 } else { 2 },
        });
    }
    Ok(curves)
}

/// One law's budget as a figure draws it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawLimit<'a> {
    pub law: LawKind,
    /// The axis whose budget it is.
    pub axis: &'a str,
    pub limits: LawBudget,
    /// The window percentile `limits.percentile_ns` bounds, e.g. 0.99.
    pub percentile: f64,
}

/// Per law, the budget with the smallest maximum among `budgets` (a law an axis may not run,
/// maximum 0, is left out).
pub fn tightest_per_law(budgets: &[AxisBudget]) -> Vec<LawLimit<'_>> {
    [LawKind::Accfb, LawKind::Industrial]
        .into_iter()
        .filter_map(|law| {
            budgets
                .iter()
                .map(|b| LawLimit {
                    law,
                    axis: &b.axis,
                    limits: match law {
                        LawKind::Accfb => b.limits.accfb,
                        LawKind::Industrial => b.limits.industrial,
                    },
                    percentile: b.limits.percentile,
                })
                .filter(|l| l.limits.max_ns > 0)
                .min_by_key(|l| l.limits.max_ns)
        })
        .collect()
}

/// The envelope a law's samples must stay under, as (one_in, latency us): the percentile limit
/// up to 1/(1-percentile) (every window's percentile under it bounds the whole run's), then the
/// maximum to `x_end`. None for a law without a budget (not allowed to run).
fn envelope(b: LawBudget, percentile: f64, x_end: f64) -> Option<Vec<(f64, f64)>> {
    if b.max_ns == 0 {
        return None;
    }
    let knee = 1.0 / (1.0 - percentile);
    let (pct_us, max_us) = (b.percentile_ns as f64 / 1e3, b.max_ns as f64 / 1e3);
    Some(vec![
        (1.0, pct_us),
        (knee, pct_us),
        (knee, max_us),
        (x_end.max(knee), max_us),
    ])
}

fn draw_error(path: &Path, e: impl std::fmt::Display) -> LatencyPlotError {
    LatencyPlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes the figure as a PNG of `size` pixels.
pub fn write_png(
    path: &Path,
    size: (u32, u32),
    figure: &DistributionFigure,
) -> Result<(), LatencyPlotError> {
    crate::plots::register_font();
    let curves: Vec<(&Distribution, Vec<(f64, f64)>)> = figure
        .curves
        .iter()
        .map(|c| {
            let pts = percentile_curve(&c.histogram, POINTS_PER_DECADE)
                .into_iter()
                .map(|p| (p.one_in, (p.latency_ns as f64 / 1e3).max(MIN_US)))
                .collect();
            (c, pts)
        })
        .collect();
    let x_end = curves
        .iter()
        .flat_map(|(_, p)| p.last().map(|p| p.0))
        .fold(10.0, f64::max);
    let several = figure.budgets.len() > 1;
    let laws: Vec<(LawLimit, Vec<(f64, f64)>)> = tightest_per_law(&figure.budgets)
        .into_iter()
        .filter_map(|l| envelope(l.limits, l.percentile, x_end).map(|e| (l, e)))
        .collect();
    let ys = curves
        .iter()
        .flat_map(|(_, p)| p.iter().map(|p| p.1))
        .chain(laws.iter().flat_map(|l| l.1.iter().map(|p| p.1)));
    let (y_lo, y_hi) = ys.fold((f64::INFINITY, 0.0f64), |(lo, hi), y| {
        (lo.min(y), hi.max(y))
    });
    let (y_lo, y_hi) = if y_hi > 0.0 {
        (y_lo / 1.5, y_hi * 1.5)
    } else {
        (1.0, 1000.0)
    };

    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&figure.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        // Room right of the last point, whose marker would be cut at the edge.
        .build_cartesian_2d((1.0..x_end * 1.3).log_scale(), (y_lo..y_hi).log_scale())
        .map_err(|e| draw_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("1 / (1 - percentile): one sample in x had at least this latency (100 = p99)")
        .y_desc("latency [us]")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| draw_error(path, e))?;
    for (limit, points) in &laws {
        let LawLimit {
            law,
            limits: lb,
            percentile,
            ..
        } = limit;
        let owner = if several {
            format!("axis {} (tightest) ", limit.axis)
        } else {
            String::new()
        };
        let color = crate::plots::law_color(*law);
        let style = ShapeStyle::from(&color).stroke_width(2);
        let label = format!(
            "{owner}{} budget: p{} <= {:.0} us per window, max {:.0} us",
            law.name(),
            percentile * 100.0,
            lb.percentile_ns as f64 / 1e3,
            lb.max_ns as f64 / 1e3
        );
        chart
            .draw_series(DashedLineSeries::new(points.iter().copied(), 10, 6, style))
            .map_err(|e| draw_error(path, e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        let knee = 1.0 / (1.0 - percentile);
        // Anchored at its bottom left, so the text sits above its line.
        let font = ("sans-serif", 14)
            .into_font()
            .color(&color)
            .pos(Pos::new(HPos::Left, VPos::Bottom));
        let marks = [
            (format!("{} max", law.name()), knee * 1.1, lb.max_ns),
            (
                format!("{} p{}", law.name(), percentile * 100.0),
                1.05,
                lb.percentile_ns,
            ),
        ];
        chart
            .draw_series(
                marks.into_iter().map(|(text, x, ns)| {
                    Text::new(text, (x, ns as f64 / 1e3 * 1.03), font.clone())
                }),
            )
            .map_err(|e| draw_error(path, e))?;
    }
    for (c, points) in &curves {
        let style = ShapeStyle::from(&c.color).stroke_width(c.width);
        chart
            .draw_series(LineSeries::new(points.iter().copied(), style))
            .map_err(|e| draw_error(path, e))?
            .label(&c.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        if let Some(&end) = points.last() {
            chart
                .draw_series(std::iter::once(Circle::new(end, 4, style.filled())))
                .map_err(|e| draw_error(path, e))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| draw_error(path, e))?;
    root.present().map_err(|e| draw_error(path, e))?;
    Ok(())
}

/// Latencies below this (us) are drawn at it: a log axis has no zero.
const MIN_US: f64 = 1e-3;

#[cfg(test)]
mod tests {
    use super::*;
    use flexaxis_rt::latency::new_histogram;

    fn uniform(n: u64) -> Histogram<u64> {
        let mut h = new_histogram();
        for v in 1..=n {
            h.record(v).unwrap();
        }
        h
    }

    fn at(points: &[CurvePoint], one_in: f64) -> u64 {
        points
            .iter()
            .find(|p| (p.one_in / one_in - 1.0).abs() < 1e-9)
            .unwrap_or_else(|| panic!("no point at {one_in}: {points:?}"))
            .latency_ns
    }

    #[test]
    fn uniform_values_read_their_ranks() {
        // 1..=1000 ns are exact buckets at 3 significant digits.
        let pts = percentile_curve(&uniform(1000), 10);
        assert_eq!(at(&pts, 1.0), 1, "x = 1: the minimum");
        assert_eq!(at(&pts, 10.0), 901, "100 samples of 1000 are >= 901");
        assert_eq!(at(&pts, 100.0), 991, "10 samples of 1000 are >= 991");
        let median = pts
            .iter()
            .min_by(|a, b| (a.one_in - 2.0).abs().total_cmp(&(b.one_in - 2.0).abs()))
            .unwrap();
        assert!(
            median.latency_ns.abs_diff(500) <= 2,
            "p50 ~ 500: {median:?}"
        );
    }

    #[test]
    fn curve_ends_at_the_sample_count_with_the_maximum() {
        for n in [1u64, 2, 7, 1000, 6000] {
            let mut h = uniform(n);
            h.record(5_000_000).unwrap();
            let pts = percentile_curve(&h, POINTS_PER_DECADE);
            let last = pts.last().unwrap();
            assert_eq!(last.one_in, (n + 1) as f64, "n = {n}");
            assert_eq!(last.latency_ns, h.max());
            assert!(pts.iter().all(|p| p.one_in <= (n + 1) as f64));
        }
    }

    #[test]
    fn curve_is_monotone_and_log_spaced() {
        let mut h = new_histogram();
        // A bimodal distribution with a tail: 10 us mostly, 80 us sometimes, one 3 ms.
        for i in 0..6000u64 {
            h.record(if i % 50 == 0 { 80_000 } else { 10_000 + i % 7 })
                .unwrap();
        }
        h.record(3_000_000).unwrap();
        let pts = percentile_curve(&h, POINTS_PER_DECADE);
        assert!(pts
            .windows(2)
            .all(|w| w[0].one_in < w[1].one_in && w[0].latency_ns <= w[1].latency_ns));
        let ratio = 10f64.powf(1.0 / f64::from(POINTS_PER_DECADE));
        let grid = &pts[..pts.len() - 1];
        assert!(grid
            .windows(2)
            .all(|w| (w[1].one_in / w[0].one_in - ratio).abs() < 1e-9));
        // Decades 1 .. 1000 and the steps of 1/(1-p) below 6001: 20 a decade.
        assert_eq!(grid.len(), 76);
        // One in 50 is 80 us: p97 reads 10 us, p99 reads 80 us.
        assert!(at(&pts, 10.0) <= 10_010);
        assert!(h.equivalent(at(&pts, 100.0), 80_000));
    }

    /// A folder removed on drop, even when the test fails.
    struct TempDir(PathBuf);

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn run_folder_logs_become_curves_and_a_png() {
        let dir = TempDir(
            std::env::temp_dir().join(format!("flexaxis-latency-plot-{}", std::process::id())),
        );
        std::fs::create_dir_all(&dir.0).unwrap();
        let mut log =
            flexaxis_rt::latency::IntervalLog::create(&dir.0.join("controller_loop.hlog"), "test")
                .unwrap();
        for second in 0..3u64 {
            let h = uniform(1000 * (second + 1));
            let start = std::time::Duration::from_secs(second);
            log.write(&h, start, std::time::Duration::from_secs(1), None)
                .unwrap();
        }
        log.flush().unwrap();
        drop(log);
        // A metric the run left out (`io_bus_rtt.hlog` off EtherCAT) is simply not drawn.
        let curves = run_distributions(&dir.0).unwrap();
        assert_eq!(curves.len(), 1);
        assert_eq!(curves[0].label, "controller loop (6000 samples)");
        let merged = &curves[0].histogram;
        assert!(merged.equivalent(merged.max(), 3000), "{}", merged.max());
        let png = dir.0.join("latency.png");
        let figure = DistributionFigure {
            title: "test".into(),
            curves,
            budgets: vec![AxisBudget {
                axis: "x".into(),
                limits: BudgetLimits::from_margins(Some(0.0027), Some(0.013), 2.0),
            }],
        };
        write_png(&png, (800, 500), &figure).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    }

    #[test]
    fn empty_histogram_has_no_curve() {
        assert!(percentile_curve(&new_histogram(), POINTS_PER_DECADE).is_empty());
    }

    #[test]
    fn tightest_budget_per_law_skips_laws_an_axis_may_not_run() {
        let law = |max_ns: u64| LawBudget {
            max_ns,
            percentile_ns: max_ns / 2,
        };
        let limits = |accfb: u64, industrial: u64| BudgetLimits {
            accfb: law(accfb),
            industrial: law(industrial),
            ..BudgetLimits::from_margins(Some(0.002), Some(0.01), 2.0)
        };
        let budgets = [
            AxisBudget {
                axis: "x".into(),
                limits: limits(1_346_000, 6_504_000),
            },
            AxisBudget {
                axis: "y".into(),
                limits: limits(0, 4_205_000),
            },
            AxisBudget {
                axis: "z".into(),
                limits: limits(0, 4_257_000),
            },
        ];
        let t = tightest_per_law(&budgets);
        assert_eq!(t.len(), 2);
        assert_eq!(
            (t[0].law, t[0].axis, t[0].limits.max_ns),
            (LawKind::Accfb, "x", 1_346_000)
        );
        assert_eq!(
            (t[1].law, t[1].axis, t[1].limits.max_ns),
            (LawKind::Industrial, "y", 4_205_000)
        );
        let rigid = tightest_per_law(&budgets[1..2]);
        assert_eq!(rigid.len(), 1);
        assert_eq!(rigid[0].law, LawKind::Industrial);
    }

    #[test]
    fn envelope_steps_from_the_percentile_limit_to_the_maximum() {
        let b = LawBudget {
            max_ns: 1_346_000,
            percentile_ns: 673_000,
        };
        let e = envelope(b, 0.99, 6000.0).unwrap();
        assert_eq!(e.len(), 4);
        assert_eq!(e[0], (1.0, 673.0));
        assert!((e[1].0 - 100.0).abs() < 1e-9 && e[1].1 == 673.0);
        assert!((e[2].0 - 100.0).abs() < 1e-9 && e[2].1 == 1346.0);
        assert_eq!(e[3], (6000.0, 1346.0));
        let none = LawBudget {
            max_ns: 0,
            percentile_ns: 0,
        };
        assert!(envelope(none, 0.99, 6000.0).is_none());
    }
}
