//! `/captures`: record a frame with its phrase and the right box as a fine-tuning sample, list,
//! fetch and delete them. The handlers check the upload (a readable frame, boxes inside it, a
//! 16-bit depth PNG registered to it) and hand it to the capture set (`crate::capture`), whose
//! disk work runs off the async runtime.

use std::sync::Arc;

use axum::extract::multipart::{Multipart, MultipartRejection};
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::AppState;
use crate::capture::{CaptureLimits, NewCapture};
use crate::dataset::Sample;
use crate::input::{self, options as check, InputError};

/// A captured sample as the API shows it (the record in `samples.jsonl`).
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize, ToSchema)]
pub(crate) struct CapturedSample {
    /// Its id (`cap-` and a number).
    pub id: String,
    /// The phrase.
    pub query: String,
    /// The right boxes `[x1, y1, x2, y2]` in pixels; empty when the phrase names nothing there.
    pub boxes: Vec<[f32; 4]>,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// The frame's path in the capture directory.
    pub image: String,
    /// The depth frame's path, when depth was sent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
    /// On the answer to a new capture: the noun its object was taught under, so that the next
    /// frame finds it (bundles with a prototype bank; absent where nothing was taught).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub taught: Option<String>,
}

impl From<&Sample> for CapturedSample {
    fn from(s: &Sample) -> Self {
        Self { id: s.id.clone(), query: s.query.clone(), boxes: s.boxes.clone(), width: s.width, height: s.height, image: s.image.clone(), depth: s.depth.clone(), taught: None }
    }
}

/// Stores a capture and teaches the prototype bank each of its boxes at once: a capture is a
/// correction, and the next frame should already know it (on a fleet, every replica's next
/// frame). The examples are made first and stored with the capture in one step; a capture whose
/// examples could not be made is stored untaught (it still serves fine-tuning), and says so.
pub(crate) async fn record(app: &AppState, frame: &crate::frame::RgbFrame, new: NewCapture, sent_by: &str) -> Result<CapturedSample, ApiError> {
    let examples = app.grounder.examples(frame, &new.query, &new.boxes).await.unwrap_or_else(|e| {
        tracing::warn!(error = %e, "the capture will be stored but not taught");
        Vec::new()
    });
    let (sample, examples) = app.captures.add(new, examples, sent_by).await?;
    let mut out = CapturedSample::from(&sample);
    out.taught = examples.first().map(|e| e.noun.clone());
    if let Err(e) = app.grounder.remember(examples) {
        tracing::warn!(capture = %sample.id, error = %e, "the capture was stored but not taught here");
        out.taught = None;
    }
    Ok(out)
}

/// Who sent a request, as the capture records it: the client's own name and, behind a balancer,
/// the address it forwards.
pub(crate) fn sender(headers: &HeaderMap) -> String {
    let get = |h: &str| headers.get(h).and_then(|v| v.to_str().ok()).map(str::to_string);
    match (get("user-agent"), get("x-forwarded-for")) {
        (Some(a), Some(f)) => format!("{a} from {f}"),
        (a, f) => a.or(f).unwrap_or_else(|| "unknown".into()),
    }
}

/// The capture set.
#[derive(Serialize, ToSchema)]
pub(crate) struct CaptureList {
    /// Where the set is kept: the dataset directory (`ZSG_CAPTURE_DIR`), or on a fleet the
    /// shared store (`postgres://host:port/database`).
    pub dir: String,
    /// Samples held.
    pub count: usize,
    /// Bytes their frames take.
    pub bytes: u64,
    /// What the set may hold.
    pub limits: CaptureLimits,
    /// Every sample, oldest first.
    pub samples: Vec<CapturedSample>,
}

