//! Whole JPEGs decoded by libjpeg (the `mozjpeg` crate): what the readers
//! use that must see the pixels a browser and the capture's band readers
//! see, namely the web format's planes and tiles and capture photos
//! decoded whole. `image`'s decoder (zune-jpeg 0.5) drops a later
//! component's last row of blocks in some valid files (zune-image issue
//! 448; relume's own YCbCr plane tiles hit it). libjpeg reports its errors
//! by unwinding, which comes back here as the error's message.

use std::panic::{catch_unwind, AssertUnwindSafe};

/// The message of a libjpeg error (raised as an unwinding panic by mozjpeg).
pub fn panic_message(payload: Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "the JPEG decoder failed".to_string())
}

/// Decodes `bytes`, which must be `width` × `height`, into `out` (resized
/// to width · height · channels): `channels` 1 as grey, 3 as RGB from a
/// YCbCr or RGB JPEG. `Ok(false)`: a JPEG of another colour space (CMYK)
/// with 3 channels asked for, nothing decoded. The size is checked from
/// the header before anything is decoded.
pub fn decode_into(
    bytes: &[u8],
    width: u32,
    height: u32,
    channels: u8,
    out: &mut Vec<u8>,
) -> Result<bool, String> {
    let decoded = catch_unwind(AssertUnwindSafe(|| -> std::io::Result<Result<bool, String>> {
        let d = mozjpeg::Decompress::builder().from_mem(bytes)?;
        if (d.width(), d.height()) != (width as usize, height as usize) {
            return Ok(Err(format!(
                "it is {}×{}, expected {width}×{height}",
                d.width(),
                d.height()
            )));
        }
        let mut started = match (channels, d.color_space()) {
            (1, _) => d.grayscale()?,
            (3, mozjpeg::ColorSpace::JCS_YCbCr | mozjpeg::ColorSpace::JCS_RGB) => d.rgb()?,
            (3, _) => return Ok(Ok(false)),
            (n, _) => return Ok(Err(format!("{n} channels asked for"))),
        };
        let samples = width as usize * height as usize * channels as usize;
        out.truncate(samples);
        out.resize(samples, 0);
        started.read_scanlines_into::<u8>(out)?;
        started.finish()?;
        Ok(Ok(true))
    }));
    match decoded {
        Ok(Ok(result)) => result,
        Ok(Err(e)) => Err(e.to_string()),
        Err(panic) => Err(panic_message(panic)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_rgb_and_grey_and_refuses_by_message() {
        let img = image::RgbImage::from_fn(19, 11, |x, y| image::Rgb([(x * 13) as u8, (y * 23) as u8, 128]));
        let mut jpeg = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
            .unwrap();
        let mut out = Vec::new();
        assert_eq!(decode_into(&jpeg, 19, 11, 3, &mut out), Ok(true));
        assert_eq!(out.len(), 19 * 11 * 3);
        // within JPEG's loss of the source
        assert!(out.iter().zip(img.as_raw()).all(|(a, b)| a.abs_diff(*b) <= 24));
        assert_eq!(decode_into(&jpeg, 19, 11, 1, &mut out), Ok(true));
        assert_eq!(out.len(), 19 * 11);
        let wrong = decode_into(&jpeg, 20, 11, 3, &mut out).unwrap_err();
        assert!(wrong.contains("it is 19×11, expected 20×11"), "{wrong}");
        let cut = decode_into(&jpeg[..40], 19, 11, 3, &mut out).unwrap_err();
        assert!(!cut.is_empty());
    }
}
