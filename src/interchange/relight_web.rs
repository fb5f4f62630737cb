//! The relight "web format" (relight-cli, RelightLab; shown by OpenLIME's
//! `rti` layer), both ways, for LRGB PTMs: a folder with `info.json` and
//! three images, described in docs/INTERCHANGE.md.
//!
//! - `plane_0`: the colour, (R, G, B) with scale 1 and bias 0;
//! - `plane_1`: the luminance coefficients of (1, lu, lv);
//! - `plane_2`: those of (lu², lu·lv, lv²): not relume's order (lu², lv²,
//!   lu·lv, lu, lv, 1, docs/CONVENTIONS.md).
//!
//! A stored byte q of plane value j dequantises as (q/255 − bias_j)·scale_j;
//! a viewer relights as L = Σ w_k·coef_{3+k} with w = (1, lu, lv, lu²,
//! lu·lv, lv²) and shows L·colour, on the stored (sRGB-encoded) values, rows
//! top-down, light y up the image: relume's own frame and units (C = 1 is
//! full scale), so the exported maps are relume's with the colour scaled to
//! a maximum channel of 1 and the luminance scaled by the same factor.
//!
//! The planes are JPEGs whose three components are the plane's three values
//! as they are (an Adobe APP14 marker with transform 0, no JFIF marker, so
//! decoders do not convert from YCbCr), at full resolution in every
//! component and with the luminance quantisation table for all three: a
//! YCbCr 4:2:0 JPEG would mix and blur coefficients that have nothing to do
//! with each other. Pure functions on bytes; the file-level wrappers write
//! a folder through a temporary one and a rename.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::InterchangeError;
use crate::model::{FloatMaps, TERMS};

/// The largest texel count read or written, as for the other interchange formats.
pub const MAX_TEXELS: u64 = super::MAX_TEXELS;

/// Planes of an LRGB PTM in the web format: 3 colour + 6 luminance.
const NPLANES: usize = 9;

/// relume's term index (docs/CONVENTIONS.md order) of each web luminance
/// plane 3..8, whose weights are (1, lu, lv, lu², lu·lv, lv²).
const WEB_TO_RELUME: [usize; TERMS] = [5, 3, 4, 0, 2, 1];

/// The largest plane image file read (a 16384² JPEG at quality 100 is far below).
const MAX_PLANE_BYTES: u64 = 1 << 30;

/// The largest `info.json` read.
const MAX_INFO_BYTES: u64 = 16 << 20;

/// What a web-format folder can be refused for.
#[derive(Debug, thiserror::Error)]
pub enum RelightWebError {
    /// `info.json` is not JSON of the expected shape.
    #[error("info.json: {0}")]
    BadInfo(String),
    /// A kind of web-format folder relume does not read.
    #[error("info.json: {0}; relume reads type \"ptm\" with colorspace \"lrgb\" and 9 planes")]
    Unsupported(String),
    /// A size of zero, or more texels than [`MAX_TEXELS`].
    #[error("{width}×{height} texels: the size must be 1..={MAX_TEXELS} texels")]
    BadSize { width: u64, height: u64 },
    /// A plane image that cannot be decoded, or of another size than info.json says.
    #[error("{file}: {reason}")]
    BadPlane { file: String, reason: String },
    /// The maps hold a value that is not finite.
    #[error("the maps hold a non-finite value: nothing to export")]
    NonFinite,
    /// The JPEG encoder failed.
    #[error("JPEG encoder: {0}")]
    Encode(String),
}

/// `info.json` of the web format (the fields relume writes and reads;
/// unknown fields are ignored on reading).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RelightInfo {
    pub width: u64,
    pub height: u64,
    pub format: String,
    #[serde(rename = "type")]
    pub kind: String,
    pub colorspace: String,
    pub nplanes: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<u8>,
    pub materials: Vec<Material>,
    /// Light directions as a flat x, y, z list (informative).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lights: Vec<f64>,
}

/// The dequantisation of every plane: value = (q/255 − bias)·scale.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Material {
    pub scale: Vec<f32>,
    pub bias: Vec<f32>,
}

/// An exported folder in memory: `info.json` and the plane files, by name.
pub struct RelightFolder {
    pub info: RelightInfo,
    pub files: Vec<(String, Vec<u8>)>,
}

