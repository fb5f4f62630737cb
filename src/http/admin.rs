//! What `relume token` and `relume share` do, on the database and signing
//! secret of a [`ServeConfig`] (the same ones `relume serve` uses), without a
//! running server.

use std::time::Duration;

use anyhow::{bail, Context};
use serde_json::Value;
use uuid::Uuid;

use super::{share, tokens, ServeConfig};
use crate::store::{now_ms, rfc3339, MetaStore, Scope, SqlMetaStore};

async fn open(config: &ServeConfig) -> anyhow::Result<SqlMetaStore> {
    SqlMetaStore::connect(&config.database_url(), 2)
        .await
        .context("opening the metadata database")
}

/// Creates a token of `scope` (`read`, `write` or `admin`); returns its JSON
/// with `token`, its text (shown this once).
pub async fn create_token(
    config: &ServeConfig,
    name: &str,
    scope: &str,
    ttl: Option<Duration>,
) -> anyhow::Result<Value> {
    let Some(scope) = Scope::parse(scope) else {
        bail!("scope '{scope}' is not read, write or admin");
    };
    let name = name.trim();
    if name.is_empty() || name.chars().count() > tokens::MAX_NAME {
        bail!("the name must be 1 to {} characters", tokens::MAX_NAME);
    }
    let meta = open(config).await?;
    let issued = tokens::issue(&meta, name, scope, ttl).await?;
    meta.close().await;
    let mut out = tokens::token_json(&issued.row);
    out["token"] = Value::String(issued.text);
    Ok(out)
}

/// Every token as JSON, newest first.
pub async fn list_tokens(config: &ServeConfig) -> anyhow::Result<Vec<Value>> {
    let meta = open(config).await?;
    let rows = meta.list_tokens().await?;
    meta.close().await;
    Ok(rows.iter().map(tokens::token_json).collect())
}

/// Revokes a token; false when there is no active token with this id.
pub async fn revoke_token(config: &ServeConfig, id: &str) -> anyhow::Result<bool> {
    let id = Uuid::parse_str(id.trim()).with_context(|| format!("'{id}' is not a token id"))?;
    let meta = open(config).await?;
    let done = meta.revoke_token(id, now_ms()).await?;
    meta.close().await;
    Ok(done)
}

/// A signed viewer link to texture `id` for `ttl`: (path and query, expiry as RFC 3339).
pub async fn share_link(config: &ServeConfig, id: &str, ttl: Duration) -> anyhow::Result<(String, String)> {
    let texture = Uuid::parse_str(id.trim()).with_context(|| format!("'{id}' is not a texture id"))?;
    if ttl.as_secs() == 0 || ttl.as_secs() > share::MAX_TTL_SECS {
        bail!("the lifetime must be 1 s to a year");
    }
    let meta = open(config).await?;
    let found = meta.texture(texture).await?;
    meta.close().await;
    if found.is_none() {
        bail!(
            "no texture '{texture}' in {}",
            crate::store::sql::redact(&config.database_url())
        );
    }
    let secret = share::load_secret(config)?;
    let (url, _, exp) = share::make_link(&secret, texture, ttl.as_secs());
    Ok((url, rfc3339(exp * 1000)))
}
