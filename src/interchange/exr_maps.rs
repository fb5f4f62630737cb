//! All maps in one multi-channel 32-bit float OpenEXR: channels `R`, `G`, `B`
//! (the colour map base) and `k0`..`k5` (the coefficients, HP PTM order
//! [lu², lv², lu·lv, lu, lv, 1]), one scan-line layer, row 0 at the top.
//!
//! Values are written as given, unquantised (for stored textures: the
//! dequantised values), so the EXR round-trips exactly. The layer's `comments`
//! attribute carries the model formula so the file explains itself. Written with
//! the `exr` crate, ZIP compression (lossless).
//!
//! Reading accepts any EXR whose first layer has those nine channels (f16, f32
//! or u32 samples, converted to f32), checks the size from the header before
//! decoding, and rejects non-finite values.

use std::io::Cursor;
use std::path::Path;

use exr::prelude::{
    read, AnyChannel, AnyChannels, Blocks, Compression, Encoding, FlatSamples, Image, Layer, LayerAttributes,
    LineOrder, MetaData, ReadChannels, ReadLayers, SmallVec, Text, WritableImage,
};

use super::{check_sizes, file_name, write_file, InterchangeError, MAX_TEXELS};
use crate::model::{FloatMaps, TERMS};

/// Channel names: colour R, G, B, then coefficients k0..k5.
pub const CHANNELS: [&str; 3 + TERMS] = ["R", "G", "B", "k0", "k1", "k2", "k3", "k4", "k5"];

/// The formula stored in the file's comments.
pub const MODEL_COMMENT: &str =
    "relume maps: C_c = base_c * (k0 lu^2 + k1 lv^2 + k2 lu lv + k3 lu + k4 lv + k5); \
     R,G,B = base (max channel 1), k0..k5 = coefficients; row 0 at the top";

const IN_MEMORY: &str = "EXR maps (in memory)";

/// Encodes maps as EXR bytes.
pub fn encode_exr_maps(maps: &FloatMaps) -> Result<Vec<u8>, InterchangeError> {
    encode_named(maps, IN_MEMORY)
}

/// Writes maps as one EXR file (temporary file + rename).
pub fn write_exr(maps: &FloatMaps, path: &Path) -> Result<(), InterchangeError> {
    let bytes = encode_named(maps, &file_name(path))?;
    write_file(path, &bytes)
}

/// Decodes maps from EXR bytes.
pub fn decode_exr_maps(bytes: &[u8]) -> Result<FloatMaps, InterchangeError> {
    decode_named(bytes, IN_MEMORY)
}

/// Reads maps from an EXR file written by [`write_exr`] (or any EXR with the
/// nine channels).
pub fn read_exr_maps(path: &Path) -> Result<FloatMaps, InterchangeError> {
    let bytes = std::fs::read(path).map_err(|source| InterchangeError::Io {
        file: file_name(path),
        source,
    })?;
    decode_named(&bytes, &file_name(path))
}

fn encode_named(maps: &FloatMaps, file: &str) -> Result<Vec<u8>, InterchangeError> {
    let n = check_sizes(
        Path::new(file),
        maps.width,
        maps.height,
        maps.color.len(),
        maps.coef.len(),
    )?;
    let mut list: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
    for (i, name) in CHANNELS.iter().enumerate() {
        let samples: Vec<f32> = if i < 3 {
            (0..n).map(|t| maps.color[t * 3 + i]).collect()
        } else {
            (0..n).map(|t| maps.coef[t * TERMS + i - 3]).collect()
        };
        list.push(AnyChannel::new(*name, FlatSamples::F32(samples)));
    }
    let attributes = LayerAttributes {
        comments: Some(Text::from(MODEL_COMMENT)),
        ..LayerAttributes::default()
    };
    let encoding = Encoding {
        compression: Compression::ZIP16,
        blocks: Blocks::ScanLines,
        line_order: LineOrder::Increasing,
    };
    let layer = Layer::new(
        (maps.width as usize, maps.height as usize),
        attributes,
        encoding,
        AnyChannels::sort(list),
    );
    let mut out = Cursor::new(Vec::new());
    Image::from_layer(layer)
        .write()
        .to_buffered(&mut out)
        .map_err(|source| InterchangeError::Exr {
            file: file.to_string(),
            source,
        })?;
    Ok(out.into_inner())
}

fn decode_named(bytes: &[u8], file: &str) -> Result<FloatMaps, InterchangeError> {
    let exr_err = |source| InterchangeError::Exr {
        file: file.to_string(),
        source,
    };
    let invalid = |problem: String| InterchangeError::Invalid {
        file: file.to_string(),
        problem,
    };
    // Size and channels from the header, before any sample is decoded.
    let meta = MetaData::read_from_buffered(Cursor::new(bytes), false).map_err(exr_err)?;
    let header = meta
        .headers
        .first()
        .ok_or_else(|| invalid("the EXR has no layer".to_string()))?;
    let size = header.layer_size;
    let (w, h) = (size.width() as u64, size.height() as u64);
    if w == 0 || h == 0 || w * h > MAX_TEXELS || w > u32::MAX as u64 || h > u32::MAX as u64 {
        return Err(invalid(format!(
            "the EXR is {w}×{h}; maps need 1 to {MAX_TEXELS} texels"
        )));
    }
    for name in CHANNELS {
        if !header.channels.list.iter().any(|c| c.name == *name) {
            return Err(invalid(format!(
                "the EXR has no channel '{name}' (maps need {})",
                CHANNELS.join(", ")
            )));
        }
    }
    if header.deep {
        return Err(invalid("the EXR holds deep data, not maps".to_string()));
    }

    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(Cursor::new(bytes))
        .map_err(exr_err)?;
    let layer = &image.layer_data;
    let n = (w * h) as usize;
    let mut maps = FloatMaps::zeros(w as u32, h as u32);
    if layer.size.width() as u64 != w || layer.size.height() as u64 != h {
        return Err(invalid(
            "the EXR's first valid layer is not its first layer".to_string(),
        ));
    }
    for (i, name) in CHANNELS.iter().enumerate() {
        let channel = layer
            .channel_data
            .list
            .iter()
            .find(|c| c.name == **name)
            .ok_or_else(|| invalid(format!("the EXR has no channel '{name}'")))?;
        if channel.sample_data.len() != n {
            return Err(invalid(format!(
                "channel '{name}' holds {} samples, expected {n} (subsampled channels are not maps)",
                channel.sample_data.len()
            )));
        }
        for (t, v) in channel.sample_data.values_as_f32().enumerate() {
            if !v.is_finite() {
                return Err(invalid(format!(
                    "channel '{name}' has the non-finite value {v} at texel ({}, {})",
                    t % w as usize,
                    t / w as usize
                )));
            }
            if i < 3 {
                maps.color[t * 3 + i] = v;
            } else {
                maps.coef[t * TERMS + i - 3] = v;
            }
        }
    }
    Ok(maps)
}
