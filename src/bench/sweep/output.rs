//! The sweep's written results: the CSV, the Pareto grouping and the Markdown
//! report.

use super::*;

/// The CSV columns, in order.
pub const CSV_COLUMNS: [&str; 20] = [
    "section",
    "scene",
    "size",
    "lights",
    "setting",
    "time_s",
    "floor",
    "floor_s",
    "ratio",
    "bytes_per_texel",
    "rmse",
    "psnr_db",
    "train_rmse",
    "condition",
    "rank",
    "truth_rmse",
    "reps",
    "pareto",
    "normal_mean_deg",
    "normal_p95_deg",
];

fn csv_number(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:.6e}")
    }
}

/// The rows as CSV (header first). Settings contain no commas; they are
/// quoted anyway so the file stays valid if one ever does.
pub fn csv(rows: &[Row]) -> String {
    let mut s = CSV_COLUMNS.join(",") + "\n";
    for r in rows {
        let fields = [
            r.section.to_string(),
            r.scene.clone(),
            r.size.to_string(),
            r.lights.to_string(),
            format!("\"{}\"", r.setting.replace('"', "\"\"")),
            csv_number(r.time_s),
            r.floor.to_string(),
            csv_number(r.floor_s),
            csv_number(r.ratio),
            csv_number(r.bytes_per_texel),
            csv_number(r.rmse),
            csv_number(r.psnr_db),
            csv_number(r.train_rmse),
            csv_number(r.condition),
            csv_number(r.rank),
            csv_number(r.truth_rmse),
            r.reps.to_string(),
            r.pareto.to_string(),
            csv_number(r.normal_mean_deg),
            csv_number(r.normal_p95_deg),
        ];
        s += &fields.join(",");
        s.push('\n');
    }
    s
}

/// Which rows compete with each other, and on what cost: fit rows of one
/// scene and size on fit time, storage rows on bytes per texel, serve rows on
/// tile time, each against `rmse`. Mip and stability rows have no front.
fn cost_of(r: &Row) -> Option<(String, f64)> {
    match r.section {
        "fit" => Some((format!("fit {} {}", r.scene, r.size), r.time_s)),
        "storage" => Some((format!("storage {}", r.scene), r.bytes_per_texel)),
        "serve" => Some(("serve".into(), r.time_s)),
        _ => None,
    }
}

/// Sets `pareto` on every row that is on the front of its group (see [`cost_of`]).
pub fn pareto_groups(rows: &mut [Row]) {
    let mut groups: Vec<String> = rows.iter().filter_map(|r| cost_of(r).map(|c| c.0)).collect();
    groups.sort();
    groups.dedup();
    for g in groups {
        let idx: Vec<usize> = (0..rows.len())
            .filter(|&i| cost_of(&rows[i]).is_some_and(|c| c.0 == g))
            .collect();
        let pts: Vec<(f64, f64)> = idx
            .iter()
            .map(|&i| (cost_of(&rows[i]).expect("in a group").1, rows[i].rmse))
            .collect();
        for (&i, on) in idx.iter().zip(pareto::front(&pts)) {
            rows[i].pareto = on;
        }
    }
}

fn fmt_num(v: f64, digits: usize) -> String {
    if v.is_nan() {
        "–".into()
    } else if v.is_infinite() {
        "∞".into()
    } else {
        format!("{v:.digits$}")
    }
}

fn fmt_time(s: f64) -> String {
    if s.is_nan() {
        "–".into()
    } else if s < 0.01 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{s:.3} s")
    }
}

fn star(r: &Row) -> &'static str {
    if r.pareto {
        " ★"
    } else {
        ""
    }
}

