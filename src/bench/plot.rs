//! PNG scatter plots of the sweep: cost against error, one point per setting,
//! each series' Pareto front ringed and joined. Drawn with `plotters`' bitmap
//! backend only; text (title, axes, legend) needs a TrueType font, which is
//! looked up at run time (`RELUME_PLOT_FONT` or the usual DejaVu/Liberation
//! paths) so nothing links fontconfig or freetype. Without a font the plot is
//! drawn without text and the Markdown next to it carries the labels.
//!
//! [`pareto_svg`] writes an SVG instead (text drawn by the viewer, so no font
//! is needed here): panels side by side, each with its labelled points, the
//! Pareto front ringed and joined, fixed reference points drawn apart and a
//! target corner, for the README.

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

/// A labelled point of an SVG panel.
#[derive(Clone, Debug)]
pub struct Labelled {
    pub label: String,
    pub x: f64,
    pub y: f64,
}

/// One panel of [`pareto_svg`]: measured points (their Pareto front marked),
/// reference points measured elsewhere (not on the front, drawn as
/// diamonds) and an optional target corner (x ≤ tx and y ≤ ty).
#[derive(Clone, Debug)]
pub struct Panel {
    pub title: String,
    pub points: Vec<Labelled>,
    pub references: Vec<Labelled>,
    pub target: Option<(f64, f64)>,
}

/// Escapes text for SVG.
fn xml(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// About `n` round tick values covering [lo, hi].
fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// The SVG of `panels` side by side (linear axes): every point a dot with
/// its label, the front (by [`pareto::front_in_order`], smaller x and y
/// better) ringed and joined, references as hollow diamonds with their
/// labels, the target as dashed lines. Non-finite points are left out.
pub fn pareto_svg_text(title: &str, x_desc: &str, y_desc: &str, panels: &[Panel]) -> String {
    const W: f64 = 560.0;
    const H: f64 = 440.0;
    // margins: left, right, top, bottom
    const L: f64 = 64.0;
    const R: f64 = 20.0;
    const T: f64 = 56.0;
    const B: f64 = 56.0;
    let total_w = W * panels.len().max(1) as f64;
    let mut s = String::new();
    use std::fmt::Write as _;
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{total_w}" height="{h}" viewBox="0 0 {total_w} {h}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="white"/>
<text x="{cx}" y="22" text-anchor="middle" font-size="16">{t}</text>
"#,
        h = H + 20.0,
        cx = total_w / 2.0,
        t = xml(title)
    );
    for (i, p) in panels.iter().enumerate() {
        let ox = W * i as f64;
        let finite = |q: &&Labelled| q.x.is_finite() && q.y.is_finite();
        let all: Vec<&Labelled> = p.points.iter().chain(&p.references).filter(finite).collect();
        let mut xs: Vec<f64> = all.iter().map(|q| q.x).collect();
        let mut ys: Vec<f64> = all.iter().map(|q| q.y).collect();
        if let Some((tx, ty)) = p.target {
            xs.push(tx);
            ys.push(ty);
        }
        let x_hi = xs.iter().copied().fold(0.0f64, f64::max) * 1.1 + 1e-9;
        let (y_lo, y_hi) = ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
            (a.min(y), b.max(y))
        });
        let (y_lo, y_hi) = if y_lo.is_finite() {
            (y_lo, y_hi)
        } else {
            (0.0, 1.0)
        };
        let pad = ((y_hi - y_lo) * 0.08).max(0.05);
        let (y_lo, y_hi) = (y_lo - pad, y_hi + pad);
        let px = |x: f64| ox + L + (x / x_hi) * (W - L - R);
        let py = |y: f64| T + (1.0 - (y - y_lo) / (y_hi - y_lo)) * (H - T - B);
        let _ = write!(
            s,
            r##"<g>
<text x="{cx}" y="44" text-anchor="middle" font-size="14">{t}</text>
<rect x="{x0}" y="{T}" width="{w}" height="{h}" fill="none" stroke="#444"/>
"##,
            cx = ox + L + (W - L - R) / 2.0,
            t = xml(&p.title),
            x0 = ox + L,
            w = W - L - R,
            h = H - T - B
        );
        for t in nice_ticks(0.0, x_hi, 6) {
            let _ = writeln!(
                s,
                r##"<line x1="{x:.1}" y1="{T}" x2="{x:.1}" y2="{yb}" stroke="#eee"/><text x="{x:.1}" y="{yl}" text-anchor="middle">{v}</text>"##,
                x = px(t),
                yb = H - B,
                yl = H - B + 16.0,
                v = tick(t)
            );
        }
        for t in nice_ticks(y_lo, y_hi, 6) {
            let _ = writeln!(
                s,
                r##"<line x1="{x0}" y1="{y:.1}" x2="{x1}" y2="{y:.1}" stroke="#eee"/><text x="{xl}" y="{yt:.1}" text-anchor="end">{v}</text>"##,
                x0 = ox + L,
                x1 = ox + W - R,
                y = py(t),
                xl = ox + L - 6.0,
                yt = py(t) + 4.0,
                v = tick(t)
            );
        }
        let _ = writeln!(
            s,
            r#"<text x="{cx}" y="{y}" text-anchor="middle">{xd}</text><text transform="translate({xt},{cy}) rotate(-90)" text-anchor="middle">{yd}</text>"#,
            cx = ox + L + (W - L - R) / 2.0,
            y = H - B + 36.0,
            xd = xml(x_desc),
            xt = ox + 18.0,
            cy = T + (H - T - B) / 2.0,
            yd = xml(y_desc)
        );
        if let Some((tx, ty)) = p.target {
            let _ = writeln!(
                s,
                r##"<polygon points="{x0},{y:.1} {x:.1},{y:.1} {x:.1},{yb} {x0},{yb}" fill="#2ca02c" fill-opacity="0.08" stroke="none"/><polyline points="{x0},{y:.1} {x:.1},{y:.1} {x:.1},{yb}" fill="none" stroke="#2ca02c" stroke-dasharray="5,4"/><text x="{xl}" y="{yt:.1}" fill="#2ca02c">target: ≤ {txs} at ≤ {tys}</text>"##,
                x0 = ox + L,
                x = px(tx),
                y = py(ty),
                yb = H - B,
                xl = ox + L + 4.0,
                yt = py(ty) - 4.0,
                txs = tick(tx),
                tys = tick(ty)
            );
        }
        let points: Vec<&Labelled> = p.points.iter().filter(finite).collect();
        let coords: Vec<(f64, f64)> = points.iter().map(|q| (q.x, q.y)).collect();
        let front = pareto::front_in_order(&coords);
        if front.len() > 1 {
            let line: Vec<String> = front
                .iter()
                .map(|&i| format!("{:.1},{:.1}", px(coords[i].0), py(coords[i].1)))
                .collect();
            let _ = writeln!(
                s,
                r##"<polyline class="front" points="{}" fill="none" stroke="#1f77b4" stroke-width="2"/>"##,
                line.join(" ")
            );
        }
        for &i in &front {
            let _ = writeln!(
                s,
                r##"<circle class="front" cx="{:.1}" cy="{:.1}" r="8" fill="none" stroke="#1f77b4" stroke-width="2"/>"##,
                px(coords[i].0),
                py(coords[i].1)
            );
        }
        // a label runs to the right of its point, or to the left when the
        // point is near the plot's right edge, so it stays inside the panel
        let side = |x: f64, room: f64| {
            if x + room <= ox + W - R {
                (x + 10.0, "start")
            } else {
                (x - 10.0, "end")
            }
        };
        for q in &points {
            let (x, y) = (px(q.x), py(q.y));
            let (lx, anchor) = side(x, 90.0);
            let _ = writeln!(
                s,
                r##"<circle class="point" cx="{x:.1}" cy="{y:.1}" r="4" fill="#1f77b4"/><text x="{lx:.1}" y="{ly:.1}" font-size="11" text-anchor="{anchor}">{l}</text>"##,
                ly = y - 6.0,
                l = xml(&q.label)
            );
        }
        for q in p.references.iter().filter(finite) {
            let (x, y) = (px(q.x), py(q.y));
            // below the point (clear of the ring of a front point beside it),
            // to its right when the label's width (~5.6 px a character at
            // 11 px) fits before the panel's edge
            let (lx, anchor) = side(x, 5.6 * q.label.chars().count() as f64 + 12.0);
            let ly = (y + 26.0).min(H - B - 4.0);
            let _ = writeln!(
                s,
                r##"<polygon class="reference" points="{:.1},{:.1} {:.1},{:.1} {:.1},{:.1} {:.1},{:.1}" fill="white" stroke="#d62728" stroke-width="2"/><text x="{lx:.1}" y="{ly:.1}" font-size="11" fill="#d62728" text-anchor="{anchor}">{}</text>"##,
                x,
                y - 7.0,
                x + 7.0,
                y,
                x,
                y + 7.0,
                x - 7.0,
                y,
                xml(&q.label)
            );
        }
        s.push_str("</g>\n");
    }
    s.push_str("</svg>\n");
    s
}

