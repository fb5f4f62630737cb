//! `relume status`: the recent jobs and textures of a server, or one job or
//! texture by id (a job id is tried first, then a texture id).

use serde_json::{json, Value};

use super::api::{Api, RetryPolicy};
use super::ClientError;

/// How many recent jobs and textures are shown.
pub const RECENT: u32 = 20;

fn s(v: &Value) -> String {
    match v {
        Value::String(t) => t.clone(),
        Value::Null => "-".into(),
        other => other.to_string(),
    }
}

fn job_line(j: &Value) -> String {
    let error = j["error"]["code"]
        .as_str()
        .map(|c| format!(" {c}: {}", j["error"]["message"].as_str().unwrap_or("")))
        .unwrap_or_default();
    format!(
        "{}  {:<9} {:>4.0}%  {:<12} texture {}  {}{error}",
        s(&j["id"]),
        s(&j["state"]),
        j["progress"].as_f64().unwrap_or(0.0) * 100.0,
        s(&j["stage"]),
        s(&j["texture_id"]),
        s(&j["created"]),
    )
}

fn texture_line(t: &Value) -> String {
    let size = match (t["width"].as_u64(), t["height"].as_u64()) {
        (Some(w), Some(h)) => format!("{w}×{h}"),
        _ => "-".into(),
    };
    format!(
        "{}  {:<7} {:>11}  {}  {}",
        s(&t["id"]),
        s(&t["state"]),
        size,
        s(&t["created"]),
        t["name"].as_str().unwrap_or("")
    )
}

/// What the command prints: the text, or with `json` the JSON.
pub async fn report(api: &Api, id: Option<&str>, json: bool) -> Result<String, ClientError> {
    let Some(id) = id.map(str::trim) else {
        let jobs = api.get_json(&format!("/v1/jobs?limit={RECENT}")).await?;
        let textures = api.get_json(&format!("/v1/textures?limit={RECENT}")).await?;
        if json {
            return Ok(json!({"jobs": jobs["jobs"], "textures": textures["textures"]}).to_string());
        }
        let mut out = String::from("jobs (newest first):\n");
        for j in jobs["jobs"].as_array().into_iter().flatten() {
            out.push_str(&format!("  {}\n", job_line(j)));
        }
        out.push_str("textures (newest first):\n");
        for t in textures["textures"].as_array().into_iter().flatten() {
            out.push_str(&format!("  {}\n", texture_line(t)));
        }
        return Ok(out.trim_end().to_string());
    };
    match api.get_json(&format!("/v1/jobs/{id}")).await {
        Ok(job) => {
            return Ok(if json {
                job.to_string()
            } else {
                format!("job {}", job_line(&job))
            })
        }
        Err(ClientError::Server { status: 404, .. }) => {}
        Err(e) => return Err(e),
    }
    match api.get_json(&format!("/v1/textures/{id}")).await {
        Ok(t) => {
            if json {
                return Ok(t.to_string());
            }
            let rmse = t["fit"]["training_rmse"]
                .as_f64()
                .map(|r| format!(", training RMSE {r:.3}"))
                .unwrap_or_default();
            Ok(format!(
                "texture {}  {}  {}×{}, {} levels, {}-bit, tile {}{rmse}, {} bytes  {}",
                s(&t["id"]),
                s(&t["state"]),
                s(&t["width"]),
                s(&t["height"]),
                t["levels"].as_array().map_or(0, Vec::len),
                s(&t["bits"]),
                s(&t["tile_size"]),
                s(&t["archive_bytes"]),
                t["name"].as_str().unwrap_or("")
            ))
        }
        // Not ready or failed: the server's message says which job and why.
        Err(ClientError::Server {
            status: 409,
            code,
            message,
        }) => Ok(if json {
            json!({"id": id, "error": {"code": code, "message": message}}).to_string()
        } else {
            format!("texture {id}: {code}: {message}")
        }),
        Err(ClientError::Server { status: 404, .. }) => Err(ClientError::Server {
            status: 404,
            code: "not_found".into(),
            message: format!("no job or texture '{id}'"),
        }),
        Err(e) => Err(e),
    }
}

/// The command.
pub async fn command(
    server: &str,
    token: Option<String>,
    id: Option<&str>,
    json: bool,
) -> Result<(), ClientError> {
    let api = Api::new(server, token, RetryPolicy::default())?;
    println!("{}", report(&api, id, json).await?);
    Ok(())
}
