//! EXIF orientation: photos are fitted as displayed, not as stored.
//!
//! A camera held on its side writes its pixels in sensor order and records
//! how to show them in the EXIF `Orientation` tag (1–8). relume turns every
//! photo of a capture upright before anything else sees it (sphere search,
//! masking, the fit), so the texture, the sphere circles a user measures on
//! screen and the light frame (x right, y up the image, docs/CONVENTIONS.md)
//! all refer to the image as a viewer displays it. Light files (`.lp`,
//! `.dome`) are read in the frame of the pixels as stored, the frame
//! RTIBuilder and relight measure them in (neither applies the tag), and are
//! turned with the photos ([`turn_light`]). All photos of one capture
//! (and its ambient photo) must carry the same orientation: a fixed camera
//! whose tag changes between shots (its tilt sensor flipping when it points
//! straight down) would otherwise have its photos turned against each other.

use image::metadata::Orientation;

use crate::model::image::{Image, PixelData};
use crate::model::LightDir;

/// A light direction in the frame of the stored pixels (x right, y up)
/// turned into the frame of the displayed image: its image-plane part moves
/// as a pixel offset does under [`apply`]; z (toward the camera) is kept.
pub(crate) fn turn_light(light: LightDir, orientation: Orientation) -> LightDir {
    // (sx, sy): the offset in stored pixels, y down the image.
    let (sx, sy) = (light.x, -light.y);
    let (dx, dy) = match orientation {
        Orientation::NoTransforms => (sx, sy),
        Orientation::FlipHorizontal => (-sx, sy),
        Orientation::Rotate180 => (-sx, -sy),
        Orientation::FlipVertical => (sx, -sy),
        Orientation::Rotate90 => (-sy, sx),
        Orientation::Rotate270 => (sy, -sx),
        Orientation::Rotate90FlipH => (sy, sx),
        Orientation::Rotate270FlipH => (-sy, -sx),
    };
    LightDir {
        x: dx,
        y: -dy,
        z: light.z,
    }
}

/// The size of an image of `width × height` stored texels once displayed.
pub(crate) fn displayed_size(orientation: Orientation, width: u32, height: u32) -> (u32, u32) {
    if swaps_axes(orientation) {
        (height, width)
    } else {
        (width, height)
    }
}

fn swaps_axes(orientation: Orientation) -> bool {
    matches!(
        orientation,
        Orientation::Rotate90
            | Orientation::Rotate270
            | Orientation::Rotate90FlipH
            | Orientation::Rotate270FlipH
    )
}

/// How an orientation is named in errors and reports: the EXIF value and
/// what it asks a viewer to do.
pub(crate) fn describe(orientation: Orientation) -> String {
    let what = match orientation {
        Orientation::NoTransforms => "as stored",
        Orientation::FlipHorizontal => "mirrored left to right",
        Orientation::Rotate180 => "turned 180°",
        Orientation::FlipVertical => "mirrored top to bottom",
        Orientation::Rotate90FlipH => "transposed",
        Orientation::Rotate90 => "turned 90° clockwise",
        Orientation::Rotate270FlipH => "transversed",
        Orientation::Rotate270 => "turned 90° counter-clockwise",
    };
    format!("{} ({what})", orientation.to_exif())
}

/// The orientation recorded in an EXIF block (the TIFF structure that follows
/// `Exif\0\0` in a JPEG APP1 segment). A missing, unreadable or out-of-range
/// tag means "as stored", as in every viewer.
pub(crate) fn from_exif(tiff: &[u8]) -> Orientation {
    Orientation::from_exif_chunk(tiff).unwrap_or(Orientation::NoTransforms)
}

/// `image` turned upright: the samples rearranged so that row 0 is the top of
/// the displayed photo.
pub(crate) fn apply(image: Image, orientation: Orientation) -> Image {
    if orientation == Orientation::NoTransforms {
        return image;
    }
    let (w, h, c) = (
        image.width as usize,
        image.height as usize,
        image.channels as usize,
    );
    let (dw, dh) = displayed_size(orientation, image.width, image.height);
    let data = match &image.data {
        PixelData::U8(v) => PixelData::U8(rearrange(v, w, h, c, orientation)),
        PixelData::U16(v) => PixelData::U16(rearrange(v, w, h, c, orientation)),
        PixelData::F32(v) => PixelData::F32(rearrange(v, w, h, c, orientation)),
    };
    Image {
        width: dw,
        height: dh,
        channels: image.channels,
        data,
    }
}

/// The stored texel shown at displayed position (dx, dy) of an image stored
/// as `w × h`.
fn source_texel(orientation: Orientation, w: usize, h: usize, dx: usize, dy: usize) -> (usize, usize) {
    match orientation {
        Orientation::NoTransforms => (dx, dy),
        Orientation::FlipHorizontal => (w - 1 - dx, dy),
        Orientation::Rotate180 => (w - 1 - dx, h - 1 - dy),
        Orientation::FlipVertical => (dx, h - 1 - dy),
        // turned clockwise: the stored left column becomes the top row
        Orientation::Rotate90 => (dy, h - 1 - dx),
        Orientation::Rotate270 => (w - 1 - dy, dx),
        Orientation::Rotate90FlipH => (dy, dx),
        Orientation::Rotate270FlipH => (w - 1 - dy, h - 1 - dx),
    }
}