/// The nine plane values of every texel (colour, then the web order of the
/// luminance terms), row-major.
fn web_planes(maps: &FloatMaps) -> Result<Vec<[f32; NPLANES]>, RelightWebError> {
    let n = maps.width as usize * maps.height as usize;
    let mut planes = Vec::with_capacity(n);
    for t in 0..n {
        let c = &maps.color[t * 3..t * 3 + 3];
        let k = &maps.coef[t * TERMS..t * TERMS + TERMS];
        if c.iter().chain(k).any(|v| !v.is_finite()) {
            return Err(RelightWebError::NonFinite);
        }
        // colour with a maximum channel of 1, the gain moved into L: the
        // product is unchanged and the colour uses all 8 bits
        let m = c.iter().copied().fold(0f32, f32::max);
        let (gain, base) = if m > 0.0 {
            (m, [c[0] / m, c[1] / m, c[2] / m])
        } else {
            (0.0, [0.0; 3])
        };
        let mut p = [0f32; NPLANES];
        p[..3].copy_from_slice(&base);
        for (w, &r) in WEB_TO_RELUME.iter().enumerate() {
            p[3 + w] = k[r] * gain;
        }
        planes.push(p);
    }
    Ok(planes)
}

/// scale and bias so that [lo, hi] maps onto 0..=255: q = 255·(v/scale + bias).
fn plane_material(lo: f32, hi: f32) -> (f32, f32) {
    let span = hi - lo;
    let scale = if span > 0.0 { span } else { 1.0 };
    (scale, -lo / scale)
}

/// The IJG scaling of the Annex K luminance table for `quality` (1..=100).
fn luma_table(quality: u8) -> [u16; 64] {
    const ANNEX_K_LUMA: [u16; 64] = [
        16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14,
        17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49,
        64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
    ];
    let q = u32::from(quality.clamp(1, 100));
    let s = if q < 50 { 5000 / q } else { 200 - 2 * q };
    ANNEX_K_LUMA.map(|t| ((u32::from(t) * s + 50) / 100).clamp(1, 255) as u16)
}

/// One plane image: three components stored as they are (see the module doc).
fn encode_rgb_plane(
    samples: &[u8],
    width: u16,
    height: u16,
    quality: u8,
) -> Result<Vec<u8>, RelightWebError> {
    use jpeg_encoder::{ColorType, Encoder, QuantizationTableType, SamplingFactor};
    let err = |e: jpeg_encoder::EncodingError| RelightWebError::Encode(e.to_string());
    let mut out = Vec::new();
    let mut enc = Encoder::new(&mut out, quality);
    enc.set_sampling_factor(SamplingFactor::F_1_1);
    let table = luma_table(quality);
    enc.set_quantization_tables(
        QuantizationTableType::Custom(Box::new(table)),
        QuantizationTableType::Custom(Box::new(table)),
    );
    // Adobe APP14: version 100, no flags, transform 0 (components are not YCbCr)
    enc.add_app_segment(14, b"Adobe\x00\x64\x00\x00\x00\x00\x00")
        .map_err(err)?;
    // Ycbcr input: the encoder stores the samples without colour conversion
    enc.encode(samples, width, height, ColorType::Ycbcr)
        .map_err(err)?;
    strip_jfif(&mut out);
    Ok(out)
}

/// Removes the JFIF APP0 segment that follows SOI: with it, decoders take the
/// components for YCbCr whatever the Adobe marker says.
fn strip_jfif(jpeg: &mut Vec<u8>) {
    if jpeg.get(2..4) == Some(&[0xFF, 0xE0][..]) && jpeg.get(6..10) == Some(&b"JFIF"[..]) {
        let len = u16::from_be_bytes([jpeg[4], jpeg[5]]) as usize;
        jpeg.drain(2..4 + len);
    }
}

