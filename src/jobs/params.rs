//! The fit options a client chooses at upload (`bits`, `color`, `tile`): their
//! parsing, their canonical text (part of a texture's identity, so that the
//! same capture with the same options is fitted once), and their conversion to
//! `pipeline::FitOptions`.

use serde::{Deserialize, Serialize};

use super::JobError;
use crate::model::{Bits, ColorMode, ValueSpace};
use crate::pipeline::FitOptions;

/// Fit options of one texture, as stored in the job row (JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitParams {
    pub bits: Bits,
    pub color: ColorMode,
    pub space: ValueSpace,
    pub tile_size: u32,
    pub border: u32,
}

impl Default for FitParams {
    fn default() -> Self {
        let d = FitOptions::default();
        FitParams {
            bits: d.bits,
            color: d.color,
            space: d.space,
            tile_size: d.tile_size,
            border: d.border,
        }
    }
}

impl FitParams {
    /// From the upload's query values; `None` keeps the default.
    pub fn parse(bits: Option<&str>, color: Option<&str>, tile: Option<&str>) -> Result<FitParams, JobError> {
        let mut p = FitParams::default();
        if let Some(b) = bits {
            let n: u32 = b.trim().parse().map_err(|_| JobError::BadOption {
                name: "bits",
                value: b.to_string(),
            })?;
            p.bits = Bits::from_u32(n)?;
        }
        if let Some(c) = color {
            p.color = c.parse()?;
        }
        if let Some(t) = tile {
            let n: u32 = t.trim().parse().map_err(|_| JobError::BadOption {
                name: "tile",
                value: t.to_string(),
            })?;
            if !(16..=4096).contains(&n) || !n.is_power_of_two() {
                return Err(JobError::BadTileSize(n));
            }
            p.tile_size = n;
        }
        Ok(p)
    }

    /// Canonical text: equal options give equal keys.
    pub fn key(&self) -> String {
        format!(
            "bits={};color={};space={};tile={};border={}",
            self.bits.count(),
            match self.color {
                ColorMode::Auto => "auto",
                ColorMode::Ambient => "ambient",
                ColorMode::Fit => "fit",
            },
            match self.space {
                ValueSpace::Encoded => "encoded",
                ValueSpace::Linear => "linear",
            },
            self.tile_size,
            self.border
        )
    }

    /// The JSON stored in the job row (read back by [`FitParams::from_json`]).
    pub fn to_json(&self) -> Result<String, JobError> {
        serde_json::to_string(self).map_err(|e| JobError::EncodeOptions(e.to_string()))
    }

    pub fn from_json(job: uuid::Uuid, text: &str) -> Result<FitParams, JobError> {
        serde_json::from_str(text).map_err(|e| JobError::BadStoredOptions {
            job,
            reason: e.to_string(),
        })
    }

    /// The pipeline's options for these parameters.
    pub fn fit_options(&self, title: Option<String>, source_sha256: Option<String>) -> FitOptions {
        FitOptions {
            bits: self.bits,
            color: self.color,
            space: self.space,
            tile_size: self.tile_size,
            border: self.border,
            title,
            source_sha256,
            ..FitOptions::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelError;

    #[test]
    fn parses_options_and_refuses_bad_ones() {
        let p = FitParams::parse(Some("16"), Some("FIT"), Some("128")).unwrap();
        assert_eq!((p.bits, p.color, p.tile_size), (Bits::B16, ColorMode::Fit, 128));
        assert_eq!(FitParams::parse(None, None, None).unwrap(), FitParams::default());
        assert!(matches!(
            FitParams::parse(Some("12"), None, None),
            Err(JobError::Model(ModelError::BadBits(12)))
        ));
        assert!(matches!(
            FitParams::parse(Some("x"), None, None),
            Err(JobError::BadOption { name: "bits", .. })
        ));
        assert!(matches!(
            FitParams::parse(None, None, Some("big")),
            Err(JobError::BadOption { name: "tile", .. })
        ));
        assert!(matches!(
            FitParams::parse(None, Some("sunny"), None),
            Err(JobError::Model(ModelError::BadColorMode(_)))
        ));
        for bad in ["100", "8", "8192", "0"] {
            assert!(
                matches!(
                    FitParams::parse(None, None, Some(bad)),
                    Err(JobError::BadTileSize(_))
                ),
                "{bad}"
            );
        }
    }

    #[test]
    fn key_is_canonical_and_json_round_trips() {
        let a = FitParams::parse(Some("8"), Some("auto"), Some("256")).unwrap();
        let b = FitParams::parse(Some(" 8"), Some("Auto"), None).unwrap();
        assert_eq!(a.key(), b.key());
        assert_eq!(a.key(), "bits=8;color=auto;space=encoded;tile=256;border=1");
        let c = FitParams::parse(Some("16"), None, None).unwrap();
        assert_ne!(a.key(), c.key());
        let id = uuid::Uuid::nil();
        let stored = c.to_json().unwrap();
        // The text of rows already in databases: a change here breaks them.
        assert_eq!(
            stored,
            r#"{"bits":"16","color":"auto","space":"encoded","tile_size":256,"border":1}"#
        );
        assert_eq!(FitParams::from_json(id, &stored).unwrap(), c);
        assert!(matches!(
            FitParams::from_json(id, "{"),
            Err(JobError::BadStoredOptions { .. })
        ));
        let o = c.fit_options(Some("t".into()), Some("ab".into()));
        assert_eq!(
            (o.bits, o.tile_size, o.title.as_deref()),
            (Bits::B16, 256, Some("t"))
        );
    }
}
