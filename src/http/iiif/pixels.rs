//! The pixel operations of IIIF image requests on 8-bit RGB samples
//! (interleaved, row 0 at the top), after relighting: the `gray` quality and
//! mirroring then rotating by quarter turns clockwise (Image API 3.0 §4.3:
//! `!` mirrors horizontally before the rotation). Pure and exact: rotations
//! and mirrors only move pixels.

/// The luma of `gray` (relume's choice): ITU-R BT.601 weights on the 8-bit
/// samples as encoded, Y = (299·R + 587·G + 114·B + 500) div 1000 (rounded to
/// nearest, halves up), written to all three channels.
pub fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((299 * r as u32 + 587 * g as u32 + 114 * b as u32 + 500) / 1000) as u8
}

/// Replaces every pixel by its [`luma`].
pub fn to_gray(rgb: &mut [u8]) {
    for p in rgb.chunks_exact_mut(3) {
        let y = luma(p[0], p[1], p[2]);
        p.fill(y);
    }
}

/// Mirrors (when `mirror`) then rotates by `quarter_turns` × 90° clockwise a
/// `w` × `h` image; returns the samples and the new width and height.
pub fn mirror_rotate(rgb: &[u8], w: u32, h: u32, mirror: bool, quarter_turns: u8) -> (Vec<u8>, u32, u32) {
    let (w, h) = (w as usize, h as usize);
    let turns = quarter_turns % 4;
    if !mirror && turns == 0 {
        return (rgb.to_vec(), w as u32, h as u32);
    }
    let (ow, oh) = if turns % 2 == 1 { (h, w) } else { (w, h) };
    let mut out = vec![0u8; rgb.len()];
    for y in 0..h {
        for x in 0..w {
            let mx = if mirror { w - 1 - x } else { x };
            // where source pixel (mx, y) of the mirrored image lands
            let (ox, oy) = match turns {
                0 => (mx, y),
                1 => (h - 1 - y, mx),
                2 => (w - 1 - mx, h - 1 - y),
                _ => (y, w - 1 - mx),
            };
            let (s, d) = ((y * w + x) * 3, (oy * ow + ox) * 3);
            out[d..d + 3].copy_from_slice(&rgb[s..s + 3]);
        }
    }
    (out, ow as u32, oh as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3×2 image whose pixel (x, y) is [x, y, 7].
    fn image() -> Vec<u8> {
        (0..2u8)
            .flat_map(|y| (0..3u8).flat_map(move |x| [x, y, 7]))
            .collect()
    }

    fn at(rgb: &[u8], w: u32, x: u32, y: u32) -> [u8; 2] {
        let i = ((y * w + x) * 3) as usize;
        [rgb[i], rgb[i + 1]]
    }

    #[test]
    fn quarter_turns_are_clockwise() {
        let img = image();
        let (r, w, h) = mirror_rotate(&img, 3, 2, false, 1);
        assert_eq!((w, h), (2, 3));
        // the top-left pixel goes to the top right, the bottom-left to the top left
        assert_eq!(at(&r, w, 1, 0), [0, 0]);
        assert_eq!(at(&r, w, 0, 0), [0, 1]);
        assert_eq!(at(&r, w, 1, 2), [2, 0]);
        let (r, w, h) = mirror_rotate(&img, 3, 2, false, 2);
        assert_eq!((w, h), (3, 2));
        assert_eq!(at(&r, w, 0, 0), [2, 1]);
        assert_eq!(at(&r, w, 2, 1), [0, 0]);
        let (r, w, h) = mirror_rotate(&img, 3, 2, false, 3);
        assert_eq!((w, h), (2, 3));
        assert_eq!(at(&r, w, 0, 2), [0, 0]);
        assert_eq!(at(&r, w, 0, 0), [2, 0]);
        assert_eq!(mirror_rotate(&img, 3, 2, false, 0), (img.clone(), 3, 2));
    }

    #[test]
    fn mirroring_comes_before_rotation() {
        let img = image();
        let (m, w, _) = mirror_rotate(&img, 3, 2, true, 0);
        assert_eq!(at(&m, w, 0, 0), [2, 0]);
        assert_eq!(at(&m, w, 2, 1), [0, 1]);
        // !90 = mirror, then turn: the mirrored top-left [2, 0] lands top right
        let (r, w, h) = mirror_rotate(&img, 3, 2, true, 1);
        assert_eq!((w, h), (2, 3));
        assert_eq!(at(&r, w, 1, 0), [2, 0]);
        assert_eq!(at(&r, w, 0, 2), [0, 1]);
        // four turns of any kind are a permutation: every pixel once
        let mut sorted = r.chunks(3).map(|p| p.to_vec()).collect::<Vec<_>>();
        sorted.sort();
        let mut want = img.chunks(3).map(|p| p.to_vec()).collect::<Vec<_>>();
        want.sort();
        assert_eq!(sorted, want);
    }

    #[test]
    fn gray_is_bt601_luma_rounded() {
        assert_eq!(luma(255, 255, 255), 255);
        assert_eq!(luma(0, 0, 0), 0);
        assert_eq!(luma(255, 0, 0), 76); // 76.245
        assert_eq!(luma(0, 255, 0), 150); // 149.685
        assert_eq!(luma(0, 0, 255), 29); // 29.07
        assert_eq!(luma(10, 20, 30), 18); // 18.15
        let mut px = vec![255, 0, 0, 1, 2, 3];
        to_gray(&mut px);
        assert_eq!(px, vec![76, 76, 76, 2, 2, 2]);
    }
}
