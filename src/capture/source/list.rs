//! Listing a source's entries: walking a directory, reading a zip's central
//! directory or a tar's headers, inflating a tar.gz to a temporary file.

use super::*;

/// Walks a directory without following symlinks out of it: a symlink is
/// accepted only if it resolves to a regular file inside the root (links to
/// directories are refused too, which also rules out loops). Hidden entries
/// (`.name`) are skipped, hidden folders not entered.
pub(super) fn list_dir(root: &Path, list: &mut Lister) -> Result<(), CaptureError> {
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

pub(super) fn list_zip(file: &File, file_len: u64, list: &mut Lister) -> Result<(), CaptureError> {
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
pub(super) fn zip_declared_entries(file: &File, file_len: u64) -> io::Result<Option<u64>> {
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
pub(super) fn zip_duplicate_name(file: &File, start: u64, count: u64) -> Option<String> {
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

pub(super) fn list_tar(file: &File, file_len: u64, list: &mut Lister) -> Result<(), CaptureError> {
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

/// Gzip streams inflated by this process ([`inflate_into`]): how a test
/// proves a `.tar.gz` is inflated once per upload, not once per reader.
static INFLATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// How many gzip streams this process has inflated so far.
pub fn inflations() -> u64 {
    INFLATIONS.load(std::sync::atomic::Ordering::Relaxed)
}

/// Inflates a gzip file into an anonymous temporary file, at most `limit` bytes.
pub(super) fn inflate_to_temp(file: &File, limit: u64) -> Result<(File, u64), CaptureError> {
    let temp = tempfile::tempfile().map_err(|source| CaptureError::Io {
        name: "temporary file".into(),
        source,
    })?;
    inflate_into(file, temp, "temporary file", limit)
}

/// Inflates a gzip file into `temp` (empty, opened for reading and
/// writing; `temp_name` names it in errors), at most `limit` bytes; returns
/// it rewound, and its length.
pub(super) fn inflate_into(
    file: &File,
    mut temp: File,
    temp_name: &str,
    limit: u64,
) -> Result<(File, u64), CaptureError> {
    INFLATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let temp_err = |source| CaptureError::Io {
        name: temp_name.into(),
        source,
    };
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
