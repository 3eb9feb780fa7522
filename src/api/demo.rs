//! The browser demo page (static/, embedded in the binary) and its sample scenes, rendered on
//! first request by the synthetic scene generator so no image files need to ship.

use std::sync::OnceLock;

use axum::extract::rejection::PathRejection;
use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use super::error::ApiError;
use crate::synth::{generate_scene, png16, png_rgb, SynthConfig};

const INDEX: &str = include_str!("../../static/index.html");
const APP_JS: &str = include_str!("../../static/app.js");
const STYLE: &str = include_str!("../../static/style.css");
const THREE: &str = include_str!(concat!(env!("OUT_DIR"), "/three.module.js"));
const THREE_CORE: &str = include_str!(concat!(env!("OUT_DIR"), "/three.core.js"));
const ORBIT: &str = include_str!(concat!(env!("OUT_DIR"), "/OrbitControls.js"));

/// `GET /`: the demo page.
pub(crate) async fn index() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX)
}

/// `GET /static/{file}`: the page's scripts and styles.
pub(crate) async fn asset(Path(file): Path<String>) -> Response {
    let (body, ty) = match file.as_str() {
        "app.js" => (APP_JS, "text/javascript"),
        "style.css" => (STYLE, "text/css"),
        "three.module.js" => (THREE, "text/javascript"),
        "three.core.js" => (THREE_CORE, "text/javascript"),
        "OrbitControls.js" => (ORBIT, "text/javascript"),
        _ => return ApiError::NotFound.into_response(),
    };
    ([(header::CONTENT_TYPE, ty), (header::CACHE_CONTROL, "public, max-age=3600")], body).into_response()
}

/// Sample scenes: (seed, index), titled by the style each one renders.
const SAMPLES: [(u64, usize); 4] = [(7, 0), (7, 3), (11, 2), (5, 4)];

struct Sample {
    rgb: Vec<u8>,
    depth: Vec<u8>,
    queries: Vec<String>,
    style: String,
}

fn sample(i: usize) -> &'static Sample {
    static CACHE: [OnceLock<Sample>; 4] = [OnceLock::new(), OnceLock::new(), OnceLock::new(), OnceLock::new()];
    CACHE[i].get_or_init(|| {
        let (seed, index) = SAMPLES[i];
        let cfg = SynthConfig { seed, disambiguation: 0.5, ..SynthConfig::default() };
        let s = generate_scene(&cfg, index);
        Sample { rgb: png_rgb(&s.rgb, cfg.width, cfg.height), depth: png16(&s.depth, cfg.width, cfg.height), queries: s.samples.iter().map(|q| q.query.clone()).collect(), style: s.record.style }
    })
}

/// One sample scene in the list.
#[derive(Serialize)]
pub(crate) struct SampleInfo {
    /// Index for the image URLs.
    id: usize,
    /// Short name.
    title: String,
    /// Scene style.
    style: String,
    /// Queries that pick out one object in it.
    queries: Vec<String>,
}

/// `GET /samples`: the sample scenes.
pub(crate) async fn samples() -> Result<Json<Vec<SampleInfo>>, ApiError> {
    let list = tokio::task::spawn_blocking(|| {
        (0..SAMPLES.len())
            .map(|i| {
                let s = sample(i);
                SampleInfo { id: i, title: s.style.replace('_', " "), style: s.style.clone(), queries: s.queries.clone() }
            })
            .collect::<Vec<_>>()
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(Json(list))
}

/// `GET /samples/{id}/{rgb.png|depth.png}`.
pub(crate) async fn sample_file(path: Result<Path<(usize, String)>, PathRejection>) -> Response {
    // A sample id that is not a number names no sample.
    let Ok(Path((id, file))) = path else { return ApiError::NotFound.into_response() };
    if id >= SAMPLES.len() || !(file == "rgb.png" || file == "depth.png") {
        return ApiError::NotFound.into_response();
    }
    let s = match tokio::task::spawn_blocking(move || sample(id)).await {
        Ok(s) => s,
        Err(e) => return ApiError::Internal(e.to_string()).into_response(),
    };
    let body = if file == "rgb.png" { s.rgb.clone() } else { s.depth.clone() };
    (StatusCode::OK, [(header::CONTENT_TYPE, "image/png")], body).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sample_scenes_show_four_different_styles() {
        let styles: std::collections::HashSet<String> = (0..SAMPLES.len()).map(|i| sample(i).style.clone()).collect();
        assert_eq!(styles.len(), SAMPLES.len(), "{styles:?}");
    }
}
