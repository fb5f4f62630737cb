//! Capture sources: a directory, zip, tar or tar.gz listed into checked entries
//! (safe relative names, no links, sizes within the limits), and each entry's
//! bytes read back by offset so many threads can read at once.
//!
//! Nothing is unpacked to disk except a tar.gz, which cannot be seeked: it is
//! inflated once into an anonymous temporary file and then read as a tar.

use std::collections::HashSet;
use std::fs::{self, File};
use std::io::{self, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::bufread::{DeflateDecoder, MultiGzDecoder};

use super::{CaptureError, CaptureLimits};

mod list;
mod read;

pub use list::inflations;
use list::{inflate_into, inflate_to_temp, list_dir, list_tar, list_zip};
pub(crate) use read::EntryStream;
use read::{read_exact_at, read_prefix, Region};

/// What a file's first bytes say it is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ArchiveKind {
    Zip,
    Tar,
    TarGz,
    Unknown,
}

/// Recognises an archive by its first bytes (give at least 512 for tar):
/// zip by a `PK` record signature, gzip by its magic (assumed to hold a tar,
/// checked after inflating), tar by `ustar` at offset 257 or, for old v7 tars,
/// a first header whose checksum is right.
pub fn sniff(bytes: &[u8]) -> ArchiveKind {
    if [b"PK\x03\x04", b"PK\x05\x06", b"PK\x07\x08"]
        .iter()
        .any(|m| bytes.starts_with(*m))
    {
        ArchiveKind::Zip
    } else if bytes.starts_with(&[0x1f, 0x8b]) {
        ArchiveKind::TarGz
    } else if bytes.get(257..262) == Some(b"ustar") || tar_checksum_ok(bytes) {
        ArchiveKind::Tar
    } else {
        ArchiveKind::Unknown
    }
}

/// The checksum of a 512-byte tar header: the byte sum with the checksum field
/// (148..156) counted as spaces, stored there as octal.
fn tar_checksum_ok(bytes: &[u8]) -> bool {
    let Some(header) = bytes.get(..512) else {
        return false;
    };
    let field = std::str::from_utf8(&header[148..156]).unwrap_or("");
    let field = field.trim_matches(|c: char| c == '\0' || c == ' ');
    let Ok(stored) = u32::from_str_radix(field, 8) else {
        return false;
    };
    let sum: u32 = header
        .iter()
        .enumerate()
        .map(|(i, &b)| if (148..156).contains(&i) { 32 } else { b as u32 })
        .sum();
    header[0] != 0 && stored == sum
}

/// One regular file of the capture.
#[derive(Debug)]
pub(crate) struct Entry {
    /// Relative path inside the capture, `/`-separated, no `.` or `..`.
    pub name: String,
    /// Uncompressed size in bytes as declared by the archive (or the file system).
    pub size: u64,
    loc: Loc,
}

/// Where an entry's bytes are.
#[derive(Debug)]
enum Loc {
    /// A file of a directory source (a symlink already resolved inside the root).
    Path(PathBuf),
    /// `size` bytes at `offset` of the archive file, stored uncompressed.
    Stored { offset: u64, crc: Option<u32> },
    /// A raw deflate stream of `compressed` bytes at `offset`.
    Deflated { offset: u64, compressed: u64, crc: u32 },
    /// An entry we cannot read (encrypted, another compression method).
    Unsupported(String),
}

/// The opened capture source: what entries are read from.
pub(crate) enum Source {
    Dir,
    /// A zip or tar file (for tar.gz, the inflated anonymous temporary file).
    File(File),
}

