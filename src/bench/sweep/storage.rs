//! The storage section: bits × zstd level × prediction filters, bytes per
//! texel of level 0's tiles against the error quantisation adds; and the
//! error budget (docs/FORMAT.md §5.3): whole archives, version 1 against
//! version 2 at budgets [`BUDGETS`], bytes per texel of every level against
//! held-out RMSE, with encode and decode throughput ([`budget_rows`]).

use super::*;

/// Level 0's codes as the bytes a tile stores (little-endian for 16-bit).
fn raw_code_bytes(q: &QuantMaps) -> Vec<u8> {
    let codes = q.color.iter().chain(&q.coef);
    match q.params.bits {
        Bits::B8 => codes.map(|&c| c as u8).collect(),
        Bits::B16 => codes.flat_map(|c| c.to_le_bytes()).collect(),
    }
}

/// Encodes every tile of level 0; total bytes.
fn encode_level(q: &QuantMaps, tile_size: u32, zstd_level: i32, filters: &[Filter]) -> Result<usize> {
    let mut total = 0;
    for ty in 0..tile::tiles_across(q.height, tile_size) {
        for tx in 0..tile::tiles_across(q.width, tile_size) {
            let geom = TileGeometry::for_tile(q.width, q.height, tile_size, 1, tx, ty).expect("tile in grid");
            total += tile::encode_tile_with(q, None, &geom, zstd_level, filters)?.len();
        }
    }
    Ok(total)
}

pub(super) fn storage_section(o: &SweepOptions, r: &Reference, rows: &mut Vec<Row>) -> Result<()> {
    let held = held_out_lights(o.held, SEED, &spread_lights(o.reference_lights));
    let size = r.maps.width;
    let filter_sets: [(&str, &[Filter]); 2] = [
        ("all", &crate::codec::tile::DEFAULT_FILTERS),
        ("gradient", &[Filter::Gradient]),
    ];
    for bits in [Bits::B8, Bits::B16] {
        let q = r.maps.quantise(bits);
        let e = quantisation_error(&r.maps, &q, &held);
        let raw = raw_code_bytes(&q);
        for &level in &o.zstd_levels {
            for (name, filters) in filter_sets {
                let mut floor = Vec::new();
                let mut enc = Vec::new();
                let mut bytes = 0;
                for _ in 0..o.reps.max(1) {
                    let start = Instant::now();
                    std::hint::black_box(zstd::bulk::compress(&raw, 1)?);
                    floor.push(start.elapsed());
                    let start = Instant::now();
                    bytes = encode_level(&q, 256, level, filters)?;
                    enc.push(start.elapsed());
                }
                let mut row = Row::new(
                    "storage",
                    r.scene.name(),
                    size,
                    o.reference_lights,
                    format!("bits={} zstd={level} filters={name}", bits.count()),
                )
                .timed("zstd-1 raw", median(enc), median(floor), o.reps.max(1))
                .error(&e);
                row.bytes_per_texel = bytes as f64 / q.texels() as f64;
                rows.push(row);
            }
        }
    }
    budget_section(o, r, rows)
}

/// Budgets of the error-budget rows (`max_error`, RMSE in 8-bit units).
pub const BUDGETS: [f32; 5] = [0.5, 1.0, 2.0, 4.0, 8.0];

/// A scene of the error-budget rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BudgetScene {
    /// A synth scene, rendered under the [`BUDGET_LIGHTS`] spread lights as 8-bit photos.
    Synth(Scene),
    /// The same with its right half black (empty background).
    HalfEmpty(Scene),
    /// A flat matte surface of one colour: albedo · l_z.
    FlatMatte,
}

impl BudgetScene {
    pub fn name(&self) -> String {
        match self {
            BudgetScene::Synth(s) => s.name().to_string(),
            BudgetScene::HalfEmpty(s) => format!("{}, right half empty", s.name()),
            BudgetScene::FlatMatte => "flat matte".into(),
        }
    }
}

