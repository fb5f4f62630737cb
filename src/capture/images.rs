//! Capture images: format by content, headers read without pixels (so `open`
//! can check sizes and limits cheaply), and decoding to the model's `Image` in
//! the native sample type (u8, u16, or f32 for OpenEXR), alpha dropped, grey
//! kept as one channel. The header also carries the EXIF orientation, which
//! the capture applies after decoding (`orientation`).

use std::io::{BufRead, Cursor, Read, Seek, SeekFrom};

use image::metadata::Orientation;
use image::{ColorType, ImageDecoder, ImageFormat, ImageReader};

use super::{CaptureError, CaptureLimits};
use crate::model::image::{Image, PixelData, SampleKind};

/// The image formats a capture may hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Format {
    Png,
    Jpeg,
    Tiff,
    Exr,
}

/// What an image header says, before any pixel is decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Header {
    pub format: Format,
    pub width: u32,
    pub height: u32,
    pub kind: SampleKind,
    /// Channels after dropping alpha: 1 (grey) or 3 (RGB).
    pub channels: u8,
    /// How the stored pixels are to be shown (EXIF; as stored when absent).
    pub orientation: Orientation,
}

impl Header {
    pub fn pixels(&self) -> u64 {
        self.width as u64 * self.height as u64
    }

    /// Width and height once turned upright.
    pub fn displayed_size(&self) -> (u32, u32) {
        super::orientation::displayed_size(self.orientation, self.width, self.height)
    }
}

/// File extensions that mark a file as a photo for pairing (an unlisted photo
/// is an error, other files are ignored). The format itself is read from content.
pub(crate) fn has_image_extension(name: &str) -> bool {
    let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase());
    matches!(
        ext.as_deref(),
        Some("png" | "jpg" | "jpeg" | "jpe" | "jfif" | "tif" | "tiff" | "exr")
    )
}

fn unsupported(name: &str, reason: impl Into<String>) -> CaptureError {
    CaptureError::UnsupportedImage {
        name: name.to_string(),
        reason: reason.into(),
    }
}

fn corrupt(name: &str, reason: impl std::fmt::Display) -> CaptureError {
    CaptureError::CorruptImage {
        name: name.to_string(),
        reason: reason.to_string(),
    }
}

/// The format from the first bytes of a file.
fn detect(name: &str, head: &[u8]) -> Result<Format, CaptureError> {
    let other = |what: &str| unsupported(name, format!("{what} (supported: PNG, JPEG, TIFF, OpenEXR)"));
    match head {
        [] => Err(corrupt(name, "the file is empty")),
        [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A, ..] => Ok(Format::Png),
        [0xFF, 0xD8, 0xFF, ..] => Ok(Format::Jpeg),
        [b'I', b'I', 42 | 43, 0, ..] | [b'M', b'M', 0, 42 | 43, ..] => Ok(Format::Tiff),
        [0x76, 0x2F, 0x31, 0x01, ..] => Ok(Format::Exr),
        [b'R', b'I', b'F', b'F', _, _, _, _, b'W', b'E', b'B', b'P', ..] => Err(other("a WebP image")),
        [b'G', b'I', b'F', b'8', ..] => Err(other("a GIF image")),
        [b'B', b'M', ..] => Err(other("a BMP image")),
        [b'P', b'K', 3, 4, ..] | [0x1f, 0x8b, ..] => Err(other("an archive, not an image")),
        _ => Err(other("not a recognised image file")),
    }
}

fn check_pixels(name: &str, width: u64, height: u64, limits: &CaptureLimits) -> Result<(), CaptureError> {
    if width == 0 || height == 0 {
        return Err(unsupported(name, format!("it is {width}×{height}: no pixels")));
    }
    if width * height > limits.max_pixels_per_image || width > u32::MAX as u64 || height > u32::MAX as u64 {
        return Err(CaptureError::TooManyPixels {
            name: name.to_string(),
            width,
            height,
            limit: limits.max_pixels_per_image,
        });
    }
    Ok(())
}

