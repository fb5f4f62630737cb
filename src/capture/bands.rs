//! A capture's photos read a band of rows at a time, top to bottom, for the
//! band-streamed fit (docs/ARCHITECTURE.md, "Fit"): a JPEG through libjpeg's
//! scanline reader, a PNG through the `png` crate's row reader (the version
//! `image` decodes with, so the pixels are those of [`Capture::decode`]).
//! Each reader holds its decoder's state and the entry's stream, never the
//! whole photo.
//!
//! What cannot stream falls back to decoding the photo whole and handing its
//! rows out: TIFF and OpenEXR, PNG that is interlaced or of fewer than 8 bits,
//! CMYK JPEG, photos with an EXIF orientation other than "as stored", and the
//! photos of a capture whose spheres are masked (the mask is drawn on the
//! whole upright image).
//!
//! A libjpeg reader is not `Send` (the C decoder holds raw pointers): a reader
//! stays on the thread that opened it.

use std::io::BufReader;
use std::panic::{catch_unwind, AssertUnwindSafe};

use image::metadata::Orientation;

use super::images::{self, Format};
use super::source::EntryStream;
use super::{Capture, CaptureError, ImageRef, LightOrigin};
use crate::codec::libjpeg::panic_message;
use crate::model::image::{Image, PixelData, SampleKind};

/// Reads one photo's rows in order.
pub struct PhotoRows<'c> {
    name: String,
    width: u32,
    height: u32,
    channels: u8,
    kind: SampleKind,
    /// The next row [`PhotoRows::read_band`] hands out.
    next: u32,
    reader: Reader<'c>,
}

enum Reader<'c> {
    Jpeg(Box<mozjpeg::decompress::DecompressStarted<BufReader<EntryStream<'c>>>>),
    Png {
        reader: Box<png::Reader<BufReader<EntryStream<'c>>>>,
        /// Samples per pixel as decoded (alpha included).
        stride: usize,
        sixteen: bool,
    },
    /// Decoded whole (module docs): the rows are copied out of it.
    Whole(Image),
}

fn corrupt(name: &str, reason: impl std::fmt::Display) -> CaptureError {
    CaptureError::CorruptImage {
        name: name.to_string(),
        reason: reason.to_string(),
    }
}

