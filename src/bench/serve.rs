//! Serving benchmark (issue 4): `relume serve` started in this process on a
//! loopback port with a temporary data folder, textures fitted through the
//! real upload route, then timed with a real HTTP client (reqwest, HTTP/1.1
//! keep-alive) over loopback, each phase bounded in time:
//!
//! - **cold tile**: one client, relit 256×256 JPEG tiles (`relit.jpg`) of tiles
//!   never requested before (each request a new tile and a new light: read,
//!   decode, relight, encode);
//! - **cold**: one client, every request a new light on a tile already decoded,
//!   so no relit response is cached (the decoded tiles are: one warm-up pass
//!   over the tiles first, as for a viewer that has the tiles);
//! - **warm**: the same with a few repeated lights (relit-cache hits);
//! - **floor**: in the same run, JPEG-encoding the same relit 256×256 tile's
//!   8-bit samples alone with the same encoder (`codec::image_out`,
//!   libjpeg-turbo, 4:2:0), and beside it the other parts alone: decoding the
//!   stored tile, the server's evaluator, the reference one (`model::relight`);
//! - **concurrent**: N clients (default 16) at once, cold lights: throughput,
//!   latency percentiles and errors, against what the floor allows on all
//!   cores (cores ÷ floor);
//! - **preview**: a 512×512 JPEG preview (`relight?width=512`, cold lights) of
//!   a large texture (default 4096²) against one of a 512² texture.
//!
//! The timed phases are driven by an **external load generator**, `wrk` (a
//! separate process, with the Lua script `benches/relit.lua` embedded here
//! and written beside the captures), when it is on the PATH or given with
//! `--load-generator wrk`; otherwise by reqwest clients in this process, and
//! the report says which. wrk still shares the machine's cores with the
//! server, but not its process, its allocator or its tokio runtime, and the
//! RSS figure is then the server's alone. Nothing here asserts a time.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use crate::codec::image_out::{self, OutputFormat};
use crate::codec::tile::Group;
use crate::http::metrics::{RelitPath, RelitStagesSnapshot};
use crate::http::{ServeConfig, Server};
use crate::model::{LightDir, Region};

/// What to measure.
#[derive(Clone, Debug)]
pub struct ServeBench {
    /// Side of the texture whose tiles are relit.
    pub size: u32,
    /// Tile size of the textures (the relit tiles are this size).
    pub tile: u32,
    /// Side of the large and the small texture of the preview comparison.
    pub preview_large: u32,
    pub preview_small: u32,
    /// Side of the preview image.
    pub preview_width: u32,
    /// Side of the one cold preview of the large texture (its first request,
    /// at a level no earlier phase decoded).
    pub cold_preview_width: u32,
    /// Lights of the synthetic captures (few: only the serving is measured).
    pub lights: usize,
    /// JPEG quality of relit tiles and previews.
    pub quality: u8,
    /// Time bound of each phase.
    pub phase: Duration,
    /// Clients of the concurrent phase.
    pub clients: usize,
    /// Folder for the synthetic captures (reused between runs).
    pub work: PathBuf,
    /// What sends the timed requests.
    pub load: LoadGenerator,
    /// The server's spare core buffers (`cache.spare_bytes`).
    pub spare_bytes: u64,
}

/// The client side of the timed phases.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LoadGenerator {
    /// reqwest clients in the benchmark's (and the server's) process.
    InProcess,
    /// The `wrk` program at this path, in its own process.
    Wrk(PathBuf),
}

impl LoadGenerator {
    /// `wrk` when it is on the PATH, else the in-process clients.
    pub fn detect() -> LoadGenerator {
        std::env::var_os("PATH")
            .into_iter()
            .flat_map(|paths| std::env::split_paths(&paths).collect::<Vec<_>>())
            .map(|dir| dir.join("wrk"))
            .find(|p| p.is_file())
            .map_or(LoadGenerator::InProcess, LoadGenerator::Wrk)
    }
}

/// The wrk script of the timed phases (its arguments are documented in it).
const WRK_SCRIPT: &str = include_str!("../../benches/relit.lua");

/// Latencies of one phase.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Latencies {
    pub requests: usize,
    pub errors: usize,
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// Successful requests per second over the phase's wall time.
    pub per_second: f64,
}

/// The server's own stage profile of one phase's computed relit responses
/// (`http::metrics::RelitStages`, the difference of two snapshots).
#[derive(Clone, Debug, Default, Serialize)]
pub struct StageProfile {
    /// Responses computed in the phase on its path.
    pub responses: u64,
    /// Mean milliseconds per response of each stage, in the order of the path.
    pub stages_ms: Vec<(String, f64)>,
}

impl StageProfile {
    fn of(d: &RelitStagesSnapshot, path: RelitPath) -> StageProfile {
        StageProfile {
            responses: d.responses(path),
            stages_ms: d
                .stage_means_ms(path)
                .into_iter()
                .map(|(n, ms)| (n.to_string(), ms))
                .collect(),
        }
    }

    /// The stages' sum: the server's time for a response, from its tiles'
    /// claim to its hashed body.
    pub fn total_ms(&self) -> f64 {
        self.stages_ms.iter().fold(0.0, |sum, (_, ms)| sum + ms)
    }
}

