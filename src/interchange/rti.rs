//! RTIBuilder's `.rti` files of type 3 (HSH, hemispherical harmonics), read
//! and resampled into relume's colour × biquadratic model.
//!
//! The layout, the basis and what was assumed where readers disagree are in
//! docs/INTERCHANGE.md §4. In short: `#` comment lines, then seven
//! whitespace-separated integers (file type, width, height, channels, basis
//! terms, basis type, element size) ending with a line break, then
//! `terms` little-endian f32 scales, `terms` f32 biases, then per texel (rows
//! bottom first), per channel (R, G, B), per term one byte q; a coefficient is
//! (q / 255) · scale + bias and the HSH value (Σ coefficient · H_k(θ, φ)) is in
//! [0, 1] output units.
//!
//! # Resampling
//! HSH of 4, 9 or 16 terms holds more than a biquadratic can, so the import is
//! a least-squares fit over [`RESAMPLE_LIGHTS`] lights spread uniformly in
//! solid angle over the hemisphere above 10° elevation: per channel the
//! biquadratic K_c = P · W · a_c (P the light set's pseudo-inverse, W the HSH
//! basis at those lights, both computed once, so a texel costs one small
//! matrix product), then the colour × luminance split by the best rank-1 factor
//! in the light set's metric (the one `PTM_FORMAT_RGB` import uses: it is the
//! least-squares optimal split, where "luminance = mean of channels" is not).
//! The RMSE of the result against the HSH over the same lights, all texels
//! and channels, is returned in 8-bit units (closed form per texel from the
//! Gram matrices, so it is exact and cheap).
//!
//! # Untrusted input
//! Comments are limited to [`MAX_HEADER`] bytes and tokens to 64; every size
//! field is checked, w·h ≤ [`super::MAX_TEXELS`], the file length must equal
//! header + tables + body before anything is allocated, scales and biases must
//! be finite and at most 1e30 in magnitude.

use std::path::Path;

use nalgebra::{DMatrix, SMatrix};

use crate::model::basis::TERMS;
use crate::model::lightset::{LightSolver, DEFAULT_RCOND};
use crate::model::{FloatMaps, LightDir};

/// The largest header (comments included) accepted.
pub const MAX_HEADER: usize = 65536;

/// Longest header token accepted.
const MAX_TOKEN: usize = 64;

/// The file type number of HSH in the header.
pub const HSH_TYPE: u32 = 3;

/// Lights of the resampling set (uniform in solid angle above [`MIN_ELEVATION_DEG`]).
pub const RESAMPLE_LIGHTS: usize = 1024;

/// The lowest elevation of the resampling lights, in degrees.
pub const MIN_ELEVATION_DEG: f64 = 10.0;

/// The largest |scale| or |bias| accepted (decoded values stay far from overflow).
const MAX_TABLE_VALUE: f32 = 1e30;

/// Problems of an `.rti` file; the file-level wrapper adds the file name.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RtiError {
    /// The header ends (or the file ends) before `field`.
    #[error("not a complete RTI header: the file ends before the {field}")]
    TruncatedHeader { field: &'static str },
    /// A header token is not the number expected (often: not an RTI file at all).
    #[error("not an RTI file: the {field} at byte {offset} is '{token}', expected {expected}")]
    BadNumber {
        field: &'static str,
        token: String,
        offset: usize,
        expected: &'static str,
    },
    /// A header token longer than any real one.
    #[error("RTI header {field} at byte {offset} is longer than {MAX_TOKEN} bytes")]
    TokenTooLong { field: &'static str, offset: usize },
    /// Comment lines longer than [`MAX_HEADER`] in total.
    #[error("RTI header is longer than {MAX_HEADER} bytes")]
    HeaderTooLong,
    /// Something other than a line break after the last header number.
    #[error("RTI header: expected a line break after the element size at byte {offset}")]
    NoLineBreak { offset: usize },
    /// A file type other than 3 (HSH).
    #[error("RTI file type {0} is not supported (only type 3, HSH)")]
    UnsupportedType(u32),
    /// Width or height 0, or more texels than accepted.
    #[error("RTI size {width}×{height} is not accepted (1 … {max} texels)")]
    BadSize { width: u64, height: u64, max: u64 },
    /// A channel count other than 3.
    #[error("RTI with {0} colour channels is not supported (only 3)")]
    BadChannels(u64),
    /// A basis term count other than 4, 9 or 16.
    #[error("HSH with {0} basis terms is not supported (4, 9 or 16)")]
    BadTerms(u64),
    /// An element size other than 1 byte.
    #[error("HSH element size {0} is not supported (only 1 byte)")]
    BadElementSize(u64),
    /// The file is not exactly header + tables + coefficients long.
    #[error(
        "RTI body of {width}×{height}, {terms} terms should be {expected} bytes (scale and bias tables + coefficients) but is {found}"
    )]
    BodyLength {
        width: u32,
        height: u32,
        terms: usize,
        expected: u64,
        found: u64,
    },
    /// More texels than the caller's limit (an upload server's `pixels_per_image`).
    #[error("RTI of {width}×{height} texels is more than the limit of {limit}")]
    TooManyTexels { width: u32, height: u32, limit: u64 },
    /// A scale or bias that is not finite or too large.
    #[error("HSH {table} of term {term} is {value}, not a finite number of magnitude ≤ 1e30")]
    BadTable {
        table: &'static str,
        term: usize,
        value: f32,
    },
    /// The resampling light set could not be solved (cannot happen for the fixed set).
    #[error("resampling light set: {0}")]
    Lights(String),
}

