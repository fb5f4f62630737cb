//! `relume upload`: upload captures to a server and follow their fits.

use super::*;

#[derive(clap::Args)]
pub(super) struct UploadArgs {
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
    /// Store no normals: sends normals=off (the server stores the capture's
    /// photometric-stereo normals by default).
    #[arg(long)]
    no_normals: bool,
    /// Attempts per request for transient failures (connection errors, 502/503/504).
    #[arg(long, default_value_t = 5)]
    attempts: u32,
    /// Capture archives (zip, tar, tar.gz), capture folders (holding an .lp),
    /// or folders of those.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
}

pub(super) fn upload(a: UploadArgs) -> Result<()> {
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
        no_normals: a.no_normals,
        retry: relume::client::RetryPolicy {
            attempts: a.attempts.max(1),
            ..Default::default()
        },
    };
    let all_ok = tokio::runtime::Runtime::new()?.block_on(relume::client::upload::command(opts, a.json))?;
    if !all_ok {
        std::process::exit(1);
    }
    Ok(())
}