/// Everything measured in one run.
#[derive(Clone, Debug, Serialize)]
pub struct ServeBenchReport {
    pub machine: String,
    pub cores: usize,
    pub encoder: String,
    /// What sent the timed requests: `wrk …` (its version line) or `in-process reqwest`.
    pub load_generator: String,
    pub size: u32,
    pub tile: u32,
    pub quality: u8,
    pub phase_seconds: f64,
    /// The server's spare core buffers, bytes (`cache.spare_bytes`).
    pub spare_bytes: u64,
    /// Median time to JPEG-encode the relit tile alone.
    pub floor_ms: f64,
    /// Median time to relight the decoded tile alone (`model::relight`).
    pub evaluate_ms: f64,
    /// Median time to decode the stored tile into its core alone (the same
    /// tile over and over: its payload, the scratch buffers and a freed
    /// core's memory at hand).
    pub decode_ms: f64,
    /// Median time to decode a tile never decoded before into a new core
    /// kept alive, as the decoded-tile cache keeps it (each tile of level 0
    /// once, up to 256).
    pub decode_new_ms: f64,
    /// As `decode_new_ms`, each core decoded into a spare buffer touched
    /// before the decode (`relit::SparePlanes`), as the server does.
    pub decode_spare_ms: f64,
    /// Median time of zstd alone on the tile's colour and coefficient
    /// blocks (into a warm buffer): the floor of a decode.
    pub zstd_ms: f64,
    /// Median positional read of a tile's stored payload from the archive
    /// file (from the page cache), each tile of level 0 once.
    pub read_ms: f64,
    /// Median time of the server's evaluator alone (core to 8-bit samples).
    pub relight8_ms: f64,
    /// Tiles never requested before, new light each.
    pub cold_tile: Latencies,
    /// Of the cold-tile phase's decodes: (into a spare core buffer, into new
    /// memory because no spare was ready).
    pub cold_tile_spares: (u64, u64),
    /// The server's stages of the cold-tile phase's responses.
    pub cold_tile_stages: StageProfile,
    /// Decoded tiles, new light each.
    pub cold: Latencies,
    /// The server's stages of the decoded-tile phase's responses.
    pub cold_stages: StageProfile,
    pub warm: Latencies,
    pub clients: usize,
    pub concurrent: Latencies,
    /// cores ÷ floor, in requests per second.
    pub floor_throughput: f64,
    pub preview_large: u32,
    pub preview_small: u32,
    pub preview_width: u32,
    pub preview_large_ms: f64,
    pub preview_small_ms: f64,
    pub cold_preview_width: u32,
    /// The large texture's first preview of `cold_preview_width`: nothing of
    /// its level decoded before (one request per run).
    pub cold_preview_ms: f64,
    /// Resident memory of this process after the concurrent phase, and its
    /// peak, in MiB (Linux; 0 elsewhere): the server's alone with wrk, the
    /// server's and the clients' in process.
    pub rss_mib: f64,
    pub peak_rss_mib: f64,
}