/// Writes [`pareto_svg_text`] to `path`.
pub fn pareto_svg(path: &Path, title: &str, x_desc: &str, y_desc: &str, panels: &[Panel]) -> Result<()> {
    std::fs::write(path, pareto_svg_text(title, x_desc, y_desc, panels))
        .map_err(|e| anyhow!("writing {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_svg_marks_the_front_and_the_references() {
        let at = |label: &str, x: f64, y: f64| Labelled {
            label: label.into(),
            x,
            y,
        };
        let panel = Panel {
            title: "bumps <1024²>".into(),
            // (1, 5) (2, 3) (4, 1) are the front; (3, 4) is beaten by (2, 3)
            points: vec![
                at("a", 3.0, 4.0),
                at("b", 1.0, 5.0),
                at("c", 2.0, 3.0),
                at("d", 4.0, 1.0),
            ],
            references: vec![at("relight-cli (measured elsewhere)", 0.5, 0.5)],
            target: Some((0.5, 4.0)),
        };
        let svg = pareto_svg_text("t", "x", "y", &[panel.clone(), panel]);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches(r#"<circle class="front""#).count(), 2 * 3);
        assert_eq!(svg.matches(r#"<circle class="point""#).count(), 2 * 4);
        assert_eq!(svg.matches(r#"<polygon class="reference""#).count(), 2);
        // the reference does not join the front although it beats every point
        assert_eq!(svg.matches(r#"<polyline class="front""#).count(), 2);
        assert!(svg.contains("relight-cli (measured elsewhere)"));
        assert!(svg.contains("bumps &lt;1024²&gt;"));
        assert!(svg.contains("target: ≤ 0.5 at ≤ 4"));
        // the rightmost point's label runs left, inside the panel; the others right
        assert!(svg.contains(r#"text-anchor="end">d</text>"#), "{svg}");
        assert!(svg.contains(r#"text-anchor="start">b</text>"#), "{svg}");
    }

    #[test]
    fn nice_ticks_are_round_and_inside() {
        let t = nice_ticks(0.0, 1.0, 5);
        let want = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0];
        assert_eq!(t.len(), want.len());
        assert!(t.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12), "{t:?}");
        let t = nice_ticks(4.3, 5.6, 6);
        assert!(
            t.iter().all(|&v| (4.3..=5.6).contains(&v)) && t.len() >= 3,
            "{t:?}"
        );
    }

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
