//! The bytes `relume upload` sends for a capture, and their SHA-256.
//!
//! An archive file is sent as it is. A capture folder is sent as a tar made
//! on the fly: its visible regular files (hidden names and folder symlinks
//! left out), sorted by their `/`-separated relative names, each with a GNU
//! header of mode 0644, uid/gid 0, mtime 0 and no user names — the same
//! folder always gives the same bytes, so its hash is stable and the server
//! can tell it already has it. The tar is made twice (once to hash it, once
//! to send it), streamed through a bounded channel from a blocking task, and
//! never written to a file.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::pin::Pin;

use bytes::Bytes;
use futures::Stream;
use sha2::{Digest as _, Sha256};

use super::ClientError;

/// Size of the chunks sent (and of the channel's items).
pub const CHUNK: usize = 256 << 10;
/// Chunks the packing task may be ahead of the network.
const AHEAD: usize = 4;

/// A request body: chunks of bytes, or the error that broke it off.
pub type BodyStream = Pin<Box<dyn Stream<Item = Result<Bytes, std::io::Error>> + Send>>;

/// One file of a capture folder.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PackEntry {
    /// Relative name in the tar, `/`-separated.
    pub name: String,
    pub path: PathBuf,
    pub size: u64,
}

/// The SHA-256 and length of what would be sent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Digest {
    pub sha256: String,
    pub bytes: u64,
}

fn hidden(name: &std::ffi::OsStr) -> bool {
    name.to_str().is_some_and(|n| n.starts_with('.'))
}

/// The files of a capture folder, sorted by name (see the module doc).
pub fn list_folder(root: &Path) -> Result<Vec<PackEntry>, ClientError> {
    let mut out = Vec::new();
    let mut stack = vec![(root.to_path_buf(), String::new())];
    while let Some((dir, prefix)) = stack.pop() {
        for entry in std::fs::read_dir(&dir).map_err(|e| ClientError::io(&dir, e))? {
            let entry = entry.map_err(|e| ClientError::io(&dir, e))?;
            let file_name = entry.file_name();
            if hidden(&file_name) {
                continue;
            }
            let path = entry.path();
            let Some(name) = file_name.to_str() else {
                return Err(ClientError::BadName(path));
            };
            let rel = if prefix.is_empty() {
                name.to_string()
            } else {
                format!("{prefix}/{name}")
            };
            let link = entry
                .file_type()
                .map_err(|e| ClientError::io(&path, e))?
                .is_symlink();
            // Follows links to files; folders are entered only when real.
            let meta = std::fs::metadata(&path).map_err(|e| ClientError::io(&path, e))?;
            if meta.is_dir() {
                if !link {
                    stack.push((path, rel));
                }
            } else if meta.is_file() {
                out.push(PackEntry {
                    name: rel,
                    path,
                    size: meta.len(),
                });
            }
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// The files of a capture folder that make up the capture, sorted by name:
/// what [`crate::capture::Capture::open`] reads from it (the light file,
/// capture.json, the photos the `.lp` names, the ambient photo), the same
/// rule `relume fit` and the server apply (docs/CAPTURES.md). A folder the
/// reader refuses is sent as its light files, capture.json and photos, so
/// the server names the problem; camera originals (RAW) and RTIBuilder's
/// `original-captures/` and `finished-files/` are never sent.
pub fn capture_files(root: &Path) -> Result<Vec<PackEntry>, ClientError> {
    use crate::capture::{layout, Capture, CaptureLimits};
    let mut all = list_folder(root)?;
    match Capture::open(root, &CaptureLimits::default()) {
        Ok(cap) => {
            let members: std::collections::HashSet<&str> = cap.member_names().into_iter().collect();
            all.retain(|e| members.contains(e.name.as_str()));
        }
        Err(_) => all.retain(|e| {
            let base = e.name.rsplit('/').next().unwrap_or(&e.name);
            !layout::is_left_out(&e.name)
                && (layout::is_light_file(&e.name)
                    || base.eq_ignore_ascii_case("capture.json")
                    || crate::capture::has_image_extension(&e.name))
        }),
    }
    Ok(all)
}

/// Reads exactly `size` bytes of a file: a file that shrank while being sent
/// is an error (a tar with a short entry would be corrupt), bytes beyond
/// `size` are left out.
struct Exact<R> {
    inner: R,
    left: u64,
    path: PathBuf,
}

impl<R: Read> Read for Exact<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.left == 0 {
            return Ok(0);
        }
        let want = buf.len().min(self.left.min(usize::MAX as u64) as usize);
        let n = self.inner.read(&mut buf[..want])?;
        if n == 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                format!("{} became shorter while it was sent", self.path.display()),
            ));
        }
        self.left -= n as u64;
        Ok(n)
    }
}

