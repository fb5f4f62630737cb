//! The two kinds of [`BlobWrite`]: a temporary file renamed into place, and a
//! multipart upload completed at commit.

use super::*;

/// A local-folder write: a file under `tmp/`, renamed into place.
pub(super) struct LocalWrite {
    pub(super) file: tokio::fs::File,
    pub(super) tmp: PathBuf,
    pub(super) dest: PathBuf,
    pub(super) bytes: u64,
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
pub(super) struct ObjectWrite {
    pub(super) upload: WriteMultipart,
    pub(super) key: String,
    pub(super) bytes: u64,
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
