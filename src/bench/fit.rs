//! Fit benchmark (issue 2): a synthetic capture of N JPEG photos; fit wall time
//! and peak RSS of `relume fit` (run as a child process so its memory is its
//! own), against the floor of only decoding the same images with the same
//! decoder on all cores, in the same run.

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
    pub size: u32,
    pub lights: Vec<usize>,
    pub quality: u8,
    pub runs: usize,
    /// Folder for the synthetic captures (reused between runs) and outputs.
    pub work: PathBuf,
    /// The relume binary to run `fit` with.
    pub exe: PathBuf,
}

/// One row of results.
#[derive(Clone, Debug, Serialize)]
pub struct FitBenchRow {
    pub size: u32,
    pub lights: usize,
    pub capture_mb: f64,
    pub decode_only_s: f64,
    pub fit_wall_s: f64,
    pub ratio: f64,
    pub peak_rss_mb: f64,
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

/// Decodes every image of the capture on all cores and drops it: the floor.
pub fn decode_only(capture: &Path) -> Result<Duration> {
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

/// Runs `relume fit --stats` once; returns its wall time and peak RSS.
pub fn fit_once(exe: &Path, capture: &Path, out: &Path) -> Result<(Duration, u64)> {
    let start = Instant::now();
    let output = std::process::Command::new(exe)
        .arg("fit")
        .arg(capture)
        .arg("-o")
        .arg(out)
        .arg("--stats")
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
    Ok((wall, rss))
}

pub fn run(b: &FitBench) -> Result<Vec<FitBenchRow>> {
    let mut rows = Vec::new();
    for &n in &b.lights {
        let capture = capture_for(&b.work, b.size, n, b.quality)?;
        let out = b.work.join(format!("fit_{}_{n}.relume", b.size));
        let mut decode = Vec::new();
        let mut fit = Vec::new();
        let mut rss = 0u64;
        for _ in 0..b.runs.max(1) {
            decode.push(decode_only(&capture)?);
            let (wall, peak) = fit_once(&b.exe, &capture, &out)?;
            fit.push(wall);
            rss = rss.max(peak);
        }
        let (d, f) = (
            super::median(decode).as_secs_f64(),
            super::median(fit).as_secs_f64(),
        );
        rows.push(FitBenchRow {
            size: b.size,
            lights: n,
            capture_mb: std::fs::metadata(&capture)?.len() as f64 / 1e6,
            decode_only_s: d,
            fit_wall_s: f,
            ratio: f / d,
            peak_rss_mb: rss as f64 / 1e6,
            runs: b.runs.max(1),
        });
    }
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[FitBenchRow], machine: &str) -> String {
    let mut s = format!(
        "Machine: {machine}. Medians of {} runs.\n\n| size | lights | capture MB | decode-only s | fit wall s | fit / decode | peak RSS MB |\n|---|---|---|---|---|---|---|\n",
        rows.first().map(|r| r.runs).unwrap_or(0)
    );
    for r in rows {
        s += &format!(
            "| {0}×{0} | {1} | {2:.1} | {3:.3} | {4:.3} | {5:.2} | {6:.0} |\n",
            r.size, r.lights, r.capture_mb, r.decode_only_s, r.fit_wall_s, r.ratio, r.peak_rss_mb
        );
    }
    s
}
