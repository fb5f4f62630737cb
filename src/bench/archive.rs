//! `relume bench archive`: what a texture archive costs and what its mip levels
//! lose. Synthetic scenes are rendered under the 40 training lights, quantised
//! to 8 bits as photos would be, fitted, and written exactly as `relume fit`
//! writes them. Reported: bytes per texel of the whole archive (every level,
//! the residual plane included) at 8 and 16 bits, also for a scene whose right
//! half is empty background; encode and decode throughput; and the mip error
//! (relit level L against level 0 relit and block-averaged, held-out lights)
//! for the refactor filter against the naive one.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use crate::archive::{self, RangeRead};
use crate::codec::tile::{
    decode_tile, decode_tile_groups, encode_tile_slack, Filter, GroupSet, TileGeometry, DECODE_SLACK,
    DEFAULT_FILTERS,
};
use crate::model::fit::{fit_images, ColorMode, FitResult};
use crate::model::image::{Image, PixelData};
use crate::model::{Bits, LightDir, ValueSpace};
use crate::pipeline::{self, FitOptions, TextureInfo};
use crate::pyramid::{self, mip_error, MipFilter};
use crate::relit::TileCore;
use crate::synth::{self, Scene, SceneData};

/// Settings of one run.
#[derive(Clone, Debug)]
pub struct ArchiveBench {
    /// Side of the square scenes.
    pub size: u32,
    /// Repetitions of each timing (the median is reported).
    pub runs: usize,
    /// Held-out lights for the mip error.
    pub held_lights: usize,
}

/// The scenes fitted, and whether the right half is blanked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    pub scene: Scene,
    pub right_half_empty: bool,
}

impl Variant {
    pub fn name(&self) -> String {
        if self.right_half_empty {
            format!("{}, right half empty", self.scene.name())
        } else {
            self.scene.name().to_string()
        }
    }
}

/// Size and throughput of one archive.
#[derive(Clone, Debug)]
pub struct SizeRow {
    pub variant: Variant,
    pub bits: Bits,
    pub bytes: u64,
    pub bytes_per_texel: f64,
    pub tiles: u64,
    pub unique_tiles: u64,
    /// Raw plane bytes (every level, every plane) per second of writing the archive.
    pub encode_mb_s: f64,
    /// Raw plane bytes per second of reading and decoding every tile.
    pub decode_mb_s: f64,
    /// Raw relight-plane bytes (colour and coefficients, every level) per
    /// second of decoding every tile into its core the former way
    /// (`decode_tile_groups` to 16-bit planes, then `TileCore::from_decoded`).
    pub core_old_mb_s: f64,
    /// The same through the direct decode (`relit::decode_core`).
    pub core_mb_s: f64,
    /// Level 0 re-encoded with each filter choice (relight groups only).
    pub filters: Vec<FilterRow>,
    /// How often the encoder chose each filter (by [`Filter`] id) for the
    /// colour and coefficient groups of every tile written.
    pub chosen: [u64; 6],
}

/// Level 0's tiles (relight groups) encoded choosing among `filters` only:
/// their bytes and decode-to-core throughput, one core.
#[derive(Clone, Debug)]
pub struct FilterRow {
    pub name: &'static str,
    pub bytes: u64,
    /// zstd alone: the relight blocks decompressed into a reused buffer, the
    /// floor of any decode of these payloads.
    pub zstd_mb_s: f64,
    pub core_old_mb_s: f64,
    pub core_mb_s: f64,
}

/// The five filters before Plane (the encoder's candidates until issue 15's
/// linear predictor).
const FIVE: [Filter; 5] = [
    Filter::None,
    Filter::Left,
    Filter::Up,
    Filter::Average,
    Filter::Gradient,
];

