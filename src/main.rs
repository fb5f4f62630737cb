//! The `relume` command line: parses arguments and calls the library. Nothing
//! here computes anything the library does not offer.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use relume::archive;
use relume::codec::image_out::{self, OutputFormat};
use relume::model::{Bits, ColorMode, LightDir, Region, ValueSpace};
use relume::pipeline::{self, FitOptions, Progress};
use relume::pyramid::MipFilter;

#[derive(Parser)]
#[command(
    name = "relume",
    version,
    about = "Relightable texture fitting and streaming (colour map + PTM coefficient maps)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a synthetic capture with analytic ground truth.
    Synth(SynthArgs),
    /// Fit a capture (directory, .zip, .tar, .tar.gz) into a texture archive.
    Fit(FitArgs),
    /// Relight a texture archive under one light into an image.
    Relight(RelightArgs),
    /// Export a texture as HP .ptm, multi-channel EXR or PNG maps.
    Export(ExportArgs),
    /// Import an HP .ptm (PTM_FORMAT_LRGB or PTM_FORMAT_RGB) as a texture archive.
    Import(ImportArgs),
    /// Print a texture archive's manifest as JSON.
    Info {
        /// The texture archive.
        texture: PathBuf,
    },
    /// Run the HTTP service (API and, unless --no-worker, fitting workers).
    Serve(ServeArgs),
    /// Run only the fitting job queue (no HTTP), on a database and blob store
    /// shared with `relume serve --no-worker` replicas.
    Worker(WorkerArgs),
    /// Upload capture archives and folders to a server and follow their fits.
    Upload(UploadArgs),
    /// Show a server's recent jobs and textures, or one job or texture.
    Status(StatusArgs),
    /// Measure speed, memory and error (see README "Benchmarks").
    Bench(BenchArgs),
}

#[derive(Copy, Clone, ValueEnum)]
enum SceneArg {
    Slippery,
    Bumps,
    Lambert,
}

#[derive(Copy, Clone, ValueEnum)]
enum SynthFormat {
    Png,
    Png16,
    Jpeg,
    Exr,
}

#[derive(clap::Args)]
struct SynthArgs {
    #[arg(long, value_enum)]
    scene: SceneArg,
    /// Width and height in texels.
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Number of training lights (default: the 40 of a once-subdivided icosahedron).
    #[arg(long)]
    lights: Option<usize>,
    /// Number of held-out lights, written with ground truth beside the capture.
    #[arg(long, default_value_t = 8)]
    held: usize,
    /// Also write an ambient (colour map) photo.
    #[arg(long)]
    ambient: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Image format of the photos.
    #[arg(long, value_enum, default_value_t = SynthFormat::Png)]
    format: SynthFormat,
    /// JPEG quality.
    #[arg(long, default_value_t = 95)]
    quality: u8,
    #[arg(short, long)]
    output: PathBuf,
}

#[derive(clap::Args)]
struct FitArgs {
    /// Capture directory or archive.
    capture: PathBuf,
    /// Texture archive to write.
    #[arg(short, long)]
    output: PathBuf,
    /// Bits per stored value: 8 or 16.
    #[arg(long, default_value_t = 8)]
    bits: u32,
    /// Colour map: auto (ambient if the capture has a photo), ambient, fit.
    #[arg(long, default_value = "auto")]
    color: ColorMode,
    /// Decode sRGB to linear before fitting.
    #[arg(long)]
    linear: bool,
    /// Print the fit report as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Tile size in texels.
    #[arg(long, default_value_t = 256)]
    tile: u32,
    /// Tile border in texels.
    #[arg(long, default_value_t = 1)]
    border: u32,
    /// Relative tolerance below which singular values of the light matrix are dropped.
    #[arg(long, default_value_t = relume::model::DEFAULT_RCOND)]
    rcond: f64,
    /// Mip filter: refactor (colour × luminance re-fitted per level) or naive.
    #[arg(long, default_value = "refactor")]
    mip: MipFilter,
    /// Print wall time and peak RSS as JSON on stdout (for benchmarks).
    #[arg(long, hide = true)]
    stats: bool,
}

