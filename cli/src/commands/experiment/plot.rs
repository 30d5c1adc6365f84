//! The figure of an experiment, like the paper's: mean integrated outcome g of each method's
//! recommendation against evaluations, with its 95% confidence band, one colour per method.
//! A second figure shows what a mean hides: every repetition's final g, per method, with the
//! median — the tails of push4 and rover4 are the story there.
//! Drawn with plotters into a PNG; the font is compiled in, so no system fonts are needed.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::anyhow;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::summary::Curve;

/// DejaVu Sans (Bitstream Vera licence, `cli/assets/DejaVuSans.LICENSE`).
const FONT: &[u8] = include_bytes!("../../../assets/DejaVuSans.ttf");

/// Colour-blind-safe Okabe–Ito colours, so methods stay apart in print and on screen.
const COLOURS: [RGBColor; 7] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 0, 0),
];

/// Registers the embedded font once per process.
fn register_font() -> anyhow::Result<()> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
                .map_err(|_| "the embedded DejaVu Sans font does not parse".to_string())
        })
        .clone()
        .map_err(|message| anyhow!(message))
}

/// The y range covering every mean and band, with a margin.
fn y_range(curves: &[Curve]) -> (f64, f64) {
    let (mut low, mut high) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, estimate) in curves.iter().flat_map(|curve| &curve.points) {
        let half = if estimate.half_width.is_finite() { estimate.half_width } else { 0.0 };
        low = low.min(estimate.mean - half);
        high = high.max(estimate.mean + half);
    }
    if !(low.is_finite() && high.is_finite()) {
        return (0.0, 1.0);
    }
    let margin = ((high - low) * 0.05).max(1e-9 * high.abs().max(1.0));
    (low - margin, high + margin)
}

/// What both figures set on their axes.
struct Axes<'a> {
    title: &'a str,
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    x_desc: &'a str,
    y_desc: &'a str,
    x_label: &'a dyn Fn(&f64) -> String,
    /// Fixed x tick count and no vertical grid (category columns); `None` = plotters' choice.
    x_ticks: Option<usize>,
}

/// A chart with linear f64 axes on a PNG.
type Chart<'a, 'b> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
/// What drawing on a PNG can fail with.
type DrawError<'b> = DrawingAreaErrorKind<<BitMapBackend<'b> as DrawingBackend>::ErrorType>;

/// A chart on `root` in the house style (caption, margins, light grid, DejaVu labels).
fn chart_with_axes<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    axes: &Axes<'_>,
) -> Result<Chart<'a, 'b>, DrawError<'b>> {
    let mut chart = ChartBuilder::on(root)
        .caption(axes.title, ("sans-serif", 24))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(axes.x.clone(), axes.y.clone())?;
    let mut mesh = chart.configure_mesh();
    if let Some(ticks) = axes.x_ticks {
        mesh.disable_x_mesh().x_labels(ticks);
    }
    mesh.x_label_formatter(axes.x_label)
        .x_desc(axes.x_desc)
        .light_line_style(RGBColor(235, 235, 235))
        .y_desc(axes.y_desc)
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    Ok(chart)
}

/// Draws `curves` to `path` (PNG, 1000 × 640). `title` names the problem and settings; the
/// legend goes where curves that improve leave room: bottom right when higher is better.
pub fn draw(
    path: &Path,
    title: &str,
    y_label: &str,
    higher_is_better: bool,
    curves: &[Curve],
) -> anyhow::Result<()> {
    register_font()?;
    let plot_error = |error: &dyn std::fmt::Display| anyhow!("drawing {}: {error}", path.display());
    let x_max = curves.iter().flat_map(|c| c.points.last()).map(|(e, _)| *e).max().unwrap_or(1).max(1) as f64;
    let (y_low, y_high) = y_range(curves);
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(&e))?;
    let axes = Axes {
        title,
        x: 0.0..x_max,
        y: y_low..y_high,
        x_desc: "evaluations after the initial design",
        y_desc: y_label,
        x_label: &|x| format!("{x:.0}"),
        x_ticks: None,
    };
    let mut chart = chart_with_axes(&root, &axes).map_err(|e| plot_error(&e))?;
    for (index, curve) in curves.iter().enumerate() {
        let colour = COLOURS[index % COLOURS.len()];
        let band: Vec<(f64, f64)> = curve
            .points
            .iter()
            .map(|(e, g)| (*e as f64, g.mean + g.half_width))
            .chain(curve.points.iter().rev().map(|(e, g)| (*e as f64, g.mean - g.half_width)))
            .filter(|(_, y)| y.is_finite())
            .collect();
        if band.len() == 2 * curve.points.len() && !band.is_empty() {
            chart
                .draw_series(std::iter::once(Polygon::new(band, colour.mix(0.18).filled())))
                .map_err(|e| plot_error(&e))?;
        }
        let line: Vec<(f64, f64)> = curve.points.iter().map(|(e, g)| (*e as f64, g.mean)).collect();
        chart
            .draw_series(LineSeries::new(line, colour.stroke_width(3)))
            .map_err(|e| plot_error(&e))?
            .label(format!("{} (n = {})", curve.method, curve.wall_seconds.n))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(if higher_is_better {
            SeriesLabelPosition::LowerRight
        } else {
            SeriesLabelPosition::UpperRight
        })
        .draw()
        .map_err(|e| plot_error(&e))?;
    root.present().map_err(|e| plot_error(&e))?;
    Ok(())
}