/// One storage setting measured on one scene.
#[derive(Clone, Debug)]
pub struct BudgetRow {
    pub scene: String,
    pub size: u32,
    /// `storage=v1 bits=8` (version 1, `--lossless`) or `max_error=E`.
    pub setting: String,
    /// The whole archive (every level, every stored plane) per level-0 texel.
    pub bytes_per_texel: f64,
    /// Held-out RMSE of level 0 against the analytic truth (8-bit units).
    pub heldout_rmse: f64,
    /// Held-out RMSE of level 0 against the unquantised fit (8-bit units):
    /// what storage adds at those lights.
    pub added_rmse: f64,
    /// Level 0's added RMSE in the G-metric, as the writer reported it (NaN for v1).
    pub g_rmse: f64,
    /// Median seconds to write the archive, and to read and decode every tile.
    pub encode_s: f64,
    pub decode_s: f64,
    /// Median seconds of the floors in the same run: one zstd-1 compression,
    /// and one decompression, of level 0's raw 8-bit codes.
    pub encode_floor_s: f64,
    pub decode_floor_s: f64,
    /// Decoded plane bytes (every tile, every group, at each group's depth) per second.
    pub decode_mb_s: f64,
    /// For a half-empty scene: the share of the tile bytes held by tiles whose
    /// core lies in the empty half (distinct payloads, counted once).
    pub empty_share: Option<f64>,
    pub reps: usize,
}

/// The capture lights of the budget rows: the sweep's 40 Fibonacci-spread
/// lights (`spread_lights(40)`, its `reference_lights`), the protocol issue
/// 17's reference figures and targets were measured with (`bench sweep`:
/// bumps 4.53, slippery 8.90 lossless). The 40-light geodesic dome that
/// `relume synth` writes by default gives other held-out lights and a float
/// fit already at 4.66 / 8.98 held-out, above the targets' bounds.
pub const BUDGET_LIGHTS: usize = 40;

/// Renders `scene` at `size`² under [`BUDGET_LIGHTS`] spread lights as 8-bit
/// photos and fits it (`fit` colour, encoded values, no normals): the fit,
/// the lights and the truth renderer.
pub fn budget_scene_fit(scene: BudgetScene, size: u32) -> Result<(Vec<LightDir>, crate::model::FitResult)> {
    use crate::bench::archive::{render_capture, Variant};
    let lights = synth::spread_lights(BUDGET_LIGHTS);
    let images = match scene {
        BudgetScene::Synth(s) | BudgetScene::HalfEmpty(s) => render_capture(
            Variant {
                scene: s,
                right_half_empty: matches!(scene, BudgetScene::HalfEmpty(_)),
            },
            size,
            &lights,
        ),
        BudgetScene::FlatMatte => lights
            .iter()
            .map(|l| {
                let px: Vec<u8> = flat_matte(l).iter().map(|&v| synth::quantise8(v)).collect();
                Image {
                    width: size,
                    height: size,
                    channels: 3,
                    data: crate::model::PixelData::U8(px.repeat(size as usize * size as usize)),
                }
            })
            .collect(),
    };
    let fit = fit_images(
        &lights,
        &images,
        None,
        ColorMode::Fit,
        ValueSpace::Encoded,
        DEFAULT_RCOND,
    )?;
    Ok((lights, fit))
}

/// The flat matte scene's one colour under `l`: albedo · max(0, l_z).
fn flat_matte(l: &LightDir) -> [f32; 3] {
    [0.7, 0.55, 0.4].map(|a| a * l.z.max(0.0) as f32)
}

/// The analytic truth of `scene` at `size`² under `light` (encoded values).
fn budget_truth(scene: BudgetScene, data: Option<&SceneData>, size: u32, light: &LightDir) -> Vec<f32> {
    match scene {
        BudgetScene::FlatMatte => flat_matte(light).repeat(size as usize * size as usize),
        _ => {
            let mut rgb = data.expect("a synth scene has its data").render(light);
            if matches!(scene, BudgetScene::HalfEmpty(_)) {
                for row in rgb.chunks_exact_mut(size as usize * 3) {
                    row[(size as usize / 2) * 3..].fill(0.0);
                }
            }
            // the capture's photos were 8-bit: so is the truth they are judged by
            rgb.iter_mut()
                .for_each(|v| *v = synth::quantise8(*v) as f32 / 255.0);
            rgb
        }
    }
}

