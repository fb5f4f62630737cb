//! The paper's "six coefficients in two maps" export: a folder with
//!
//! - `color.png`: the colour map base as RGB codes, base_c = q / (2^b − 1);
//! - `coef_012.png`: k0, k1, k2 as the R, G, B channels;
//! - `coef_345.png`: k3, k4, k5 as the R, G, B channels;
//! - `maps.json`: size, bit depth, the per-plane scale and bias and the
//!   formulas, so the PNGs can be decoded: k_j = (q_j − bias_j) · scale_j.
//!
//! The PNGs hold the stored codes of [`QuantMaps`] exactly: 8-bit maps give
//! 8-bit PNGs (the paper's format), 16-bit maps give 16-bit PNGs. Float maps
//! are quantised to 8 bits first with per-plane parameters fitted to them
//! ([`write_png_maps_float`]). Rows are top first, as in any PNG.
//!
//! The folder is created if missing. Each file is written through a temporary
//! file and a rename; `maps.json` is written last, so a folder with a
//! `maps.json` has all its PNGs. Reading checks the manifest first (size, bit
//! depth, finite parameters), then each PNG's header against it before decoding.

use std::io::Cursor;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder, ImageFormat, ImageReader};
use serde::{Deserialize, Serialize};

use super::{check_sizes, file_name, write_file, InterchangeError, MAX_TEXELS};
use crate::model::quantise::{Bits, PlaneQuant, QuantParams};
use crate::model::{FloatMaps, QuantMaps, TERMS, TERM_NAMES};

pub const COLOR_FILE: &str = "color.png";
pub const COEF_012_FILE: &str = "coef_012.png";
pub const COEF_345_FILE: &str = "coef_345.png";
pub const MANIFEST_FILE: &str = "maps.json";

/// The `format` value of maps.json.
pub const MANIFEST_FORMAT: &str = "relume-png-maps";
/// The manifest version written and read.
pub const MANIFEST_VERSION: u32 = 1;

/// maps.json is never larger than this (it is ~1.5 KB).
const MAX_MANIFEST_BYTES: u64 = 1 << 20;

/// The contents of maps.json.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PngMapsManifest {
    /// Always [`MANIFEST_FORMAT`].
    pub format: String,
    /// Always [`MANIFEST_VERSION`].
    pub version: u32,
    pub width: u32,
    pub height: u32,
    /// Bit depth of every PNG: 8 or 16.
    pub bits: Bits,
    /// The relighting formula, for people reading the file.
    pub model: String,
    pub color: ColorEntry,
    /// The six coefficient planes, k0..k5 in order.
    pub planes: Vec<PlaneEntry>,
}

/// Where the colour map is and how to decode it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ColorEntry {
    pub file: String,
    pub decode: String,
}

/// Where one coefficient plane is and how to decode it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlaneEntry {
    /// k0..k5.
    pub name: String,
    /// The basis term it multiplies (lu², lv², lu·lv, lu, lv, 1).
    pub term: String,
    pub file: String,
    /// R, G or B.
    pub channel: String,
    /// k = (q − bias) · scale.
    pub scale: f32,
    pub bias: f32,
}

const CHANNEL_NAMES: [&str; 3] = ["R", "G", "B"];

fn plane_file(j: usize) -> &'static str {
    if j < 3 {
        COEF_012_FILE
    } else {
        COEF_345_FILE
    }
}

impl PngMapsManifest {
    /// The manifest describing `maps`.
    pub fn for_maps(maps: &QuantMaps) -> PngMapsManifest {
        let top = maps.params.bits.max_code();
        PngMapsManifest {
            format: MANIFEST_FORMAT.to_string(),
            version: MANIFEST_VERSION,
            width: maps.width,
            height: maps.height,
            bits: maps.params.bits,
            model: "C_c(l) = base_c * (k0 lu^2 + k1 lv^2 + k2 lu lv + k3 lu + k4 lv + k5), \
                    (lu, lv) = (lx, ly) of the unit light, x right, y up the image, z to the camera"
                .to_string(),
            color: ColorEntry {
                file: COLOR_FILE.to_string(),
                decode: format!("base_c = q_c / {top} (R, G, B channels; max channel 1)"),
            },
            planes: (0..TERMS)
                .map(|j| PlaneEntry {
                    name: format!("k{j}"),
                    term: TERM_NAMES[j].to_string(),
                    file: plane_file(j).to_string(),
                    channel: CHANNEL_NAMES[j % 3].to_string(),
                    scale: maps.params.coef[j].scale,
                    bias: maps.params.coef[j].bias,
                })
                .collect(),
        }
    }

