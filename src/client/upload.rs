//! `relume upload`: every capture the paths name, in parallel up to
//! `--jobs`: hash the bytes that would be sent (SHA-256), ask the server
//! whether it has them with the same fit options
//! (`GET /v1/textures?hash=…&bits=…&color=…&tile=…[&normals=off]`), upload if not (or with
//! `--force`), then follow the fit job until it ends and read the training
//! RMSE from the manifest's fit report. A failed capture does not stop the
//! batch; each one gives one [`CaptureResult`].
//!
//! A capture found on the server ready is `skipped`; one found pending (a
//! fit running) is not uploaded again but followed to its end; one found
//! failed is uploaded again (the server replaces a failed texture).

use std::path::PathBuf;

use futures::StreamExt;
use serde::Serialize;
use serde_json::Value;

use super::api::{Api, RetryPolicy};
use super::discover::{discover, CaptureSource, SourceKind};
use super::pack::{self, BodyStream, Digest, PackEntry};
use super::progress::{CaptureBar, Reporter};
use super::ClientError;

/// What `relume upload` was asked.
#[derive(Clone, Debug)]
pub struct UploadOptions {
    pub server: String,
    pub token: Option<String>,
    pub paths: Vec<PathBuf>,
    /// Captures in flight at once (hashing, uploading or being fitted).
    pub jobs: usize,
    /// Upload even when the server has the archive.
    pub force: bool,
    /// Name each texture after its path (folder name, archive name without extension).
    pub name_from_path: bool,
    /// Fit options (`None`: the server's defaults).
    pub bits: Option<u32>,
    pub color: Option<String>,
    pub tile: Option<u32>,
    /// Store no normals (`normals=off`); the server's default stores them.
    pub no_normals: bool,
    pub retry: RetryPolicy,
}

/// The outcome of one capture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Succeeded,
    Failed,
    /// The server had it (ready) already; nothing was sent.
    Skipped,
}

/// An error of one capture: the server's code and message, or the client's.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ErrorInfo {
    pub code: String,
    pub message: String,
}

/// One capture's result (one JSON object per line with `--json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CaptureResult {
    pub path: String,
    pub state: Outcome,
    pub texture_id: Option<String>,
    pub job_id: Option<String>,
    /// SHA-256 and size of the bytes sent (or that would have been).
    pub sha256: Option<String>,
    pub bytes: Option<u64>,
    /// False when nothing was sent (skipped, or found being fitted).
    pub uploaded: bool,
    /// Training RMSE of the fit (all texels, lights, channels) in `rmse_unit`s
    /// (255: 8-bit units; 1: linear float).
    pub training_rmse: Option<f64>,
    pub rmse_unit: Option<f64>,
    pub error: Option<ErrorInfo>,
}

impl CaptureResult {
    fn new(path: &std::path::Path) -> CaptureResult {
        CaptureResult {
            path: path.display().to_string(),
            state: Outcome::Failed,
            texture_id: None,
            job_id: None,
            sha256: None,
            bytes: None,
            uploaded: false,
            training_rmse: None,
            rmse_unit: None,
            error: None,
        }
    }

    fn fail(&mut self, e: &ClientError) {
        self.state = Outcome::Failed;
        self.error = Some(ErrorInfo {
            code: e.code(),
            message: e.message(),
        });
    }

    /// One human line.
    pub fn line(&self) -> String {
        let id = self
            .texture_id
            .as_deref()
            .map(|t| format!(" texture {t}"))
            .unwrap_or_default();
        match (&self.state, &self.error) {
            (Outcome::Failed, Some(e)) => format!("failed     {}: {} ({})", self.path, e.code, e.message),
            (state, _) => {
                let rmse = self
                    .training_rmse
                    .map(|r| format!(" training RMSE {r:.3}"))
                    .unwrap_or_default();
                let word = match state {
                    Outcome::Succeeded => "succeeded",
                    Outcome::Skipped => "skipped",
                    Outcome::Failed => "failed",
                };
                format!("{word:<10} {}{id}{rmse}", self.path)
            }
        }
    }
}

