//! [`BlobSource`]: a blob as a synchronous range source for the archive reader.

use super::*;

/// A synchronous [`crate::archive::RangeRead`] over one blob, for the archive
/// reader on a blocking thread: reads a local file directly, or blocks on the
/// object store through the runtime handle.
pub struct BlobSource {
    key: String,
    size: u64,
    inner: SourceKind,
}

pub(super) enum SourceKind {
    /// Positional reads on Unix need no lock; elsewhere seek + read under one.
    #[cfg(unix)]
    File(std::fs::File),
    #[cfg(not(unix))]
    File(Mutex<std::fs::File>),
    Remote {
        blobs: Arc<dyn BlobStore>,
        runtime: tokio::runtime::Handle,
    },
}

impl BlobSource {
    /// Opens `key`; call from async code, use from a blocking thread.
    pub async fn open(blobs: Arc<dyn BlobStore>, key: &str) -> Result<BlobSource, StoreError> {
        if let Some(path) = blobs.local_path(key) {
            let file = std::fs::File::open(&path).map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => StoreError::BlobNotFound(key.to_string()),
                _ => StoreError::io(&path, e),
            })?;
            let size = file.metadata().map_err(|e| StoreError::io(&path, e))?.len();
            return Ok(BlobSource {
                key: key.to_string(),
                size,
                #[cfg(unix)]
                inner: SourceKind::File(file),
                #[cfg(not(unix))]
                inner: SourceKind::File(Mutex::new(file)),
            });
        }
        let size = blobs.size(key).await?;
        Ok(BlobSource {
            key: key.to_string(),
            size,
            inner: SourceKind::Remote {
                blobs,
                runtime: tokio::runtime::Handle::current(),
            },
        })
    }

    pub fn size(&self) -> u64 {
        self.size
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    /// True for a local file, whose reads (positional, from the page cache
    /// as a rule) are cheap enough to do on the CPU thread that needs the
    /// bytes instead of in a blocking task of their own.
    pub fn is_local(&self) -> bool {
        matches!(self.inner, SourceKind::File(_))
    }

    /// Bytes `range` of the blob, from async code: checked against the size
    /// known since `open`, then one ranged read (a ranged `GET` on S3).
    pub async fn read_range_async(&self, range: Range<u64>) -> Result<Bytes, StoreError> {
        if range.start > range.end || range.end > self.size {
            return Err(StoreError::BadRange {
                key: self.key.clone(),
                start: range.start,
                end: range.end,
                size: self.size,
            });
        }
        match &self.inner {
            SourceKind::Remote { blobs, .. } => blobs.get_range(&self.key, range).await,
            #[cfg(unix)]
            SourceKind::File(file) => {
                use std::os::unix::fs::FileExt;
                let file = file.try_clone().map_err(|e| StoreError::io(&self.key, e))?;
                let key = self.key.clone();
                tokio::task::spawn_blocking(move || {
                    let mut buf = vec![0u8; (range.end - range.start) as usize];
                    file.read_exact_at(&mut buf, range.start)
                        .map(|()| Bytes::from(buf))
                        .map_err(|e| StoreError::io(&key, e))
                })
                .await
                .map_err(|e| StoreError::io(&self.key, std::io::Error::other(e)))?
            }
            #[cfg(not(unix))]
            SourceKind::File(_) => {
                use crate::archive::RangeRead;
                self.read_range(range)
                    .map(Bytes::from)
                    .map_err(|e| StoreError::io(&self.key, e))
            }
        }
    }
}

impl crate::archive::RangeRead for BlobSource {
    fn read_range(&self, range: Range<u64>) -> std::io::Result<Vec<u8>> {
        // Checked before allocating: the range comes from the archive's bytes.
        if range.start > range.end || range.end > self.size {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!(
                    "range {}..{} is outside blob '{}' of {} bytes",
                    range.start, range.end, self.key, self.size
                ),
            ));
        }
        match &self.inner {
            #[cfg(unix)]
            SourceKind::File(file) => {
                use std::os::unix::fs::FileExt;
                let mut buf = vec![0u8; (range.end - range.start) as usize];
                file.read_exact_at(&mut buf, range.start)?;
                Ok(buf)
            }
            #[cfg(not(unix))]
            SourceKind::File(file) => {
                let mut file = file.lock().unwrap_or_else(|p| p.into_inner());
                let mut buf = vec![0u8; (range.end - range.start) as usize];
                file.seek(SeekFrom::Start(range.start))?;
                file.read_exact(&mut buf)?;
                Ok(buf)
            }
            SourceKind::Remote { blobs, runtime } => runtime
                .block_on(blobs.get_range(&self.key, range))
                .map(|b| b.to_vec())
                .map_err(std::io::Error::other),
        }
    }
}
