//! `GET /ws`: a robot streams frames over one WebSocket and gets results back. Latest frame
//! wins: each connection keeps only its newest unprocessed frame, and at most one grounding in
//! flight, so a stream never falls behind and every stream holds at most one place in the
//! shared batcher queue (which is what makes streams fair to each other and to HTTP clients).

pub mod protocol;

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::response::{IntoResponse, Response};
use futures::{SinkExt, StreamExt};
use tokio::sync::{mpsc, Mutex, Notify, OwnedSemaphorePermit};

use super::error::ApiError;
use super::{pipeline, AppState};
use crate::dataset::Intrinsics;
use crate::geometry::{ply, DepthFrame};
use crate::input::{self, image::RgbFrame, InputError};
use protocol::{Control, DepthEncoding, Event, Frame, Mode, RgbEncoding};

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
}

/// Stream a robot's frames (WebSocket upgrade; protocol in docs/websocket.md).
#[utoipa::path(get, path = "/ws", tag = "grounding", responses(
    (status = 101, description = "Switching to the WebSocket protocol of docs/websocket.md"),
    (status = 401, description = "Missing or wrong bearer token", body = super::error::ErrorBody),
    (status = 503, description = "ZSG_MAX_WS streams already open, or the model is not ready", body = super::error::ErrorBody),
))]
pub async fn upgrade(State(app): State<Arc<AppState>>, ws: WebSocketUpgrade) -> Response {
    if !app.ready.load(std::sync::atomic::Ordering::Acquire) {
        return ApiError::NotReady.into_response();
    }
    let Ok(permit) = app.ws_slots.clone().try_acquire_owned() else {
        return ApiError::TooManyStreams(app.ws.max_connections).into_response();
    };
    let max = app.ws.max_message_bytes;
    ws.max_message_size(max).max_frame_size(max).on_upgrade(move |socket| session(app, socket, permit))
}

/// Settings of one stream.
#[derive(Clone, Debug)]
struct Settings {
    query: Option<String>,
    mode: Mode,
    top_k: usize,
    min_score: f32,
    min_confidence: Option<f32>,
    clahe: Option<bool>,
    intrinsics: Option<Intrinsics>,
    depth_scale: Option<f32>,
    clouds: bool,
}

/// The one-frame buffer and what the worker should do next.
struct Slot {
    /// Newest frame not yet grounded, with its arrival time.
    newest: Option<(Frame, Instant)>,
    /// Frames replaced before being grounded since the last result.
    skipped: u64,
    /// In on_query mode: a query asked for the newest frame to be grounded.
    triggered: bool,
    /// In on_query mode: the newest frame, grounded when a query arrives.
    last: Option<(Frame, Instant)>,
    settings: Settings,
    closed: bool,
}

fn event(e: &Event) -> Message {
    Message::Text(serde_json::to_string(e).expect("events serialise").into())
}

fn error_event(kind: &str, msg: impl std::fmt::Display, frame_id: Option<u64>) -> Message {
    event(&Event::Error { error_type: kind.into(), error: msg.to_string(), frame_id })
}

