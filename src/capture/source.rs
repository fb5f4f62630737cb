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

use super::{CaptureError, Limits};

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
pub(crate) fn open(path: &Path, limits: &Limits) -> Result<(Source, Vec<Entry>), CaptureError> {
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
    limits: &'l Limits,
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

/// Walks a directory without following symlinks out of it: a symlink is
/// accepted only if it resolves to a regular file inside the root (links to
/// directories are refused too, which also rules out loops). Hidden entries
/// (`.name`) are skipped, hidden folders not entered.
fn list_dir(root: &Path, list: &mut Lister) -> Result<(), CaptureError> {
    let io_err = |p: &Path| {
        let name = p.display().to_string();
        move |source| CaptureError::Io { name, source }
    };
    let root = fs::canonicalize(root).map_err(io_err(root))?;
    let mut stack = vec![(root.clone(), String::new())];
    while let Some((dir, prefix)) = stack.pop() {
        for item in fs::read_dir(&dir).map_err(io_err(&dir))? {
            let item = item.map_err(io_err(&dir))?;
            list.count()?;
            let path = item.path();
            let name = item
                .file_name()
                .into_string()
                .map_err(|os| CaptureError::NonUtf8Name {
                    name: format!("{prefix}/{}", os.to_string_lossy()),
                })?;
            if name.starts_with('.') {
                continue;
            }
            let rel = if prefix.is_empty() {
                name
            } else {
                format!("{prefix}/{name}")
            };
            let kind = item.file_type().map_err(io_err(&path))?;
            if kind.is_dir() {
                stack.push((path, rel));
            } else if kind.is_file() {
                let size = item.metadata().map_err(io_err(&path))?.len();
                list.add_file(&rel, size, Loc::Path(path))?;
            } else if kind.is_symlink() {
                let target = fs::canonicalize(&path)
                    .ok()
                    .filter(|t| t.starts_with(&root) && t.is_file())
                    .ok_or_else(|| CaptureError::Symlink { name: rel.clone() })?;
                let size = fs::metadata(&target).map_err(io_err(&target))?.len();
                list.add_file(&rel, size, Loc::Path(target))?;
            } else {
                return Err(CaptureError::UnsupportedEntry {
                    name: rel,
                    reason: "not a regular file (device, fifo or socket)".into(),
                });
            }
        }
    }
    Ok(())
}

fn list_zip(file: &File, file_len: u64, list: &mut Lister) -> Result<(), CaptureError> {
    // The zip crate reads the whole central directory: refuse a huge one first.
    let declared = zip_declared_entries(file, file_len).unwrap_or(None);
    if declared.is_some_and(|n| n > list.limits.max_entries as u64) {
        return Err(CaptureError::TooManyEntries {
            limit: list.limits.max_entries,
        });
    }
    let mut zip = zip::ZipArchive::new(file).map_err(|e| corrupt(format!("zip: {e}")))?;
    // The zip crate keeps one entry per exact name: a shortfall means duplicates.
    if let Some(n) = declared.filter(|&n| n > zip.len() as u64) {
        let name = zip_duplicate_name(file, zip.central_directory_start(), n).unwrap_or_default();
        return Err(CaptureError::DuplicateEntry { name });
    }
    for i in 0..zip.len() {
        list.count()?;
        let f = zip
            .by_index_raw(i)
            .map_err(|e| corrupt(format!("zip entry {i}: {e}")))?;
        let name = f.name().to_string();
        // The zip crate reads a name flagged UTF-8 lossily; CP437 (unflagged)
        // never yields U+FFFD, so a U+FFFD over invalid raw bytes is a bad name.
        if name.contains('\u{FFFD}') && std::str::from_utf8(f.name_raw()).is_err() {
            return Err(CaptureError::NonUtf8Name { name });
        }
        if f.is_symlink() {
            return Err(CaptureError::Symlink { name });
        }
        if f.is_dir() {
            clean_name(&name)?;
            continue;
        }
        let (offset, compressed) = (f.data_start(), f.compressed_size());
        if offset.checked_add(compressed).is_none_or(|end| end > file_len) {
            return Err(corrupt(format!(
                "zip entry '{name}' extends past the end of the file"
            )));
        }
        let loc = match f.compression() {
            _ if f.encrypted() => Loc::Unsupported("it is encrypted".into()),
            zip::CompressionMethod::Stored if compressed != f.size() => {
                return Err(corrupt(format!(
                    "stored zip entry '{name}' has two different sizes"
                )))
            }
            zip::CompressionMethod::Stored => Loc::Stored {
                offset,
                crc: Some(f.crc32()),
            },
            zip::CompressionMethod::Deflated => Loc::Deflated {
                offset,
                compressed,
                crc: f.crc32(),
            },
            other => Loc::Unsupported(format!("compression method {other:?} (use stored or deflate)")),
        };
        let size = f.size();
        drop(f);
        list.add_file(&name, size, loc)?;
    }
    Ok(())
}

/// The entry count the zip's end-of-central-directory record declares (zip64
/// aware), or None if the record cannot be found (the zip crate then decides).
fn zip_declared_entries(file: &File, file_len: u64) -> io::Result<Option<u64>> {
    const EOCD: &[u8] = b"PK\x05\x06";
    let tail_len = file_len.min(22 + 65_535);
    if tail_len < 22 {
        // shorter than an end record: no record (a 9-byte "PK\x05\x06…" body
        // used to index past the end here; found by fuzz/capture_archive)
        return Ok(None);
    }
    let mut tail = vec![0; tail_len as usize];
    read_exact_at(file, &mut tail, file_len - tail_len)?;
    let Some(at) = (0..=tail.len().saturating_sub(22))
        .rev()
        .find(|&i| tail[i..].starts_with(EOCD))
    else {
        return Ok(None);
    };
    let count = u16::from_le_bytes([tail[at + 10], tail[at + 11]]);
    if count != 0xFFFF {
        return Ok(Some(count as u64));
    }
    // zip64: the locator (20 bytes, just before the EOCD) gives the zip64 record.
    let Some(loc) = at
        .checked_sub(20)
        .filter(|&l| tail[l..].starts_with(b"PK\x06\x07"))
    else {
        return Ok(None);
    };
    let record_at = u64::from_le_bytes(tail[loc + 8..loc + 16].try_into().unwrap());
    let mut record = [0u8; 40];
    read_exact_at(file, &mut record, record_at)?;
    Ok(record
        .starts_with(b"PK\x06\x06")
        .then(|| u64::from_le_bytes(record[32..40].try_into().unwrap())))
}

/// Walks `count` central-directory headers from `start` for the first name seen twice.
fn zip_duplicate_name(file: &File, start: u64, count: u64) -> Option<String> {
    let mut seen = HashSet::new();
    let mut pos = start;
    for _ in 0..count {
        let mut h = [0u8; 46];
        read_exact_at(file, &mut h, pos).ok()?;
        if !h.starts_with(b"PK\x01\x02") {
            return None;
        }
        let field = |at: usize| u16::from_le_bytes([h[at], h[at + 1]]) as u64;
        let mut name = vec![0; field(28) as usize];
        read_exact_at(file, &mut name, pos + 46).ok()?;
        if !seen.insert(name.clone()) {
            return Some(String::from_utf8_lossy(&name).into_owned());
        }
        pos += 46 + field(28) + field(30) + field(32);
    }
    None
}

fn list_tar(file: &File, file_len: u64, list: &mut Lister) -> Result<(), CaptureError> {
    use tar::EntryType as T;
    let mut archive = tar::Archive::new(file);
    let entries = archive
        .entries_with_seek()
        .map_err(|e| corrupt(format!("tar: {e}")))?;
    for entry in entries {
        let entry = entry.map_err(|e| corrupt(format!("tar: {e}")))?;
        list.count()?;
        let raw = entry.path_bytes();
        let name = std::str::from_utf8(&raw)
            .map_err(|_| CaptureError::NonUtf8Name {
                name: String::from_utf8_lossy(&raw).into_owned(),
            })?
            .to_string();
        match entry.header().entry_type() {
            T::Regular | T::Continuous => {
                let (offset, size) = (entry.raw_file_position(), entry.size());
                if offset.checked_add(size).is_none_or(|end| end > file_len) {
                    return Err(corrupt(format!("tar entry '{name}' is truncated")));
                }
                list.add_file(&name, size, Loc::Stored { offset, crc: None })?;
            }
            T::Directory => {
                clean_name(&name)?;
            }
            T::Symlink | T::Link => return Err(CaptureError::Symlink { name }),
            T::XGlobalHeader | T::XHeader | T::GNULongName | T::GNULongLink => {}
            T::GNUSparse => {
                return Err(CaptureError::UnsupportedEntry {
                    name,
                    reason: "a sparse file".into(),
                })
            }
            _ => {
                return Err(CaptureError::UnsupportedEntry {
                    name,
                    reason: "not a regular file (device or fifo)".into(),
                })
            }
        }
    }
    Ok(())
}

/// Inflates a gzip file into an anonymous temporary file, at most `limit` bytes.
fn inflate_to_temp(file: &File, limit: u64) -> Result<(File, u64), CaptureError> {
    let temp_err = |source| CaptureError::Io {
        name: "temporary file".into(),
        source,
    };
    let mut temp = tempfile::tempfile().map_err(temp_err)?;
    let mut gz = MultiGzDecoder::new(BufReader::new(Region::whole(file))).take(limit.saturating_add(1));
    let mut out = io::BufWriter::new(&mut temp);
    let len = io::copy(&mut gz, &mut out).map_err(|e| match e.kind() {
        io::ErrorKind::InvalidInput | io::ErrorKind::InvalidData | io::ErrorKind::UnexpectedEof => {
            corrupt(format!("gzip: {e}"))
        }
        _ => temp_err(e),
    })?;
    out.flush().map_err(temp_err)?;
    drop(out);
    // The tar reader lists from the cursor (positional reads ignore it).
    temp.seek(SeekFrom::Start(0)).map_err(temp_err)?;
    if len > limit {
        return Err(CaptureError::TotalTooLarge { size: len, limit });
    }
    Ok((temp, len))
}

impl Source {
    /// All of an entry's bytes, refusing more than `max` (checked against the
    /// declared size first, then enforced while reading) and verifying zip CRCs.
    pub(crate) fn read_all(&self, e: &Entry, max: u64) -> Result<Vec<u8>, CaptureError> {
        let too_large = |size| CaptureError::EntryTooLarge {
            name: e.name.clone(),
            size,
            limit: max,
        };
        if e.size > max {
            return Err(too_large(e.size));
        }
        let io_err = |source| CaptureError::Io {
            name: e.name.clone(),
            source,
        };
        // Reads at most `limit + 1` bytes: one more than allowed shows the excess.
        let read = |r: &mut dyn Read, limit: u64, cap: u64| -> Result<Vec<u8>, CaptureError> {
            let mut buf = Vec::with_capacity(cap as usize);
            r.take(limit + 1)
                .read_to_end(&mut buf)
                .map_err(|err| match err.kind() {
                    io::ErrorKind::InvalidInput | io::ErrorKind::InvalidData => {
                        corrupt(format!("entry '{}': {err}", e.name))
                    }
                    _ => io_err(err),
                })?;
            Ok(buf)
        };
        let (buf, crc) = match (&e.loc, self) {
            (Loc::Path(p), _) => {
                let buf = read(&mut File::open(p).map_err(io_err)?, max, e.size)?;
                if buf.len() as u64 > max {
                    return Err(too_large(buf.len() as u64));
                }
                return Ok(buf);
            }
            (Loc::Unsupported(why), _) => {
                return Err(CaptureError::UnsupportedEntry {
                    name: e.name.clone(),
                    reason: why.clone(),
                })
            }
            (Loc::Stored { offset, crc }, Source::File(f)) => {
                (read(&mut Region::new(f, *offset, e.size), e.size, e.size)?, *crc)
            }
            (
                &Loc::Deflated {
                    offset,
                    compressed,
                    crc,
                },
                Source::File(f),
            ) => {
                // Deflate expands at most ~1032:1: don't reserve what the data can't fill.
                let cap = e.size.min(compressed.saturating_mul(1032));
                let mut inflate = DeflateDecoder::new(BufReader::new(Region::new(f, offset, compressed)));
                (read(&mut inflate, e.size, cap)?, Some(crc))
            }
            (_, Source::Dir) => unreachable!("archive entries only come from archive sources"),
        };
        let len = buf.len() as u64;
        if len != e.size {
            let how = if len > e.size { "more" } else { "fewer" };
            return Err(corrupt(format!(
                "entry '{}' holds {how} bytes than the {} it declares",
                e.name, e.size
            )));
        }
        if let Some(expected) = crc {
            let mut sum = flate2::Crc::new();
            sum.update(&buf);
            if sum.sum() != expected {
                return Err(corrupt(format!("entry '{}' fails its CRC check", e.name)));
            }
        }
        Ok(buf)
    }

    /// A seekable stream over an entry's uncompressed bytes, for reading image
    /// headers without reading (or inflating) whole files.
    pub(crate) fn stream<'a>(&'a self, e: &Entry) -> Result<EntryStream<'a>, CaptureError> {
        let io_err = |source| CaptureError::Io {
            name: e.name.clone(),
            source,
        };
        Ok(match (&e.loc, self) {
            (Loc::Path(p), _) => EntryStream::File(File::open(p).map_err(io_err)?),
            (Loc::Unsupported(why), _) => {
                return Err(CaptureError::UnsupportedEntry {
                    name: e.name.clone(),
                    reason: why.clone(),
                })
            }
            (Loc::Stored { offset, .. }, Source::File(f)) => {
                EntryStream::Stored(Region::new(f, *offset, e.size))
            }
            (
                &Loc::Deflated {
                    offset, compressed, ..
                },
                Source::File(f),
            ) => EntryStream::Deflated(Inflate::new(Region::new(f, offset, compressed), e.size)),
            (_, Source::Dir) => unreachable!("archive entries only come from archive sources"),
        })
    }
}