#[derive(clap::Args)]
struct RelightArgs {
    /// Texture archive.
    texture: PathBuf,
    /// Light direction X,Y,Z (normalised) or AZIMUTH:ELEVATION in degrees.
    #[arg(long, allow_hyphen_values = true)]
    light: String,
    /// Brightness factor.
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    k: f32,
    /// Region X,Y,W,H in level-0 texels.
    #[arg(long)]
    region: Option<String>,
    /// Mip level to relight (0 is full resolution).
    #[arg(long, conflicts_with_all = ["width", "height"])]
    level: Option<u32>,
    /// Output width: the coarsest level with at least this many texels is used,
    /// then resampled to exactly this size.
    #[arg(long)]
    width: Option<u32>,
    #[arg(long)]
    height: Option<u32>,
    /// JPEG quality.
    #[arg(long, default_value_t = 90)]
    quality: u8,
    /// Write 16-bit PNG.
    #[arg(long)]
    png16: bool,
    /// Output image: .png, .jpg/.jpeg, .webp or .exr.
    #[arg(short, long)]
    output: PathBuf,
}

/// Settings shared by `serve` and `worker`: stores and the job queue.
#[derive(clap::Args)]
struct BackendArgs {
    /// Data folder: the SQLite database and blobs by default, spool files always.
    #[arg(long, default_value = "storage")]
    data: PathBuf,
    /// Metadata database: sqlite://PATH or postgres://USER[:PASSWORD]@HOST[:PORT]/DB
    #[arg(long, env = "RELUME_DATABASE_URL", hide_env_values = true)]
    database_url: Option<String>,
    /// Blob store: file:///PATH or s3://BUCKET[/PREFIX] (credentials, region and
    /// endpoint from AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION,
    /// AWS_ENDPOINT_URL, AWS_ALLOW_HTTP).
    #[arg(long, env = "RELUME_STORAGE_URL")]
    storage_url: Option<String>,
    /// Connections in this process's database pool.
    #[arg(long, env = "RELUME_DATABASE_CONNECTIONS", default_value_t = 8)]
    database_connections: u32,
    /// Concurrent fit jobs in this process (default 1).
    #[arg(long, env = "RELUME_WORKERS")]
    workers: Option<usize>,
    /// Seconds between heartbeats of a running job (default 5).
    #[arg(long, env = "RELUME_HEARTBEAT_SECS", value_parser = secs)]
    heartbeat_secs: Option<std::time::Duration>,
    /// Seconds without a heartbeat after which a running job is re-queued
    /// (default 60; at least twice the heartbeat).
    #[arg(long, env = "RELUME_STALE_AFTER_SECS", value_parser = secs)]
    stale_after_secs: Option<std::time::Duration>,
    /// Seconds between looks at the queue of an idle worker (default 2; jobs
    /// queued by another process are found this late at most).
    #[arg(long, env = "RELUME_POLL_SECS", value_parser = secs)]
    poll_secs: Option<std::time::Duration>,
    /// Claims of a job before one whose worker keeps dying is failed (default 3).
    #[arg(long, env = "RELUME_MAX_ATTEMPTS")]
    max_attempts: Option<u32>,
}

fn secs(s: &str) -> Result<std::time::Duration, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("'{s}' is not a number of seconds"))?;
    std::time::Duration::try_from_secs_f64(v)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| format!("{s} s is not a positive duration"))
}

impl BackendArgs {
    fn config(self) -> relume::http::ServeConfig {
        let mut config = relume::http::ServeConfig::with_data_dir(&self.data);
        config.database_url = self.database_url;
        config.storage_url = self.storage_url;
        config.database_connections = self.database_connections;
        let q = &mut config.queue;
        if let Some(w) = self.workers {
            q.concurrency = w;
        }
        if let Some(d) = self.heartbeat_secs {
            q.heartbeat = d;
        }
        if let Some(d) = self.stale_after_secs {
            q.stale_after = d;
        }
        if let Some(d) = self.poll_secs {
            q.poll = d;
        }
        if let Some(n) = self.max_attempts {
            q.max_attempts = n;
        }
        config.with_env()
    }
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:8080")]
    bind: std::net::SocketAddr,
    #[command(flatten)]
    backend: BackendArgs,
    /// Serve the API only; run no fit workers (run `relume worker` elsewhere).
    #[arg(long)]
    no_worker: bool,
    /// Allowed CORS origins (comma separated; `*` for any).
    #[arg(long, value_delimiter = ',')]
    cors: Vec<String>,
}

#[derive(clap::Args)]
struct WorkerArgs {
    #[command(flatten)]
    backend: BackendArgs,
}

