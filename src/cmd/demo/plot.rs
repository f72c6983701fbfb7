//! The demo's figures (plotters): one [`Figure`] of one or more [`Panel`]s, written as both
//! `STEM.svg` and `STEM.png` (each atomically). Where no system font can be loaded the figure is
//! drawn without text (a note on stderr) rather than failing the run.

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// How a [`Series`] is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    /// A solid line, 2 px.
    Solid,
    /// A thin solid line, 1 px.
    Thin,
    /// A dashed line (targets, thresholds, references).
    Dashed,
    /// Markers only: a circle at every point.
    Dots,
    /// Markers only: a cross at every point (targets).
    Crosses,
    /// A solid line with a circle at every point.
    LineDots,
}

/// One named series of (x, y) points.
pub struct Series {
    /// Legend label (empty: not in the legend).
    pub name: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: RGBColor,
    /// Line or markers.
    pub style: Style,
}

/// A shaded band between `lo` and `hi` (same x values).
pub struct Band {
    /// Legend label.
    pub name: String,
    /// Lower edge.
    pub lo: Vec<(f64, f64)>,
    /// Upper edge.
    pub hi: Vec<(f64, f64)>,
    /// Colour (drawn translucent).
    pub color: RGBColor,
}

/// One chart.
pub struct Panel {
    /// Caption of the panel.
    pub title: String,
    /// x axis label with its unit.
    pub x_label: String,
    /// y axis label with its unit.
    pub y_label: String,
    /// x range (default: the data's, padded).
    pub x_range: Option<(f64, f64)>,
    /// y range (default: the data's, padded).
    pub y_range: Option<(f64, f64)>,
    /// Logarithmic y axis (values ≤ 0 are clipped to the bottom of the range).
    pub log_y: bool,
    /// Same scale on both axes (the arm's projections): the ranges widen to match the
    /// plotting area's aspect.
    pub equal_aspect: bool,
    /// Bands, drawn first.
    pub bands: Vec<Band>,
    /// Series, drawn in order over the bands.
    pub series: Vec<Series>,
    /// Where the legend goes.
    pub legend: SeriesLabelPosition,
}

impl Panel {
    /// An empty linear panel.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_range: None,
            y_range: None,
            log_y: false,
            equal_aspect: false,
            bands: Vec::new(),
            series: Vec::new(),
            legend: SeriesLabelPosition::UpperRight,
        }
    }
}

/// A figure: panels laid out in `cols` columns.
pub struct Figure {
    /// Title over all panels.
    pub title: String,
    /// Size in pixels.
    pub size: (u32, u32),
    /// Columns of the grid (rows follow from the number of panels).
    pub cols: usize,
    /// The panels, row by row.
    pub panels: Vec<Panel>,
}

/// Colours of the figures (colour-blind-safe Okabe–Ito).
pub mod colors {
    use plotters::style::RGBColor;
    /// MAML initialisation.
    pub const MAML: RGBColor = RGBColor(0, 114, 178);
    /// Random initialisation.
    pub const RANDOM: RGBColor = RGBColor(213, 94, 0);
    /// x axis.
    pub const X: RGBColor = RGBColor(0, 114, 178);
    /// y axis.
    pub const Y: RGBColor = RGBColor(0, 158, 115);
    /// z axis.
    pub const Z: RGBColor = RGBColor(204, 121, 167);
    /// Targets and thresholds.
    pub const TARGET: RGBColor = RGBColor(200, 0, 0);
    /// Reference lines and "before" poses.
    pub const GREY: RGBColor = RGBColor(120, 120, 120);
    /// Task 1 / Task 2 shades of the MAML and random colours.
    pub const MAML_T1: RGBColor = RGBColor(86, 180, 233);
    /// See [`MAML_T1`].
    pub const MAML_T2: RGBColor = RGBColor(0, 60, 110);
    /// See [`MAML_T1`].
    pub const RANDOM_T1: RGBColor = RGBColor(230, 159, 0);
    /// See [`MAML_T1`].
    pub const RANDOM_T2: RGBColor = RGBColor(140, 50, 0);
}

const MARGIN: u32 = 14;
const X_AREA: u32 = 50;
const Y_AREA: u32 = 75;
const CAPTION: u32 = 30;