/// What the header says.
#[derive(Clone, Debug, PartialEq)]
pub struct RtiHeader {
    pub width: u32,
    pub height: u32,
    /// 4, 9 or 16.
    pub terms: usize,
    /// As written; not used (RTIViewer and relight ignore it too).
    pub basis_type: u64,
    /// Byte offset of the scale table.
    pub data_offset: usize,
}

impl RtiHeader {
    /// Bytes after the header: the two f32 tables and the coefficient bytes.
    pub fn body_len(&self) -> u64 {
        2 * 4 * self.terms as u64 + self.width as u64 * self.height as u64 * 3 * self.terms as u64
    }

    pub fn file_len(&self) -> u64 {
        self.data_offset as u64 + self.body_len()
    }
}

/// An imported HSH: relume maps and how far they are from the HSH.
#[derive(Clone, Debug)]
pub struct HshImport {
    pub maps: FloatMaps,
    /// HSH terms of the source (4, 9 or 16).
    pub terms: usize,
    /// RMSE of the biquadratic vs the HSH over the resampling lights, all
    /// texels and channels, in 8-bit units.
    pub rmse_8bit: f64,
}

impl HshImport {
    /// The manifest's `imported_from`: `rti:hsh` and the term count.
    pub fn origin(&self) -> String {
        format!("rti:hsh{}", self.terms)
    }
}

/// True when `bytes` start like an RTI file (`#HSH`, the comment RTIBuilder writes).
pub fn has_rti_magic(bytes: &[u8]) -> bool {
    bytes.starts_with(b"#HSH")
}

/// The HSH basis H_0 … H_{terms−1} at a light (RTIViewer's functions and
/// normalisation; θ from the z axis, φ = atan2(y, x), θ clamped to
/// π/2 − 0.04 as RTIViewer does for grazing lights).
pub fn hsh_basis(terms: usize, l: &LightDir) -> [f64; 16] {
    use std::f64::consts::PI;
    let theta = l.z.clamp(-1.0, 1.0).acos().min(PI / 2.0 - 0.04);
    let phi = l.y.atan2(l.x);
    let (c, c2) = (theta.cos(), theta.cos() * theta.cos());
    let s = (c - c2).max(0.0).sqrt();
    let mut h = [0.0; 16];
    h[0] = 1.0 / (2.0 * PI).sqrt();
    h[1] = (6.0 / PI).sqrt() * phi.cos() * s;
    h[2] = (3.0 / (2.0 * PI)).sqrt() * (2.0 * c - 1.0);
    h[3] = (6.0 / PI).sqrt() * phi.sin() * s;
    if terms > 4 {
        h[4] = (30.0 / PI).sqrt() * (2.0 * phi).cos() * (c2 - c);
        h[5] = (30.0 / PI).sqrt() * phi.cos() * (2.0 * c - 1.0) * s;
        h[6] = (5.0 / (2.0 * PI)).sqrt() * (1.0 - 6.0 * c + 6.0 * c2);
        h[7] = (30.0 / PI).sqrt() * phi.sin() * (2.0 * c - 1.0) * s;
        h[8] = (30.0 / PI).sqrt() * (2.0 * phi).sin() * (c2 - c);
    }
    if terms > 9 {
        let s3 = s * s * s;
        let p = 1.0 - 5.0 * c + 5.0 * c2;
        h[9] = 2.0 * (35.0 / PI).sqrt() * (3.0 * phi).cos() * s3;
        h[10] = (210.0 / PI).sqrt() * (2.0 * phi).cos() * (2.0 * c - 1.0) * (c2 - c);
        h[11] = 2.0 * (21.0 / PI).sqrt() * phi.cos() * s * p;
        h[12] = (7.0 / (2.0 * PI)).sqrt() * (-1.0 + 12.0 * c - 30.0 * c2 + 20.0 * c2 * c);
        h[13] = 2.0 * (21.0 / PI).sqrt() * phi.sin() * s * p;
        h[14] = (210.0 / PI).sqrt() * (2.0 * phi).sin() * (2.0 * c - 1.0) * (c2 - c);
        h[15] = 2.0 * (35.0 / PI).sqrt() * (3.0 * phi).sin() * s3;
    }
    h
}

