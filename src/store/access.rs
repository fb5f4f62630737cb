//! What the metadata store keeps for access control: a texture's
//! [`Visibility`] and API tokens ([`TokenRow`]) with their [`Scope`]. Only the
//! SHA-256 of a token's text is stored; checking a request's token is the HTTP
//! layer's job (`src/http/auth.rs`).

use serde::Serialize;
use uuid::Uuid;

use super::StoreError;

/// Who may read a texture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Visibility {
    /// Anyone (as every texture was before tokens existed).
    #[default]
    Public,
    /// Holders of a `read` token (or more) and of a signed link to it.
    Private,
}

impl Visibility {
    pub fn as_str(self) -> &'static str {
        match self {
            Visibility::Public => "public",
            Visibility::Private => "private",
        }
    }
    /// `public` or `private`; `None` for anything else.
    pub fn parse(s: &str) -> Option<Visibility> {
        match s {
            "public" => Some(Visibility::Public),
            "private" => Some(Visibility::Private),
            _ => None,
        }
    }
    pub(crate) fn from_column(s: &str) -> Result<Visibility, StoreError> {
        Visibility::parse(s).ok_or_else(|| StoreError::BadValue {
            column: "textures.visibility",
            value: s.to_string(),
        })
    }
}

/// What a token allows. Scopes nest: `read` < `write` < `admin`, and a token
/// may do everything a lower scope may.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    /// Read every texture, private ones included, and its jobs.
    Read,
    /// And upload, delete, change visibility, create signed links.
    Write,
    /// And manage tokens.
    Admin,
}

impl Scope {
    pub const ALL: [Scope; 3] = [Scope::Read, Scope::Write, Scope::Admin];
    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Write => "write",
            Scope::Admin => "admin",
        }
    }
    /// `read`, `write` or `admin`; `None` for anything else.
    pub fn parse(s: &str) -> Option<Scope> {
        match s {
            "read" => Some(Scope::Read),
            "write" => Some(Scope::Write),
            "admin" => Some(Scope::Admin),
            _ => None,
        }
    }
    pub(crate) fn from_column(s: &str) -> Result<Scope, StoreError> {
        Scope::parse(s).ok_or_else(|| StoreError::BadValue {
            column: "tokens.scope",
            value: s.to_string(),
        })
    }
}

/// One stored token (never its text).
#[derive(Clone, Debug, PartialEq)]
pub struct TokenRow {
    pub id: Uuid,
    pub name: String,
    pub scope: Scope,
    /// Lower-case hex SHA-256 of the token's text.
    pub hash: String,
    pub created_at: i64,
    /// Unix milliseconds after which the token is refused; `None`: never.
    pub expires_at: Option<i64>,
    /// When it was revoked; a revoked token is refused.
    pub revoked_at: Option<i64>,
}

impl TokenRow {
    /// Neither revoked nor expired at `now` (Unix milliseconds).
    pub fn is_active(&self, now: i64) -> bool {
        self.revoked_at.is_none() && self.expires_at.is_none_or(|e| now < e)
    }
}
