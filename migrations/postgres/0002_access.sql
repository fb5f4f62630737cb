-- Access control (issue 20): a visibility per texture and scoped API tokens.
-- Existing textures stay public. The same schema as migrations/sqlite/0002.

ALTER TABLE textures ADD COLUMN visibility TEXT NOT NULL DEFAULT 'public'
    CHECK (visibility IN ('public', 'private'));

-- A token is kept only as the SHA-256 of its text (hex): the text is 256
-- random bits, shown once at creation (src/http/README.md, "Access").
CREATE TABLE tokens (
    id          TEXT PRIMARY KEY NOT NULL,
    name        TEXT NOT NULL,
    scope       TEXT NOT NULL CHECK (scope IN ('read', 'write', 'admin')),
    hash        TEXT NOT NULL,
    created_at  BIGINT NOT NULL,
    expires_at  BIGINT,
    revoked_at  BIGINT
);
CREATE UNIQUE INDEX tokens_by_hash ON tokens (hash);