/// The resampling lights: a Fibonacci spiral, uniform in solid angle over the
/// cap z ≥ sin(10°).
pub fn resample_lights() -> Vec<LightDir> {
    let z0 = MIN_ELEVATION_DEG.to_radians().sin();
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..RESAMPLE_LIGHTS)
        .map(|i| {
            let z = z0 + (1.0 - z0) * (i as f64 + 0.5) / RESAMPLE_LIGHTS as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = golden * i as f64;
            LightDir {
                x: r * a.cos(),
                y: r * a.sin(),
                z,
            }
        })
        .collect()
}

/// Parses and checks the header (not the body length).
pub fn read_header(bytes: &[u8]) -> Result<RtiHeader, RtiError> {
    let mut pos = 0;
    // Comment lines (and blank lines) before the file type.
    loop {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if pos < bytes.len() && bytes[pos] == b'#' {
            while pos < bytes.len() && bytes[pos] != b'\n' {
                pos += 1;
            }
        } else {
            break;
        }
        if pos > MAX_HEADER {
            return Err(RtiError::HeaderTooLong);
        }
    }
    let mut t = Tokens { bytes, pos };
    let kind: u32 = t.number("file type", "an integer (3 for HSH)")?;
    if kind != HSH_TYPE {
        return Err(RtiError::UnsupportedType(kind));
    }
    let width: u64 = t.number("width", "a positive integer")?;
    let height: u64 = t.number("height", "a positive integer")?;
    let channels: u64 = t.number("channel count", "an integer (3)")?;
    let terms: u64 = t.number("basis term count", "an integer (4, 9 or 16)")?;
    let basis_type: u64 = t.number("basis type", "an integer")?;
    let element_size: u64 = t.number("element size", "an integer (1)")?;
    let max = super::MAX_TEXELS;
    if width == 0 || height == 0 || width.saturating_mul(height) > max {
        return Err(RtiError::BadSize { width, height, max });
    }
    if channels != 3 {
        return Err(RtiError::BadChannels(channels));
    }
    if ![4, 9, 16].contains(&terms) {
        return Err(RtiError::BadTerms(terms));
    }
    if element_size != 1 {
        return Err(RtiError::BadElementSize(element_size));
    }
    // One line break ends the text: optional spaces/tabs, then \n or \r\n.
    let mut p = t.pos;
    while p < bytes.len() && (bytes[p] == b' ' || bytes[p] == b'\t') {
        p += 1;
    }
    if bytes[p..].starts_with(b"\r\n") {
        p += 2;
    } else if bytes[p..].starts_with(b"\n") {
        p += 1;
    } else if p >= bytes.len() {
        return Err(RtiError::TruncatedHeader { field: "scale table" });
    } else {
        return Err(RtiError::NoLineBreak { offset: p });
    }
    Ok(RtiHeader {
        width: width as u32,
        height: height as u32,
        terms: terms as usize,
        basis_type,
        data_offset: p,
    })
}

/// The checked header and the dequantisation tables of an HSH `.rti` in
/// memory; the body is `bytes[header.data_offset + 8 · terms..]`.
fn read_tables(bytes: &[u8]) -> Result<(RtiHeader, Vec<f64>, Vec<f64>), RtiError> {
    let header = read_header(bytes)?;
    let found = (bytes.len() - header.data_offset) as u64;
    if found != header.body_len() {
        return Err(RtiError::BodyLength {
            width: header.width,
            height: header.height,
            terms: header.terms,
            expected: header.body_len(),
            found,
        });
    }
    let n = header.terms;
    let table = |k: usize| -> f32 {
        let o = header.data_offset + 4 * k;
        f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]])
    };
    let scale: Vec<f64> = (0..n).map(|k| table(k) as f64).collect();
    let bias: Vec<f64> = (0..n).map(|k| table(n + k) as f64).collect();
    for k in 0..n {
        for (name, v) in [("scale", table(k)), ("bias", table(n + k))] {
            if !v.is_finite() || v.abs() > MAX_TABLE_VALUE {
                return Err(RtiError::BadTable {
                    table: name,
                    term: k,
                    value: v,
                });
            }
        }
    }
    Ok((header, scale, bias))
}

