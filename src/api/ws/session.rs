//! One stream's socket: a writer task behind a small bounded queue, the read loop (frames into
//! the slot, control messages applied), server pings, the idle timeout, and the close on server
//! shutdown (1001, after the result in flight has gone out).

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, WebSocket};
use axum::http::HeaderMap;
use futures::{SinkExt, StreamExt};
use tokio::sync::{mpsc, Mutex, Notify, OwnedSemaphorePermit};

use super::protocol::{self, Control, Event};
use super::stream::{apply, error_event, event, notice_event, work, Outgoing, Slot, Thresholds};
use crate::api::access::Role;
use crate::api::error::ApiError;
use crate::api::AppState;
use crate::connection::{ConnectionSocket, SendProgress};
use crate::shutdown::Shutdown;

/// How often the kernel's queue for the client is looked at.
const STALL_CHECK: Duration = Duration::from_millis(500);

fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame { code, reason: reason.chars().take(100).collect::<String>().into() }))
}

/// Writes the queue's messages to the socket in order until a close has gone out or the queue
/// ends (then closes the socket, abandoning the close after `timeout`), or until a write fails
/// or waits longer than `timeout` (a client that does not read): then it returns at once, with
/// no close to wait for, so that the session drops the connection and frees its slot.
async fn write_queue<S>(mut sink: S, mut queue: mpsc::Receiver<Outgoing>, timeout: Duration)
where
    S: futures::Sink<Message> + Unpin,
    S::Error: std::fmt::Display,
{
    while let Some(item) = queue.recv().await {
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
        match tokio::time::timeout(timeout, write).await {
            Ok(Ok(())) if !closing => {}
            Ok(Ok(())) => break,
            Ok(Err(e)) => {
                tracing::info!(error = %e, "stream write failed; dropping the connection");
                return;
            }
            Err(_) => {
                tracing::warn!("stream client has not read for {} s; dropping the connection", timeout.as_secs());
                return;
            }
        }
    }
    let _ = tokio::time::timeout(timeout, sink.close()).await;
}

