//! Fit benchmark (issues 2 and 16): a synthetic capture of N JPEG photos; fit
//! wall time, peak RSS and CPU seconds by stage of `relume fit` (run as a
//! child process so its memory is its own; its default storage, the error
//! budget of 1, or `--lossless` or `--per-tile`, [`FitStorage`]), against the floor of only decoding the same photos with
//! the same band readers, on all cores and on one, in the same run.
//! Square captures are `synth::write_capture`'s; others (e.g. a 45 MP
//! 8192 × 5464) are rendered at most 2048 texels on their longer side and
//! upsampled ([`capture_sized`]).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use serde::Serialize;

use crate::capture::{Capture, CaptureLimits};
use crate::synth::{self, ImageFormat, Scene, SynthOptions};

/// What to measure.
#[derive(Clone, Debug)]
pub struct FitBench {
    pub width: u32,
    pub height: u32,
    /// How the fit stores its maps.
    pub storage: FitStorage,
    pub lights: Vec<usize>,
    pub quality: u8,
    pub runs: usize,
    /// Folder for the synthetic captures (reused between runs) and outputs.
    pub work: PathBuf,
    /// The relume binary to run `fit` with.
    pub exe: PathBuf,
}

/// The storage flag `relume fit` runs with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum FitStorage {
    /// No flag: the default error budget (`pipeline::DEFAULT_STORAGE`).
    Default,
    /// `--lossless`: version 1.
    Lossless,
    /// `--per-tile`: version 2 at fixed depths, streamed.
    PerTile,
}

impl FitStorage {
    /// The flag, if any.
    fn flag(self) -> Option<&'static str> {
        match self {
            FitStorage::Default => None,
            FitStorage::Lossless => Some("--lossless"),
            FitStorage::PerTile => Some("--per-tile"),
        }
    }
    /// The table's label.
    fn label(self) -> &'static str {
        match self {
            FitStorage::Default => "E = 1 (default)",
            FitStorage::Lossless => "v1 (--lossless)",
            FitStorage::PerTile => "v2 streamed (--per-tile)",
        }
    }
}

/// One row of results.
#[derive(Clone, Debug, Serialize)]
pub struct FitBenchRow {
    pub width: u32,
    pub height: u32,
    pub storage: FitStorage,
    pub lights: usize,
    pub capture_mb: f64,
    /// Decoding every photo with the fit's band readers, on all cores.
    pub decode_only_s: f64,
    /// The same on one core.
    pub decode_one_core_s: f64,
    pub fit_wall_s: f64,
    /// fit wall / decode-only on all cores.
    pub ratio: f64,
    /// fit wall / decode-only on one core.
    pub ratio_one_core: f64,
    pub peak_rss_mb: f64,
    /// Median CPU seconds of each stage of the fit (`fit --stats`).
    pub cpu_s: Vec<(String, f64)>,
    pub runs: usize,
}