/// Reads the header of the image in `r` (positioned at its start): format,
/// size, sample kind and channels. Reads as little as the format allows and
/// checks the per-image pixel limit before any decoder allocates.
pub(crate) fn read_header(
    name: &str,
    mut r: impl BufRead + Seek,
    limits: &CaptureLimits,
) -> Result<Header, CaptureError> {
    let io = |e| corrupt(name, format!("cannot read: {e}"));
    let mut head = Vec::with_capacity(32);
    r.by_ref().take(32).read_to_end(&mut head).map_err(io)?;
    r.seek(SeekFrom::Start(0)).map_err(io)?;
    match detect(name, &head)? {
        Format::Png => {
            // IHDR is the first chunk; its size is checked before the decoder runs.
            if head.len() < 24 || &head[12..16] != b"IHDR" {
                return Err(corrupt(name, "PNG without an IHDR header"));
            }
            let be = |at: usize| u32::from_be_bytes(head[at..at + 4].try_into().unwrap()) as u64;
            check_pixels(name, be(16), be(20), limits)?;
            codec_header(name, r, ImageFormat::Png, Format::Png, limits)
        }
        Format::Jpeg => jpeg_header(name, r, limits),
        Format::Tiff => codec_header(name, r, ImageFormat::Tiff, Format::Tiff, limits),
        Format::Exr => {
            let meta = exr::meta::MetaData::read_from_buffered(r, false).map_err(|e| exr_error(name, e))?;
            let layout = exr_layout(name, &meta)?;
            check_pixels(name, layout.width as u64, layout.height as u64, limits)?;
            Ok(Header {
                format: Format::Exr,
                width: layout.width as u32,
                height: layout.height as u32,
                kind: SampleKind::F32,
                channels: layout.channels.len() as u8,
                orientation: Orientation::NoTransforms,
            })
        }
    }
}

/// Header of a PNG or TIFF through the `image` decoder (which reads only the
/// chunks before the pixel data, or the first TIFF directory).
fn codec_header(
    name: &str,
    r: impl BufRead + Seek,
    image_format: ImageFormat,
    format: Format,
    limits: &CaptureLimits,
) -> Result<Header, CaptureError> {
    let mut reader = ImageReader::with_format(r, image_format);
    reader.limits(codec_limits(64 << 20));
    let mut decoder = reader.into_decoder().map_err(|e| image_error(name, e))?;
    let (width, height) = decoder.dimensions();
    check_pixels(name, width as u64, height as u64, limits)?;
    let (kind, channels, _) = sample_layout(name, decoder.color_type())?;
    // PNG eXIf precedes the pixel data, the TIFF tag is in the first directory:
    // both are read here. Unreadable metadata means "as stored", as in viewers.
    let orientation = decoder.orientation().unwrap_or(Orientation::NoTransforms);
    Ok(Header {
        format,
        width,
        height,
        kind,
        channels,
        orientation,
    })
}

/// `image` decoder limits: no width/height cap (ours are checked separately),
/// `max_alloc` bytes of allocation.
fn codec_limits(max_alloc: u64) -> image::Limits {
    let mut l = image::Limits::no_limits();
    l.max_alloc = Some(max_alloc);
    l
}

/// (sample kind, channels kept, alpha present) of an `image` colour type.
fn sample_layout(name: &str, color: ColorType) -> Result<(SampleKind, u8, bool), CaptureError> {
    Ok(match color {
        ColorType::L8 => (SampleKind::U8, 1, false),
        ColorType::La8 => (SampleKind::U8, 1, true),
        ColorType::Rgb8 => (SampleKind::U8, 3, false),
        ColorType::Rgba8 => (SampleKind::U8, 3, true),
        ColorType::L16 => (SampleKind::U16, 1, false),
        ColorType::La16 => (SampleKind::U16, 1, true),
        ColorType::Rgb16 => (SampleKind::U16, 3, false),
        ColorType::Rgba16 => (SampleKind::U16, 3, true),
        other => {
            return Err(unsupported(
                name,
                format!("colour type {other:?} (supported: 8 or 16-bit grey or RGB, alpha ignored; float images as OpenEXR)"),
            ))
        }
    })
}

