//! The HTTP API: routes, shared state, who may call which (`access`), CORS, and the docs.

pub(crate) mod access;
pub(crate) mod capture;
pub(crate) mod demo;
mod drain;
pub(crate) mod error;
mod finetune;
pub(crate) mod ground;
pub(crate) mod health;
mod model;
mod multipart;
pub mod openapi;
pub(crate) mod roots;
pub mod schema;
pub(crate) mod ws;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{header, HeaderValue, Method};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{delete, get, post};
use axum::Router;
use tower_http::cors::{AllowOrigin, CorsLayer};
use utoipa::OpenApi;
use utoipa_swagger_ui::SwaggerUi;

use crate::grounding::Grounder;
use crate::input::Limits;
use crate::metrics::Metrics;
use error::ApiError;

/// Everything a request handler may use.
pub struct AppState {
    /// False until warm-up has run a real inference.
    pub ready: Arc<AtomicBool>,
    /// True from shutdown on: `/readyz` then says 503 so that balancers send no more, while a
    /// request already on an accepted connection is still answered, not refused.
    pub draining: Arc<AtomicBool>,
    /// The grounding core every inference route calls.
    pub grounder: Arc<Grounder>,
    /// Metrics sink.
    pub metrics: Arc<Metrics>,
    /// Upload limits.
    pub limits: Limits,
    /// The fine-tuning job slot.
    pub jobs: Arc<crate::finetune::Jobs>,
    /// The fine-tuning samples recorded through `/captures` and the stream: in their directory,
    /// or in the fleet's store.
    pub captures: crate::fleet::CaptureSet,
    /// This replica's fleet, when the service runs as several sharing one store.
    pub fleet: Option<Arc<crate::fleet::Fleet>>,
    /// The bytes request bodies being read may hold at once (reserved before reading).
    pub uploads: crate::grounding::MemoryBudget,
    /// The bundles in service: the serving one's version and files, swaps and rollback.
    pub models: Arc<crate::models::Models>,
    /// Who may ground and who may administer.
    pub(crate) access: access::Access,
    /// Where the bundles `/model/reload` may name live.
    pub(crate) bundle_roots: roots::Roots,
    /// Where the datasets `/finetune` may name as its holdout live.
    pub(crate) dataset_roots: roots::Roots,
    /// WebSocket limits.
    pub ws: ws::WsConfig,
    /// One permit per open stream.
    pub ws_slots: Arc<tokio::sync::Semaphore>,
    /// Told when the server shuts down, so open streams can close cleanly.
    pub shutdown: tokio::sync::broadcast::Sender<()>,
}

impl AppState {
    /// Warmed up, not shutting down, and the inference worker healthy: ready for new traffic.
    pub fn is_ready(&self) -> bool {
        self.can_answer() && !self.draining.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Warmed up and the inference worker healthy: a request that has arrived can be answered
    /// (while draining too).
    pub fn can_answer(&self) -> bool {
        self.ready.load(std::sync::atomic::Ordering::Acquire) && self.grounder.model().current().batcher.healthy()
    }
}

/// A route's guard: the request may go on when its key allows `role` (see [`access`]).
async fn require(app: Arc<AppState>, role: access::Role, req: Request, next: Next) -> Response {
    if let Err(e) = app.access.check(role, req.headers()) {
        // Counted under the route asked for: "ground", or "ws" for a refused stream upgrade.
        let route = req.extensions().get::<MatchedPath>().map_or(req.uri().path(), MatchedPath::as_str).trim_start_matches('/').to_string();
        let outcome = if matches!(e, ApiError::Unauthorized) { "unauthorized" } else { "forbidden" };
        app.metrics.requests.with_label_values(&[&route, outcome]).inc();
        return e.into_response();
    }
    next.run(req).await
}

async fn require_grounding(State(app): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    require(app, access::Role::Grounding, req, next).await
}

async fn require_administration(State(app): State<Arc<AppState>>, req: Request, next: Next) -> Response {
    require(app, access::Role::Administration, req, next).await
}

/// Wraps the request's body so that an early refusal still reads it (see [`drain`]): to twice
/// the body limit, so that a body over the limit gets its 413 too, and within the request's
/// deadline.
async fn drain_refused(State(app): State<Arc<AppState>>, req: Request) -> Request {
    let (most, within) = (app.limits.body_bytes.saturating_mul(2), app.grounder.timeout());
    req.map(|body| axum::body::Body::new(drain::Draining::new(body, most, within)))
}

/// CORS from `ZSG_CORS_ORIGINS`: empty = closed (no CORS headers), `*` = any origin.
fn cors(origins: &[String]) -> Option<CorsLayer> {
    // An empty ZSG_CORS_ORIGINS parses as one empty entry: closed too.
    let origins: Vec<&String> = origins.iter().filter(|o| !o.trim().is_empty()).collect();
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o.as_str() == "*") { AllowOrigin::any() } else { AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok())) };
    Some(CorsLayer::new().allow_origin(allow).allow_methods([Method::GET, Method::POST]).allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE]))
}

async fn not_found() -> ApiError {
    ApiError::NotFound
}

/// A known route asked with a method it does not take (axum adds the `Allow` header).
async fn method_not_allowed(method: Method) -> ApiError {
    ApiError::MethodNotAllowed(method.to_string())
}

/// The whole router.
pub fn router(state: Arc<AppState>, cors_origins: &[String]) -> Router {
    let grounding = || middleware::from_fn_with_state(state.clone(), require_grounding);
    let administration = || middleware::from_fn_with_state(state.clone(), require_administration);
    let inference = Router::new()
        .route("/ground", post(ground::ground).route_layer(grounding()))
        .route("/ws", get(ws::upgrade).route_layer(grounding()))
        .route("/captures", post(capture::add).route_layer(administration()).merge(get(capture::list).route_layer(grounding())))
        .route("/captures/{id}", get(capture::get_one).route_layer(grounding()).merge(delete(capture::delete).route_layer(administration())))
        .route("/captures/{id}/image", get(capture::image).route_layer(grounding()))
        .route("/finetune", post(finetune::start).get(finetune::status).delete(finetune::cancel).route_layer(administration()))
        .route("/model/reload", post(model::reload).route_layer(administration()))
        .route("/model/rollback", post(model::rollback).route_layer(administration()))
        .layer(DefaultBodyLimit::max(state.limits.body_bytes))
        .layer(middleware::map_request_with_state(state.clone(), drain_refused));
    let mut app = Router::new()
        .merge(inference)
        .route("/", get(demo::index))
        .route("/static/{file}", get(demo::asset))
        .route("/samples", get(demo::samples))
        .route("/samples/{id}/{file}", get(demo::sample_file))
        .route("/healthz", get(health::healthz))
        .route("/readyz", get(health::readyz))
        .route("/info", get(health::info))
        .route("/metrics", get(health::metrics))
        .route("/openapi.json", get(|| async { ([(header::CONTENT_TYPE, "application/json")], openapi::json()) }))
        .merge(SwaggerUi::new("/docs").url("/docs/openapi.json", openapi::ApiDoc::openapi()))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .with_state(state);
    if let Some(c) = cors(cors_origins) {
        app = app.layer(c);
    }
    // Failures are logged where they are mapped (api::error); the trace layer only records spans.
    app.layer(tower_http::trace::TraceLayer::new_for_http().on_failure(()))
}
