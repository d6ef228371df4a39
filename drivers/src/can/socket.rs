//! The SocketCAN encoder driver: a raw CAN (or CAN FD) socket with kernel receive
//! timestamps, kernel filters and error frames, that survives interface down/up and removal.
//!
//! - Timestamps: `SO_TIMESTAMPNS` (CLOCK_REALTIME, taken when the kernel queued the frame)
//!   converted to CLOCK_MONOTONIC with [`RealtimeToMonotonic`].
//! - Interface down (`ENETDOWN`): the socket stays bound to the interface and the kernel
//!   resumes delivery when it comes back up, so the socket is kept; only frames sent while
//!   it was down are lost.
//! - Interface removed or any other socket error: the socket is dropped and reopened with
//!   exponential back-off between `reconnect_min_ms` and `reconnect_max_ms`.
//! - Bus-off arrives as an error frame and is counted; recovery is the controller's
//!   (configure `restart-ms` on the interface).

use std::io::{self, ErrorKind};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant, UNIX_EPOCH};

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use shm_types::InputCounters;
use socketcan::{
    id::ERR_MASK_ALL, CanFdSocket, CanFilter, CanSocket, EmbeddedFrame, Frame, Socket, SocketOptions,
};

use super::config::{CanConfig, ConfigError};
use super::decode::{FrameDecoder, JointReading, RawFrame, Rejection};
use crate::clock::{monotonic_ns, RealtimeToMonotonic};

/// Classic or FD socket, chosen by `CanConfig::fd`.
enum CanSock {
    Classic(CanSocket),
    Fd(CanFdSocket),
}

impl CanSock {
    fn open(config: &CanConfig, filters: &[(u32, u32)]) -> io::Result<Self> {
        let filters: Vec<CanFilter> = filters.iter().map(|&(id, mask)| CanFilter::new(id, mask)).collect();
        let filters = config.kernel_filter.then_some(filters.as_slice());
        if config.fd {
            let s = CanFdSocket::open(&config.interface)?;
            configure(&s, filters)?;
            Ok(CanSock::Fd(s))
        } else {
            let s = CanSocket::open(&config.interface)?;
            configure(&s, filters)?;
            Ok(CanSock::Classic(s))
        }
    }

    /// One frame (its `time_ns` still 0) and its CLOCK_REALTIME receive time in ns, when the
    /// kernel attached one.
    fn read(&self) -> io::Result<(RawFrame, Option<u64>)> {
        let (frame, ts) = match self {
            CanSock::Classic(s) => {
                let (f, ts) = s.read_frame_with_timestamps()?;
                (RawFrame::new(f.id_word(), f.data(), 0), ts)
            }
            CanSock::Fd(s) => {
                let (f, ts) = s.read_frame_with_timestamps()?;
                (RawFrame::new(f.id_word(), f.data(), 0), ts)
            }
        };
        let realtime = ts.socket.and_then(|t| t.duration_since(UNIX_EPOCH).ok()).map(|d| d.as_nanos() as u64);
        Ok((frame, realtime))
    }

    fn raw_fd(&self) -> RawFd {
        match self {
            CanSock::Classic(s) => s.as_raw_fd(),
            CanSock::Fd(s) => s.as_raw_fd(),
        }
    }
}

/// Non-blocking, SO_TIMESTAMPNS, all error classes, and the kernel filters when given.
fn configure<S: Socket + SocketOptions>(s: &S, filters: Option<&[CanFilter]>) -> io::Result<()> {
    s.set_recv_timestamp(true)?;
    s.set_error_mask(ERR_MASK_ALL)?;
    if let Some(f) = filters {
        s.set_filters(f)?;
    }
    s.set_nonblocking(true)
}

/// Waits until `fd` is readable or `timeout` passes (`Ok(false)`). A pending socket error
/// (POLLERR, e.g. `ENETDOWN` when the interface goes down) is read and thereby cleared with
/// `SO_ERROR` and returned as `Err`: a non-blocking `recv` would never report it, and poll
/// would keep waking on it.
fn wait_readable(fd: RawFd, timeout: Duration) -> io::Result<bool> {
    let mut pfd = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: one valid pollfd for the duration of the call.
    let rc = unsafe { libc::poll(&mut pfd, 1, ms) };
    if rc < 0 {
        let e = io::Error::last_os_error();
        return if e.kind() == ErrorKind::Interrupted { Ok(false) } else { Err(e) };
    }
    if pfd.revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0 {
        let mut err: libc::c_int = 0;
        let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
        // SAFETY: `err`/`len` are valid for writing an int-sized option.
        let rc = unsafe {
            libc::getsockopt(
                fd,
                libc::SOL_SOCKET,
                libc::SO_ERROR,
                (&mut err as *mut libc::c_int).cast(),
                &mut len,
            )
        };
        if rc < 0 {
            return Err(io::Error::last_os_error());
        }
        if err != 0 {
            return Err(io::Error::from_raw_os_error(err));
        }
        if pfd.revents & libc::POLLNVAL != 0 {
            return Err(io::Error::from_raw_os_error(libc::EBADF));
        }
    }
    Ok(rc > 0 && pfd.revents & libc::POLLIN != 0)
}

/// The driver's current socket as an iceoryx2 WaitSet attachment (it does not own the
/// descriptor). The socket is replaced when the driver reconnects, so an attachment is only
/// valid while [`CanEncoderDriver::generation`] is unchanged; re-attach when it changes.
#[derive(Debug)]
pub struct CanWaitable {
    fd: FileDescriptor,
}