/// Texel (x, y) of file row `row` (the bottom row first): a_c,k = (q / 255)
/// · scale_k + bias_k for its three channels, zero past `terms`.
fn texel_coefficients(
    body: &[u8],
    header: &RtiHeader,
    scale: &[f64],
    bias: &[f64],
    row: usize,
    x: usize,
) -> [[f64; 16]; 3] {
    let n = header.terms;
    let stride = 3 * n;
    let at = (row * header.width as usize + x) * stride;
    let raw = &body[at..at + stride];
    std::array::from_fn(|c| {
        std::array::from_fn(|k| {
            if k < n {
                raw[c * n + k] as f64 / 255.0 * scale[k] + bias[k]
            } else {
                0.0
            }
        })
    })
}

/// Reads an HSH `.rti` from memory as it is: every texel's coefficients in
/// relume's order (rows from the top), order 2 padded to order 3.
pub fn read_coefficients(bytes: &[u8]) -> Result<super::HshTexels, RtiError> {
    use crate::model::ladder::{Basis, LightBasis};
    let (header, scale, bias) = read_tables(bytes)?;
    let body = &bytes[header.data_offset + 8 * header.terms..];
    let basis = if header.terms <= 9 {
        Basis::Hsh9
    } else {
        Basis::Hsh16
    };
    let m = basis.terms();
    let (w, h) = (header.width as usize, header.height as usize);
    let mut coefs = vec![0f32; w * h * 3 * m];
    for (y, out_row) in coefs.chunks_exact_mut(w * 3 * m).enumerate() {
        let row = h - 1 - y;
        for (x, texel) in out_row.chunks_exact_mut(3 * m).enumerate() {
            let a = texel_coefficients(body, &header, &scale, &bias, row, x);
            for c in 0..3 {
                for k in 0..m {
                    texel[c * m + k] = a[c][k] as f32;
                }
            }
        }
    }
    Ok(super::HshTexels {
        width: header.width,
        height: header.height,
        basis,
        coefs,
        lights: Vec::new(),
        origin: format!("rti:hsh{}", header.terms),
    })
}

/// Reads an HSH `.rti` from memory and resamples it (module docs).
pub fn read(bytes: &[u8]) -> Result<HshImport, RtiError> {
    let (header, scale, bias) = read_tables(bytes)?;
    let n = header.terms;
    let r = Resampler::new(n)?;
    let body = &bytes[header.data_offset + 8 * n..];
    let (w, h) = (header.width as usize, header.height as usize);
    let mut maps = FloatMaps::zeros(header.width, header.height);
    let mut sse = 0.0;
    for row in 0..h {
        // rows are stored bottom first
        let y = h - 1 - row;
        for x in 0..w {
            let a = texel_coefficients(body, &header, &scale, &bias, row, x);
            let (base, kf, e) = r.texel(&a);
            sse += e;
            let t = y * w + x;
            for c in 0..3 {
                maps.color[t * 3 + c] = base[c] as f32;
            }
            for j in 0..TERMS {
                maps.coef[t * TERMS + j] = kf[j] as f32;
            }
        }
    }
    let count = (w * h * 3 * RESAMPLE_LIGHTS) as f64;
    Ok(HshImport {
        maps,
        terms: n,
        rmse_8bit: 255.0 * (sse.max(0.0) / count).sqrt(),
    })
}

/// Reads an `.rti` file: the header first, the length checked, then the file.
pub fn read_file(path: &Path) -> Result<HshImport, super::InterchangeError> {
    let rti = |source| super::InterchangeError::Rti {
        file: super::file_name(path),
        source,
    };
    let bytes = super::read_sized(path, MAX_HEADER as u64 + 256, check_length, rti)?;
    read(&bytes).map_err(rti)
}

/// A file's header (its first bytes) against its length, before the file is read.
pub fn check_length(head: &[u8], len: u64) -> Result<(), RtiError> {
    let header = read_header(head)?;
    if len != header.file_len() {
        return Err(RtiError::BodyLength {
            width: header.width,
            height: header.height,
            terms: header.terms,
            expected: header.body_len(),
            found: len.saturating_sub(header.data_offset as u64),
        });
    }
    Ok(())
}

/// Reads an `.rti` file as it is ([`read_coefficients`]), checked as
/// [`read_file`] checks it.
pub fn read_file_coefficients(path: &Path) -> Result<super::HshTexels, super::InterchangeError> {
    let rti = |source| super::InterchangeError::Rti {
        file: super::file_name(path),
        source,
    };
    let bytes = super::read_sized(path, MAX_HEADER as u64 + 256, check_length, rti)?;
    read_coefficients(&bytes).map_err(rti)
}

