-- relume metadata, SQLite flavour (the embedded default). Times are Unix
-- milliseconds (INTEGER) so that the same queries run on PostgreSQL (BIGINT).

CREATE TABLE textures (
    id            TEXT PRIMARY KEY NOT NULL,
    name          TEXT,
    state         TEXT NOT NULL CHECK (state IN ('pending', 'ready', 'failed')),
    -- SHA-256 of the uploaded capture archive and the canonical fit options:
    -- together they identify a texture, so a repeated upload fits nothing.
    source_sha256 TEXT NOT NULL,
    fit_key       TEXT NOT NULL,
    archive_key   TEXT,
    archive_bytes INTEGER,
    manifest      TEXT,
    created_at    INTEGER NOT NULL,
    updated_at    INTEGER NOT NULL
);
CREATE UNIQUE INDEX textures_by_source ON textures (source_sha256, fit_key);

CREATE TABLE jobs (
    id            TEXT PRIMARY KEY NOT NULL,
    texture_id    TEXT NOT NULL REFERENCES textures (id) ON DELETE CASCADE,
    state         TEXT NOT NULL CHECK (state IN ('queued', 'running', 'succeeded', 'failed')),
    progress      REAL NOT NULL DEFAULT 0,
    stage         TEXT NOT NULL,
    error_code    TEXT,
    error_message TEXT,
    fit_options   TEXT NOT NULL,
    capture_key   TEXT NOT NULL,
    -- Claims, for a queue shared by several workers or processes (a worker
    -- that stops heartbeating loses its claim).
    attempts      INTEGER NOT NULL DEFAULT 0,
    claimed_by    TEXT,
    heartbeat_at  INTEGER,
    created_at    INTEGER NOT NULL,
    updated_at    INTEGER NOT NULL,
    finished_at   INTEGER
);
CREATE INDEX jobs_queue ON jobs (state, created_at);
CREATE INDEX jobs_by_texture ON jobs (texture_id);