async fn session(app: Arc<AppState>, socket: WebSocket, _permit: OwnedSemaphorePermit) {
    let (mut sink, mut stream) = socket.split();
    // Outgoing messages pass a small bounded queue: a client that stops reading fills it, its
    // results are dropped (latest wins), and a write stuck for long closes the connection.
    let (out, mut out_rx) = mpsc::channel::<Message>(8);
    let writer = tokio::spawn(async move {
        while let Some(m) = out_rx.recv().await {
            let close = matches!(m, Message::Close(_));
            match tokio::time::timeout(Duration::from_secs(10), sink.send(m)).await {
                Ok(Ok(())) if !close => {}
                Ok(Ok(())) => break,
                Ok(Err(e)) => {
                    tracing::info!(error = %e, "stream write failed; closing");
                    break;
                }
                Err(_) => {
                    tracing::warn!("stream client has not read for 10 s; closing");
                    break;
                }
            }
        }
        let _ = sink.close().await;
    });
    let settings = Settings { query: None, mode: Mode::Continuous, top_k: 1, min_score: 0.0, min_confidence: None, clahe: None, intrinsics: None, depth_scale: None, clouds: false };
    let slot = Arc::new(Mutex::new(Slot { newest: None, skipped: 0, triggered: false, last: None, settings, closed: false }));
    let wake = Arc::new(Notify::new());
    let _ = out.send(event(&Event::Hello { protocol: protocol::VERSION, model: app.info.model.clone(), max_message_bytes: app.ws.max_message_bytes })).await;
    let worker = tokio::spawn(work(app.clone(), slot.clone(), wake.clone(), out.clone()));
    let mut ping = tokio::time::interval(Duration::from_secs(app.ws.ping_interval_s.max(1)));
    ping.tick().await;
    let idle = Duration::from_secs(app.ws.idle_timeout_s.max(1));
    let mut last_heard = Instant::now();
    loop {
        let msg = tokio::select! {
            m = stream.next() => m,
            _ = ping.tick() => {
                if last_heard.elapsed() > idle {
                    let _ = out.send(Message::Close(Some(CloseFrame { code: 1000, reason: "idle timeout".into() }))).await;
                    break;
                }
                let _ = out.try_send(Message::Ping(Vec::new().into()));
                continue;
            }
            _ = tokio::time::sleep(idle.saturating_sub(last_heard.elapsed())) => {
                let _ = out.send(Message::Close(Some(CloseFrame { code: 1000, reason: "idle timeout".into() }))).await;
                break;
            }
        };
        last_heard = Instant::now();
        match msg {
            None | Some(Ok(Message::Close(_))) => break,
            Some(Err(e)) => {
                tracing::info!(error = %e, "stream read failed; closing");
                // Oversized messages surface as read errors: close with 1009 (message too big).
                let text = e.to_string().to_lowercase();
                let too_big = ["too long", "too big", "capacity"].iter().any(|s| text.contains(s));
                let code = if too_big { 1009 } else { 1002 };
                let _ = out.send(Message::Close(Some(CloseFrame { code, reason: e.to_string().chars().take(100).collect::<String>().into() }))).await;
                break;
            }
            Some(Ok(Message::Binary(b))) => match protocol::parse_frame(&b) {
                Ok(frame) => {
                    let mut s = slot.lock().await;
                    if s.newest.is_some() {
                        s.skipped += 1;
                    }
                    // Continuous mode grounds the newest frame; on_query keeps it for the next query.
                    let now = Instant::now();
                    match s.settings.mode {
                        Mode::Continuous => s.newest = Some((frame, now)),
                        Mode::OnQuery => s.last = Some((frame, now)),
                    }
                    drop(s);
                    wake.notify_one();
                }
                Err(e) => {
                    let _ = out.try_send(error_event("invalid_frame", e, None));
                }
            },
            Some(Ok(Message::Text(t))) => match serde_json::from_str::<Control>(&t) {
                Ok(c) => {
                    let reply = apply(&slot, c, app.decoder.confidence.is_some()).await;
                    let _ = out.try_send(reply);
                    wake.notify_one();
                }
                Err(e) => {
                    let _ = out.try_send(error_event("invalid_message", format!("{e}; see docs/websocket.md"), None));
                }
            },
            Some(Ok(_)) => {} // pings are answered by the library; pongs need nothing
        }
    }
    slot.lock().await.closed = true;
    wake.notify_one();
    let _ = worker.await;
    drop(out);
    let _ = writer.await;
}

/// Applies a control message; `calibrated`: whether the model has a confidence a threshold can use.
async fn apply(slot: &Mutex<Slot>, c: Control, calibrated: bool) -> Message {
    let mut s = slot.lock().await;
    match c {
        Control::Query { query } => {
            s.settings.query = Some(query);
            if s.settings.mode == Mode::OnQuery {
                s.triggered = true;
            }
        }
        Control::Config { query, mode, top_k, min_score, min_confidence, clahe, intrinsics, depth_scale, clouds } => {
            if let Some(k) = top_k {
                if !(1..=100).contains(&k) {
                    return error_event("invalid_field", "top_k must be within 1..=100", None);
                }
                s.settings.top_k = k;
            }
            if let Some(m) = min_score {
                if !(0.0..=1.0).contains(&m) {
                    return error_event("invalid_field", "min_score must be within 0..=1", None);
                }
                s.settings.min_score = m;
            }
            if let Some(m) = min_confidence {
                if !(0.0..=1.0).contains(&m) {
                    return error_event("invalid_field", "min_confidence must be within 0..=1", None);
                }
                if !calibrated {
                    return error_event("invalid_field", format!("min_confidence: {}", crate::model::NotCalibrated), None);
                }
                s.settings.min_confidence = Some(m);
            }
            if let Some(k) = intrinsics {
                if let Err(e) = input::depth::check(k, "intrinsics") {
                    return error_event("invalid_field", e, None);
                }
                s.settings.intrinsics = Some(k);
            }
            if let Some(d) = depth_scale {
                if !(d > 0.0 && d.is_finite()) {
                    return error_event("invalid_field", "depth_scale must be positive", None);
                }
                s.settings.depth_scale = Some(d);
            }
            if query.is_some() {
                s.settings.query = query;
            }
            if let Some(m) = mode {
                s.settings.mode = m;
                s.newest = None;
            }
            s.settings.clahe = clahe.or(s.settings.clahe);
            s.settings.clouds = clouds.unwrap_or(s.settings.clouds);
        }
    }
    let st = &s.settings;
    event(&Event::Config { query: st.query.clone(), mode: st.mode, top_k: st.top_k, clouds: st.clouds })
}

