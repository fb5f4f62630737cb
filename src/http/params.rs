//! Parsing of path and query values of the API (ids, levels, sizes, formats,
//! paging), into typed requests. Each failure is a [`RequestError`] variant;
//! `http::error` gives it its status and code.

use uuid::Uuid;

use crate::codec::image_out::OutputFormat;
use crate::codec::tile::GroupSet;
use crate::model::{LightDir, ModelError, Region};
use crate::relit::SizeRequest;

/// A path or query value that is not valid.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RequestError {
    /// An id that is not a UUID: no such resource.
    #[error("no {what} '{id}'")]
    BadId { what: &'static str, id: String },
    /// A required query value is missing.
    #[error("missing query parameter '{0}'")]
    Missing(&'static str),
    /// A light that does not parse (see the model error).
    #[error(transparent)]
    Light(ModelError),
    /// A region that does not parse.
    #[error(transparent)]
    Region(ModelError),
    /// A level that is not a non-negative integer.
    #[error("level '{0}' is not a level number")]
    BadLevel(String),
    /// A width or height that is not a positive integer, or level and width together.
    #[error("bad size: {0}")]
    BadSize(String),
    /// A tile coordinate that is not a non-negative integer.
    #[error("tile coordinate '{0}' is not a number")]
    BadTileCoordinate(String),
    /// An unknown image format.
    #[error("format '{0}' is not one of png, png16, jpeg, webp, exr")]
    BadFormat(String),
    /// A quality outside 1..=100.
    #[error("quality '{0}' must be an integer in 1..=100")]
    BadQuality(String),
    /// A brightness factor that is negative or not a number.
    #[error("k '{0}' must be a finite number ≥ 0")]
    BadK(String),
    /// An unknown plane group.
    #[error("planes '{0}' must be a comma-separated list of color, coef, residual, normal (or all)")]
    BadPlanes(String),
    /// A page size outside 1..=max, or a cursor that is not an id of the list.
    #[error("bad paging: {0}")]
    BadPaging(String),
    /// A list filter that is not valid (`hash` not 64 hex digits, an unknown job `state`).
    #[error("{name} '{value}' is not valid: expected {expected}")]
    BadFilter {
        name: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// The query string as name → value (the last value of a repeated name wins;
/// unknown names are ignored).
#[derive(Clone, Debug, Default)]
pub struct QueryMap(std::collections::HashMap<String, String>);

impl QueryMap {
    pub fn parse(raw: Option<&str>) -> QueryMap {
        QueryMap(
            url::form_urlencoded::parse(raw.unwrap_or("").as_bytes())
                .map(|(k, v)| (k.into_owned(), v.into_owned()))
                .collect(),
        )
    }

    pub fn get(&self, name: &str) -> Option<&str> {
        self.0.get(name).map(String::as_str)
    }
}

/// Longest piece of a request value an error message repeats.
pub const ECHO_CHARS: usize = 64;

/// A request value as an error message may repeat it: at most
/// [`ECHO_CHARS`] characters, `…` marking a cut.
pub fn echo(text: &str) -> String {
    let mut out: String = text.chars().take(ECHO_CHARS).collect();
    if text.chars().nth(ECHO_CHARS).is_some() {
        out.push('…');
    }
    out
}

pub fn parse_id(what: &'static str, text: &str) -> Result<Uuid, RequestError> {
    Uuid::parse_str(text).map_err(|_| RequestError::BadId {
        what,
        id: text.chars().take(64).collect(),
    })
}

pub fn parse_light(text: Option<&str>) -> Result<LightDir, RequestError> {
    let text = text.ok_or(RequestError::Missing("light"))?;
    LightDir::parse(text).map_err(|e| match text.chars().count() > ECHO_CHARS {
        // the model's message repeats the whole value
        true => RequestError::Light(ModelError::BadLight(format!(
            "light '{}' is not X,Y,Z or AZIMUTH:ELEVATION",
            echo(text)
        ))),
        false => RequestError::Light(e),
    })
}

/// `frame=TX,TY,TZ;BX,BY,BZ;NX,NY,NZ`: the surface's tangent, bitangent and
/// normal in the frame `light` is given in; the light is then turned into
/// that tangent frame ([`crate::model::tangent_light`]). Without `frame`,
/// `light` is already in the texture's frame.
pub fn apply_frame(light: LightDir, frame: Option<&str>) -> Result<LightDir, RequestError> {
    let Some(text) = frame else {
        return Ok(light);
    };
    let bad = || {
        RequestError::Light(ModelError::BadLight(format!(
            "frame '{}' must be TX,TY,TZ;BX,BY,BZ;NX,NY,NZ (tangent; bitangent; normal)",
            echo(text)
        )))
    };
    let mut vectors = [[0f64; 3]; 3];
    let mut parts = text.split(';');
    for v in &mut vectors {
        let mut numbers = parts.next().ok_or_else(bad)?.split(',');
        for c in v.iter_mut() {
            *c = numbers
                .next()
                .ok_or_else(bad)?
                .trim()
                .parse()
                .map_err(|_| bad())?;
        }
        if numbers.next().is_some() {
            return Err(bad());
        }
    }
    if parts.next().is_some() {
        return Err(bad());
    }
    let [t, b, n] = vectors;
    crate::model::tangent_light(light, t, b, n).map_err(RequestError::Light)
}

pub fn parse_region(text: Option<&str>) -> Result<Option<Region>, RequestError> {
    text.map(|t| {
        Region::parse(t).map_err(|e| match t.chars().count() > ECHO_CHARS {
            true => RequestError::Region(ModelError::BadRegion(format!(
                "region '{}' must be X,Y,W,H in texels",
                echo(t)
            ))),
            false => RequestError::Region(e),
        })
    })
    .transpose()
}

pub fn parse_level(text: &str) -> Result<u32, RequestError> {
    text.trim()
        .parse()
        .map_err(|_| RequestError::BadLevel(text.chars().take(32).collect()))
}

pub fn parse_tile_coordinate(text: &str) -> Result<u32, RequestError> {
    text.trim()
        .parse()
        .map_err(|_| RequestError::BadTileCoordinate(text.chars().take(32).collect()))
}

/// `level=L` or `width=W[&height=H]` (not both), else native size.
pub fn parse_size(
    level: Option<&str>,
    width: Option<&str>,
    height: Option<&str>,
) -> Result<SizeRequest, RequestError> {
    let positive = |name: &str, t: &str| -> Result<u32, RequestError> {
        match t.trim().parse::<u32>() {
            Ok(v) if v > 0 => Ok(v),
            _ => Err(RequestError::BadSize(format!(
                "{name} '{t}' must be a positive integer"
            ))),
        }
    };
    match (level, width, height) {
        (Some(_), Some(_), _) | (Some(_), _, Some(_)) => Err(RequestError::BadSize(
            "give either level or width/height, not both".into(),
        )),
        (Some(l), None, None) => Ok(SizeRequest::Level(parse_level(l)?)),
        (None, Some(w), h) => Ok(SizeRequest::Size {
            width: positive("width", w)?,
            height: h.map(|h| positive("height", h)).transpose()?,
        }),
        (None, None, Some(_)) => Err(RequestError::BadSize("height needs a width".into())),
        (None, None, None) => Ok(SizeRequest::Native),
    }
}

/// `format` (png (8-bit, the default), png16, jpeg/jpg, webp, exr, any case)
/// and `quality` (1..=100, JPEG only; default 90).
pub fn parse_format(format: Option<&str>, quality: Option<&str>) -> Result<OutputFormat, RequestError> {
    let quality = quality
        .map(|q| match q.trim().parse::<u8>() {
            Ok(v) if (1..=100).contains(&v) => Ok(v),
            _ => Err(RequestError::BadQuality(q.chars().take(32).collect())),
        })
        .transpose()?;
    let name = format.unwrap_or("png");
    match name.parse::<OutputFormat>() {
        Ok(OutputFormat::Jpeg { quality: default }) => Ok(OutputFormat::Jpeg {
            quality: quality.unwrap_or(default),
        }),
        Ok(other) => Ok(other),
        Err(_) => Err(RequestError::BadFormat(echo(name))),
    }
}

pub fn parse_k(text: Option<&str>) -> Result<f32, RequestError> {
    match text {
        None => Ok(1.0),
        Some(t) => match t.trim().parse::<f32>() {
            Ok(k) if k.is_finite() && k >= 0.0 => Ok(k),
            _ => Err(RequestError::BadK(t.chars().take(32).collect())),
        },
    }
}

/// `planes=color,coef` (see `codec::tile::GroupSet::parse`); absent means
/// every group (the payload as stored).
pub fn parse_planes(text: Option<&str>) -> Result<GroupSet, RequestError> {
    match text {
        None => Ok(GroupSet::ALL),
        Some(t) => GroupSet::parse(t).map_err(|_| RequestError::BadPlanes(t.chars().take(64).collect())),
    }
}

/// Page size when none is given, and the largest allowed.
pub const DEFAULT_PAGE: u32 = 50;
pub const MAX_PAGE: u32 = 500;

pub fn parse_paging(limit: Option<&str>, cursor: Option<&str>) -> Result<(u32, Option<Uuid>), RequestError> {
    let limit = match limit {
        None => DEFAULT_PAGE,
        Some(t) => match t.trim().parse::<u32>() {
            Ok(v) if (1..=MAX_PAGE).contains(&v) => v,
            _ => {
                return Err(RequestError::BadPaging(format!(
                    "limit '{}' must be in 1..={MAX_PAGE}",
                    echo(t)
                )))
            }
        },
    };
    let cursor = cursor
        .filter(|c| !c.is_empty())
        .map(|c| {
            Uuid::parse_str(c).map_err(|_| {
                RequestError::BadPaging(format!("cursor '{}' is not an id of this list", echo(c)))
            })
        })
        .transpose()?;
    Ok((limit, cursor))
}

/// A SHA-256 in hex (64 digits, either case), as lowercase.
pub fn parse_sha256(text: &str) -> Result<String, RequestError> {
    let t = text.trim();
    if t.len() == 64 && t.bytes().all(|b| b.is_ascii_hexdigit()) {
        Ok(t.to_ascii_lowercase())
    } else {
        Err(RequestError::BadFilter {
            name: "hash",
            value: echo(text),
            expected: "a SHA-256 of 64 hex digits",
        })
    }
}

/// A job state name for the job list filter.
pub fn parse_job_state(text: &str) -> Result<crate::store::JobState, RequestError> {
    crate::store::JobState::parse(text.trim()).map_err(|_| RequestError::BadFilter {
        name: "state",
        value: echo(text),
        expected: "queued, running, succeeded or failed",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        assert_eq!(parse_size(None, None, None), Ok(SizeRequest::Native));
        assert_eq!(parse_size(Some("2"), None, None), Ok(SizeRequest::Level(2)));
        assert_eq!(
            parse_size(None, Some("64"), Some("32")),
            Ok(SizeRequest::Size {
                width: 64,
                height: Some(32)
            })
        );
        assert_eq!(
            parse_size(None, Some("64"), None),
            Ok(SizeRequest::Size {
                width: 64,
                height: None
            })
        );
        assert!(matches!(
            parse_size(Some("x"), None, None),
            Err(RequestError::BadLevel(_))
        ));
        assert!(matches!(
            parse_size(Some("-1"), None, None),
            Err(RequestError::BadLevel(_))
        ));
        for (w, h) in [("0", None), ("a", None), ("4", Some("0")), ("-3", None)] {
            assert!(
                matches!(parse_size(None, Some(w), h), Err(RequestError::BadSize(_))),
                "{w} {h:?}"
            );
        }
        assert!(matches!(
            parse_size(Some("1"), Some("4"), None),
            Err(RequestError::BadSize(_))
        ));
        assert!(matches!(
            parse_size(None, None, Some("4")),
            Err(RequestError::BadSize(_))
        ));
    }

    #[test]
    fn lights_regions_and_ids() {
        assert!(parse_light(Some("0,0,1")).is_ok());
        assert!(parse_light(Some("45:30")).is_ok());
        assert_eq!(parse_light(None), Err(RequestError::Missing("light")));
        assert!(matches!(
            parse_light(Some("0,0,0")),
            Err(RequestError::Light(ModelError::BadLight(_)))
        ));
        assert!(matches!(parse_light(Some("up")), Err(RequestError::Light(_))));
        assert_eq!(parse_region(None), Ok(None));
        assert_eq!(
            parse_region(Some("1,2,3,4")),
            Ok(Some(Region {
                x: 1,
                y: 2,
                w: 3,
                h: 4
            }))
        );
        assert!(matches!(
            parse_region(Some("1,2,3")),
            Err(RequestError::Region(ModelError::BadRegion(_)))
        ));
        assert!(matches!(
            parse_id("texture", "nope"),
            Err(RequestError::BadId { what: "texture", .. })
        ));
        assert!(parse_id("texture", "0191d2a0-0000-7000-8000-000000000000").is_ok());
    }

    #[test]
    fn formats_k_planes_paging() {
        assert_eq!(
            parse_format(Some("jpeg"), Some("50")),
            Ok(OutputFormat::Jpeg { quality: 50 })
        );
        assert!(matches!(
            parse_format(Some("jpeg"), Some("0")),
            Err(RequestError::BadQuality(_))
        ));
        assert!(matches!(
            parse_format(Some("jpeg"), Some("101")),
            Err(RequestError::BadQuality(_))
        ));
        assert!(matches!(
            parse_format(Some("bmp"), None),
            Err(RequestError::BadFormat(_))
        ));
        assert_eq!(parse_k(None), Ok(1.0));
        assert_eq!(parse_k(Some("2.5")), Ok(2.5));
        for bad in ["-1", "NaN", "inf", "x"] {
            assert!(matches!(parse_k(Some(bad)), Err(RequestError::BadK(_))), "{bad}");
        }
        assert_eq!(parse_planes(None), Ok(GroupSet::ALL));
        assert_eq!(parse_planes(Some("coef")), Ok(GroupSet::COEF));
        assert_eq!(parse_planes(Some("color, coef")), Ok(GroupSet::RELIGHT));
        assert!(matches!(
            parse_planes(Some("color,alpha")),
            Err(RequestError::BadPlanes(_))
        ));
        assert!(matches!(parse_planes(Some("")), Err(RequestError::BadPlanes(_))));
        assert_eq!(parse_paging(None, None), Ok((DEFAULT_PAGE, None)));
        assert!(matches!(
            parse_paging(Some("0"), None),
            Err(RequestError::BadPaging(_))
        ));
        assert!(matches!(
            parse_paging(Some("501"), None),
            Err(RequestError::BadPaging(_))
        ));
        assert!(matches!(
            parse_paging(None, Some("zz")),
            Err(RequestError::BadPaging(_))
        ));
    }

    #[test]
    fn list_filters() {
        let upper = "BA7816BF8F01CFEA414140DE5DAE2223B00361A396177A9CB410FF61F20015AD";
        assert_eq!(parse_sha256(upper).unwrap(), upper.to_ascii_lowercase());
        for bad in ["", "abc", &"g".repeat(64), &"a".repeat(65)] {
            assert!(
                matches!(
                    parse_sha256(bad),
                    Err(RequestError::BadFilter { name: "hash", .. })
                ),
                "{bad}"
            );
        }
        assert_eq!(
            parse_job_state("running").unwrap(),
            crate::store::JobState::Running
        );
        assert!(matches!(
            parse_job_state("done"),
            Err(RequestError::BadFilter { name: "state", .. })
        ));
    }
}