/// Opens `path` and lists its entries, sorted by name.
pub(crate) fn open(path: &Path, limits: &CaptureLimits) -> Result<(Source, Vec<Entry>), CaptureError> {
    let io_err = |source| CaptureError::Io {
        name: path.display().to_string(),
        source,
    };
    let meta = fs::metadata(path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => CaptureError::NotFound {
            path: path.display().to_string(),
        },
        _ => io_err(e),
    })?;
    let mut list = Lister {
        limits,
        entries: Vec::new(),
        names: HashSet::new(),
        seen: 0,
        total: 0,
    };
    let source = if meta.is_dir() {
        list_dir(path, &mut list)?;
        Source::Dir
    } else {
        if meta.len() > limits.max_archive_bytes {
            return Err(CaptureError::ArchiveTooLarge {
                size: meta.len(),
                limit: limits.max_archive_bytes,
            });
        }
        let file = File::open(path).map_err(io_err)?;
        let head = read_prefix(&file, 512).map_err(io_err)?;
        match sniff(&head) {
            ArchiveKind::Zip => list_zip(&file, meta.len(), &mut list)?,
            ArchiveKind::Tar => list_tar(&file, meta.len(), &mut list)?,
            ArchiveKind::TarGz => {
                let (tar, len) = inflate_to_temp(&file, limits.max_total_bytes)?;
                if sniff(&read_prefix(&tar, 512).map_err(io_err)?) != ArchiveKind::Tar {
                    return Err(corrupt("the gzip stream does not hold a tar archive"));
                }
                list_tar(&tar, len, &mut list)?;
                return finish(Source::File(tar), list);
            }
            ArchiveKind::Unknown => {
                return Err(CaptureError::UnknownFormat {
                    path: path.display().to_string(),
                })
            }
        }
        Source::File(file)
    };
    finish(source, list)
}

/// If the file at `path` is a gzip stream (a `.tar.gz` capture), inflates it
/// into a new file `dest` (at most `limits.max_total_bytes`, as
/// [`open`] would) and checks that it holds a tar; returns its length, or
/// None (nothing written) when `path` is not gzip. What the service stores of
/// a `.tar.gz` upload, so that its check and its fit read a plain tar and the
/// stream is inflated once.
pub fn inflate_tar_gz(path: &Path, dest: &Path, limits: &CaptureLimits) -> Result<Option<u64>, CaptureError> {
    let io_err = |name: &Path| {
        let name = name.display().to_string();
        move |source| CaptureError::Io { name, source }
    };
    let meta = fs::metadata(path).map_err(io_err(path))?;
    if meta.is_dir() {
        return Ok(None);
    }
    if meta.len() > limits.max_archive_bytes {
        return Err(CaptureError::ArchiveTooLarge {
            size: meta.len(),
            limit: limits.max_archive_bytes,
        });
    }
    let file = File::open(path).map_err(io_err(path))?;
    if sniff(&read_prefix(&file, 512).map_err(io_err(path))?) != ArchiveKind::TarGz {
        return Ok(None);
    }
    let out = fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create_new(true)
        .open(dest)
        .map_err(io_err(dest))?;
    let inflated = inflate_into(&file, out, &dest.display().to_string(), limits.max_total_bytes).and_then(
        |(tar, len)| {
            if sniff(&read_prefix(&tar, 512).map_err(io_err(dest))?) != ArchiveKind::Tar {
                return Err(corrupt("the gzip stream does not hold a tar archive"));
            }
            Ok(len)
        },
    );
    if inflated.is_err() {
        let _ = fs::remove_file(dest);
    }
    inflated.map(Some)
}

fn finish(source: Source, list: Lister) -> Result<(Source, Vec<Entry>), CaptureError> {
    let mut entries = list.entries;
    entries.sort_by(|a, b| a.name.cmp(&b.name));
    Ok((source, entries))
}

fn corrupt(reason: impl Into<String>) -> CaptureError {
    CaptureError::CorruptArchive {
        reason: reason.into(),
    }
}

/// Collects entries, enforcing names and the count and size limits as it goes.
struct Lister<'l> {
    limits: &'l CaptureLimits,
    entries: Vec<Entry>,
    names: HashSet<String>,
    seen: usize,
    total: u64,
}

impl Lister<'_> {
    /// Counts one archive member of any kind against `max_entries`.
    fn count(&mut self) -> Result<(), CaptureError> {
        self.seen += 1;
        if self.seen > self.limits.max_entries {
            return Err(CaptureError::TooManyEntries {
                limit: self.limits.max_entries,
            });
        }
        Ok(())
    }

    fn add_file(&mut self, raw_name: &str, size: u64, loc: Loc) -> Result<(), CaptureError> {
        let Some(name) = clean_name(raw_name)? else {
            return Err(CaptureError::UnsafePath {
                name: raw_name.to_string(),
            });
        };
        if size > self.limits.max_entry_bytes {
            return Err(CaptureError::EntryTooLarge {
                name,
                size,
                limit: self.limits.max_entry_bytes,
            });
        }
        self.total = self.total.saturating_add(size);
        if self.total > self.limits.max_total_bytes {
            return Err(CaptureError::TotalTooLarge {
                size: self.total,
                limit: self.limits.max_total_bytes,
            });
        }
        if !self.names.insert(name.clone()) {
            return Err(CaptureError::DuplicateEntry { name });
        }
        self.entries.push(Entry { name, size, loc });
        Ok(())
    }
}