/// The filter choices measured, each (name, candidates, decode-cost slack of
/// `codec::tile::encode_tile_slack`): all six by size alone (the baseline of
/// the byte shares), all six choosing the fastest to decode within a slack of
/// the smallest, the five before Plane as the encoder chose among them, each
/// one alone, and sets without a serial non-linear prediction.
pub const FILTER_CHOICES: [(&str, &[Filter], f64); 16] = [
    ("all, by size", &Filter::ALL, 0.0),
    ("all, fastest within 1%", &Filter::ALL, 0.01),
    ("all, fastest within 3%", &Filter::ALL, 0.03),
    ("all, fastest within 5%", &Filter::ALL, 0.05),
    ("all, fastest within 10%", &Filter::ALL, 0.10),
    ("five before Plane, within 3%", &FIVE, 0.03),
    ("None", &[Filter::None], 0.0),
    ("Left", &[Filter::Left], 0.0),
    ("Up", &[Filter::Up], 0.0),
    ("Average", &[Filter::Average], 0.0),
    ("Gradient", &[Filter::Gradient], 0.0),
    ("Plane", &[Filter::Plane], 0.0),
    (
        "None, Left, Up, Plane",
        &[Filter::None, Filter::Left, Filter::Up, Filter::Plane],
        0.0,
    ),
    (
        "None, Left, Up, Plane, within 3%",
        &[Filter::None, Filter::Left, Filter::Up, Filter::Plane],
        0.03,
    ),
    ("None, Up, Plane", &[Filter::None, Filter::Up, Filter::Plane], 0.0),
    ("None, Up", &[Filter::None, Filter::Up], 0.0),
];

/// Mip error of one level (8-bit units).
#[derive(Clone, Copy, Debug)]
pub struct MipRow {
    pub level: u32,
    pub refactor: f64,
    pub naive: f64,
}

/// Renders `variant` at `size`² under `lights`, quantised to 8-bit photos.
pub fn render_capture(variant: Variant, size: u32, lights: &[LightDir]) -> Vec<Image> {
    let data = SceneData::new(variant.scene, size, size, 1);
    lights
        .iter()
        .map(|l| {
            let mut rgb: Vec<u8> = data.render(l).into_iter().map(synth::quantise8).collect();
            if variant.right_half_empty {
                for row in rgb.chunks_exact_mut(size as usize * 3) {
                    row[(size as usize / 2) * 3..].fill(0);
                }
            }
            Image {
                width: size,
                height: size,
                channels: 3,
                data: PixelData::U8(rgb),
            }
        })
        .collect()
}

/// Fits `variant` from its rendered capture under the 40 default lights.
pub fn fit_variant(variant: Variant, size: u32) -> Result<(Vec<LightDir>, FitResult)> {
    let lights = synth::default_lights();
    let images = render_capture(variant, size, &lights);
    let fit = fit_images(
        &lights,
        &images,
        None,
        ColorMode::Fit,
        ValueSpace::Encoded,
        crate::model::lightset::DEFAULT_RCOND,
    )?;
    Ok((lights, fit))
}

/// The mip error table of a fit, levels 1..=`max_level` (those that exist).
pub fn mip_table(fit: &FitResult, held: &[LightDir], max_level: u32) -> Vec<MipRow> {
    let refactor = pyramid::build(&fit.maps, &[], MipFilter::Refactor);
    let naive = pyramid::build(&fit.maps, &[], MipFilter::Naive);
    (1..=max_level.min(refactor.levels.len() as u32 - 1))
        .map(|level| MipRow {
            level,
            refactor: mip_error(&refactor.levels, level, held),
            naive: mip_error(&naive.levels, level, held),
        })
        .collect()
}

