//! Accepting connections, with the protections `axum::serve` does not give: a cap on open
//! connections (one over it is closed at once), a deadline for a request's headers (a client that
//! trickles them, or sits silent on a connection, is closed), and a drain that stops accepting,
//! lets each connection finish the request it is on, and waits for them.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::TcpListener;
use tokio::sync::{watch, Semaphore};
use tower::ServiceExt;

use crate::connection::ConnectionSocket;

/// What a connection may hold.
#[derive(Clone, Copy, Debug)]
pub struct ConnectionLimits {
    /// Most connections open at once (WebSocket streams, once upgraded, count under their own cap).
    pub max_connections: usize,
    /// Longest a client may take to send a request's headers, from the connection's start or the
    /// end of its previous answer.
    pub header_timeout: Duration,
}

/// The connections open, to wait for once accepting has stopped.
pub struct Draining {
    /// One permit per connection slot; all of them back means every connection has closed.
    slots: Arc<Semaphore>,
    /// The cap, to take every slot back.
    max: usize,
}

impl Draining {
    /// Resolves once every connection has finished its request in flight and closed.
    pub async fn wait(self) {
        let _ = self.slots.acquire_many(u32::try_from(self.max).unwrap_or(u32::MAX)).await;
    }
}

/// Serves `app` on `listener` until `stop` resolves, then tells every connection to finish the
/// request it is on and close; the returned [`Draining`] says when they have.
pub async fn serve(listener: TcpListener, app: Router, limits: ConnectionLimits, stop: impl Future<Output = ()>) -> std::io::Result<Draining> {
    let max = limits.max_connections.max(1);
    let slots = Arc::new(Semaphore::new(max));
    let (closing, closing_rx) = watch::channel(false);
    tokio::pin!(stop);
    loop {
        let (stream, _) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                // Out of file descriptors or a connection reset before it was accepted: go on.
                Err(e) => {
                    tracing::warn!(error = %e, "accepting a connection failed");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                }
            },
            _ = &mut stop => break,
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            // Over the cap: closed at once, before any of it is read.
            drop(stream);
            continue;
        };
        let _ = stream.set_nodelay(true);
        // The streams read the kernel's view of their connection from it (api/ws/session.rs).
        let socket = ConnectionSocket::of(&stream);
        let (app, mut closing) = (app.clone(), closing_rx.clone());
        let service = hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
            req.extensions_mut().insert(socket);
            app.clone().oneshot(req.map(axum::body::Body::new))
        });
        tokio::spawn(async move {
            let _slot = slot;
            let mut http = hyper::server::conn::http1::Builder::new();
            http.timer(TokioTimer::new()).header_read_timeout(limits.header_timeout);
            let conn = http.serve_connection(TokioIo::new(stream), service).with_upgrades();
            tokio::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => return,
                _ = closing.wait_for(|c| *c) => conn.as_mut().graceful_shutdown(),
            }
            let _ = conn.await;
        });
    }
    let _ = closing.send(true);
    Ok(Draining { slots, max })
}
