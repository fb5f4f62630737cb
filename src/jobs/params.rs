//! The fit options a client chooses at upload (`bits`, `color`, `tile`,
//! `normals`, `max_error`, `model`): their
//! parsing into [`FitOptions`], the canonical text of the chosen part (part of
//! a texture's identity, so that the same capture with the same options is
//! fitted once), and the JSON a job row stores of it.
//!
//! There is one options type, `pipeline::FitOptions`; a job row stores only
//! what a client chose (bits, colour mode, value space, tile size, border,
//! whether the capture's normals are stored, written only when off, and the
//! error budget, written only when one was chosen, and the model, written
//! only when it is a model ladder).
//! The rest (rcond, mip filter, zstd level, limits, batch) is the server's and
//! takes its defaults when a worker reads the row back; title and source hash
//! come from the texture row.

use serde::{Deserialize, Serialize};

use super::JobError;
use crate::model::{Bits, ColorMode, ValueSpace};
use crate::pipeline::ladder::ModelChoice;
use crate::pipeline::{FitOptions, Storage};

/// The stored part of [`FitOptions`], as the JSON of the job row (field names
/// and spelling are those of rows already in databases).
#[derive(Serialize, Deserialize)]
struct StoredOptions {
    bits: Bits,
    color: ColorMode,
    space: ValueSpace,
    tile_size: u32,
    border: u32,
    /// Absent in rows written before normals were stored, and when on.
    #[serde(default = "normals_default", skip_serializing_if = "is_on")]
    normals: bool,
    /// The error budget (`Storage::Budget`); absent for a version-1 archive
    /// (`Storage::Lossless`, and rows written before budgets existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_error: Option<f32>,
    /// A model ladder's name as the manifest records it (`auto`,
    /// `lrgb-hsh16`, …, [`ModelChoice::name`]); absent for `ptm`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model: Option<String>,
}

/// The names the upload's `model` takes: `relume fit --model`'s.
pub const MODEL_NAMES: [&str; 5] = ["ptm", "lrgb", "twolobe", "rgb", "auto"];

/// The upload's `model` value (`relume fit --model`'s names, any case):
/// `ptm` (the default) keeps the biquadratic archive, `lrgb`, `twolobe`,
/// `rgb` and `auto` fit a model-ladder archive (docs/FORMAT.md §9), within
/// the upload's `max_error` when it has one (§9.5, as `relume fit --model X
/// --max-error E`). 400 `bad_model` for an unknown name.
pub fn parse_model(options: &mut FitOptions, value: Option<&str>) -> Result<(), JobError> {
    let Some(v) = value else { return Ok(()) };
    let shown: String = v.chars().take(64).collect();
    let choice = ModelChoice::parse(&v.trim().to_ascii_lowercase()).ok_or_else(|| {
        JobError::BadModel(format!(
            "model '{shown}' is not one of {}",
            MODEL_NAMES.join(", ")
        ))
    })?;
    options.model = choice;
    Ok(())
}

/// The model a stored name ([`ModelChoice::name`]) is, if it is one.
fn model_of_name(name: &str) -> Option<ModelChoice> {
    MODEL_NAMES
        .iter()
        .filter_map(|n| ModelChoice::parse(n))
        .find(|c| c.name() == name)
}

fn normals_default() -> bool {
    true
}

fn is_on(v: &bool) -> bool {
    *v
}

/// The upload's `normals` value: `on`/`true`/`1` (the default) stores the
/// capture's photometric-stereo normals, `off`/`false`/`0` does not.
pub fn parse_normals(options: &mut FitOptions, value: Option<&str>) -> Result<(), JobError> {
    let Some(v) = value else { return Ok(()) };
    options.normals = match v.trim().to_ascii_lowercase().as_str() {
        "on" | "true" | "1" | "yes" => true,
        "off" | "false" | "0" | "no" => false,
        _ => {
            return Err(JobError::BadOption {
                name: "normals",
                value: v.chars().take(64).collect(),
            })
        }
    };
    Ok(())
}

