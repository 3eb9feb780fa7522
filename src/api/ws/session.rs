//! One stream's socket: a writer task behind a small bounded queue, the read loop (frames into
//! the slot, control messages applied), server pings, the idle timeout, and the close on server
//! shutdown (1001, after the result in flight has gone out).

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, WebSocket};
use futures::{SinkExt, StreamExt};
use tokio::sync::{mpsc, Mutex, Notify, OwnedSemaphorePermit};

use super::protocol::{self, Control, Event};
use super::stream::{apply, error_event, event, work, Outgoing, Slot};
use crate::api::error::ApiError;
use crate::api::AppState;
use crate::shutdown::Shutdown;

/// How long a write may wait for a client that does not read before the stream is closed.
const WRITE_TIMEOUT: Duration = Duration::from_secs(10);

fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame { code, reason: reason.chars().take(100).collect::<String>().into() }))
}

/// Serves one upgraded stream until the client leaves, idles out or the server shuts down.
pub(super) async fn run(app: Arc<AppState>, socket: WebSocket, _permit: OwnedSemaphorePermit) {
    let (mut sink, mut stream) = socket.split();
    // Outgoing messages pass a small bounded queue: a client that stops reading fills it, its
    // results are dropped (latest wins), and a write stuck for long closes the connection.
    let (out, mut out_rx) = mpsc::channel::<Outgoing>(8);
    let writer = tokio::spawn(async move {
        while let Some(item) = out_rx.recv().await {
            let (first, then) = match item {
                Outgoing::One(m) => (m, None),
                Outgoing::ResultWithPly(result, ply) => (result, Some(ply)),
            };
            let closing = matches!(first, Message::Close(_));
            let write = async {
                sink.send(first).await?;
                match then {
                    Some(ply) => sink.send(ply).await,
                    None => Ok(()),
                }
            };
            match tokio::time::timeout(WRITE_TIMEOUT, write).await {
                Ok(Ok(())) if !closing => {}
                Ok(Ok(())) => break,
                Ok(Err(e)) => {
                    tracing::info!(error = %e, "stream write failed; closing");
                    break;
                }
                Err(_) => {
                    tracing::warn!("stream client has not read for {} s; closing", WRITE_TIMEOUT.as_secs());
                    break;
                }
            }
        }
        // A client that does not read cannot hold its slot through the close either.
        let _ = tokio::time::timeout(WRITE_TIMEOUT, sink.close()).await;
    });
    let slot = Arc::new(Mutex::new(Slot::default()));
    let wake = Arc::new(Notify::new());
    let mut shutdown = Shutdown::new(app.shutdown.subscribe());
    let _ = out.send(event(&Event::Hello { protocol: protocol::VERSION, model: app.grounder.model().current().name.clone(), max_message_bytes: app.ws.max_message_bytes }).into()).await;
    let worker = tokio::spawn(work(app.clone(), slot.clone(), wake.clone(), out.clone()));
    let mut ping = tokio::time::interval(Duration::from_secs(app.ws.ping_interval_s.max(1)));
    ping.tick().await;
    let idle = Duration::from_secs(app.ws.idle_timeout_s.max(1));
    let mut last_heard = Instant::now();
    // The close to send once the worker has finished, if the server ends the stream.
    let mut goodbye = None;
    loop {
        let msg = tokio::select! {
            m = stream.next() => m,
            _ = shutdown.recv() => {
                goodbye = Some(close(1001, "server shutting down"));
                break;
            }
            _ = ping.tick() => {
                if last_heard.elapsed() > idle {
                    goodbye = Some(close(1000, "idle timeout"));
                    break;
                }
                let _ = out.try_send(Message::Ping(Vec::new().into()).into());
                continue;
            }
            _ = tokio::time::sleep(idle.saturating_sub(last_heard.elapsed())) => {
                goodbye = Some(close(1000, "idle timeout"));
                break;
            }
        };
        // Idle means no frame and no control message: pongs (a library answers pings by itself)
        // and pings do not keep a slot.
        if matches!(msg, Some(Ok(Message::Binary(_) | Message::Text(_)))) {
            last_heard = Instant::now();
        }
        match msg {
            None | Some(Ok(Message::Close(_))) => break,
            Some(Err(e)) => {
                tracing::info!(error = %e, "stream read failed; closing");
                // Oversized messages surface as read errors: close with 1009 (message too big).
                let text = e.to_string().to_lowercase();
                let too_big = ["too long", "too big", "capacity"].iter().any(|s| text.contains(s));
                goodbye = Some(close(if too_big { 1009 } else { 1002 }, &e.to_string()));
                break;
            }
            Some(Ok(Message::Binary(b))) => match protocol::parse_frame(&b) {
                Ok(frame) => {
                    if let Some(hint) = slot.lock().await.offer(frame) {
                        let _ = out.try_send(error_event(&hint, None).into());
                    }
                    wake.notify_one();
                }
                Err(e) => {
                    let _ = out.try_send(error_event(&ApiError::InvalidFrame(e), None).into());
                }
            },
            Some(Ok(Message::Text(t))) => match serde_json::from_str::<Control>(&t) {
                Ok(c) => {
                    let calibrated = app.grounder.model().current().decoder.confidence.is_some();
                    let _ = out.try_send(apply(&slot, c, calibrated, &app.limits).await.into());
                    wake.notify_one();
                }
                Err(e) => {
                    let _ = out.try_send(error_event(&ApiError::InvalidMessage(e.to_string()), None).into());
                }
            },
            Some(Ok(_)) => {} // pings are answered by the library; pongs need nothing
        }
    }
    // The worker finishes the grounding in flight and queues its result before it stops, so the
    // close goes out after it.
    slot.lock().await.closed = true;
    wake.notify_one();
    let _ = worker.await;
    if let Some(m) = goodbye {
        let _ = out.send(m.into()).await;
    }
    drop(out);
    let _ = writer.await;
}