/// JPEG size from the frame header (SOFn), skipping the segments before it,
/// so the (often large) entropy-coded data is never read at open; the EXIF
/// orientation from the first `Exif` APP1 segment before it.
fn jpeg_header(name: &str, mut r: impl BufRead, limits: &CaptureLimits) -> Result<Header, CaptureError> {
    let bad = |why: &str| corrupt(name, format!("JPEG header: {why}"));
    let mut byte = || -> Result<u8, CaptureError> {
        let mut b = [0u8; 1];
        r.read_exact(&mut b)
            .map_err(|_| bad("ends before the frame header"))?;
        Ok(b[0])
    };
    let (b0, b1) = (byte()?, byte()?);
    if (b0, b1) != (0xFF, 0xD8) {
        return Err(bad("no start-of-image marker"));
    }
    let mut orientation = None;
    loop {
        if byte()? != 0xFF {
            return Err(bad("expected a marker"));
        }
        let mut marker = byte()?;
        while marker == 0xFF {
            marker = byte()?; // fill bytes
        }
        match marker {
            0x01 | 0xD0..=0xD7 => continue, // markers without a length
            0xD9 | 0xDA => return Err(bad("no frame header before the image data")),
            _ => {}
        }
        let len = u16::from_be_bytes([byte()?, byte()?]);
        if len < 2 {
            return Err(bad("segment length below 2"));
        }
        let is_frame = matches!(marker, 0xC0..=0xCF) && !matches!(marker, 0xC4 | 0xC8 | 0xCC);
        if marker == 0xE1 && orientation.is_none() {
            // at most 65533 bytes: the length field bounds the allocation
            let mut segment = Vec::with_capacity(len as usize - 2);
            for _ in 2..len {
                segment.push(byte()?);
            }
            if let Some(tiff) = segment.strip_prefix(b"Exif\0\0") {
                orientation = Some(super::orientation::from_exif(tiff));
            }
            continue;
        }
        if !is_frame {
            for _ in 2..len {
                byte()?;
            }
            continue;
        }
        let mut sof = [0u8; 6];
        for b in sof.iter_mut() {
            *b = byte()?;
        }
        let (precision, components) = (sof[0], sof[5]);
        let height = u16::from_be_bytes([sof[1], sof[2]]) as u64;
        let width = u16::from_be_bytes([sof[3], sof[4]]) as u64;
        if marker == 0xC3 || marker == 0xC7 || marker == 0xCB || marker == 0xCF {
            return Err(unsupported(name, "lossless JPEG"));
        }
        if precision != 8 {
            return Err(unsupported(
                name,
                format!("{precision}-bit JPEG (supported: 8-bit)"),
            ));
        }
        if height == 0 {
            return Err(unsupported(name, "JPEG with the height defined later (DNL)"));
        }
        check_pixels(name, width, height, limits)?;
        let channels = match components {
            1 => 1,
            3 | 4 => 3, // YCbCr/RGB; CMYK is converted to RGB by the decoder
            n => return Err(unsupported(name, format!("JPEG with {n} components"))),
        };
        return Ok(Header {
            format: Format::Jpeg,
            width: width as u32,
            height: height as u32,
            kind: SampleKind::U8,
            channels,
            orientation: orientation.unwrap_or(Orientation::NoTransforms),
        });
    }
}

/// Which EXR channels are read and the layer size.
struct ExrLayout {
    width: usize,
    height: usize,
    channels: Vec<&'static str>,
}