/// Writes the tar of `entries` into `out` and returns it.
pub fn write_tar<W: Write>(entries: &[PackEntry], out: W) -> Result<W, ClientError> {
    let mut tar = tar::Builder::new(out);
    for e in entries {
        let mut header = tar::Header::new_gnu();
        header.set_size(e.size);
        header.set_mode(0o644);
        header.set_mtime(0);
        header.set_uid(0);
        header.set_gid(0);
        header.set_entry_type(tar::EntryType::Regular);
        let file = std::fs::File::open(&e.path).map_err(|err| ClientError::io(&e.path, err))?;
        let reader = Exact {
            inner: std::io::BufReader::with_capacity(CHUNK, file),
            left: e.size,
            path: e.path.clone(),
        };
        tar.append_data(&mut header, &e.name, reader)
            .map_err(|err| ClientError::io(&e.path, err))?;
    }
    tar.into_inner().map_err(|err| ClientError::io("tar", err))
}

/// Hashes what is written through it, and counts it.
struct Hashing<F: FnMut(u64)> {
    hasher: Sha256,
    bytes: u64,
    progress: F,
}

impl<F: FnMut(u64)> Write for Hashing<F> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.hasher.update(buf);
        self.bytes += buf.len() as u64;
        (self.progress)(buf.len() as u64);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// SHA-256 and size of the folder's tar (blocking: reads every file).
pub fn hash_folder(entries: &[PackEntry], progress: impl FnMut(u64)) -> Result<Digest, ClientError> {
    let h = write_tar(
        entries,
        Hashing {
            hasher: Sha256::new(),
            bytes: 0,
            progress,
        },
    )?;
    Ok(Digest {
        sha256: hex::encode(h.hasher.finalize()),
        bytes: h.bytes,
    })
}

/// SHA-256 and size of a file (blocking).
pub fn hash_file(path: &Path, mut progress: impl FnMut(u64)) -> Result<Digest, ClientError> {
    let mut file = std::fs::File::open(path).map_err(|e| ClientError::io(path, e))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; CHUNK];
    let mut bytes = 0u64;
    loop {
        let n = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(ClientError::io(path, e)),
        };
        hasher.update(&buf[..n]);
        bytes += n as u64;
        progress(n as u64);
    }
    Ok(Digest {
        sha256: hex::encode(hasher.finalize()),
        bytes,
    })
}

/// A `Write` that sends chunks into a bounded channel (blocking when the
/// network is behind); fails once the receiver is gone (request aborted).
struct ChannelWriter {
    tx: tokio::sync::mpsc::Sender<Result<Bytes, std::io::Error>>,
    buf: Vec<u8>,
}

impl ChannelWriter {
    fn send(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let chunk = Bytes::from(std::mem::replace(&mut self.buf, Vec::with_capacity(CHUNK)));
        self.tx
            .blocking_send(Ok(chunk))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "the upload was stopped"))
    }
}

impl Write for ChannelWriter {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        let room = CHUNK - self.buf.len();
        let n = data.len().min(room);
        self.buf.extend_from_slice(&data[..n]);
        if self.buf.len() == CHUNK {
            self.send()?;
        }
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.send()
    }
}

fn receiver_stream(rx: tokio::sync::mpsc::Receiver<Result<Bytes, std::io::Error>>) -> BodyStream {
    Box::pin(futures::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|item| (item, rx))
    }))
}

/// The folder's tar as a stream, made in a blocking task as it is sent. An
/// error (a file unreadable or changed) ends the stream with that error, so
/// the request is broken off rather than sent short.
pub fn folder_stream(entries: Vec<PackEntry>) -> BodyStream {
    let (tx, rx) = tokio::sync::mpsc::channel(AHEAD);
    tokio::task::spawn_blocking(move || {
        let writer = ChannelWriter {
            tx: tx.clone(),
            buf: Vec::with_capacity(CHUNK),
        };
        let result =
            write_tar(&entries, writer).and_then(|mut w| w.flush().map_err(|e| ClientError::io("tar", e)));
        if let Err(e) = result {
            let _ = tx.blocking_send(Err(std::io::Error::other(e.to_string())));
        }
    });
    receiver_stream(rx)
}

