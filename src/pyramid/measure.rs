//! How much a mip level departs from the truth: relighting level L versus
//! relighting level 0 and then reducing the image to level L's size.
//!
//! The reference is reduced with the pyramid's own 2 × 2 rule (equal weights
//! over the children that exist, repeated L times), which is the 2^L × 2^L block
//! average everywhere but along the last column/row of odd-sized levels. It
//! averages the relit values *before* clamping: a coefficient-space filter is
//! linear and can match a linear average, whereas clamping first would add the
//! display's nonlinearity, which no filter of the maps can reproduce and which
//! would blur what the number is meant to show. Both images are clamped to
//! [0, 1] when compared, as an 8-bit output is.

use rayon::prelude::*;

use super::filter::reduce_interleaved;
use crate::model::basis::eval_f32;
use crate::model::{FloatMaps, LightDir, TERMS};

/// Relit colour base_c · f, unclamped, interleaved RGB.
fn relight_unclamped(maps: &FloatMaps, light: &LightDir) -> Vec<f32> {
    let b = light.basis_f32();
    let mut out = vec![0f32; maps.texels() * 3];
    out.par_chunks_mut(3).enumerate().for_each(|(t, rgb)| {
        let f = eval_f32(&maps.coef[t * TERMS..t * TERMS + TERMS], &b);
        for c in 0..3 {
            rgb[c] = maps.color[t * 3 + c] * f;
        }
    });
    out
}

/// RMSE in 8-bit units (values clamped to [0, 1], × 255) between relighting
/// `levels[level]` and relighting `levels[0]` reduced `level` times, over all
/// texels, channels and the given lights. 0 for an empty light list.
///
/// # Panics
/// If `level` is not a level of `levels`.
pub fn mip_error(levels: &[FloatMaps], level: u32, lights: &[LightDir]) -> f64 {
    let l = level as usize;
    assert!(
        l < levels.len(),
        "level {level} of a {}-level pyramid",
        levels.len()
    );
    if lights.is_empty() {
        return 0.0;
    }
    let target = &levels[l];
    let sum: f64 = lights
        .iter()
        .map(|light| {
            let mut reference = relight_unclamped(&levels[0], light);
            let (mut w, mut h) = (levels[0].width, levels[0].height);
            for _ in 0..l {
                reference = reduce_interleaved(&reference, w, h, 3);
                w = w.div_ceil(2);
                h = h.div_ceil(2);
            }
            assert_eq!((w, h), (target.width, target.height), "level sizes disagree");
            let relit = relight_unclamped(target, light);
            reference
                .par_iter()
                .zip(&relit)
                .map(|(&a, &b)| {
                    let d = a.clamp(0.0, 1.0) as f64 - b.clamp(0.0, 1.0) as f64;
                    d * d
                })
                .sum::<f64>()
        })
        .sum();
    let n = target.texels() as f64 * 3.0 * lights.len() as f64;
    (sum / n).sqrt() * 255.0
}
