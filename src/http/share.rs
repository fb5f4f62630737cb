//! Signed links to one texture: `?exp=UNIX&sig=…`, valid until `exp` for
//! every read of that texture (its manifest, tiles, relit images, lights; the
//! viewer page; the IIIF routes under `/iiif/3/{id}`), without a token.
//!
//! sig = base64url (no padding) of HMAC-SHA256(secret,
//! `GET\n/v1/textures/{id}\n{exp}\nread`): one signature covers the texture's
//! prefix, whatever path under it is requested. The secret is `RELUME_SECRET`,
//! else the file `<data>/secret` (32 random bytes, base64url, mode 0600),
//! written at the first start; replicas must share it (set `RELUME_SECRET` on
//! each, or share the data folder). Changing it invalidates every link.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use axum::extract::{Path as UrlPath, State};
use axum::http::Uri;
use axum::response::{IntoResponse, Response};
use axum::Json;
use base64::engine::general_purpose::URL_SAFE_NO_PAD;
use base64::Engine;
use hmac::{Hmac, Mac};
use serde_json::json;
use sha2::Sha256;
use uuid::Uuid;

use super::error::ApiError;
use super::params::{parse_id, QueryMap};
use super::{AppState, ServeConfig};
use crate::store::{now_ms, rfc3339};

/// The method and scope every link is signed for (links only read).
const METHOD: &str = "GET";
const SCOPE: &str = "read";
/// Name of the generated secret in the data folder.
pub const SECRET_FILE: &str = "secret";
/// Longest link lifetime: a year.
pub const MAX_TTL_SECS: u64 = 365 * 24 * 3600;
/// Link lifetime when the request names none: an hour.
pub const DEFAULT_TTL_SECS: u64 = 3600;

/// The path prefix a texture's links are signed for.
pub fn texture_prefix(texture: Uuid) -> String {
    format!("/v1/textures/{texture}")
}

/// base64url(HMAC-SHA256(secret, method \n path \n exp \n scope)).
pub fn signature(secret: &[u8], method: &str, path: &str, exp: i64, scope: &str) -> String {
    let mut mac = Hmac::<Sha256>::new_from_slice(secret).expect("HMAC takes keys of any length");
    mac.update(format!("{method}\n{path}\n{exp}\n{scope}").as_bytes());
    URL_SAFE_NO_PAD.encode(mac.finalize().into_bytes())
}

/// The query (`exp=…&sig=…`) of a link to `texture` valid until `exp` (Unix seconds).
pub fn link_query(secret: &[u8], texture: Uuid, exp: i64) -> String {
    let sig = signature(secret, METHOD, &texture_prefix(texture), exp, SCOPE);
    format!("exp={exp}&sig={sig}")
}

/// What a request's `exp`/`sig` say about `texture`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkCheck {
    /// No `sig` in the query.
    Absent,
    /// Signed for another texture, tampered with, or a path not of the texture.
    Invalid,
    /// Authentic but `exp` has passed.
    Expired,
    Valid,
}

/// True for the paths a link to `texture` covers: its prefix and below, its
/// viewer page, its IIIF routes.
fn covers(path: &str, texture: Uuid) -> bool {
    let under = |prefix: &str| path == prefix || path.starts_with(&format!("{prefix}/"));
    // a IIIF identifier is the texture id, or it followed by `;light=…`
    let iiif = format!("/iiif/3/{texture}");
    let iiif_covers = path.strip_prefix(&iiif).is_some_and(|rest| {
        rest.is_empty()
            || rest.starts_with('/')
            || rest.starts_with(';')
            || rest.to_ascii_lowercase().starts_with("%3b")
    });
    under(&texture_prefix(texture)) || path == format!("/view/{texture}") || iiif_covers
}

/// Checks the link in `uri` for `texture` at `now` (Unix seconds); the
/// signature is compared in constant time.
pub fn check_link(secret: &[u8], uri: &Uri, texture: Uuid, now: i64) -> LinkCheck {
    let q = QueryMap::parse(uri.query());
    let Some(sig) = q.get("sig") else {
        return LinkCheck::Absent;
    };
    let Some(exp) = q.get("exp").and_then(|e| e.parse::<i64>().ok()) else {
        return LinkCheck::Invalid;
    };
    if !covers(uri.path(), texture) {
        return LinkCheck::Invalid;
    }
    let expected = signature(secret, METHOD, &texture_prefix(texture), exp, SCOPE);
    if !super::auth::constant_time_eq(expected.as_bytes(), sig.as_bytes()) {
        return LinkCheck::Invalid;
    }
    if now > exp {
        LinkCheck::Expired
    } else {
        LinkCheck::Valid
    }
}

/// The signing secret of `config`: `RELUME_SECRET` (`config.secret`, at least
/// 16 bytes), else `<data>/secret`, created (mode 0600) when missing.
pub fn load_secret(config: &ServeConfig) -> anyhow::Result<Vec<u8>> {
    if let Some(s) = &config.secret {
        anyhow::ensure!(s.len() >= 16, "RELUME_SECRET must be at least 16 characters long");
        return Ok(s.as_bytes().to_vec());
    }
    secret_file(&config.data_dir.join(SECRET_FILE))
}