/// Read + Seek over one entry's uncompressed bytes.
pub(crate) enum EntryStream<'a> {
    File(File),
    Stored(Region<'a>),
    Deflated(Inflate<'a>),
}

impl Read for EntryStream<'_> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            EntryStream::File(f) => f.read(buf),
            EntryStream::Stored(r) => r.read(buf),
            EntryStream::Deflated(r) => r.read(buf),
        }
    }
}

impl Seek for EntryStream<'_> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        match self {
            EntryStream::File(f) => f.seek(to),
            EntryStream::Stored(r) => r.seek(to),
            EntryStream::Deflated(r) => r.seek(to),
        }
    }
}

/// Resolves a seek against the current position and a length.
fn seek_target(to: SeekFrom, pos: u64, len: u64) -> io::Result<u64> {
    let target = match to {
        SeekFrom::Start(p) => Some(p),
        SeekFrom::Current(d) => pos.checked_add_signed(d),
        SeekFrom::End(d) => len.checked_add_signed(d),
    };
    target.ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "seek before the start"))
}

/// `len` bytes of a file from `start`, read with positional reads: no shared
/// cursor, so any number of regions of one `File` can be read at once.
#[derive(Clone, Copy)]
pub(crate) struct Region<'a> {
    file: &'a File,
    start: u64,
    len: u64,
    pos: u64,
}