#[derive(clap::Args)]
struct UploadArgs {
    /// Server base URL, e.g. http://127.0.0.1:8080
    #[arg(long, env = "RELUME_SERVER")]
    server: String,
    /// Bearer token (when the server has RELUME_TOKEN set).
    #[arg(long, env = "RELUME_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Captures in flight at once (hashing, uploading or being fitted).
    #[arg(long, default_value_t = relume::client::upload::DEFAULT_JOBS)]
    jobs: usize,
    /// Upload even when the server already has the archive.
    #[arg(long)]
    force: bool,
    /// One JSON object per capture on stdout.
    #[arg(long)]
    json: bool,
    /// Name each texture after its folder or archive file.
    #[arg(long)]
    name_from_path: bool,
    /// Bits per stored value: 8 or 16 (default: the server's, 8).
    #[arg(long)]
    bits: Option<u32>,
    /// Colour map: auto, ambient or fit (default auto).
    #[arg(long)]
    color: Option<String>,
    /// Tile size (default 256).
    #[arg(long)]
    tile: Option<u32>,
    /// Attempts per request for transient failures (connection errors, 502/503/504).
    #[arg(long, default_value_t = 5)]
    attempts: u32,
    /// Capture archives (zip, tar, tar.gz), capture folders (holding an .lp),
    /// or folders of those.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
}

#[derive(clap::Args)]
struct StatusArgs {
    /// Server base URL, e.g. http://127.0.0.1:8080
    #[arg(long, env = "RELUME_SERVER")]
    server: String,
    #[arg(long, env = "RELUME_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Print the server's JSON.
    #[arg(long)]
    json: bool,
    /// A job id or texture id (default: the recent jobs and textures).
    id: Option<String>,
}

#[derive(clap::Args)]
struct BenchArgs {
    #[command(subcommand)]
    which: BenchCommand,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Fit wall time and peak RSS against decode-only (issue 2's benchmark).
    Fit {
        #[arg(long, default_value_t = 2048)]
        size: u32,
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
}

#[derive(Copy, Clone, ValueEnum)]
enum ExportFormat {
    Ptm,
    Exr,
    Png,
}

#[derive(clap::Args)]
struct ExportArgs {
    texture: PathBuf,
    #[arg(long, value_enum)]
    format: ExportFormat,
    #[arg(long, default_value_t = 0)]
    level: u32,
    /// Output file (.ptm, .exr) or folder (png).
    #[arg(short, long)]
    output: PathBuf,
}

#[derive(clap::Args)]
struct ImportArgs {
    /// An HP .ptm file.
    input: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, default_value_t = 8)]
    bits: u32,
    #[arg(long, default_value_t = 256)]
    tile: u32,
}

fn main() {
    let cli = Cli::parse();
    // The serving benchmark runs the server in this process: one log line per
    // request would be part of every timing, so it logs warnings only unless
    // RUST_LOG says otherwise.
    let default_filter = match cli.command {
        Command::Bench(BenchArgs {
            which: BenchCommand::Serve { .. },
        }) => "warn",
        _ => "info",
    };
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default_filter.into());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth(a) => synth(a),
        Command::Fit(a) => fit(a),
        Command::Relight(a) => relight(a),
        Command::Export(a) => export(a),
        Command::Import(a) => import(a),
        Command::Bench(b) => bench(b),
        Command::Serve(a) => {
            let mut config = a.backend.config();
            config.bind = a.bind;
            config.no_worker = a.no_worker;
            config.cors_origins = a.cors;
            tokio::runtime::Runtime::new()?.block_on(relume::http::serve(config))
        }
        Command::Worker(a) => {
            tokio::runtime::Runtime::new()?.block_on(relume::http::work(a.backend.config()))
        }
        Command::Upload(a) => {
            let opts = relume::client::UploadOptions {
                server: a.server,
                token: a.token,
                paths: a.paths,
                jobs: a.jobs,
                force: a.force,
                name_from_path: a.name_from_path,
                bits: a.bits,
                color: a.color,
                tile: a.tile,
                retry: relume::client::RetryPolicy {
                    attempts: a.attempts.max(1),
                    ..Default::default()
                },
            };
            let all_ok =
                tokio::runtime::Runtime::new()?.block_on(relume::client::upload::command(opts, a.json))?;
            if !all_ok {
                std::process::exit(1);
            }
            Ok(())
        }
        Command::Status(a) => Ok(tokio::runtime::Runtime::new()?.block_on(
            relume::client::status::command(&a.server, a.token, a.id.as_deref(), a.json),
        )?),
        Command::Info { texture } => {
            let (index, _) = open_texture(&texture)?;
            println!("{}", serde_json::to_string_pretty(&index.manifest)?);
            Ok(())
        }
    }
}

