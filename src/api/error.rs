//! The one place where typed errors become HTTP: a status, a snake_case `error_type`, and a
//! message that tells the caller what to do, as `{"error": ..., "error_type": ...}`.

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

use super::ws::protocol::FrameError;
use crate::batcher::BatchError;
use crate::capture::CaptureError;
use crate::finetune::JobError;
use crate::fleet::{FleetError, StoreError};
use crate::grounding::{BudgetError, GroundError};
use crate::input::InputError;
use crate::models::LoadError;
use crate::preprocess::PreprocessError;

/// The JSON body of every error response.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub(crate) struct ErrorBody {
    /// What went wrong and what to do about it.
    pub error: String,
    /// Machine-readable kind.
    pub error_type: ErrorType,
}

/// Machine-readable kinds of error, the same on HTTP and on the WebSocket stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)] // each variant is named after the error it stands for
pub(crate) enum ErrorType {
    InvalidMultipart,
    PayloadTooLarge,
    MissingField,
    UnknownField,
    InvalidUtf8,
    InvalidField,
    EmptyImage,
    InvalidImage,
    ImageTooLarge,
    EmptyQuery,
    QueryTooLong,
    InvalidDepth,
    DepthSizeMismatch,
    NeedsDepth,
    NoCloud,
    TooManyStreams,
    InvalidFrame,
    InvalidMessage,
    NeedsQuery,
    QueueFull,
    Timeout,
    NotReady,
    InferenceFailed,
    Unauthorized,
    Forbidden,
    AdministrationOff,
    NotFound,
    MethodNotAllowed,
    NotAWebsocket,
    RequestTimeout,
    CaptureFull,
    CaptureUnavailable,
    InvalidBundle,
    ModelBusy,
    JobRunning,
    TrainingUnavailable,
    NoPreviousModel,
    StoreUnavailable,
    Internal,
}

impl ErrorType {
    /// The snake_case name, as it appears in JSON and in the metrics' labels.
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            Self::InvalidMultipart => "invalid_multipart",
            Self::PayloadTooLarge => "payload_too_large",
            Self::MissingField => "missing_field",
            Self::UnknownField => "unknown_field",
            Self::InvalidUtf8 => "invalid_utf8",
            Self::InvalidField => "invalid_field",
            Self::EmptyImage => "empty_image",
            Self::InvalidImage => "invalid_image",
            Self::ImageTooLarge => "image_too_large",
            Self::EmptyQuery => "empty_query",
            Self::QueryTooLong => "query_too_long",
            Self::InvalidDepth => "invalid_depth",
            Self::DepthSizeMismatch => "depth_size_mismatch",
            Self::NeedsDepth => "needs_depth",
            Self::NoCloud => "no_cloud",
            Self::TooManyStreams => "too_many_streams",
            Self::InvalidFrame => "invalid_frame",
            Self::InvalidMessage => "invalid_message",
            Self::NeedsQuery => "needs_query",
            Self::QueueFull => "queue_full",
            Self::Timeout => "timeout",
            Self::NotReady => "not_ready",
            Self::InferenceFailed => "inference_failed",
            Self::Unauthorized => "unauthorized",
            Self::Forbidden => "forbidden",
            Self::AdministrationOff => "administration_off",
            Self::NotFound => "not_found",
            Self::MethodNotAllowed => "method_not_allowed",
            Self::NotAWebsocket => "not_a_websocket",
            Self::RequestTimeout => "request_timeout",
            Self::CaptureFull => "capture_full",
            Self::CaptureUnavailable => "capture_unavailable",
            Self::InvalidBundle => "invalid_bundle",
            Self::JobRunning => "job_running",
            Self::TrainingUnavailable => "training_unavailable",
            Self::ModelBusy => "model_busy",
            Self::NoPreviousModel => "no_previous_model",
            Self::StoreUnavailable => "store_unavailable",
            Self::Internal => "internal",
        }
    }
}

