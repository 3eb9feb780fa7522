//! `GET /ws`: a robot streams frames over one WebSocket and gets results back. Latest frame
//! wins: each connection keeps only its newest unprocessed frame, and at most one grounding in
//! flight, so a stream never falls behind and every stream holds at most one place in the
//! shared batcher queue (which is what makes streams fair to each other and to HTTP clients).
//!
//! `session` owns the socket (reads, writes, pings, idle and shutdown closes), `stream` the
//! stream's state (settings, the one-frame slot, control messages) and its grounding worker,
//! `frames` the decoding of a frame's payloads, `protocol` the wire format.

mod capture;
mod frames;
#[cfg(test)]
mod fuzz;
pub(crate) mod protocol;
mod session;
mod stream;

use std::sync::Arc;

use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::{IntoResponse, Response};
use axum::Extension;

use super::error::ApiError;
use super::AppState;
use crate::connection::ConnectionSocket;

/// WebSocket limits.
#[derive(Clone, Copy, Debug, serde::Serialize, utoipa::ToSchema)]
pub struct WsConfig {
    /// Most concurrent streams.
    pub max_connections: usize,
    /// Largest message in bytes; beyond it the connection closes with 1009.
    pub max_message_bytes: usize,
    /// Seconds without any client message before the server closes the stream.
    pub idle_timeout_s: u64,
    /// Seconds between server pings.
    pub ping_interval_s: u64,
    /// Seconds a write may wait for a client that does not read before the stream is ended.
    pub write_timeout_s: u64,
}

/// Stream a robot's frames (WebSocket upgrade; protocol in docs/websocket.md).
#[utoipa::path(get, path = "/ws", tag = "grounding", responses(
    (status = 101, description = "Switching to the WebSocket protocol of docs/websocket.md"),
    (status = 401, description = "Missing or wrong bearer token", body = super::error::ErrorBody),
    (status = 426, description = "Not a WebSocket handshake: connect with a WebSocket client", body = super::error::ErrorBody),
    (status = 503, description = "ZSG_MAX_WS streams already open, or the model is not ready", body = super::error::ErrorBody),
))]
pub(crate) async fn upgrade(State(app): State<Arc<AppState>>, headers: HeaderMap, socket: Option<Extension<ConnectionSocket>>, ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>) -> Response {
    let ws = match ws {
        Ok(ws) => ws,
        Err(e) => return ApiError::NotAWebsocket(e.body_text()).into_response(),
    };
    if !app.is_ready() {
        return ApiError::NotReady.into_response();
    }
    let Ok(permit) = app.ws_slots.clone().try_acquire_owned() else {
        return ApiError::TooManyStreams(app.ws.max_connections).into_response();
    };
    let max = app.ws.max_message_bytes;
    // "zsg" is selected when a browser offered it beside its key (see api/access.rs).
    ws.protocols(["zsg"]).max_message_size(max).max_frame_size(max).on_upgrade(move |ws| session::run(app, ws, headers, socket.map(|Extension(s)| s), permit))
}