fn synth(a: SynthArgs) -> Result<()> {
    use relume::synth::{ImageFormat, Scene, SynthOptions};
    let opts = SynthOptions {
        scene: match a.scene {
            SceneArg::Slippery => Scene::Slippery,
            SceneArg::Bumps => Scene::Bumps,
            SceneArg::Lambert => Scene::Lambert,
        },
        size: a.size,
        lights: a.lights,
        held: a.held,
        ambient: a.ambient,
        seed: a.seed,
        format: match a.format {
            SynthFormat::Png => ImageFormat::Png8,
            SynthFormat::Png16 => ImageFormat::Png16,
            SynthFormat::Jpeg => ImageFormat::Jpeg { quality: a.quality },
            SynthFormat::Exr => ImageFormat::Exr,
        },
    };
    let out = relume::synth::write_capture(&opts, &a.output)
        .with_context(|| format!("writing synthetic capture {}", a.output.display()))?;
    eprintln!(
        "wrote {} ({} lights){}",
        out.capture.display(),
        out.train_lights.len(),
        out.held
            .as_ref()
            .map(|h| format!(
                ", held-out ground truth {} ({} lights)",
                h.display(),
                out.held_lights.len()
            ))
            .unwrap_or_default()
    );
    Ok(())
}

/// A terminal progress bar (indicatif), silent when stderr is not a terminal.
struct BarProgress(Option<indicatif::ProgressBar>);

impl BarProgress {
    fn new() -> BarProgress {
        if !std::io::stderr().is_terminal() {
            return BarProgress(None);
        }
        let bar = indicatif::ProgressBar::new(1000);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} {msg:10} [{bar:40}] {percent:>3}% {elapsed}")
                .expect("static template")
                .progress_chars("=> "),
        );
        BarProgress(Some(bar))
    }
}

impl Progress for BarProgress {
    fn report(&self, stage: &str, fraction: f64) -> bool {
        if let Some(bar) = &self.0 {
            bar.set_message(stage.to_string());
            bar.set_position((fraction.clamp(0.0, 1.0) * 1000.0) as u64);
        }
        true
    }
}

impl Drop for BarProgress {
    fn drop(&mut self) {
        if let Some(bar) = &self.0 {
            bar.finish_and_clear();
        }
    }
}

/// Writes a file through a temporary sibling that is renamed into place only
/// when `write` succeeds, so a failure leaves no partial output.
fn write_atomically<T>(path: &Path, write: impl FnOnce(&mut std::fs::File) -> Result<T>) -> Result<T> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".relume-")
        .tempfile_in(dir)
        .with_context(|| format!("cannot create a file in {}", dir.display()))?;
    let value = write(tmp.as_file_mut())?;
    tmp.as_file().sync_all()?;
    // temporary files are created 0600; outputs get the usual 0644
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644))?;
    }
    tmp.persist(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(value)
}

fn fit(a: FitArgs) -> Result<()> {
    let opts = FitOptions {
        bits: Bits::from_u32(a.bits)?,
        color: a.color,
        space: if a.linear {
            ValueSpace::Linear
        } else {
            ValueSpace::Encoded
        },
        tile_size: a.tile,
        border: a.border,
        rcond: a.rcond,
        mip_filter: a.mip,
        ..FitOptions::default()
    };
    if a.tile < 16 || a.tile > 4096 {
        bail!("--tile {} is outside 16..4096", a.tile);
    }
    let started = std::time::Instant::now();
    let progress = BarProgress::new();
    let (_, report) = write_atomically(&a.output, |file| {
        let mut out = std::io::BufWriter::new(file);
        let r = pipeline::fit_to_archive(&a.capture, &opts, &progress, &mut out)
            .with_context(|| format!("fitting {}", a.capture.display()))?;
        use std::io::Write;
        out.flush()?;
        Ok(r)
    })?;
    drop(progress);
    if a.stats {
        let stats = serde_json::json!({
            "wall_s": started.elapsed().as_secs_f64(),
            "peak_rss_bytes": relume::bench::peak_rss_bytes(),
        });
        println!("{stats}");
    } else if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        let c = &report.conditioning;
        eprintln!(
            "fitted {}×{} from {} lights: rank {}/6, condition {:.3e}, training RMSE {:.3} ({}), colour {:?}",
            report.width,
            report.height,
            c.lights,
            c.rank,
            c.condition_number,
            report.training_rmse,
            if report.rmse_unit == 255.0 {
                "8-bit units"
            } else {
                "linear units"
            },
            report.color_mode
        );
        for w in &report.warnings {
            eprintln!("warning: {w}");
        }
    }
    Ok(())
}