impl Capture {
    /// A band reader of light image `i` (in `.lp` order); `i` equal to the
    /// number of lights is the ambient photo.
    pub fn photo_rows(&self, i: usize) -> Result<PhotoRows<'_>, CaptureError> {
        let image = match i.cmp(&self.images.len()) {
            std::cmp::Ordering::Less => &self.images[i],
            std::cmp::Ordering::Equal if self.ambient.is_some() => self.ambient.as_ref().expect("checked"),
            _ => {
                return Err(CaptureError::NoSuchImage {
                    index: i,
                    count: self.images.len(),
                })
            }
        };
        self.rows_of(image)
    }

    fn rows_of(&self, image: &ImageRef) -> Result<PhotoRows<'_>, CaptureError> {
        let entry = &self.entries[image.entry];
        let name = entry.name.clone();
        let header = image.header;
        let masked = matches!(
            self.origin,
            LightOrigin::Spheres {
                keep_pixels: false,
                located: true,
                ..
            }
        );
        let streams = !masked && header.orientation == Orientation::NoTransforms;
        let reader = match header.format {
            Format::Jpeg if streams => self.jpeg_rows(image)?,
            Format::Png if streams => self.png_rows(image)?,
            _ => None,
        };
        let reader = match reader {
            Some(r) => r,
            None => Reader::Whole(self.decode_ref(image, None, true)?),
        };
        let (width, height) = header.displayed_size();
        Ok(PhotoRows {
            name,
            width,
            height,
            channels: header.channels,
            kind: header.kind,
            next: 0,
            reader,
        })
    }

    /// A libjpeg scanline reader, or None for what it does not stream (CMYK).
    /// The entry is first read through once to check that it is complete (the
    /// decoder would fill a truncated scan with grey), as `decode` does.
    fn jpeg_rows(&self, image: &ImageRef) -> Result<Option<Reader<'_>>, CaptureError> {
        let entry = &self.entries[image.entry];
        let name = &entry.name;
        {
            let bytes = self.source.read_all(entry, self.limits.max_entry_bytes)?;
            let header = images::read_header(name, std::io::Cursor::new(&bytes), &self.limits)?;
            if header != image.header {
                return Err(corrupt(name, "the file changed after the capture was opened"));
            }
            images::check_jpeg_complete(name, &bytes)?;
        }
        let stream = BufReader::with_capacity(16 << 10, self.source.stream(entry)?);
        let started = catch_unwind(AssertUnwindSafe(|| {
            let d = mozjpeg::Decompress::builder().from_reader(stream)?;
            if (d.width(), d.height()) != (image.header.width as usize, image.header.height as usize) {
                return Ok(None);
            }
            let started = match (image.header.channels, d.color_space()) {
                (1, _) => d.grayscale()?,
                (3, mozjpeg::ColorSpace::JCS_YCbCr | mozjpeg::ColorSpace::JCS_RGB) => d.rgb()?,
                _ => return Ok(None),
            };
            Ok::<_, std::io::Error>(Some(started))
        }));
        match started {
            Ok(Ok(Some(s))) => Ok(Some(Reader::Jpeg(Box::new(s)))),
            Ok(Ok(None)) => Ok(None),
            Ok(Err(e)) => Err(corrupt(name, format!("JPEG: {e}"))),
            Err(panic) => Err(corrupt(name, format!("JPEG: {}", panic_message(panic)))),
        }
    }

    /// A PNG row reader, or None for what it does not stream (interlaced,
    /// below 8 bits, palette).
    fn png_rows(&self, image: &ImageRef) -> Result<Option<Reader<'_>>, CaptureError> {
        let entry = &self.entries[image.entry];
        let name = &entry.name;
        let stream = BufReader::with_capacity(16 << 10, self.source.stream(entry)?);
        let mut decoder = png::Decoder::new(stream);
        decoder.set_transformations(png::Transformations::EXPAND);
        let png_error = |e: png::DecodingError| corrupt(name, format!("PNG: {e}"));
        let reader = decoder.read_info().map_err(png_error)?;
        let info = reader.info();
        if (info.width, info.height) != (image.header.width, image.header.height) {
            return Err(corrupt(name, "the file changed after the capture was opened"));
        }
        if info.interlaced || info.palette.is_some() || info.trns.is_some() {
            return Ok(None);
        }
        let (color, depth) = reader.output_color_type();
        let stride = match color {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => return Ok(None),
        };
        let sixteen = match depth {
            png::BitDepth::Eight => false,
            png::BitDepth::Sixteen => true,
            _ => return Ok(None),
        };
        let kind = if sixteen { SampleKind::U16 } else { SampleKind::U8 };
        let channels = if stride >= 3 { 3 } else { 1 };
        if kind != image.header.kind || channels != image.header.channels as usize {
            return Err(corrupt(name, "the file changed after the capture was opened"));
        }
        Ok(Some(Reader::Png {
            reader: Box::new(reader),
            stride,
            sixteen,
        }))
    }
}

