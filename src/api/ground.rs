//! `POST /ground`: multipart in, boxes out. The handler only orchestrates — input → preprocess
//! (off the runtime) → batcher → decode — each stage owning its job.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::multipart::{Multipart, MultipartRejection};
use axum::extract::State;
use axum::Json;

use super::error::{ApiError, ErrorBody};
use super::schema::{BoxOut, GroundResponse, ImageSize, Timing};
use super::AppState;
use crate::batcher::ModelInput;
use crate::input::{self, InputError};
use crate::model::ScoredBox;

/// Ground a phrase in an image.
#[utoipa::path(
    post,
    path = "/ground",
    tag = "grounding",
    request_body(content = super::schema::GroundForm, content_type = "multipart/form-data",
        description = "An RGB frame (PNG or JPEG) and a phrase. Example: `curl -F image=@frame.png -F query=\"the red mug\" localhost:8080/ground`"),
    responses(
        (status = 200, description = "Boxes of the referred object(s), best first", body = GroundResponse),
        (status = 400, description = "Malformed request: not multipart, missing field, non-UTF-8 text", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token (when ZSG_API_KEY is set)", body = ErrorBody),
        (status = 413, description = "Body over ZSG_BODY_LIMIT or image over ZSG_MAX_PIXELS", body = ErrorBody),
        (status = 422, description = "Invalid input: not an image, empty or too long query, bad option", body = ErrorBody),
        (status = 429, description = "Queue full; see the Retry-After header", body = ErrorBody),
        (status = 503, description = "Model not ready (starting or shutting down)", body = ErrorBody),
        (status = 504, description = "No result within ZSG_REQUEST_TIMEOUT_MS", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub async fn ground(State(app): State<Arc<AppState>>, multipart: Result<Multipart, MultipartRejection>) -> Result<Json<GroundResponse>, ApiError> {
    let start = Instant::now();
    let result = run(&app, multipart, start).await;
    app.metrics.requests.with_label_values(&["ground", result.as_ref().map_or_else(|e| e.error_type(), |_| "ok")]).inc();
    app.metrics.total_seconds.observe(start.elapsed().as_secs_f64());
    result.map(Json)
}

async fn run(app: &Arc<AppState>, multipart: Result<Multipart, MultipartRejection>, start: Instant) -> Result<GroundResponse, ApiError> {
    if !app.ready.load(Ordering::Acquire) {
        return Err(ApiError::NotReady);
    }
    let deadline = start + Duration::from_millis(app.request_timeout_ms);
    let mp = multipart.map_err(|e| InputError::InvalidMultipart(e.body_text()))?;
    let form = input::form::read(mp, &app.limits).await?;
    let limits = app.limits;
    let pre = app.clone();
    let (image, query, form) = tokio::task::spawn_blocking(move || {
        let frame = input::image::decode_rgb(&form.image, limits.image_pixels)?;
        let prepared = pre.preprocessor.prepare(&frame.pixels, frame.width as usize, frame.height as usize, &form.query, form.clahe)?;
        Ok::<_, ApiError>((ImageSize { width: frame.width, height: frame.height }, prepared, form))
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))??;
    app.metrics.preprocess_seconds.observe(query.millis / 1e3);
    let preprocess_ms = query.millis;
    let done = app.batcher.infer(ModelInput { image: query.image, qvec: query.query.vectors }, deadline, app.request_timeout_ms).await?;
    let boxes = app.decoder.boxes(&done.output, form.top_k, form.min_score, image.width, image.height);
    Ok(GroundResponse {
        query: form.query,
        tokens: query.query.tokens,
        unknown_words: query.query.unknown,
        image,
        boxes: boxes.iter().map(box_out).collect(),
        model: app.model_name.clone(),
        batch_size: done.batch_size,
        timing_ms: Timing { preprocess: round(preprocess_ms), queue: round(done.queue_ms), inference: round(done.inference_ms), total: round(start.elapsed().as_secs_f64() * 1e3) },
    })
}

/// Rounds milliseconds to microseconds for readable JSON.
pub fn round(ms: f64) -> f64 {
    (ms * 1000.0).round() / 1000.0
}

/// Wire form of a scored box.
pub fn box_out(b: &ScoredBox) -> BoxOut {
    BoxOut { x1: b.xyxy[0], y1: b.xyxy[1], x2: b.xyxy[2], y2: b.xyxy[3], score: b.score }
}