/// The fit options as the query both the lookup and the upload send.
fn fit_query(opts: &UploadOptions) -> Result<String, ClientError> {
    let bits = opts.bits.map(|b| b.to_string());
    let tile = opts.tile.map(|t| t.to_string());
    let p = crate::jobs::params::parse(bits.as_deref(), opts.color.as_deref(), tile.as_deref())
        .map_err(|e| ClientError::Protocol(format!("fit options: {e}")))?;
    let mut q = url::form_urlencoded::Serializer::new(String::new());
    q.append_pair("bits", &p.bits.count().to_string())
        .append_pair("color", p.color.as_str())
        .append_pair("tile", &p.tile_size.to_string());
    // only when off, as the server's texture key adds it only then
    if opts.no_normals {
        q.append_pair("normals", "off");
    }
    Ok(q.finish())
}

/// Counts the bytes of a body into the capture's bar.
fn counted(stream: BodyStream, mut inc: impl FnMut(u64) + Send + 'static) -> BodyStream {
    Box::pin(stream.map(move |chunk| {
        if let Ok(c) = &chunk {
            inc(c.len() as u64);
        }
        chunk
    }))
}

/// The bytes of one capture, ready to be sent again and again.
enum Payload {
    File(PathBuf),
    Folder(Vec<PackEntry>),
}

impl Payload {
    fn stream(&self) -> Result<BodyStream, ClientError> {
        match self {
            Payload::Folder(entries) => Ok(pack::folder_stream(entries.clone())),
            Payload::File(path) => {
                let file = std::fs::File::open(path).map_err(|e| ClientError::io(path, e))?;
                Ok(Box::pin(tokio_util::io::ReaderStream::with_capacity(
                    tokio::fs::File::from_std(file),
                    pack::CHUNK,
                )))
            }
        }
    }

    fn content_type(&self) -> &'static str {
        match self {
            Payload::Folder(_) => "application/x-tar",
            Payload::File(_) => "application/octet-stream",
        }
    }
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ClientError> + Send + 'static,
) -> Result<T, ClientError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ClientError::Task(e.to_string()))?
}

/// Hashes the capture: the payload and its digest.
async fn prepare(src: &CaptureSource, bar: &CaptureBar) -> Result<(Payload, Digest), ClientError> {
    match src.kind {
        SourceKind::Archive => {
            let path = src.path.clone();
            let size = std::fs::metadata(&path)
                .map_err(|e| ClientError::io(&path, e))?
                .len();
            bar.bytes_phase("hashing", size);
            let inc = bar.incrementer();
            let p = path.clone();
            let digest = blocking(move || pack::hash_file(&p, inc)).await?;
            Ok((Payload::File(path), digest))
        }
        SourceKind::Folder => {
            let root = src.path.clone();
            let entries = blocking(move || pack::capture_files(&root)).await?;
            bar.bytes_phase("hashing", entries.iter().map(|e| e.size).sum());
            let inc = bar.incrementer();
            let (entries, digest) = blocking(move || {
                let d = pack::hash_folder(&entries, inc)?;
                Ok((entries, d))
            })
            .await?;
            Ok((Payload::Folder(entries), digest))
        }
    }
}

fn text(v: &Value) -> Option<String> {
    v.as_str().map(str::to_string)
}

/// Follows the job to its end and fills state, error and RMSE.
async fn finish_job(
    api: &Api,
    job_id: &str,
    bar: &CaptureBar,
    out: &mut CaptureResult,
) -> Result<(), ClientError> {
    let job = api
        .follow_job(job_id, |j| {
            bar.job(
                j["state"].as_str().unwrap_or(""),
                j["stage"].as_str().unwrap_or(""),
                j["progress"].as_f64().unwrap_or(0.0),
            )
        })
        .await?;
    if job["state"] == "succeeded" {
        out.state = Outcome::Succeeded;
        if let Some(t) = out.texture_id.clone() {
            fit_report(api, &t, out).await?;
        }
    } else {
        out.state = Outcome::Failed;
        out.error = Some(ErrorInfo {
            code: text(&job["error"]["code"]).unwrap_or_else(|| "fit_failed".into()),
            message: text(&job["error"]["message"]).unwrap_or_default(),
        });
    }
    Ok(())
}