/// The first layer's size and colour channels: R, G, B if present, else Y
/// (luminance-only). Alpha and other channels are ignored.
fn exr_layout(name: &str, meta: &exr::meta::MetaData) -> Result<ExrLayout, CaptureError> {
    let header = meta
        .headers
        .first()
        .ok_or_else(|| corrupt(name, "OpenEXR without a layer"))?;
    if header.deep {
        return Err(unsupported(name, "deep OpenEXR data"));
    }
    let list = &header.channels.list;
    let find = |c: &str| list.iter().find(|d| d.name.eq(c));
    let channels = if ["R", "G", "B"].iter().all(|c| find(c).is_some()) {
        vec!["R", "G", "B"]
    } else if find("Y").is_some() && find("RY").is_none() && find("BY").is_none() {
        vec!["Y"]
    } else {
        let found: Vec<String> = list.iter().map(|d| d.name.to_string()).collect();
        return Err(unsupported(
            name,
            format!(
                "OpenEXR needs R, G, B or Y channels, found [{}]",
                found.join(", ")
            ),
        ));
    };
    if channels
        .iter()
        .any(|c| find(c).is_some_and(|d| d.sampling != exr::math::Vec2(1, 1)))
    {
        return Err(unsupported(name, "subsampled OpenEXR channels"));
    }
    Ok(ExrLayout {
        width: header.layer_size.0,
        height: header.layer_size.1,
        channels,
    })
}

fn exr_error(name: &str, e: exr::error::Error) -> CaptureError {
    match e {
        exr::error::Error::NotSupported(what) => unsupported(name, format!("OpenEXR: {what}")),
        other => corrupt(name, format!("OpenEXR: {other}")),
    }
}

fn image_error(name: &str, e: image::ImageError) -> CaptureError {
    match e {
        image::ImageError::Unsupported(u) => unsupported(name, u.to_string()),
        other => corrupt(name, other),
    }
}

/// Decodes a whole image file. The header is read again from the bytes and
/// must equal the one seen at open (a directory's file may have been replaced),
/// and the decoded size must equal the header's.
pub(crate) fn decode(
    name: &str,
    bytes: &[u8],
    expected: &Header,
    limits: &CaptureLimits,
    reuse: Option<PixelData>,
) -> Result<Image, CaptureError> {
    let header = read_header(name, Cursor::new(bytes), limits)?;
    let size = |h: &Header| (h.width, h.height);
    if size(&header) != size(expected) {
        return Err(CaptureError::SizeMismatch {
            name: name.to_string(),
            expected: size(expected),
            found: size(&header),
        });
    }
    if header != *expected {
        return Err(corrupt(name, "the file changed after the capture was opened"));
    }
    let image = match header.format {
        Format::Exr => decode_exr(name, bytes, &header)?,
        Format::Jpeg => {
            check_jpeg_complete(name, bytes)?;
            match decode_jpeg_libjpeg(name, bytes, &header, reuse)? {
                Ok(image) => image,
                // CMYK and other colour spaces: `image` converts them
                Err(reuse) => {
                    let mut reader = ImageReader::with_format(Cursor::new(bytes), ImageFormat::Jpeg);
                    reader.limits(codec_limits(header.pixels() * 8 + (256 << 20)));
                    let decoder = reader.into_decoder().map_err(|e| image_error(name, e))?;
                    decode_reusing(name, decoder, &header, reuse)?
                }
            }
        }
        format => {
            let image_format = match format {
                Format::Png => ImageFormat::Png,
                Format::Jpeg => ImageFormat::Jpeg,
                _ => ImageFormat::Tiff,
            };
            if format == Format::Jpeg {
                check_jpeg_complete(name, bytes)?;
            }
            let mut reader = ImageReader::with_format(Cursor::new(bytes), image_format);
            // Room for the decoded RGBA16 image plus the decoders' working buffers.
            reader.limits(codec_limits(header.pixels() * 8 + (256 << 20)));
            let decoder = reader.into_decoder().map_err(|e| image_error(name, e))?;
            decode_reusing(name, decoder, &header, reuse)?
        }
    };
    if (image.width, image.height) != size(&header) || image.channels != header.channels {
        return Err(corrupt(
            name,
            format!(
                "decoded to {}×{}×{}, its header says {}×{}×{}",
                image.width, image.height, image.channels, header.width, header.height, header.channels
            ),
        ));
    }
    Ok(image)
}