/// The web-format folder of `maps` (level 0 of a texture, or any level), JPEG
/// planes at `quality`, with `lights` listed in info.json when given.
pub fn encode(
    maps: &FloatMaps,
    quality: u8,
    lights: &[crate::model::LightDir],
) -> Result<RelightFolder, RelightWebError> {
    let (w, h) = (maps.width, maps.height);
    let texels = u64::from(w) * u64::from(h);
    if texels == 0 || texels > MAX_TEXELS || w > u32::from(u16::MAX) || h > u32::from(u16::MAX) {
        return Err(RelightWebError::BadSize {
            width: w.into(),
            height: h.into(),
        });
    }
    if !(1..=100).contains(&quality) {
        return Err(RelightWebError::Encode(format!(
            "quality {quality} is outside 1..=100"
        )));
    }
    let planes = web_planes(maps)?;
    let mut scale = vec![1f32; NPLANES];
    let mut bias = vec![0f32; NPLANES];
    for j in 3..NPLANES {
        let (lo, hi) = planes
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[j]), hi.max(p[j]))
            });
        (scale[j], bias[j]) = plane_material(lo, hi);
    }
    let mut files = Vec::with_capacity(3);
    for image in 0..NPLANES / 3 {
        let mut samples = Vec::with_capacity(planes.len() * 3);
        for p in &planes {
            for c in 0..3 {
                let j = image * 3 + c;
                let q = 255.0 * (p[j] / scale[j] + bias[j]);
                samples.push(q.round().clamp(0.0, 255.0) as u8);
            }
        }
        files.push((
            format!("plane_{image}.jpg"),
            encode_rgb_plane(&samples, w as u16, h as u16, quality)?,
        ));
    }
    let info = RelightInfo {
        width: w.into(),
        height: h.into(),
        format: "jpg".into(),
        kind: "ptm".into(),
        colorspace: "lrgb".into(),
        nplanes: NPLANES,
        quality: Some(quality),
        materials: vec![Material { scale, bias }],
        lights: lights.iter().flat_map(|l| [l.x, l.y, l.z]).collect(),
    };
    Ok(RelightFolder { info, files })
}

/// Checks `info.json` (already parsed) and returns its size and dequantisation.
pub fn check_info(info: &RelightInfo) -> Result<(u32, u32, Material), RelightWebError> {
    if info.kind != "ptm" || info.colorspace != "lrgb" || info.nplanes != NPLANES {
        return Err(RelightWebError::Unsupported(format!(
            "type \"{}\", colorspace \"{}\", {} planes",
            short(&info.kind),
            short(&info.colorspace),
            info.nplanes
        )));
    }
    if !matches!(info.format.as_str(), "jpg" | "png") {
        return Err(RelightWebError::Unsupported(format!(
            "plane format \"{}\"",
            short(&info.format)
        )));
    }
    let texels = info.width.saturating_mul(info.height);
    if texels == 0 || texels > MAX_TEXELS {
        return Err(RelightWebError::BadSize {
            width: info.width,
            height: info.height,
        });
    }
    let material = info
        .materials
        .first()
        .ok_or_else(|| RelightWebError::BadInfo("no materials".into()))?;
    if material.scale.len() != NPLANES || material.bias.len() != NPLANES {
        return Err(RelightWebError::BadInfo(format!(
            "materials[0] has {} scales and {} biases, {NPLANES} planes need {NPLANES} of each",
            material.scale.len(),
            material.bias.len()
        )));
    }
    if material
        .scale
        .iter()
        .chain(&material.bias)
        .any(|v| !v.is_finite())
    {
        return Err(RelightWebError::BadInfo("a scale or bias is not finite".into()));
    }
    Ok((info.width as u32, info.height as u32, material.clone()))
}

/// Input echoed in errors, cut to 40 characters.
fn short(s: &str) -> String {
    s.chars().take(40).collect()
}

