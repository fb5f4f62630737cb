//! `relume bench`: speed, memory and error measurements.

use super::*;

#[derive(clap::Args)]
pub(super) struct BenchArgs {
    #[command(subcommand)]
    pub(super) which: BenchCommand,
}

#[derive(Subcommand)]
pub(super) enum BenchCommand {
    /// Fit wall time and peak RSS against decode-only (issue 2's benchmark).
    Fit {
        /// Side of a square capture (see --width, --height).
        #[arg(long, default_value_t = 2048)]
        size: u32,
        /// Width of the capture (default: --size).
        #[arg(long)]
        width: Option<u32>,
        /// Height of the capture (default: --size).
        #[arg(long)]
        height: Option<u32>,
        /// Fit with `relume fit --per-tile` (the streamed version-2 fit at
        /// fixed depths; default: the default error budget).
        #[arg(long, conflicts_with = "lossless")]
        per_tile: bool,
        /// Fit with `relume fit --lossless` (version 1).
        #[arg(long)]
        lossless: bool,
        /// Light counts to measure, comma separated.
        #[arg(long, value_delimiter = ',', default_value = "40,160")]
        lights: Vec<usize>,
        #[arg(long, default_value_t = 95)]
        quality: u8,
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Folder for synthetic captures (reused) and outputs.
        #[arg(long, default_value = "target/bench")]
        work: PathBuf,
    },
    /// Archive bytes per texel, encode/decode throughput and the mip error table (issue 3's benchmark).
    Archive {
        /// Side of the square synthetic scenes.
        #[arg(long, default_value_t = 1024)]
        size: u32,
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Held-out lights of the mip error.
        #[arg(long, default_value_t = 24)]
        held: usize,
    },
    /// Relit tiles and previews over loopback HTTP against their floors (issue 4's benchmark).
    Serve {
        /// Side of the texture whose relit tiles are timed.
        #[arg(long, default_value_t = 2048)]
        size: u32,
        #[arg(long, default_value_t = 256)]
        tile: u32,
        /// Sides of the large and small textures of the preview comparison.
        #[arg(long, default_value_t = 4096)]
        preview_large: u32,
        #[arg(long, default_value_t = 512)]
        preview_small: u32,
        #[arg(long, default_value_t = 512)]
        preview_width: u32,
        /// Side of the one cold preview of the large texture.
        #[arg(long, default_value_t = 1024)]
        cold_preview_width: u32,
        /// Lights of the synthetic captures.
        #[arg(long, default_value_t = 8)]
        lights: usize,
        /// JPEG quality of relit tiles and previews.
        #[arg(long, default_value_t = 90)]
        quality: u8,
        /// Seconds each phase runs.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Clients of the concurrent phase.
        #[arg(long, default_value_t = 16)]
        clients: usize,
        /// Folder for synthetic captures (reused).
        #[arg(long, default_value = "target/bench")]
        work: PathBuf,
        /// Also write the figures as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Bytes of spare core buffers (the server's `cache.spare_bytes`; 0:
        /// none, each tile decoded for the first time into new memory).
        #[arg(long, default_value_t = relume::http::CacheSizes::default().spare_bytes)]
        spare_bytes: u64,
        /// What sends the timed requests: `wrk` (an external process; `auto`
        /// picks it when it is on the PATH), `in-process` (reqwest clients in
        /// the benchmark's process), or a path to a wrk binary.
        #[arg(long, default_value = "auto")]
        load_generator: String,
    },
    /// Settings against accuracy on ground truth: fit, storage, mip, serving and
    /// stability; writes results.csv, results.md and plots (issue 5's benchmark).
    Sweep {
        /// The small sweep (256², fewer light counts): under 2 minutes.
        #[arg(long)]
        quick: bool,
        /// Folder for results.csv, results.md and the PNG plots.
        #[arg(long)]
        out: PathBuf,
        /// Side of the full sweep's large fits (0: none).
        #[arg(long, default_value_t = 2048)]
        large: u32,
        /// Folder for the synthetic captures (reused between runs).
        #[arg(long, default_value = "target/bench/sweep")]
        work: PathBuf,
        /// A tiny sweep at this side instead (for tests and smoke runs).
        #[arg(long, hide = true)]
        size: Option<u32>,
    },
    /// The model ladder per rung and `auto` on the synth scenes: held-out
    /// RMSE, fit time, coefficients per texel (issue 19's benchmark).
    Ladder {
        /// Side of the square synthetic scenes.
        #[arg(long, default_value_t = 1024)]
        size: u32,
        /// Repetitions per timing (the median is reported).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Cross-validation folds of `auto` (0: leave-one-out).
        #[arg(long, default_value_t = relume::model::ladder::LEAVE_ONE_OUT)]
        folds: usize,
        /// `auto` validates every STRIDE-th texel in each direction.
        #[arg(long, default_value_t = relume::model::ladder::CvOptions::default().stride)]
        stride: u32,
        /// The chooser's error budget E (8-bit units, as `fit --max-error`):
        /// the fewest bytes among the rungs within E or within the CV noise
        /// of the best (docs/MODEL.md §5).
        #[arg(long, default_value_t = relume::model::ladder::DEFAULT_BUDGET)]
        budget: f64,
        /// Store the ptm and auto archives within this error budget (as
        /// `fit --model X --max-error E`, docs/FORMAT.md §9.5); default:
        /// the fit's default budget.
        #[arg(long, value_name = "E", conflicts_with = "lossless")]
        max_error: Option<f32>,
        /// Store them as `fit --lossless` does (8-bit planes per tile range).
        #[arg(long)]
        lossless: bool,
        /// Also write the figures as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

pub(super) fn bench(b: BenchArgs) -> Result<()> {
    match b.which {
        BenchCommand::Fit {
            size,
            width,
            height,
            per_tile,
            lossless,
            lights,
            quality,
            runs,
            work,
        } => {
            use relume::bench::fit::FitStorage;
            let storage = match (per_tile, lossless) {
                (true, _) => FitStorage::PerTile,
                (false, true) => FitStorage::Lossless,
                (false, false) => FitStorage::Default,
            };
            let machine = relume::bench::machine();
            let rows = relume::bench::fit::run(&relume::bench::fit::FitBench {
                width: width.unwrap_or(size),
                height: height.unwrap_or(size),
                storage,
                lights,
                quality,
                runs,
                work,
                exe: std::env::current_exe()?,
            })?;
            println!("{}", relume::bench::fit::markdown(&rows, &machine));
            Ok(())
        }
        BenchCommand::Archive { size, runs, held } => {
            let b = relume::bench::archive::ArchiveBench {
                size,
                runs,
                held_lights: held,
            };
            let report = relume::bench::archive::run(&b)?;
            println!(
                "{}",
                relume::bench::archive::markdown(&report, &b, &relume::bench::machine())
            );
            Ok(())
        }
        BenchCommand::Serve {
            size,
            tile,
            preview_large,
            preview_small,
            preview_width,
            cold_preview_width,
            lights,
            quality,
            seconds,
            clients,
            work,
            json,
            spare_bytes,
            load_generator,
        } => {
            use relume::bench::serve::LoadGenerator;
            let load = match load_generator.as_str() {
                "auto" => LoadGenerator::detect(),
                "in-process" => LoadGenerator::InProcess,
                "wrk" => match LoadGenerator::detect() {
                    LoadGenerator::InProcess => {
                        anyhow::bail!("--load-generator wrk: no wrk on the PATH (apt-get install wrk)")
                    }
                    wrk => wrk,
                },
                path if std::path::Path::new(path).is_file() => LoadGenerator::Wrk(path.into()),
                other => anyhow::bail!(
                    "--load-generator {other:?}: expected auto, wrk, in-process or the path of a wrk binary"
                ),
            };
            let report = relume::bench::serve::run(&relume::bench::serve::ServeBench {
                size,
                tile,
                preview_large,
                preview_small,
                preview_width,
                cold_preview_width,
                lights,
                quality,
                phase: std::time::Duration::from_secs_f64(seconds.max(0.0)),
                clients,
                work,
                load,
                spare_bytes,
            })?;
            if let Some(path) = json {
                relume::atomic_file::write_bytes(&path, &serde_json::to_vec_pretty(&report)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            println!("{}", relume::bench::serve::markdown(&report));
            Ok(())
        }
        BenchCommand::Sweep {
            quick,
            out,
            large,
            work,
            size,
        } => {
            use relume::bench::sweep::{self, SweepOptions};
            let opts = match (size, quick) {
                (Some(size), _) => SweepOptions::tiny(size, work, out),
                (None, true) => SweepOptions::quick(work, out),
                (None, false) => SweepOptions::full(work, out, (large > 0).then_some(large)),
            };
            let report = sweep::run(&opts, &|line| eprintln!("{line}"))?;
            println!("{}", sweep::markdown(&report));
            eprintln!(
                "wrote results.csv, results.md and plots to {}",
                opts.out.display()
            );
            Ok(())
        }
        BenchCommand::Ladder {
            size,
            runs,
            folds,
            stride,
            budget,
            max_error,
            lossless,
            json,
        } => {
            use relume::bench::ladder::{self, LadderBench};
            let mut b = LadderBench::new(size);
            b.reps = runs;
            b.cv.folds = folds;
            b.cv.stride = stride;
            b.rule.budget = budget;
            // the archives as `relume fit` stores them unless told otherwise
            b.max_error = match (lossless, max_error, relume::pipeline::DEFAULT_STORAGE) {
                (true, _, _) => None,
                (false, Some(e), _) => Some(e),
                (false, None, relume::pipeline::Storage::Budget(e)) => Some(e),
                (false, None, _) => None,
            };
            let report = ladder::run(&b, &|line| eprintln!("{line}"))?;
            if let Some(path) = json {
                relume::atomic_file::write_bytes(&path, &serde_json::to_vec_pretty(&report)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            println!("{}", ladder::markdown(&report, &b));
            Ok(())
        }
    }
}