/// Decodes a frame's payloads.
fn decode(f: &Frame, st: &Settings, max_pixels: u64) -> Result<(RgbFrame, Option<(DepthFrame, Intrinsics)>), InputError> {
    let rgb = match f.rgb_encoding {
        RgbEncoding::Raw => RgbFrame { width: f.width as u32, height: f.height as u32, pixels: f.rgb.clone() },
        _ => input::image::decode_rgb(&f.rgb, max_pixels)?,
    };
    let depth = match f.depth_encoding {
        DepthEncoding::None => None,
        DepthEncoding::Png16 => Some(input::depth::decode(&f.depth, st.depth_scale, max_pixels)?),
        DepthEncoding::RawU16 => {
            let per_unit = 1.0 / st.depth_scale.unwrap_or(1000.0);
            let metres = f.depth.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).map(|v| if v == 0 { f32::NAN } else { v as f32 * per_unit }).collect();
            Some(DepthFrame { width: f.width as u32, height: f.height as u32, metres })
        }
    };
    let depth = match depth {
        Some(d) => {
            let k = input::depth::resolve(&d, rgb.width, rgb.height, st.intrinsics)?;
            Some((d, k))
        }
        None => None,
    };
    Ok((rgb, depth))
}

async fn work(app: Arc<AppState>, slot: Arc<Mutex<Slot>>, wake: Arc<Notify>, out: mpsc::Sender<Message>) {
    loop {
        wake.notified().await;
        loop {
            let (frame, arrived, skipped, st) = {
                let mut s = slot.lock().await;
                if s.closed {
                    return;
                }
                if s.settings.query.is_none() {
                    break;
                }
                let job = match s.settings.mode {
                    Mode::Continuous => s.newest.take(),
                    Mode::OnQuery if s.triggered => {
                        s.triggered = false;
                        s.last.clone()
                    }
                    Mode::OnQuery => None,
                };
                let Some((frame, arrived)) = job else { break };
                let skipped = std::mem::take(&mut s.skipped);
                (frame, arrived, skipped, s.settings.clone())
            };
            let limits = app.limits;
            let id = frame.id;
            let st2 = st.clone();
            let decoded = tokio::task::spawn_blocking(move || decode(&frame, &st2, limits.image_pixels).map(|d| (d, frame.timestamp_us))).await;
            let ((rgb, depth), ts) = match decoded {
                Ok(Ok(d)) => d,
                Ok(Err(e)) => {
                    let e = ApiError::from(e);
                    let _ = out.try_send(error_event(e.error_type(), e, Some(id)));
                    continue;
                }
                Err(e) => {
                    let _ = out.try_send(error_event("internal", e, Some(id)));
                    continue;
                }
            };
            let opts = pipeline::Options { top_k: st.top_k, min_score: st.min_score, min_confidence: st.min_confidence, clahe: st.clahe };
            let query = st.query.clone().unwrap_or_default();
            match pipeline::ground(&app, rgb, depth, query, opts, arrived).await {
                Ok(g) => {
                    let cloud = if st.clouds { g.clouds.as_ref().and_then(|c| c.first()).and_then(|c| c.as_ref().ok()).map(|c| ply::write(c, ply::PlyFormat::Binary)) } else { None };
                    let result = event(&Event::Result {
                        frame_id: id,
                        timestamp_us: ts,
                        latency_ms: super::ground::round(arrived.elapsed().as_secs_f64() * 1e3),
                        skipped,
                        ply: cloud.is_some(),
                        result: g.response,
                    });
                    // Result and PLY go together or not at all: a reader that keeps up gets both.
                    if out.capacity() >= 2 {
                        let _ = out.try_send(result);
                        if let Some(p) = cloud {
                            let _ = out.try_send(Message::Binary(p.into()));
                        }
                    } else {
                        app.metrics.skipped.with_label_values(&["ws_slow_reader"]).inc();
                    }
                }
                Err(e) => {
                    let _ = out.try_send(error_event(e.error_type(), &e, Some(id)));
                }
            }
        }
    }
}
