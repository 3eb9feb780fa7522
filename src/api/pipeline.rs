//! One grounding, from decoded frames to the wire answer: preprocess (off the runtime) →
//! batcher → box decoding → geometry. Shared by `POST /ground` and the WebSocket stream, which
//! differ only in how frames arrive.

use std::sync::Arc;
use std::time::Instant;

use super::error::ApiError;
use super::ground::{box_out, round};
use super::schema::{GroundResponse, ImageSize, Timing};
use super::AppState;
use crate::batcher::ModelInput;
use crate::dataset::Intrinsics;
use crate::geometry::{self, Cloud, DepthFrame, NoCloud};
use crate::input::image::RgbFrame;
use crate::input::InputError;

/// What to ask besides the phrase.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Distinct boxes wanted.
    pub top_k: usize,
    /// Minimum score.
    pub min_score: f32,
    /// Minimum calibrated confidence (None: the model's threshold).
    pub min_confidence: Option<f32>,
    /// CLAHE override.
    pub clahe: Option<bool>,
}

/// The answer and, with depth, one cloud result per box.
pub struct Grounded {
    /// The JSON answer.
    pub response: GroundResponse,
    /// Per-box clouds when depth was given.
    pub clouds: Option<Vec<Result<Cloud, NoCloud>>>,
}

/// Grounds `query` in a decoded frame; `start` is when the request began, for deadline and timing.
pub async fn ground(app: &Arc<AppState>, frame: RgbFrame, depth: Option<(DepthFrame, Intrinsics)>, query: String, opts: Options, start: Instant) -> Result<Grounded, ApiError> {
    let deadline = start + std::time::Duration::from_millis(app.request_timeout_ms);
    let pre = app.clone();
    let (frame, prepared, query) = tokio::task::spawn_blocking(move || {
        let p = pre.preprocessor.prepare(&frame.pixels, frame.width as usize, frame.height as usize, &query, opts.clahe);
        (frame, p, query)
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    let prepared = prepared?;
    app.metrics.preprocess_seconds.observe(prepared.millis / 1e3);
    let done = app.batcher.infer(ModelInput { image: prepared.image, qvec: prepared.query.vectors }, deadline, app.request_timeout_ms).await?;
    let boxes = app.decoder.boxes(&done.output, opts.top_k, opts.min_score, frame.width, frame.height);
    let answer = app.decoder.threshold(boxes, opts.min_confidence).map_err(|e| InputError::InvalidField { field: "min_confidence", problem: e.to_string() })?;
    let (found, best_confidence, boxes) = (answer.found, answer.best_confidence, answer.boxes);
    let (clouds, frame, boxes) = match depth {
        Some((d, k)) => tokio::task::spawn_blocking(move || {
            let clouds = geometry::clouds(&d, &k, &frame.pixels, frame.width, frame.height, boxes.iter().map(|b| b.parts()));
            (Some(clouds), frame, boxes)
        })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?,
        None => (None, frame, boxes),
    };
    let response = GroundResponse {
        query,
        tokens: prepared.query.tokens,
        unknown_words: prepared.query.unknown,
        image: ImageSize { width: frame.width, height: frame.height },
        boxes: boxes.iter().enumerate().map(|(i, b)| box_out(b, clouds.as_ref().map(|c| &c[i]))).collect(),
        found,
        best_confidence,
        model: app.info.model.clone(),
        batch_size: done.batch_size,
        timing_ms: Timing { preprocess: round(prepared.millis), queue: round(done.queue_ms), inference: round(done.inference_ms), total: round(start.elapsed().as_secs_f64() * 1e3) },
    };
    Ok(Grounded { response, clouds })
}