/// The per-light-set matrices of the resampling, computed once.
struct Resampler {
    terms: usize,
    /// 6 × terms: biquadratic coefficients of each HSH basis function.
    fit: DMatrix<f64>,
    /// BᵀB of the biquadratic basis over the lights (the rank-1 metric too).
    bb: SMatrix<f64, TERMS, TERMS>,
    /// WᵀW of the HSH basis (terms × terms).
    ww: DMatrix<f64>,
    /// WᵀB (terms × 6).
    wb: DMatrix<f64>,
}

impl Resampler {
    fn new(terms: usize) -> Result<Self, RtiError> {
        let lights = resample_lights();
        let solver = LightSolver::new(&lights, DEFAULT_RCOND).map_err(|e| RtiError::Lights(e.to_string()))?;
        let w = DMatrix::from_fn(lights.len(), terms, |i, k| hsh_basis(terms, &lights[i])[k]);
        let b = DMatrix::from_fn(lights.len(), TERMS, |i, j| lights[i].basis()[j]);
        Ok(Resampler {
            terms,
            fit: solver.pinv() * &w,
            bb: *solver.gram(),
            ww: w.transpose() * &w,
            wb: w.transpose() * &b,
        })
    }

    /// (base, k, squared error summed over lights and channels) of one texel's
    /// per-channel HSH coefficients.
    fn texel(&self, a: &[[f64; 16]; 3]) -> ([f64; 3], [f64; TERMS], f64) {
        let n = self.terms;
        let k: [[f64; TERMS]; 3] = std::array::from_fn(|c| {
            std::array::from_fn(|j| (0..n).map(|m| self.fit[(j, m)] * a[c][m]).sum())
        });
        let (base, kf) = super::ptm::rank1_factor(&k, &self.bb);
        let mut sse = 0.0;
        for c in 0..3 {
            let m: [f64; TERMS] = std::array::from_fn(|j| base[c] * kf[j]);
            let mut aa = 0.0;
            let mut am = 0.0;
            for p in 0..n {
                for q in 0..n {
                    aa += a[c][p] * self.ww[(p, q)] * a[c][q];
                }
                for j in 0..TERMS {
                    am += a[c][p] * self.wb[(p, j)] * m[j];
                }
            }
            let mut mm = 0.0;
            for i in 0..TERMS {
                for j in 0..TERMS {
                    mm += m[i] * self.bb[(i, j)] * m[j];
                }
            }
            sse += (aa - 2.0 * am + mm).max(0.0);
        }
        (base, kf, sse)
    }
}

/// Whitespace-separated header tokens.
struct Tokens<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Tokens<'_> {
    fn number<T: std::str::FromStr>(
        &mut self,
        field: &'static str,
        expected: &'static str,
    ) -> Result<T, RtiError> {
        while self.pos < self.bytes.len() && self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let start = self.pos;
        if start >= self.bytes.len() {
            return Err(RtiError::TruncatedHeader { field });
        }
        while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
            if self.pos - start > MAX_TOKEN {
                return Err(RtiError::TokenTooLong { field, offset: start });
            }
        }
        let token = &self.bytes[start..self.pos];
        std::str::from_utf8(token)
            .ok()
            .and_then(|s| s.parse::<T>().ok())
            .ok_or_else(|| RtiError::BadNumber {
                field,
                token: String::from_utf8_lossy(token).chars().take(32).collect(),
                offset: start,
                expected,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_lights_cover_the_cap_above_ten_degrees() {
        let l = resample_lights();
        assert_eq!(l.len(), RESAMPLE_LIGHTS);
        let z0 = 10f64.to_radians().sin();
        assert!(l
            .iter()
            .all(|d| d.z >= z0 && ((d.x * d.x + d.y * d.y + d.z * d.z) - 1.0).abs() < 1e-12));
        // uniform in solid angle: the mean z over the cap is (1 + z0) / 2
        let mean_z = l.iter().map(|d| d.z).sum::<f64>() / l.len() as f64;
        assert!((mean_z - (1.0 + z0) / 2.0).abs() < 1e-6, "{mean_z}");
    }

    #[test]
    fn hsh_basis_zero_order_is_constant() {
        let l = LightDir::new(0.3, -0.4, 0.8).unwrap();
        let h = hsh_basis(4, &l);
        assert!((h[0] - 1.0 / (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-15);
        assert!(h[4..].iter().all(|&v| v == 0.0));
    }
}