/// Fits `scene` and writes it once per storage setting (version 1 at 8
/// bits, then each budget of `budgets`), as `relume fit` writes it without
/// normals: bytes, errors and throughput per setting (timings: medians of
/// `reps`).
pub fn budget_rows(
    scene: BudgetScene,
    size: u32,
    held: usize,
    budgets: &[f32],
    reps: usize,
) -> Result<Vec<BudgetRow>> {
    let (lights, fit) = budget_scene_fit(scene, size)?;
    let held = held_out_lights(held, SEED, &lights);
    let data = match scene {
        BudgetScene::Synth(s) | BudgetScene::HalfEmpty(s) => Some(SceneData::new(s, size, size, SEED)),
        BudgetScene::FlatMatte => None,
    };
    let truths: Vec<Vec<f32>> = held
        .iter()
        .map(|l| budget_truth(scene, data.as_ref(), size, l))
        .collect();
    let pyr = pyramid::build(&fit.maps, &fit.residual, MipFilter::Refactor);
    let raw = raw_code_bytes(&fit.maps.quantise(Bits::B8));
    let mut settings = vec![pipeline::Storage::Lossless];
    settings.extend(budgets.iter().map(|&e| pipeline::Storage::Budget(e)));
    let mut out = Vec::new();
    for storage in settings {
        let opts = FitOptions {
            storage,
            normals: false,
            ..FitOptions::default()
        };
        let fitted = pipeline::quantise_pyramid(
            pyr.clone(),
            &opts,
            pipeline::TextureInfo {
                title: None,
                lights: lights.clone(),
                value_space: ValueSpace::Encoded,
                report: Some(fit.report.clone()),
                imported_from: None,
            },
        )?;
        let (mut enc, mut enc_floor, mut dec, mut dec_floor) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut bytes = Vec::new();
        let mut report = None;
        for _ in 0..reps.max(1) {
            let start = Instant::now();
            let packed = zstd::bulk::compress(&raw, 1)?;
            enc_floor.push(start.elapsed());
            let start = Instant::now();
            std::hint::black_box(zstd::bulk::decompress(&packed, raw.len())?);
            dec_floor.push(start.elapsed());
            bytes.clear();
            let start = Instant::now();
            report = pipeline::write_texture_report(&fitted, &opts, &mut bytes)?.2;
            enc.push(start.elapsed());
        }
        let index = crate::archive::open(&bytes)?;
        let max = index.manifest.max_tile_texels();
        let mut plane_bytes = 0usize;
        for _ in 0..reps.max(1) {
            plane_bytes = 0;
            let start = Instant::now();
            for info in &index.manifest.levels {
                for ty in 0..info.tiles_y {
                    for tx in 0..info.tiles_x {
                        let p = crate::archive::read_tile(&index, &bytes, info.level, tx, ty)?;
                        let d = tile::decode_tile(&p, max)?;
                        for g in [
                            tile::Group::Color,
                            tile::Group::Coef,
                            tile::Group::Residual,
                            tile::Group::Normal,
                        ] {
                            if d.plane(g, 0).is_some() {
                                plane_bytes += d.texels() * g.planes() * d.group_bits(g).bytes();
                            }
                        }
                    }
                }
            }
            dec.push(start.elapsed());
        }
        let empty_share = matches!(scene, BudgetScene::HalfEmpty(_))
            .then(|| empty_half_share(&index, &bytes))
            .transpose()?;
        let pick = pipeline::pick_level(&index.manifest, None, Some(0), None, None)?;
        let (mut heldout, mut added) = (ErrorSum::default(), ErrorSum::default());
        let full = Region::full(size, size);
        for (l, truth) in held.iter().zip(&truths) {
            let relit = pipeline::relight_archive(&index, &bytes, pick, l, 1.0)?;
            heldout.add(&relit.rgb, truth);
            added.add(&relit.rgb, &relight_float(&fit.maps, full, l, 1.0)?.rgb);
        }
        let decode_s = median(dec).as_secs_f64();
        out.push(BudgetRow {
            scene: scene.name(),
            size,
            setting: match storage {
                pipeline::Storage::Lossless => "storage=v1 bits=8".into(),
                pipeline::Storage::Budget(e) => format!("max_error={e}"),
            },
            bytes_per_texel: bytes.len() as f64 / (size as f64 * size as f64),
            heldout_rmse: heldout.rmse(),
            added_rmse: added.rmse(),
            g_rmse: report.as_ref().map_or(f64::NAN, |r| r.levels[0].added_rmse),
            encode_s: median(enc).as_secs_f64(),
            decode_s,
            encode_floor_s: median(enc_floor).as_secs_f64(),
            decode_floor_s: median(dec_floor).as_secs_f64(),
            decode_mb_s: plane_bytes as f64 / decode_s.max(1e-9) / 1e6,
            empty_share,
            reps: reps.max(1),
        });
    }
    Ok(out)
}