    /// The quantisation parameters, after checking that the manifest is one
    /// relume can read (format, version, size, planes in order, finite values).
    pub fn params(&self, file: &str) -> Result<QuantParams, InterchangeError> {
        let invalid = |problem: String| InterchangeError::Invalid {
            file: file.to_string(),
            problem,
        };
        if self.format != MANIFEST_FORMAT || self.version != MANIFEST_VERSION {
            return Err(invalid(format!(
                "format '{}' version {} is not {MANIFEST_FORMAT} version {MANIFEST_VERSION}",
                self.format, self.version
            )));
        }
        if self.width == 0 || self.height == 0 || self.width as u64 * self.height as u64 > MAX_TEXELS {
            return Err(invalid(format!(
                "the maps are {}×{}; 1 to {MAX_TEXELS} texels are accepted",
                self.width, self.height
            )));
        }
        if self.color.file != COLOR_FILE {
            return Err(invalid(format!(
                "the colour map must be {COLOR_FILE}, not '{}'",
                self.color.file
            )));
        }
        if self.planes.len() != TERMS {
            return Err(invalid(format!(
                "{} planes listed, expected {TERMS}",
                self.planes.len()
            )));
        }
        let mut coef = [PlaneQuant {
            scale: 1.0,
            bias: 0.0,
        }; TERMS];
        for (j, p) in self.planes.iter().enumerate() {
            if p.name != format!("k{j}") || p.file != plane_file(j) || p.channel != CHANNEL_NAMES[j % 3] {
                return Err(invalid(format!(
                    "plane {j} is '{}' in {} channel {}, expected k{j} in {} channel {}",
                    p.name,
                    p.file,
                    p.channel,
                    plane_file(j),
                    CHANNEL_NAMES[j % 3]
                )));
            }
            if !(p.scale.is_finite() && p.bias.is_finite()) {
                return Err(invalid(format!("plane k{j} has a non-finite scale or bias")));
            }
            coef[j] = PlaneQuant {
                scale: p.scale,
                bias: p.bias,
            };
        }
        Ok(QuantParams {
            bits: self.bits,
            coef,
        })
    }
}

/// Writes quantised maps as the PNG folder (see the module docs).
pub fn write_png_maps(maps: &QuantMaps, dir: &Path) -> Result<(), InterchangeError> {
    let n = check_sizes(dir, maps.width, maps.height, maps.color.len(), maps.coef.len())?;
    let top = maps.params.bits.max_code();
    let over = maps.color.iter().chain(&maps.coef).find(|&&q| q as u32 > top);
    if let Some(q) = over {
        return Err(InterchangeError::BadMaps {
            file: file_name(dir),
            problem: format!("code {q} does not fit {} bits", maps.params.bits.count()),
        });
    }
    std::fs::create_dir_all(dir).map_err(|source| InterchangeError::Io {
        file: file_name(dir),
        source,
    })?;
    let color: Vec<u16> = maps.color.clone();
    let lo: Vec<u16> = (0..n)
        .flat_map(|t| maps.coef[t * TERMS..t * TERMS + 3].iter().copied())
        .collect();
    let hi: Vec<u16> = (0..n)
        .flat_map(|t| maps.coef[t * TERMS + 3..t * TERMS + 6].iter().copied())
        .collect();
    for (name, codes) in [(COLOR_FILE, &color), (COEF_012_FILE, &lo), (COEF_345_FILE, &hi)] {
        let path = dir.join(name);
        let bytes = encode_png(codes, maps.width, maps.height, maps.params.bits).map_err(|source| {
            InterchangeError::Png {
                file: file_name(&path),
                source,
            }
        })?;
        write_file(&path, &bytes)?;
    }
    let manifest = PngMapsManifest::for_maps(maps);
    let path = dir.join(MANIFEST_FILE);
    let json = serde_json::to_vec_pretty(&manifest).map_err(|source| InterchangeError::Manifest {
        file: file_name(&path),
        source,
    })?;
    write_file(&path, &json)
}