/// Writes `fit` as `relume fit` would at `bits` and measures it.
pub fn size_row(
    variant: Variant,
    lights: &[LightDir],
    fit: &FitResult,
    bits: Bits,
    runs: usize,
) -> Result<SizeRow> {
    let opts = FitOptions {
        bits,
        ..FitOptions::default()
    };
    let pyr = pyramid::build(&fit.maps, &fit.residual, opts.mip_filter);
    let fitted = pipeline::quantise_pyramid(
        pyr,
        &opts,
        TextureInfo {
            title: None,
            lights: lights.to_vec(),
            value_space: ValueSpace::Encoded,
            report: Some(fit.report.clone()),
            imported_from: None,
        },
    )?;
    let planes = 9 + usize::from(!fitted.residual.is_empty());
    let raw: usize = fitted
        .levels
        .iter()
        .map(|l| l.texels() * planes * bits.bytes())
        .sum();
    let wopts = archive::WriteOptions {
        tile_size: opts.tile_size,
        border: opts.border,
        zstd_level: opts.zstd_level,
    };
    let mut encode = Vec::new();
    let mut bytes = Vec::new();
    let mut stats = None;
    for _ in 0..runs.max(1) {
        bytes.clear();
        let t = Instant::now();
        stats = Some(archive::write_with_stats(
            &mut bytes,
            &fitted.manifest,
            &fitted.levels,
            &fitted.residual,
            &wopts,
        )?);
        encode.push(t.elapsed());
    }
    let stats = stats.context("no run")?;
    let index = archive::open(&bytes as &dyn RangeRead)?;
    let max_texels = index.manifest.max_tile_texels();
    let mut decode = Vec::new();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        for info in &index.manifest.levels {
            for ty in 0..info.tiles_y {
                for tx in 0..info.tiles_x {
                    let payload = archive::read_tile(&index, &bytes as &dyn RangeRead, info.level, tx, ty)?;
                    decode_tile(&payload, max_texels)?;
                }
            }
        }
        decode.push(t.elapsed());
    }
    let mb_s = |d: Duration| raw as f64 / d.as_secs_f64().max(1e-9) / 1e6;
    // decode to core, every tile of every level, both ways (one core)
    let relight_raw: usize = fitted.levels.iter().map(|l| l.texels() * 9 * bits.bytes()).sum();
    let mut payloads = Vec::new();
    for info in &index.manifest.levels {
        for ty in 0..info.tiles_y {
            for tx in 0..info.tiles_x {
                let payload = archive::read_tile(&index, &bytes as &dyn RangeRead, info.level, tx, ty)?;
                payloads.push((info.level, tx, ty, payload));
            }
        }
    }
    let mut chosen = [0u64; 6];
    for (_, _, _, payload) in &payloads {
        let header = crate::codec::tile::parse_header(payload)?;
        for e in header
            .groups
            .iter()
            .filter(|e| GroupSet::RELIGHT.contains(e.group))
        {
            chosen[e.filter as usize] += 1;
        }
    }
    let mut core_old = Vec::new();
    let mut core_new = Vec::new();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        for (level, tx, ty, payload) in &payloads {
            let (geom, decoded) =
                archive::decode_checked(&index, payload, *level, *tx, *ty, GroupSet::RELIGHT)?;
            std::hint::black_box(TileCore::from_decoded(&decoded, &geom));
        }
        core_old.push(t.elapsed());
        let t = Instant::now();
        for (level, tx, ty, payload) in &payloads {
            std::hint::black_box(crate::relit::decode_core(&index, payload, *level, *tx, *ty)?);
        }
        core_new.push(t.elapsed());
    }
    let core_mb_s = |d: Duration| relight_raw as f64 / d.as_secs_f64().max(1e-9) / 1e6;
    let filters = filter_rows(&fitted.levels[0], &wopts, runs)?;
    let texels = fit.maps.texels() as f64;
    Ok(SizeRow {
        variant,
        bits,
        bytes: stats.bytes,
        bytes_per_texel: stats.bytes as f64 / texels,
        tiles: stats.tiles,
        unique_tiles: stats.unique_tiles,
        encode_mb_s: mb_s(super::median(encode)),
        decode_mb_s: mb_s(super::median(decode)),
        core_old_mb_s: core_mb_s(super::median(core_old)),
        core_mb_s: core_mb_s(super::median(core_new)),
        filters,
        chosen,
    })
}

