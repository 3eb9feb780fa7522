//! Wire types of the HTTP API: what `POST /ground` returns, shared with `zsg ground`.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// A box in the original image's pixel coordinates, best first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BoxOut {
    /// Left edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
    /// Right edge.
    pub x2: f32,
    /// Bottom edge.
    pub y2: f32,
    /// Confidence in [0, 1].
    pub score: f32,
}

/// Size of the uploaded image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ImageSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// Where the time went, in milliseconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Timing {
    /// Decode, CLAHE, resize, tokenising.
    pub preprocess: f64,
    /// Waiting for the inference worker.
    pub queue: f64,
    /// The model's batch.
    pub inference: f64,
    /// Request start to response.
    pub total: f64,
}

/// The answer to a grounding request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct GroundResponse {
    /// The phrase as sent.
    pub query: String,
    /// Tokens the model read.
    pub tokens: Vec<String>,
    /// Tokens with no word vector (embedded as zeros).
    pub unknown_words: Vec<String>,
    /// Size of the uploaded image.
    pub image: ImageSize,
    /// Distinct boxes, best first.
    pub boxes: Vec<BoxOut>,
    /// Model name.
    pub model: String,
    /// Requests in the inference batch.
    pub batch_size: usize,
    /// Time breakdown.
    pub timing_ms: Timing,
}

/// The `POST /ground` form (documentation only: the handler reads the multipart stream).
#[derive(ToSchema)]
#[allow(dead_code)]
pub struct GroundForm {
    /// PNG or JPEG frame.
    #[schema(value_type = String, format = Binary)]
    pub image: Vec<u8>,
    /// The phrase, e.g. "the red mug next to the bowl".
    pub query: String,
    /// Number of distinct boxes to return (1..=100), default 1.
    pub top_k: Option<u32>,
    /// Minimum score of a returned box (0..=1), default 0.
    pub min_score: Option<f32>,
    /// Apply CLAHE before inference; default: the model's setting.
    pub clahe: Option<bool>,
}

/// Liveness/readiness answer.
#[derive(Clone, Debug, Serialize, Deserialize, ToSchema)]
pub struct Status {
    /// "ok", "ready" or "not_ready".
    pub status: String,
}