fn data_range(p: &Panel, f: impl Fn(&(f64, f64)) -> f64, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let pts = p
        .series
        .iter()
        .flat_map(|s| s.points.iter())
        .chain(p.bands.iter().flat_map(|b| b.lo.iter().chain(b.hi.iter())));
    for q in pts {
        let v = f(q);
        if v.is_finite() && (!log || v > 0.0) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if !lo.is_finite() {
        return if log { (0.1, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        return (lo / 1.5, hi * 1.5);
    }
    if hi - lo < 1e-9 {
        return (lo - 1.0, hi + 1.0);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// Clip the polyline to y ∈ [lo, hi], splitting it where it leaves the range, so a zoomed
/// panel draws no line through its frame.
fn clip_y(points: &[(f64, f64)], lo: f64, hi: f64) -> Vec<Vec<(f64, f64)>> {
    let inside = |y: f64| (lo..=hi).contains(&y);
    let mut parts: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let finite: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    for (i, &(x, y)) in finite.iter().enumerate() {
        if i > 0 {
            let (x0, y0) = finite[i - 1];
            // Points where the segment crosses lo or hi, in order along it.
            let mut cuts: Vec<(f64, f64)> = [lo, hi]
                .iter()
                .filter(|&&b| (y0 - b) * (y - b) < 0.0)
                .map(|&b| {
                    let t = (b - y0) / (y - y0);
                    (t, x0 + t * (x - x0))
                })
                .collect();
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (t, xc) in cuts {
                let yc = y0 + t * (y - y0);
                let yc = yc.clamp(lo, hi);
                if cur.is_empty() {
                    cur.push((xc, yc));
                } else {
                    cur.push((xc, yc));
                    parts.push(std::mem::take(&mut cur));
                }
            }
        }
        if inside(y) {
            cur.push((x, y));
        } else if !cur.is_empty() {
            parts.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        parts.push(cur);
    }
    parts
}

type DrawResult = Result<(), String>;

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    labels: bool,
) -> DrawResult {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let (mut x0, mut x1) = p.x_range.unwrap_or_else(|| data_range(p, |q| q.0, false));
    let (mut y0, mut y1) = p.y_range.unwrap_or_else(|| data_range(p, |q| q.1, p.log_y));
    if p.equal_aspect {
        let (w, h) = area.dim_in_pixel();
        let pw = w.saturating_sub(2 * MARGIN + Y_AREA).max(1) as f64;
        let ph = h.saturating_sub(2 * MARGIN + X_AREA + CAPTION).max(1) as f64;
        let (dx, dy) = (x1 - x0, y1 - y0);
        // mm per pixel: the larger of the two, applied to both axes.
        let s = (dx / pw).max(dy / ph);
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        (x0, x1) = (cx - 0.5 * s * pw, cx + 0.5 * s * pw);
        (y0, y1) = (cy - 0.5 * s * ph, cy + 0.5 * s * ph);
    }
    let mut builder = ChartBuilder::on(area);
    builder.margin(MARGIN);
    if labels {
        builder
            .caption(&p.title, ("sans-serif", 20))
            .x_label_area_size(X_AREA)
            .y_label_area_size(Y_AREA);
    }
    if p.log_y {
        let mut chart = builder
            .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
            .map_err(e)?;
        if labels {
            chart
                .configure_mesh()
                .x_desc(&p.x_label)
                .y_desc(&p.y_label)
                .label_style(("sans-serif", 15))
                .axis_desc_style(("sans-serif", 17))
                .y_label_formatter(&|v| format_tick(*v))
                .draw()
                .map_err(e)?;
        }
        let floor = y0;
        let fix = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
            v.iter().map(|&(x, y)| (x, y.max(floor))).collect()
        };
        for b in &p.bands {
            let mut poly = fix(&b.hi);
            poly.extend(fix(&b.lo).into_iter().rev());
            let c = b.color;
            let r = chart
                .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.22).filled())))
                .map_err(e)?;
            if labels && !b.name.is_empty() {
                r.label(b.name.clone()).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 20, y + 5)], c.mix(0.3).filled())
                });
            }
        }
        for s in &p.series {
            let pts = fix(&s.points);
            draw_series(&mut chart, s, vec![pts], labels).map_err(e)?;
        }
        legend(&mut chart, p, labels).map_err(e)?;
    } else {
        let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(e)?;
        if labels {
            chart
                .configure_mesh()
                .x_desc(&p.x_label)
                .y_desc(&p.y_label)
                .label_style(("sans-serif", 15))
                .axis_desc_style(("sans-serif", 17))
                .draw()
                .map_err(e)?;
        }
        for b in &p.bands {
            let mut poly: Vec<(f64, f64)> =
                b.hi.iter().map(|&(x, y)| (x, y.clamp(y0, y1))).collect();
            poly.extend(b.lo.iter().rev().map(|&(x, y)| (x, y.clamp(y0, y1))));
            let c = b.color;
            let r = chart
                .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.22).filled())))
                .map_err(e)?;
            if labels && !b.name.is_empty() {
                r.label(b.name.clone()).legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 20, y + 5)], c.mix(0.3).filled())
                });
            }
        }
        for s in &p.series {
            let parts = match s.style {
                Style::Dots | Style::Crosses => vec![s
                    .points
                    .iter()
                    .copied()
                    .filter(|q| (y0..=y1).contains(&q.1) && (x0..=x1).contains(&q.0))
                    .collect()],
                _ => clip_y(&s.points, y0, y1),
            };
            draw_series(&mut chart, s, parts, labels).map_err(e)?;
        }
        legend(&mut chart, p, labels).map_err(e)?;
    }
    if !labels {
        area.draw(&Rectangle::new(
            [(0, 0), {
                let (w, h) = area.dim_in_pixel();
                (w as i32 - 1, h as i32 - 1)
            }],
            ShapeStyle::from(&BLACK).stroke_width(1),
        ))
        .map_err(e)?;
    }
    Ok(())
}