/// Record a fine-tuning sample: a frame, its phrase and the right box(es).
#[utoipa::path(
    post,
    path = "/captures",
    tag = "few-shot",
    request_body(content = CaptureFormDoc, content_type = "multipart/form-data",
        description = "The frame (PNG or JPEG), the phrase, and the right boxes as JSON. Example: `curl -F image=@frame.png -F query=\"the blue screwdriver\" -F 'boxes=[[212,140,301,188]]' localhost:8080/captures`"),
    responses(
        (status = 201, description = "Stored; the sample as recorded", body = CapturedSample),
        (status = 400, description = "Malformed form", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
        (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
        (status = 409, description = "The capture set is at its limit (ZSG_CAPTURE_MAX_SAMPLES, ZSG_CAPTURE_MAX_MIB)", body = ErrorBody),
        (status = 413, description = "Body or frame over its limit", body = ErrorBody),
        (status = 422, description = "Unreadable frame, boxes outside it, depth that is not a registered 16-bit PNG, bad query", body = ErrorBody),
        (status = 503, description = "The capture directory cannot be written, or the fleet's shared store is away", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub(crate) async fn add(State(app): State<Arc<AppState>>, headers: HeaderMap, multipart: Result<Multipart, MultipartRejection>) -> Result<(StatusCode, Json<CapturedSample>), ApiError> {
    let (frame, new) = checked_capture(&app, multipart).await?;
    Ok((StatusCode::CREATED, Json(record(&app, &frame, new, &sender(&headers)).await?)))
}

/// The upload read and checked: its frame decoded, and the capture to store.
async fn checked_capture(app: &Arc<AppState>, multipart: Result<Multipart, MultipartRejection>) -> Result<(crate::frame::RgbFrame, NewCapture), ApiError> {
    let mp = multipart.map_err(|e| InputError::InvalidMultipart(e.body_text()))?;
    let form = input::form::read_capture(mp, &app.limits).await?;
    let limits = app.limits;
    // Decoded once to be sure the stored files are readable frames of the size recorded.
    let checked = app
        .grounder
        .cpu()
        .run(move || -> Result<(crate::frame::RgbFrame, NewCapture), InputError> {
            let (frame, depth) = input::frames(&form.image, form.depth.as_deref(), form.depth_scale, form.intrinsics, &limits)?;
            check::boxes_within(&form.boxes, frame.width, frame.height)?;
            if form.depth.as_deref().is_some_and(input::depth::is_tiff) {
                return Err(InputError::InvalidDepth("captures keep depth as a 16-bit PNG (the dataset format's); send it as one".into()));
            }
            let rgb_ext = if form.image.starts_with(&[0xFF, 0xD8]) { "jpg" } else { "png" };
            let (width, height) = (frame.width, frame.height);
            Ok((
                frame,
                NewCapture {
                    rgb: form.image.to_vec(),
                    rgb_ext,
                    depth_png: form.depth.map(|d| d.to_vec()),
                    depth_scale: form.depth_scale.unwrap_or(1000.0),
                    // Given intrinsics as they read this frame (scaled when given for another size).
                    intrinsics: form.intrinsics.and(depth.map(|(_, k)| k)),
                    width,
                    height,
                    query: form.query,
                    boxes: form.boxes,
                },
            ))
        })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    Ok(checked)
}

/// List the captured samples.
#[utoipa::path(get, path = "/captures", tag = "few-shot", responses(
    (status = 200, body = CaptureList),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 503, description = "The capture directory cannot be read, or the fleet's shared store is away", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn list(State(app): State<Arc<AppState>>) -> Result<Json<CaptureList>, ApiError> {
    let limits = app.captures.limits();
    let dir = app.captures.place();
    let (samples, bytes) = app.captures.list().await?;
    Ok(Json(CaptureList { dir, count: samples.len(), bytes, limits, samples: samples.iter().map(CapturedSample::from).collect() }))
}

/// One captured sample.
#[utoipa::path(get, path = "/captures/{id}", tag = "few-shot", params(("id" = String, Path, description = "The sample's id")), responses(
    (status = 200, body = CapturedSample),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 404, description = "No such sample", body = ErrorBody),
    (status = 503, description = "The fleet's shared store is away", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn get_one(State(app): State<Arc<AppState>>, id: Result<Path<String>, PathRejection>) -> Result<Json<CapturedSample>, ApiError> {
    let Path(id) = id.map_err(|_| ApiError::NotFound)?;
    Ok(Json(CapturedSample::from(&app.captures.get(id).await?)))
}

/// A captured sample's frame, as stored (for thumbnails).
#[utoipa::path(get, path = "/captures/{id}/image", tag = "few-shot", params(("id" = String, Path, description = "The sample's id")), responses(
    (status = 200, description = "The frame (PNG or JPEG)", content_type = "image/*"),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 404, description = "No such sample", body = ErrorBody),
    (status = 503, description = "The capture directory cannot be read, or the fleet's shared store is away", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn image(State(app): State<Arc<AppState>>, id: Result<Path<String>, PathRejection>) -> Result<Response, ApiError> {
    let Path(id) = id.map_err(|_| ApiError::NotFound)?;
    let (bytes, sample) = app.captures.image(id).await?;
    let kind = if sample.image.ends_with(".jpg") { "image/jpeg" } else { "image/png" };
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, kind)], bytes).into_response())
}

/// Delete a captured sample (its record and files).
#[utoipa::path(delete, path = "/captures/{id}", tag = "few-shot", params(("id" = String, Path, description = "The sample's id")), responses(
    (status = 204, description = "Deleted"),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
    (status = 404, description = "No such sample", body = ErrorBody),
    (status = 503, description = "The capture directory cannot be written, or the fleet's shared store is away", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn delete(State(app): State<Arc<AppState>>, id: Result<Path<String>, PathRejection>) -> Result<StatusCode, ApiError> {
    let Path(id) = id.map_err(|_| ApiError::NotFound)?;
    let gone = id.clone();
    app.captures.delete(id).await?;
    // What it taught goes with it (on a fleet, every replica forgets it as it follows the store).
    app.grounder.forget(&gone)?;
    Ok(StatusCode::NO_CONTENT)
}

/// The `POST /captures` form (documentation only).
#[derive(ToSchema, serde::Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub(crate) struct CaptureFormDoc {
    /// PNG or JPEG frame.
    #[schema(value_type = String, format = Binary)]
    pub image: Vec<u8>,
    /// The phrase that names the object in the boxes.
    #[schema(min_length = 1, max_length = 1000, pattern = r"\S")]
    pub query: String,
    /// The right boxes as JSON: a list of `[x1, y1, x2, y2]` in pixels (x2, y2 exclusive), or `[]`
    /// when the phrase names nothing in the frame; one box may also be sent bare, `[x1, y1, x2, y2]`.
    pub boxes: String,
    /// Registered depth as a 16-bit PNG (millimetres unless depth_scale says otherwise).
    #[schema(value_type = Option<String>, format = Binary)]
    pub depth: Option<Vec<u8>>,
    /// Depth units per metre (default 1000).
    #[schema(exclusive_minimum = 0.0)]
    pub depth_scale: Option<f32>,
    /// Focal length x of the depth frame (give fx, fy, cx, cy together).
    #[schema(exclusive_minimum = 0.0)]
    pub fx: Option<f32>,
    /// Focal length y.
    #[schema(exclusive_minimum = 0.0)]
    pub fy: Option<f32>,
    /// Principal point x.
    pub cx: Option<f32>,
    /// Principal point y.
    pub cy: Option<f32>,
    /// ROS CameraInfo as JSON with `K` (or `k`); instead of fx, fy, cx, cy.
    pub camera_info: Option<String>,
}
