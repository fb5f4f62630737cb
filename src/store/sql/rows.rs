//! Decoding result rows into [`TextureRow`], [`JobRow`] and [`TokenRow`].

use super::*;

fn uuid_of(column: &'static str, text: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(text).map_err(|_| StoreError::BadValue {
        column,
        value: text.to_string(),
    })
}

pub(super) fn texture_of(row: &AnyRow) -> Result<TextureRow, StoreError> {
    Ok(TextureRow {
        id: uuid_of("textures.id", &row.try_get::<String, _>("id")?)?,
        name: row.try_get("name")?,
        state: TextureState::parse(&row.try_get::<String, _>("state")?)?,
        source_sha256: row.try_get("source_sha256")?,
        fit_key: row.try_get("fit_key")?,
        archive_key: row.try_get("archive_key")?,
        archive_bytes: row
            .try_get::<Option<i64>, _>("archive_bytes")?
            .map(|b| b.max(0) as u64),
        manifest: row.try_get("manifest")?,
        visibility: Visibility::from_column(&row.try_get::<String, _>("visibility")?)?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
    })
}

pub(super) fn job_of(row: &AnyRow) -> Result<JobRow, StoreError> {
    Ok(JobRow {
        id: uuid_of("jobs.id", &row.try_get::<String, _>("id")?)?,
        texture_id: uuid_of("jobs.texture_id", &row.try_get::<String, _>("texture_id")?)?,
        state: JobState::parse(&row.try_get::<String, _>("state")?)?,
        progress: row.try_get("progress")?,
        stage: row.try_get("stage")?,
        error_code: row.try_get("error_code")?,
        error_message: row.try_get("error_message")?,
        fit_options: row.try_get("fit_options")?,
        capture_key: row.try_get("capture_key")?,
        attempts: row.try_get::<i64, _>("attempts")?.clamp(0, u32::MAX as i64) as u32,
        claimed_by: row.try_get("claimed_by")?,
        heartbeat_at: row.try_get("heartbeat_at")?,
        created_at: row.try_get("created_at")?,
        updated_at: row.try_get("updated_at")?,
        finished_at: row.try_get("finished_at")?,
    })
}

pub(super) fn token_of(row: &AnyRow) -> Result<TokenRow, StoreError> {
    Ok(TokenRow {
        id: uuid_of("tokens.id", &row.try_get::<String, _>("id")?)?,
        name: row.try_get("name")?,
        scope: Scope::from_column(&row.try_get::<String, _>("scope")?)?,
        hash: row.try_get("hash")?,
        created_at: row.try_get("created_at")?,
        expires_at: row.try_get("expires_at")?,
        revoked_at: row.try_get("revoked_at")?,
    })
}
