//! Requests to API v1 with bounded retries: connection failures, timeouts and
//! answers 429/502/503/504 are retried with exponential backoff (at least the
//! server's `Retry-After`), at most [`RetryPolicy::attempts`] times in all;
//! other answers are final. Every answer is read with a size cap (the server
//! is not trusted either). A job is followed by its event stream (SSE), and
//! by polling when the stream breaks off.

use std::time::Duration;

use reqwest::{RequestBuilder, Response, StatusCode};
use serde_json::Value;

use super::sse;
use super::ClientError;

/// How transient failures are retried.
#[derive(Clone, Debug, PartialEq)]
pub struct RetryPolicy {
    /// Attempts in all (1 = no retry).
    pub attempts: u32,
    /// Wait before the second attempt; doubled for each further one.
    pub first_delay: Duration,
    /// Longest wait (also caps a server's `Retry-After`).
    pub max_delay: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            attempts: 5,
            first_delay: Duration::from_millis(500),
            max_delay: Duration::from_secs(30),
        }
    }
}

impl RetryPolicy {
    /// The wait after failed attempt `attempt` (1-based): the backoff, or the
    /// server's `Retry-After` when longer, capped at `max_delay`.
    pub fn delay(&self, attempt: u32, retry_after: Option<Duration>) -> Duration {
        let backoff = self
            .first_delay
            .saturating_mul(1u32 << attempt.saturating_sub(1).min(20));
        backoff.max(retry_after.unwrap_or_default()).min(self.max_delay)
    }
}

/// Statuses worth another attempt.
pub fn transient_status(status: StatusCode) -> bool {
    matches!(status.as_u16(), 429 | 502 | 503 | 504)
}

/// Failures of the connection (not of the server's judgement).
fn transient_error(e: &reqwest::Error) -> bool {
    e.is_connect() || e.is_timeout() || e.is_request() || e.is_body()
}

/// A `Retry-After` in seconds (the HTTP-date form is not used by relume).
fn retry_after(response: &Response) -> Option<Duration> {
    response
        .headers()
        .get(reqwest::header::RETRY_AFTER)?
        .to_str()
        .ok()?
        .trim()
        .parse::<u64>()
        .ok()
        .map(Duration::from_secs)
}

/// Largest JSON answer read.
const MAX_JSON: usize = 16 << 20;
/// Largest error body read.
const MAX_ERROR: usize = 64 << 10;

/// Reads at most `max` bytes of the body (more is an error).
async fn read_capped(url: &str, mut response: Response, max: usize) -> Result<Vec<u8>, ClientError> {
    let mut out = Vec::new();
    while let Some(chunk) = response.chunk().await.map_err(|source| ClientError::Http {
        url: url.to_string(),
        source,
    })? {
        if out.len() + chunk.len() > max {
            return Err(ClientError::Protocol(format!(
                "the answer of {url} is longer than {max} bytes"
            )));
        }
        out.extend_from_slice(&chunk);
    }
    Ok(out)
}

/// The server's error answer as [`ClientError::Server`].
async fn server_error(url: &str, response: Response) -> ClientError {
    let status = response.status().as_u16();
    let body = read_capped(url, response, MAX_ERROR).await.unwrap_or_default();
    let parsed: Option<Value> = serde_json::from_slice(&body).ok();
    let field = |name: &str| {
        parsed
            .as_ref()
            .and_then(|v| v["error"][name].as_str())
            .map(str::to_string)
    };
    ClientError::Server {
        status,
        code: field("code").unwrap_or_else(|| format!("http_{status}")),
        message: field("message")
            .unwrap_or_else(|| String::from_utf8_lossy(&body).chars().take(500).collect()),
    }
}

/// True for a job JSON in a final state.
pub fn is_final(job: &Value) -> bool {
    matches!(job["state"].as_str(), Some("succeeded" | "failed"))
}

/// A connection to one server.
#[derive(Clone, Debug)]
pub struct Api {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
    pub retry: RetryPolicy,
    /// Interval of job polling when the event stream is not available.
    pub poll: Duration,
}