/// The share of the tile bytes held by tiles whose core is in the right half
/// of level 0's width (each distinct payload counted once, by the first tile
/// that holds it in id order: a payload shared with the left half counts there).
fn empty_half_share(
    index: &crate::archive::ArchiveIndex,
    src: &dyn crate::archive::RangeRead,
) -> Result<f64> {
    let mut seen = std::collections::HashSet::new();
    let (mut left, mut right) = (0u64, 0u64);
    let half = index.manifest.width as f64 / 2.0;
    let t = index.manifest.tile_size;
    // left-half tiles first: a payload both halves share is the left half's
    for pass_right in [false, true] {
        for info in &index.manifest.levels {
            let scale = index.manifest.width as f64 / info.width as f64;
            for ty in 0..info.tiles_y {
                for tx in 0..info.tiles_x {
                    let is_right = (tx * t) as f64 * scale >= half;
                    if is_right != pass_right {
                        continue;
                    }
                    let p = crate::archive::read_tile(index, src, info.level, tx, ty)?;
                    if seen.insert(p.to_vec()) {
                        if is_right {
                            right += p.len() as u64;
                        } else {
                            left += p.len() as u64;
                        }
                    }
                }
            }
        }
    }
    Ok(right as f64 / (left + right).max(1) as f64)
}

/// Budgets of the model ladder's `auto` points on the Pareto plot.
pub const LADDER_BUDGETS: [f32; 3] = [1.0, 2.0, 4.0];

/// The model ladder's `auto` archives within each of `budgets` (`relume fit
/// --model auto --max-error E`, docs/FORMAT.md §9.5) on a synth scene, as
/// rows beside the biquadratic's settings: the whole archive's bytes (every
/// level) and level 0's held-out RMSE as stored, under the same lights,
/// held-out lights and truth as [`budget_rows`] (`bench ladder`'s capture).
/// Timings and the added errors are not measured here (NaN).
pub fn ladder_rows(scene: Scene, size: u32, held: usize, budgets: &[f32]) -> Result<Vec<BudgetRow>> {
    let cap = crate::bench::ladder::capture(scene, size, BUDGET_LIGHTS, held);
    let obs = crate::model::ladder::Observations::new(
        size,
        size,
        &cap.lights,
        cap.images.iter().map(|i| i.as_slice()).collect(),
        None,
    )?;
    budgets
        .iter()
        .map(|&e| {
            let point = crate::bench::ladder::archive_bytes(
                &obs,
                pipeline::ladder::ModelChoice::Auto,
                Some(e),
                &cap.data,
                &cap.held,
            )?;
            Ok(BudgetRow {
                scene: scene.name().to_string(),
                size,
                setting: format!("model=auto max_error={e}"),
                bytes_per_texel: point.bytes_per_texel,
                heldout_rmse: point.held_rmse,
                added_rmse: f64::NAN,
                g_rmse: f64::NAN,
                encode_s: f64::NAN,
                decode_s: f64::NAN,
                encode_floor_s: f64::NAN,
                decode_floor_s: f64::NAN,
                decode_mb_s: f64::NAN,
                empty_share: None,
                reps: 1,
            })
        })
        .collect()
}

