//! `relume status`: a server's recent jobs and textures, or one of them.

use super::*;

#[derive(clap::Args)]
pub(super) struct StatusArgs {
    /// Server base URL, e.g. http://127.0.0.1:8080
    #[arg(long, env = "RELUME_SERVER")]
    server: String,
    #[arg(long, env = "RELUME_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Print the server's JSON.
    #[arg(long)]
    json: bool,
    /// A job id or texture id (default: the recent jobs and textures).
    id: Option<String>,
}

pub(super) fn status(a: StatusArgs) -> Result<()> {
    Ok(
        tokio::runtime::Runtime::new()?.block_on(relume::client::status::command(
            &a.server,
            a.token,
            a.id.as_deref(),
            a.json,
        ))?,
    )
}