/// A file as a stream, read in chunks.
pub async fn file_stream(path: &Path) -> Result<BodyStream, ClientError> {
    let file = tokio::fs::File::open(path)
        .await
        .map_err(|e| ClientError::io(path, e))?;
    Ok(Box::pin(tokio_util::io::ReaderStream::with_capacity(file, CHUNK)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures::StreamExt;

    fn capture_folder(root: &Path) {
        std::fs::create_dir_all(root.join("sub dir")).unwrap();
        std::fs::write(root.join("lights.lp"), b"1\nimg 0.png 0 0 1\n").unwrap();
        std::fs::write(root.join("img 0.png"), vec![7u8; 1000]).unwrap();
        std::fs::write(root.join("sub dir/notes.txt"), b"n").unwrap();
        std::fs::write(root.join(".DS_Store"), b"junk").unwrap();
    }

    #[test]
    fn the_folder_tar_is_sorted_deterministic_and_readable() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("cap");
        capture_folder(&root);
        let entries = list_folder(&root).unwrap();
        let names: Vec<&str> = entries.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, vec!["img 0.png", "lights.lp", "sub dir/notes.txt"]);

        let bytes = write_tar(&entries, Vec::new()).unwrap();
        let digest = hash_folder(&entries, |_| {}).unwrap();
        assert_eq!(digest.bytes, bytes.len() as u64);
        assert_eq!(digest.sha256, hex::encode(Sha256::digest(&bytes)));

        // A copy with other times and modes gives the same bytes.
        let copy = dir.path().join("copy");
        capture_folder(&copy);
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(copy.join("lights.lp"), b"1\nimg 0.png 0 0 1\n").unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(copy.join("img 0.png"), std::fs::Permissions::from_mode(0o600)).unwrap();
        }
        let again = hash_folder(&list_folder(&copy).unwrap(), |_| {}).unwrap();
        assert_eq!(again, digest);

        let mut tar = tar::Archive::new(std::io::Cursor::new(bytes));
        let listed: Vec<(String, u64, u32, u64)> = tar
            .entries()
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                let h = e.header();
                (
                    e.path().unwrap().to_string_lossy().into_owned(),
                    h.size().unwrap(),
                    h.mode().unwrap(),
                    h.mtime().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            listed,
            vec![
                ("img 0.png".to_string(), 1000, 0o644, 0),
                ("lights.lp".to_string(), 18, 0o644, 0),
                ("sub dir/notes.txt".to_string(), 1, 0o644, 0),
            ]
        );
        // The capture reader takes it.
        let tar_path = dir.path().join("cap.tar");
        std::fs::write(&tar_path, write_tar(&entries, Vec::new()).unwrap()).unwrap();
        assert_eq!(
            crate::capture::sniff(&std::fs::read(&tar_path).unwrap()),
            crate::capture::ArchiveKind::Tar
        );
    }

    #[tokio::test]
    async fn the_stream_sends_the_hashed_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("cap");
        capture_folder(&root);
        // Large enough for several chunks.
        std::fs::write(root.join("big.bin"), vec![3u8; 3 * CHUNK + 17]).unwrap();
        let entries = list_folder(&root).unwrap();
        let digest = hash_folder(&entries, |_| {}).unwrap();
        let mut stream = folder_stream(entries);
        let mut sent = Vec::new();
        while let Some(chunk) = stream.next().await {
            sent.extend_from_slice(&chunk.unwrap());
        }
        assert_eq!(sent.len() as u64, digest.bytes);
        assert_eq!(hex::encode(Sha256::digest(&sent)), digest.sha256);

        let file = dir.path().join("a file.bin");
        std::fs::write(&file, vec![9u8; CHUNK + 5]).unwrap();
        let d = hash_file(&file, |_| {}).unwrap();
        let mut s = file_stream(&file).await.unwrap();
        let mut got = Vec::new();
        while let Some(c) = s.next().await {
            got.extend_from_slice(&c.unwrap());
        }
        assert_eq!(
            (got.len() as u64, hex::encode(Sha256::digest(&got))),
            (d.bytes, d.sha256)
        );
    }

    #[tokio::test]
    async fn a_file_that_shrinks_breaks_the_stream_off() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("cap");
        capture_folder(&root);
        let mut entries = list_folder(&root).unwrap();
        entries[0].size += 10; // as if the file shrank after listing
        let mut stream = folder_stream(entries);
        let mut error = None;
        while let Some(chunk) = stream.next().await {
            if let Err(e) = chunk {
                error = Some(e.to_string());
            }
        }
        let error = error.expect("the stream ends with an error");
        assert!(error.contains("became shorter"), "{error}");
    }
}