impl PhotoRows<'_> {
    /// The photo's name inside the capture.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether the photo streams (false: it was decoded whole).
    pub fn streams(&self) -> bool {
        !matches!(self.reader, Reader::Whole(_))
    }

    /// Reads the next `rows` rows (fewer at the bottom) into `band`, reusing
    /// its storage: `band` becomes a `width × rows` image of the photo's
    /// channels and sample type.
    pub fn read_band(&mut self, rows: u32, band: &mut Image) -> Result<(), CaptureError> {
        let rows = rows.min(self.height - self.next);
        let (w, ch) = (self.width as usize, self.channels as usize);
        let samples = w * rows as usize * ch;
        let mut data = std::mem::replace(&mut band.data, PixelData::U8(Vec::new()));
        match (self.kind, &mut data) {
            (SampleKind::U8, PixelData::U8(_))
            | (SampleKind::U16, PixelData::U16(_))
            | (SampleKind::F32, PixelData::F32(_)) => {}
            (SampleKind::U8, d) => *d = PixelData::U8(Vec::new()),
            (SampleKind::U16, d) => *d = PixelData::U16(Vec::new()),
            (SampleKind::F32, d) => *d = PixelData::F32(Vec::new()),
        }
        match &mut data {
            PixelData::U8(v) => v.resize(samples, 0),
            PixelData::U16(v) => v.resize(samples, 0),
            PixelData::F32(v) => v.resize(samples, 0.0),
        }
        let y0 = self.next as usize;
        let name = &self.name;
        match (&mut self.reader, &mut data) {
            (Reader::Whole(img), out) => {
                let range = y0 * w * ch..(y0 + rows as usize) * w * ch;
                match (&img.data, out) {
                    (PixelData::U8(s), PixelData::U8(d)) => d.copy_from_slice(&s[range]),
                    (PixelData::U16(s), PixelData::U16(d)) => d.copy_from_slice(&s[range]),
                    (PixelData::F32(s), PixelData::F32(d)) => d.copy_from_slice(&s[range]),
                    _ => return Err(corrupt(name, "decoded to another sample type than its header's")),
                }
            }
            (Reader::Jpeg(d), PixelData::U8(out)) => {
                let read = catch_unwind(AssertUnwindSafe(|| d.read_scanlines_into::<u8>(out).map(|_| ())));
                match read {
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => return Err(corrupt(name, format!("JPEG: {e}"))),
                    Err(panic) => return Err(corrupt(name, format!("JPEG: {}", panic_message(panic)))),
                }
            }
            (
                Reader::Png {
                    reader,
                    stride,
                    sixteen,
                },
                out,
            ) => {
                for r in 0..rows as usize {
                    let row = reader
                        .next_row()
                        .map_err(|e| corrupt(name, format!("PNG: {e}")))?
                        .ok_or_else(|| corrupt(name, "PNG: fewer rows than its header says"))?;
                    let row = row.data();
                    let keep = ch;
                    match (&mut *out, *sixteen) {
                        (PixelData::U8(d), false) => {
                            let d = &mut d[r * w * ch..(r + 1) * w * ch];
                            if *stride == keep {
                                d.copy_from_slice(&row[..w * ch]);
                            } else {
                                for (px, src) in d.chunks_exact_mut(keep).zip(row.chunks_exact(*stride)) {
                                    px.copy_from_slice(&src[..keep]);
                                }
                            }
                        }
                        (PixelData::U16(d), true) => {
                            let d = &mut d[r * w * ch..(r + 1) * w * ch];
                            for (px, src) in d.chunks_exact_mut(keep).zip(row.chunks_exact(2 * *stride)) {
                                for (c, v) in px.iter_mut().enumerate() {
                                    *v = u16::from_be_bytes([src[2 * c], src[2 * c + 1]]);
                                }
                            }
                        }
                        _ => {
                            return Err(corrupt(
                                name,
                                "PNG: decoded to another sample type than its header's",
                            ))
                        }
                    }
                }
            }
            _ => return Err(corrupt(name, "decoded to another sample type than its header's")),
        }
        self.next += rows;
        *band = Image {
            width: self.width,
            height: rows,
            channels: self.channels,
            data,
        };
        Ok(())
    }
}

impl PhotoRows<'_> {
    /// Ends a reader whose rows were all read, so the decoder checks what
    /// follows the pixels (libjpeg's end of image, PNG's trailing chunks).
    pub fn finish(self) -> Result<(), CaptureError> {
        let name = self.name;
        match self.reader {
            Reader::Whole(_) => Ok(()),
            Reader::Jpeg(d) => match catch_unwind(AssertUnwindSafe(move || d.finish())) {
                Ok(Ok(())) => Ok(()),
                Ok(Err(e)) => Err(corrupt(&name, format!("JPEG: {e}"))),
                Err(panic) => Err(corrupt(&name, format!("JPEG: {}", panic_message(panic)))),
            },
            Reader::Png { mut reader, .. } => {
                reader.finish().map_err(|e| corrupt(&name, format!("PNG: {e}")))
            }
        }
    }
}