/// The maps of a web-format folder: its `info.json` and the bytes of
/// `plane_0`..`plane_2` (in the info's `format`). Every plane must decode to
/// info.json's size.
pub fn decode(info: &RelightInfo, planes: &[Vec<u8>]) -> Result<FloatMaps, RelightWebError> {
    let (w, h, material) = check_info(info)?;
    if planes.len() != NPLANES / 3 {
        return Err(RelightWebError::BadInfo(format!(
            "{} plane images, expected 3",
            planes.len()
        )));
    }
    let n = w as usize * h as usize;
    let mut maps = FloatMaps::zeros(w, h);
    for (image, bytes) in planes.iter().enumerate() {
        let file = format!("plane_{image}.{}", info.format);
        let bad = |reason: String| RelightWebError::BadPlane {
            file: file.clone(),
            reason,
        };
        if info.format == "jpg" && !ends_with_eoi(bytes) {
            return Err(bad("truncated JPEG (no end-of-image marker)".into()));
        }
        let open = || {
            image::ImageReader::new(std::io::Cursor::new(bytes))
                .with_guessed_format()
                .map_err(|e| bad(e.to_string()))
        };
        // the header first: a plane of another size is refused before decoding
        let (pw, ph) = open()?.into_dimensions().map_err(|e| bad(e.to_string()))?;
        if (pw, ph) != (w, h) {
            return Err(bad(format!("it is {pw}×{ph}, info.json says {w}×{h}")));
        }
        let mut reader = open()?;
        reader.limits(limits_for(n));
        let rgb = reader.decode().map_err(|e| bad(e.to_string()))?.into_rgb8();
        for t in 0..n {
            for c in 0..3 {
                let j = image * 3 + c;
                let v = (f32::from(rgb.as_raw()[t * 3 + c]) / 255.0 - material.bias[j]) * material.scale[j];
                if j < 3 {
                    maps.color[t * 3 + j] = v;
                } else {
                    maps.coef[t * TERMS + WEB_TO_RELUME[j - 3]] = v;
                }
            }
        }
    }
    Ok(maps)
}

/// A whole JPEG ends with its end-of-image marker (trailing zero padding
/// aside); the decoder would fill a truncated scan with grey instead of failing.
fn ends_with_eoi(bytes: &[u8]) -> bool {
    let end = bytes.iter().rposition(|&b| b != 0).map_or(0, |i| i + 1);
    end >= 2 && bytes[end - 2..end] == [0xFF, 0xD9]
}

fn limits_for(texels: usize) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(texels as u64 * 4 + (64 << 20));
    limits
}

fn io(file: &Path) -> impl Fn(std::io::Error) -> InterchangeError + '_ {
    move |source| InterchangeError::Io {
        file: file.display().to_string(),
        source,
    }
}

fn web(file: &Path) -> impl Fn(RelightWebError) -> InterchangeError + '_ {
    move |source| InterchangeError::RelightWeb {
        file: file.display().to_string(),
        source,
    }
}

/// Reads at most `limit` bytes of `path`, refusing a larger file before reading it.
fn read_limited(path: &Path, limit: u64) -> Result<Vec<u8>, InterchangeError> {
    let len = std::fs::metadata(path).map_err(io(path))?.len();
    if len > limit {
        return Err(InterchangeError::Io {
            file: path.display().to_string(),
            source: std::io::Error::other(format!("{len} bytes, more than the limit of {limit}")),
        });
    }
    std::fs::read(path).map_err(io(path))
}

/// Reads a web-format folder (the folder, or its `info.json`).
pub fn read_folder(path: &Path) -> Result<FloatMaps, InterchangeError> {
    let (dir, info_path): (PathBuf, PathBuf) = if path.is_dir() {
        (path.to_path_buf(), path.join("info.json"))
    } else {
        (
            path.parent().unwrap_or(Path::new(".")).to_path_buf(),
            path.to_path_buf(),
        )
    };
    let text = read_limited(&info_path, MAX_INFO_BYTES)?;
    let info: RelightInfo = serde_json::from_slice(&text)
        .map_err(|e| RelightWebError::BadInfo(e.to_string()))
        .map_err(web(&info_path))?;
    check_info(&info).map_err(web(&info_path))?;
    let mut planes = Vec::with_capacity(3);
    for image in 0..NPLANES / 3 {
        let file = dir.join(format!("plane_{image}.{}", info.format));
        planes.push(read_limited(&file, MAX_PLANE_BYTES)?);
    }
    decode(&info, &planes).map_err(web(&dir))
}

