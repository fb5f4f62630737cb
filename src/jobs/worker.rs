//! The worker pool: `concurrency` tasks that claim queued jobs and run
//! `pipeline::upload_to_file` (a fit, a model-ladder fit, or a `.ptm` import) on a blocking thread.
//!
//! A running job reports progress through [`pipeline::Progress`] into shared
//! state; a companion task writes it to the job row at most every
//! `progress_interval` (and at once when the stage changes) and heartbeats
//! every `heartbeat`. The archive is written
//! to a local spool file and only then stored as a blob and committed together
//! with the texture's `ready` state, so a texture is never visible half
//! written. On shutdown the fit is cancelled through `Progress` and the job is
//! released back to the queue; a job whose claim is lost (deleted, or
//! re-queued as stale) stops at its next progress report.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use uuid::Uuid;

use super::{archive_key, params, JobContext, JobError};
use crate::pipeline::{self, PipelineError, Progress};
use crate::store::{now_ms, Claim, JobRow};

/// The running workers.
pub struct Workers {
    handles: Vec<JoinHandle<()>>,
    stop: CancellationToken,
}

impl Workers {
    /// Starts `ctx.queue.concurrency` workers; they stop when `stop` is cancelled.
    pub fn start(ctx: Arc<JobContext>, stop: CancellationToken) -> Workers {
        let process = Uuid::new_v4().simple().to_string();
        let handles = (0..ctx.queue.concurrency.max(1))
            .map(|n| {
                let worker = format!("{}-{}-w{n}", std::process::id(), &process[..8]);
                tokio::spawn(worker_loop(ctx.clone(), worker, stop.clone()))
            })
            .collect();
        Workers { handles, stop }
    }

    /// Cancels running fits (they go back to the queue) and waits for the workers.
    pub async fn shutdown(self) {
        self.stop.cancel();
        for h in self.handles {
            let _ = h.await;
        }
    }
}

async fn worker_loop(ctx: Arc<JobContext>, worker: String, stop: CancellationToken) {
    tracing::debug!(%worker, "worker started");
    while !stop.is_cancelled() {
        match ctx.meta.claim_job(&worker, now_ms()).await {
            Ok(Some(job)) => run_job(&ctx, &worker, job, &stop).await,
            Ok(None) => {
                tokio::select! {
                    _ = ctx.wake.notified() => {}
                    _ = tokio::time::sleep(ctx.queue.poll) => {}
                    _ = stop.cancelled() => {}
                }
            }
            Err(e) => {
                tracing::warn!(%worker, error = %e, "claiming a job failed");
                tokio::select! {
                    _ = tokio::time::sleep(ctx.queue.poll) => {}
                    _ = stop.cancelled() => {}
                }
            }
        }
    }
    tracing::debug!(%worker, "worker stopped");
}

/// Progress of one running fit, shared between the fit thread and the writer task.
struct JobProgress {
    latest: Mutex<(String, f64)>,
    /// Woken when the stage changes: a new stage is written at once, not at
    /// the next `progress_interval` (a stage shorter than it, such as the
    /// archive write, would otherwise never reach the row or the events).
    stage_changed: tokio::sync::Notify,
    /// Set when the claim is lost or on shutdown: the fit should stop.
    stop: AtomicBool,
    shutdown: CancellationToken,
}

impl Progress for JobProgress {
    fn report(&self, stage: &str, fraction: f64) -> bool {
        let new_stage = {
            let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
            let new_stage = latest.0 != stage;
            if new_stage {
                latest.0.clear();
                latest.0.push_str(stage);
            }
            latest.1 = if fraction.is_finite() {
                fraction.clamp(0.0, 1.0)
            } else {
                0.0
            };
            new_stage
        };
        if new_stage {
            // a permit is kept when the writer is busy, so no change is lost
            self.stage_changed.notify_one();
        }
        !(self.stop.load(Ordering::Relaxed) || self.shutdown.is_cancelled())
    }
}

