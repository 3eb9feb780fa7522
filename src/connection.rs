//! What the kernel knows of one accepted TCP connection, for the streams that must tell a client
//! that has stopped reading from one that is merely slow, and drop it without waiting for it.
//!
//! A write into a socket completes as soon as the kernel has buffered it, so a client that never
//! reads is only noticed by a blocked write once every buffer on the way is full; until then the
//! server has nothing to time out. The kernel knows better: bytes it has sent and the client has
//! not acknowledged (a zero receive window acknowledges nothing) stay queued. [`SendProgress`]
//! watches that queue and the acknowledged byte count; [`ConnectionSocket::abort_on_close`]
//! makes the close a reset, so that the kernel frees the queued bytes at once too.

use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant};

/// A handle on an accepted connection's socket, put in each of its requests' extensions by the
/// listener. Valid while that connection is open: a stream uses it only while it holds the
/// connection (the upgraded socket), so the descriptor cannot have been closed and reused.
#[derive(Clone, Copy, Debug)]
pub struct ConnectionSocket {
    /// The socket's descriptor (owned by the connection, not by this handle).
    fd: RawFd,
}

/// The head of Linux's `struct tcp_info` up to `tcpi_bytes_acked` (the layout only grows at
/// its end; older kernels return less, and then no progress can be read).
#[repr(C)]
#[derive(Default)]
struct TcpInfoHead {
    /// State, options and window-scale bytes.
    head: [u8; 8],
    /// `tcpi_rto` to `tcpi_total_retrans`.
    counters: [u32; 24],
    /// `tcpi_pacing_rate`.
    pacing_rate: u64,
    /// `tcpi_max_pacing_rate`.
    max_pacing_rate: u64,
    /// `tcpi_bytes_acked`: bytes the client has acknowledged, all told.
    bytes_acked: u64,
}

impl ConnectionSocket {
    /// The handle of `stream`'s socket.
    pub fn of(stream: &impl AsRawFd) -> Self {
        Self { fd: stream.as_raw_fd() }
    }

    /// Bytes written and not yet acknowledged by the client (sent or still to send).
    pub fn queued_bytes(&self) -> Option<u64> {
        let mut n: libc::c_int = 0;
        // SAFETY: SIOCOUTQ writes one int; the descriptor is open (see the type's doc).
        let rc = unsafe { libc::ioctl(self.fd, libc::TIOCOUTQ, &mut n) };
        (rc == 0).then_some(n.max(0) as u64)
    }

    /// Bytes the client has acknowledged since the connection opened.
    pub fn acknowledged_bytes(&self) -> Option<u64> {
        let mut info = TcpInfoHead::default();
        let mut len = std::mem::size_of::<TcpInfoHead>() as libc::socklen_t;
        // SAFETY: the kernel writes at most `len` bytes into `info`; the descriptor is open.
        let rc = unsafe { libc::getsockopt(self.fd, libc::IPPROTO_TCP, libc::TCP_INFO, (&mut info as *mut TcpInfoHead).cast(), &mut len) };
        (rc == 0 && len as usize >= std::mem::size_of::<TcpInfoHead>()).then_some(info.bytes_acked)
    }

    /// Makes the socket's close a reset (SO_LINGER 0): the kernel drops what is queued for the
    /// client at once instead of holding it for a reader that never reads.
    pub fn abort_on_close(&self) {
        let linger = libc::linger { l_onoff: 1, l_linger: 0 };
        // SAFETY: a plain setsockopt of a `linger` on an open descriptor.
        let _ = unsafe { libc::setsockopt(self.fd, libc::SOL_SOCKET, libc::SO_LINGER, (&linger as *const libc::linger).cast(), std::mem::size_of::<libc::linger>() as libc::socklen_t) };
    }
}

/// Whether a connection's client is still taking what is sent: progress means acknowledged
/// bytes, so a client with a zero receive window makes none however long the server waits.
#[derive(Debug)]
pub struct SendProgress {
    /// Acknowledged bytes at the last look.
    acked: u64,
    /// Since when bytes have waited with none acknowledged (None: nothing waiting, or progress).
    waiting_since: Option<Instant>,
}

impl SendProgress {
    /// Starts watching from the socket's current count.
    pub fn new(socket: &ConnectionSocket) -> Self {
        Self { acked: socket.acknowledged_bytes().unwrap_or(0), waiting_since: None }
    }

    /// Looks at the socket now; returns how long bytes have waited without any acknowledged,
    /// or None while the client takes them (or nothing waits, or the kernel does not say).
    pub fn stalled_for(&mut self, socket: &ConnectionSocket, now: Instant) -> Option<Duration> {
        let (Some(queued), Some(acked)) = (socket.queued_bytes(), socket.acknowledged_bytes()) else { return None };
        self.observe(queued, acked, now)
    }

    /// [`Self::stalled_for`] from the two counts.
    fn observe(&mut self, queued: u64, acked: u64, now: Instant) -> Option<Duration> {
        if queued == 0 || acked != self.acked {
            self.acked = acked;
            self.waiting_since = None;
            return None;
        }
        Some(now - *self.waiting_since.get_or_insert(now))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waiting_bytes_with_none_acknowledged_count_as_a_stall_until_any_are_acknowledged() {
        let t0 = Instant::now();
        let s = |secs: u64| t0 + Duration::from_secs(secs);
        let mut p = SendProgress { acked: 100, waiting_since: None };
        assert_eq!(p.observe(0, 100, s(0)), None, "nothing waiting is no stall");
        assert_eq!(p.observe(500, 100, s(1)), Some(Duration::ZERO));
        assert_eq!(p.observe(900, 100, s(4)), Some(Duration::from_secs(3)), "more written, none taken");
        assert_eq!(p.observe(900, 150, s(5)), None, "a slow reader that takes anything makes progress");
        assert_eq!(p.observe(900, 150, s(6)), Some(Duration::ZERO), "and the clock starts again");
    }

    #[test]
    fn a_socket_reports_its_queue_and_acknowledged_bytes_and_a_client_that_reads_acknowledges_them() {
        use std::io::{Read, Write};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let mut client = std::net::TcpStream::connect(listener.local_addr().unwrap()).unwrap();
        let (mut server, _) = listener.accept().unwrap();
        let socket = ConnectionSocket::of(&server);
        let before = socket.acknowledged_bytes().expect("this kernel reports tcpi_bytes_acked");
        server.write_all(&[7u8; 1000]).unwrap();
        let mut got = [0u8; 1000];
        client.read_exact(&mut got).unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        while socket.queued_bytes() != Some(0) && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(socket.queued_bytes(), Some(0));
        assert_eq!(socket.acknowledged_bytes().unwrap() - before, 1000);
    }
}