/// relight-cli's LRGB PTM as JPEG q95 planes (level 0 only, no residual),
/// measured elsewhere (issue 17), at 1024², seed 1, 40 lights, 8 held out:
/// (scene, bytes per texel, held-out RMSE). Fixed reference points of the plot.
pub const RELIGHT_CLI_POINTS: [(Scene, f64, f64); 2] =
    [(Scene::Bumps, 0.550, 4.79), (Scene::Slippery, 0.418, 8.87)];

/// relight-cli's HSH-27 as JPEG q95 planes (level 0 only), measured
/// elsewhere (issue 19), same protocol: the model ladder's comparator.
pub const RELIGHT_CLI_HSH_POINTS: [(Scene, f64, f64); 2] =
    [(Scene::Bumps, 1.12, 1.82), (Scene::Slippery, 0.63, 6.10)];

/// Issue 17's targets, all mip levels and stored planes included: (scene,
/// at most bytes per texel, at most held-out RMSE).
pub const BUDGET_TARGETS: [(Scene, f64, f64); 2] =
    [(Scene::Bumps, 0.50, 4.63), (Scene::Slippery, 0.38, 9.00)];

/// The scenes of the storage Pareto plot.
pub const PARETO_SCENES: [Scene; 2] = [Scene::Bumps, Scene::Slippery];

/// File name of the storage Pareto plot in the sweep's output folder.
pub const PARETO_SVG: &str = "storage_pareto.svg";

/// A setting's short label on the plot: `lossless (v1)` or `E=…`.
fn budget_label(setting: &str) -> String {
    if let Some(e) = setting.strip_prefix("model=auto max_error=") {
        return format!("ladder auto E={e}");
    }
    match setting.strip_prefix("max_error=") {
        Some(e) => format!("E={e}"),
        None => "lossless (v1)".into(),
    }
}

/// The Pareto plot of the budget rows (docs/bench): per scene, bytes per
/// texel of the whole archive (every level) against held-out RMSE for each
/// setting (the biquadratic's and the ladder's, [`ladder_rows`]), the front
/// marked, relight-cli's LRGB and HSH-27 points labelled as measured
/// elsewhere, issue 17's target corner.
pub fn write_budget_pareto(path: &Path, size: u32, scenes: &[(Scene, Vec<BudgetRow>)]) -> Result<()> {
    let panels: Vec<plot::Panel> = scenes
        .iter()
        .map(|(scene, rows)| plot::Panel {
            title: format!("{} {size}²", scene.name()),
            points: rows
                .iter()
                .map(|r| plot::Labelled {
                    label: budget_label(&r.setting),
                    x: r.bytes_per_texel,
                    y: r.heldout_rmse,
                })
                .collect(),
            references: RELIGHT_CLI_POINTS
                .iter()
                .map(|p| (p, "relight-cli LRGB q95 (measured elsewhere)"))
                .chain(
                    RELIGHT_CLI_HSH_POINTS
                        .iter()
                        .map(|p| (p, "relight-cli HSH-27 (elsewhere)")),
                )
                .filter(|((s, ..), _)| s == scene)
                .map(|(&(_, x, y), label)| plot::Labelled {
                    label: label.into(),
                    x,
                    y,
                })
                .collect(),
            target: BUDGET_TARGETS
                .iter()
                .find(|(s, ..)| s == scene)
                .map(|&(_, x, y)| (x, y)),
        })
        .collect();
    plot::pareto_svg(
        path,
        "relume storage: bytes per texel (every level) vs held-out RMSE; the biquadratic from lossless to coarse budgets E, the model ladder's auto within E",
        "bytes per level-0 texel (whole archive, every level)",
        "held-out RMSE (8-bit units)",
        &panels,
    )
}

