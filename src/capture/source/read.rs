//! Reading an entry's bytes back: whole (size-bounded, CRC-checked) or as a
//! seekable stream over the stored or deflated bytes, by offset.

use super::*;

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
pub(super) fn seek_target(to: SeekFrom, pos: u64, len: u64) -> io::Result<u64> {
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
    pub(super) fn new(file: &'a File, start: u64, len: u64) -> Self {
        Region {
            file,
            start,
            len,
            pos: 0,
        }
    }

    pub(super) fn whole(file: &'a File) -> Self {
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
    pub(super) fn new(raw: Region<'a>, size: u64) -> Self {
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
pub(super) fn read_at(file: &File, buf: &mut [u8], offset: u64) -> io::Result<usize> {
    std::os::unix::fs::FileExt::read_at(file, buf, offset)
}

#[cfg(windows)]
pub(super) fn read_at(file: &File, buf: &mut [u8], offset: u64) -> io::Result<usize> {
    std::os::windows::fs::FileExt::seek_read(file, buf, offset)
}

pub(super) fn read_exact_at(file: &File, buf: &mut [u8], offset: u64) -> io::Result<()> {
    Region::new(file, offset, buf.len() as u64).read_exact(buf)
}

/// Up to `n` bytes from the start of a file (fewer if it is shorter).
pub(super) fn read_prefix(file: &File, n: usize) -> io::Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(n);
    Region::new(file, 0, n as u64).read_to_end(&mut buf)?;
    Ok(buf)
}
