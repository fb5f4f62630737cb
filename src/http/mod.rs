//! The HTTP service, `relume serve` (axum): API v1 over the stores and the job
//! queue. Handlers are thin: they parse (`params`), call the job queue, the
//! stores or the renderer (`render`, on the bounded CPU pool `cpu`), and turn
//! errors into responses in one place (`error`). Routes, configuration and
//! limits are listed in `src/http/README.md`; `/openapi.json` documents them.
//!
//! Entry points: [`serve`] (what `main.rs` calls) and [`Server`] (start-up,
//! router and run separated, for tests).

pub mod admin;
pub mod auth;
pub mod cache;
mod caching;
pub mod config;
pub mod cpu;
pub mod error;
pub mod metrics;
pub mod openapi;
pub mod params;
pub mod rate;
pub mod render;
pub mod share;
pub mod source;
pub mod tokens;

mod iiif;
mod jobs_api;
mod normals;
mod ops;
mod raw_tiles;
mod relight;
mod relight_web;
mod textures;
mod tiles;
mod web;

use std::future::{Future, IntoFuture};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderName, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, patch, post, MethodRouter};
use axum::Router;
use tokio_util::sync::CancellationToken;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use uuid::Uuid;

pub use config::{CacheSizes, RelightLimits, ServeConfig};
pub use error::ApiError;
pub use textures::ARCHIVE_RECHECK;

use crate::archive::ArchiveIndex;
use crate::codec::image_out::OutputFormat;
use crate::codec::tile::GroupSet;
use crate::jobs::{self, JobContext, Workers};
use crate::relit::ladder::PlacedTile;
use crate::relit::{RelightPlan, SparePlanes, TileCore};
use crate::store::{BlobSource, BlobStore, MetaStore};
use cache::ByteLru;
use cpu::CpuPool;
use metrics::Metrics;
use render::LightKey;
use source::{Loading, StoredTile};

/// An opened texture archive: its index and a reader on its blob.
pub struct OpenArchive {
    pub texture: Uuid,
    /// The blob the index was read from (the texture row's `archive_key`).
    pub archive_key: String,
    pub index: ArchiveIndex,
    pub source: BlobSource,
    /// When the texture row was last found unchanged (`now_ms`): the entry is
    /// validated against the database again after `textures::ARCHIVE_RECHECK`.
    pub checked_at: std::sync::atomic::AtomicI64,
    /// A model-ladder texture's live relight web format (`type: "hsh"`): its
    /// planes' ranges over every tile, found on the first request
    /// (`relight_web::hsh_material`), kept as long as the archive is open.
    pub hsh_material: std::sync::OnceLock<Arc<crate::interchange::relight_web::Material>>,
}

/// Key of a compressed tile payload (with the plane groups kept).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TileKey {
    pub texture: Uuid,
    pub level: u32,
    pub x: u32,
    pub y: u32,
    pub groups: GroupSet,
}

/// Key of a decoded tile core.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DecodedKey {
    pub texture: Uuid,
    pub level: u32,
    pub x: u32,
    pub y: u32,
}

/// A decoded tile as the decoded cache holds it. A texture's tiles are all
/// of one kind (a biquadratic texture's cores, or a model-ladder texture's
/// tiles), so a key finds the kind its texture reads ([`source::TileKind`]).
#[derive(Clone)]
pub enum Decoded {
    /// A biquadratic tile's core (versions 1 and 2).
    Core(Arc<TileCore>),
    /// A model-ladder tile (version 3) with its border.
    Ladder(Arc<PlacedTile>),
}

/// Key of a relit response: everything that determines its bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct RelitKey {
    pub texture: Uuid,
    pub plan: RelightPlan,
    pub light: LightKey,
    /// `k.to_bits()`.
    pub k: u32,
    pub format: OutputFormat,
}

/// Key of a cached computed response.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ResponseKey {
    /// A relit image or tile.
    Relit(RelitKey),
    /// Plane image `image` of Deep Zoom tile `level`/`x`_`y` of a
    /// model-ladder texture's live relight web format (`relight_web`).
    WebPlane {
        texture: Uuid,
        level: u32,
        x: u32,
        y: u32,
        image: u8,
    },
}

impl ResponseKey {
    /// The texture the response is of.
    pub fn texture(&self) -> Uuid {
        match self {
            ResponseKey::Relit(k) => k.texture,
            ResponseKey::WebPlane { texture, .. } => *texture,
        }
    }
}

