-- relume metadata, PostgreSQL flavour: the same tables as migrations/sqlite,
-- with PostgreSQL types. Times are Unix milliseconds (BIGINT).

CREATE TABLE textures (
    id            TEXT PRIMARY KEY NOT NULL,
    name          TEXT,
    state         TEXT NOT NULL CHECK (state IN ('pending', 'ready', 'failed')),
    source_sha256 TEXT NOT NULL,
    fit_key       TEXT NOT NULL,
    archive_key   TEXT,
    archive_bytes BIGINT,
    manifest      TEXT,
    created_at    BIGINT NOT NULL,
    updated_at    BIGINT NOT NULL
);
CREATE UNIQUE INDEX textures_by_source ON textures (source_sha256, fit_key);

CREATE TABLE jobs (
    id            TEXT PRIMARY KEY NOT NULL,
    texture_id    TEXT NOT NULL REFERENCES textures (id) ON DELETE CASCADE,
    state         TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed')),
    progress      DOUBLE PRECISION NOT NULL DEFAULT 0,
    stage         TEXT NOT NULL,
    error_code    TEXT,
    error_message TEXT,
    fit_options   TEXT NOT NULL,
    capture_key   TEXT NOT NULL,
    attempts      BIGINT NOT NULL DEFAULT 0,
    claimed_by    TEXT,
    heartbeat_at  BIGINT,
    created_at    BIGINT NOT NULL,
    updated_at    BIGINT NOT NULL,
    finished_at   BIGINT
);
CREATE INDEX jobs_queue ON jobs (state, created_at);
CREATE INDEX jobs_by_texture ON jobs (texture_id);
