//! Keeping rows and blobs consistent: start-up recovery of jobs a crash left
//! running, removal of garbage blobs (temporary writes, spool files, captures
//! and archives no row needs), and deleting a texture with its blobs.

use std::time::Duration;

use uuid::Uuid;

use super::{capture_key, JobContext, JobError};
use crate::store::blob::TMP_PREFIX;
use crate::store::{now_ms, Recovery, TextureRow};

/// Re-queues running jobs whose worker is gone, or fails them after
/// `max_attempts`. With an embedded database every running job at start-up is
/// a leftover (`at_startup`); with a shared one only stale heartbeats count.
pub async fn recover(ctx: &JobContext, at_startup: bool) -> Result<Recovery, JobError> {
    let now = now_ms();
    let stale_before = if at_startup && ctx.meta.is_embedded() {
        i64::MAX
    } else {
        now - ctx.queue.stale_after.as_millis() as i64
    };
    let r = ctx
        .meta
        .recover_jobs(stale_before, ctx.queue.max_attempts, now)
        .await?;
    if r.requeued > 0 || r.abandoned > 0 {
        tracing::warn!(
            requeued = r.requeued,
            abandoned = r.abandoned,
            "recovered jobs of a stopped worker"
        );
        ctx.wake.notify_waiters();
    }
    Ok(r)
}

/// What garbage collection removed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GcReport {
    /// Temporary blobs and spool files.
    pub temporary: u64,
    /// Captures and archives that no row refers to.
    pub orphans: u64,
}

/// Removes garbage older than `grace` (zero at start-up with an embedded
/// database: nothing else can be writing).
pub async fn collect_garbage(ctx: &JobContext, grace: Duration) -> Result<GcReport, JobError> {
    let cutoff = now_ms() - grace.as_millis() as i64;
    let mut report = GcReport::default();
    for blob in ctx.blobs.list(TMP_PREFIX).await? {
        if blob.modified_ms <= cutoff {
            ctx.blobs.delete(&blob.key).await?;
            report.temporary += 1;
        }
    }
    if let Ok(mut dir) = tokio::fs::read_dir(&ctx.spool).await {
        while let Ok(Some(entry)) = dir.next_entry().await {
            let old = entry
                .metadata()
                .await
                .ok()
                .and_then(|m| m.modified().ok())
                .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                .is_some_and(|t| (t.as_millis() as i64) <= cutoff);
            if old && entry.file_type().await.is_ok_and(|t| t.is_file()) {
                let _ = tokio::fs::remove_file(entry.path()).await;
                report.temporary += 1;
            }
        }
    }
    let live: std::collections::HashSet<String> = ctx.meta.live_blob_keys().await?.into_iter().collect();
    for prefix in ["captures", "textures"] {
        for blob in ctx.blobs.list(prefix).await? {
            if blob.modified_ms <= cutoff && !live.contains(&blob.key) {
                ctx.blobs.delete(&blob.key).await?;
                report.orphans += 1;
            }
        }
    }
    if report != GcReport::default() {
        tracing::info!(
            temporary = report.temporary,
            orphans = report.orphans,
            "removed garbage blobs"
        );
    }
    Ok(report)
}

/// Deletes a texture's rows, then its archive and capture blobs. A fit still
/// running for it notices at its next progress report and drops its output.
pub async fn remove_texture(ctx: &JobContext, id: Uuid) -> Result<Option<TextureRow>, JobError> {
    let Some(row) = ctx.meta.delete_texture(id).await? else {
        return Ok(None);
    };
    if let Some(key) = &row.archive_key {
        ctx.blobs.delete(key).await?;
    }
    ctx.blobs.delete(&capture_key(id)).await?;
    Ok(Some(row))
}