/// A response body with its strong ETag.
pub struct CachedBody {
    pub bytes: bytes::Bytes,
    pub etag: String,
}

/// The server's caches (`source` loads the tiles of the middle two).
pub struct Caches {
    pub index: ByteLru<Uuid, Arc<OpenArchive>>,
    /// Tile payloads: as stored (every group) and as served with some dropped.
    pub tiles: ByteLru<TileKey, Arc<StoredTile>>,
    /// Decoded tiles, as the evaluators read them: biquadratic cores and
    /// model-ladder tiles, under one byte budget.
    pub decoded: ByteLru<DecodedKey, Decoded>,
    /// Computed responses: relit images and tiles, and the live relight web
    /// format's plane images of a model-ladder texture.
    pub relit: ByteLru<ResponseKey, Arc<CachedBody>>,
    /// Tile decodes in flight (single flight).
    pub loading: Loading,
    /// Deep Zoom tiles of the live relight web format being projected now
    /// (single flight: the plane images of one tile are made together).
    pub web_tiles: relight_web::WebTiles,
    /// Touched buffers for the cores of tiles decoded for the first time.
    pub spares: Arc<SparePlanes>,
}

impl Caches {
    pub fn new(sizes: &CacheSizes) -> Caches {
        Caches {
            index: ByteLru::new("index", sizes.index_bytes),
            tiles: ByteLru::new("tiles", sizes.tile_bytes),
            decoded: ByteLru::new("decoded", sizes.decoded_bytes),
            relit: ByteLru::new("relit", sizes.relit_bytes),
            loading: Loading::default(),
            web_tiles: relight_web::WebTiles::default(),
            spares: Arc::new(SparePlanes::new(sizes.spare_bytes as usize)),
        }
    }

    /// Forgets everything of a texture (on delete).
    pub fn forget(&self, texture: Uuid) {
        self.index.remove_where(|k| *k == texture);
        self.tiles.remove_where(|k| k.texture == texture);
        self.decoded.remove_where(|k| k.texture == texture);
        self.relit.remove_where(|k| k.texture() == texture);
    }
}

/// What every handler sees.
pub struct AppState {
    pub config: ServeConfig,
    pub jobs: Arc<JobContext>,
    pub caches: Caches,
    pub cpu: CpuPool,
    pub metrics: Metrics,
    /// The signing secret and the visibility cache (`auth`).
    pub access: auth::Access,
    /// Cancelled on shutdown: ends event streams and running fits.
    pub shutdown: CancellationToken,
    /// Job event streams open now.
    pub streams: jobs_api::StreamCount,
    /// Per-client rate limits (`rate`), when configured.
    pub rate: Option<rate::Limiter>,
}

impl AppState {
    pub fn meta(&self) -> &Arc<dyn MetaStore> {
        &self.jobs.meta
    }
    pub fn blobs(&self) -> &Arc<dyn BlobStore> {
        &self.jobs.blobs
    }
}

/// A started server: stores open, recovery done, workers running.
pub struct Server {
    pub state: Arc<AppState>,
    workers: Option<Workers>,
    reaper: tokio::task::JoinHandle<()>,
}

impl Server {
    /// Opens the stores (running migrations), recovers jobs a crash left
    /// running, removes garbage blobs and starts the workers (unless
    /// `no_worker`).
    pub async fn start(config: ServeConfig) -> anyhow::Result<Server> {
        let ctx = jobs::open_queue(&config.jobs()).await?;
        let access = auth::Access::new(share::load_secret(&config)?);
        let shutdown = CancellationToken::new();
        let workers = (!config.no_worker).then(|| Workers::start(ctx.clone(), shutdown.child_token()));
        if !ctx.meta.is_embedded() {
            // Job changes of other processes (workers elsewhere) reach our streams.
            let forward = jobs::events::forward_postgres(config.database_url(), ctx.events.clone());
            let stop = shutdown.clone();
            tokio::spawn(async move {
                tokio::select! {
                    _ = forward => {}
                    _ = stop.cancelled() => {}
                }
            });
        }
        let reaper = tokio::spawn(jobs::reap(ctx.clone(), shutdown.clone()));
        let state = Arc::new(AppState {
            caches: Caches::new(&config.cache),
            cpu: CpuPool::new(config.cpu_threads, config.cpu_queue),
            metrics: Metrics::default(),
            access,
            jobs: ctx,
            streams: Default::default(),
            rate: config.rate_limit.map(rate::Limiter::new),
            config,
            shutdown,
        });
        auth::announce(&state).await;
        Ok(Server {
            state,
            workers,
            reaper,
        })
    }