/// Training RMSE and its unit from the texture's manifest.
async fn fit_report(api: &Api, texture: &str, out: &mut CaptureResult) -> Result<(), ClientError> {
    let manifest = api.get_json(&format!("/v1/textures/{texture}")).await?;
    out.training_rmse = manifest["fit"]["training_rmse"].as_f64();
    out.rmse_unit = manifest["fit"]["rmse_unit"].as_f64();
    Ok(())
}

/// One capture, start to end.
async fn one(
    api: &Api,
    opts: &UploadOptions,
    fit: &str,
    src: &CaptureSource,
    bar: &CaptureBar,
) -> CaptureResult {
    let mut out = CaptureResult::new(&src.path);
    if let Err(e) = one_inner(api, opts, fit, src, bar, &mut out).await {
        out.fail(&e);
    }
    bar.finish();
    out
}

async fn one_inner(
    api: &Api,
    opts: &UploadOptions,
    fit: &str,
    src: &CaptureSource,
    bar: &CaptureBar,
    out: &mut CaptureResult,
) -> Result<(), ClientError> {
    let (payload, digest) = prepare(src, bar).await?;
    out.sha256 = Some(digest.sha256.clone());
    out.bytes = Some(digest.bytes);

    if !opts.force {
        let found = api
            .get_json(&format!("/v1/textures?hash={}&{fit}", digest.sha256))
            .await?;
        let first = found["textures"].as_array().and_then(|a| a.first()).cloned();
        if let Some(t) = first {
            out.texture_id = text(&t["id"]);
            out.job_id = text(&t["job_id"]);
            match t["state"].as_str() {
                Some("ready") => {
                    out.state = Outcome::Skipped;
                    if let Some(id) = out.texture_id.clone() {
                        fit_report(api, &id, out).await?;
                    }
                    return Ok(());
                }
                Some("pending") if out.job_id.is_some() => {
                    let job = out.job_id.clone().unwrap_or_default();
                    return finish_job(api, &job, bar, out).await;
                }
                _ => {
                    // failed: the server fits an upload of it again.
                    out.texture_id = None;
                    out.job_id = None;
                }
            }
        }
    }

    let mut query = fit.to_string();
    if opts.name_from_path {
        query.push('&');
        query.push_str(
            &url::form_urlencoded::Serializer::new(String::new())
                .append_pair("name", &src.name())
                .finish(),
        );
    }
    let url = api.url(&format!("/v1/textures?{query}"));
    let response = api
        .send(
            &url,
            || {
                bar.bytes_phase("uploading", digest.bytes);
                let body = counted(payload.stream()?, bar.incrementer());
                Ok(api
                    .http()
                    .post(&url)
                    .header(reqwest::header::CONTENT_TYPE, payload.content_type())
                    .header(reqwest::header::CONTENT_LENGTH, digest.bytes)
                    .body(reqwest::Body::wrap_stream(body)))
            },
            |what, wait| bar.retry(what, wait),
        )
        .await?;
    let ids = api.json_of(&url, response).await?;
    out.uploaded = true;
    out.texture_id = text(&ids["texture_id"]);
    out.job_id = text(&ids["job_id"]);
    let Some(job) = out.job_id.clone() else {
        return Err(ClientError::Protocol(format!(
            "the upload answer names no job: {ids}"
        )));
    };
    finish_job(api, &job, bar, out).await
}