/// The upload's `max_error` value (docs/FORMAT.md §5.3): a finite number
/// ≥ 0, the RMSE in 8-bit units storage may add (a version-2 archive), or
/// `lossless` for a version-1 archive. Absent: [`crate::pipeline::DEFAULT_STORAGE`].
pub fn parse_max_error(options: &mut FitOptions, value: Option<&str>) -> Result<(), JobError> {
    let Some(v) = value else { return Ok(()) };
    let text = v.trim();
    options.storage = if text.eq_ignore_ascii_case("lossless") {
        Storage::Lossless
    } else {
        match text.parse::<f32>() {
            Ok(e) if e.is_finite() && e >= 0.0 => Storage::Budget(e),
            _ => {
                return Err(JobError::BadOption {
                    name: "max_error",
                    value: v.chars().take(64).collect(),
                })
            }
        }
    };
    Ok(())
}

/// Fit options from the upload's query values; `None` keeps the default.
pub fn parse(bits: Option<&str>, color: Option<&str>, tile: Option<&str>) -> Result<FitOptions, JobError> {
    let mut p = FitOptions::default();
    if let Some(b) = bits {
        let n: u32 = b.trim().parse().map_err(|_| JobError::BadOption {
            name: "bits",
            value: b.chars().take(64).collect(),
        })?;
        p.bits = Bits::from_u32(n)?;
    }
    if let Some(c) = color {
        p.color = c.parse()?;
    }
    if let Some(t) = tile {
        let n: u32 = t.trim().parse().map_err(|_| JobError::BadOption {
            name: "tile",
            value: t.chars().take(64).collect(),
        })?;
        if !(16..=4096).contains(&n) || !n.is_power_of_two() {
            return Err(JobError::BadTileSize(n));
        }
        p.tile_size = n;
    }
    Ok(p)
}

/// Canonical text of the options a client chooses: equal choices give equal
/// keys. `;normals=off` is appended only when normals are off,
/// `;max_error=E` only for a budget and `;model=NAME` only for a model
/// ladder, so the keys of textures fitted before any existed keep their text.
pub fn key(options: &FitOptions) -> String {
    format!(
        "bits={};color={};space={};tile={};border={}{}{}{}",
        options.bits.count(),
        options.color.as_str(),
        options.space.as_str(),
        options.tile_size,
        options.border,
        if options.normals { "" } else { ";normals=off" },
        match options.storage {
            Storage::Lossless => String::new(),
            Storage::Budget(e) => format!(";max_error={e}"),
        },
        match options.model {
            ModelChoice::Ptm => String::new(),
            m => format!(";model={}", m.name()),
        }
    )
}

/// The JSON stored in the job row (read back by [`from_json`]).
pub fn to_json(options: &FitOptions) -> Result<String, JobError> {
    let stored = StoredOptions {
        bits: options.bits,
        color: options.color,
        space: options.space,
        tile_size: options.tile_size,
        border: options.border,
        normals: options.normals,
        max_error: match options.storage {
            Storage::Lossless => None,
            Storage::Budget(e) => Some(e),
        },
        model: (options.model != ModelChoice::Ptm).then(|| options.model.name()),
    };
    serde_json::to_string(&stored).map_err(|e| JobError::EncodeOptions(e.to_string()))
}