/// Every error an API route can return.
#[derive(Debug, thiserror::Error)]
pub(crate) enum ApiError {
    /// Bad upload.
    #[error(transparent)]
    Input(#[from] InputError),
    /// Query could not be prepared.
    #[error(transparent)]
    Preprocess(#[from] PreprocessError),
    /// Queue full, timeout, or inference failure.
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// A PLY was asked for but the chosen box has no points.
    #[error("no point cloud for box {0}")]
    NoCloud(String),
    /// Every WebSocket slot is taken.
    #[error("all {0} stream slots are in use (ZSG_MAX_WS); retry later")]
    TooManyStreams(usize),
    /// A WebSocket binary message that is not a frame.
    #[error(transparent)]
    InvalidFrame(#[from] FrameError),
    /// A WebSocket text message that is not a control message.
    #[error("not a control message ({0}): send JSON such as {{\"type\":\"config\",\"query\":\"the red mug\"}}; see docs/websocket.md")]
    InvalidMessage(String),
    /// A well-formed control message that cannot be acted on now (a capture before any frame).
    #[error("{0}")]
    OutOfTurn(String),
    /// A stream's capture names no phrase and the stream has none set.
    #[error("no query is set: name the phrase in the capture or send {{\"type\":\"config\",\"query\":\"the red mug\"}} first")]
    NeedsQuery,
    /// Missing or wrong bearer token.
    #[error("missing or wrong API key: send the header `Authorization: Bearer <key>` (the server's ZSG_API_KEY to ground, its ZSG_ADMIN_KEY to administer)")]
    Unauthorized,
    /// The grounding key on an administration route.
    #[error("this key may ground but not administer: administration (captures written or deleted, /finetune, /model/reload, /model/rollback) takes the server's ZSG_ADMIN_KEY as `Authorization: Bearer <key>`")]
    NotAdministrator,
    /// An administration route on a server reachable beyond loopback that has no admin key.
    #[error("administration is off: this server listens beyond loopback and has no ZSG_ADMIN_KEY, so nobody may change its model, captures or training; set ZSG_ADMIN_KEY on the server and send it as `Authorization: Bearer <key>`")]
    AdministrationOff,
    /// Model not loaded yet, or shutting down.
    #[error("the model is not ready (starting up or shutting down); retry shortly")]
    NotReady,
    /// A replica of a fleet that has not read the shared store since it started.
    #[error("this replica has not caught up with its fleet's shared store yet ({0}); it takes traffic once it has")]
    CatchingUp(String),
    /// A route that does not exist.
    #[error("no such route; see /docs for the API")]
    NotFound,
    /// A route that exists, asked with a method it does not take.
    #[error("{0} is not a method this route takes: the `Allow` header lists those it does (see /docs)")]
    MethodNotAllowed(String),
    /// The upload did not arrive within the request's deadline.
    #[error("the request body did not arrive within {0} ms (ZSG_REQUEST_TIMEOUT_MS, counted from the request's start); send it faster or make it smaller")]
    SlowUpload(u64),
    /// `GET /ws` without a WebSocket handshake.
    #[error("/ws is a WebSocket endpoint ({0}): connect with a WebSocket client; see docs/websocket.md")]
    NotAWebsocket(String),
    /// A fine-tuning job was not started, or there is none.
    #[error(transparent)]
    Job(#[from] JobError),
    /// A bundle was not put in service.
    #[error("{}", load_message(.0))]
    Load(#[from] LoadError),
    /// The capture set refused or failed an operation.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// A fleet's shared store is away, or could not do its part.
    #[error(transparent)]
    Store(StoreError),
    /// A request's upload or frames do not fit the memory budget (now, or ever).
    #[error("this request does not fit the server's memory budget: {0}")]
    Memory(BudgetError),
    /// A bug or an unexpected failure.
    #[error("internal error: {0}")]
    Internal(String),
}

/// What a refused swap says: a rollback with nothing to go back to tried no bundle at all.
fn load_message(e: &LoadError) -> String {
    match e {
        LoadError::NoPrevious => "no earlier bundle to roll back to: none was replaced since the server started (the serving model is unchanged)".into(),
        e => format!("the bundle was not put in service (the serving model is unchanged): {e}"),
    }
}

impl ApiError {
    /// HTTP status.
    pub(crate) fn status(&self) -> StatusCode {
        use InputError as I;
        match self {
            ApiError::Input(I::InvalidMultipart(_) | I::MissingField(_) | I::NotUtf8(_)) => StatusCode::BAD_REQUEST,
            ApiError::Input(I::PayloadTooLarge { .. } | I::ImageTooLarge { .. }) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Input(_) | ApiError::Preprocess(_) | ApiError::NoCloud(_) | ApiError::InvalidFrame(_) | ApiError::InvalidMessage(_) | ApiError::OutOfTurn(_) | ApiError::NeedsQuery => {
                StatusCode::UNPROCESSABLE_ENTITY
            }
            ApiError::Batch(BatchError::QueueFull { .. }) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Batch(BatchError::Timeout { .. }) => StatusCode::GATEWAY_TIMEOUT,
            ApiError::Batch(BatchError::Closed) | ApiError::NotReady | ApiError::CatchingUp(_) | ApiError::TooManyStreams(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Batch(BatchError::Model(_) | BatchError::Panicked(_)) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::NotAdministrator | ApiError::AdministrationOff => StatusCode::FORBIDDEN,
            ApiError::NotFound => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::NotAWebsocket(_) => StatusCode::UPGRADE_REQUIRED,
            ApiError::SlowUpload(_) => StatusCode::REQUEST_TIMEOUT,
            ApiError::Job(JobError::Running(_) | JobError::RunningElsewhere(_)) => StatusCode::CONFLICT,
            ApiError::Store(StoreError::Refused { .. }) => StatusCode::INTERNAL_SERVER_ERROR,
            ApiError::Store(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Job(JobError::NoTrainingEnv | JobError::NoSuchPython(_) | JobError::ServingImage | JobError::Start(_)) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Job(JobError::NoJob) => StatusCode::NOT_FOUND,
            ApiError::Load(LoadError::Busy | LoadError::NoPrevious) => StatusCode::CONFLICT,
            ApiError::Load(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Capture(CaptureError::Full { .. }) => StatusCode::CONFLICT,
            ApiError::Capture(CaptureError::NoSuchSample(_)) => StatusCode::NOT_FOUND,
            ApiError::Capture(CaptureError::Io { .. }) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Memory(BudgetError::TooLarge { .. }) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Memory(BudgetError::Busy { .. }) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Memory(BudgetError::Deadline) => StatusCode::GATEWAY_TIMEOUT,
        }
    }

    /// Machine-readable kind.
    pub(crate) fn error_type(&self) -> ErrorType {
        use ErrorType as T;
        use InputError as I;
        match self {
            ApiError::Input(e) => match e {
                I::InvalidMultipart(_) => T::InvalidMultipart,
                I::PayloadTooLarge { .. } => T::PayloadTooLarge,
                I::MissingField(_) => T::MissingField,
                I::UnknownField { .. } => T::UnknownField,
                I::NotUtf8(_) => T::InvalidUtf8,
                I::InvalidField { .. } => T::InvalidField,
                I::EmptyImage => T::EmptyImage,
                I::InvalidImage(_) => T::InvalidImage,
                I::ImageTooLarge { .. } => T::ImageTooLarge,
                I::EmptyQuery => T::EmptyQuery,
                I::QueryTooLong { .. } => T::QueryTooLong,
                I::InvalidDepth(_) => T::InvalidDepth,
                I::DepthSize { .. } | I::RotatedWithDepth(_) => T::DepthSizeMismatch,
                I::NeedsDepth(_) => T::NeedsDepth,
            },
            ApiError::NoCloud(_) => T::NoCloud,
            ApiError::TooManyStreams(_) => T::TooManyStreams,
            ApiError::InvalidFrame(_) => T::InvalidFrame,
            ApiError::InvalidMessage(_) | ApiError::OutOfTurn(_) => T::InvalidMessage,
            ApiError::NeedsQuery => T::NeedsQuery,
            ApiError::Preprocess(PreprocessError::QueryTooLong { .. }) => T::QueryTooLong,
            ApiError::Preprocess(PreprocessError::NoWords) => T::EmptyQuery,
            ApiError::Batch(BatchError::QueueFull { .. }) => T::QueueFull,
            ApiError::Batch(BatchError::Timeout { .. }) => T::Timeout,
            ApiError::Batch(BatchError::Closed) | ApiError::NotReady | ApiError::CatchingUp(_) => T::NotReady,
            ApiError::Batch(BatchError::Model(_)) => T::InferenceFailed,
            ApiError::Unauthorized => T::Unauthorized,
            ApiError::NotAdministrator => T::Forbidden,
            ApiError::AdministrationOff => T::AdministrationOff,
            ApiError::NotFound => T::NotFound,
            ApiError::MethodNotAllowed(_) => T::MethodNotAllowed,
            ApiError::NotAWebsocket(_) => T::NotAWebsocket,
            ApiError::SlowUpload(_) => T::RequestTimeout,
            ApiError::Job(JobError::Running(_) | JobError::RunningElsewhere(_)) => T::JobRunning,
            ApiError::Store(StoreError::Refused { .. }) => T::Internal,
            ApiError::Store(_) => T::StoreUnavailable,
            ApiError::Job(JobError::NoTrainingEnv | JobError::NoSuchPython(_) | JobError::ServingImage | JobError::Start(_)) => T::TrainingUnavailable,
            ApiError::Job(JobError::NoJob) => T::NotFound,
            ApiError::Load(LoadError::Busy) => T::ModelBusy,
            ApiError::Load(LoadError::NoPrevious) => T::NoPreviousModel,
            ApiError::Load(_) => T::InvalidBundle,
            ApiError::Capture(CaptureError::Full { .. }) => T::CaptureFull,
            ApiError::Capture(CaptureError::NoSuchSample(_)) => T::NotFound,
            ApiError::Capture(CaptureError::Io { .. }) => T::CaptureUnavailable,
            ApiError::Memory(BudgetError::TooLarge { .. }) => T::ImageTooLarge,
            ApiError::Memory(BudgetError::Busy { .. }) => T::QueueFull,
            ApiError::Memory(BudgetError::Deadline) => T::Timeout,
            ApiError::Batch(BatchError::Panicked(_)) | ApiError::Internal(_) => T::Internal,
        }
    }

    /// The body this error serialises to.
    pub(crate) fn body(&self) -> ErrorBody {
        ErrorBody { error: self.to_string(), error_type: self.error_type() }
    }

    /// Representative errors per status, serialised for the OpenAPI examples.
    pub(crate) fn examples() -> Vec<ApiError> {
        vec![
            ApiError::Input(InputError::MissingField("query")),
            ApiError::Input(InputError::PayloadTooLarge { limit: 32 * 1024 * 1024 }),
            ApiError::Input(InputError::InvalidImage("unrecognised format; send PNG or JPEG".into())),
            ApiError::Unauthorized,
            ApiError::AdministrationOff,
            ApiError::NotFound,
            ApiError::MethodNotAllowed("PUT".into()),
            ApiError::Batch(BatchError::QueueFull { capacity: 64, retry_after_s: 1 }),
            ApiError::NotReady,
            ApiError::Batch(BatchError::Timeout { timeout_ms: 10_000 }),
            ApiError::Internal("…".into()),
        ]
    }
}

impl From<axum::extract::rejection::JsonRejection> for ApiError {
    fn from(e: axum::extract::rejection::JsonRejection) -> Self {
        ApiError::Input(InputError::InvalidField { field: "body", problem: e.body_text() })
    }
}

impl From<GroundError> for ApiError {
    fn from(e: GroundError) -> Self {
        match e {
            GroundError::Preprocess(e) => ApiError::Preprocess(e),
            GroundError::Batch(e) => ApiError::Batch(e),
            GroundError::Option { field, problem } => ApiError::Input(InputError::InvalidField { field, problem }),
            GroundError::Internal(why) => ApiError::Internal(why.to_string()),
            GroundError::Memory(e) => ApiError::Memory(e),
            GroundError::Taught(why) => ApiError::Internal(format!("the taught examples could not be saved: {why}")),
        }
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Capture(e) => ApiError::Capture(e),
            other => ApiError::Store(other),
        }
    }
}

impl From<FleetError> for ApiError {
    fn from(e: FleetError) -> Self {
        match e {
            FleetError::Store(e) => e.into(),
            FleetError::Load(e) => ApiError::Load(e),
            FleetError::Taught(e) => e.into(),
            FleetError::Job(e) => ApiError::Job(e),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status == axum::http::StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(error = %self, "request failed");
        }
        let mut resp = (status, Json(self.body())).into_response();
        match &self {
            ApiError::Batch(BatchError::QueueFull { retry_after_s, .. }) => {
                resp.headers_mut().insert(header::RETRY_AFTER, (*retry_after_s).into());
            }
            ApiError::Memory(BudgetError::Busy { .. }) => {
                resp.headers_mut().insert(header::RETRY_AFTER, 1.into());
            }
            _ => {}
        }
        resp
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_backend_crash_is_a_retryable_internal_error_and_a_stopped_worker_is_not_ready() {
        let crash = ApiError::Batch(BatchError::Panicked("index out of bounds".into()));
        assert_eq!((crash.status(), crash.error_type()), (StatusCode::INTERNAL_SERVER_ERROR, ErrorType::Internal));
        assert!(crash.to_string().contains("retried"), "{crash}");
        let gone = ApiError::Batch(BatchError::Closed);
        assert_eq!((gone.status(), gone.error_type()), (StatusCode::SERVICE_UNAVAILABLE, ErrorType::NotReady));
        // The JSON names the kind as the WebSocket stream does.
        assert_eq!(serde_json::to_value(crash.body()).unwrap()["error_type"], "internal");
    }
}
