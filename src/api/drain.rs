//! Refusals that reach a client still uploading. A request refused before its body is read (a
//! wrong key, a full queue, a body over the limit) is answered at once, but a body left unread
//! makes the server's socket close with bytes pending, and the client, still sending, sees a
//! connection reset instead of the answer. Every request body is wrapped so that, dropped unread,
//! the rest of it is read and thrown away behind the answer, within a bound of bytes and time.

use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes};
use futures::StreamExt;
use http_body::{Frame, SizeHint};

/// A request body that, dropped before its end, drains the rest in the background.
pub(crate) struct Draining {
    /// The body; taken by the drain when this is dropped unfinished.
    inner: Option<Body>,
    /// Bytes read from it so far, by whoever read them.
    read: usize,
    /// Most bytes of the body read in all: a body announced larger is cut off at once, and one
    /// that turns out larger is cut off after it (the client sees a reset).
    most: usize,
    /// Longest the drain reads, so that a client trickling its body cannot hold it forever.
    within: Duration,
}

impl Draining {
    /// `body`, drained when dropped unread, to `most` bytes in all and for `within` at most.
    pub(crate) fn new(body: Body, most: usize, within: Duration) -> Self {
        Self { inner: Some(body), read: 0, most, within }
    }
}

impl http_body::Body for Draining {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let this = self.get_mut();
        let Some(inner) = this.inner.as_mut() else { return Poll::Ready(None) };
        let polled = Pin::new(inner).poll_frame(cx);
        if let Poll::Ready(Some(Ok(frame))) = &polled {
            this.read += frame.data_ref().map_or(0, Bytes::len);
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.as_ref().is_none_or(http_body::Body::is_end_stream)
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.as_ref().map_or_else(|| SizeHint::with_exact(0), http_body::Body::size_hint)
    }
}

impl Drop for Draining {
    fn drop(&mut self) {
        let Some(body) = self.inner.take().filter(|b| !http_body::Body::is_end_stream(b)) else { return };
        let (left, within) = (self.most.saturating_sub(self.read), self.within);
        // A body announced longer than the bound could never be read to its end: cut at once.
        if left == 0 || http_body::Body::size_hint(&body).lower() > left as u64 {
            return;
        }
        if let Ok(runtime) = tokio::runtime::Handle::try_current() {
            runtime.spawn(drain(body, left, within));
        }
    }
}

/// Reads and drops up to `left` more bytes of `body`, for `within` at most.
async fn drain(body: Body, mut left: usize, within: Duration) {
    let mut data = body.into_data_stream();
    let _ = tokio::time::timeout(within, async {
        while left > 0 {
            match data.next().await {
                Some(Ok(chunk)) => left = left.saturating_sub(chunk.len()),
                _ => break,
            }
        }
    })
    .await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use http_body::Body as _;

    /// A body of `chunks` chunks of `size` bytes, and a count of the chunks taken from it.
    fn counted(chunks: usize, size: usize) -> (Body, std::sync::Arc<std::sync::atomic::AtomicUsize>) {
        let taken = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let t = taken.clone();
        let stream = futures::stream::iter((0..chunks).map(move |_| {
            t.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            Ok::<_, std::io::Error>(Bytes::from(vec![0u8; size]))
        }));
        (Body::from_stream(stream), taken)
    }

    #[tokio::test]
    async fn a_body_dropped_unread_is_read_to_its_end_behind_the_answer_and_no_further_than_the_bound() {
        let (body, taken) = counted(10, 1000);
        drop(Draining::new(body, 1 << 20, Duration::from_secs(5)));
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(taken.load(std::sync::atomic::Ordering::SeqCst), 10, "the whole body was read");
        let (body, taken) = counted(10, 1000);
        drop(Draining::new(body, 3500, Duration::from_secs(5)));
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(taken.load(std::sync::atomic::Ordering::SeqCst), 4, "read to the bound, not past it");
    }

    #[tokio::test]
    async fn a_body_read_by_its_handler_counts_toward_the_bound() {
        let (body, taken) = counted(10, 1000);
        let mut d = Draining::new(body, 5000, Duration::from_secs(5));
        for _ in 0..3 {
            std::future::poll_fn(|cx| Pin::new(&mut d).poll_frame(cx)).await.unwrap().unwrap();
        }
        drop(d);
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(taken.load(std::sync::atomic::Ordering::SeqCst), 5);
    }
}