/// The options of job `job` from its stored JSON; what is not stored takes
/// the defaults.
pub fn from_json(job: uuid::Uuid, text: &str) -> Result<FitOptions, JobError> {
    let s: StoredOptions = serde_json::from_str(text).map_err(|e| JobError::BadStoredOptions {
        job,
        reason: e.to_string(),
    })?;
    let model = match s.model.as_deref() {
        None => ModelChoice::Ptm,
        Some(name) => model_of_name(name).ok_or_else(|| JobError::BadStoredOptions {
            job,
            reason: format!("model '{name}' is not a model"),
        })?,
    };
    Ok(FitOptions {
        model,
        bits: s.bits,
        color: s.color,
        space: s.space,
        tile_size: s.tile_size,
        border: s.border,
        normals: s.normals,
        storage: s.max_error.map_or(Storage::Lossless, Storage::Budget),
        ..FitOptions::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelError;

    #[test]
    fn parses_options_and_refuses_bad_ones() {
        let p = parse(Some("16"), Some("FIT"), Some("128")).unwrap();
        assert_eq!((p.bits, p.color, p.tile_size), (Bits::B16, ColorMode::Fit, 128));
        assert_eq!(
            key(&parse(None, None, None).unwrap()),
            key(&FitOptions::default())
        );
        assert!(matches!(
            parse(Some("12"), None, None),
            Err(JobError::Model(ModelError::BadBits(12)))
        ));
        assert!(matches!(
            parse(Some("x"), None, None),
            Err(JobError::BadOption { name: "bits", .. })
        ));
        assert!(matches!(
            parse(None, None, Some("big")),
            Err(JobError::BadOption { name: "tile", .. })
        ));
        assert!(matches!(
            parse(None, Some("sunny"), None),
            Err(JobError::Model(ModelError::BadColorMode(_)))
        ));
        for bad in ["100", "8", "8192", "0"] {
            assert!(
                matches!(parse(None, None, Some(bad)), Err(JobError::BadTileSize(_))),
                "{bad}"
            );
        }
    }

    #[test]
    fn key_is_canonical_and_json_round_trips() {
        let a = parse(Some("8"), Some("auto"), Some("256")).unwrap();
        let b = parse(Some(" 8"), Some("Auto"), None).unwrap();
        assert_eq!(key(&a), key(&b));
        // the default storage is the error budget of 1 (docs/FORMAT.md §5.3)
        assert_eq!(
            key(&a),
            "bits=8;color=auto;space=encoded;tile=256;border=1;max_error=1"
        );
        assert_eq!(
            to_json(&a).unwrap(),
            r#"{"bits":"8","color":"auto","space":"encoded","tile_size":256,"border":1,"max_error":1.0}"#
        );
        let mut c = parse(Some("16"), None, None).unwrap();
        assert_ne!(key(&a), key(&c));
        // version 1: no max_error in the key or the row
        parse_max_error(&mut c, Some("lossless")).unwrap();
        assert_eq!(key(&c), "bits=16;color=auto;space=encoded;tile=256;border=1");
        let id = uuid::Uuid::nil();
        let stored = to_json(&c).unwrap();
        // The text of rows already in databases: a change here breaks them.
        assert_eq!(
            stored,
            r#"{"bits":"16","color":"auto","space":"encoded","tile_size":256,"border":1}"#
        );
        let back = from_json(id, &stored).unwrap();
        assert_eq!((key(&back), back.rcond), (key(&c), FitOptions::default().rcond));
        assert!(matches!(
            from_json(id, "{"),
            Err(JobError::BadStoredOptions { .. })
        ));
        // normals off: in the key and the row, and back
        let mut off = c.clone();
        parse_normals(&mut off, Some("OFF")).unwrap();
        assert_eq!(key(&off), format!("{};normals=off", key(&c)));
        let row = to_json(&off).unwrap();
        assert_eq!(
            row,
            r#"{"bits":"16","color":"auto","space":"encoded","tile_size":256,"border":1,"normals":false}"#
        );
        assert!(!from_json(id, &row).unwrap().normals);
        assert!(from_json(id, &stored).unwrap().normals);
        assert!(matches!(
            parse_normals(&mut off, Some("maybe")),
            Err(JobError::BadOption { name: "normals", .. })
        ));
        // an error budget: in the key and the row, and back; lossless rows keep their text
        let mut budget = c.clone();
        parse_max_error(&mut budget, Some(" 1.5")).unwrap();
        assert_eq!(budget.storage, Storage::Budget(1.5));
        assert_eq!(key(&budget), format!("{};max_error=1.5", key(&c)));
        let row = to_json(&budget).unwrap();
        assert_eq!(
            row,
            r#"{"bits":"16","color":"auto","space":"encoded","tile_size":256,"border":1,"max_error":1.5}"#
        );
        assert_eq!(from_json(id, &row).unwrap().storage, Storage::Budget(1.5));
        assert_eq!(from_json(id, &stored).unwrap().storage, Storage::Lossless);
        parse_max_error(&mut budget, Some("LOSSLESS")).unwrap();
        assert_eq!(budget.storage, Storage::Lossless);
        parse_max_error(&mut budget, Some("0")).unwrap();
        assert_eq!(budget.storage, Storage::Budget(0.0));
        for bad in ["-1", "NaN", "inf", "x", ""] {
            assert!(
                matches!(
                    parse_max_error(&mut budget, Some(bad)),
                    Err(JobError::BadOption {
                        name: "max_error",
                        ..
                    })
                ),
                "{bad}"
            );
        }
        // a row missing a field is refused, not silently defaulted
        assert!(matches!(
            from_json(
                id,
                r#"{"bits":"16","color":"auto","space":"encoded","tile_size":256}"#
            ),
            Err(JobError::BadStoredOptions { .. })
        ));
    }

    #[test]
    fn model_is_parsed_keyed_stored_and_refused() {
        use crate::model::ladder::{Rung, LADDER_BASIS};
        let id = uuid::Uuid::nil();
        let plain = parse(None, None, None).unwrap();
        // ptm (any case) is the default: key and row unchanged
        let mut ptm = plain.clone();
        parse_model(&mut ptm, Some(" PTM")).unwrap();
        assert_eq!(ptm.model, ModelChoice::Ptm);
        assert_eq!(
            (key(&ptm), to_json(&ptm).unwrap()),
            (key(&plain), to_json(&plain).unwrap())
        );
        for (name, want) in [
            ("lrgb", ModelChoice::Rung(Rung::Lrgb(LADDER_BASIS))),
            ("TwoLobe", ModelChoice::Rung(Rung::TwoLobe(LADDER_BASIS))),
            ("rgb", ModelChoice::Rung(Rung::Rgb(LADDER_BASIS))),
            ("auto", ModelChoice::Auto),
        ] {
            let mut o = plain.clone();
            parse_model(&mut o, Some(name)).unwrap();
            assert_eq!(o.model, want, "{name}");
            assert_eq!(key(&o), format!("{};model={}", key(&plain), want.name()));
            let row = to_json(&o).unwrap();
            assert!(
                row.ends_with(&format!(r#","model":"{}"}}"#, want.name())),
                "{row}"
            );
            assert_eq!(from_json(id, &row).unwrap().model, want, "{row}");
        }
        let mut auto = plain.clone();
        parse_model(&mut auto, Some("auto")).unwrap();
        assert_eq!(
            key(&auto),
            "bits=8;color=auto;space=encoded;tile=256;border=1;max_error=1;model=auto"
        );
        // unknown names, and a budget with a ladder model
        for bad in ["hsh", "", "ptm2", "lrgb-hsh16"] {
            let err = parse_model(&mut plain.clone(), Some(bad)).unwrap_err();
            assert!(matches!(err, JobError::BadModel(_)), "{bad}: {err}");
            assert_eq!(err.code(), "bad_model");
            assert!(err.to_string().contains("ptm, lrgb, twolobe, rgb, auto"), "{err}");
        }
        // a ladder model within a budget (docs/FORMAT.md §9.5): both in the key
        let mut budget = plain.clone();
        parse_max_error(&mut budget, Some("1")).unwrap();
        parse_model(&mut budget, Some("auto")).unwrap();
        assert_eq!(
            (budget.model, budget.storage),
            (ModelChoice::Auto, Storage::Budget(1.0))
        );
        assert_eq!(key(&budget), format!("{};model=auto", key(&plain)));
        let back = from_json(id, &to_json(&budget).unwrap()).unwrap();
        assert_eq!((back.model, back.storage), (budget.model, budget.storage));
        // a row naming no model is refused, not silently read as ptm
        let row = r#"{"bits":"8","color":"auto","space":"encoded","tile_size":256,"border":1,"model":"hsh"}"#;
        assert!(matches!(
            from_json(id, row),
            Err(JobError::BadStoredOptions { .. })
        ));
    }
}