fn open_texture(path: &Path) -> Result<(archive::ArchiveIndex, std::fs::File)> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let index = archive::open(&file).with_context(|| format!("reading texture {}", path.display()))?;
    Ok((index, file))
}

fn relight(a: RelightArgs) -> Result<()> {
    let light = LightDir::parse(&a.light)?;
    let region = a.region.as_deref().map(Region::parse).transpose()?;
    let format = match OutputFormat::from_path(&a.output, a.png16)? {
        OutputFormat::Jpeg { .. } => OutputFormat::Jpeg { quality: a.quality },
        other => other,
    };
    let (index, file) = open_texture(&a.texture)?;
    let pick = pipeline::pick_level(&index.manifest, region, a.level, a.width, a.height)?;
    let mut img = pipeline::relight_archive(&index, &file, pick, &light, a.k)?;
    let region0 = region.unwrap_or(Region::full(index.manifest.width, index.manifest.height));
    if let Some((w, h)) = pipeline::output_size(region0, a.width, a.height) {
        img = pipeline::resample(&img, w, h);
    }
    let space = index.manifest.value_space;
    write_atomically(&a.output, |file| {
        use std::io::Write;
        file.write_all(&image_out::encode(&img, space, format)?)?;
        Ok(())
    })?;
    eprintln!(
        "wrote {} ({}×{}, level {})",
        a.output.display(),
        img.width,
        img.height,
        pick.level
    );
    Ok(())
}

fn export(a: ExportArgs) -> Result<()> {
    let (index, file) = open_texture(&a.texture)?;
    let m = &index.manifest;
    let info = m
        .levels
        .get(a.level as usize)
        .with_context(|| format!("level {} is outside 0..{}", a.level, m.levels.len()))?;
    let maps = archive::read_region(&index, &file, a.level, Region::full(info.width, info.height))?;
    match a.format {
        ExportFormat::Ptm => {
            let bytes = relume::interchange::ptm::write_lrgb(&maps.dequantise())?;
            write_atomically(&a.output, |f| {
                use std::io::Write;
                f.write_all(&bytes)?;
                Ok(())
            })?;
        }
        ExportFormat::Exr => relume::interchange::exr_maps::write_exr(&maps.dequantise(), &a.output)?,
        ExportFormat::Png => relume::interchange::png_maps::write_png_maps(&maps, &a.output)?,
    }
    eprintln!("wrote {}", a.output.display());
    Ok(())
}

fn import(a: ImportArgs) -> Result<()> {
    let bytes = std::fs::read(&a.input).with_context(|| format!("cannot read {}", a.input.display()))?;
    let maps =
        relume::interchange::ptm::read(&bytes).with_context(|| format!("reading {}", a.input.display()))?;
    let opts = FitOptions {
        bits: Bits::from_u32(a.bits)?,
        tile_size: a.tile,
        ..FitOptions::default()
    };
    let residual = vec![0f32; maps.width as usize * maps.height as usize];
    let pyr = relume::pyramid::build_from(maps, residual, opts.mip_filter);
    let fitted = pipeline::quantise_pyramid(
        pyr,
        &opts,
        pipeline::TextureInfo {
            title: a.input.file_stem().map(|s| s.to_string_lossy().into_owned()),
            lights: vec![],
            value_space: ValueSpace::Encoded,
            report: None,
        },
    )?;
    write_atomically(&a.output, |f| {
        let mut out = std::io::BufWriter::new(f);
        pipeline::write_texture(&fitted, &opts, &mut out)?;
        use std::io::Write;
        out.flush()?;
        Ok(())
    })?;
    eprintln!("wrote {}", a.output.display());
    Ok(())
}

fn bench(b: BenchArgs) -> Result<()> {
    match b.which {
        BenchCommand::Fit {
            size,
            lights,
            quality,
            runs,
            work,
        } => {
            let machine = relume::bench::machine();
            let rows = relume::bench::fit::run(&relume::bench::fit::FitBench {
                size,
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
            lights,
            quality,
            seconds,
            clients,
            work,
            json,
        } => {
            let report = relume::bench::serve::run(&relume::bench::serve::ServeBench {
                size,
                tile,
                preview_large,
                preview_small,
                preview_width,
                lights,
                quality,
                phase: std::time::Duration::from_secs_f64(seconds.max(0.0)),
                clients,
                work,
            })?;
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_vec_pretty(&report)?)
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
    }
}
