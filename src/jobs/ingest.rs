//! Taking in an upload: stream it to a local spool file while hashing it
//! (SHA-256) and enforcing the byte limit, so it is never whole in memory; pack
//! the files of a form into a tar; then [`submit`]: de-duplicate by content
//! hash and fit options, check the capture, store it as a blob, and queue the
//! job.

use std::fmt::Display;
use std::io::Write;
use std::path::{Path, PathBuf};

use bytes::Bytes;
use futures::{Stream, StreamExt};
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;
use uuid::Uuid;

use super::{capture_check, capture_key, params, JobContext, JobError};
use crate::pipeline::FitOptions;
use crate::store::{now_ms, JobState, NewJob, NewTexture, StoreError, TextureState, Visibility};

/// A local file holding an upload, with its hash and size; removed on drop
/// unless handed on.
#[derive(Debug)]
pub struct Spooled {
    path: PathBuf,
    pub sha256: String,
    pub bytes: u64,
    armed: bool,
}

impl Spooled {
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Spooled {
    fn drop(&mut self) {
        if self.armed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn spool_path(spool: &Path, what: &str) -> PathBuf {
    spool.join(format!("{what}-{}", Uuid::new_v4()))
}

/// Streams `body` to a new file in `spool`, hashing it; `TooLarge` as soon as
/// more than `limit` bytes have arrived.
pub async fn spool_stream<S, E>(spool: &Path, mut body: S, limit: u64) -> Result<Spooled, JobError>
where
    S: Stream<Item = Result<Bytes, E>> + Unpin,
    E: Display,
{
    tokio::fs::create_dir_all(spool)
        .await
        .map_err(|e| JobError::io(spool, e))?;
    let mut out = Spooled {
        path: spool_path(spool, "upload"),
        sha256: String::new(),
        bytes: 0,
        armed: true,
    };
    let mut file = tokio::fs::File::create(&out.path)
        .await
        .map_err(|e| JobError::io(&out.path, e))?;
    let mut hasher = Sha256::new();
    while let Some(chunk) = body.next().await {
        let chunk = chunk.map_err(|e| JobError::Body(e.to_string()))?;
        out.bytes += chunk.len() as u64;
        if out.bytes > limit {
            return Err(JobError::TooLarge { limit });
        }
        hasher.update(&chunk);
        file.write_all(&chunk)
            .await
            .map_err(|e| JobError::io(&out.path, e))?;
    }
    file.flush().await.map_err(|e| JobError::io(&out.path, e))?;
    out.sha256 = hex::encode(hasher.finalize());
    Ok(out)
}

/// One file of a form upload: the name it gets in the capture, and its bytes.
#[derive(Debug)]
pub struct Part {
    pub name: String,
    pub file: Spooled,
}

/// A name usable as one file in a capture archive: one plain path component.
pub fn check_part_name(name: &str) -> Result<(), JobError> {
    let plain = !name.is_empty()
        && name.len() <= 255
        && name != "."
        && name != ".."
        && !name.contains(['/', '\\', '\0'])
        && !name.chars().any(char::is_control);
    if plain {
        Ok(())
    } else {
        Err(JobError::UnsafeName(name.to_string()))
    }
}

/// Writes through to `inner` while hashing.
struct HashWriter<W: Write> {
    inner: W,
    hasher: Sha256,
    bytes: u64,
}

impl<W: Write> Write for HashWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Packs the files of a form into one tar in `spool` (sorted by name, fixed
/// modes and times, so the same files always give the same bytes and hash).
pub async fn pack_parts(spool: &Path, mut parts: Vec<Part>) -> Result<Spooled, JobError> {
    for p in &parts {
        check_part_name(&p.name)?;
    }
    parts.sort_by(|a, b| a.name.cmp(&b.name));
    if let Some(w) = parts.windows(2).find(|w| w[0].name == w[1].name) {
        return Err(JobError::DuplicatePart(w[0].name.clone()));
    }
    let path = spool_path(spool, "form");
    let task_path = path.clone();
    let (sha256, bytes) = tokio::task::spawn_blocking(move || -> Result<(String, u64), JobError> {
        let file = std::fs::File::create(&task_path).map_err(|e| JobError::io(&task_path, e))?;
        let hashing = HashWriter {
            inner: std::io::BufWriter::new(file),
            hasher: Sha256::new(),
            bytes: 0,
        };
        let mut tar = tar::Builder::new(hashing);
        for part in &parts {
            let mut header = tar::Header::new_gnu();
            header.set_size(part.file.bytes);
            header.set_mode(0o644);
            header.set_mtime(0);
            header.set_entry_type(tar::EntryType::Regular);
            let src = std::fs::File::open(part.file.path()).map_err(|e| JobError::io(part.file.path(), e))?;
            tar.append_data(&mut header, &part.name, src)
                .map_err(|e| JobError::io(&task_path, e))?;
        }
        let mut hashing = tar.into_inner().map_err(|e| JobError::io(&task_path, e))?;
        hashing.flush().map_err(|e| JobError::io(&task_path, e))?;
        Ok((hex::encode(hashing.hasher.finalize()), hashing.bytes))
    })
    .await
    .map_err(|e| JobError::Crashed(e.to_string()))??;
    Ok(Spooled {
        path,
        sha256,
        bytes,
        armed: true,
    })
}

/// The outcome of an upload.
#[derive(Clone, Debug, PartialEq)]
pub struct Submitted {
    pub texture_id: Uuid,
    /// The job that fits (or fitted) the texture.
    pub job_id: Option<Uuid>,
    /// False when the same capture with the same options existed already.
    pub created: bool,
}

/// Queues a fit of the spooled capture, unless the same capture was already
/// submitted with the same options (then its ids are returned and nothing is
/// fitted). A texture whose earlier fit failed is replaced by a new attempt.
pub async fn submit(
    ctx: &JobContext,
    upload: Spooled,
    options: &FitOptions,
    name: Option<String>,
    visibility: Visibility,
) -> Result<Submitted, JobError> {
    let fit_key = params::key(options);
    if let Some(existing) = existing(ctx, &upload.sha256, &fit_key).await? {
        return Ok(existing);
    }

    let queued = ctx
        .meta
        .count_jobs()
        .await?
        .into_iter()
        .find(|(s, _)| *s == JobState::Queued)
        .map_or(0, |(_, n)| n);
    if queued >= ctx.queue.max_queued {
        return Err(JobError::QueueFull {
            queued,
            limit: ctx.queue.max_queued,
        });
    }

    // Headers, light file and limits, before anything is queued. A .tar.gz
    // is inflated here, once: its tar is stored and fitted (the hash stays
    // the upload's, which names the texture).
    let path = upload.path.clone();
    let limits = ctx.limits.clone();
    let tar = spool_path(&ctx.spool, "inflated");
    let tar_path = tar.clone();
    let inflated =
        tokio::task::spawn_blocking(move || capture_check::check_upload_inflating(&path, &tar_path, &limits))
            .await
            .map_err(|e| JobError::Crashed(e.to_string()))??;
    let upload = if inflated {
        let mut tar = Spooled {
            path: tar,
            sha256: upload.sha256.clone(),
            bytes: 0,
            armed: true,
        };
        drop(upload); // removes the gzip file
        tar.bytes = std::fs::metadata(&tar.path)
            .map_err(|e| JobError::io(&tar.path, e))?
            .len();
        tar
    } else {
        upload
    };

    let now = now_ms();
    let texture = NewTexture {
        id: Uuid::now_v7(),
        name,
        source_sha256: upload.sha256.clone(),
        fit_key: fit_key.clone(),
        visibility,
        created_at: now,
    };
    let job = NewJob {
        id: Uuid::now_v7(),
        texture_id: texture.id,
        fit_options: params::to_json(options)?,
        capture_key: capture_key(texture.id),
        created_at: now,
    };
    let mut upload = upload;
    ctx.blobs.put_file(&job.capture_key, &upload.path).await?;
    upload.armed = false;
    match ctx.meta.create_texture_with_job(&texture, &job).await {
        Ok(()) => {}
        Err(StoreError::Duplicate { .. }) => {
            // The same capture arrived twice at once; the other one won.
            ctx.blobs.delete(&job.capture_key).await?;
            if let Some(existing) = existing(ctx, &texture.source_sha256, &fit_key).await? {
                return Ok(existing);
            }
            return Err(JobError::Store(StoreError::Duplicate {
                sha256: texture.source_sha256,
                fit_key,
            }));
        }
        Err(e) => {
            let _ = ctx.blobs.delete(&job.capture_key).await;
            return Err(e.into());
        }
    }
    ctx.events.notify(job.id);
    ctx.wake.notify_one();
    tracing::info!(texture = %texture.id, job = %job.id, sha256 = %texture.source_sha256, "fit queued");
    Ok(Submitted {
        texture_id: texture.id,
        job_id: Some(job.id),
        created: true,
    })
}

/// The live texture for this source and options; a failed one is removed so
/// that the upload is fitted again.
async fn existing(ctx: &JobContext, sha256: &str, fit_key: &str) -> Result<Option<Submitted>, JobError> {
    let Some(texture) = ctx.meta.texture_by_source(sha256, fit_key).await? else {
        return Ok(None);
    };
    if texture.state == TextureState::Failed {
        super::cleanup::remove_texture(ctx, texture.id).await?;
        return Ok(None);
    }
    let job = ctx.meta.job_of_texture(texture.id).await?;
    Ok(Some(Submitted {
        texture_id: texture.id,
        job_id: job.map(|j| j.id),
        created: false,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunks(parts: &[&'static [u8]]) -> impl Stream<Item = Result<Bytes, std::io::Error>> + Unpin {
        futures::stream::iter(
            parts
                .iter()
                .map(|p| Ok(Bytes::from_static(p)))
                .collect::<Vec<_>>(),
        )
    }

    #[tokio::test]
    async fn spooling_hashes_and_counts() {
        let dir = tempfile::tempdir().unwrap();
        let s = spool_stream(dir.path(), chunks(&[b"ab", b"c"]), 3).await.unwrap();
        assert_eq!(s.bytes, 3);
        // SHA-256("abc")
        assert_eq!(
            s.sha256,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(std::fs::read(s.path()).unwrap(), b"abc");
        let path = s.path().to_path_buf();
        drop(s);
        assert!(!path.exists(), "an unused spool file is removed");
    }

    #[tokio::test]
    async fn spooling_stops_at_the_limit_and_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let r = spool_stream(dir.path(), chunks(&[b"ab", b"cd"]), 3).await;
        assert!(matches!(r, Err(JobError::TooLarge { limit: 3 })));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        let broken = futures::stream::iter(vec![
            Ok(Bytes::from_static(b"a")),
            Err(std::io::Error::other("reset")),
        ]);
        assert!(matches!(
            spool_stream(dir.path(), broken, 10).await,
            Err(JobError::Body(m)) if m.contains("reset")
        ));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn part_names_must_be_plain() {
        for ok in ["a.png", "image 01.jpg", "lights.lp", "ambient.tif"] {
            assert!(check_part_name(ok).is_ok(), "{ok}");
        }
        for bad in [
            "",
            ".",
            "..",
            "../x.png",
            "a/b.png",
            "a\\b.png",
            "x\0.png",
            "/etc/passwd",
            "a\nb",
        ] {
            assert!(
                matches!(check_part_name(bad), Err(JobError::UnsafeName(_))),
                "{bad:?}"
            );
        }
    }

    #[tokio::test]
    async fn packing_is_deterministic_and_readable() {
        let dir = tempfile::tempdir().unwrap();
        async fn part(dir: &Path, name: &str, body: &'static [u8]) -> Part {
            Part {
                name: name.to_string(),
                file: spool_stream(dir, chunks(&[body]), 100).await.unwrap(),
            }
        }
        let a = pack_parts(
            dir.path(),
            vec![
                part(dir.path(), "b.png", b"BBB").await,
                part(dir.path(), "a.lp", b"1\n").await,
            ],
        )
        .await
        .unwrap();
        let b = pack_parts(
            dir.path(),
            vec![
                part(dir.path(), "a.lp", b"1\n").await,
                part(dir.path(), "b.png", b"BBB").await,
            ],
        )
        .await
        .unwrap();
        assert_eq!(a.sha256, b.sha256, "order of parts does not matter");
        assert_eq!(a.bytes, std::fs::metadata(a.path()).unwrap().len());
        let mut archive = tar::Archive::new(std::fs::File::open(a.path()).unwrap());
        let names: Vec<String> = archive
            .entries()
            .unwrap()
            .map(|e| e.unwrap().path().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["a.lp", "b.png"]);

        let dup = pack_parts(
            dir.path(),
            vec![
                part(dir.path(), "x.png", b"1").await,
                part(dir.path(), "x.png", b"2").await,
            ],
        )
        .await;
        assert!(matches!(dup, Err(JobError::DuplicatePart(n)) if n == "x.png"));
        let unsafe_name = pack_parts(dir.path(), vec![part(dir.path(), "../x.png", b"1").await]).await;
        assert!(matches!(unsafe_name, Err(JobError::UnsafeName(_))));
    }
}