/// Makes (or reuses) the synthetic capture of `lights` JPEG photos.
pub fn capture_for(work: &Path, size: u32, lights: usize, quality: u8) -> Result<PathBuf> {
    std::fs::create_dir_all(work)?;
    let path = work.join(format!("bumps_{size}_{lights}_q{quality}.zip"));
    if !path.exists() {
        synth::write_capture(
            &SynthOptions {
                scene: Scene::Bumps,
                size,
                lights: Some(lights),
                held: 0,
                ambient: false,
                seed: 1,
                format: ImageFormat::Jpeg { quality },
            },
            &path,
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(path)
}

/// The longest side a non-square bench capture's scene is rendered at.
const RENDER_SIDE: u32 = 2048;

/// Makes (or reuses) a `width × height` capture of `lights` JPEG photos
/// (a folder with `lights.lp`): the bump scene rendered at most
/// [`RENDER_SIDE`] on its longer side, upsampled bilinearly to the full size
/// (rendering 45 MP photos would take longer than fitting them) and encoded
/// at `quality` (`jpeg-encoder`, 4:4:4 from quality 90).
pub fn capture_sized(work: &Path, width: u32, height: u32, lights: usize, quality: u8) -> Result<PathBuf> {
    if width == 0 || height == 0 || width > u16::MAX as u32 || height > u16::MAX as u32 {
        bail!("a bench capture of {width}×{height} (each side 1 to 65535, JPEG's limit)");
    }
    let dir = work.join(format!("bumps_{width}x{height}_{lights}_q{quality}"));
    let lp_path = dir.join("lights.lp");
    if lp_path.exists() {
        return Ok(dir);
    }
    std::fs::create_dir_all(&dir)?;
    let f = width.max(height).div_ceil(RENDER_SIDE).max(1);
    let (sw, sh) = (width.div_ceil(f), height.div_ceil(f));
    let scene = synth::SceneData::try_new(Scene::Bumps, sw, sh, 1)?;
    let ls = synth::spread_lights(lights);
    (0..ls.len()).into_par_iter().try_for_each(|i| -> Result<()> {
        let small = scene.render(&ls[i]);
        let rgb = upsample(&small, sw, sh, width, height);
        drop(small);
        let path = dir.join(format!("p{i:03}.jpg"));
        jpeg_encoder::Encoder::new_file(&path, quality)
            .and_then(|e| e.encode(&rgb, width as u16, height as u16, jpeg_encoder::ColorType::Rgb))
            .with_context(|| format!("writing {}", path.display()))
    })?;
    // the light file last: its presence says the capture is complete
    let mut lp = format!("{}\n", ls.len());
    for (i, l) in ls.iter().enumerate() {
        lp.push_str(&format!("p{i:03}.jpg {} {} {}\n", l.x, l.y, l.z));
    }
    std::fs::write(&lp_path, lp)?;
    Ok(dir)
}

/// Bilinear upsampling of interleaved RGB in [0, 1] from sw × sh to w × h, as 8-bit.
fn upsample(v: &[f32], sw: u32, sh: u32, w: u32, h: u32) -> Vec<u8> {
    let (sw, sh, w, h) = (sw as usize, sh as usize, w as usize, h as usize);
    let mut out = vec![0u8; w * h * 3];
    // texel centres: source coordinate of output x is (x + 0.5)·sw/w − 0.5
    let coord = |x: usize, n: usize, m: usize| -> (usize, usize, f32) {
        let s = ((x as f32 + 0.5) * n as f32 / m as f32 - 0.5).max(0.0);
        let i = (s as usize).min(n - 1);
        (i, (i + 1).min(n - 1), s - i as f32)
    };
    let xs: Vec<(usize, usize, f32)> = (0..w).map(|x| coord(x, sw, w)).collect();
    for (y, row) in out.chunks_mut(w * 3).enumerate() {
        let (y0, y1, fy) = coord(y, sh, h);
        for (x, &(x0, x1, fx)) in xs.iter().enumerate() {
            for c in 0..3 {
                let at = |xx: usize, yy: usize| v[(yy * sw + xx) * 3 + c];
                let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
                let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
                let value = top * (1.0 - fy) + bottom * fy;
                row[x * 3 + c] = (value.clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
    }
    out
}

/// Decodes every image of the capture whole on all cores and drops it.
pub fn decode_whole(capture: &Path) -> Result<Duration> {
    let cap = Capture::open(capture, &CaptureLimits::default())?;
    let start = Instant::now();
    let checksum: u64 = (0..cap.lights().len())
        .into_par_iter()
        .map(|i| cap.decode(i).map(|img| img.texels() as u64))
        .collect::<Result<Vec<_>, _>>()?
        .iter()
        .sum();
    let elapsed = start.elapsed();
    if checksum == 0 {
        bail!("decoded nothing");
    }
    Ok(elapsed)
}

/// The floor: every photo read to its end with the fit's band readers
/// (`Capture::photo_rows`, 64 rows at a time, all of a thread's readers open
/// at once as in the fit), the photos spread over `threads` threads.
pub fn decode_only(capture: &Path, threads: usize) -> Result<Duration> {
    let cap = Capture::open(capture, &CaptureLimits::default())?;
    let n = cap.lights().len();
    let threads = threads.clamp(1, n.max(1));
    let start = Instant::now();
    let rows: Vec<Result<u64, crate::capture::CaptureError>> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|t| {
                let cap = &cap;
                s.spawn(move || -> Result<u64, crate::capture::CaptureError> {
                    let mut readers = (t..n)
                        .step_by(threads)
                        .map(|i| cap.photo_rows(i))
                        .collect::<Result<Vec<_>, _>>()?;
                    let mut band = crate::model::Image {
                        width: 0,
                        height: 0,
                        channels: 3,
                        data: crate::model::image::PixelData::U8(Vec::new()),
                    };
                    let mut texels = 0u64;
                    let mut left = cap.height();
                    while left > 0 {
                        for r in readers.iter_mut() {
                            r.read_band(64, &mut band)?;
                            texels += band.texels() as u64;
                        }
                        left -= 64.min(left);
                    }
                    Ok(texels)
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().expect("decode thread"))
            .collect()
    });
    let elapsed = start.elapsed();
    let texels: u64 = rows.into_iter().sum::<Result<u64, _>>()?;
    if texels == 0 {
        bail!("decoded nothing");
    }
    Ok(elapsed)
}

/// CPU seconds by stage, in the order of `pipeline::stage_cpu::STAGES`.
pub type StageSeconds = Vec<(String, f64)>;

/// Runs `relume fit --stats` (with `storage`'s flag) once; returns its
/// wall time, peak RSS and CPU seconds by stage.
pub fn fit_once(
    exe: &Path,
    capture: &Path,
    out: &Path,
    storage: FitStorage,
) -> Result<(Duration, u64, StageSeconds)> {
    let start = Instant::now();
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("fit").arg(capture).arg("-o").arg(out).arg("--stats");
    cmd.args(storage.flag());
    let output = cmd
        .output()
        .with_context(|| format!("running {}", exe.display()))?;
    let wall = start.elapsed();
    if !output.status.success() {
        bail!("relume fit failed: {}", String::from_utf8_lossy(&output.stderr));
    }
    let stats: serde_json::Value =
        serde_json::from_slice(&output.stdout).context("parsing fit --stats output")?;
    let rss = stats["peak_rss_bytes"]
        .as_u64()
        .context("no peak_rss_bytes in fit --stats")?;
    let cpu = crate::pipeline::stage_cpu::STAGES
        .iter()
        .map(|s| (s.to_string(), stats["cpu_s"][s].as_f64().unwrap_or(0.0)))
        .collect();
    Ok((wall, rss, cpu))
}

/// The median of some numbers.
fn median_f64(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

pub fn run(b: &FitBench) -> Result<Vec<FitBenchRow>> {
    let mut rows = Vec::new();
    for &n in &b.lights {
        let capture = if b.width == b.height && b.width <= synth::MAX_SIZE {
            capture_for(&b.work, b.width, n, b.quality)?
        } else {
            capture_sized(&b.work, b.width, b.height, n, b.quality)?
        };
        let out = b.work.join(format!("fit_{}x{}_{n}.relume", b.width, b.height));
        let mut decode = Vec::new();
        let mut one_core = Vec::new();
        let mut fit = Vec::new();
        let mut cpu: Vec<Vec<(String, f64)>> = Vec::new();
        let mut rss = 0u64;
        for _ in 0..b.runs.max(1) {
            decode.push(decode_only(&capture, rayon::current_num_threads())?);
            one_core.push(decode_only(&capture, 1)?);
            let (wall, peak, stages) = fit_once(&b.exe, &capture, &out, b.storage)?;
            fit.push(wall);
            cpu.push(stages);
            rss = rss.max(peak);
        }
        let (d, d1, f) = (
            super::median(decode).as_secs_f64(),
            super::median(one_core).as_secs_f64(),
            super::median(fit).as_secs_f64(),
        );
        let cpu_s = crate::pipeline::stage_cpu::STAGES
            .iter()
            .enumerate()
            .map(|(i, s)| (s.to_string(), median_f64(cpu.iter().map(|r| r[i].1).collect())))
            .collect();
        rows.push(FitBenchRow {
            width: b.width,
            height: b.height,
            storage: b.storage,
            lights: n,
            capture_mb: bytes_of(&capture)? as f64 / 1e6,
            decode_only_s: d,
            decode_one_core_s: d1,
            fit_wall_s: f,
            ratio: f / d,
            ratio_one_core: f / d1,
            peak_rss_mb: rss as f64 / 1e6,
            cpu_s,
            runs: b.runs.max(1),
        });
    }
    Ok(rows)
}

/// Bytes of a capture file, or of every file in a capture folder.
fn bytes_of(path: &Path) -> Result<u64> {
    if path.is_dir() {
        let mut total = 0;
        for e in std::fs::read_dir(path)? {
            total += e?.metadata()?.len();
        }
        Ok(total)
    } else {
        Ok(std::fs::metadata(path)?.len())
    }
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[FitBenchRow], machine: &str) -> String {
    let stages = crate::pipeline::stage_cpu::STAGES;
    let mut s = format!(
        "Machine: {machine}. Medians of {} runs.\n\n| size | archive | lights | capture MB | decode-only s (all cores) | decode-only s (1 core) | fit wall s | fit / decode | fit / 1-core decode | peak RSS MB | CPU s: {} |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        rows.first().map(|r| r.runs).unwrap_or(0),
        stages.join(" / ")
    );
    for r in rows {
        let cpu: Vec<String> = r.cpu_s.iter().map(|(_, v)| format!("{v:.2}")).collect();
        s += &format!(
            "| {0}×{10} | {11} | {1} | {2:.1} | {3:.3} | {4:.3} | {5:.3} | {6:.2} | {7:.2} | {8:.0} | {9} |\n",
            r.width,
            r.lights,
            r.capture_mb,
            r.decode_only_s,
            r.decode_one_core_s,
            r.fit_wall_s,
            r.ratio,
            r.ratio_one_core,
            r.peak_rss_mb,
            cpu.join(" / "),
            r.height,
            r.storage.label()
        );
    }
    s
}