impl FileDescriptorBased for CanWaitable {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for CanWaitable {}

/// Joint readings from a SocketCAN interface.
pub struct CanEncoderDriver {
    config: CanConfig,
    decoder: FrameDecoder,
    socket: Option<CanSock>,
    clock: RealtimeToMonotonic,
    counters: InputCounters,
    backoff: Duration,
    next_attempt: Instant,
    last_rejection: Option<Rejection>,
    generation: u64,
}

impl CanEncoderDriver {
    /// Validates `config`; the socket is opened by the first [`Self::poll`] (and reopened
    /// by later ones after a failure), so a missing interface at start-up is not fatal.
    pub fn new(config: CanConfig) -> Result<Self, ConfigError> {
        let decoder = FrameDecoder::from_config(&config)?;
        Ok(Self {
            backoff: Duration::from_millis(config.reconnect_min_ms),
            config,
            decoder,
            socket: None,
            clock: RealtimeToMonotonic::new(),
            counters: InputCounters::default(),
            next_attempt: Instant::now(),
            last_rejection: None,
            generation: 0,
        })
    }

    /// The socket is open.
    pub fn is_connected(&self) -> bool {
        self.socket.is_some()
    }

    /// Counters of decoded and rejected frames and of interruptions.
    pub fn counters(&self) -> InputCounters {
        self.counters
    }

    /// The most recent rejection, for diagnostics.
    pub fn last_rejection(&self) -> Option<Rejection> {
        self.last_rejection
    }

    /// File descriptor to wait on (e.g. in an iceoryx2 WaitSet), while connected.
    pub fn raw_fd(&self) -> Option<RawFd> {
        self.socket.as_ref().map(CanSock::raw_fd)
    }

    /// Number of times the socket was opened; changes exactly when [`Self::waitable`]'s
    /// descriptor does.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The socket, for an iceoryx2 WaitSet (`attach_notification`), while connected. When it
    /// wakes, call [`Self::poll`] with a zero timeout.
    pub fn waitable(&self) -> Option<CanWaitable> {
        self.raw_fd().and_then(FileDescriptor::non_owning_new).map(|fd| CanWaitable { fd })
    }

    /// Waits up to `timeout` for frames, decodes every frame queued and appends the
    /// readings to `out`; returns the number of frames processed (decoded or rejected).
    pub fn poll(&mut self, timeout: Duration, out: &mut Vec<JointReading>) -> usize {
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if self.socket.is_none() && now >= self.next_attempt {
                self.try_open();
            }
            let Some(fd) = self.raw_fd() else {
                let wake = deadline.min(self.next_attempt);
                if wake > now {
                    std::thread::sleep(wake - now);
                }
                if Instant::now() >= deadline {
                    return 0;
                }
                continue;
            };
            match wait_readable(fd, deadline.saturating_duration_since(now)) {
                Ok(true) => {
                    let n = self.drain(out);
                    if n > 0 || Instant::now() >= deadline {
                        return n;
                    }
                }
                Ok(false) => return 0,
                Err(e) => self.lost(e),
            }
        }
    }

    /// Reads every queued frame.
    fn drain(&mut self, out: &mut Vec<JointReading>) -> usize {
        let mut n = 0;
        while let Some(sock) = &self.socket {
            match sock.read() {
                Ok((mut frame, realtime)) => {
                    // The kernel stamps every frame once SO_TIMESTAMPNS is on; the read time
                    // is only a fallback should a stamp ever be missing.
                    frame.time_ns = match realtime {
                        Some(rt) => self.clock.to_monotonic(rt),
                        None => monotonic_ns(),
                    };
                    match self.decoder.decode(&frame, out) {
                        Ok(()) => self.counters.can_decoded += 1,
                        Err(r) => {
                            tracing::debug!(interface = %self.config.interface, "CAN frame skipped: {r}");
                            r.count(&mut self.counters);
                            self.last_rejection = Some(r);
                        }
                    }
                    n += 1;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => {
                    self.lost(e);
                    break;
                }
            }
        }
        n
    }

    /// Handles a socket error: keep the socket through an interface down, reopen otherwise.
    fn lost(&mut self, e: io::Error) {
        self.counters.can_interruptions += 1;
        if e.raw_os_error() == Some(libc::ENETDOWN) {
            tracing::warn!(interface = %self.config.interface, "CAN interface down; waiting for it to come up");
            return;
        }
        tracing::warn!(interface = %self.config.interface, "CAN socket lost ({e}); reconnecting");
        self.socket = None;
        self.backoff = Duration::from_millis(self.config.reconnect_min_ms);
        self.next_attempt = Instant::now() + self.backoff;
    }

    fn try_open(&mut self) {
        match CanSock::open(&self.config, &self.decoder.kernel_filters()) {
            Ok(s) => {
                tracing::info!(interface = %self.config.interface, "CAN socket open");
                self.socket = Some(s);
                self.generation += 1;
                self.clock = RealtimeToMonotonic::new();
                self.backoff = Duration::from_millis(self.config.reconnect_min_ms);
            }
            Err(e) => {
                tracing::warn!(
                    interface = %self.config.interface,
                    "cannot open CAN socket ({e}); retrying in {:?}",
                    self.backoff
                );
                self.next_attempt = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(Duration::from_millis(self.config.reconnect_max_ms));
            }
        }
    }
}