fn rearrange<T: Copy>(src: &[T], w: usize, h: usize, c: usize, orientation: Orientation) -> Vec<T> {
    let (dw, dh) = if swaps_axes(orientation) { (h, w) } else { (w, h) };
    let mut out = Vec::with_capacity(src.len());
    for dy in 0..dh {
        for dx in 0..dw {
            let (sx, sy) = source_texel(orientation, w, h, dx, dy);
            let at = (sy * w + sx) * c;
            out.extend_from_slice(&src[at..at + c]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Orientation; 8] = [
        Orientation::NoTransforms,
        Orientation::FlipHorizontal,
        Orientation::Rotate180,
        Orientation::FlipVertical,
        Orientation::Rotate90FlipH,
        Orientation::Rotate90,
        Orientation::Rotate270FlipH,
        Orientation::Rotate270,
    ];

    /// Every orientation against the `image` crate's own implementation (an
    /// independent reference), on a non-square RGB image of distinct pixels.
    #[test]
    fn matches_the_image_crate() {
        let (w, h) = (5u32, 3u32);
        let samples: Vec<u8> = (0..w * h * 3).map(|i| i as u8).collect();
        for o in ALL {
            let ours = apply(
                Image {
                    width: w,
                    height: h,
                    channels: 3,
                    data: PixelData::U8(samples.clone()),
                },
                o,
            );
            let mut theirs =
                image::DynamicImage::ImageRgb8(image::RgbImage::from_raw(w, h, samples.clone()).unwrap());
            theirs.apply_orientation(o);
            assert_eq!(
                (ours.width, ours.height),
                (theirs.width(), theirs.height()),
                "{o:?}"
            );
            assert_eq!(ours.data, PixelData::U8(theirs.into_rgb8().into_raw()), "{o:?}");
            assert_eq!(displayed_size(o, w, h), (ours.width, ours.height));
        }
    }

    /// A light turns as the pixels do: a marker one texel from the centre of
    /// a 3 × 3 image in the light's image-plane direction lands, after
    /// `apply`, in the turned light's direction.
    #[test]
    fn lights_turn_with_the_pixels() {
        for o in ALL {
            for (lx, ly) in [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)] {
                let mut samples = vec![0u8; 9];
                // light +y is up the image: one row above the centre
                let (mx, my) = (1 + lx as i32, 1 - ly as i32);
                samples[(my * 3 + mx) as usize] = 255;
                let up = apply(
                    Image {
                        width: 3,
                        height: 3,
                        channels: 1,
                        data: PixelData::U8(samples),
                    },
                    o,
                );
                let PixelData::U8(v) = up.data else { unreachable!() };
                let at = v.iter().position(|&s| s == 255).unwrap() as i32;
                let (px, py) = (at % 3 - 1, at / 3 - 1);
                let turned = turn_light(LightDir { x: lx, y: ly, z: 0.5 }, o);
                assert_eq!(
                    (turned.x, -turned.y),
                    (px as f64, py as f64),
                    "{o:?} ({lx}, {ly})"
                );
                assert_eq!(turned.z, 0.5);
            }
        }
    }

    #[test]
    fn grey_sixteen_bit_turned_clockwise() {
        // stored 2 × 1: [a b]; turned 90° clockwise it is 1 × 2 with a on top.
        let img = Image {
            width: 2,
            height: 1,
            channels: 1,
            data: PixelData::U16(vec![1000, 2000]),
        };
        let up = apply(img, Orientation::Rotate90);
        assert_eq!((up.width, up.height), (1, 2));
        assert_eq!(up.data, PixelData::U16(vec![1000, 2000]));
        let img = Image {
            width: 2,
            height: 1,
            channels: 1,
            data: PixelData::U16(vec![1000, 2000]),
        };
        let up = apply(img, Orientation::Rotate270);
        assert_eq!(up.data, PixelData::U16(vec![2000, 1000]));
    }

    #[test]
    fn exif_block_parsing() {
        let block = |order: &[u8; 4], value: u16| {
            let le = order[0] == b'I';
            let u16b = |v: u16| if le { v.to_le_bytes() } else { v.to_be_bytes() };
            let u32b = |v: u32| if le { v.to_le_bytes() } else { v.to_be_bytes() };
            let mut b = order.to_vec();
            b.extend(u32b(8));
            b.extend(u16b(1));
            b.extend(u16b(0x0112));
            b.extend(u16b(3));
            b.extend(u32b(1));
            b.extend(u16b(value));
            b.extend([0, 0]);
            b.extend(u32b(0));
            b
        };
        assert_eq!(from_exif(&block(b"II*\0", 6)), Orientation::Rotate90);
        assert_eq!(from_exif(&block(b"MM\0*", 8)), Orientation::Rotate270);
        assert_eq!(from_exif(&block(b"II*\0", 0)), Orientation::NoTransforms);
        assert_eq!(from_exif(&block(b"II*\0", 9)), Orientation::NoTransforms);
        assert_eq!(from_exif(b"junk"), Orientation::NoTransforms);
        assert_eq!(from_exif(&block(b"II*\0", 6)[..12]), Orientation::NoTransforms);
        assert_eq!(describe(Orientation::Rotate90), "6 (turned 90° clockwise)");
    }
}