impl<'a> Region<'a> {
    fn new(file: &'a File, start: u64, len: u64) -> Self {
        Region {
            file,
            start,
            len,
            pos: 0,
        }
    }

    fn whole(file: &'a File) -> Self {
        Region::new(file, 0, u64::MAX)
    }
}

impl Read for Region<'_> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let want = (self.len.saturating_sub(self.pos)).min(buf.len() as u64) as usize;
        if want == 0 {
            return Ok(0);
        }
        let n = read_at(self.file, &mut buf[..want], self.start + self.pos)?;
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for Region<'_> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        self.pos = seek_target(to, self.pos, self.len)?;
        Ok(self.pos)
    }
}

/// A deflate stream seen as its `size` uncompressed bytes: forward seeks
/// inflate and discard, backward seeks start over. Never yields more than `size`.
pub(crate) struct Inflate<'a> {
    raw: Region<'a>,
    decoder: DeflateDecoder<BufReader<Region<'a>>>,
    size: u64,
    pos: u64,
}

impl<'a> Inflate<'a> {
    fn new(raw: Region<'a>, size: u64) -> Self {
        Inflate {
            raw,
            decoder: DeflateDecoder::new(BufReader::new(raw)),
            size,
            pos: 0,
        }
    }
}

impl Read for Inflate<'_> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let want = (self.size.saturating_sub(self.pos)).min(buf.len() as u64) as usize;
        if want == 0 {
            return Ok(0);
        }
        let n = self.decoder.read(&mut buf[..want])?;
        self.pos += n as u64;
        Ok(n)
    }
}

impl Seek for Inflate<'_> {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let target = seek_target(to, self.pos, self.size)?;
        if target < self.pos {
            *self = Inflate::new(self.raw, self.size);
        }
        if target >= self.size {
            // Reads there yield nothing; a later backward seek starts over.
            self.pos = target;
        } else {
            let skip = target - self.pos;
            io::copy(&mut self.by_ref().take(skip), &mut io::sink())?;
        }
        Ok(self.pos)
    }
}

#[cfg(unix)]
fn read_at(file: &File, buf: &mut [u8], offset: u64) -> io::Result<usize> {
    std::os::unix::fs::FileExt::read_at(file, buf, offset)
}

#[cfg(windows)]
fn read_at(file: &File, buf: &mut [u8], offset: u64) -> io::Result<usize> {
    std::os::windows::fs::FileExt::seek_read(file, buf, offset)
}

fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> io::Result<()> {
    Region::new(file, offset, buf.len() as u64).read_exact(buf)
}

/// Up to `n` bytes from the start of a file (fewer if it is shorter).
fn read_prefix(file: &File, n: usize) -> io::Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(n);
    Region::new(file, 0, n as u64).read_to_end(&mut buf)?;
    Ok(buf)
}

#[cfg(test)]
mod tests {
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
