//! Coded bytes of a rung's coefficient planes: what the chooser prices and
//! `relume bench ladder` reports (docs/MODEL.md §5).
//!
//! Per block of `block`² texels and per coefficient plane: 8-bit codes
//! uniform over the plane's range in the block (8 bytes of range: a scale
//! and a bias), left-neighbour differences along each row, zstd level 3.
//! The archive's version-2 codec does better on rung 1 (prediction filters,
//! the error budget's step per plane, the lossy transform codec), but it has
//! no layout for rungs 2–4 yet; this coder is the same for every rung, so
//! it prices their differences honestly, and it is exact and reproducible.

use super::fit::LadderMaps;
use super::LadderError;

/// zstd level of [`code_planes`].
pub const ZSTD_LEVEL: i32 = 3;

/// Bytes of `maps` coded per `block`² block and plane (see the module docs),
/// and the maps dequantised from those codes. The bytes are of this level
/// only (no mip pyramid).
pub fn code_planes(maps: &LadderMaps, block: u32) -> Result<(usize, LadderMaps), LadderError> {
    let n = maps.rung.coefficients();
    let (cols, rows) = (maps.set.cols(), maps.set.rows());
    let blk = block.max(1) as usize;
    let mut out = maps.clone();
    let mut bytes = 0usize;
    let mut codes = Vec::with_capacity(blk.min(cols) * blk.min(rows));
    for by in (0..rows).step_by(blk) {
        for bx in (0..cols).step_by(blk) {
            let (bw, bh) = (blk.min(cols - bx), blk.min(rows - by));
            let idx = |x: usize, y: usize, p: usize| ((by + y) * cols + bx + x) * n + p;
            for p in 0..n {
                let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
                for y in 0..bh {
                    for x in 0..bw {
                        let v = maps.coefs[idx(x, y, p)];
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
                let step = if hi > lo { (hi - lo) / 255.0 } else { 1.0 };
                codes.clear();
                for y in 0..bh {
                    let mut prev = 0u8;
                    for x in 0..bw {
                        let i = idx(x, y, p);
                        let q = ((maps.coefs[i] - lo) / step).round().clamp(0.0, 255.0) as u8;
                        out.coefs[i] = lo + f32::from(q) * step;
                        codes.push(q.wrapping_sub(prev));
                        prev = q;
                    }
                }
                let packed = crate::codec::zstd_pool::compress(&codes, ZSTD_LEVEL, false)
                    .map_err(|e| LadderError::Compress(e.to_string()))?;
                bytes += 8 + packed.len();
            }
        }
    }
    Ok((bytes, out))
}