/// Uploads `sources` (at most `opts.jobs` at once); `on_result` hears of each
/// capture as it ends. Results come back in the order of `sources`.
pub async fn run(
    opts: &UploadOptions,
    sources: Vec<CaptureSource>,
    reporter: &Reporter,
    mut on_result: impl FnMut(&CaptureResult),
) -> Result<Vec<CaptureResult>, ClientError> {
    let api = Api::new(&opts.server, opts.token.clone(), opts.retry.clone())?;
    let fit = fit_query(opts)?;
    let (mut ok, mut failed, mut skipped) = (0, 0, 0);
    let mut results: Vec<(usize, CaptureResult)> = Vec::with_capacity(sources.len());
    let mut running = futures::stream::iter(sources.iter().enumerate())
        .map(|(i, src)| {
            let (api, fit) = (&api, &fit);
            async move {
                let bar = reporter.capture(&src.name());
                (i, one(api, opts, fit, src, &bar).await)
            }
        })
        .buffer_unordered(opts.jobs.max(1));
    while let Some((i, r)) = running.next().await {
        match r.state {
            Outcome::Succeeded => ok += 1,
            Outcome::Failed => failed += 1,
            Outcome::Skipped => skipped += 1,
        }
        reporter.done(&format!("{ok} succeeded, {failed} failed, {skipped} skipped"));
        on_result(&r);
        results.push((i, r));
    }
    results.sort_by_key(|(i, _)| *i);
    Ok(results.into_iter().map(|(_, r)| r).collect())
}

/// The command: results on stdout (a line each, or JSON objects with
/// `json`), progress on stderr. True when every capture succeeded or was
/// skipped.
pub async fn command(opts: UploadOptions, json: bool) -> Result<bool, ClientError> {
    let sources = discover(&opts.paths)?;
    let reporter = Reporter::new(sources.len(), false);
    let printer = reporter.clone();
    let results = run(&opts, sources, &reporter, |r| {
        let line = if json {
            serde_json::to_string(r).unwrap_or_default()
        } else {
            r.line()
        };
        printer.suspend(|| println!("{line}"));
    })
    .await?;
    reporter.finish();
    let count = |o: Outcome| results.iter().filter(|r| r.state == o).count();
    let failed = count(Outcome::Failed);
    reporter.summary(&format!(
        "{} captures: {} succeeded, {failed} failed, {} skipped",
        results.len(),
        count(Outcome::Succeeded),
        count(Outcome::Skipped)
    ));
    Ok(failed == 0)
}

/// A default for `--jobs`.
pub const DEFAULT_JOBS: usize = 2;

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> UploadOptions {
        UploadOptions {
            server: "http://127.0.0.1:1".into(),
            token: None,
            paths: vec![],
            jobs: 1,
            force: false,
            name_from_path: false,
            bits: None,
            color: None,
            tile: None,
            no_normals: false,
            retry: RetryPolicy::default(),
        }
    }

    #[test]
    fn the_fit_query_names_every_option() {
        assert_eq!(fit_query(&opts()).unwrap(), "bits=8&color=auto&tile=256");
        let o = UploadOptions {
            bits: Some(16),
            color: Some("fit".into()),
            tile: Some(512),
            ..opts()
        };
        assert_eq!(fit_query(&o).unwrap(), "bits=16&color=fit&tile=512");
        let off = UploadOptions {
            no_normals: true,
            ..opts()
        };
        assert_eq!(fit_query(&off).unwrap(), "bits=8&color=auto&tile=256&normals=off");
        let bad = UploadOptions {
            tile: Some(100),
            ..opts()
        };
        assert!(fit_query(&bad).is_err());
    }

    #[test]
    fn results_as_json_and_lines() {
        let mut r = CaptureResult::new(std::path::Path::new("caps/a b"));
        r.fail(&ClientError::Server {
            status: 422,
            code: "no_lp_file".into(),
            message: "the capture has no .lp light file".into(),
        });
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["state"], "failed");
        assert_eq!(v["path"], "caps/a b");
        assert_eq!(v["error"]["code"], "no_lp_file");
        assert_eq!(
            r.line(),
            "failed     caps/a b: no_lp_file (the capture has no .lp light file)"
        );
        r.state = Outcome::Skipped;
        r.error = None;
        r.texture_id = Some("t1".into());
        r.training_rmse = Some(1.23456);
        assert_eq!(r.line(), "skipped    caps/a b texture t1 training RMSE 1.235");
    }
}