    pub fn router(&self) -> Router {
        router(self.state.clone())
    }

    /// Serves on `listener` until `signal` completes, then stops accepting,
    /// finishes in-flight requests (up to the shutdown grace) and stops the
    /// workers (running fits go back to the queue).
    pub async fn run(
        self,
        listener: tokio::net::TcpListener,
        signal: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let token = self.state.shutdown.clone();
        let grace = self.state.config.shutdown_grace;
        let stop = token.clone();
        let app = self
            .router()
            .into_make_service_with_connect_info::<std::net::SocketAddr>();
        let serving = axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                signal.await;
                tracing::info!("shutting down: finishing in-flight requests");
                stop.cancel();
            })
            .into_future();
        let expired = async {
            token.cancelled().await;
            tokio::time::sleep(grace).await;
        };
        tokio::select! {
            r = serving => r.context("serving")?,
            _ = expired => tracing::warn!("shutdown grace expired; dropping open connections"),
        }
        self.stop().await;
        Ok(())
    }

    /// Stops the workers (running fits are released to the queue) and the reaper.
    pub async fn stop(self) {
        self.state.shutdown.cancel();
        if let Some(w) = self.workers {
            if tokio::time::timeout(self.state.config.shutdown_grace, w.shutdown())
                .await
                .is_err()
            {
                tracing::warn!("fits did not stop in time; they are re-queued at the next start");
            }
        }
        let _ = self.reaper.await;
    }
}

/// `relume serve`: runs until SIGTERM or Ctrl-C.
pub async fn serve(config: ServeConfig) -> anyhow::Result<()> {
    let bind = config.bind;
    let server = Server::start(config).await?;
    let listener = tokio::net::TcpListener::bind(bind)
        .await
        .with_context(|| format!("listening on {bind}"))?;
    let addr = listener.local_addr()?;
    tracing::info!(%addr, "relume serve listening: open http://{addr}/ in a browser");
    server.run(listener, shutdown_signal()).await
}

/// Completes on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

const X_REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");
pub(crate) const X_RELUME_LIGHT: HeaderName = HeaderName::from_static("x-relume-light");
pub(crate) const X_RELUME_LEVEL: HeaderName = HeaderName::from_static("x-relume-level");

/// Every route of the API: path, method and handler. [`router`] registers
/// exactly these, and [`route_table`] (checked against `/openapi.json` by the
/// tests) lists them, so a route cannot be added without being documented.
fn routes() -> Vec<(&'static str, Method, MethodRouter<Arc<AppState>>)> {
    vec![
        ("/v1/textures", Method::GET, get(textures::list)),
        ("/v1/textures", Method::POST, post(textures::upload)),
        ("/v1/textures/{id}", Method::GET, get(textures::get_one)),
        ("/v1/textures/{id}", Method::DELETE, delete(textures::delete)),
        ("/v1/textures/{id}", Method::PATCH, patch(textures::update)),
        ("/v1/textures/{id}/share", Method::POST, post(share::share)),
        ("/v1/textures/{id}/relight", Method::GET, get(relight::relight)),
        (
            "/v1/textures/{id}/lights.lp",
            Method::GET,
            get(textures::lights_lp),
        ),
        (
            "/v1/textures/{id}/tiles/{level}/{x}/{y}",
            Method::GET,
            get(tiles::tile),
        ),
        (
            "/v1/textures/{id}/tiles/{level}/{x}/{y}/{file}",
            Method::GET,
            get(tiles::relit_tile),
        ),
        // a static last segment wins over `{file}` above
        (
            "/v1/textures/{id}/tiles/{level}/{x}/{y}/raw",
            Method::GET,
            get(raw_tiles::raw_tile),
        ),
        (
            "/v1/textures/{id}/normals/{level}/{x}/{file}",
            Method::GET,
            get(normals::normal_tile),
        ),
        (
            "/v1/textures/{id}/relight/{file}",
            Method::GET,
            get(relight_web::descriptor),
        ),
        (
            "/v1/textures/{id}/relight/{dir}/{level}/{file}",
            Method::GET,
            get(relight_web::tile),
        ),
        ("/v1/jobs", Method::GET, get(jobs_api::list)),
        ("/v1/jobs/{id}", Method::GET, get(jobs_api::get_one)),
        ("/v1/jobs/{id}/events", Method::GET, get(jobs_api::events)),
        ("/v1/tokens", Method::GET, get(tokens::list)),
        ("/v1/tokens", Method::POST, post(tokens::create)),
        ("/v1/tokens/{id}", Method::DELETE, delete(tokens::revoke)),
        ("/healthz", Method::GET, get(ops::healthz)),
        ("/readyz", Method::GET, get(ops::readyz)),
        ("/metrics", Method::GET, get(ops::metrics)),
        ("/openapi.json", Method::GET, get(ops::openapi)),
        ("/iiif/3/{id}", Method::GET, get(iiif::redirect)),
        ("/iiif/3/{id}/info.json", Method::GET, get(iiif::info_json)),
        ("/iiif/3/{id}/manifest.json", Method::GET, get(iiif::manifest)),
        (
            "/iiif/3/{id}/{region}/{size}/{rotation}/{file}",
            Method::GET,
            get(iiif::image),
        ),
        ("/", Method::GET, get(web::home)),
        ("/view/{id}", Method::GET, get(web::viewer)),
        ("/web/{file}", Method::GET, get(web::file)),
    ]
}

