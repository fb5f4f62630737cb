//! Interchange with other tools: HP PTM (`.ptm`) import and export ([`ptm`]),
//! one multi-channel float EXR of all maps ([`exr_maps`]) and the paper's
//! "six coefficients in two maps" PNG export ([`png_maps`]), the relight
//! web format read by OpenLIME ([`relight_web`], and [`relight_hsh`] for
//! model-ladder textures), KTX 2.0 for engines
//! ([`ktx2`]), RTIBuilder's HSH `.rti` import ([`rti`]) and normal, albedo
//! and specular maps turned into coefficients ([`normal_maps`]).
//!
//! The byte-level PTM functions report [`ptm::PtmError`]; every file-level
//! function reports [`InterchangeError`], whose messages name the file. Files
//! are written through a temporary file in the same folder and a rename, so a
//! failed export leaves no partial file.

use std::path::Path;

pub mod exr_maps;
pub mod ktx2;
pub mod normal_maps;
pub mod png_maps;
pub mod ptm;
pub mod ptm_jpeg;
pub mod relight_hsh;
pub mod relight_web;
pub mod rti;

pub use exr_maps::{decode_exr_maps, encode_exr_maps, read_exr_maps, write_exr};
pub use png_maps::{read_png_maps, write_png_maps, write_png_maps_float, PngMapsManifest};
pub use ptm::{PtmError, PtmFormat, PtmHeader};

/// The largest texel count any interchange reader accepts, 2^28 (16384²).
pub const MAX_TEXELS: u64 = ptm::MAX_TEXELS;

/// Decodes a JPEG that must be `width` × `height` to 8-bit RGB with
/// libjpeg (the `mozjpeg` crate, the decoder the browsers behind OpenLIME
/// use): `image`'s decoder (zune-jpeg 0.5) drops the last row of blocks of
/// a later component in some valid files (zune-image issue 448), which
/// relume's own YCbCr plane tiles hit (`tests/ladder_archive.rs`;
/// [`crate::codec::libjpeg`]).
pub(crate) fn decode_jpeg_rgb(bytes: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    let mut rgb = Vec::new();
    match crate::codec::libjpeg::decode_into(bytes, width, height, 3, &mut rgb)? {
        true => Ok(rgb),
        false => Err("a JPEG that is neither YCbCr nor RGB".into()),
    }
}

/// Per-channel hemispherical harmonics of every texel as a file holds them
/// (an HSH `.rti`, a web-format `type: "hsh"` folder): relume's rung 4
/// (`Rung::Rgb`) in `basis`, exactly, so an import keeps them as they are
/// (`pipeline::ladder::import_hsh`). Texels row-major from the top, each
/// [R_0 … R_{M−1}, G_0 …, B_0 …] (M the basis's terms); values in relume's
/// units (C = 1 is full scale).
#[derive(Clone, Debug)]
pub struct HshTexels {
    pub width: u32,
    pub height: u32,
    /// HSH order 3 (`Hsh9`; an order-2 source is padded with zeros) or 4.
    pub basis: crate::model::ladder::Basis,
    pub coefs: Vec<f32>,
    /// The source's lights, when it lists them (informative).
    pub lights: Vec<crate::model::LightDir>,
    /// The manifest's `imported_from`: `rti:hsh9`, `relight:hsh/rgb`, …
    pub origin: String,
}

/// Errors of the file-level interchange functions; `file` names the file (or
/// the in-memory data) concerned.
#[derive(Debug, thiserror::Error)]
pub enum InterchangeError {
    /// Reading, writing or creating a file or folder failed.
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// A relight web-format folder that cannot be read, or maps that cannot
    /// be written as one.
    #[error("{file}: {source}")]
    RelightWeb {
        file: String,
        #[source]
        source: relight_web::RelightWebError,
    },
    /// A PTM that cannot be read, or maps that cannot be written as one.
    #[error("{file}: {source}")]
    Ptm {
        file: String,
        #[source]
        source: PtmError,
    },
    /// An HSH `.rti` that cannot be read.
    #[error("{file}: {source}")]
    Rti {
        file: String,
        #[source]
        source: rti::RtiError,
    },
    /// The `exr` crate could not encode or decode the EXR.
    #[error("{file}: EXR error: {source}")]
    Exr {
        file: String,
        #[source]
        source: exr::error::Error,
    },
    /// The `image` crate could not encode or decode a PNG.
    #[error("{file}: PNG error: {source}")]
    Png {
        file: String,
        #[source]
        source: image::ImageError,
    },
    /// maps.json is not valid JSON of the expected shape.
    #[error("{file}: invalid maps manifest: {source}")]
    Manifest {
        file: String,
        #[source]
        source: serde_json::Error,
    },
    /// A file whose content disagrees with what relume writes or needs
    /// (missing channel, wrong size or bit depth, bad scale, unknown version…).
    #[error("{file}: {problem}")]
    Invalid { file: String, problem: String },
    /// Maps to export that are empty, too large, or whose buffers disagree with their size.
    #[error("cannot export to {file}: {problem}")]
    BadMaps { file: String, problem: String },
}

/// The name used for `path` in error messages.
pub(crate) fn file_name(path: &Path) -> String {
    path.display().to_string()
}

/// Reads a file whose header fixes its length: at most `head_limit` first
/// bytes go to `check` with the file's length (an error when they disagree),
/// and only then is the whole file read. So a header that lies about the
/// size is refused before the body is allocated.
pub(crate) fn read_sized<E>(
    path: &Path,
    head_limit: u64,
    check: impl FnOnce(&[u8], u64) -> Result<(), E>,
    wrap: impl Fn(E) -> InterchangeError,
) -> Result<Vec<u8>, InterchangeError> {
    use std::io::Read;
    let io = |source| InterchangeError::Io {
        file: file_name(path),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    let mut head = Vec::new();
    (&mut file).take(head_limit).read_to_end(&mut head).map_err(io)?;
    check(&head, len).map_err(wrap)?;
    let mut bytes = Vec::with_capacity(len as usize);
    bytes.extend_from_slice(&head);
    file.read_to_end(&mut bytes).map_err(io)?;
    Ok(bytes)
}

/// Writes `bytes` to `path` with [`crate::atomic_file`] (temporary file + rename), as an
/// [`InterchangeError::Io`] naming the file on failure.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), InterchangeError> {
    crate::atomic_file::write_bytes(path, bytes).map_err(|source| InterchangeError::Io {
        file: file_name(path),
        source,
    })
}

/// Checks maps' size and buffer lengths before export; returns the texel count.
pub(crate) fn check_sizes(
    file: &Path,
    width: u32,
    height: u32,
    color_len: usize,
    coef_len: usize,
) -> Result<usize, InterchangeError> {
    let bad = |problem: String| InterchangeError::BadMaps {
        file: file_name(file),
        problem,
    };
    if width == 0 || height == 0 {
        return Err(bad(format!("the maps are empty ({width}×{height})")));
    }
    let texels = width as u64 * height as u64;
    if texels > MAX_TEXELS {
        return Err(bad(format!(
            "{width}×{height} is more than the {MAX_TEXELS} texels accepted"
        )));
    }
    let n = texels as usize;
    if color_len != n * 3 || coef_len != n * crate::model::TERMS {
        return Err(bad(format!(
            "{width}×{height} maps hold {color_len} colour and {coef_len} coefficient values (expected {} and {})",
            n * 3,
            n * crate::model::TERMS
        )));
    }
    Ok(n)
}