/// One method's final g, one value per repetition (for [`draw_finals`]).
pub struct Finals {
    /// The method.
    pub method: String,
    /// Final g of each repetition.
    pub values: Vec<f64>,
}

/// The median of `values` (NaN when empty).
fn median(values: &[f64]) -> f64 {
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    match sorted.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => sorted[n / 2],
        n => 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]),
    }
}

/// Draws every repetition's final g as a dot in its method's column (spread sideways by a
/// fixed golden-ratio sequence so equal values stay visible), with a black bar at the
/// median, to `path` (PNG, 1000 × 640).
pub fn draw_finals(path: &Path, title: &str, y_label: &str, finals: &[Finals]) -> anyhow::Result<()> {
    register_font()?;
    let plot_error = |error: &dyn std::fmt::Display| anyhow!("drawing {}: {error}", path.display());
    let values = finals.iter().flat_map(|f| &f.values).copied().filter(|v| v.is_finite());
    let (low, high) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| (l.min(v), h.max(v)));
    let (low, high) = if low.is_finite() { (low, high) } else { (0.0, 1.0) };
    let margin = ((high - low) * 0.05).max(1e-9 * high.abs().max(1.0));
    let root = BitMapBackend::new(path, (1000, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(&e))?;
    let columns = finals.len().max(1) as f64;
    let names: Vec<String> = finals.iter().map(|f| f.method.clone()).collect();
    let label = move |x: &f64| {
        let index = x.round();
        if (x - index).abs() < 1e-6 && index >= 0.0 {
            names.get(index as usize).cloned().unwrap_or_default()
        } else {
            String::new()
        }
    };
    let axes = Axes {
        title,
        x: -0.5..columns - 0.5,
        y: (low - margin)..(high + margin),
        x_desc: "method (one dot per repetition; bar = median)",
        y_desc: y_label,
        x_label: &label,
        x_ticks: Some(finals.len().max(1) * 2 + 1),
    };
    let mut chart = chart_with_axes(&root, &axes).map_err(|e| plot_error(&e))?;
    for (index, method) in finals.iter().enumerate() {
        let colour = COLOURS[index % COLOURS.len()];
        let centre = index as f64;
        let dots = method.values.iter().enumerate().filter(|(_, v)| v.is_finite()).map(|(rep, value)| {
            let spread = ((rep as f64 + 1.0) * 0.618_033_988_75).fract() - 0.5;
            Circle::new((centre + 0.5 * spread, *value), 5, colour.mix(0.75).filled())
        });
        chart.draw_series(dots).map_err(|e| plot_error(&e))?;
        let middle = median(&method.values);
        if middle.is_finite() {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(centre - 0.32, middle), (centre + 0.32, middle)],
                    BLACK.stroke_width(3),
                )))
                .map_err(|e| plot_error(&e))?;
        }
    }
    root.present().map_err(|e| plot_error(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::experiment::summary::Estimate;

    #[test]
    fn a_plot_is_a_png_of_the_stated_size() {
        let curve = |method: &str, offset: f64| Curve {
            method: method.into(),
            points: (0..=4)
                .map(|i| (i * 5, Estimate { n: 3, mean: offset - i as f64, half_width: 0.5 }))
                .collect(),
            wall_seconds: Estimate::of(&[1.0, 2.0, 3.0]),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.png");
        draw(&path, "test — σ = 0.02", "g", false, &[curve("bo", 10.0), curve("ubo", 12.0)]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: width and height, big-endian, at bytes 16..24.
        assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 1000);
        assert_eq!(u32::from_be_bytes(bytes[20..24].try_into().unwrap()), 640);
    }

    #[test]
    fn the_finals_plot_is_a_png_and_the_median_is_the_middle_value() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("finals.png");
        let finals = [
            Finals { method: "bo".into(), values: vec![0.3, 0.25, 4.5] },
            Finals { method: "ubo-boltz".into(), values: vec![0.28, f64::NAN] },
            Finals { method: "empty".into(), values: vec![] },
        ];
        draw_finals(&path, "test — final g", "g", &finals).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(u32::from_be_bytes(bytes[16..20].try_into().unwrap()), 1000);
    }

    #[test]
    fn the_y_range_covers_every_band() {
        let curve = Curve {
            method: "m".into(),
            points: vec![
                (0, Estimate { n: 2, mean: 1.0, half_width: 0.5 }),
                (5, Estimate { n: 1, mean: 3.0, half_width: f64::NAN }),
            ],
            wall_seconds: Estimate::of(&[1.0]),
        };
        let (low, high) = y_range(&[curve]);
        assert!(low < 0.5 && high > 3.0 && high < 3.2, "{low} {high}");
    }
}