fn format_tick(v: f64) -> String {
    if v >= 10.0 {
        format!("{v:.0}")
    } else if v >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn draw_series<'a, DB: DrawingBackend + 'a, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    s: &Series,
    parts: Vec<Vec<(f64, f64)>>,
    labels: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    CT: CoordTranslate<From = (f64, f64)>,
{
    let c = s.color;
    let width = if s.style == Style::Thin { 1 } else { 2 };
    let line = ShapeStyle::from(&c).stroke_width(width);
    let mut first = true;
    for pts in parts {
        if pts.is_empty() {
            continue;
        }
        let anno = match s.style {
            Style::Solid | Style::Thin => chart.draw_series(LineSeries::new(pts, line))?,
            Style::Dashed => chart.draw_series(DashedLineSeries::new(pts, 7, 5, line))?,
            Style::Dots => chart.draw_series(
                pts.into_iter()
                    .map(move |q| Circle::new(q, 5, c.filled()).into_dyn()),
            )?,
            Style::Crosses => chart.draw_series(
                pts.into_iter()
                    .map(move |q| Cross::new(q, 7, c.stroke_width(3)).into_dyn()),
            )?,
            Style::LineDots => {
                chart.draw_series(LineSeries::new(pts.clone(), line))?;
                chart.draw_series(
                    pts.into_iter()
                        .map(move |q| Circle::new(q, 4, c.filled()).into_dyn()),
                )?
            }
        };
        if first && labels && !s.name.is_empty() {
            let style = s.style;
            anno.label(s.name.clone())
                .legend(move |(x, y)| match style {
                    Style::Dots => Circle::new((x + 10, y), 5, c.filled()).into_dyn(),
                    Style::Crosses => Cross::new((x + 10, y), 6, c.stroke_width(3)).into_dyn(),
                    Style::Dashed => plotters::element::DashedPathElement::new(
                        vec![(x, y), (x + 22, y)],
                        6,
                        4,
                        line,
                    )
                    .into_dyn(),
                    _ => PathElement::new(vec![(x, y), (x + 21, y)], line).into_dyn(),
                });
        }
        first = false;
    }
    Ok(())
}

fn legend<'a, DB: DrawingBackend + 'a, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    p: &Panel,
    labels: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    CT: CoordTranslate,
{
    let any =
        p.series.iter().any(|s| !s.name.is_empty()) || p.bands.iter().any(|b| !b.name.is_empty());
    if labels && any {
        chart
            .configure_series_labels()
            .position(p.legend.clone())
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

fn draw_figure<DB: DrawingBackend>(backend: DB, fig: &Figure, labels: bool) -> DrawResult {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let root = backend.into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let body = if labels {
        root.titled(&fig.title, ("sans-serif", 24)).map_err(e)?
    } else {
        root.clone()
    };
    let cols = fig.cols.max(1);
    let rows = fig.panels.len().div_ceil(cols).max(1);
    let areas = body.split_evenly((rows, cols));
    for (p, a) in fig.panels.iter().zip(&areas) {
        draw_panel(a, p, labels)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// Write `fig` as `STEM.svg` and `STEM.png` in `dir`.
pub fn write(dir: &Path, stem: &str, fig: &Figure) -> anyhow::Result<()> {
    let svg_path = dir.join(format!("{stem}.svg"));
    let mut text = String::new();
    let labelled = draw_figure(SVGBackend::with_string(&mut text, fig.size), fig, true);
    if let Err(e) = labelled {
        eprintln!("note: no usable font for labels ({e}); drawing {stem} without text");
        text.clear();
        draw_figure(SVGBackend::with_string(&mut text, fig.size), fig, false)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("cannot draw {}", svg_path.display()))?;
    }
    pcm_core::fsio::write_atomic(&svg_path, |w| w.write_all(text.as_bytes()))
        .with_context(|| format!("cannot write {}", svg_path.display()))?;

    let png_path = dir.join(format!("{stem}.png"));
    crate::paths::write_png_atomic(&png_path, |tmp| {
        if draw_figure(BitMapBackend::new(tmp, fig.size), fig, true).is_err() {
            draw_figure(BitMapBackend::new(tmp, fig.size), fig, false)
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("cannot draw {}", png_path.display()))?;
        }
        Ok(())
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::clip_y;

    #[test]
    fn clipping_splits_where_the_line_leaves_the_range() {
        let parts = clip_y(&[(0.0, 0.0), (1.0, 10.0), (2.0, 0.0)], -1.0, 1.0);
        assert_eq!(parts.len(), 2);
        let close = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-12 && a.1 == b.1;
        assert!(close(parts[0][1], (0.1, 1.0)), "{parts:?}");
        assert!(close(parts[1][0], (1.9, 1.0)), "{parts:?}");
        let all = clip_y(&[(0.0, 0.0), (1.0, 0.5)], -1.0, 1.0);
        assert_eq!(all, vec![vec![(0.0, 0.0), (1.0, 0.5)]]);
        // Straight through the band from above to below.
        let through = clip_y(&[(0.0, 5.0), (1.0, -5.0)], -1.0, 1.0);
        assert_eq!(through.len(), 1);
        assert_eq!(through[0].len(), 2);
    }
}
