//! `POST /ground`: multipart in, boxes (and with depth, point clouds) out. The handler only
//! orchestrates — input → preprocess (off the runtime) → batcher → decode → geometry — each
//! stage owning its job.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::multipart::{Multipart, MultipartRejection};
use axum::extract::rejection::QueryRejection;
use axum::extract::{Query, State};
use axum::http::{header, HeaderMap};
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::error::{ApiError, ErrorBody};
use super::multipart;
use super::schema::{GroundAnswers, GroundParams, GroundReply, GroundResponse};
use super::AppState;
use crate::batcher::BatchError;
use crate::geometry::ply::{self, PlyFormat};
use crate::grounding::Options;
use crate::input::{self, InputError};

/// Ground a phrase in an image.
#[utoipa::path(
    post,
    path = "/ground",
    tag = "grounding",
    params(GroundParams),
    request_body(content = super::schema::GroundForm, content_type = "multipart/form-data",
        description = "An RGB frame (PNG or JPEG), a phrase, and optionally its registered depth frame. Example: `curl -F image=@frame.png -F query=\"the red mug\" localhost:8080/ground`; with `?format=ply` and a depth field the answer is the best box's point cloud as PLY."),
    responses(
        (status = 200, description = "Boxes of the referred object(s), best first (with `query` sent several times, `{\"answers\": [...]}`, one per phrase); or, with format=ply, a PLY point cloud (application/x-ply); or, with format=multipart, both: a `multipart/mixed` body whose first part is this JSON (application/json) and whose second, when the box has a cloud, its binary PLY (application/x-ply, with an `X-Zsg-Points` header)", content(
            (GroundReply = "application/json"),
            (Vec<u8> = "application/x-ply"),
            (Vec<u8> = "multipart/mixed"),
        )),
        (status = 400, description = "Malformed request: not multipart, missing field, non-UTF-8 text", body = ErrorBody),
        (status = 401, description = "Missing or wrong bearer token (when ZSG_API_KEY is set)", body = ErrorBody),
        (status = 413, description = "Body over ZSG_BODY_LIMIT or image over ZSG_MAX_PIXELS", body = ErrorBody),
        (status = 422, description = "Invalid input: not an image, bad depth, empty or too long query, bad option; or no cloud for a PLY", body = ErrorBody),
        (status = 429, description = "Queue full; see the Retry-After header", body = ErrorBody),
        (status = 503, description = "Model not ready (starting or shutting down)", body = ErrorBody),
        (status = 504, description = "No result within ZSG_REQUEST_TIMEOUT_MS", body = ErrorBody),
    ),
    security((), ("bearer" = []))
)]
pub(crate) async fn ground(State(app): State<Arc<AppState>>, params: Result<Query<GroundParams>, QueryRejection>, headers: HeaderMap, multipart: Result<Multipart, MultipartRejection>) -> Response {
    let start = Instant::now();
    let result = match params {
        Ok(Query(params)) => run(&app, params, &headers, multipart, start).await,
        Err(e) => Err(query_string_error(&e.body_text()).into()),
    };
    app.metrics.requests.with_label_values(&["ground", result.as_ref().map_or_else(|e| e.error_type().as_str(), |_| "ok")]).inc();
    app.metrics.total_seconds.observe(start.elapsed().as_secs_f64());
    match result {
        Ok(Reply::Json(r)) => Json(r).into_response(),
        Ok(Reply::Both(json, ply)) => {
            let (body, content_type) = multipart::mixed(&json, ply.as_ref().map(|(bytes, points)| (bytes.as_slice(), *points)));
            ([(header::CONTENT_TYPE, content_type)], body).into_response()
        }
        Ok(Reply::Ply(bytes, points)) => (
            [
                (header::CONTENT_TYPE, "application/x-ply".to_string()),
                (header::CONTENT_DISPOSITION, "attachment; filename=\"cloud.ply\"".to_string()),
                (header::HeaderName::from_static("x-zsg-points"), points.to_string()),
            ],
            bytes,
        )
            .into_response(),
        Err(e) => e.into_response(),
    }
}

/// What is wrong with the query string, saying where the options it may have meant go.
fn query_string_error(text: &str) -> InputError {
    let problem = if text.contains("unknown field") {
        format!("{text}; the query string takes only format and box: top_k, min_score, min_confidence, clahe and the depth options are form fields (curl -F top_k=3)")
    } else {
        text.to_string()
    };
    InputError::InvalidField { field: "query string", problem }
}

enum Reply {
    Json(GroundReply),
    Ply(Vec<u8>, usize),
    /// The JSON answer and, when its box has a cloud, the cloud's PLY and point count.
    Both(Box<GroundResponse>, Option<(Vec<u8>, usize)>),
}

/// What the answer is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Wanted {
    /// The JSON answer.
    Json,
    /// One box's cloud.
    Ply(PlyFormat),
    /// Both, as two parts of one multipart/mixed response.
    Both,
}

/// The output format from `?format=` or the Accept header.
fn wanted(params: &GroundParams, headers: &HeaderMap) -> Result<Wanted, InputError> {
    match params.format.as_deref() {
        Some("json") => Ok(Wanted::Json),
        Some("ply") => Ok(Wanted::Ply(PlyFormat::Binary)),
        Some("ply_ascii") => Ok(Wanted::Ply(PlyFormat::Ascii)),
        Some("multipart") => Ok(Wanted::Both),
        Some(other) => Err(InputError::InvalidField { field: "format", problem: format!("{other:?} is not one of json, ply, ply_ascii, multipart") }),
        None => {
            let accept = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()).unwrap_or_default();
            Ok(if accept.contains("multipart/mixed") {
                Wanted::Both
            } else if accept.contains("application/x-ply") {
                Wanted::Ply(PlyFormat::Binary)
            } else {
                Wanted::Json
            })
        }
    }
}