/// A grey or YCbCr/RGB JPEG decoded whole by libjpeg (the `mozjpeg`
/// crate), the decoder of the band readers (`capture::bands`), so a photo
/// decoded whole (turned by EXIF, sphere-masked) has the pixels its rows
/// would have, and because `image`'s decoder (zune-jpeg 0.5) drops a later
/// component's last row of blocks in some valid files (zune-image issue
/// 448). Another colour space (CMYK) gives `reuse` back for `image`.
fn decode_jpeg_libjpeg(
    name: &str,
    bytes: &[u8],
    header: &Header,
    reuse: Option<PixelData>,
) -> Result<Result<Image, Option<PixelData>>, CaptureError> {
    // a U8 buffer is decoded into; another is given back as it came
    let (mut data, other) = match reuse {
        Some(PixelData::U8(v)) => (v, None),
        other => (Vec::new(), other),
    };
    match crate::codec::libjpeg::decode_into(bytes, header.width, header.height, header.channels, &mut data) {
        Ok(true) => Ok(Ok(Image {
            width: header.width,
            height: header.height,
            channels: header.channels,
            data: PixelData::U8(data),
        })),
        Ok(false) => Ok(Err(other.or(Some(PixelData::U8(data))))),
        Err(e) => Err(corrupt(name, format!("JPEG: {e}"))),
    }
}

/// The JPEG decoder is lenient and fills a truncated scan with grey, so check
/// the structure: an end-of-image marker must follow the first scan. (Inside
/// entropy-coded data 0xFF is always stuffed, so FF D9 there is the real EOI;
/// segments are skipped by length so an EXIF thumbnail's EOI does not count.)
pub(crate) fn check_jpeg_complete(name: &str, bytes: &[u8]) -> Result<(), CaptureError> {
    let scan_start = || -> Option<usize> {
        let mut i = 2;
        loop {
            if *bytes.get(i)? != 0xFF {
                return None;
            }
            while *bytes.get(i)? == 0xFF {
                i += 1;
            }
            let marker = bytes[i];
            i += 1;
            if matches!(marker, 0x01 | 0xD0..=0xD7) {
                continue;
            }
            let len = u16::from_be_bytes([*bytes.get(i)?, *bytes.get(i + 1)?]) as usize;
            if marker == 0xDA {
                return Some(i + len);
            }
            i += len;
        }
    };
    let start = scan_start().ok_or_else(|| corrupt(name, "JPEG without image data"))?;
    let tail = bytes.get(start..).unwrap_or_default();
    if !tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
        return Err(corrupt(name, "JPEG is truncated (no end-of-image marker)"));
    }
    Ok(())
}

/// Decodes into `reuse`'s storage when it holds the same sample type, so a fit
/// cycles through a batch's worth of buffers instead of faulting in (and later
/// unmapping) fresh pages for every photo. The decoder overwrites every byte,
/// so the old contents are not cleared.
fn decode_reusing(
    name: &str,
    decoder: impl ImageDecoder,
    header: &Header,
    reuse: Option<PixelData>,
) -> Result<Image, CaptureError> {
    let (width, height) = decoder.dimensions();
    let (kind, channels, alpha) = sample_layout(name, decoder.color_type())?;
    let stride = channels as usize + alpha as usize;
    let samples = width as u64 * height as u64 * stride as u64;
    let sample_bytes = if kind == SampleKind::U16 { 2 } else { 1 };
    // the buffer is sized from the header checked against the limits at open
    if (width, height) != (header.width, header.height) || decoder.total_bytes() != samples * sample_bytes {
        return Err(corrupt(name, "the decoder disagrees with the image header"));
    }
    let samples = samples as usize;
    let data = match kind {
        SampleKind::U8 => {
            let mut v = match reuse {
                Some(PixelData::U8(v)) => v,
                _ => Vec::new(),
            };
            v.truncate(samples);
            v.resize(samples, 0);
            decoder.read_image(&mut v).map_err(|e| image_error(name, e))?;
            PixelData::U8(if alpha { drop_alpha(v, stride) } else { v })
        }
        SampleKind::U16 => {
            let mut v = match reuse {
                Some(PixelData::U16(v)) => v,
                _ => Vec::new(),
            };
            v.truncate(samples);
            v.resize(samples, 0);
            // the decoder writes native-endian u16 samples as bytes
            decoder
                .read_image(bytemuck::cast_slice_mut(&mut v))
                .map_err(|e| image_error(name, e))?;
            PixelData::U16(if alpha { drop_alpha(v, stride) } else { v })
        }
        SampleKind::F32 => return Err(unsupported(name, "float samples outside OpenEXR")),
    };
    Ok(Image {
        width,
        height,
        channels,
        data,
    })
}