/// Serves one upgraded stream until the client leaves, idles out, stops reading or the server
/// shuts down. `tcp`: the connection's socket as the kernel sees it, when the listener gave it.
/// `headers` are the upgrade request's: a `capture` message is administration, allowed only to
/// a key (or a server) that allows it (see `api::access`).
pub(super) async fn run(app: Arc<AppState>, socket: WebSocket, headers: HeaderMap, tcp: Option<ConnectionSocket>, permit: OwnedSemaphorePermit) {
    let (sink, mut stream) = socket.split();
    // Outgoing messages pass a small bounded queue: a client that stops reading fills it, its
    // results are dropped (latest wins), and a write stuck for long closes the connection.
    let (out, out_rx) = mpsc::channel::<Outgoing>(8);
    let write_timeout = Duration::from_secs(app.ws.write_timeout_s.max(1));
    let mut writer = tokio::spawn(write_queue(sink, out_rx, write_timeout));
    // Set when the writer has given up on the client (it stopped reading, or the socket broke),
    // or the kernel's queue says it stopped reading: the stream ends then, whatever the client
    // still sends, and its slot is freed.
    let mut client_gone = false;
    let slot = Arc::new(Mutex::new(Slot::default()));
    let wake = Arc::new(Notify::new());
    let mut shutdown = Shutdown::new(app.shutdown.subscribe());
    let _ = out.send(event(&Event::Hello { protocol: protocol::VERSION, model: app.grounder.model().current().name.clone(), max_message_bytes: app.ws.max_message_bytes }).into()).await;
    let worker = tokio::spawn(work(app.clone(), slot.clone(), wake.clone(), out.clone()));
    let mut ping = tokio::time::interval(Duration::from_secs(app.ws.ping_interval_s.max(1)));
    ping.tick().await;
    // A client that stops reading is noticed by the kernel's queue for it long before a write
    // blocks (the buffers on the way take many results first): bytes sent and none acknowledged
    // for the write timeout end the stream like a blocked write does.
    let mut progress = tcp.as_ref().map(SendProgress::new);
    let mut watch = tokio::time::interval(STALL_CHECK);
    let idle = Duration::from_secs(app.ws.idle_timeout_s.max(1));
    let mut last_heard = Instant::now();
    // The close to send once the worker has finished, if the server ends the stream.
    let mut goodbye = None;
    loop {
        let msg = tokio::select! {
            m = stream.next() => m,
            _ = &mut writer => {
                client_gone = true;
                break;
            }
            _ = shutdown.recv() => {
                goodbye = Some(close(1001, "server shutting down"));
                break;
            }
            _ = watch.tick() => {
                if let (Some(p), Some(t)) = (progress.as_mut(), tcp.as_ref()) {
                    if p.stalled_for(t, Instant::now()).is_some_and(|d| d >= write_timeout) {
                        tracing::warn!("stream client has taken nothing sent for {} s; dropping the connection", write_timeout.as_secs());
                        client_gone = true;
                        break;
                    }
                }
                continue;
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
                        let _ = out.try_send(notice_event(hint).into());
                    }
                    wake.notify_one();
                }
                Err(e) => {
                    let _ = out.try_send(error_event(&ApiError::InvalidFrame(e), None).into());
                }
            },
            Some(Ok(Message::Text(t))) => match serde_json::from_str::<Control>(&t) {
                Ok(Control::Capture { .. }) if let Err(refused) = app.access.check(Role::Administration, &headers) => {
                    let _ = out.try_send(error_event(&refused, None).into());
                }
                Ok(Control::Capture { query, boxes }) => {
                    // Recorded beside the stream's grounding, its answer queued like any other.
                    let (app, out, slot) = (app.clone(), out.clone(), slot.clone());
                    tokio::spawn(async move {
                        let (frame, settings) = {
                            let s = slot.lock().await;
                            (s.last.as_ref().map(|(f, _)| f.clone()), s.settings.clone())
                        };
                        let id = frame.as_ref().map(|f| f.id);
                        let reply = match super::capture::capture(&app, frame, settings, query, boxes).await {
                            Ok(sample) => event(&Event::Captured { frame_id: id.unwrap_or_default(), sample }),
                            Err(e) => error_event(&e, id),
                        };
                        let _ = out.send(reply.into()).await;
                    });
                }
                Ok(c) => {
                    let thresholds = Thresholds::of(&app.grounder.model().current());
                    let _ = out.try_send(apply(&slot, c, thresholds, &app.limits).await.into());
                    wake.notify_one();
                }
                Err(e) => {
                    let _ = out.try_send(error_event(&ApiError::InvalidMessage(e.to_string()), None).into());
                }
            },
            Some(Ok(_)) => {} // pings are answered by the library; pongs need nothing
        }
    }
    if client_gone {
        // Nothing more can reach this client: the slot is free now, the grounding in flight is
        // abandoned, and returning drops the connection with a reset (no close that waits for a
        // reader who never reads, no bytes the kernel keeps for it).
        drop(permit);
        worker.abort();
        writer.abort();
        if let Some(t) = tcp {
            t.abort_on_close();
        }
        return;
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
    drop(permit);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(s: String) -> Message {
        Message::Text(s.into())
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_result_and_its_ply_go_out_back_to_back_whatever_else_is_queued_at_the_same_time() {
        let (out, queue) = mpsc::channel::<Outgoing>(8);
        let written = Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = futures::sink::unfold(written.clone(), |w, m: Message| async move {
            w.lock().unwrap().push(m);
            tokio::task::yield_now().await;
            Ok::<_, std::convert::Infallible>(w)
        });
        let writer = tokio::spawn(write_queue(Box::pin(sink), queue, Duration::from_secs(5)));
        // Results with PLYs from the worker, other messages from the read loop, racing for places.
        let (a, b) = (out.clone(), out.clone());
        let results = tokio::spawn(async move {
            for i in 0..2000 {
                let _ = a.try_send(Outgoing::ResultWithPly(text(format!("result {i}")), Message::Binary(vec![i as u8].into())));
                tokio::task::yield_now().await;
            }
        });
        let others = tokio::spawn(async move {
            for i in 0..2000 {
                let _ = b.try_send(text(format!("other {i}")).into());
                tokio::task::yield_now().await;
            }
        });
        results.await.unwrap();
        others.await.unwrap();
        drop(out);
        writer.await.unwrap();
        let written = written.lock().unwrap();
        let mut pairs = 0;
        for (k, m) in written.iter().enumerate() {
            let is_result = matches!(m, Message::Text(t) if t.starts_with("result"));
            let is_ply = matches!(m, Message::Binary(_));
            if is_result {
                assert!(matches!(written.get(k + 1), Some(Message::Binary(_))), "result at {k} not followed by its PLY");
                pairs += 1;
            }
            if is_ply {
                assert!(k > 0 && matches!(&written[k - 1], Message::Text(t) if t.starts_with("result")), "PLY at {k} without its result");
            }
        }
        assert!(pairs > 10, "only {pairs} results went out");
    }

    #[tokio::test]
    async fn a_client_that_never_reads_is_given_up_at_the_write_timeout_without_waiting_for_a_close() {
        let (out, queue) = mpsc::channel::<Outgoing>(8);
        // A socket whose writes never complete.
        let stuck = futures::sink::unfold((), |(), _m: Message| futures::future::pending::<Result<(), std::convert::Infallible>>());
        let start = Instant::now();
        let writer = tokio::spawn(write_queue(Box::pin(stuck), queue, Duration::from_millis(300)));
        out.send(text("result".into()).into()).await.unwrap();
        out.send(close(1000, "bye").into()).await.unwrap();
        tokio::time::timeout(Duration::from_secs(2), writer).await.expect("the writer must give up").unwrap();
        // One timeout, not a second one spent on a close the client will never read.
        assert!(start.elapsed() < Duration::from_millis(550), "took {:?}", start.elapsed());
    }
}
