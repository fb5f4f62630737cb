//! The sweep's PNG plots, with the Pareto fronts marked.

use super::*;

pub(super) fn write_plots(out: &Path, rows: &[Row]) -> Result<Vec<String>> {
    let mut written = Vec::new();
    let mut sizes: Vec<u32> = rows
        .iter()
        .filter(|r| r.section == "fit")
        .map(|r| r.size)
        .collect();
    sizes.sort();
    sizes.dedup();
    for size in sizes {
        let mut scenes: Vec<&str> = rows
            .iter()
            .filter(|r| r.section == "fit" && r.size == size)
            .map(|r| r.scene.as_str())
            .collect();
        scenes.dedup();
        let series: Vec<Series> = scenes
            .iter()
            .map(|s| Series {
                name: s.to_string(),
                points: rows
                    .iter()
                    .filter(|r| r.section == "fit" && r.size == size && r.scene == *s)
                    .map(|r| (r.time_s, r.rmse))
                    .collect(),
            })
            .collect();
        let name = format!("fit_time_vs_error_{size}.png");
        plot::scatter(
            &out.join(&name),
            &format!("Fit {size}²: wall time vs held-out RMSE"),
            "fit wall time (s)",
            "held-out RMSE (8-bit units)",
            &series,
        )?;
        written.push(name);
    }
    let section_series = |section: &str, x: fn(&Row) -> f64| -> Vec<Series> {
        vec![Series {
            name: section.to_string(),
            points: rows
                .iter()
                .filter(|r| r.section == section)
                .map(|r| (x(r), r.rmse))
                .collect(),
        }]
    };
    // (file, section, title, x axis, x of a row)
    type PlotSpec = (
        &'static str,
        &'static str,
        &'static str,
        &'static str,
        fn(&Row) -> f64,
    );
    let specs: [PlotSpec; 3] = [
        (
            "storage_bytes_vs_error.png",
            "storage",
            "Storage: bytes per texel vs error added (relit vs float fit)",
            "bytes per texel (level 0 tiles)",
            |r| r.bytes_per_texel,
        ),
        (
            "storage_time_vs_bytes.png",
            "storage",
            "Storage: encode time vs bytes per texel",
            "encode time (s)",
            |r| r.time_s,
        ),
        (
            "serve_time_vs_error.png",
            "serve",
            "Serving: relit tile time vs error added (vs float evaluator)",
            "relight + encode time (s)",
            |r| r.time_s,
        ),
    ];
    for (name, section, title, x_desc, x) in specs {
        let mut series = section_series(section, x);
        let y_desc = if name == "storage_time_vs_bytes.png" {
            // Time against bytes: the trade the zstd level makes.
            for (p, r) in series[0]
                .points
                .iter_mut()
                .zip(rows.iter().filter(|r| r.section == section))
            {
                p.1 = r.bytes_per_texel;
            }
            "bytes per texel"
        } else {
            "RMSE added (8-bit units)"
        };
        plot::scatter(&out.join(name), title, x_desc, y_desc, &series)?;
        written.push(name.to_string());
    }
    Ok(written)
}