impl Api {
    /// `server` is the base URL, e.g. `http://127.0.0.1:8080` (a path prefix is kept).
    pub fn new(server: &str, token: Option<String>, retry: RetryPolicy) -> Result<Api, ClientError> {
        let bad = |reason: &str| ClientError::BadServerUrl {
            url: server.to_string(),
            reason: reason.to_string(),
        };
        let url = url::Url::parse(server.trim()).map_err(|e| bad(&e.to_string()))?;
        if !matches!(url.scheme(), "http" | "https") || url.host().is_none() {
            return Err(bad("use http://HOST[:PORT] or https://…"));
        }
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            .user_agent(concat!("relume/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|source| ClientError::Http {
                url: server.to_string(),
                source,
            })?;
        Ok(Api {
            http,
            base: url.as_str().trim_end_matches('/').to_string(),
            token: token.filter(|t| !t.is_empty()),
            retry,
            poll: Duration::from_millis(500),
        })
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub fn http(&self) -> &reqwest::Client {
        &self.http
    }

    fn authorise(&self, req: RequestBuilder) -> RequestBuilder {
        match &self.token {
            Some(t) => req.bearer_auth(t),
            None => req,
        }
    }

    /// Sends the request `make` builds (once per attempt) until it succeeds,
    /// fails for good, or the attempts are used up. `on_retry` hears of each
    /// retry (the failure and the wait).
    pub async fn send(
        &self,
        url: &str,
        mut make: impl FnMut() -> Result<RequestBuilder, ClientError>,
        mut on_retry: impl FnMut(&str, Duration),
    ) -> Result<Response, ClientError> {
        let attempts = self.retry.attempts.max(1);
        for attempt in 1..=attempts {
            let last = attempt == attempts;
            match self.authorise(make()?).send().await {
                Ok(r) if r.status().is_success() => return Ok(r),
                Ok(r) if transient_status(r.status()) && !last => {
                    let wait = self.retry.delay(attempt, retry_after(&r));
                    on_retry(&format!("server answered {}", r.status()), wait);
                    tokio::time::sleep(wait).await;
                }
                Ok(r) => return Err(server_error(url, r).await),
                Err(e) if transient_error(&e) && !last => {
                    let wait = self.retry.delay(attempt, None);
                    on_retry(&e.to_string(), wait);
                    tokio::time::sleep(wait).await;
                }
                Err(source) => {
                    return Err(ClientError::Http {
                        url: url.to_string(),
                        source,
                    })
                }
            }
        }
        unreachable!("the last attempt returns")
    }

    /// GET `path` (with query) as JSON, with retries.
    pub async fn get_json(&self, path: &str) -> Result<Value, ClientError> {
        let url = self.url(path);
        let response = self.send(&url, || Ok(self.http.get(&url)), |_, _| {}).await?;
        let body = read_capped(&url, response, MAX_JSON).await?;
        serde_json::from_slice(&body)
            .map_err(|e| ClientError::Protocol(format!("{url} did not answer JSON: {e}")))
    }

    /// Reads a successful answer as JSON.
    pub async fn json_of(&self, url: &str, response: Response) -> Result<Value, ClientError> {
        let body = read_capped(url, response, MAX_JSON).await?;
        serde_json::from_slice(&body)
            .map_err(|e| ClientError::Protocol(format!("{url} did not answer JSON: {e}")))
    }

    /// Follows a job until it ends: its event stream, then polling if the
    /// stream breaks off. `on_update` sees every state (job JSON).
    pub async fn follow_job(
        &self,
        id: &str,
        mut on_update: impl FnMut(&Value),
    ) -> Result<Value, ClientError> {
        match self.job_events(id, &mut on_update).await {
            Ok(Some(done)) => return Ok(done),
            Err(e @ ClientError::Server { status: 404, .. }) => return Err(e),
            Ok(None) | Err(_) => {}
        }
        loop {
            let job = self.get_json(&format!("/v1/jobs/{id}")).await?;
            on_update(&job);
            if is_final(&job) {
                return Ok(job);
            }
            tokio::time::sleep(self.poll).await;
        }
    }

    /// The job's event stream until its final state (`Some`), or `None` when
    /// the stream ends before it.
    async fn job_events(
        &self,
        id: &str,
        on_update: &mut impl FnMut(&Value),
    ) -> Result<Option<Value>, ClientError> {
        let url = self.url(&format!("/v1/jobs/{id}/events"));
        let mut response = self
            .send(
                &url,
                || Ok(self.http.get(&url).header("accept", "text/event-stream")),
                |_, _| {},
            )
            .await?;
        let mut parser = sse::Parser::default();
        while let Some(chunk) = response.chunk().await.map_err(|source| ClientError::Http {
            url: url.clone(),
            source,
        })? {
            for event in parser.push(&chunk).map_err(ClientError::Protocol)? {
                match event.event.as_str() {
                    "job" => {
                        let job: Value = serde_json::from_str(&event.data)
                            .map_err(|e| ClientError::Protocol(format!("job event: {e}")))?;
                        on_update(&job);
                        if is_final(&job) {
                            return Ok(Some(job));
                        }
                    }
                    "error" => {
                        let v: Value = serde_json::from_str(&event.data).unwrap_or(Value::Null);
                        return Err(ClientError::Server {
                            status: 404,
                            code: v["error"]["code"].as_str().unwrap_or("not_found").to_string(),
                            message: v["error"]["message"].as_str().unwrap_or("").to_string(),
                        });
                    }
                    _ => {}
                }
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_honours_retry_after_and_is_capped() {
        let p = RetryPolicy {
            attempts: 5,
            first_delay: Duration::from_millis(100),
            max_delay: Duration::from_secs(2),
        };
        let ms = |d: Duration| d.as_millis();
        assert_eq!(
            [1, 2, 3, 4, 6, 40].map(|a| ms(p.delay(a, None))),
            [100, 200, 400, 800, 2000, 2000]
        );
        assert_eq!(ms(p.delay(1, Some(Duration::from_secs(1)))), 1000);
        assert_eq!(ms(p.delay(4, Some(Duration::from_millis(10)))), 800);
        assert_eq!(ms(p.delay(1, Some(Duration::from_secs(60)))), 2000);
    }

    #[test]
    fn transient_statuses() {
        for s in [429, 502, 503, 504] {
            assert!(transient_status(StatusCode::from_u16(s).unwrap()), "{s}");
        }
        for s in [400, 401, 404, 409, 413, 422, 500] {
            assert!(!transient_status(StatusCode::from_u16(s).unwrap()), "{s}");
        }
    }

    #[test]
    fn server_urls() {
        let ok = Api::new("http://127.0.0.1:8080/", None, RetryPolicy::default()).unwrap();
        assert_eq!(ok.url("/v1/jobs"), "http://127.0.0.1:8080/v1/jobs");
        let prefixed = Api::new(
            "https://example.org/relume",
            Some(String::new()),
            RetryPolicy::default(),
        )
        .unwrap();
        assert_eq!(prefixed.url("/healthz"), "https://example.org/relume/healthz");
        assert!(prefixed.token.is_none(), "an empty token is no token");
        for bad in ["127.0.0.1:8080", "ftp://x", "not a url", "http://"] {
            assert!(
                matches!(
                    Api::new(bad, None, RetryPolicy::default()),
                    Err(ClientError::BadServerUrl { .. })
                ),
                "{bad}"
            );
        }
    }

    /// A one-shot HTTP server on a socket answering each connection with the
    /// next canned response.
    async fn canned(responses: Vec<&'static str>) -> (String, tokio::task::JoinHandle<usize>) {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let task = tokio::spawn(async move {
            let mut served = 0;
            for r in responses {
                let (mut sock, _) = listener.accept().await.unwrap();
                let mut buf = vec![0u8; 4096];
                let _ = sock.read(&mut buf).await;
                sock.write_all(r.as_bytes()).await.unwrap();
                sock.shutdown().await.unwrap();
                served += 1;
            }
            served
        });
        (format!("http://{addr}"), task)
    }

    fn quick() -> RetryPolicy {
        RetryPolicy {
            attempts: 3,
            first_delay: Duration::from_millis(1),
            max_delay: Duration::from_millis(5),
        }
    }

    #[tokio::test]
    async fn retries_503_then_succeeds() {
        let (base, server) = canned(vec![
            "HTTP/1.1 503 Service Unavailable\r\nretry-after: 0\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
            "HTTP/1.1 502 Bad Gateway\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
            "HTTP/1.1 200 OK\r\ncontent-type: application/json\r\ncontent-length: 8\r\nconnection: close\r\n\r\n{\"a\":1}\n",
        ])
        .await;
        let api = Api::new(&base, None, quick()).unwrap();
        let v = api.get_json("/x").await.unwrap();
        assert_eq!(v, serde_json::json!({"a": 1}));
        assert_eq!(server.await.unwrap(), 3);
    }

    #[tokio::test]
    async fn gives_up_after_the_attempts_and_keeps_final_errors() {
        let (base, server) = canned(vec![
            "HTTP/1.1 503 Service Unavailable\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
            "HTTP/1.1 503 Service Unavailable\r\ncontent-length: 0\r\nconnection: close\r\n\r\n",
            "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\ncontent-length: 55\r\nconnection: close\r\n\r\n{\"error\":{\"code\":\"overloaded\",\"message\":\"busy, later\"}}",
        ])
        .await;
        let api = Api::new(&base, None, quick()).unwrap();
        match api.get_json("/x").await {
            Err(ClientError::Server {
                status,
                code,
                message,
            }) => {
                assert_eq!(
                    (status, code.as_str(), message.as_str()),
                    (503, "overloaded", "busy, later")
                )
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(server.await.unwrap(), 3);

        let (base, server) = canned(vec![
            "HTTP/1.1 422 Unprocessable Entity\r\ncontent-type: application/json\r\ncontent-length: 48\r\nconnection: close\r\n\r\n{\"error\":{\"code\":\"no_lp_file\",\"message\":\"no\"}}\n\n",
        ])
        .await;
        let api = Api::new(&base, None, quick()).unwrap();
        let e = api.get_json("/x").await.unwrap_err();
        assert_eq!(
            (e.code(), e.message()),
            ("no_lp_file".to_string(), "no".to_string())
        );
        assert_eq!(server.await.unwrap(), 1, "a 422 is not retried");
    }

    #[tokio::test]
    async fn connection_failures_are_retried_then_reported() {
        // A port nobody listens on.
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let api = Api::new(&format!("http://127.0.0.1:{port}"), None, quick()).unwrap();
        let mut retries = 0;
        let url = api.url("/healthz");
        let r = api
            .send(&url, || Ok(api.http().get(&url)), |_, _| retries += 1)
            .await;
        assert!(matches!(r, Err(ClientError::Http { .. })));
        assert_eq!(retries, 2);
        assert_eq!(r.unwrap_err().code(), "connection_failed");
    }
}