/// A safe relative name: `\` is taken as a separator too (Windows zip tools),
/// empty and `.` components are dropped; absolute paths, drive letters, `..`
/// and NUL are refused. `None` for a name that is only the root (`./`).
fn clean_name(raw: &str) -> Result<Option<String>, CaptureError> {
    let unsafe_path = || CaptureError::UnsafePath {
        name: raw.to_string(),
    };
    let s = raw.replace('\\', "/");
    let drive = s.as_bytes().get(1) == Some(&b':') && s.as_bytes()[0].is_ascii_alphabetic();
    if s.starts_with('/') || drive || s.contains('\0') {
        return Err(unsafe_path());
    }
    let mut parts = Vec::new();
    for part in s.split('/').filter(|p| !p.is_empty() && *p != ".") {
        if part == ".." {
            return Err(unsafe_path());
        }
        parts.push(part);
    }
    Ok((!parts.is_empty()).then(|| parts.join("/")))
}

#[cfg(test)]
mod tests {
    use super::read::Inflate;
    use super::*;

    #[test]
    fn clean_name_normalises_and_refuses_escapes() {
        assert_eq!(clean_name("./a//b\\c.png").unwrap().as_deref(), Some("a/b/c.png"));
        assert_eq!(clean_name("./").unwrap(), None);
        for bad in [
            "/etc/passwd",
            "\\x.png",
            "C:\\x.png",
            "c:x",
            "a/../../x",
            "..",
            "a\0b",
        ] {
            assert!(
                matches!(clean_name(bad), Err(CaptureError::UnsafePath { .. })),
                "{bad}"
            );
        }
    }

    #[test]
    fn sniff_recognises_magic_not_names() {
        assert_eq!(sniff(b"PK\x03\x04rest"), ArchiveKind::Zip);
        assert_eq!(sniff(&[0x1f, 0x8b, 8, 0]), ArchiveKind::TarGz);
        assert_eq!(sniff(b""), ArchiveKind::Unknown);
        assert_eq!(sniff(&[0u8; 512]), ArchiveKind::Unknown);
        let mut header = tar::Header::new_old();
        header.set_path("a.png").unwrap();
        header.set_size(0);
        header.set_cksum();
        assert_eq!(sniff(header.as_bytes()), ArchiveKind::Tar);
        let mut broken = *header.as_bytes();
        broken[0] ^= 1;
        assert_eq!(sniff(&broken), ArchiveKind::Unknown);
        let mut gnu = tar::Header::new_gnu();
        gnu.set_path("a.png").unwrap();
        assert_eq!(sniff(gnu.as_bytes()), ArchiveKind::Tar);
    }

    #[test]
    fn inflate_seeks_both_ways() {
        let data: Vec<u8> = (0..100_000u32).map(|i| (i * 7 % 251) as u8).collect();
        let mut enc = flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::fast());
        enc.write_all(&data).unwrap();
        let mut file = tempfile::tempfile().unwrap();
        let packed = enc.finish().unwrap();
        file.write_all(&packed).unwrap();
        let mut s = Inflate::new(Region::new(&file, 0, packed.len() as u64), data.len() as u64);
        let mut buf = [0u8; 10];
        s.seek(SeekFrom::Start(50_000)).unwrap();
        s.read_exact(&mut buf).unwrap();
        assert_eq!(buf, data[50_000..50_010]);
        s.seek(SeekFrom::End(-10)).unwrap();
        s.read_exact(&mut buf).unwrap();
        assert_eq!(buf, data[data.len() - 10..]);
        s.seek(SeekFrom::Start(3)).unwrap();
        s.read_exact(&mut buf).unwrap();
        assert_eq!(buf, data[3..13]);
        s.seek(SeekFrom::Start(200_000)).unwrap();
        assert_eq!(s.read(&mut buf).unwrap(), 0);
    }
}