async fn run_job(ctx: &Arc<JobContext>, worker: &str, job: JobRow, shutdown: &CancellationToken) {
    let started = Instant::now();
    tracing::info!(job = %job.id, texture = %job.texture_id, attempt = job.attempts, "fit started");
    let progress = Arc::new(JobProgress {
        latest: Mutex::new(("starting".to_string(), 0.0)),
        stage_changed: tokio::sync::Notify::new(),
        stop: AtomicBool::new(false),
        shutdown: shutdown.clone(),
    });
    let claim = Claim::of(&job, worker);
    let fit_done = CancellationToken::new();
    let reporter = tokio::spawn(report_progress(
        ctx.clone(),
        claim.clone(),
        progress.clone(),
        fit_done.clone(),
    ));
    let result = fit(ctx, &job, progress.clone()).await;
    fit_done.cancel();
    let _ = reporter.await;

    let now = now_ms();
    let outcome = match result {
        Ok((key, bytes, manifest)) => {
            match ctx
                .meta
                .complete_job(&claim, job.texture_id, &key, bytes, &manifest, now)
                .await
            {
                Ok(true) => {
                    let _ = ctx.blobs.delete(&job.capture_key).await;
                    tracing::info!(job = %job.id, texture = %job.texture_id, bytes,
                        seconds = started.elapsed().as_secs_f64(), "fit succeeded");
                    Ok(())
                }
                Ok(false) => {
                    // Deleted meanwhile, or re-queued: this attempt's output is nobody's.
                    tracing::info!(job = %job.id, "fit finished after its claim was lost; output dropped");
                    let _ = ctx.blobs.delete(&key).await;
                    Ok(())
                }
                Err(e) => {
                    let _ = ctx.blobs.delete(&key).await;
                    Err(e)
                }
            }
        }
        Err(JobError::Pipeline(PipelineError::Cancelled)) if shutdown.is_cancelled() => {
            tracing::info!(job = %job.id, "fit interrupted by shutdown; back in the queue");
            ctx.meta.release_job(&claim, now).await.map(|_| ())
        }
        Err(JobError::Pipeline(PipelineError::Cancelled)) => {
            tracing::info!(job = %job.id, "fit stopped: its job was deleted or re-queued");
            Ok(())
        }
        Err(e) => {
            let code = e.code();
            tracing::warn!(job = %job.id, texture = %job.texture_id, code, error = %e, "fit failed");
            ctx.meta
                .fail_job(&claim, code, &e.to_string(), now)
                .await
                .map(|_| ())
        }
    };
    if let Err(e) = outcome {
        // The row stays running; recovery re-queues it once its heartbeat is stale.
        tracing::error!(job = %job.id, error = %e, "recording the end of a job failed");
    }
    ctx.events.notify(job.id);
}

/// Fetches the capture, fits it into a spool file, stores the archive blob.
/// Returns the archive key, its size and the manifest JSON.
async fn fit(
    ctx: &Arc<JobContext>,
    job: &JobRow,
    progress: Arc<JobProgress>,
) -> Result<(String, u64, String), JobError> {
    let mut options = params::from_json(job.id, &job.fit_options)?;
    let texture = ctx.meta.texture(job.texture_id).await?;
    let Some(texture) = texture else {
        return Err(JobError::Pipeline(PipelineError::Cancelled));
    };
    options.title = texture.name.clone();
    options.source_sha256 = Some(texture.source_sha256.clone());
    let capture = ctx.blobs.local_copy(&job.capture_key, &ctx.spool).await?;
    tokio::fs::create_dir_all(&ctx.spool)
        .await
        .map_err(|e| JobError::io(&ctx.spool, e))?;
    let partial = ctx
        .spool
        .join(format!("archive-{}-{}.partial", job.id, job.attempts));
    let out_path = partial.clone();
    let fitted = tokio::task::spawn_blocking(move || -> Result<String, JobError> {
        // read and write: the ladder writer reads its tiles back (pipeline::upload_to_file)
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&out_path)
            .map_err(|e| JobError::io(&out_path, e))?;
        let manifest = pipeline::upload_to_file(&capture.path, &options, &*progress, &mut file)?;
        file.sync_all().map_err(|e| JobError::io(&out_path, e))?;
        drop(capture);
        serde_json::to_string(&manifest).map_err(|e| JobError::Crashed(format!("manifest: {e}")))
    })
    .await;
    let manifest = match fitted {
        Ok(Ok(m)) => m,
        Ok(Err(e)) => {
            let _ = tokio::fs::remove_file(&partial).await;
            return Err(e);
        }
        Err(join) => {
            let _ = tokio::fs::remove_file(&partial).await;
            return Err(JobError::Crashed(if join.is_panic() {
                "the fit panicked".to_string()
            } else {
                join.to_string()
            }));
        }
    };
    let key = archive_key(job.texture_id, job.id, job.attempts);
    let stored = ctx.blobs.put_file(&key, &partial).await;
    let _ = tokio::fs::remove_file(&partial).await;
    Ok((key, stored?, manifest))
}

/// Writes progress (throttled) and heartbeats until `done`.
async fn report_progress(
    ctx: Arc<JobContext>,
    claim: Claim,
    progress: Arc<JobProgress>,
    done: CancellationToken,
) {
    let mut written: Option<(String, f64)> = None;
    let mut last_beat = Instant::now();
    let mut tick = tokio::time::interval(ctx.queue.progress_interval);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = progress.stage_changed.notified() => {}
            _ = done.cancelled() => return,
        }
        let latest = progress.latest.lock().unwrap_or_else(|p| p.into_inner()).clone();
        let changed = written.as_ref() != Some(&latest);
        if !changed && last_beat.elapsed() < ctx.queue.heartbeat {
            continue;
        }
        match ctx.meta.heartbeat(&claim, &latest.0, latest.1, now_ms()).await {
            Ok(true) => {
                written = Some(latest);
                last_beat = Instant::now();
                ctx.events.notify(claim.job);
            }
            Ok(false) => {
                progress.stop.store(true, Ordering::Relaxed);
                return;
            }
            Err(e) => tracing::warn!(job = %claim.job, error = %e, "writing job progress failed"),
        }
    }
}