fn secret_file(path: &Path) -> anyhow::Result<Vec<u8>> {
    use anyhow::Context;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut random = [0u8; 32];
    rand::RngCore::fill_bytes(&mut rand::rngs::OsRng, &mut random);
    let text = URL_SAFE_NO_PAD.encode(random);
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    match options.open(path) {
        Ok(mut f) => {
            f.write_all(text.as_bytes())
                .and_then(|_| f.sync_all())
                .with_context(|| format!("writing {}", path.display()))?;
            tracing::info!(path = %path.display(), "generated the secret of signed links");
            Ok(text.into_bytes())
        }
        // Another process (or an earlier start) wrote it: use that one.
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let stored =
                std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let stored = stored.trim();
            anyhow::ensure!(stored.len() >= 16, "{} holds no usable secret", path.display());
            Ok(stored.as_bytes().to_vec())
        }
        Err(e) => Err(e).with_context(|| format!("creating {}", path.display())),
    }
}

/// A link to `texture` for `ttl_secs`: (viewer URL, query, expiry in Unix seconds).
pub fn make_link(secret: &[u8], texture: Uuid, ttl_secs: u64) -> (String, String, i64) {
    let exp = now_ms() / 1000 + ttl_secs.min(MAX_TTL_SECS) as i64;
    let query = link_query(secret, texture, exp);
    (format!("/view/{texture}?{query}"), query, exp)
}

/// `POST /v1/textures/{id}/share` `{"ttl_seconds": N}` (default an hour, at
/// most a year): `{"url": "/view/{id}?exp=…&sig=…", "query": "exp=…&sig=…",
/// "expires": RFC 3339}`.
pub async fn share(
    State(state): State<Arc<AppState>>,
    UrlPath(id): UrlPath<String>,
    body: axum::body::Body,
) -> Result<Response, ApiError> {
    let texture = parse_id("texture", &id)?;
    let v = super::tokens::small_json(body, r#"{"ttl_seconds": 3600}"#).await?;
    let ttl = match v.as_ref().map(|v| &v["ttl_seconds"]) {
        None | Some(serde_json::Value::Null) => DEFAULT_TTL_SECS,
        Some(t) => t
            .as_u64()
            .filter(|t| (1..=MAX_TTL_SECS).contains(t))
            .ok_or_else(|| {
                ApiError::bad_query(format!("ttl_seconds must be an integer in 1..={MAX_TTL_SECS}"))
            })?,
    };
    if state.meta().texture(texture).await?.is_none() {
        return Err(ApiError::not_found(format!("no texture '{texture}'")));
    }
    let (url, query, exp) = make_link(state.access.secret(), texture, ttl);
    Ok(Json(json!({"url": url, "query": query, "expires": rfc3339(exp * 1000)})).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uri(s: &str) -> Uri {
        s.parse().unwrap()
    }

    #[test]
    fn a_link_covers_its_texture_only_until_it_expires() {
        let key = b"0123456789abcdef0123";
        let (a, b) = (Uuid::from_u128(1), Uuid::from_u128(2));
        let q = link_query(key, a, 1000);
        for path in [
            format!("/v1/textures/{a}"),
            format!("/v1/textures/{a}/tiles/0/0/0/raw"),
            format!("/view/{a}"),
            format!("/iiif/3/{a}/full/max/0/default.jpg"),
            format!("/iiif/3/{a};light=135:30/info.json"),
            format!("/iiif/3/{a}%3Blight=0,0,1/full/max/0/default.png"),
        ] {
            assert_eq!(
                check_link(key, &uri(&format!("{path}?{q}")), a, 999),
                LinkCheck::Valid,
                "{path}"
            );
            assert_eq!(
                check_link(key, &uri(&format!("{path}?{q}")), a, 1001),
                LinkCheck::Expired
            );
        }
        // another texture, a look-alike path, tampering, another key
        assert_eq!(
            check_link(key, &uri(&format!("/v1/textures/{b}?{q}")), b, 0),
            LinkCheck::Invalid
        );
        assert_eq!(
            check_link(key, &uri(&format!("/v1/textures/{a}x?{q}")), a, 0),
            LinkCheck::Invalid
        );
        let later = q.replace("exp=1000", "exp=2000");
        assert_eq!(
            check_link(key, &uri(&format!("/view/{a}?{later}")), a, 0),
            LinkCheck::Invalid
        );
        assert_eq!(
            check_link(b"another key, long", &uri(&format!("/view/{a}?{q}")), a, 0),
            LinkCheck::Invalid
        );
        assert_eq!(
            check_link(key, &uri(&format!("/view/{a}")), a, 0),
            LinkCheck::Absent
        );
    }

    #[test]
    fn the_signature_is_the_documented_hmac() {
        // Python: base64.urlsafe_b64encode(hmac.new(b"key", b"GET\n/p\n5\nread", sha256).digest())
        assert_eq!(
            signature(b"key", "GET", "/p", 5, "read"),
            "abux7HfF8tpvRTmgQ6cB2wrLkDL7mSg2qyEBVkeY5Ow"
        );
    }

    #[test]
    fn the_generated_secret_is_kept_private_and_reused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(SECRET_FILE);
        let first = secret_file(&path).unwrap();
        assert_eq!(secret_file(&path).unwrap(), first);
        assert_eq!(first.len(), 43);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o600);
        }
    }
}
