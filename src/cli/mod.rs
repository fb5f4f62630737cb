//! The `relume` command line: parses arguments and calls the library. Nothing
//! here computes anything the library does not offer. One module per command,
//! its clap arguments beside its handler; this one holds the command enum, the
//! dispatch and the helpers several commands share.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use relume::archive;
use relume::codec::image_out::{self, OutputFormat};
use relume::model::{Bits, ColorMode, LightDir, Region, ValueSpace};
use relume::pipeline::{self, FitOptions, Progress};
use relume::pyramid::MipFilter;

mod bench;
mod export;
mod fit;
mod from_normals;
mod import;
mod relight;
mod serve;
mod share;
mod status;
mod synth;
mod token;
mod upload;

use bench::{BenchArgs, BenchCommand};
use export::ExportArgs;
use fit::FitArgs;
use from_normals::FromNormalsArgs;
use import::ImportArgs;
use relight::RelightArgs;
use serve::{ServeArgs, WorkerArgs};
use share::ShareArgs;
use status::StatusArgs;
use synth::SynthArgs;
use token::TokenArgs;
use upload::UploadArgs;

#[derive(Parser)]
#[command(
    name = "relume",
    version,
    about = "Relightable texture fitting and streaming (colour map + PTM coefficient maps)"
)]
pub struct Cli {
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
    /// Export a texture as HP .ptm, multi-channel EXR, PNG maps, KTX2, a web-format folder or a normal map.
    Export(ExportArgs),
    /// Import an HP .ptm (PTM_FORMAT_LRGB or PTM_FORMAT_RGB) as a texture archive.
    Import(ImportArgs),
    /// Make a texture archive from a tangent-space normal map and an optional albedo map.
    FromNormals(FromNormalsArgs),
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
    /// Create, list or revoke scoped API tokens (on the server's database).
    Token(TokenArgs),
    /// Print a signed viewer link to one texture, valid for --ttl.
    Share(ShareArgs),
    /// Measure speed, memory and error (see README "Benchmarks").
    Bench(BenchArgs),
}

/// Parses the command line, sets up logging and runs the command.
pub fn main() -> Result<()> {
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
    run(cli)
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Synth(a) => synth::synth(a),
        Command::Fit(a) => fit::fit(a),
        Command::Relight(a) => relight::relight(a),
        Command::Export(a) => export::export(a),
        Command::Import(a) => import::import(a),
        Command::FromNormals(a) => from_normals::from_normals(a),
        Command::Bench(b) => bench::bench(b),
        Command::Serve(a) => serve::serve(a),
        Command::Worker(a) => serve::worker(a),
        Command::Upload(a) => upload::upload(a),
        Command::Status(a) => status::status(a),
        Command::Token(a) => token::token(a),
        Command::Share(a) => share::share(a),
        Command::Info { texture } => {
            let (index, _) = open_texture(&texture)?;
            println!("{}", serde_json::to_string_pretty(&index.manifest)?);
            Ok(())
        }
    }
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

/// Writes a file with [`relume::atomic_file`]: a failure leaves no partial output.
fn write_atomically<T>(path: &Path, write: impl FnOnce(&mut std::fs::File) -> Result<T>) -> Result<T> {
    let mut out = relume::atomic_file::AtomicFile::create(path).with_context(|| {
        format!(
            "cannot create a file in {}",
            relume::atomic_file::folder_of(path).display()
        )
    })?;
    let value = write(out.file())?;
    out.commit()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(value)
}

fn open_texture(path: &Path) -> Result<(archive::ArchiveIndex, std::fs::File)> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let index = archive::open(&file).with_context(|| format!("reading texture {}", path.display()))?;
    Ok((index, file))
}

/// An error and its causes on one line, each cause once: many of the crate's
/// errors already show their source in their own message (`"{file}: {source}"`),
/// which `{:#}` would print a second time.
pub(crate) fn describe(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let cause = cause.to_string();
        if !text.contains(&cause) {
            text.push_str(": ");
            text.push_str(&cause);
        }
    }
    text
}