/// Writes the web-format folder of `maps` to `dir`, which must not exist or
/// be empty: written into a temporary folder beside it (files 0644 under the
/// umask, the folder 0755), then renamed, so a failed export leaves nothing.
pub fn write_folder(
    maps: &FloatMaps,
    quality: u8,
    lights: &[crate::model::LightDir],
    dir: &Path,
) -> Result<(), InterchangeError> {
    let folder = encode(maps, quality, lights).map_err(web(dir))?;
    if dir.exists() {
        let empty = std::fs::read_dir(dir).map_err(io(dir))?.next().is_none();
        if !empty {
            return Err(InterchangeError::Io {
                file: dir.display().to_string(),
                source: std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "the folder exists and is not empty; remove it or name another",
                ),
            });
        }
    }
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let tmp = tempfile::Builder::new()
        .prefix(".relume-web-")
        .tempdir_in(&parent)
        .map_err(io(&parent))?;
    let info = serde_json::to_vec_pretty(&folder.info).map_err(|e| io(dir)(std::io::Error::other(e)))?;
    // files by the crate's one writer and file mode (docs: `atomic_file`)
    crate::atomic_file::write_bytes(&tmp.path().join("info.json"), &info).map_err(io(tmp.path()))?;
    for (name, bytes) in &folder.files {
        crate::atomic_file::write_bytes(&tmp.path().join(name), bytes).map_err(io(tmp.path()))?;
    }
    // a temporary folder is private (0700); the export is readable like its files
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o755))
            .map_err(io(tmp.path()))?;
    }
    if dir.exists() {
        std::fs::remove_dir(dir).map_err(io(dir))?;
    }
    let kept = tmp.keep();
    std::fs::rename(&kept, dir).map_err(|e| {
        let _ = std::fs::remove_dir_all(&kept);
        io(dir)(e)
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_reorder_relume_terms_into_the_web_order() {
        let mut maps = FloatMaps::zeros(1, 1);
        maps.color.copy_from_slice(&[0.5, 0.25, 0.125]);
        // relume order (lu², lv², lu·lv, lu, lv, 1)
        maps.coef.copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let p = web_planes(&maps).unwrap()[0];
        assert_eq!(&p[..3], &[1.0, 0.5, 0.25]);
        // web order (1, lu, lv, lu², lu·lv, lv²), times the colour's max 0.5
        assert_eq!(&p[3..], &[3.0, 2.0, 2.5, 0.5, 1.5, 1.0]);
    }

    #[test]
    fn quality_tables_follow_the_ijg_scaling() {
        assert_eq!(luma_table(50)[0], 16);
        assert_eq!(luma_table(100), [1; 64]);
        assert_eq!(luma_table(95)[0], 2); // 16 · 10 / 100 rounded
        assert_eq!(luma_table(1)[63], 255);
    }

    #[test]
    fn the_jpeg_planes_are_not_colour_converted() {
        // Three unrelated values per texel survive almost unchanged only when
        // the decoder does not treat them as YCbCr.
        let (w, h) = (16u16, 8u16);
        let samples: Vec<u8> = (0..w as usize * h as usize)
            .flat_map(|t| [(t * 7 % 256) as u8, 200, 10])
            .collect();
        let jpeg = encode_rgb_plane(&samples, w, h, 100).unwrap();
        assert!(!jpeg.windows(4).any(|x| x == b"JFIF"));
        let rgb = image::load_from_memory(&jpeg).unwrap().into_rgb8();
        let worst = rgb
            .as_raw()
            .iter()
            .zip(&samples)
            .map(|(&a, &b)| (i32::from(a) - i32::from(b)).abs())
            .max()
            .unwrap();
        assert!(worst <= 3, "worst difference {worst}");
    }

    #[test]
    fn bad_info_is_refused_with_its_reason() {
        let good = RelightInfo {
            width: 4,
            height: 2,
            format: "jpg".into(),
            kind: "ptm".into(),
            colorspace: "lrgb".into(),
            nplanes: 9,
            quality: Some(95),
            materials: vec![Material {
                scale: vec![1.0; 9],
                bias: vec![0.0; 9],
            }],
            lights: vec![],
        };
        assert!(check_info(&good).is_ok());
        let hsh = RelightInfo {
            kind: "hsh".into(),
            ..good.clone()
        };
        assert!(matches!(check_info(&hsh), Err(RelightWebError::Unsupported(m)) if m.contains("hsh")));
        let huge = RelightInfo {
            width: 1 << 20,
            height: 1 << 20,
            ..good.clone()
        };
        assert!(matches!(check_info(&huge), Err(RelightWebError::BadSize { .. })));
        let short_material = RelightInfo {
            materials: vec![Material {
                scale: vec![1.0; 3],
                bias: vec![0.0; 9],
            }],
            ..good.clone()
        };
        assert!(
            matches!(check_info(&short_material), Err(RelightWebError::BadInfo(m)) if m.contains("3 scales"))
        );
        let none = RelightInfo {
            materials: vec![],
            ..good
        };
        assert!(matches!(check_info(&none), Err(RelightWebError::BadInfo(_))));
    }
}
