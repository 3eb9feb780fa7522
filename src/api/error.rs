//! The one place where typed errors become HTTP: a status, a snake_case `error_type`, and a
//! message that tells the caller what to do, as `{"error": ..., "error_type": ...}`.

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};

use crate::batcher::BatchError;
use crate::input::InputError;
use crate::preprocess::PreprocessError;

/// The JSON body of every error response.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// What went wrong and what to do about it.
    pub error: String,
    /// Machine-readable kind, snake_case.
    pub error_type: String,
}

/// Every error an API route can return.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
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
    /// Missing or wrong bearer token.
    #[error("missing or wrong API key: send the header `Authorization: Bearer <key>` (the server's ZSG_API_KEY)")]
    Unauthorized,
    /// Model not loaded yet, or shutting down.
    #[error("the model is not ready (starting up or shutting down); retry shortly")]
    NotReady,
    /// A route that does not exist.
    #[error("no such route; see /docs for the API")]
    NotFound,
    /// A bug or an unexpected failure.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    /// HTTP status.
    pub fn status(&self) -> StatusCode {
        use InputError as I;
        match self {
            ApiError::Input(I::InvalidMultipart(_) | I::MissingField(_) | I::NotUtf8(_)) => StatusCode::BAD_REQUEST,
            ApiError::Input(I::PayloadTooLarge { .. } | I::ImageTooLarge { .. }) => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Input(_) | ApiError::Preprocess(_) | ApiError::NoCloud(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Batch(BatchError::QueueFull { .. }) => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Batch(BatchError::Timeout { .. }) => StatusCode::GATEWAY_TIMEOUT,
            ApiError::Batch(BatchError::Closed) | ApiError::NotReady | ApiError::TooManyStreams(_) => StatusCode::SERVICE_UNAVAILABLE,
            ApiError::Batch(BatchError::Model(_)) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::NotFound => StatusCode::NOT_FOUND,
        }
    }

    /// Machine-readable kind.
    pub fn error_type(&self) -> &'static str {
        use InputError as I;
        match self {
            ApiError::Input(e) => match e {
                I::InvalidMultipart(_) => "invalid_multipart",
                I::PayloadTooLarge { .. } => "payload_too_large",
                I::MissingField(_) => "missing_field",
                I::UnknownField { .. } => "unknown_field",
                I::NotUtf8(_) => "invalid_utf8",
                I::InvalidField { .. } => "invalid_field",
                I::EmptyImage => "empty_image",
                I::InvalidImage(_) => "invalid_image",
                I::ImageTooLarge { .. } => "image_too_large",
                I::EmptyQuery => "empty_query",
                I::QueryTooLong { .. } => "query_too_long",
                I::InvalidDepth(_) => "invalid_depth",
                I::DepthSize { .. } => "depth_size_mismatch",
                I::NeedsDepth(_) => "needs_depth",
            },
            ApiError::NoCloud(_) => "no_cloud",
            ApiError::TooManyStreams(_) => "too_many_streams",
            ApiError::Preprocess(PreprocessError::QueryTooLong { .. }) => "query_too_long",
            ApiError::Preprocess(PreprocessError::NoWords) => "empty_query",
            ApiError::Batch(BatchError::QueueFull { .. }) => "queue_full",
            ApiError::Batch(BatchError::Timeout { .. }) => "timeout",
            ApiError::Batch(BatchError::Closed) | ApiError::NotReady => "not_ready",
            ApiError::Batch(BatchError::Model(_)) => "inference_failed",
            ApiError::Unauthorized => "unauthorized",
            ApiError::NotFound => "not_found",
            ApiError::Internal(_) => "internal",
        }
    }

    /// The body this error serialises to.
    pub fn body(&self) -> ErrorBody {
        ErrorBody { error: self.to_string(), error_type: self.error_type().to_string() }
    }

    /// Representative errors per status, serialised for the OpenAPI examples.
    pub fn examples() -> Vec<ApiError> {
        vec![
            ApiError::Input(InputError::MissingField("query")),
            ApiError::Input(InputError::PayloadTooLarge { limit: 32 * 1024 * 1024 }),
            ApiError::Input(InputError::InvalidImage("unrecognised format; send PNG or JPEG".into())),
            ApiError::Unauthorized,
            ApiError::Batch(BatchError::QueueFull { capacity: 64, retry_after_s: 1 }),
            ApiError::NotReady,
            ApiError::Batch(BatchError::Timeout { timeout_ms: 10_000 }),
            ApiError::Internal("…".into()),
        ]
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status == axum::http::StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(error = %self, "request failed");
        }
        let mut resp = (status, Json(self.body())).into_response();
        if let ApiError::Batch(BatchError::QueueFull { retry_after_s, .. }) = &self {
            resp.headers_mut().insert(header::RETRY_AFTER, (*retry_after_s).into());
        }
        resp
    }
}
