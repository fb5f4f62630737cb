//! PNG scatter plots of the sweep: cost against error, one point per setting,
//! each series' Pareto front ringed and joined. Drawn with `plotters`' bitmap
//! backend only; text (title, axes, legend) needs a TrueType font, which is
//! looked up at run time (`RELUME_PLOT_FONT` or the usual DejaVu/Liberation
//! paths) so nothing links fontconfig or freetype. Without a font the plot is
//! drawn without text and the Markdown next to it carries the labels.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use super::pareto;

/// One series: a name for the legend and its (x, y) points.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Fonts tried when `RELUME_PLOT_FONT` is unset.
const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a sans-serif font with plotters once; whether text can be drawn.
pub fn font_available() -> bool {
    static FOUND: OnceLock<bool> = OnceLock::new();
    *FOUND.get_or_init(|| {
        let from_env = std::env::var("RELUME_PLOT_FONT").ok();
        let candidates = from_env.iter().map(String::as_str).chain(FONT_PATHS);
        for path in candidates {
            if let Ok(bytes) = std::fs::read(path) {
                // plotters keeps fonts for the life of the process.
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// The log-axis range covering `v` (positive values only), padded a little.
fn log_range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v
        .filter(|x| x.is_finite() && *x > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
    if !lo.is_finite() {
        return (0.1, 10.0);
    }
    let (lo, hi) = if hi / lo < 1.5 {
        (lo / 1.5, hi * 1.5)
    } else {
        (lo, hi)
    };
    (lo / 1.2, hi * 1.2)
}

/// An axis label: three significant digits at most, no float noise
/// (0.30000000000000004 is "0.3").
fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    if v.abs() < 0.01 || v.abs() >= 1e5 {
        return format!("{v:.1e}");
    }
    let digits = (2 - v.abs().log10().floor() as i32).clamp(0, 4) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Writes a log-log scatter plot of `series` to `path` (PNG, 900×600): every
/// point a dot, each series' Pareto front (smaller x and y better) ringed and
/// joined. Points with a non-positive or non-finite coordinate are left out
/// (the tables still list them).
pub fn scatter(path: &Path, title: &str, x_desc: &str, y_desc: &str, series: &[Series]) -> Result<()> {
    let text = font_available();
    let draw_err = |e: &dyn std::fmt::Display| anyhow!("plotting {}: {e}", path.display());
    let keep = |p: &&(f64, f64)| p.0.is_finite() && p.1.is_finite() && p.0 > 0.0 && p.1 > 0.0;
    let (x0, x1) = log_range(series.iter().flat_map(|s| s.points.iter().map(|p| p.0)));
    let (y0, y1) = log_range(series.iter().flat_map(|s| s.points.iter().map(|p| p.1)));
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if text {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(70);
    }
    let mut chart = builder
        .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
        .map_err(|e| draw_err(&e))?;
    if text {
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 14))
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .draw()
            .map_err(|e| draw_err(&e))?;
    } else {
        chart
            .plotting_area()
            .draw(&Rectangle::new([(x0, y0), (x1, y1)], BLACK))
            .map_err(|e| draw_err(&e))?;
    }
    for (i, s) in series.iter().enumerate() {
        let colour = PALETTE[i % PALETTE.len()];
        let points: Vec<(f64, f64)> = s.points.iter().filter(keep).copied().collect();
        let front: Vec<(f64, f64)> = pareto::front_in_order(&points)
            .into_iter()
            .map(|i| points[i])
            .collect();
        let dots = chart
            .draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled())))
            .map_err(|e| draw_err(&e))?;
        if text {
            dots.label(s.name.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, colour.filled()));
        }
        chart
            .draw_series(LineSeries::new(front.iter().copied(), colour.stroke_width(2)))
            .map_err(|e| draw_err(&e))?;
        chart
            .draw_series(front.iter().map(|&p| Circle::new(p, 9, colour.stroke_width(2))))
            .map_err(|e| draw_err(&e))?;
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| draw_err(&e))?;
    }
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_and_without_valid_points() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        let s = Series {
            name: "a".into(),
            points: vec![(1.0, 2.0), (2.0, 1.0), (3.0, 3.0), (0.0, 1.0), (f64::NAN, 1.0)],
        };
        scatter(&path, "t", "x", "y", &[s]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        scatter(&path, "t", "x", "y", &[]).unwrap();
    }

    #[test]
    fn ticks_have_no_float_noise() {
        assert_eq!(tick(0.30000000000000004), "0.3");
        assert_eq!(tick(20.0), "20");
        assert_eq!(tick(1.25), "1.25");
        assert_eq!(tick(0.001), "1.0e-3");
        assert_eq!(tick(0.0), "0");
    }

    #[test]
    fn log_range_pads_and_ignores_non_positive() {
        let (lo, hi) = log_range([0.0, -1.0, 2.0, 8.0].into_iter());
        assert!(lo < 2.0 && hi > 8.0);
        assert_eq!(log_range(std::iter::empty()), (0.1, 10.0));
    }
}
