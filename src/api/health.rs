//! Liveness, readiness, the `/info` echo of model and limits, and Prometheus `/metrics`.

use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::IntoResponse;
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use super::error::ErrorBody;
use super::schema::Status;
use super::AppState;
use crate::batcher::BatchConfig;
use crate::input::Limits;

/// The process is alive.
#[utoipa::path(get, path = "/healthz", tag = "operations", responses((status = 200, body = Status)))]
pub(crate) async fn healthz() -> Json<Status> {
    Json(Status { status: "ok".into(), store: None })
}

/// The model is loaded and warmed, the server is not shutting down, and, on a replica of a
/// fleet, it has read the shared store since it started (after that it stays ready while the
/// store is away, answering from what it holds, and says how it stands in `store`).
#[utoipa::path(get, path = "/readyz", tag = "operations", responses((status = 200, body = Status), (status = 503, body = NotReady)))]
pub(crate) async fn readyz(State(app): State<Arc<AppState>>) -> impl IntoResponse {
    let store = app.fleet.as_ref().map(|f| f.following());
    match store {
        _ if !app.is_ready() => super::error::ApiError::NotReady.into_response(),
        Some(f) if !f.caught_up => {
            let e = super::error::ApiError::CatchingUp(f.error.clone().unwrap_or_else(|| "reading it now".into()));
            (e.status(), Json(NotReady { error: e.body(), store: Some(f) })).into_response()
        }
        store => (StatusCode::OK, Json(Status { status: "ready".into(), store })).into_response(),
    }
}

/// Why a server is not ready: the error, and on a replica of a fleet how it stands with the
/// shared store (its state, the last change applied, what failed).
#[derive(Serialize, ToSchema)]
pub(crate) struct NotReady {
    /// The error, in the shape of every error.
    #[serde(flatten)]
    pub error: ErrorBody,
    /// On a replica that has not read the shared store yet: how it stands with it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub store: Option<crate::fleet::Following>,
}

/// The model half of `/info`: the bundle serving now.
#[derive(Clone, Serialize, ToSchema)]
pub(crate) struct ModelInfo {
    /// The bundle's version, `name@hash` (its files' SHA-256): what every answer's `model` says.
    pub model: String,
    /// The manifest's name.
    pub model_name: String,
    /// Bundle directory.
    pub model_dir: String,
    /// Model input size [width, height].
    pub input_size: [usize; 2],
    /// Whether CLAHE is applied by default.
    pub clahe: bool,
    /// Word vectors in the bundle.
    pub vocabulary: usize,
    /// Maximum query length in tokens.
    pub max_query_tokens: usize,
    /// Anchors per image.
    pub anchors: usize,
    /// The ONNX graph's precision: "int8" (quantized) or "fp32".
    pub precision: String,
    /// The composed route for photographs, if the bundle has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub composed: Option<ComposedInfo>,
    /// Training provenance from the manifest.
    #[schema(value_type = Object)]
    pub provenance: serde_json::Value,
}

/// What `/info` says of the composed route.
#[derive(Clone, Serialize, ToSchema)]
pub(crate) struct ComposedInfo {
    /// The detector's square input side.
    pub detector_size: usize,
    /// Whether a frame gate sends rendered scenes to the ZSG network (else the route takes every
    /// phrase whose noun it can map, on any frame).
    pub gate: bool,
    /// The confidence under which a composed answer is "not found".
    pub min_confidence: f32,
    /// How many of a frame's strongest boxes the ImageNet classifier names, for nouns no COCO
    /// class names (0: the bundle has no classifier).
    pub classified_boxes: usize,
}

impl From<&crate::models::BundleInfo> for ModelInfo {
    fn from(b: &crate::models::BundleInfo) -> Self {
        let m = &b.manifest;
        Self {
            model: b.version.clone(),
            model_name: m.name.clone(),
            model_dir: b.dir.display().to_string(),
            input_size: [m.image.width, m.image.height],
            clahe: m.clahe.enabled,
            vocabulary: b.vocabulary,
            max_query_tokens: m.words.max_query_len,
            anchors: m.anchor_count(),
            precision: m.precision().to_string(),
            composed: m.composed.as_ref().map(|c| ComposedInfo {
                detector_size: c.detector_size,
                gate: c.gate.is_some(),
                min_confidence: c.confidence.min_confidence,
                classified_boxes: c.classifier.as_ref().map_or(0, |k| k.boxes),
            }),
            provenance: m.provenance.clone(),
        }
    }
}

/// What `/info` reports.
#[derive(Serialize, ToSchema)]
pub(crate) struct Info {
    /// Server version.
    pub version: String,
    /// The model.
    #[serde(flatten)]
    pub model: ModelInfo,
    /// The version it replaced (what `POST /model/rollback` goes back to), if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub previous_model: Option<String>,
    /// Upload limits.
    pub limits: Limits,
    /// Batching knobs.
    pub batching: BatchConfig,
    /// WebSocket limits.
    pub websocket: super::ws::WsConfig,
    /// Request deadline in milliseconds.
    pub request_timeout_ms: u64,
    /// How the administration routes are guarded: `key` (ZSG_ADMIN_KEY), `open` (loopback
    /// without an admin key: as open as grounding) or `off` (beyond loopback without one: 403).
    pub administration: super::access::Administration,
}

/// Model and limits in force.
#[utoipa::path(get, path = "/info", tag = "operations", responses((status = 200, body = Info)))]
pub(crate) async fn info(State(app): State<Arc<AppState>>) -> Json<Info> {
    Json(Info {
        version: env!("CARGO_PKG_VERSION").into(),
        model: ModelInfo::from(&app.models.current()),
        previous_model: app.models.previous().map(|p| p.version),
        limits: app.limits,
        batching: app.grounder.model().current().batcher.config(),
        websocket: app.ws,
        request_timeout_ms: app.grounder.timeout().as_millis() as u64,
        administration: app.access.administration(),
    })
}

/// Prometheus metrics.
#[utoipa::path(get, path = "/metrics", tag = "operations", responses((status = 200, description = "Prometheus text format", content_type = "text/plain")))]
pub(crate) async fn metrics(State(app): State<Arc<AppState>>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], app.metrics.render())
}
