//! The two channels of an FCI connection: TCP frames (header with a u32 size at a known
//! offset) and datagrams, both into fixed buffers, nothing allocated per message.

use crate::error::FciError;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

/// The largest TCP frame either side reads; anything larger is a protocol error.
pub const MAX_FRAME: usize = 512;

/// TCP with framing: a message's `size` (u32 LE at `size_at`) says where it ends.
pub struct FramedTcp {
    pub stream: TcpStream,
    size_at: usize,
    buf: [u8; 2 * MAX_FRAME],
    len: usize,
    /// Bytes of the frame handed out last, dropped at the next read.
    taken: usize,
}

impl FramedTcp {
    pub fn new(stream: TcpStream, size_at: usize) -> Result<Self, FciError> {
        stream.set_nodelay(true).map_err(FciError::network("TCP_NODELAY"))?;
        Ok(Self { stream, size_at, buf: [0; 2 * MAX_FRAME], len: 0, taken: 0 })
    }

    pub fn send(&mut self, bytes: &[u8]) -> Result<(), FciError> {
        self.stream.write_all(bytes).map_err(|e| match e.kind() {
            ErrorKind::BrokenPipe | ErrorKind::ConnectionReset => FciError::Closed,
            _ => FciError::Network { what: "TCP send".into(), source: e },
        })
    }

    /// The next whole frame, waiting at most `timeout` (zero: only what has arrived).
    /// `Ok(None)`: none yet. A peer that closed is [`FciError::Closed`].
    pub fn next(&mut self, timeout: Duration) -> Result<Option<&[u8]>, FciError> {
        if self.taken > 0 {
            self.buf.copy_within(self.taken..self.len, 0);
            self.len -= self.taken;
            self.taken = 0;
        }
        let start = Instant::now();
        loop {
            if let Some(n) = self.whole()? {
                self.taken = n;
                return Ok(Some(&self.buf[..n]));
            }
            let left = timeout.saturating_sub(start.elapsed());
            if !self.fill(left)? {
                return Ok(None);
            }
        }
    }

    /// The size of a whole frame at the front, if one is there.
    fn whole(&self) -> Result<Option<usize>, FciError> {
        if self.len < self.size_at + 4 {
            return Ok(None);
        }
        let size = u32::from_le_bytes(self.buf[self.size_at..self.size_at + 4].try_into().expect("4")) as usize;
        if size < self.size_at + 4 {
            return Err(
                crate::protocol::WireError::Short { what: "TCP frame", need: self.size_at + 4, have: size }.into()
            );
        }
        if size > MAX_FRAME {
            return Err(crate::protocol::WireError::Oversize { what: "TCP frame", max: MAX_FRAME, have: size }.into());
        }
        Ok((self.len >= size).then_some(size))
    }

    /// Read what arrives within `wait`; false if nothing did.
    fn fill(&mut self, wait: Duration) -> Result<bool, FciError> {
        if wait.is_zero() {
            self.stream.set_nonblocking(true).map_err(FciError::network("TCP"))?;
        } else {
            self.stream.set_nonblocking(false).map_err(FciError::network("TCP"))?;
            self.stream.set_read_timeout(Some(wait)).map_err(FciError::network("TCP"))?;
        }
        match self.stream.read(&mut self.buf[self.len..]) {
            Ok(0) => Err(FciError::Closed),
            Ok(n) => {
                self.len += n;
                Ok(true)
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(false),
            Err(e) if matches!(e.kind(), ErrorKind::ConnectionReset | ErrorKind::ConnectionAborted) => {
                Err(FciError::Closed)
            }
            Err(e) => Err(FciError::Network { what: "TCP receive".into(), source: e }),
        }
    }

    /// Whether the peer has closed (libfranka's `tcpThrowIfConnectionClosed`): a
    /// non-blocking peek, one syscall.
    pub fn closed(&self) -> bool {
        let mut b = [0u8; 1];
        let _ = self.stream.set_nonblocking(true);
        matches!(self.stream.peek(&mut b), Ok(0))
    }
}

/// A datagram socket with a receive buffer one byte larger than the largest message,
/// so that an oversize datagram is seen as such.
pub struct Datagrams<const B: usize> {
    pub socket: UdpSocket,
    pub buf: [u8; B],
    /// The socket's current wait (None: non-blocking), to set it only when it changes.
    wait: Option<Duration>,
}

impl<const B: usize> Datagrams<B> {
    pub fn bind(addr: SocketAddr) -> Result<Self, FciError> {
        let socket = UdpSocket::bind(addr).map_err(FciError::network(format!("UDP bind {addr}")))?;
        socket.set_nonblocking(true).map_err(FciError::network("UDP"))?;
        Ok(Self { socket, buf: [0; B], wait: None })
    }

    /// One datagram within `wait` (zero: only one already there): its length and sender.
    pub fn recv(&mut self, wait: Duration) -> Result<Option<(usize, SocketAddr)>, FciError> {
        let want = (!wait.is_zero()).then_some(wait);
        if want != self.wait {
            match want {
                None => self.socket.set_nonblocking(true).map_err(FciError::network("UDP"))?,
                Some(w) => {
                    if self.wait.is_none() {
                        self.socket.set_nonblocking(false).map_err(FciError::network("UDP"))?;
                    }
                    self.socket.set_read_timeout(Some(w)).map_err(FciError::network("UDP"))?;
                }
            }
            self.wait = want;
        }
        match self.socket.recv_from(&mut self.buf) {
            Ok((n, from)) => Ok(Some((n, from))),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(None),
            // A previous send to a closed port (ICMP unreachable) surfaces here on Linux.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => Ok(None),
            Err(e) => Err(FciError::Network { what: "UDP receive".into(), source: e }),
        }
    }
}