/// The report as Markdown: the machine, then one table per section. ★ marks
/// the Pareto front of each group.
pub fn markdown(rep: &SweepReport) -> String {
    let rows = &rep.rows;
    let reps = rows
        .iter()
        .filter(|r| r.section == "fit")
        .map(|r| r.reps)
        .max()
        .unwrap_or(0);
    let mut s = format!(
        "Machine: {}. Sweep wall time {:.0} s. Times are medians of {reps} runs (serve: of {} runs); \
         every ratio is against the floor measured in the same run. Errors are RMSE in 8-bit units \
         (values clamped to [0, 1] as 8-bit output is), PSNR for a peak of 255. ★ = on the Pareto front \
         of its group (fit: per scene and size, on fit time; storage: on bytes; serve: on time).\n\n",
        rep.machine,
        rep.wall_s,
        rows.iter()
            .filter(|r| r.section == "serve")
            .map(|r| r.reps)
            .max()
            .unwrap_or(0),
    );
    s += "### Fit\n\nHeld-out: lights not in the capture, relit from the quantised level 0 and compared \
          with the analytic render in the encoded output space. Training RMSE is the fit's own, in its \
          value space. Captures are 8-bit PNG with an ambient photo.\n\n\
          | scene | size | lights | setting | fit wall | decode-only | ratio | held-out RMSE | PSNR dB | training RMSE |\n\
          |---|---|---|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "fit") {
        let _ = writeln!(
            s,
            "| {} | {}² | {} | {}{} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.size,
            r.lights,
            r.setting,
            star(r),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2),
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1),
            fmt_num(r.train_rmse, 3)
        );
    }
    s += "\n### Storage\n\nLevel 0 of the reference fit (bumps, mode fit, encoded) cut into 256² tiles \
          (border 1, colour and coefficient groups). Compression is lossless: the error is what \
          quantisation adds, relit against the float fit at held-out lights. Floor: one zstd-1 pass \
          over the level's raw codes. The `max_error=` and `storage=v1` rows are whole archives \
          (every level, every stored plane) of bumps and slippery under the 40 spread lights (the sweep's reference lights), \
          version 1 against the error budget E (docs/FORMAT.md §5.3); their RMSE is added \
          against the float fit, plotted against held-out RMSE on the truth in \
          storage_pareto.svg with relight-cli's points (measured elsewhere). \
          ★: on the Pareto front of its scene.\n\n\
          | scene | setting | bytes/texel | encode | floor | ratio | RMSE added | PSNR dB |\n|---|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "storage") {
        let _ = writeln!(
            s,
            "| {} | {}{} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.setting,
            star(r),
            fmt_num(r.bytes_per_texel, 3),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 1),
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1)
        );
    }
    s += "\n### Mip\n\nRelit level L against level 0 relit and block-averaged (`pyramid::mip_error`, \
          held-out lights). Time: building the whole pyramid; floor: the naive pyramid.\n\n\
          | scene | setting | RMSE | PSNR dB | pyramid build | naive build | ratio |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "mip") {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.setting,
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2)
        );
    }
    s += "\n### Serving\n\nOne relit tile from the 8-bit reference texture at a held-out light: \
          evaluate (`model::relight`) and encode; floor: encoding the same relit tile alone. Error: the \
          decoded output against the float evaluator (`relight_float`), i.e. quantisation plus format.\n\n\
          | setting | relight + encode | encode-only | ratio | bytes/pixel | RMSE added | PSNR dB |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "serve") {
        let _ = writeln!(
            s,
            "| {}{} | {} | {} | {} | {} | {} | {} |",
            r.setting,
            star(r),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2),
            fmt_num(r.bytes_per_texel, 3),
            fmt_num(r.rmse, 3),
            fmt_num(r.psnr_db, 1)
        );
    }
    s += "\n### Numerical stability\n\nFloat (unquantised) Lambert capture, which is exactly colour × \
          shading, fitted in f32 (`fit_images`) and by an independent f64 per-texel least squares \
          (nalgebra SVD, same relative tolerance). f32 vs f64: held-out RMSE between the two \
          (8-bit units); vs truth: the f32 fit against the analytic render, which shows what \
          the light set itself costs (a biquadratic cannot fit Lambert exactly).\n\n\
          | light set | lights | condition number | rank | f32 vs f64 RMSE | vs truth RMSE | training RMSE |\n|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "stability") {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.2e} | {} | {} |",
            r.setting.trim_start_matches("family="),
            r.lights,
            if r.condition.is_finite() {
                format!("{:.3e}", r.condition)
            } else {
                fmt_num(r.condition, 0)
            },
            fmt_num(r.rank, 0),
            r.rmse,
            fmt_num(r.truth_rmse, 3),
            fmt_num(r.train_rmse, 3)
        );
    }
    s += "\n### Normals\n\nAngle to the scene's analytic normals, per texel of level 0 (mean and 95th \
          percentile, degrees). capture: the fit's photometric stereo (robust passes included) as \
          the archive stores it, 8-bit nx, ny codes; time: the fit with normals, floor: the same fit \
          without. coefficients: the normals of the 8-bit coefficient maps (`model::normals`, served \
          for textures without stored normals); time: deriving them, floor: one relight of the same \
          maps.\n\n\
          | scene | size | lights | source | mean ° | p95 ° | time | floor | ratio |\n|---|---|---|---|---|---|---|---|---|\n";
    for r in rows.iter().filter(|r| r.section == "normals") {
        let _ = writeln!(
            s,
            "| {} | {}² | {} | {} | {} | {} | {} | {} | {} |",
            r.scene,
            r.size,
            r.lights,
            r.setting
                .trim_start_matches("source=")
                .trim_end_matches(" bits=8"),
            fmt_num(r.normal_mean_deg, 3),
            fmt_num(r.normal_p95_deg, 2),
            fmt_time(r.time_s),
            fmt_time(r.floor_s),
            fmt_num(r.ratio, 2)
        );
    }
    if !rep.plots.is_empty() {
        s += "\n### Plots\n\n";
        for p in &rep.plots {
            let _ = writeln!(s, "![{p}]({p})");
        }
    }
    if rows
        .iter()
        .any(|r| r.section == "storage" && r.setting.starts_with("max_error="))
    {
        let _ = writeln!(s, "![{0}]({0})", super::storage::PARETO_SVG);
    }
    s
}
