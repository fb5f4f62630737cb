//! The `tokens` table: API tokens by the SHA-256 of their text
//! (`migrations/*/0002_access.sql`).

use super::*;

const TOKEN_COLUMNS: &str = "id, name, scope, hash, created_at, expires_at, revoked_at";

pub(super) async fn create(pool: &AnyPool, token: &TokenRow) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO tokens (id, name, scope, hash, created_at, expires_at, revoked_at) \
         VALUES ($1, $2, $3, $4, $5, $6, $7)",
    )
    .bind(token.id.to_string())
    .bind(token.name.clone())
    .bind(token.scope.as_str().to_string())
    .bind(token.hash.clone())
    .bind(token.created_at)
    .bind(token.expires_at)
    .bind(token.revoked_at)
    .execute(pool)
    .await?;
    Ok(())
}

pub(super) async fn by_hash(pool: &AnyPool, hash: &str) -> Result<Option<TokenRow>, StoreError> {
    let q = format!("SELECT {TOKEN_COLUMNS} FROM tokens WHERE hash = $1");
    let row = sqlx::query(&q)
        .bind(hash.to_string())
        .fetch_optional(pool)
        .await?;
    row.as_ref().map(token_of).transpose()
}

pub(super) async fn list(pool: &AnyPool) -> Result<Vec<TokenRow>, StoreError> {
    let q = format!("SELECT {TOKEN_COLUMNS} FROM tokens ORDER BY created_at DESC, id DESC");
    let rows = sqlx::query(&q).fetch_all(pool).await?;
    rows.iter().map(token_of).collect()
}

pub(super) async fn revoke(pool: &AnyPool, id: Uuid, now: i64) -> Result<bool, StoreError> {
    let done = sqlx::query("UPDATE tokens SET revoked_at = $1 WHERE id = $2 AND revoked_at IS NULL")
        .bind(now)
        .bind(id.to_string())
        .execute(pool)
        .await?;
    Ok(done.rows_affected() == 1)
}

pub(super) async fn any_active(pool: &AnyPool, now: i64) -> Result<bool, StoreError> {
    let row = sqlx::query(
        "SELECT COUNT(*) AS n FROM tokens WHERE revoked_at IS NULL AND (expires_at IS NULL OR expires_at > $1)",
    )
    .bind(now)
    .fetch_one(pool)
    .await?;
    Ok(row.try_get::<i64, _>("n")? > 0)
}
