//! Which captures the paths of `relume upload` name:
//!
//! - a file is one capture archive (zip, tar, tar.gz; the server recognises it
//!   by content and refuses what it is not);
//! - a capture folder is one capture: one holding a light file (`.lp`,
//!   `.dome`) directly or in `assembly-files/` (an RTIBuilder project, rooted
//!   at the project), or holding photos and no light file (highlight RTI);
//!   the rule is [`crate::capture::layout::is_capture_root`], the reader's;
//! - any other folder is a batch: each capture folder in it, and each
//!   file in it that is an archive by name (`.zip`, `.tar`, `.tar.gz`, `.tgz`)
//!   or by content, is one capture; other entries and hidden names are left
//!   out. One level deep only.
//!
//! Captures come out in the order of the paths, each batch sorted by name.

use std::path::{Path, PathBuf};

use super::ClientError;

/// What kind of capture a path is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SourceKind {
    /// A file, sent as it is.
    Archive,
    /// A folder holding an `.lp`, sent as a tar made on the fly.
    Folder,
}

/// One capture to upload.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CaptureSource {
    pub path: PathBuf,
    pub kind: SourceKind,
}

impl CaptureSource {
    /// A texture name from the path: the folder name, or the file name without
    /// its archive extension.
    pub fn name(&self) -> String {
        let file = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| self.path.display().to_string());
        if self.kind == SourceKind::Folder {
            return file;
        }
        let lower = file.to_ascii_lowercase();
        for ext in [".tar.gz", ".tgz", ".zip", ".tar"] {
            if lower.ends_with(ext) && lower.len() > ext.len() {
                return file[..file.len() - ext.len()].to_string();
            }
        }
        file
    }
}

fn is_hidden(path: &Path) -> bool {
    path.file_name()
        .and_then(|n| n.to_str())
        .is_some_and(|n| n.starts_with('.'))
}

/// True when the folder is a capture, by the one rule `relume fit` and the
/// server also follow ([`crate::capture::layout::is_capture_root`]): a light
/// file in it or in its `assembly-files/` (an RTIBuilder project), or photos
/// in it and no light file.
pub fn is_capture_folder(dir: &Path) -> Result<bool, ClientError> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| ClientError::io(dir, e))? {
        let entry = entry.map_err(|e| ClientError::io(dir, e))?;
        let path = entry.path();
        let Some(name) = entry.file_name().to_str().map(str::to_string) else {
            continue;
        };
        if path.is_dir() {
            // One level down: enough to see assembly-files/NAME.lp and light
            // files of sub-captures (which make this folder a batch).
            if let Ok(inner) = std::fs::read_dir(&path) {
                for e in inner.flatten() {
                    if let Some(n) = e.file_name().to_str() {
                        names.push(format!("{name}/{n}"));
                    }
                }
            }
        } else if path.is_file() {
            names.push(name);
        }
    }
    Ok(crate::capture::layout::is_capture_root(&names))
}

/// An archive by name or by its first bytes.
fn looks_like_archive(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if [".zip", ".tar", ".tar.gz", ".tgz"]
        .iter()
        .any(|ext| name.ends_with(ext))
    {
        return true;
    }
    let mut head = [0u8; 512];
    let n = std::fs::File::open(path)
        .and_then(|mut f| {
            use std::io::Read;
            let mut n = 0;
            while n < head.len() {
                match f.read(&mut head[n..])? {
                    0 => break,
                    k => n += k,
                }
            }
            Ok(n)
        })
        .unwrap_or(0);
    crate::capture::sniff(&head[..n]) != crate::capture::ArchiveKind::Unknown
}

/// The captures named by `paths` (see the module doc).
pub fn discover(paths: &[PathBuf]) -> Result<Vec<CaptureSource>, ClientError> {
    let mut out = Vec::new();
    for path in paths {
        let meta = std::fs::metadata(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => ClientError::NotFound(path.clone()),
            _ => ClientError::io(path, e),
        })?;
        if meta.is_file() {
            out.push(CaptureSource {
                path: path.clone(),
                kind: SourceKind::Archive,
            });
            continue;
        }
        if is_capture_folder(path)? {
            out.push(CaptureSource {
                path: path.clone(),
                kind: SourceKind::Folder,
            });
            continue;
        }
        let mut children: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|e| ClientError::io(path, e))?
            .map(|e| e.map(|e| e.path()).map_err(|e| ClientError::io(path, e)))
            .collect::<Result<_, _>>()?;
        children.sort();
        let before = out.len();
        for child in children.into_iter().filter(|c| !is_hidden(c)) {
            if child.is_dir() {
                if is_capture_folder(&child)? {
                    out.push(CaptureSource {
                        path: child,
                        kind: SourceKind::Folder,
                    });
                }
            } else if child.is_file() && looks_like_archive(&child) {
                out.push(CaptureSource {
                    path: child,
                    kind: SourceKind::Archive,
                });
            }
        }
        if out.len() == before {
            return Err(ClientError::NoCaptures(path.clone()));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touch(path: &Path, bytes: &[u8]) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, bytes).unwrap();
    }

    #[test]
    fn folders_archives_and_batches() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        // A batch: two capture folders (one with a space), two archives, noise.
        touch(&root.join("batch/b capture/lights.lp"), b"0\n");
        touch(&root.join("batch/a/x.LP"), b"0\n");
        touch(&root.join("batch/c.zip"), b"not really a zip");
        touch(&root.join("batch/d.bin"), b"PK\x03\x04rest");
        touch(&root.join("batch/notes.txt"), b"hello");
        touch(&root.join("batch/empty/readme.txt"), b"");
        touch(&root.join("batch/.hidden/l.lp"), b"0\n");
        touch(&root.join("single/lights.lp"), b"0\n");
        touch(&root.join("one.tar.gz"), b"\x1f\x8b");

        let found = discover(&[root.join("batch"), root.join("single"), root.join("one.tar.gz")]).unwrap();
        let got: Vec<(String, SourceKind)> = found
            .iter()
            .map(|c| (c.path.strip_prefix(root).unwrap().display().to_string(), c.kind))
            .collect();
        assert_eq!(
            got,
            vec![
                ("batch/a".to_string(), SourceKind::Folder),
                ("batch/b capture".to_string(), SourceKind::Folder),
                ("batch/c.zip".to_string(), SourceKind::Archive),
                ("batch/d.bin".to_string(), SourceKind::Archive),
                ("single".to_string(), SourceKind::Folder),
                ("one.tar.gz".to_string(), SourceKind::Archive),
            ]
        );
        let names: Vec<String> = found.iter().map(CaptureSource::name).collect();
        assert_eq!(names, vec!["a", "b capture", "c", "d.bin", "single", "one"]);
    }

    #[test]
    fn missing_paths_and_folders_without_captures_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no such");
        assert!(
            matches!(discover(std::slice::from_ref(&missing)), Err(ClientError::NotFound(p)) if p == missing)
        );
        touch(&dir.path().join("junk/readme.txt"), b"");
        assert!(matches!(
            discover(&[dir.path().join("junk")]),
            Err(ClientError::NoCaptures(_))
        ));
    }
}