async fn run(app: &Arc<AppState>, params: GroundParams, headers: &HeaderMap, multipart: Result<Multipart, MultipartRejection>, start: Instant) -> Result<Reply, ApiError> {
    if !app.can_answer() {
        return Err(ApiError::NotReady);
    }
    // A body announced over the limit is refused before a byte of it is read.
    let announced = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<u64>().ok());
    if announced.is_some_and(|n| n > app.limits.body_bytes as u64) {
        return Err(InputError::PayloadTooLarge { limit: app.limits.body_bytes }.into());
    }
    // Before anything is decoded: a request the server cannot take costs almost nothing. The
    // 429 goes out at once; its body is still read (and dropped) behind it (`api::drain`), so a
    // client mid-upload gets the answer instead of a reset and its connection stays usable.
    let _admitted = app.grounder.admit()?;
    // The body's bytes are reserved before any is read (all of the limit when no length is
    // announced), so that uploads in progress stay within their budget however many arrive.
    let mut upload = app.uploads.try_reserve(announced.unwrap_or(app.limits.body_bytes as u64)).map_err(ApiError::Memory)?;
    let wanted = wanted(&params, headers)?;
    let mp = multipart.map_err(|e| InputError::InvalidMultipart(e.body_text()))?;
    // The upload counts against the request's deadline: a client that trickles its body holds a
    // place in the server, and must not hold it forever.
    let timeout = app.grounder.timeout();
    let deadline = start + timeout;
    let form = tokio::time::timeout_at(deadline.into(), input::form::read(mp, &app.limits)).await.map_err(|_| ApiError::SlowUpload(timeout.as_millis() as u64))??;
    upload.shrink_to((form.image.len() + form.depth.as_ref().map_or(0, |d| d.len())) as u64);
    let format = match wanted {
        Wanted::Json => None,
        Wanted::Ply(_) => Some("format=ply"),
        Wanted::Both => Some("format=multipart"),
    };
    if let Some(format) = format {
        if form.depth.is_none() {
            return Err(InputError::NeedsDepth(format).into());
        }
        if form.queries.len() > 1 {
            return Err(InputError::InvalidField {
                field: "query",
                problem: format!("{format} answers one phrase, and {} were sent: ask them as JSON (each box's cloud summary is there), or one at a time", form.queries.len()),
            }
            .into());
        }
    }
    let limits = app.limits;
    let late = || ApiError::Batch(BatchError::Timeout { timeout_ms: timeout.as_millis() as u64 });
    let cpu = app.grounder.cpu();
    // What the frames will take is read from their headers, and reserved (waiting, within the
    // deadline) before a pixel is decoded; work that cannot start by the deadline is not started.
    let (cost, form) = cpu.run_by(deadline, move || (input::decode_cost(&form.image, form.depth.as_deref(), &limits), form)).await.map_err(|e| ApiError::Internal(e.to_string()))?.ok_or_else(late)?;
    let cost = cost?;
    let mut held = app.grounder.reserve_frames(cost.peak, deadline).await?;
    let (frames, form, decode_ms) = cpu
        .run_by(deadline, move || {
            let began = Instant::now();
            let mut form = form;
            let frames = input::frames(&form.image, form.depth.as_deref(), form.depth_scale, form.intrinsics, &limits);
            (form.image, form.depth) = (Default::default(), None);
            (frames, form, began.elapsed().as_secs_f64() * 1e3)
        })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
        .ok_or_else(late)?;
    let (frame, depth) = frames?;
    let mut warnings = form.warnings;
    warnings.extend(input::decoded_warnings(&frame, depth.is_some() && form.intrinsics.is_none()));
    // The encoded bytes are gone; the decoded frames are kept until the answer.
    drop(upload);
    held.shrink_to(cost.held);
    let options = Options { top_k: form.top_k, min_score: form.min_score, min_confidence: form.min_confidence, clahe: form.clahe, frames: form.frames, mask: form.mask };
    let mut answers = app.grounder.ground_all(frame, depth, form.queries, options, start).await?;
    drop(held);
    answers.iter_mut().for_each(|g| g.timing.decode = decode_ms);
    if answers.len() > 1 {
        let answers = answers.iter().map(|g| GroundResponse::from_grounding(g).with_warnings(warnings.clone())).collect();
        return Ok(Reply::Json(GroundReply::Many(GroundAnswers { answers })));
    }
    let grounded = answers.remove(0);
    let i = params.box_index.unwrap_or(0);
    if wanted == Wanted::Both {
        let cloud = grounded.clouds.as_ref().and_then(|c| c.get(i)).and_then(|c| c.as_ref().ok()).map(|c| (ply::write(c, PlyFormat::Binary), c.points.len()));
        return Ok(Reply::Both(Box::new(GroundResponse::from_grounding(&grounded).with_warnings(warnings)), cloud));
    }
    if let Wanted::Ply(format) = wanted {
        let n = grounded.boxes.len();
        let cloud = grounded
            .clouds
            .as_ref()
            .and_then(|c| c.get(i))
            .ok_or_else(|| ApiError::NoCloud(format!("{i}: only {n} box(es) were found (boxes count from 0); ask for more with top_k, or pick one of those")))?;
        let cloud = cloud.as_ref().map_err(|why| ApiError::NoCloud(format!("{i}: {why}")))?;
        return Ok(Reply::Ply(ply::write(cloud, format), cloud.points.len()));
    }
    Ok(Reply::Json(GroundReply::One(Box::new(GroundResponse::from_grounding(&grounded).with_warnings(warnings)))))
}