/// Quantises float maps to 8 bits (parameters fitted to these maps) and writes
/// the PNG folder; returns the quantised maps written.
pub fn write_png_maps_float(maps: &FloatMaps, dir: &Path) -> Result<QuantMaps, InterchangeError> {
    check_sizes(dir, maps.width, maps.height, maps.color.len(), maps.coef.len())?;
    let q = maps.quantise(Bits::B8);
    write_png_maps(&q, dir)?;
    Ok(q)
}

/// Reads a PNG folder back into quantised maps (codes exactly as written).
pub fn read_png_maps(dir: &Path) -> Result<QuantMaps, InterchangeError> {
    let path = dir.join(MANIFEST_FILE);
    let file = file_name(&path);
    let io = |source| InterchangeError::Io {
        file: file.clone(),
        source,
    };
    let len = std::fs::metadata(&path).map_err(io)?.len();
    if len > MAX_MANIFEST_BYTES {
        return Err(InterchangeError::Invalid {
            file,
            problem: format!("{len} bytes is too large for a maps manifest"),
        });
    }
    let text = std::fs::read(&path).map_err(io)?;
    let manifest: PngMapsManifest =
        serde_json::from_slice(&text).map_err(|source| InterchangeError::Manifest {
            file: file.clone(),
            source,
        })?;
    let params = manifest.params(&file)?;
    let (w, h) = (manifest.width, manifest.height);
    let n = w as usize * h as usize;
    let color = read_png(&dir.join(COLOR_FILE), w, h, params.bits)?;
    let lo = read_png(&dir.join(COEF_012_FILE), w, h, params.bits)?;
    let hi = read_png(&dir.join(COEF_345_FILE), w, h, params.bits)?;
    let mut coef = vec![0u16; n * TERMS];
    for t in 0..n {
        coef[t * TERMS..t * TERMS + 3].copy_from_slice(&lo[t * 3..t * 3 + 3]);
        coef[t * TERMS + 3..t * TERMS + 6].copy_from_slice(&hi[t * 3..t * 3 + 3]);
    }
    Ok(QuantMaps {
        width: w,
        height: h,
        params,
        color,
        coef,
    })
}

fn encode_png(codes: &[u16], width: u32, height: u32, bits: Bits) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::new();
    let enc = PngEncoder::new_with_quality(&mut out, CompressionType::Default, FilterType::Adaptive);
    match bits {
        Bits::B8 => {
            let bytes: Vec<u8> = codes.iter().map(|&q| q as u8).collect();
            enc.write_image(&bytes, width, height, ExtendedColorType::Rgb8)?;
        }
        Bits::B16 => {
            // PngEncoder takes 16-bit samples in native byte order.
            let bytes: Vec<u8> = codes.iter().flat_map(|q| q.to_ne_bytes()).collect();
            enc.write_image(&bytes, width, height, ExtendedColorType::Rgb16)?;
        }
    }
    Ok(out)
}

/// Reads one RGB PNG of the given size and depth as codes.
fn read_png(path: &Path, width: u32, height: u32, bits: Bits) -> Result<Vec<u16>, InterchangeError> {
    let file = file_name(path);
    let bytes = std::fs::read(path).map_err(|source| InterchangeError::Io {
        file: file.clone(),
        source,
    })?;
    let png_err = |source| InterchangeError::Png {
        file: file.clone(),
        source,
    };
    let invalid = |problem: String| InterchangeError::Invalid {
        file: file.clone(),
        problem,
    };
    let reader = || ImageReader::with_format(Cursor::new(&bytes), ImageFormat::Png);
    let (w, h) = reader().into_dimensions().map_err(png_err)?;
    if (w, h) != (width, height) {
        return Err(invalid(format!(
            "the PNG is {w}×{h}, maps.json says {width}×{height}"
        )));
    }
    let img = reader().decode().map_err(png_err)?;
    match (bits, img) {
        (Bits::B8, image::DynamicImage::ImageRgb8(buf)) => {
            Ok(buf.into_raw().into_iter().map(u16::from).collect())
        }
        (Bits::B16, image::DynamicImage::ImageRgb16(buf)) => Ok(buf.into_raw()),
        (_, other) => Err(invalid(format!(
            "the PNG is {:?}, maps.json says {}-bit RGB",
            other.color(),
            bits.count()
        ))),
    }
}