/// (VmRSS, VmHWM) of this process in MiB, from /proc/self/status.
fn rss_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| -> f64 {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
            .map_or(0.0, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

/// The encoder the floor and the server use for JPEG.
#[cfg(feature = "libjpeg-turbo")]
pub const JPEG_ENCODER: &str = "libjpeg-turbo (turbojpeg crate, vendored, SIMD, baseline 4:2:0)";
/// The encoder the floor and the server use for JPEG.
#[cfg(not(feature = "libjpeg-turbo"))]
pub const JPEG_ENCODER: &str = "jpeg-encoder (pure Rust, AVX2, baseline 4:2:0)";

/// Nearest-rank percentile (q in 0..=1) of sorted durations, in ms.
pub fn percentile_ms(sorted: &[Duration], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1].as_secs_f64() * 1e3
}

fn latencies(mut times: Vec<Duration>, errors: usize, wall: Duration) -> Latencies {
    times.sort();
    Latencies {
        requests: times.len() + errors,
        errors,
        p50_ms: percentile_ms(&times, 0.5),
        p99_ms: percentile_ms(&times, 0.99),
        per_second: times.len() as f64 / wall.as_secs_f64().max(1e-9),
    }
}

/// Light number `i` of a sequence of distinct lights (golden-angle azimuths,
/// elevations between 25° and 75°), as `azimuth:elevation`. Distinct numbers
/// give lights that differ far beyond the server's 10⁻⁶ cache grid.
pub fn light_number(i: u64) -> String {
    let az = (i as f64 * 137.507_764_050_037_85) % 360.0;
    let el = 25.0 + 50.0 * ((i as f64 * 0.618_033_988_749_895) % 1.0);
    format!("{az:.6}:{el:.6}")
}

/// The running server and what the clients need to reach it.
struct Running {
    base: String,
    state: Arc<crate::http::AppState>,
    data: tempfile::TempDir,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<()>>,
}

async fn start_server(spare_bytes: u64) -> Result<Running> {
    let data = tempfile::tempdir().context("creating the data folder")?;
    let mut config = ServeConfig::with_data_dir(data.path());
    config.cache.spare_bytes = spare_bytes;
    config.queue.poll = Duration::from_millis(100);
    let server = Server::start(config).await?;
    let state = server.state.clone();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let base = format!("http://{}", listener.local_addr()?);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(server.run(listener, async {
        let _ = stopped.await;
    }));
    Ok(Running {
        base,
        state,
        data,
        stop,
        task,
    })
}

/// Uploads a capture and waits for its fit; returns the texture id.
async fn fit_texture(client: &reqwest::Client, base: &str, capture: &Path, tile: u32) -> Result<String> {
    let body = std::fs::read(capture).with_context(|| format!("reading {}", capture.display()))?;
    let up = client
        .post(format!("{base}/v1/textures?tile={tile}"))
        .body(body)
        .send()
        .await?;
    if !up.status().is_success() {
        bail!("upload of {} failed: {}", capture.display(), up.text().await?);
    }
    let ids: serde_json::Value = up.json().await?;
    let (texture, job) = (
        ids["texture_id"].as_str().context("no texture_id")?.to_string(),
        ids["job_id"].as_str().context("no job_id")?.to_string(),
    );
    loop {
        let j: serde_json::Value = client
            .get(format!("{base}/v1/jobs/{job}"))
            .send()
            .await?
            .json()
            .await?;
        match j["state"].as_str() {
            Some("succeeded") => return Ok(texture),
            Some("failed") => bail!("the fit of {} failed: {}", capture.display(), j["error"]),
            _ => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// One GET, body read whole; Ok(latency) on 200.
async fn timed_get(client: &reqwest::Client, url: &str) -> Result<Duration> {
    let started = Instant::now();
    let r = client.get(url).send().await?;
    let status = r.status();
    let body = r.bytes().await?;
    let took = started.elapsed();
    if status != reqwest::StatusCode::OK || body.is_empty() {
        bail!("{url}: {status}");
    }
    Ok(took)
}

/// What a timed phase requests: request number i (0, 1, …) of the phase
/// asks for tile i mod n² of level 0 (n tiles across, row-major) or for a
/// preview, under light number `light0 + i`, or, with `repeat` > 0, under one
/// of `repeat` lights that changes once per pass over the tiles. The same
/// numbering drives both load generators (`benches/relit.lua` for wrk).
#[derive(Clone, Debug)]
struct PhaseSpec {
    preview: bool,
    texture: String,
    across: u64,
    light0: u64,
    repeat: u64,
    /// At most this many requests in all (0: bounded by time only).
    limit: u64,
    connections: usize,
}

impl PhaseSpec {
    fn tiles(texture: &str, across: u64, light0: u64, connections: usize) -> PhaseSpec {
        PhaseSpec {
            preview: false,
            texture: texture.into(),
            across: across.max(1),
            light0,
            repeat: 0,
            limit: 0,
            connections,
        }
    }

    fn path(&self, i: u64, quality: u8, width: u32) -> String {
        let tiles = self.across * self.across;
        let light = match self.repeat {
            0 => light_number(self.light0 + i),
            r => light_number(self.light0 + (i / tiles) % r),
        };
        let texture = &self.texture;
        if self.preview {
            format!(
                "/v1/textures/{texture}/relight?light={light}&width={width}&format=jpeg&quality={quality}"
            )
        } else {
            let t = i % tiles;
            let (x, y) = (t % self.across, t / self.across);
            format!("/v1/textures/{texture}/tiles/0/{x}/{y}/relit.jpg?light={light}&quality={quality}")
        }
    }
}

/// Runs one timed phase with the benchmark's load generator.
async fn run_phase(b: &ServeBench, base: &str, spec: &PhaseSpec) -> Result<Latencies> {
    match &b.load {
        LoadGenerator::InProcess => Ok(in_process_phase(b, base, spec).await),
        LoadGenerator::Wrk(wrk) => wrk_phase(b, wrk, base, spec).await,
    }
}

/// The phase from reqwest clients in this process, one per connection,
/// sharing the request numbers.
async fn in_process_phase(b: &ServeBench, base: &str, spec: &PhaseSpec) -> Latencies {
    let next = Arc::new(AtomicU64::new(0));
    let started = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..spec.connections.max(1) {
        let (next, spec, base, phase, q, w) = (
            next.clone(),
            spec.clone(),
            base.to_string(),
            b.phase,
            b.quality,
            b.preview_width,
        );
        tasks.push(tokio::spawn(async move {
            let client = reqwest::Client::new();
            let (mut times, mut errors) = (Vec::new(), 0usize);
            while started.elapsed() < phase {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if spec.limit > 0 && i >= spec.limit {
                    break;
                }
                match timed_get(&client, &format!("{base}{}", spec.path(i, q, w))).await {
                    Ok(t) => times.push(t),
                    Err(_) => errors += 1,
                }
            }
            (times, errors)
        }));
    }
    let (mut times, mut errors) = (Vec::new(), 0);
    for t in tasks {
        match t.await {
            Ok((t, e)) => {
                times.extend(t);
                errors += e;
            }
            Err(_) => errors += 1,
        }
    }
    latencies(times, errors, started.elapsed())
}

/// The phase from `wrk` in its own process: as many threads as cores (at
/// most one per connection), the phase's length rounded up to whole seconds
/// (wrk's unit). Non-2xx answers and socket errors are errors.
async fn wrk_phase(b: &ServeBench, wrk: &Path, base: &str, spec: &PhaseSpec) -> Result<Latencies> {
    let script = b.work.join("relit.lua");
    if std::fs::read_to_string(&script).ok().as_deref() != Some(WRK_SCRIPT) {
        crate::atomic_file::write_bytes(&script, WRK_SCRIPT.as_bytes())
            .with_context(|| format!("writing {}", script.display()))?;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let connections = spec.connections.max(1);
    let threads = connections.min(cores);
    let seconds = b.phase.as_secs_f64().ceil().max(1.0) as u64;
    let args: Vec<String> = vec![
        format!("-t{threads}"),
        format!("-c{connections}"),
        format!("-d{seconds}s"),
        "--timeout".into(),
        "30s".into(),
        "-s".into(),
        script.display().to_string(),
        base.to_string(),
        "--".into(),
        if spec.preview { "preview" } else { "tile" }.into(),
        spec.texture.clone(),
        spec.across.to_string(),
        b.quality.to_string(),
        spec.light0.to_string(),
        spec.repeat.to_string(),
        spec.limit.to_string(),
        b.preview_width.to_string(),
        threads.to_string(),
    ];
    let wrk = wrk.to_path_buf();
    let out = tokio::task::spawn_blocking(move || std::process::Command::new(&wrk).args(&args).output())
        .await?
        .context("running wrk")?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("RELUME_WRK "))
        .with_context(|| {
            format!(
                "wrk printed no result ({}): {}{}",
                out.status,
                stdout,
                String::from_utf8_lossy(&out.stderr)
            )
        })?;
    parse_wrk(line)
}

/// The `RELUME_WRK` line of `benches/relit.lua` as latencies.
fn parse_wrk(line: &str) -> Result<Latencies> {
    #[derive(serde::Deserialize)]
    struct WrkLine {
        requests: u64,
        duration_us: u64,
        status_errors: u64,
        socket_errors: u64,
        p50_us: u64,
        p99_us: u64,
    }
    let w: WrkLine = serde_json::from_str(line).with_context(|| format!("reading wrk's result {line:?}"))?;
    let ok = w.requests.saturating_sub(w.status_errors);
    Ok(Latencies {
        requests: (w.requests + w.socket_errors) as usize,
        errors: (w.status_errors + w.socket_errors) as usize,
        p50_ms: w.p50_us as f64 / 1e3,
        p99_ms: w.p99_us as f64 / 1e3,
        per_second: ok as f64 / (w.duration_us.max(1) as f64 / 1e6),
    })
}

/// The load generator as the report names it.
fn load_generator_name(load: &LoadGenerator) -> String {
    match load {
        LoadGenerator::InProcess => "in-process reqwest clients (HTTP/1.1 keep-alive)".into(),
        LoadGenerator::Wrk(path) => {
            let version = std::process::Command::new(path)
                .arg("--version")
                .output()
                .map(|o| {
                    let text =
                        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
                    text.split_whitespace().take(2).collect::<Vec<_>>().join(" ")
                })
                .unwrap_or_default();
            format!("{} in its own process ({})", version, path.display())
        }
    }
}

/// The stored archive of a texture in the server's local data folder.
fn archive_path(data: &Path, texture: &str) -> Result<PathBuf> {
    let dir = data.join("textures").join(texture);
    std::fs::read_dir(&dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|e| e == "pmtiles"))
        .with_context(|| format!("no archive in {}", dir.display()))
}

/// Median times of the parts of a relit tile alone, on tile (0, 0) of
/// level 0, each repeated for up to `phase` (at least 5 times).
struct PartTimes {
    /// Decoding the stored payload into its core (`relit::decode_core`).
    decode: Duration,
    /// The same for tiles decoded once each, their cores kept.
    decode_new: Duration,
    /// The same, each into a spare buffer touched before.
    decode_spare: Duration,
    /// zstd alone on the tile's colour and coefficient blocks.
    zstd: Duration,
    /// Reading a tile's stored payload.
    read: Duration,
    /// The server's evaluator: core to 8-bit samples (`relit::rgb8_plan`).
    relight8: Duration,
    /// The reference evaluator (`model::relight`, f32 values).
    evaluate: Duration,
    /// JPEG-encoding the 8-bit samples alone: the floor.
    encode: Duration,
}

fn floor_times(archive: &Path, tile: u32, quality: u8, phase: Duration) -> Result<PartTimes> {
    let file = std::fs::File::open(archive)?;
    let index = crate::archive::open(&file)?;
    let core = Region {
        x: 0,
        y: 0,
        w: tile.min(index.manifest.width),
        h: tile.min(index.manifest.height),
    };
    let maps = crate::archive::read_region(&index, &file, 0, core)?;
    let light = LightDir::parse(&light_number(1))?;
    let full = Region::full(maps.width, maps.height);
    let repeat = |f: &mut dyn FnMut() -> Result<()>| -> Result<Duration> {
        let (started, mut times) = (Instant::now(), Vec::new());
        while times.len() < 5 || started.elapsed() < phase {
            let t = Instant::now();
            f()?;
            times.push(t.elapsed());
        }
        Ok(super::median(times))
    };
    let payload = crate::archive::read_tile(&index, &file, 0, 0, 0)?;
    let decode = repeat(&mut || {
        std::hint::black_box(crate::relit::decode_core(&index, &payload, 0, 0, 0)?);
        Ok(())
    })?;
    // Each tile of level 0 once, its core kept as the cache keeps it: new
    // memory (page faults) and a payload not in the CPU's caches, as for a
    // tile never requested before.
    let level0 = index.manifest.level(0).context("no level 0")?;
    let coords: Vec<(u32, u32)> = (0..level0.tiles_y)
        .flat_map(|y| (0..level0.tiles_x).map(move |x| (x, y)))
        .take(256)
        .collect();
    let (mut reads, mut decodes, mut kept) = (Vec::new(), Vec::new(), Vec::new());
    for &(x, y) in &coords {
        let t = Instant::now();
        let payload = crate::archive::read_tile(&index, &file, 0, x, y)?;
        reads.push(t.elapsed());
        let t = Instant::now();
        kept.push(crate::relit::decode_core(&index, &payload, 0, x, y)?);
        decodes.push(t.elapsed());
    }
    drop(kept);
    let (read, decode_new) = (super::median(reads), super::median(decodes));
    // The same, each core decoded into a spare buffer made (and touched)
    // before the decode, as the server does (`relit::SparePlanes`).
    let first = crate::relit::decode_core(&index, &payload, 0, 0, 0)?;
    let spares = crate::relit::SparePlanes::new(first.bytes());
    let shape = crate::relit::PlanesShape::of(&first.planes);
    drop(first);
    let _ = spares.take(shape);
    let (mut spare_decodes, mut kept) = (Vec::new(), Vec::new());
    for &(x, y) in &coords {
        let payload = crate::archive::read_tile(&index, &file, 0, x, y)?;
        spares.refill();
        let t = Instant::now();
        kept.push(crate::relit::decode_core_into(
            &index,
            &payload,
            (0, x, y),
            |s| spares.take(s),
        )?);
        spare_decodes.push(t.elapsed());
    }
    drop(kept);
    let decode_spare = super::median(spare_decodes);
    // zstd alone on the tile's colour and coefficient blocks, into a warm
    // buffer: the part of a decode no un-filter or layout can remove.
    let header = crate::codec::tile::parse_header(&payload)?;
    let blocks: Vec<(&[u8], usize)> = header
        .groups
        .iter()
        .filter(|e| matches!(e.group, Group::Color | Group::Coef) && e.length > 0)
        .map(|e| {
            // a transform-coded block (version 2, codec 1) holds a DCT
            // stream, not the planes' codes: its frame's bound
            let (w, h) = (header.stored_width() as usize, header.stored_height() as usize);
            let len = if e.codec == crate::codec::tile::dct::CODEC_ID {
                crate::codec::tile::dct::max_stream_len(e.coded_planes(), w, h)
            } else {
                e.coded_planes() * w * h * e.bits.bytes()
            };
            (&payload[e.offset as usize..(e.offset + e.length) as usize], len)
        })
        .collect();
    let mut zstd = zstd::bulk::Decompressor::new()?;
    let mut raw = vec![0u8; blocks.iter().map(|b| b.1).max().unwrap_or(0)];
    let zstd_alone = repeat(&mut || {
        for &(block, len) in &blocks {
            zstd.decompress_to_buffer(block, &mut raw[..len])?;
        }
        Ok(())
    })?;
    let tile_core = crate::relit::decode_core(&index, &payload, 0, 0, 0)?;
    let plan = crate::relit::RelightPlan {
        level: 0,
        source: tile_core.region,
        width: tile_core.region.w,
        height: tile_core.region.h,
    };
    let (params, space) = (index.quant_params(), index.manifest.value_space);
    let relight8 = repeat(&mut || {
        std::hint::black_box(crate::relit::rgb8_plan(
            &[&tile_core],
            &plan,
            &params,
            &light,
            1.0,
            space,
        ));
        Ok(())
    })?;
    let evaluate = repeat(&mut || {
        std::hint::black_box(crate::model::relight(&maps, full, &light, 1.0)?);
        Ok(())
    })?;
    let rgb = crate::relit::rgb8_plan(&[&tile_core], &plan, &params, &light, 1.0, space);
    let (w, h) = (plan.width, plan.height);
    let encode = repeat(&mut || {
        std::hint::black_box(image_out::encode_rgb8(
            &rgb,
            w,
            h,
            OutputFormat::Jpeg { quality },
        )?);
        Ok(())
    })?;
    Ok(PartTimes {
        decode,
        decode_new,
        decode_spare,
        zstd: zstd_alone,
        read,
        relight8,
        evaluate,
        encode,
    })
}

/// Runs every phase (see the module documentation).
pub fn run(b: &ServeBench) -> Result<ServeBenchReport> {
    if b.size < b.tile || b.tile == 0 {
        bail!(
            "the texture ({}²) must hold at least one {}² tile",
            b.size,
            b.tile
        );
    }
    let captures = [b.size, b.preview_large, b.preview_small]
        .map(|side| super::fit::capture_for(&b.work, side, b.lights, 95));
    let [main_capture, large_capture, small_capture] = captures;
    let (main_capture, large_capture, small_capture) = (main_capture?, large_capture?, small_capture?);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let server = start_server(b.spare_bytes).await?;
        let report = measure(b, &server, &main_capture, &large_capture, &small_capture).await;
        let _ = server.stop.send(());
        server.task.await??;
        drop(server.data);
        report
    })
}

async fn measure(
    b: &ServeBench,
    server: &Running,
    main_capture: &Path,
    large_capture: &Path,
    small_capture: &Path,
) -> Result<ServeBenchReport> {
    let base = &server.base;
    let client = reqwest::Client::new();
    let main = fit_texture(&client, base, main_capture, b.tile).await?;
    let large = fit_texture(&client, base, large_capture, b.tile).await?;
    let small = fit_texture(&client, base, small_capture, b.tile).await?;
    let across = (b.size / b.tile) as u64;
    let tile_count = across * across;
    let q = b.quality;

    let stages = &server.state.metrics.relit;
    // Tiles never requested before, each with a new light (at most every tile once).
    let before = stages.snapshot();
    let cold_tile = run_phase(
        b,
        base,
        &PhaseSpec {
            limit: tile_count,
            ..PhaseSpec::tiles(&main, across, 500_000, 1)
        },
    )
    .await?;

    let cold_tile_stages = StageProfile::of(&stages.snapshot().since(&before), RelitPath::Cold);
    let spares = &server.state.caches.spares;
    let cold_tile_spares = (spares.taken(), spares.missed());

    // Warm-up: every tile decoded once (the decoded-tile cache), connections open.
    let warm_spec = PhaseSpec {
        repeat: 4,
        ..PhaseSpec::tiles(&main, across, 1_000_000, 1)
    };
    for i in 0..tile_count * warm_spec.repeat {
        timed_get(
            &client,
            &format!("{base}{}", warm_spec.path(i, q, b.preview_width)),
        )
        .await?;
    }
    let before = stages.snapshot();
    let cold = run_phase(b, base, &PhaseSpec::tiles(&main, across, 0, 1)).await?;
    let cold_stages = StageProfile::of(&stages.snapshot().since(&before), RelitPath::Decoded);
    let warm = run_phase(b, base, &warm_spec).await?;

    let archive = archive_path(server.data.path(), &main)?;
    let (tile, phase) = (b.tile, b.phase);
    let parts = tokio::task::spawn_blocking(move || floor_times(&archive, tile, q, phase)).await??;
    let floor = parts.encode;

    // Concurrent clients, each with its own connection, lights never repeated.
    let concurrent = run_phase(
        b,
        base,
        &PhaseSpec::tiles(&main, across, 10_000_000, b.clients.max(1)),
    )
    .await?;
    let (rss_mib, peak_rss_mib) = rss_mib();

    // A cold preview of the large texture: the first request of a level no
    // phase has decoded yet (the previews below read a coarser one).
    let pw = b.preview_width;
    let cold_preview_ms = timed_get(
        &client,
        &format!(
            "{base}/v1/textures/{large}/relight?light={}&width={}&format=jpeg&quality={q}",
            light_number(30_000_000),
            b.cold_preview_width
        ),
    )
    .await?
    .as_secs_f64()
        * 1e3;

    // Previews: the same output size from a large and a small texture.
    let mut preview_ms = Vec::new();
    for texture in [large, small] {
        let spec = PhaseSpec {
            preview: true,
            ..PhaseSpec::tiles(&texture, 1, 20_000_000, 1)
        };
        let warm_up = PhaseSpec {
            light0: 21_000_000,
            ..spec.clone()
        };
        for i in 0..3 {
            timed_get(&client, &format!("{base}{}", warm_up.path(i, q, pw))).await?;
        }
        let l = run_phase(b, base, &spec).await?;
        if l.errors > 0 {
            bail!("{} of {} preview requests failed", l.errors, l.requests);
        }
        preview_ms.push(l.p50_ms);
    }

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let floor_ms = floor.as_secs_f64() * 1e3;
    Ok(ServeBenchReport {
        machine: super::machine(),
        cores,
        encoder: JPEG_ENCODER.into(),
        load_generator: load_generator_name(&b.load),
        size: b.size,
        tile: b.tile,
        quality: q,
        phase_seconds: b.phase.as_secs_f64(),
        spare_bytes: b.spare_bytes,
        floor_ms,
        evaluate_ms: parts.evaluate.as_secs_f64() * 1e3,
        decode_ms: parts.decode.as_secs_f64() * 1e3,
        decode_new_ms: parts.decode_new.as_secs_f64() * 1e3,
        decode_spare_ms: parts.decode_spare.as_secs_f64() * 1e3,
        zstd_ms: parts.zstd.as_secs_f64() * 1e3,
        read_ms: parts.read.as_secs_f64() * 1e3,
        relight8_ms: parts.relight8.as_secs_f64() * 1e3,
        cold_tile,
        cold_tile_stages,
        cold_tile_spares,
        cold,
        cold_stages,
        warm,
        clients: b.clients.max(1),
        concurrent,
        floor_throughput: cores as f64 / floor.as_secs_f64(),
        preview_large: b.preview_large,
        preview_small: b.preview_small,
        preview_width: pw,
        preview_large_ms: preview_ms[0],
        preview_small_ms: preview_ms[1],
        cold_preview_width: b.cold_preview_width,
        cold_preview_ms,
        rss_mib,
        peak_rss_mib,
    })
}

/// The three targets of issue 4, each with its measured value and limit.
pub struct Target {
    pub name: String,
    pub measured: String,
    pub limit: String,
    pub met: bool,
}

pub fn targets(r: &ServeBenchReport) -> Vec<Target> {
    let cold_limit = 2.0 * r.floor_ms + 0.2;
    let warm_limit = r.floor_ms + 0.15;
    let throughput_limit = 0.4 * r.floor_throughput;
    let ratio = r.preview_large_ms / r.preview_small_ms.max(1e-9);
    vec![
        Target {
            name: "p50 of a relit tile never requested before, 1 client".into(),
            measured: format!("{:.3} ms", r.cold_tile.p50_ms),
            limit: format!("≤ 2 × floor + 0.2 ms = {cold_limit:.3} ms"),
            met: r.cold_tile.requests > r.cold_tile.errors && r.cold_tile.p50_ms <= cold_limit,
        },
        Target {
            name: "p50 of a decoded tile with a new light, 1 client".into(),
            measured: format!("{:.3} ms", r.cold.p50_ms),
            limit: format!("≤ floor + 0.15 ms = {warm_limit:.3} ms"),
            met: r.cold.requests > r.cold.errors && r.cold.p50_ms <= warm_limit,
        },
        Target {
            name: format!("throughput, {} clients, cold lights, 0 errors", r.clients),
            measured: format!(
                "{:.0} /s, {} errors",
                r.concurrent.per_second, r.concurrent.errors
            ),
            limit: format!("≥ 40% of cores ÷ floor = {throughput_limit:.0} /s, 0 errors"),
            met: r.concurrent.per_second >= throughput_limit && r.concurrent.errors == 0,
        },
        Target {
            name: format!(
                "{0}² preview of {1}² ÷ of {2}²",
                r.preview_width, r.preview_large, r.preview_small
            ),
            measured: format!("{ratio:.2}"),
            limit: "≤ 1.5".into(),
            met: ratio <= 1.5,
        },
        Target {
            name: format!(
                "cold {0}² preview of {1}² (one request)",
                r.cold_preview_width, r.preview_large
            ),
            measured: format!("{:.3} ms", r.cold_preview_ms),
            limit: format!("≤ 16 × cold-tile p50 = {:.3} ms", 16.0 * r.cold_tile.p50_ms),
            met: r.cold_preview_ms > 0.0 && r.cold_preview_ms <= 16.0 * r.cold_tile.p50_ms,
        },
    ]
}

/// The report as Markdown.
pub fn markdown(r: &ServeBenchReport) -> String {
    let mut s = format!(
        "Machine: {}. Loopback HTTP/1.1 from {}, to the server in the benchmark's \
         process; each phase {:.0} s; medians (p50) and p99.\n\n\
         Relit tile: {t}×{t} JPEG quality {q} of a {n}×{n} texture (level 0), \
         decoded tiles cached. Encoder: {}.\n\n\
         | phase | requests | errors | p50 ms | p99 ms | per second |\n|---|---|---|---|---|---|\n",
        r.machine,
        r.load_generator,
        r.phase_seconds,
        r.encoder,
        t = r.tile,
        q = r.quality,
        n = r.size
    );
    for (name, l) in [
        (
            "tiles never requested before, new lights, 1 client".to_string(),
            &r.cold_tile,
        ),
        ("decoded tiles, new lights, 1 client".to_string(), &r.cold),
        ("repeated lights (cache hits), 1 client".to_string(), &r.warm),
        (format!("cold lights, {} clients", r.clients), &r.concurrent),
    ] {
        s += &format!(
            "| {name} | {} | {} | {:.3} | {:.3} | {:.0} |\n",
            l.requests, l.errors, l.p50_ms, l.p99_ms, l.per_second
        );
    }
    s += &format!(
        "\nFloor (same run, same tile): JPEG encode of the 8-bit samples alone {:.3} ms \
         (median); the other parts alone: read of a stored tile {:.3} ms, decode of the stored \
         tile {:.3} ms (the same tile repeatedly), {:.3} ms (each tile once, its core kept) and {:.3} ms \
         (each tile once, into a spare buffer touched before, as the server does; in the server {} of the \
         cold-tile phase's decodes found a spare ready, {} did not), zstd alone on the \
         tile's colour and coefficient blocks {:.3} ms, the server's evaluator (core to 8-bit samples) {:.3} ms, the reference evaluator (`model::relight`) \
         {:.3} ms; cores ÷ floor = {:.0} /s.\n\n\
         Preview {pw}×{pw} JPEG (cold lights, median): of a {}² texture {:.3} ms, of a {}² \
         texture {:.3} ms.\n\nProcess RSS (the server's, and the clients' when they are in process) after the concurrent phase {:.0} MiB, \
         peak {:.0} MiB (caches: the defaults of `src/http/README.md`).\n\n",
        r.floor_ms,
        r.read_ms,
        r.decode_ms,
        r.decode_new_ms,
        r.decode_spare_ms,
        r.cold_tile_spares.0,
        r.cold_tile_spares.1,
        r.zstd_ms,
        r.relight8_ms,
        r.evaluate_ms,
        r.floor_throughput,
        r.preview_large,
        r.preview_large_ms,
        r.preview_small,
        r.preview_small_ms,
        r.rss_mib,
        r.peak_rss_mib,
        pw = r.preview_width,
    );
    s += &stage_table(r);
    s += "\n| target | measured | limit | |\n|---|---|---|---|\n";
    for t in targets(r) {
        s += &format!(
            "| {} | {} | {} | **{}** |\n",
            t.name,
            t.measured,
            t.limit,
            if t.met { "MET" } else { "MISSED" }
        );
    }
    s
}

/// The server's stage profile of the two single-client phases: mean
/// milliseconds per computed response of each stage, their sum, and what the
/// client saw beyond it (p50 − sum: HTTP, the runtime's wake-ups, the
/// network stack; compare the cache-hit phase's p50, a round trip with no
/// work).
fn stage_table(r: &ServeBenchReport) -> String {
    let names: Vec<&str> = r
        .cold_tile_stages
        .stages_ms
        .iter()
        .chain(&r.cold_stages.stages_ms)
        .map(|(n, _)| n.as_str())
        .fold(Vec::new(), |mut v, n| {
            if !v.contains(&n) {
                v.push(n);
            }
            v
        });
    let mut s = format!(
        "Server stages, mean ms per computed response (`/metrics`: `relume_relit_stage_seconds_total`):\n\n\
         | phase | responses | {} | sum | p50 − sum |\n|---|---|{}---|---|\n",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    for (name, p, l) in [
        ("tiles never requested before", &r.cold_tile_stages, &r.cold_tile),
        ("decoded tiles", &r.cold_stages, &r.cold),
    ] {
        let cell = |n: &str| {
            p.stages_ms
                .iter()
                .find(|(m, _)| m == n)
                .map_or("–".to_string(), |(_, ms)| format!("{ms:.3}"))
        };
        s += &format!(
            "| {name} | {} | {} | {:.3} | {:.3} |\n",
            p.responses,
            names.iter().map(|n| cell(n)).collect::<Vec<_>>().join(" | "),
            p.total_ms(),
            l.p50_ms - p.total_ms()
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let ms: Vec<Duration> = (1..=100).map(Duration::from_millis).collect();
        assert_eq!(percentile_ms(&ms, 0.5), 50.0);
        assert_eq!(percentile_ms(&ms, 0.99), 99.0);
        assert_eq!(percentile_ms(&ms, 1.0), 100.0);
        assert_eq!(percentile_ms(&ms[..1], 0.99), 1.0);
        assert_eq!(percentile_ms(&[], 0.5), 0.0);
    }

    fn report(
        floor_ms: f64,
        cold_tile_p50_ms: f64,
        cold_p50_ms: f64,
        per_second: f64,
        errors: usize,
        previews: (f64, f64),
    ) -> ServeBenchReport {
        let phase = |p50_ms: f64| Latencies {
            requests: 10,
            errors,
            p50_ms,
            p99_ms: p50_ms * 2.0,
            per_second,
        };
        ServeBenchReport {
            machine: "test".into(),
            cores: 2,
            encoder: JPEG_ENCODER.into(),
            load_generator: "test".into(),
            size: 64,
            tile: 32,
            quality: 90,
            phase_seconds: 1.0,
            spare_bytes: 0,
            floor_ms,
            evaluate_ms: 0.1,
            decode_ms: 0.1,
            decode_new_ms: 0.12,
            decode_spare_ms: 0.11,
            zstd_ms: 0.05,
            read_ms: 0.02,
            relight8_ms: 0.05,
            cold_tile: phase(cold_tile_p50_ms),
            cold_tile_stages: StageProfile {
                responses: 10,
                stages_ms: vec![("decode".into(), 0.3), ("encode".into(), 0.2)],
            },
            cold_tile_spares: (9, 1),
            cold: phase(cold_p50_ms),
            cold_stages: StageProfile::default(),
            warm: phase(0.05),
            clients: 4,
            concurrent: phase(cold_p50_ms),
            floor_throughput: 2.0 / (floor_ms / 1e3),
            preview_large: 128,
            preview_small: 32,
            preview_width: 32,
            preview_large_ms: previews.0,
            preview_small_ms: previews.1,
            cold_preview_width: 64,
            cold_preview_ms: 16.0 * cold_tile_p50_ms,
            rss_mib: 100.0,
            peak_rss_mib: 200.0,
        }
    }

    /// The request numbering both load generators follow (benches/relit.lua
    /// builds the same paths).
    #[test]
    fn phase_paths_number_tiles_row_major_and_lights_per_request_or_per_pass() {
        let spec = PhaseSpec::tiles("t1", 3, 500, 1);
        assert_eq!(
            spec.path(0, 90, 512),
            format!(
                "/v1/textures/t1/tiles/0/0/0/relit.jpg?light={}&quality=90",
                light_number(500)
            )
        );
        assert_eq!(
            spec.path(5, 90, 512),
            format!(
                "/v1/textures/t1/tiles/0/2/1/relit.jpg?light={}&quality=90",
                light_number(505)
            )
        );
        assert!(spec.path(9, 90, 512).starts_with("/v1/textures/t1/tiles/0/0/0/"));
        let repeated = PhaseSpec {
            repeat: 4,
            ..spec.clone()
        };
        // Tiles 0..9 share light 500, the next pass light 501, …, pass 4 light 500 again.
        assert!(repeated
            .path(8, 90, 512)
            .ends_with(&format!("light={}&quality=90", light_number(500))));
        assert!(repeated
            .path(9, 90, 512)
            .ends_with(&format!("light={}&quality=90", light_number(501))));
        assert_eq!(repeated.path(36, 90, 512), repeated.path(0, 90, 512));
        let preview = PhaseSpec {
            preview: true,
            ..spec
        };
        assert_eq!(
            preview.path(2, 80, 256),
            format!(
                "/v1/textures/t1/relight?light={}&width=256&format=jpeg&quality=80",
                light_number(502)
            )
        );
    }

    #[test]
    fn wrk_results_count_status_and_socket_errors_and_convert_units() {
        let l = parse_wrk(
            r#"{"requests":1000,"duration_us":2000000,"status_errors":10,"socket_errors":2,"p50_us":1530,"p99_us":4000}"#,
        )
        .unwrap();
        assert_eq!((l.requests, l.errors), (1002, 12));
        assert_eq!((l.p50_ms, l.p99_ms), (1.53, 4.0));
        assert_eq!(l.per_second, 495.0);
        assert!(parse_wrk("{\"requests\":1}").is_err());
    }

    /// The verdicts on fixed reports, at and just beyond each limit.
    #[test]
    fn targets_are_met_up_to_their_limits() {
        let met = |r: &ServeBenchReport| targets(r).iter().map(|t| t.met).collect::<Vec<_>>();
        // floor 1 ms: cold-tile limit 2.2 ms, decoded-tile limit 1.15 ms,
        // throughput limit 0.4 · 2000 = 800 /s, preview ratio 1.5, cold
        // preview 16 × the cold-tile p50 (the fixture's value)
        assert_eq!(met(&report(1.0, 2.2, 1.15, 800.0, 0, (3.0, 2.0))), [true; 5]);
        let mut beyond = report(1.0, 2.21, 1.16, 799.0, 0, (3.01, 2.0));
        beyond.cold_preview_ms += 0.001;
        assert_eq!(met(&beyond), [false; 5]);
        // errors fail the throughput target whatever the rate
        assert!(!met(&report(1.0, 1.0, 1.0, 5000.0, 1, (1.0, 1.0)))[2]);
        let md = markdown(&report(1.0, 2.21, 1.0, 800.0, 0, (1.0, 1.0)));
        assert_eq!(
            (md.matches("**MISSED**").count(), md.matches("**MET**").count()),
            (1, 4),
            "{md}"
        );
        // the stage table: the union of both phases' stages, a dash where a
        // phase has none, the sum and what the client saw beyond it
        assert!(
            md.contains("| phase | responses | decode | encode | sum | p50 − sum |"),
            "{md}"
        );
        assert!(
            md.contains("| tiles never requested before | 10 | 0.300 | 0.200 | 0.500 | 1.710 |"),
            "{md}"
        );
        assert!(
            md.contains("| decoded tiles | 0 | – | – | 0.000 | 1.000 |"),
            "{md}"
        );
    }

    #[test]
    fn numbered_lights_are_distinct_valid_directions() {
        let keys: std::collections::HashSet<_> = (0..10_000u64)
            .map(|i| {
                let l = LightDir::parse(&light_number(i)).unwrap();
                assert!(l.z > 0.4, "{l:?}");
                crate::http::render::LightKey::of(&l)
            })
            .collect();
        assert_eq!(keys.len(), 10_000);
    }
}
