//! The crate's one way to write an output file: a temporary sibling, written,
//! synced, and renamed over the target only when complete, so a failure at any
//! point leaves no partial or temporary file and an existing target untouched.
//!
//! File mode: every output is created with mode [`OUTPUT_MODE`] (0644) under the
//! user's umask. These are files the user asked for (textures, images, maps,
//! captures): readable by others like any file `cp` or a shell redirect makes
//! under the usual umask 022, writable by the owner only, and a stricter umask
//! (077) is still honoured. (A bare `tempfile` would be 0600 and a plain
//! `File::create` 0666 under the umask; this names one policy for all.)
//!
//! Synchronous and free of the rest of the crate: every layer may use it.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The mode (before the umask) of every file written through [`AtomicFile`].
pub const OUTPUT_MODE: u32 = 0o644;

/// An output file being written: [`AtomicFile::commit`] puts it in place;
/// dropping it without a commit deletes the temporary file.
pub struct AtomicFile {
    tmp: tempfile::NamedTempFile,
    path: PathBuf,
}

impl AtomicFile {
    /// Creates the temporary file `.{name}.XXXXXX.tmp` in `path`'s folder (the
    /// current folder for a bare name), which must exist.
    pub fn create(path: &Path) -> io::Result<AtomicFile> {
        let folder = folder_of(path);
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let prefix = format!(".{name}.");
        let mut builder = tempfile::Builder::new();
        builder.prefix(&prefix).suffix(".tmp");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            builder.permissions(std::fs::Permissions::from_mode(OUTPUT_MODE));
        }
        Ok(AtomicFile {
            tmp: builder.tempfile_in(folder)?,
            path: path.to_path_buf(),
        })
    }

    /// The temporary file, to write into (it is also `Seek` and `Read`).
    pub fn file(&mut self) -> &mut File {
        self.tmp.as_file_mut()
    }

    /// The target this file will replace.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Syncs the file and renames it over the target.
    pub fn commit(self) -> io::Result<()> {
        self.tmp.as_file().sync_all()?;
        self.tmp.persist(&self.path).map_err(|e| e.error)?;
        Ok(())
    }
}

/// The folder a file at `path` is created in: its parent, or `.` for a bare name.
pub fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Writes `path` with `write`, committing only when it succeeds.
pub fn write_with<T, E: From<io::Error>>(
    path: &Path,
    write: impl FnOnce(&mut File) -> Result<T, E>,
) -> Result<T, E> {
    let mut out = AtomicFile::create(path)?;
    let value = write(out.file())?;
    out.commit()?;
    Ok(value)
}

/// Writes `bytes` to `path`.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_with(path, |file| file.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_exactly_the_bytes_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out file.png");
        write_bytes(&path, b"first").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        // overwriting replaces the file; no temporary files remain
        write_bytes(&path, b"second, longer").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second, longer");
        assert_eq!(entries(dir.path()), vec!["out file.png"]);
    }

    #[cfg(unix)]
    #[test]
    fn outputs_get_the_documented_mode_under_the_umask() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.pmtiles");
        write_bytes(&path, b"x").unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        // the umask can only take bits away, and never leaves the file unreadable to its owner
        assert_eq!(mode & !OUTPUT_MODE, 0, "mode {mode:o}");
        assert_eq!(mode & 0o600, 0o600, "mode {mode:o}");
    }

    #[test]
    fn failures_leave_no_file_and_keep_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        // the target folder is missing
        let missing = dir.path().join("no/such/dir/out.jpg");
        assert_eq!(
            write_bytes(&missing, b"x").unwrap_err().kind(),
            io::ErrorKind::NotFound
        );
        assert!(entries(dir.path()).is_empty());
        // the writer fails: nothing is created
        let target = dir.path().join("bad.png");
        let failing = |_: &mut File| -> io::Result<()> { Err(io::Error::other("encoder failed")) };
        assert!(write_with(&target, failing).is_err());
        assert!(entries(dir.path()).is_empty());
        // a failed write over an existing file keeps the old content
        std::fs::write(&target, b"old").unwrap();
        let partial = |f: &mut File| -> io::Result<()> {
            f.write_all(b"partial")?;
            Err(io::Error::other("encoder failed"))
        };
        assert!(write_with(&target, partial).is_err());
        assert_eq!(std::fs::read(&target).unwrap(), b"old");
        assert_eq!(entries(dir.path()), vec!["bad.png"]);
        // an uncommitted file is removed when dropped
        let mut open = AtomicFile::create(&dir.path().join("dropped")).unwrap();
        open.file().write_all(b"x").unwrap();
        drop(open);
        assert_eq!(entries(dir.path()), vec!["bad.png"]);
    }
}
