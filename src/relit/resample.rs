//! Area resampling of relit images: every output pixel is the mean of the
//! source area it covers, pixels weighted by overlap (for enlargement the
//! nearest pixel, blended at pixel seams). `relume relight` and the server
//! resample with this one function, so sized responses equal the CLI's value
//! for value.

use crate::model::RelitImage;

/// Resamples a relit image to exactly `width` × `height` by area averaging
/// (each output pixel averages the source area it covers, with fractional
/// weights at its edges). Identity when the size already matches.
pub fn resample(img: &RelitImage, width: u32, height: u32) -> RelitImage {
    if img.width == width && img.height == height {
        return img.clone();
    }
    let (sw, sh) = (img.width as usize, img.height as usize);
    let (dw, dh) = (width.max(1) as usize, height.max(1) as usize);
    // Separable: horizontal pass, then vertical, each an exact box integral.
    let weights = |src: usize, dst: usize| -> Vec<Vec<(usize, f32)>> {
        let scale = src as f64 / dst as f64;
        (0..dst)
            .map(|o| {
                let (a, b) = (o as f64 * scale, (o + 1) as f64 * scale);
                let mut w = Vec::new();
                let mut i = a.floor() as usize;
                while (i as f64) < b && i < src {
                    let lo = a.max(i as f64);
                    let hi = b.min((i + 1) as f64);
                    if hi > lo {
                        w.push((i, ((hi - lo) / scale) as f32));
                    }
                    i += 1;
                }
                w
            })
            .collect()
    };
    let wx = weights(sw, dw);
    let wy = weights(sh, dh);
    let mut tmp = vec![0f32; dw * sh * 3];
    for y in 0..sh {
        for (o, ws) in wx.iter().enumerate() {
            for &(i, w) in ws {
                for c in 0..3 {
                    tmp[(y * dw + o) * 3 + c] += w * img.rgb[(y * sw + i) * 3 + c];
                }
            }
        }
    }
    let mut rgb = vec![0f32; dw * dh * 3];
    for (o, ws) in wy.iter().enumerate() {
        for &(i, w) in ws {
            for x in 0..dw {
                for c in 0..3 {
                    rgb[(o * dw + x) * 3 + c] += w * tmp[(i * dw + x) * 3 + c];
                }
            }
        }
    }
    RelitImage {
        width: dw as u32,
        height: dh as u32,
        rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_averages_blocks_exactly() {
        let img = RelitImage {
            width: 4,
            height: 2,
            rgb: (0..24).map(|v| v as f32).collect(),
        };
        let half = resample(&img, 2, 1);
        // output (0,0) averages texels (0,0),(1,0),(0,1),(1,1)
        let want: f32 = [0.0, 3.0, 12.0, 15.0].iter().sum::<f32>() / 4.0;
        assert!((half.rgb[0] - want).abs() < 1e-5);
        assert_eq!(resample(&img, 4, 2), img);
        // non-integer ratio preserves the mean
        let odd = resample(&img, 3, 2);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!((mean(&odd.rgb) - mean(&img.rgb)).abs() < 1e-4);
    }

    fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> RelitImage {
        let mut rgb = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let v = f(x, y);
                rgb.extend_from_slice(&[v, 2.0 * v, 0.5]);
            }
        }
        RelitImage {
            width: w,
            height: h,
            rgb,
        }
    }

    #[test]
    fn area_resampling_averages_covered_areas() {
        // 4×2 → 2×1: each output pixel is the mean of a 2×2 block.
        let img = image(4, 2, |x, y| (x + 4 * y) as f32);
        let out = resample(&img, 2, 1);
        assert_eq!((out.width, out.height), (2, 1));
        assert_eq!(out.rgb, vec![2.5, 5.0, 0.5, 4.5, 9.0, 0.5]);
        // 3 → 2: the middle source pixel is split half and half.
        let img = image(3, 1, |x, _| [0.0, 3.0, 6.0][x as usize]);
        let out = resample(&img, 2, 1);
        // (0·1 + 3·0.5)/1.5 = 1, (3·0.5 + 6·1)/1.5 = 5
        assert!(
            (out.rgb[0] - 1.0).abs() < 1e-6 && (out.rgb[3] - 5.0).abs() < 1e-6,
            "{:?}",
            out.rgb
        );
        // Enlarging 2 → 4 repeats pixels.
        let img = image(2, 1, |x, _| x as f32);
        let out = resample(&img, 4, 1);
        let reds: Vec<f32> = out.rgb.chunks(3).map(|p| p[0]).collect();
        assert_eq!(reds, vec![0.0, 0.0, 1.0, 1.0]);
        // Same size: identity.
        let img = image(5, 3, |x, y| (x * y) as f32 * 0.1);
        assert_eq!(resample(&img, 5, 3), img);
    }
}
