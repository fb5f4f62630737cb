//! `relume token create|list|revoke`: scoped API tokens, on the database of
//! `relume serve` (same `--data` / `--database-url`).

use super::*;
use serve::BackendArgs;

#[derive(clap::Args)]
pub(super) struct TokenArgs {
    #[command(subcommand)]
    action: TokenAction,
}

#[derive(Subcommand)]
enum TokenAction {
    /// Create a token; prints its text once (keep it: only its hash is stored).
    Create {
        /// What the token is for (shown by `list`).
        #[arg(long)]
        name: String,
        /// read (private textures too), write (and upload, delete, share) or admin (and tokens).
        #[arg(long, value_parser = ["read", "write", "admin"])]
        scope: String,
        /// Lifetime: 3600, 90m, 12h, 30d, 2w (default: no expiry).
        #[arg(long, value_parser = relume::http::tokens::parse_ttl)]
        ttl: Option<std::time::Duration>,
        #[command(flatten)]
        backend: BackendArgs,
    },
    /// List the tokens (never their texts).
    List {
        #[command(flatten)]
        backend: BackendArgs,
    },
    /// Revoke a token by its id.
    Revoke {
        /// The token's id (from `list`).
        id: String,
        #[command(flatten)]
        backend: BackendArgs,
    },
}

pub(super) fn token(a: TokenArgs) -> Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    match a.action {
        TokenAction::Create {
            name,
            scope,
            ttl,
            backend,
        } => {
            let v = rt.block_on(relume::http::admin::create_token(
                &backend.config(),
                &name,
                &scope,
                ttl,
            ))?;
            eprintln!(
                "created token {} '{}' ({}, expires {}); it is shown only now:",
                v["id"].as_str().unwrap_or(""),
                name,
                scope,
                v["expires"].as_str().unwrap_or("never")
            );
            println!("{}", v["token"].as_str().unwrap_or(""));
        }
        TokenAction::List { backend } => {
            let rows = rt.block_on(relume::http::admin::list_tokens(&backend.config()))?;
            println!(
                "{:<36}  {:<6}  {:<8}  {:<24}  name",
                "id", "scope", "state", "expires"
            );
            for v in rows {
                let state = if v["revoked"].is_string() {
                    "revoked"
                } else if v["active"] == true {
                    "active"
                } else {
                    "expired"
                };
                println!(
                    "{:<36}  {:<6}  {:<8}  {:<24}  {}",
                    v["id"].as_str().unwrap_or(""),
                    v["scope"].as_str().unwrap_or(""),
                    state,
                    v["expires"].as_str().unwrap_or("never"),
                    v["name"].as_str().unwrap_or("")
                );
            }
        }
        TokenAction::Revoke { id, backend } => {
            if !rt.block_on(relume::http::admin::revoke_token(&backend.config(), &id))? {
                bail!("no active token '{id}'");
            }
            eprintln!("revoked token {id}");
        }
    }
    Ok(())
}
