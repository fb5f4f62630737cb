//! `relume share ID --ttl 1h`: a signed viewer link to one texture (works in
//! a browser with no token until it expires), made with the database and the
//! signing secret of `relume serve` (same `--data`, `RELUME_SECRET`).

use super::*;
use serve::BackendArgs;

#[derive(clap::Args)]
pub(super) struct ShareArgs {
    /// The texture's id.
    id: String,
    /// Lifetime: 3600, 90m, 12h, 30d (default 1h, at most a year).
    #[arg(long, default_value = "1h", value_parser = relume::http::tokens::parse_ttl)]
    ttl: std::time::Duration,
    /// The server's address to put in front of the link, e.g. https://relume.example.org.
    #[arg(long, default_value = "")]
    base: String,
    #[command(flatten)]
    backend: BackendArgs,
}

pub(super) fn share(a: ShareArgs) -> Result<()> {
    let config = a.backend.config();
    let (path, expires) =
        tokio::runtime::Runtime::new()?.block_on(relume::http::admin::share_link(&config, &a.id, a.ttl))?;
    eprintln!("valid until {expires}");
    println!("{}{path}", a.base.trim_end_matches('/'));
    Ok(())
}
