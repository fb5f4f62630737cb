//! The web pages: the home page at `GET /`, the viewer at `GET /view/{id}`,
//! and their scripts and style at `GET /web/{file}`. The files live in the
//! repository's `web/` folder and are compiled into the binary, so a fresh
//! `relume serve` needs nothing beside it. Each answer carries a strong ETag
//! (a hash of its bytes, computed once) and `Cache-Control: no-cache`: the
//! browser keeps the files and revalidates them, getting a 304 until the
//! binary changes. For work on the pages, `RELUME_WEB_DIR=web relume serve`
//! reads the same files from that folder at each request instead.

use std::sync::OnceLock;

use axum::extract::Path;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::caching::{etag_of, not_modified};
use super::error::ApiError;

/// One embedded file: its name under `/web/`, media type and bytes.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    bytes: &'static [u8],
}

macro_rules! asset {
    ($name:literal, $type:expr) => {
        Asset {
            name: $name,
            content_type: $type,
            bytes: include_bytes!(concat!("../../web/", $name)),
        }
    };
}

const JS: &str = "text/javascript; charset=utf-8";

/// Every file of `web/`.
static ASSETS: &[Asset] = &[
    asset!("index.html", "text/html; charset=utf-8"),
    asset!("viewer.html", "text/html; charset=utf-8"),
    asset!("style.css", "text/css; charset=utf-8"),
    asset!("home.js", JS),
    asset!("api.js", JS),
    asset!("viewer.js", JS),
    asset!("view_state.js", JS),
    asset!("tiles.js", JS),
    asset!("gl.js", JS),
    asset!("light.js", JS),
    asset!("ladder.js", JS),
    asset!("fallback.js", JS),
];

/// The ETags of [`ASSETS`], in the same order.
fn etags() -> &'static [String] {
    static ETAGS: OnceLock<Vec<String>> = OnceLock::new();
    ETAGS.get_or_init(|| ASSETS.iter().map(|a| etag_of(a.bytes)).collect())
}

/// The answer for one embedded file: 200 with its bytes, or 304.
fn serve(name: &str, headers: &HeaderMap) -> Response {
    let Some(i) = ASSETS.iter().position(|a| a.name == name) else {
        return ApiError::not_found(format!("no web file '{name}'")).into_response();
    };
    let asset = &ASSETS[i];
    // only names of the table are read from the folder, so no other file is reachable
    let from_dir = std::env::var_os("RELUME_WEB_DIR")
        .and_then(|d| std::fs::read(std::path::Path::new(&d).join(asset.name)).ok());
    let etag = match &from_dir {
        Some(bytes) => etag_of(bytes),
        None => etags()[i].clone(),
    };
    let etag = &etag;
    let mut response = if not_modified(headers, etag) {
        StatusCode::NOT_MODIFIED.into_response()
    } else {
        let mut r = match from_dir {
            Some(bytes) => bytes.into_response(),
            None => asset.bytes.into_response(),
        };
        r.headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(asset.content_type));
        r
    };
    let h = response.headers_mut();
    if let Ok(v) = HeaderValue::from_str(etag) {
        h.insert(header::ETAG, v);
    }
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    response
}

/// `GET /`: the home page.
pub async fn home(headers: HeaderMap) -> Response {
    serve("index.html", &headers)
}

/// `GET /view/{id}`: the viewer page (the same page for every id; its
/// script reads the id from the address and shows the texture's error, if
/// any).
pub async fn viewer(Path(_id): Path<String>, headers: HeaderMap) -> Response {
    serve("viewer.html", &headers)
}

/// `GET /web/{file}`.
pub async fn file(Path(name): Path<String>, headers: HeaderMap) -> Response {
    serve(&name, &headers)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_asset_has_a_distinct_name_and_a_hash_etag() {
        for (i, a) in ASSETS.iter().enumerate() {
            assert!(!a.bytes.is_empty(), "{}", a.name);
            assert!(ASSETS[..i].iter().all(|b| b.name != a.name), "{}", a.name);
            assert_eq!(etags()[i], etag_of(a.bytes));
        }
    }

    #[test]
    fn pages_answer_304_to_their_etag_and_404_to_unknown_files() {
        let r = serve("style.css", &HeaderMap::new());
        assert_eq!(r.status(), StatusCode::OK);
        assert_eq!(r.headers()[header::CACHE_CONTROL], "no-cache");
        let tag = r.headers()[header::ETAG].clone();
        let mut h = HeaderMap::new();
        h.insert(header::IF_NONE_MATCH, tag);
        assert_eq!(serve("style.css", &h).status(), StatusCode::NOT_MODIFIED);
        assert_eq!(
            serve("../Cargo.toml", &HeaderMap::new()).status(),
            StatusCode::NOT_FOUND
        );
    }
}