/// Level 0's tiles encoded with each of [`FILTER_CHOICES`] (no residual) and
/// decoded into cores both ways.
fn filter_rows(
    level: &crate::model::QuantMaps,
    wopts: &archive::WriteOptions,
    runs: usize,
) -> Result<Vec<FilterRow>> {
    let (w, h, t, b) = (level.width, level.height, wopts.tile_size, wopts.border);
    let geoms: Vec<TileGeometry> = (0..crate::codec::tile::tiles_across(h, t))
        .flat_map(|ty| (0..crate::codec::tile::tiles_across(w, t)).map(move |tx| (tx, ty)))
        .filter_map(|(tx, ty)| TileGeometry::for_tile(w, h, t, b, tx, ty))
        .collect();
    let max = (t as usize + 2 * b as usize).pow(2);
    let raw = (level.texels() * 9 * level.params.bits.bytes()) as f64;
    let mut rows = Vec::new();
    for (name, set, slack) in FILTER_CHOICES {
        let payloads = geoms
            .iter()
            .map(|g| encode_tile_slack(level, None, g, wopts.zstd_level, set, slack))
            .collect::<Result<Vec<_>, _>>()?;
        let blocks: Vec<(&[u8], usize)> = payloads
            .iter()
            .flat_map(|p| {
                let header = crate::codec::tile::parse_header(p).ok().into_iter();
                header.flat_map(move |h| {
                    let n = h.stored_texels() as usize;
                    h.groups
                        .iter()
                        .filter(|e| GroupSet::RELIGHT.contains(e.group) && e.length > 0)
                        .map(|e| {
                            let block = &p[e.offset as usize..(e.offset + e.length) as usize];
                            (block, e.coded_planes() * n * e.bits.bytes())
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut zstd = zstd::bulk::Decompressor::new()?;
        let mut buf = vec![0u8; 6 * max * 2];
        let (mut old, mut new, mut floor) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..runs.max(1) {
            let start = Instant::now();
            for &(block, len) in &blocks {
                zstd.decompress_to_buffer(block, &mut buf[..len])?;
            }
            floor.push(start.elapsed());
            let start = Instant::now();
            for (p, g) in payloads.iter().zip(&geoms) {
                let decoded = decode_tile_groups(p, max, GroupSet::RELIGHT, true)?;
                std::hint::black_box(TileCore::from_decoded(&decoded, g));
            }
            old.push(start.elapsed());
            let start = Instant::now();
            for (p, g) in payloads.iter().zip(&geoms) {
                std::hint::black_box(TileCore::decode(p, g, max)?);
            }
            new.push(start.elapsed());
        }
        let mb_s = |d: Duration| raw / d.as_secs_f64().max(1e-9) / 1e6;
        rows.push(FilterRow {
            name,
            bytes: payloads.iter().map(|p| p.len() as u64).sum(),
            zstd_mb_s: mb_s(super::median(floor)),
            core_old_mb_s: mb_s(super::median(old)),
            core_mb_s: mb_s(super::median(new)),
        });
    }
    Ok(rows)
}

/// Everything the report shows.
pub struct ArchiveReport {
    pub sizes: Vec<SizeRow>,
    /// (scene, rows) for the scenes whose mip error is tabulated.
    pub mips: Vec<(Scene, Vec<MipRow>)>,
}

pub fn run(b: &ArchiveBench) -> Result<ArchiveReport> {
    let mut sizes = Vec::new();
    let mut mips = Vec::new();
    let variants = [
        Variant {
            scene: Scene::Slippery,
            right_half_empty: false,
        },
        Variant {
            scene: Scene::Bumps,
            right_half_empty: false,
        },
        Variant {
            scene: Scene::Lambert,
            right_half_empty: false,
        },
        Variant {
            scene: Scene::Bumps,
            right_half_empty: true,
        },
    ];
    for variant in variants {
        let (lights, fit) = fit_variant(variant, b.size)?;
        for bits in [Bits::B8, Bits::B16] {
            sizes.push(size_row(variant, &lights, &fit, bits, b.runs)?);
        }
        if !variant.right_half_empty {
            let held = synth::held_out_lights(b.held_lights, 7, &lights);
            mips.push((variant.scene, mip_table(&fit, &held, 4)));
        }
    }
    Ok(ArchiveReport { sizes, mips })
}

/// The report as Markdown.
pub fn markdown(r: &ArchiveReport, b: &ArchiveBench, machine: &str) -> String {
    let mut s = format!(
        "Machine: {machine}. {}² scenes, 40 lights, 8-bit photos; tile 256, border 1, zstd 1 \
         (as `relume fit` writes). Throughput in MB/s of raw plane bytes, medians of {} runs.\n\n",
        b.size, b.runs
    );
    s.push_str(
        "| scene | bits | archive bytes | bytes/texel | tiles (unique) | encode MB/s | decode MB/s \
         | to core, former MB/s | to core, direct MB/s |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|---|\n");
    for row in &r.sizes {
        s.push_str(&format!(
            "| {} | {} | {} | {:.3} | {} ({}) | {:.0} | {:.0} | {:.0} | {:.0} |\n",
            row.variant.name(),
            row.bits.count(),
            row.bytes,
            row.bytes_per_texel,
            row.tiles,
            row.unique_tiles,
            row.encode_mb_s,
            row.decode_mb_s,
            row.core_old_mb_s,
            row.core_mb_s
        ));
    }
    for bits in [Bits::B8, Bits::B16] {
        let find = |empty: bool| {
            r.sizes.iter().find(|x| {
                x.bits == bits && x.variant.scene == Scene::Bumps && x.variant.right_half_empty == empty
            })
        };
        if let (Some(full), Some(half)) = (find(false), find(true)) {
            s.push_str(&format!(
                "\nBumps with the right half empty, {}-bit: {:.1}% of the full scene's bytes.",
                bits.count(),
                100.0 * half.bytes as f64 / full.bytes as f64
            ));
        }
    }
    s.push_str(
        "\n\nDecode to core (colour and coefficient groups into the evaluator's layout, one core, \
         MB/s of raw relight-plane bytes) of level 0 re-encoded with each filter choice, relight \
         groups only; bytes as a share of the encoder's own choice; zstd alone (the relight blocks into a \
         reused buffer) is the floor:\n\n\
         | scene | bits | filters | bytes | % of all | zstd alone MB/s | former MB/s | direct MB/s |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let chosen = |row: &SizeRow| {
        Filter::ALL
            .iter()
            .zip(row.chosen)
            .filter(|(_, n)| *n > 0)
            .map(|(f, n)| format!("{f:?} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    for row in &r.sizes {
        let auto = row.filters.first().map_or(1, |f| f.bytes.max(1));
        for f in &row.filters {
            // the row that encodes as the archive's writer does
            let writers = FILTER_CHOICES
                .iter()
                .any(|&(n, set, slack)| n == f.name && set == DEFAULT_FILTERS && slack == DECODE_SLACK);
            let name = if writers {
                format!("{} (the archive's choices: {})", f.name, chosen(row))
            } else {
                f.name.to_string()
            };
            s.push_str(&format!(
                "| {} | {} | {} | {} | {:.1} | {:.0} | {:.0} | {:.0} |\n",
                row.variant.name(),
                row.bits.count(),
                name,
                f.bytes,
                100.0 * f.bytes as f64 / auto as f64,
                f.zstd_mb_s,
                f.core_old_mb_s,
                f.core_mb_s
            ));
        }
    }
    s.push_str(&format!(
        "\n\nMip error, RMSE in 8-bit units over {} held-out lights: relit level L against level 0 relit \
         and averaged over 2^L × 2^L blocks (target ≤ 1.0 on the bump scene).\n\n",
        b.held_lights
    ));
    s.push_str("| scene | filter | L1 | L2 | L3 | L4 |\n|---|---|---|---|---|---|\n");
    for (scene, rows) in &r.mips {
        for (name, pick) in [("refactor", true), ("naive", false)] {
            let cells: Vec<String> = rows
                .iter()
                .map(|m| format!("{:.3}", if pick { m.refactor } else { m.naive }))
                .collect();
            s.push_str(&format!(
                "| {} | {name} | {} |\n",
                scene.name(),
                cells.join(" | ")
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_empty_half_is_black_and_a_tiny_run_reports_every_row() {
        let lights = synth::default_lights();
        let imgs = render_capture(
            Variant {
                scene: Scene::Bumps,
                right_half_empty: true,
            },
            8,
            &lights[..2],
        );
        let PixelData::U8(px) = &imgs[0].data else {
            panic!("8-bit photos")
        };
        for row in px.chunks_exact(24) {
            assert!(row[12..].iter().all(|&v| v == 0));
            assert!(row[..12].iter().any(|&v| v > 0));
        }
        let b = ArchiveBench {
            size: 16,
            runs: 1,
            held_lights: 4,
        };
        let r = run(&b).unwrap();
        assert_eq!(r.sizes.len(), 8);
        assert!(r
            .sizes
            .iter()
            .all(|row| row.bytes > 0 && row.bytes_per_texel.is_finite()));
        // three scenes, levels 1..=4 of a 16² pyramid
        assert_eq!(r.mips.len(), 3);
        assert!(r.mips.iter().all(|(_, rows)| rows.len() == 4));
        let md = markdown(&r, &b, "test machine");
        assert!(md.contains("| bumps, right half empty | 8 |"));
        assert!(r.sizes.iter().all(|row| row.filters.len() == FILTER_CHOICES.len()
            && row.filters.iter().all(|f| f.bytes > 0 && f.core_mb_s > 0.0)));
        assert!(md.contains("| lambert | 16 | Gradient |"));
    }
}
