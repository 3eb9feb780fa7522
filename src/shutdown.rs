//! Shutdown: the termination signal (SIGTERM or SIGINT), and [`Shutdown`], a listener each
//! long-lived task (a WebSocket stream) holds on the server's shutdown broadcast, so it can
//! finish what it is doing and close cleanly.

use tokio::sync::broadcast;

/// Resolves on the first termination signal.
pub async fn signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

/// Listens for the server's shutdown broadcast.
pub struct Shutdown {
    /// True once the broadcast has been heard.
    is_shutdown: bool,
    /// The receiving half of the broadcast; a value or a closed channel both mean "shut down".
    notify: broadcast::Receiver<()>,
}

impl Shutdown {
    /// A listener on `notify`.
    pub fn new(notify: broadcast::Receiver<()>) -> Self {
        Self { is_shutdown: false, notify }
    }

    /// Whether shutdown has been heard.
    pub fn is_shutdown(&self) -> bool {
        self.is_shutdown
    }

    /// Waits for the shutdown broadcast (at once if it was heard already).
    pub async fn recv(&mut self) {
        if self.is_shutdown {
            return;
        }
        let _ = self.notify.recv().await;
        self.is_shutdown = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn every_listener_hears_the_broadcast_once_and_remembers_it() {
        let (tx, _) = broadcast::channel(1);
        let (mut a, mut b) = (Shutdown::new(tx.subscribe()), Shutdown::new(tx.subscribe()));
        assert!(!a.is_shutdown());
        tx.send(()).unwrap();
        a.recv().await;
        b.recv().await;
        assert!(a.is_shutdown() && b.is_shutdown());
        a.recv().await; // returns at once
    }
}
