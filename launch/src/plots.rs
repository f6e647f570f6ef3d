//! PNG figures a person reads at a glance: positions against the reference (the paper's Figures 5
//! and 6), a zoom on the residual vibration near the target, the force, latency distributions.
//!
//! Text is drawn with an embedded DejaVu Sans so plots need no system fonts.

use plotters::prelude::*;
use plotters::style::FontStyle;
use std::path::Path;
use std::sync::Once;

static FONT: Once = Once::new();

pub(crate) fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_err() {
            tracing::warn!("embedded plot font could not be loaded");
        }
    });
}

/// One curve of a panel.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub width: u32,
}

impl Series {
    pub fn new(
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        color: RGBColor,
        width: u32,
    ) -> Self {
        Self {
            label: label.into(),
            points,
            color,
            width,
        }
    }
}

/// One panel: a title, axis labels and curves.
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Log-scale x axis (latency distributions).
    pub log_x: bool,
    /// Fixed y range; None fits the data.
    pub y_range: Option<(f64, f64)>,
}

/// Colour of the reference trajectory.
pub const REFERENCE: RGBColor = RGBColor(0, 0, 0);
/// Colour of acceleration feedback.
pub const ACCFB: RGBColor = RGBColor(31, 119, 180);
/// Colour of the industrial loop.
pub const INDUSTRIAL: RGBColor = RGBColor(214, 39, 40);
/// A fourth colour (budgets, limits).
pub const LIMIT: RGBColor = RGBColor(44, 160, 44);
pub const GREY: RGBColor = RGBColor(127, 127, 127);

fn bounds(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let mut xr = (f64::INFINITY, f64::NEG_INFINITY);
    let mut yr = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &panel.series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                xr = (xr.0.min(x), xr.1.max(x));
                yr = (yr.0.min(y), yr.1.max(y));
            }
        }
    }
    if !xr.0.is_finite() {
        xr = (0.0, 1.0);
        yr = (0.0, 1.0);
    }
    if xr.1 <= xr.0 {
        xr.1 = xr.0 + 1.0;
    }
    let span = (yr.1 - yr.0).max(1e-12);
    ((xr.0, xr.1), (yr.0 - 0.05 * span, yr.1 + 0.05 * span))
}

/// Writes the panels stacked vertically into one PNG.
pub fn write_png(
    path: &Path,
    width: u32,
    panel_height: u32,
    panels: &[Panel],
) -> anyhow::Result<()> {
    register_font();
    let height = panel_height * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (area, panel) in areas.iter().zip(panels) {
        draw_panel(area, panel)?;
    }
    root.present()?;
    Ok(())
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
) -> anyhow::Result<()> {
    let ((x0, x1), (mut y0, mut y1)) = bounds(panel);
    if let Some((lo, hi)) = panel.y_range {
        (y0, y1) = (lo, hi);
    }
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&panel.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70);
    if panel.log_x {
        let x0 = x0.max(1e-9);
        let mut chart = builder.build_cartesian_2d((x0..x1.max(x0 * 10.0)).log_scale(), y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_label)
            .y_desc(&panel.y_label)
            .label_style(("sans-serif", 14))
            .draw()?;
        for s in &panel.series {
            let style = ShapeStyle::from(&s.color).stroke_width(s.width);
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))?
                .label(&s.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    } else {
        let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_label)
            .y_desc(&panel.y_label)
            .label_style(("sans-serif", 14))
            .draw()?;
        for s in &panel.series {
            let style = ShapeStyle::from(&s.color).stroke_width(s.width);
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))?
                .label(&s.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    Ok(())
}

/// A paler shade of `c` (a second quantity of the same run).
pub fn lighter(c: RGBColor) -> RGBColor {
    let mix = |v: u8| ((v as u16 + 2 * 255) / 3) as u8;
    RGBColor(mix(c.0), mix(c.1), mix(c.2))
}

/// Colour for a law's curves.
pub fn law_color(law: ipc_types::LawKind) -> RGBColor {
    match law {
        ipc_types::LawKind::Accfb => ACCFB,
        ipc_types::LawKind::Industrial => INDUSTRIAL,
    }
}