/// The (path, method) pairs the router serves (HEAD aside, which axum adds to
/// every GET).
pub fn route_table() -> Vec<(&'static str, Method)> {
    routes()
        .into_iter()
        .map(|(path, method, _)| (path, method))
        .collect()
}

/// All routes with their middleware: the access check of `auth` (each route's
/// need, before its handler) inside the request metrics.
pub fn router(state: Arc<AppState>) -> Router {
    let api = routes()
        .into_iter()
        .fold(Router::new(), |r, (path, _, handler)| r.route(path, handler))
        .route_layer(middleware::from_fn_with_state(state.clone(), auth::guard))
        .route_layer(middleware::from_fn_with_state(state.clone(), track))
        .fallback(|| async { ApiError::not_found("no such route") })
        .method_not_allowed_fallback(|| async { ApiError::method_not_allowed() })
        .layer(middleware::from_fn_with_state(state.clone(), rate::limit))
        // Uploads enforce their own limit while streaming.
        .layer(axum::extract::DefaultBodyLimit::disable());

    let trace = TraceLayer::new_for_http()
        .make_span_with(|req: &Request| {
            let id = req
                .headers()
                .get(&X_REQUEST_ID)
                .and_then(|v| v.to_str().ok())
                .unwrap_or("-");
            tracing::info_span!("request", method = %req.method(), uri = %req.uri(), id = %id)
        })
        .on_request(())
        .on_response(
            DefaultOnResponse::new()
                .level(tracing::Level::INFO)
                .latency_unit(tower_http::LatencyUnit::Millis),
        );
    let mut app = api
        .layer(tower_http::catch_panic::CatchPanicLayer::custom(|_| {
            ApiError::internal("the request handler failed unexpectedly").into_response()
        }))
        .layer(middleware::from_fn(error::stamp_request_id))
        .layer(trace)
        .layer(PropagateRequestIdLayer::new(X_REQUEST_ID))
        .layer(SetRequestIdLayer::new(X_REQUEST_ID, MakeRequestUuid));
    if let Some(cors) = cors(&state.config.cors_origins) {
        app = app.layer(cors);
    }
    app.with_state(state)
}

fn cors(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([
                Method::GET,
                Method::POST,
                Method::PATCH,
                Method::DELETE,
                Method::OPTIONS,
            ])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE, header::IF_NONE_MATCH])
            .expose_headers([
                header::ETAG,
                header::RETRY_AFTER,
                header::LOCATION,
                X_RELUME_LIGHT,
                X_RELUME_LEVEL,
            ])
            .max_age(Duration::from_secs(3600)),
    )
}

/// Counts requests and latency by route.
async fn track(State(state): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let method = req.method().to_string();
    let started = Instant::now();
    let response = next.run(req).await;
    state.metrics.record(
        &route,
        &method,
        response.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    response
}
