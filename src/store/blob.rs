//! The blob store: uploaded captures and texture archives, by key.
//!
//! Writes are put-to-temp + commit, so a reader never sees a partial blob:
//! - on a local folder a [`BlobWrite`] writes a file under `tmp/` and `commit`
//!   renames it to its key; a crash leaves only `tmp/` garbage, which start-up
//!   removes;
//! - on object stores (S3 and compatible) it is a multipart upload straight to
//!   the key: the parts are invisible until `commit` completes the upload, and
//!   `abort` (or a crash) leaves no object (S3 keeps the parts of an upload
//!   neither completed nor aborted until a bucket lifecycle rule
//!   `AbortIncompleteMultipartUpload` removes them; see README).
//!
//! Reads are ranged (`GET` with `Range` on S3), because texture archives are
//! read tile by tile.
//!
//! Keys are relative paths of `/`-separated segments built by the service
//! itself (`captures/<uuid>`, `textures/<uuid>.pmtiles`, `tmp/<uuid>`), never
//! taken from a request.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;
#[cfg(not(unix))]
use std::sync::Mutex;

use bytes::Bytes;
use futures::TryStreamExt;
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStore, WriteMultipart};
use tokio::io::AsyncWriteExt;

use super::StoreError;

/// Prefix of temporary blobs (writes not yet committed).
pub const TMP_PREFIX: &str = "tmp";

/// One listed blob.
#[derive(Clone, Debug, PartialEq)]
pub struct BlobInfo {
    pub key: String,
    pub size: u64,
    /// Last modification, Unix milliseconds.
    pub modified_ms: i64,
}

/// A blob being written; nothing is visible under its key until `commit`.
#[async_trait::async_trait]
pub trait BlobWrite: Send {
    async fn write(&mut self, chunk: Bytes) -> Result<(), StoreError>;
    /// Makes the blob visible under its key; returns its size.
    async fn commit(self: Box<Self>) -> Result<u64, StoreError>;
    /// Drops the temporary bytes.
    async fn abort(self: Box<Self>) -> Result<(), StoreError>;
}

/// Where blobs live (model: pict-rs's `Store`).
#[async_trait::async_trait]
pub trait BlobStore: Send + Sync + 'static {
    /// For logs: `local:/path` or the object store URL.
    fn describe(&self) -> String;
    /// Starts a write of `key` through a temporary blob.
    async fn begin_put(&self, key: &str) -> Result<Box<dyn BlobWrite>, StoreError>;
    /// Stores a finished local file under `key` and removes the file: a rename
    /// when the store is a folder on the same file system, else an upload.
    async fn put_file(&self, key: &str, file: &Path) -> Result<u64, StoreError>;
    /// Bytes `range` of `key`, checked against its size (one more request).
    async fn read_range(&self, key: &str, range: Range<u64>) -> Result<Bytes, StoreError>;
    /// Bytes `range` of `key` in one ranged read, for callers that know the
    /// blob's size and have checked the range against it ([`BlobSource`]).
    async fn get_range(&self, key: &str, range: Range<u64>) -> Result<Bytes, StoreError> {
        self.read_range(key, range).await
    }
    async fn size(&self, key: &str) -> Result<u64, StoreError>;
    /// Deletes a blob; a missing blob is not an error.
    async fn delete(&self, key: &str) -> Result<(), StoreError>;
    /// Blobs whose key starts with `prefix/`.
    async fn list(&self, prefix: &str) -> Result<Vec<BlobInfo>, StoreError>;
    /// The file holding `key` when the store is a local folder (no copy needed).
    fn local_path(&self, key: &str) -> Option<PathBuf>;

    /// A local file with the blob's bytes: the blob's own file for a local
    /// store, else a download into `spool` (removed when the copy is dropped).
    async fn local_copy(&self, key: &str, spool: &Path) -> Result<LocalCopy, StoreError> {
        if let Some(path) = self.local_path(key) {
            if tokio::fs::metadata(&path).await.is_ok() {
                return Ok(LocalCopy {
                    path,
                    temporary: false,
                });
            }
            return Err(StoreError::BlobNotFound(key.to_string()));
        }
        tokio::fs::create_dir_all(spool)
            .await
            .map_err(|e| StoreError::io(spool, e))?;
        let copy = LocalCopy {
            path: spool.join(format!("fetch-{}", uuid::Uuid::new_v4())),
            temporary: true,
        };
        let size = self.size(key).await?;
        let mut file = tokio::fs::File::create(&copy.path)
            .await
            .map_err(|e| StoreError::io(&copy.path, e))?;
        const CHUNK: u64 = 8 << 20;
        let mut at = 0;
        while at < size {
            let end = (at + CHUNK).min(size);
            let bytes = self.read_range(key, at..end).await?;
            file.write_all(&bytes)
                .await
                .map_err(|e| StoreError::io(&copy.path, e))?;
            at = end;
        }
        file.flush().await.map_err(|e| StoreError::io(&copy.path, e))?;
        Ok(copy)
    }
}