/// Removes the last sample of every `stride` samples, in place.
fn drop_alpha<T: Copy>(mut samples: Vec<T>, stride: usize) -> Vec<T> {
    let keep = stride - 1;
    let texels = samples.len() / stride;
    for t in 0..texels {
        for c in 0..keep {
            samples[t * keep + c] = samples[t * stride + c];
        }
    }
    samples.truncate(texels * keep);
    samples
}

/// Pixels of the EXR channels we read, interleaved, as the exr reader fills them.
struct ExrPixels {
    width: usize,
    channels: usize,
    data: Vec<f32>,
}

impl ExrPixels {
    fn new(size: exr::math::Vec2<usize>, channels: usize) -> Self {
        ExrPixels {
            width: size.0,
            channels,
            data: vec![0.0; size.area() * channels],
        }
    }

    fn set(&mut self, pos: exr::math::Vec2<usize>, values: &[f32]) {
        let at = (pos.1 * self.width + pos.0) * self.channels;
        self.data[at..at + values.len()].copy_from_slice(values);
    }
}

/// Reads only the channels `exr_layout` chose (not alpha or other AOVs),
/// converted to f32, and refuses NaN or infinite samples.
fn decode_exr(name: &str, bytes: &[u8], header: &Header) -> Result<Image, CaptureError> {
    use exr::prelude::{read, MetaData, ReadChannels, ReadLayers, ReadSpecificChannel};
    let meta = MetaData::read_from_buffered(Cursor::new(bytes), false).map_err(|e| exr_error(name, e))?;
    let layout = exr_layout(name, &meta)?;
    let channels = read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels();
    // The layer size was checked against the limits (read_header, same bytes).
    let pixels = if layout.channels.len() == 3 {
        channels
            .required("R")
            .required("G")
            .required("B")
            .collect_pixels(
                |size, _| ExrPixels::new(size, 3),
                |px: &mut ExrPixels, pos, (r, g, b): (f32, f32, f32)| px.set(pos, &[r, g, b]),
            )
            .first_valid_layer()
            .all_attributes()
            .non_parallel() // callers decode many images in parallel already
            .from_buffered(Cursor::new(bytes))
            .map(|image| image.layer_data.channel_data.pixels)
    } else {
        channels
            .required("Y")
            .collect_pixels(
                |size, _| ExrPixels::new(size, 1),
                |px: &mut ExrPixels, pos, (y,): (f32,)| px.set(pos, &[y]),
            )
            .first_valid_layer()
            .all_attributes()
            .non_parallel()
            .from_buffered(Cursor::new(bytes))
            .map(|image| image.layer_data.channel_data.pixels)
    }
    .map_err(|e| exr_error(name, e))?;

    let (w, h, nc) = (
        header.width as usize,
        header.height as usize,
        layout.channels.len(),
    );
    if pixels.width != w || pixels.data.len() != w * h * nc {
        return Err(corrupt(name, "OpenEXR layer size differs from its header"));
    }
    if let Some(i) = pixels.data.iter().position(|v| !v.is_finite()) {
        let t = i / nc;
        return Err(CaptureError::NonFiniteSample {
            name: name.to_string(),
            x: (t % w) as u32,
            y: (t / w) as u32,
            channel: layout.channels[i % nc].to_string(),
        });
    }
    Ok(Image {
        width: header.width,
        height: header.height,
        channels: nc as u8,
        data: PixelData::F32(pixels.data),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drop_alpha_keeps_colour_in_order() {
        assert_eq!(
            drop_alpha(vec![1, 2, 3, 9, 4, 5, 6, 9], 4),
            vec![1, 2, 3, 4, 5, 6]
        );
        assert_eq!(drop_alpha(vec![7u16, 9, 8, 9], 2), vec![7, 8]);
    }

    #[test]
    fn detect_by_content() {
        assert!(matches!(detect("e", b""), Err(CaptureError::CorruptImage { .. })));
        assert!(matches!(
            detect("r", b"\x00\x01garbage"),
            Err(CaptureError::UnsupportedImage { .. })
        ));
        assert!(matches!(
            detect("w", b"RIFF\0\0\0\0WEBPVP8 "),
            Err(CaptureError::UnsupportedImage { .. })
        ));
        assert_eq!(detect("t", b"MM\0*\0\0\0\x08").unwrap(), Format::Tiff);
        assert_eq!(detect("j", &[0xFF, 0xD8, 0xFF, 0xE0]).unwrap(), Format::Jpeg);
    }

    #[test]
    fn jpeg_header_reads_size_without_pixels() {
        let mut jpeg = Vec::new();
        let rgb = image::RgbImage::from_fn(37, 21, |x, y| image::Rgb([x as u8, y as u8, 7]));
        rgb.write_to(&mut Cursor::new(&mut jpeg), ImageFormat::Jpeg)
            .unwrap();
        // Cut inside the entropy-coded data: the header is still readable.
        let cut = jpeg.len() - 40;
        let h = read_header("a.jpg", Cursor::new(&jpeg[..cut]), &CaptureLimits::default()).unwrap();
        assert_eq!(
            (h.format, h.width, h.height, h.kind, h.channels),
            (Format::Jpeg, 37, 21, SampleKind::U8, 3)
        );
        let mut grey = Vec::new();
        image::GrayImage::new(5, 3)
            .write_to(&mut Cursor::new(&mut grey), ImageFormat::Jpeg)
            .unwrap();
        let h = read_header("g.jpg", Cursor::new(&grey), &CaptureLimits::default()).unwrap();
        assert_eq!((h.width, h.height, h.channels), (5, 3, 1));
    }

    #[test]
    fn decoding_into_a_reused_buffer_gives_the_same_image() {
        let png = |img: image::DynamicImage| {
            let mut v = Vec::new();
            img.write_to(&mut Cursor::new(&mut v), ImageFormat::Png).unwrap();
            v
        };
        let rgba = png(image::DynamicImage::ImageRgba8(image::RgbaImage::from_fn(
            7,
            5,
            |x, y| image::Rgba([x as u8 * 30, y as u8 * 40, 200, 77]),
        )));
        let rgb16 = png(image::DynamicImage::ImageRgb16(image::ImageBuffer::from_fn(
            7,
            5,
            |x, y| image::Rgb([x as u16 * 9000, y as u16 * 13000, 65535]),
        )));
        let limits = CaptureLimits::default();
        for (name, bytes) in [("a.png", &rgba), ("b.png", &rgb16)] {
            let header = read_header(name, Cursor::new(bytes), &limits).unwrap();
            let fresh = decode(name, bytes, &header, &limits, None).unwrap();
            assert_eq!((fresh.width, fresh.height, fresh.channels), (7, 5, 3));
            // a larger buffer of the same type with stale contents, and one of the other type
            for reuse in [
                PixelData::U8(vec![0xAB; 1000]),
                PixelData::U16(vec![0xABCD; 1000]),
                PixelData::U8(Vec::new()),
            ] {
                let again = decode(name, bytes, &header, &limits, Some(reuse)).unwrap();
                assert_eq!(again, fresh, "{name}");
            }
        }
        match decode(
            "a.png",
            &rgba,
            &read_header("a.png", Cursor::new(&rgba), &limits).unwrap(),
            &limits,
            None,
        )
        .unwrap()
        .data
        {
            PixelData::U8(v) => assert_eq!(&v[..6], &[0, 0, 200, 30, 0, 200]),
            other => panic!("8-bit PNG decoded as {other:?}"),
        }
    }
}
