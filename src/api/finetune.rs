//! `/finetune`: start a fine-tuning job on the captured samples, follow it, stop it
//! (`crate::finetune` runs it; a better bundle goes into service by itself).

use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::rejection::JsonRejection;
use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::AppState;
use crate::finetune::{JobRequest, JobStatus};
use crate::input::{options as check, InputError};

/// What to run.
#[derive(Debug, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub(crate) struct StartJob {
    /// Fine-tuning steps (default 120, the recipe chosen for the default bundle).
    #[schema(minimum = 1, maximum = 100000)]
    pub steps: Option<usize>,
    /// Every Nth captured sample (in id order) is held out to check the result (default 4).
    #[schema(minimum = 2, maximum = 100)]
    pub holdout_every: Option<usize>,
    /// Rendered scenes of the trained styles mixed into every batch against forgetting
    /// (default 300; 0 for none).
    #[schema(minimum = 0, maximum = 5000)]
    pub replay_scenes: Option<usize>,
    /// A dataset directory on the server (format v1, e.g. samples kept aside from the same
    /// domain), inside one of its dataset roots (`ZSG_DATASET_ROOTS`), to check the result on; every captured sample then trains. Default: held-out
    /// captures, which with few samples can only show large changes.
    pub holdout: Option<String>,
}

/// Start fine-tuning the serving bundle on the captured samples.
#[utoipa::path(post, path = "/finetune", tag = "few-shot", request_body(content = StartJob, description = "`{}` or no body for the defaults"), responses(
    (status = 202, description = "Started; follow it with GET /finetune", body = JobStatus),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
    (status = 409, description = "A job is running (here, or on another replica of the fleet)", body = ErrorBody),
    (status = 422, description = "A bad setting", body = ErrorBody),
    (status = 503, description = "The training environment is not installed, or the fleet's shared store is away", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn start(State(app): State<Arc<AppState>>, headers: HeaderMap, body: Bytes) -> Result<(StatusCode, Json<JobStatus>), ApiError> {
    // No body at all means the defaults, as `{}` does; a body is JSON.
    let req = if body.iter().all(u8::is_ascii_whitespace) { StartJob::default() } else { Json::<StartJob>::from_bytes(&body).map_err(|e| json_problem(&headers, e))?.0 };
    let steps = check::count("steps", req.steps.unwrap_or(120), 1..=100_000)?;
    let holdout_every = check::count("holdout_every", req.holdout_every.unwrap_or(4), 2..=100)?;
    let replay_scenes = check::count("replay_scenes", req.replay_scenes.unwrap_or(300), 0..=5000)?;
    let holdout = req.holdout.map(|h| app.dataset_roots.confine("holdout", &h)).transpose()?;
    if let Some(h) = holdout.as_ref().filter(|h| !h.join("samples.jsonl").is_file()) {
        let problem = format!("{} holds no samples.jsonl: name a dataset directory (format v1) on the server", h.display());
        return Err(InputError::InvalidField { field: "holdout", problem }.into());
    }
    let inputs = app.captures.job_inputs(&app.jobs, &app.models).await?;
    Ok((StatusCode::ACCEPTED, Json(app.jobs.start(JobRequest { steps, holdout_every, replay_scenes, holdout }, inputs)?)))
}

/// A refused JSON body, said as the JSON extractor says it (a missing content type named first).
fn json_problem(headers: &HeaderMap, e: JsonRejection) -> ApiError {
    let typed = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).is_some_and(|t| t.starts_with("application/json"));
    if typed {
        e.into()
    } else {
        InputError::InvalidField { field: "body", problem: format!("send the settings as JSON (Content-Type: application/json), or no body for the defaults: {}", e.body_text()) }.into()
    }
}

/// The current or last fine-tuning job: stage, step, loss, rate, ETA, and the report at the end.
#[utoipa::path(get, path = "/finetune", tag = "few-shot", responses(
    (status = 200, body = JobStatus),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
    (status = 404, description = "No job has run since the server started", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn status(State(app): State<Arc<AppState>>) -> Result<Json<JobStatus>, ApiError> {
    Ok(Json(app.jobs.status()?))
}

/// Stop the running fine-tuning job.
#[utoipa::path(delete, path = "/finetune", tag = "few-shot", responses(
    (status = 200, description = "Stopping; the job's state turns to cancelled", body = JobStatus),
    (status = 401, description = "Missing or wrong bearer token", body = ErrorBody),
    (status = 403, description = "Not an administrator's key, or administration is off (a server beyond loopback without ZSG_ADMIN_KEY)", body = ErrorBody),
    (status = 404, description = "No job has run since the server started", body = ErrorBody),
), security((), ("bearer" = [])))]
pub(crate) async fn cancel(State(app): State<Arc<AppState>>) -> Result<Json<JobStatus>, ApiError> {
    Ok(Json(app.jobs.cancel()?))
}