/// A local file holding a blob's bytes; a downloaded copy is deleted on drop.
#[derive(Debug)]
pub struct LocalCopy {
    pub path: PathBuf,
    temporary: bool,
}

impl Drop for LocalCopy {
    fn drop(&mut self) {
        if self.temporary {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// A [`BlobStore`] on any `object_store` backend, with a fast path for local
/// folders (plain files, renames, `pread`-style reads). Clones share the backend.
#[derive(Clone)]
pub struct ObjectBlobStore {
    store: Arc<dyn ObjectStore>,
    /// Prefix of every key inside the backend (the path of an `s3://bucket/path` URL).
    base: String,
    /// The folder, when the backend is a local file system.
    local_root: Option<PathBuf>,
    url: String,
}

impl ObjectBlobStore {
    /// A store in a local folder (created if missing).
    pub fn local(root: &Path) -> Result<ObjectBlobStore, StoreError> {
        std::fs::create_dir_all(root).map_err(|e| StoreError::io(root, e))?;
        let root = std::fs::canonicalize(root).map_err(|e| StoreError::io(root, e))?;
        let fs =
            object_store::local::LocalFileSystem::new_with_prefix(&root).map_err(|e| StoreError::Blob {
                key: String::new(),
                source: e,
            })?;
        Ok(ObjectBlobStore {
            store: Arc::new(fs),
            base: String::new(),
            url: format!("local:{}", root.display()),
            local_root: Some(root),
        })
    }

    /// A store from a URL: `file:///path`, `memory://` (tests), `s3://bucket/prefix`
    /// (credentials, region and endpoint from the usual `AWS_*` environment
    /// variables: `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_REGION`,
    /// `AWS_ENDPOINT_URL`, `AWS_ALLOW_HTTP`, …).
    pub fn from_url(url: &str) -> Result<ObjectBlobStore, StoreError> {
        ObjectBlobStore::from_url_with(url, &[])
    }

    /// [`from_url`](Self::from_url) with object-store options that override the
    /// environment, by `object_store`'s names (`aws_endpoint`, `aws_allow_http`,
    /// `aws_access_key_id`, `aws_region`, …).
    pub fn from_url_with(url: &str, options: &[(String, String)]) -> Result<ObjectBlobStore, StoreError> {
        let bad = |reason: String| StoreError::BadUrl {
            url: url.to_string(),
            reason,
        };
        let parsed = url::Url::parse(url).map_err(|e| bad(e.to_string()))?;
        let base = parsed.path().trim_matches('/').to_string();
        let store: Arc<dyn ObjectStore> = match parsed.scheme() {
            "file" => {
                let path = parsed.to_file_path().map_err(|_| bad("not a file path".into()))?;
                return ObjectBlobStore::local(&path);
            }
            "memory" => Arc::new(object_store::memory::InMemory::new()),
            "s3" => {
                let mut builder = object_store::aws::AmazonS3Builder::from_env().with_url(url);
                for (key, value) in options {
                    let key: object_store::aws::AmazonS3ConfigKey =
                        key.parse().map_err(|e: object_store::Error| bad(e.to_string()))?;
                    builder = builder.with_config(key, value);
                }
                Arc::new(builder.build().map_err(|e| bad(e.to_string()))?)
            }
            other => {
                return Err(bad(format!(
                    "unsupported scheme '{other}' (use file://, s3:// or memory://)"
                )))
            }
        };
        if !options.is_empty() && parsed.scheme() != "s3" {
            return Err(bad("storage options apply to s3:// URLs only".into()));
        }
        let base = if parsed.scheme() == "s3" {
            base
        } else {
            String::new()
        };
        Ok(ObjectBlobStore {
            store,
            base,
            local_root: None,
            url: url.to_string(),
        })
    }

    fn path(&self, key: &str) -> ObjectPath {
        if self.base.is_empty() {
            ObjectPath::from(key)
        } else {
            ObjectPath::from(format!("{}/{key}", self.base))
        }
    }

    fn error(key: &str, e: object_store::Error) -> StoreError {
        match e {
            object_store::Error::NotFound { .. } => StoreError::BlobNotFound(key.to_string()),
            source => StoreError::Blob {
                key: key.to_string(),
                source,
            },
        }
    }

    fn tmp_key() -> String {
        format!("{TMP_PREFIX}/{}", uuid::Uuid::new_v4())
    }
}

/// A local-folder write: a file under `tmp/`, renamed into place.
struct LocalWrite {
    file: tokio::fs::File,
    tmp: PathBuf,
    dest: PathBuf,
    bytes: u64,
}

#[async_trait::async_trait]
impl BlobWrite for LocalWrite {
    async fn write(&mut self, chunk: Bytes) -> Result<(), StoreError> {
        self.file
            .write_all(&chunk)
            .await
            .map_err(|e| StoreError::io(&self.tmp, e))?;
        self.bytes += chunk.len() as u64;
        Ok(())
    }

    async fn commit(mut self: Box<Self>) -> Result<u64, StoreError> {
        self.file
            .flush()
            .await
            .map_err(|e| StoreError::io(&self.tmp, e))?;
        self.file
            .sync_all()
            .await
            .map_err(|e| StoreError::io(&self.tmp, e))?;
        if let Some(dir) = self.dest.parent() {
            tokio::fs::create_dir_all(dir)
                .await
                .map_err(|e| StoreError::io(dir, e))?;
        }
        tokio::fs::rename(&self.tmp, &self.dest)
            .await
            .map_err(|e| StoreError::io(&self.dest, e))?;
        Ok(self.bytes)
    }

    async fn abort(self: Box<Self>) -> Result<(), StoreError> {
        drop(self.file);
        tokio::fs::remove_file(&self.tmp)
            .await
            .map_err(|e| StoreError::io(&self.tmp, e))
    }
}

/// An object-store write: a multipart upload to the key, invisible until it
/// is completed at commit.
struct ObjectWrite {
    upload: WriteMultipart,
    key: String,
    bytes: u64,
}

#[async_trait::async_trait]
impl BlobWrite for ObjectWrite {
    async fn write(&mut self, chunk: Bytes) -> Result<(), StoreError> {
        // Bounds the parts in flight, hence the memory a slow backend can pin.
        self.upload
            .wait_for_capacity(4)
            .await
            .map_err(|e| ObjectBlobStore::error(&self.key, e))?;
        self.bytes += chunk.len() as u64;
        self.upload.put(chunk);
        Ok(())
    }

    async fn commit(self: Box<Self>) -> Result<u64, StoreError> {
        let ObjectWrite { upload, key, bytes } = *self;
        upload
            .finish()
            .await
            .map_err(|e| ObjectBlobStore::error(&key, e))?;
        Ok(bytes)
    }

    async fn abort(self: Box<Self>) -> Result<(), StoreError> {
        self.upload
            .abort()
            .await
            .map_err(|e| ObjectBlobStore::error(&self.key, e))
    }
}

#[async_trait::async_trait]
impl BlobStore for ObjectBlobStore {
    fn describe(&self) -> String {
        self.url.clone()
    }

    async fn begin_put(&self, key: &str) -> Result<Box<dyn BlobWrite>, StoreError> {
        if let Some(root) = &self.local_root {
            let tmp = root.join(Self::tmp_key());
            if let Some(dir) = tmp.parent() {
                tokio::fs::create_dir_all(dir)
                    .await
                    .map_err(|e| StoreError::io(dir, e))?;
            }
            let file = tokio::fs::File::create(&tmp)
                .await
                .map_err(|e| StoreError::io(&tmp, e))?;
            return Ok(Box::new(LocalWrite {
                file,
                tmp,
                dest: root.join(key),
                bytes: 0,
            }));
        }
        let upload = self
            .store
            .put_multipart(&self.path(key))
            .await
            .map_err(|e| Self::error(key, e))?;
        Ok(Box::new(ObjectWrite {
            upload: WriteMultipart::new(upload),
            key: key.to_string(),
            bytes: 0,
        }))
    }

    async fn put_file(&self, key: &str, file: &Path) -> Result<u64, StoreError> {
        let size = tokio::fs::metadata(file)
            .await
            .map_err(|e| StoreError::io(file, e))?
            .len();
        if let Some(root) = &self.local_root {
            let dest = root.join(key);
            if let Some(dir) = dest.parent() {
                tokio::fs::create_dir_all(dir)
                    .await
                    .map_err(|e| StoreError::io(dir, e))?;
            }
            if tokio::fs::rename(file, &dest).await.is_ok() {
                return Ok(size);
            }
            // Another file system: copy through a temporary blob below.
        }
        let mut writer = self.begin_put(key).await?;
        let mut src = tokio::fs::File::open(file)
            .await
            .map_err(|e| StoreError::io(file, e))?;
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = tokio::io::AsyncReadExt::read(&mut src, &mut buf)
                .await
                .map_err(|e| StoreError::io(file, e))?;
            if n == 0 {
                break;
            }
            if let Err(e) = writer.write(Bytes::copy_from_slice(&buf[..n])).await {
                let _ = writer.abort().await;
                return Err(e);
            }
        }
        let written = writer.commit().await?;
        let _ = tokio::fs::remove_file(file).await;
        Ok(written)
    }

    async fn read_range(&self, key: &str, range: Range<u64>) -> Result<Bytes, StoreError> {
        let size = self.size(key).await?;
        if range.start > range.end || range.end > size {
            return Err(StoreError::BadRange {
                key: key.to_string(),
                start: range.start,
                end: range.end,
                size,
            });
        }
        self.get_range(key, range).await
    }

    async fn get_range(&self, key: &str, range: Range<u64>) -> Result<Bytes, StoreError> {
        if range.start >= range.end {
            return Ok(Bytes::new());
        }
        self.store
            .get_range(&self.path(key), range)
            .await
            .map_err(|e| Self::error(key, e))
    }

    async fn size(&self, key: &str) -> Result<u64, StoreError> {
        Ok(self
            .store
            .head(&self.path(key))
            .await
            .map_err(|e| Self::error(key, e))?
            .size)
    }

    async fn delete(&self, key: &str) -> Result<(), StoreError> {
        match self.store.delete(&self.path(key)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(Self::error(key, e)),
        }
    }

    async fn list(&self, prefix: &str) -> Result<Vec<BlobInfo>, StoreError> {
        let base = self.path(prefix);
        let strip = if self.base.is_empty() {
            0
        } else {
            self.base.len() + 1
        };
        let metas: Vec<object_store::ObjectMeta> = self
            .store
            .list(Some(&base))
            .try_collect()
            .await
            .map_err(|e| Self::error(prefix, e))?;
        Ok(metas
            .into_iter()
            .map(|m| BlobInfo {
                key: m.location.as_ref().get(strip..).unwrap_or_default().to_string(),
                size: m.size,
                modified_ms: m.last_modified.timestamp_millis(),
            })
            .collect())
    }

    fn local_path(&self, key: &str) -> Option<PathBuf> {
        self.local_root.as_ref().map(|root| root.join(key))
    }
}

/// A synchronous [`crate::archive::RangeRead`] over one blob, for the archive
/// reader on a blocking thread: reads a local file directly, or blocks on the
/// object store through the runtime handle.
pub struct BlobSource {
    key: String,
    size: u64,
    inner: SourceKind,
}

enum SourceKind {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::archive::RangeRead;

    async fn exercise(store: Arc<dyn BlobStore>) {
        let mut w = store.begin_put("textures/a.bin").await.unwrap();
        w.write(Bytes::from_static(b"hello ")).await.unwrap();
        w.write(Bytes::from_static(b"world")).await.unwrap();
        // Not visible before commit.
        assert!(matches!(
            store.size("textures/a.bin").await,
            Err(StoreError::BlobNotFound(_))
        ));
        assert_eq!(w.commit().await.unwrap(), 11);
        assert_eq!(store.size("textures/a.bin").await.unwrap(), 11);
        assert_eq!(
            &store.read_range("textures/a.bin", 6..11).await.unwrap()[..],
            b"world"
        );
        assert!(matches!(
            store.read_range("textures/a.bin", 6..12).await,
            Err(StoreError::BadRange { size: 11, .. })
        ));
        // Committed writes leave nothing under tmp/.
        assert!(store.list(TMP_PREFIX).await.unwrap().is_empty());

        let mut w = store.begin_put("textures/b.bin").await.unwrap();
        w.write(Bytes::from_static(b"partial")).await.unwrap();
        w.abort().await.unwrap();
        assert!(matches!(
            store.size("textures/b.bin").await,
            Err(StoreError::BlobNotFound(_))
        ));

        let spool = tempfile::tempdir().unwrap();
        let file = spool.path().join("upload");
        std::fs::write(&file, b"0123456789").unwrap();
        assert_eq!(store.put_file("captures/c", &file).await.unwrap(), 10);
        assert!(!file.exists(), "put_file consumes the file");
        let listed = store.list("captures").await.unwrap();
        assert_eq!(listed.len(), 1);
        assert_eq!((listed[0].key.as_str(), listed[0].size), ("captures/c", 10));

        let copy = store.local_copy("captures/c", spool.path()).await.unwrap();
        assert_eq!(std::fs::read(&copy.path).unwrap(), b"0123456789");
        let copy_path = copy.path.clone();
        let temporary = copy.temporary;
        drop(copy);
        assert_eq!(
            copy_path.exists(),
            !temporary,
            "downloaded copies go away, local files stay"
        );

        let src = BlobSource::open(store.clone(), "captures/c").await.unwrap();
        let read =
            tokio::task::spawn_blocking(move || (src.read_range(2..5).unwrap(), src.read_range(8..11)))
                .await
                .unwrap();
        assert_eq!(read.0, b"234");
        assert_eq!(read.1.unwrap_err().kind(), std::io::ErrorKind::UnexpectedEof);

        store.delete("captures/c").await.unwrap();
        store.delete("captures/c").await.unwrap();
        assert!(store.list("captures").await.unwrap().is_empty());
    }

    #[tokio::test]
    async fn local_folder_store_semantics() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(ObjectBlobStore::local(dir.path()).unwrap());
        assert!(store.local_path("x").is_some());
        exercise(store).await;
    }

    #[tokio::test]
    async fn object_store_semantics_without_local_files() {
        let store = Arc::new(ObjectBlobStore::from_url("memory://").unwrap());
        assert!(store.local_path("x").is_none());
        exercise(store).await;
    }

    #[tokio::test]
    async fn s3_store_semantics() {
        let Some(bucket) = crate::store::testing::S3TestBucket::create().await else {
            return;
        };
        let store = Arc::new(bucket.store("relume/unit").unwrap());
        assert!(store.local_path("x").is_none());
        exercise(store).await;
        // Everything lives under the URL's prefix; nothing is left but the
        // committed blob (no temporary copies, no aborted uploads).
        assert_eq!(
            bucket.keys().await,
            vec!["relume/unit/textures/a.bin".to_string()]
        );
    }

    #[tokio::test]
    async fn s3_multipart_writes_are_invisible_until_complete_and_aborts_leave_nothing() {
        let Some(bucket) = crate::store::testing::S3TestBucket::create().await else {
            return;
        };
        let store = bucket.store("p").unwrap();
        // 12 MiB: three parts of the multipart upload (5 + 5 + 2 MiB).
        let data: Vec<u8> = (0..12u32 << 20)
            .map(|i| (i.wrapping_mul(7) % 251) as u8)
            .collect();
        let mut w = store.begin_put("textures/big.pmtiles").await.unwrap();
        for chunk in data.chunks(1 << 20) {
            w.write(Bytes::copy_from_slice(chunk)).await.unwrap();
        }
        assert!(matches!(
            store.size("textures/big.pmtiles").await,
            Err(StoreError::BlobNotFound(_))
        ));
        assert!(store.list("textures").await.unwrap().is_empty());
        assert_eq!(w.commit().await.unwrap(), 12 << 20);
        assert_eq!(store.size("textures/big.pmtiles").await.unwrap(), 12 << 20);
        // Ranged reads, across part boundaries too.
        for r in [0..1u64, (5 << 20) - 3..(5 << 20) + 3, (12 << 20) - 10..12 << 20] {
            let got = store.read_range("textures/big.pmtiles", r.clone()).await.unwrap();
            assert_eq!(&got[..], &data[r.start as usize..r.end as usize]);
        }
        let src = BlobSource::open(Arc::new(store.clone()), "textures/big.pmtiles")
            .await
            .unwrap();
        assert_eq!(src.size(), 12 << 20);
        assert_eq!(
            &src.read_range_async(100..200).await.unwrap()[..],
            &data[100..200]
        );
        assert!(matches!(
            src.read_range_async(100..(12 << 20) + 1).await,
            Err(StoreError::BadRange { .. })
        ));

        // An aborted write after a part went up, and one dropped without commit
        // or abort (a crash): neither leaves a visible object.
        let mut w = store.begin_put("textures/aborted.pmtiles").await.unwrap();
        w.write(Bytes::from(data[..6 << 20].to_vec())).await.unwrap();
        w.abort().await.unwrap();
        let mut w = store.begin_put("textures/dropped.pmtiles").await.unwrap();
        w.write(Bytes::from(data[..6 << 20].to_vec())).await.unwrap();
        drop(w);
        for key in ["textures/aborted.pmtiles", "textures/dropped.pmtiles"] {
            assert!(
                matches!(store.size(key).await, Err(StoreError::BlobNotFound(_))),
                "{key}"
            );
        }
        let listed = store.list("textures").await.unwrap();
        assert_eq!(
            listed
                .iter()
                .map(|b| (b.key.as_str(), b.size))
                .collect::<Vec<_>>(),
            vec![("textures/big.pmtiles", 12 << 20)]
        );
        assert_eq!(bucket.keys().await, vec!["p/textures/big.pmtiles".to_string()]);
        store.delete("textures/big.pmtiles").await.unwrap();
        store.delete("textures/big.pmtiles").await.unwrap();
        assert!(bucket.keys().await.is_empty());
    }

    #[test]
    fn unsupported_urls_are_refused() {
        assert!(matches!(
            ObjectBlobStore::from_url("ftp://host/x"),
            Err(StoreError::BadUrl { .. })
        ));
        assert!(matches!(
            ObjectBlobStore::from_url("not a url"),
            Err(StoreError::BadUrl { .. })
        ));
    }
}