/// The budget rows as a Markdown table (the README's storage section):
/// bytes, errors, encode and decode time against their floors, decode
/// throughput, Pareto front starred per scene.
pub fn budget_markdown(rows: &[BudgetRow]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from(
        "| scene | setting | B/texel | held-out RMSE | added RMSE (held-out) | added RMSE (G, level 0) | encode s (× floor) | decode s (× floor) | decode MB/s | empty half |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut scenes: Vec<&str> = rows.iter().map(|r| r.scene.as_str()).collect();
    scenes.dedup();
    for scene in scenes {
        let of: Vec<&BudgetRow> = rows.iter().filter(|r| r.scene == scene).collect();
        let front = pareto::front(
            &of.iter()
                .map(|r| (r.bytes_per_texel, r.heldout_rmse))
                .collect::<Vec<_>>(),
        );
        // a figure not measured for the row (the ladder's points) as "–"
        let num = |v: f64, digits: usize| {
            if v.is_nan() {
                "–".to_string()
            } else {
                format!("{v:.digits$}")
            }
        };
        for (r, on) in of.iter().zip(front) {
            let _ = writeln!(
                s,
                "| {} | {}{} | {:.3} | {:.2} | {} | {} | {} ({}) | {} ({}) | {} | {} |",
                r.scene,
                r.setting,
                if on { " ★" } else { "" },
                r.bytes_per_texel,
                r.heldout_rmse,
                num(r.added_rmse, 2),
                num(r.g_rmse, 2),
                num(r.encode_s, 3),
                num(r.encode_s / r.encode_floor_s, 1),
                num(r.decode_s, 3),
                num(r.decode_s / r.decode_floor_s, 1),
                num(r.decode_mb_s, 0),
                r.empty_share
                    .map_or(String::new(), |e| format!("{:.2}%", 100.0 * e)),
            );
        }
    }
    s
}

/// The error-budget rows of the sweep, on the scenes of the Pareto plot
/// ([`PARETO_SCENES`], fitted at the sweep's size under [`BUDGET_LIGHTS`]
/// spread lights): storage rows, one per setting for encoding (floor: zstd-1 of
/// level 0's raw codes) and one for decoding (floor: its zstd
/// decompression). Error: held-out RMSE against the unquantised fit;
/// `truth_rmse` against the analytic truth. Writes [`PARETO_SVG`].
pub(super) fn budget_section(o: &SweepOptions, r: &Reference, rows: &mut Vec<Row>) -> Result<()> {
    let size = r.maps.width;
    let mut plotted = Vec::new();
    for scene in PARETO_SCENES {
        let mut budget = budget_rows(BudgetScene::Synth(scene), size, o.held, &BUDGETS, o.reps)?;
        budget_section_rows(&budget, rows);
        // the ladder's points on the plot only (no timings of their own here)
        budget.extend(ladder_rows(scene, size, o.held, &LADDER_BUDGETS)?);
        plotted.push((scene, budget));
    }
    write_budget_pareto(&o.out.join(PARETO_SVG), size, &plotted)
}

/// The sweep rows of one scene's budget rows.
fn budget_section_rows(budget: &[BudgetRow], rows: &mut Vec<Row>) {
    for b in budget {
        let secs = |s: f64| Duration::from_secs_f64(s);
        let mut enc = Row::new(
            "storage",
            &b.scene,
            b.size,
            40,
            format!("{} op=encode", b.setting),
        )
        .timed("zstd-1 raw", secs(b.encode_s), secs(b.encode_floor_s), b.reps);
        enc.bytes_per_texel = b.bytes_per_texel;
        enc.rmse = b.added_rmse;
        enc.psnr_db = 20.0 * (255.0 / b.added_rmse).log10();
        enc.truth_rmse = b.heldout_rmse;
        let mut dec = enc.clone();
        dec.setting = format!("{} op=decode", b.setting);
        dec = dec.timed(
            "zstd-1 raw decompress",
            secs(b.decode_s),
            secs(b.decode_floor_s),
            b.reps,
        );
        rows.push(enc);
        rows.push(dec);
    }
}
