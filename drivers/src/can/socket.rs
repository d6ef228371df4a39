//! The SocketCAN input: a raw CAN (or CAN FD) socket with kernel receive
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
//! - Frames the kernel dropped because the socket's receive queue was full (the daemon read
//!   too late) are counted from `SO_RXQ_OVFL`: with it on, each frame read carries the
//!   socket's drop count so far, so the frames are read with our own `recvmsg` (the socketcan
//!   crate parses only the timestamps).

use std::io::{self, ErrorKind};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant};

use iceoryx2::prelude::{FileDescriptor, FileDescriptorBased, SynchronousMultiplexing};
use shm_types::InputCounters;
use socketcan::{id::ERR_MASK_ALL, CanFdSocket, CanFilter, CanSocket, Socket, SocketOptions};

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

    fn raw_fd(&self) -> RawFd {
        match self {
            CanSock::Classic(s) => s.as_raw_fd(),
            CanSock::Fd(s) => s.as_raw_fd(),
        }
    }
}

/// The receive queue asked for: about a second of frames at 4 kHz (a frame takes about 1 KB
/// of socket memory). The loop can stall for a while (a buffer persist, the estimator
/// thread holding the core); frames read late keep their kernel receive stamps and align
/// correctly, but a frame dropped on a full queue is gone, and under an emulated CPU the
/// default queue (212 KB) lost half the frames of a 4-joint arm.
const RECEIVE_BUFFER_BYTES: libc::c_int = 4 << 20;

/// Sets an int socket option.
fn set_int_option(fd: RawFd, name: libc::c_int, value: libc::c_int) -> io::Result<()> {
    // SAFETY: an int option on a socket the caller holds open.
    let rc = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            name,
            (&value as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(())
    }
}

/// Non-blocking, SO_TIMESTAMPNS, SO_RXQ_OVFL, a large receive queue, all error classes, and
/// the kernel filters when given.
fn configure<S: Socket + SocketOptions + AsRawFd>(s: &S, filters: Option<&[CanFilter]>) -> io::Result<()> {
    s.set_recv_timestamp(true)?;
    set_int_option(s.as_raw_fd(), libc::SO_RXQ_OVFL, 1)?;
    // SO_RCVBUFFORCE passes net.core.rmem_max where the process may (CAP_NET_ADMIN);
    // otherwise SO_RCVBUF is capped at rmem_max (docs/daemon.md: raise it with sysctl).
    set_int_option(s.as_raw_fd(), libc::SO_RCVBUFFORCE, RECEIVE_BUFFER_BYTES)
        .or_else(|_| set_int_option(s.as_raw_fd(), libc::SO_RCVBUF, RECEIVE_BUFFER_BYTES))?;
    s.set_error_mask(ERR_MASK_ALL)?;
    if let Some(f) = filters {
        s.set_filters(f)?;
    }
    s.set_nonblocking(true)
}

/// One frame as read from a raw CAN socket.
struct Received {
    /// The frame, its `time_ns` still 0.
    frame: RawFrame,
    /// CLOCK_REALTIME receive time in ns, when the kernel attached one (SO_TIMESTAMPNS).
    realtime_ns: Option<u64>,
    /// The socket's count of frames dropped so far, when the kernel attached it (SO_RXQ_OVFL:
    /// only once it is non-zero).
    dropped: Option<u32>,
}

/// `CAN_MTU` and `CANFD_MTU`: the sizes of `struct can_frame` and `struct canfd_frame`, whose
/// id word is at 0, payload length at 4 and payload at 8.
const CAN_MTU: usize = 16;
const CANFD_MTU: usize = 72;

/// Control buffer for the two messages, aligned as `cmsghdr` requires.
#[repr(C, align(8))]
struct Control([u8; 128]);

/// Reads one frame with its timestamp and drop count (`recvmsg`). A datagram of neither
/// frame size (the kernel sends none on a raw CAN socket) is `InvalidData`.
fn receive(fd: RawFd) -> io::Result<Received> {
    let mut buf = [0u8; CANFD_MTU];
    let mut iov = libc::iovec { iov_base: buf.as_mut_ptr().cast(), iov_len: buf.len() };
    let mut control = Control([0; 128]);
    // SAFETY: a zeroed msghdr is valid; it points at the buffers above, which outlive the call.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.0.as_mut_ptr().cast();
    msg.msg_controllen = control.0.len() as _;
    // SAFETY: recvmsg writes only into the buffers msg describes.
    let n = unsafe { libc::recvmsg(fd, &mut msg, 0) };
    if n < 0 {
        return Err(io::Error::last_os_error());
    }
    let n = n as usize;
    let max_len = match n {
        CAN_MTU => 8,
        CANFD_MTU => 64,
        _ => {
            return Err(io::Error::new(
                ErrorKind::InvalidData,
                format!("a {n}-byte datagram is no CAN frame"),
            ))
        }
    };
    let id_word = u32::from_ne_bytes([buf[0], buf[1], buf[2], buf[3]]);
    let len = usize::from(buf[4]).min(max_len);
    let mut received =
        Received { frame: RawFrame::new(id_word, &buf[8..8 + len], 0), realtime_ns: None, dropped: None };
    // SAFETY: the CMSG_* walk stays within msg_control/msg_controllen as the kernel set them;
    // each payload is read unaligned and only when the message is long enough for it.
    unsafe {
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            let (level, kind, len) = ((*c).cmsg_level, (*c).cmsg_type, (*c).cmsg_len as usize);
            let data = libc::CMSG_DATA(c);
            let fits = |size: usize| len >= libc::CMSG_LEN(size as u32) as usize;
            if level == libc::SOL_SOCKET
                && kind == libc::SO_TIMESTAMPNS
                && fits(std::mem::size_of::<libc::timespec>())
            {
                let t = std::ptr::read_unaligned(data.cast::<libc::timespec>());
                received.realtime_ns =
                    u64::try_from(t.tv_sec).ok().map(|s| s * 1_000_000_000 + t.tv_nsec as u64);
            } else if level == libc::SOL_SOCKET && kind == libc::SO_RXQ_OVFL && fits(4) {
                received.dropped = Some(std::ptr::read_unaligned(data.cast::<u32>()));
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
    }
    Ok(received)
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

/// Timestamped frames from a SocketCAN interface, surviving interface down/up and removal:
/// what the encoder driver decodes, and what `ecoself record` records.
pub struct CanFrameReader {
    config: CanConfig,
    filters: Vec<(u32, u32)>,
    socket: Option<CanSock>,
    clock: RealtimeToMonotonic,
    /// `can_interruptions` and `can_rx_overflow`; the rest stay 0.
    counters: InputCounters,
    backoff: Duration,
    next_attempt: Instant,
    generation: u64,
    /// The current socket's drop count as last reported (`SO_RXQ_OVFL`).
    dropped: u32,
}

impl CanFrameReader {
    /// A reader of `config.interface` with `filters` (id, mask) in the kernel when
    /// `config.kernel_filter` is on. The socket is opened by the first [`Self::poll`] (and
    /// reopened by later ones after a failure), so a missing interface is not fatal.
    pub fn new(config: CanConfig, filters: Vec<(u32, u32)>) -> Self {
        Self {
            backoff: Duration::from_millis(config.reconnect_min_ms),
            config,
            filters,
            socket: None,
            clock: RealtimeToMonotonic::new(),
            counters: InputCounters::default(),
            next_attempt: Instant::now(),
            generation: 0,
            dropped: 0,
        }
    }

    /// The interface read.
    pub fn interface(&self) -> &str {
        &self.config.interface
    }

    /// Interruptions and kernel drops so far.
    pub fn counters(&self) -> InputCounters {
        self.counters
    }

    /// File descriptor to wait on, while connected.
    pub fn raw_fd(&self) -> Option<RawFd> {
        self.socket.as_ref().map(CanSock::raw_fd)
    }

    /// Number of times the socket was opened.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Waits up to `timeout` for frames and hands every frame queued to `on_frame`, its
    /// `time_ns` the kernel's receive time on CLOCK_MONOTONIC; returns how many.
    pub fn poll(&mut self, timeout: Duration, mut on_frame: impl FnMut(RawFrame)) -> usize {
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
                    let n = self.drain(&mut on_frame);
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
    fn drain(&mut self, on_frame: &mut impl FnMut(RawFrame)) -> usize {
        let mut n = 0;
        while let Some(fd) = self.raw_fd() {
            match receive(fd) {
                Ok(Received { mut frame, realtime_ns, dropped }) => {
                    if let Some(d) = dropped {
                        // The count is the kernel's u32 for this socket: it may wrap.
                        self.counters.can_rx_overflow += u64::from(d.wrapping_sub(self.dropped));
                        self.dropped = d;
                    }
                    // The kernel stamps every frame once SO_TIMESTAMPNS is on; the read time
                    // is only a fallback should a stamp ever be missing.
                    frame.time_ns = match realtime_ns {
                        Some(rt) => self.clock.to_monotonic(rt),
                        None => monotonic_ns(),
                    };
                    on_frame(frame);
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
        match CanSock::open(&self.config, &self.filters) {
            Ok(s) => {
                tracing::info!(interface = %self.config.interface, "CAN socket open");
                self.socket = Some(s);
                self.generation += 1;
                self.dropped = 0;
                self.clock.remeasure();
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

/// Joint readings from a SocketCAN interface: the [`CanFrameReader`] with the configured
/// kernel filters, each frame decoded.
pub struct CanEncoderDriver {
    reader: CanFrameReader,
    decoder: FrameDecoder,
    /// The interface's name, for log lines.
    interface: String,
    /// Decoded and rejected counts (the reader keeps the rest).
    counters: InputCounters,
    last_rejection: Option<Rejection>,
}

impl CanEncoderDriver {
    /// Validates `config`; the socket is opened by the first [`Self::poll`] (and reopened
    /// by later ones after a failure), so a missing interface at start-up is not fatal.
    pub fn new(config: CanConfig) -> Result<Self, ConfigError> {
        let decoder = FrameDecoder::from_config(&config)?;
        let interface = config.interface.clone();
        let reader = CanFrameReader::new(config, decoder.kernel_filters());
        Ok(Self { reader, decoder, interface, counters: InputCounters::default(), last_rejection: None })
    }

    /// The socket is open.
    pub fn is_connected(&self) -> bool {
        self.reader.socket.is_some()
    }

    /// Counters of decoded and rejected frames, of interruptions and of kernel drops.
    pub fn counters(&self) -> InputCounters {
        let r = self.reader.counters();
        InputCounters {
            can_interruptions: r.can_interruptions,
            can_rx_overflow: r.can_rx_overflow,
            ..self.counters
        }
    }

    /// The most recent rejection, for diagnostics.
    pub fn last_rejection(&self) -> Option<Rejection> {
        self.last_rejection
    }

    /// File descriptor to wait on (e.g. in an iceoryx2 WaitSet), while connected.
    pub fn raw_fd(&self) -> Option<RawFd> {
        self.reader.raw_fd()
    }

    /// Number of times the socket was opened; changes exactly when [`Self::waitable`]'s
    /// descriptor does.
    pub fn generation(&self) -> u64 {
        self.reader.generation()
    }

    /// The socket, for an iceoryx2 WaitSet (`attach_notification`), while connected. When it
    /// wakes, call [`Self::poll`] with a zero timeout.
    pub fn waitable(&self) -> Option<CanWaitable> {
        self.raw_fd().and_then(FileDescriptor::non_owning_new).map(|fd| CanWaitable { fd })
    }

    /// Waits up to `timeout` for frames, decodes every frame queued and appends the
    /// readings to `out`; returns the number of frames processed (decoded or rejected).
    pub fn poll(&mut self, timeout: Duration, out: &mut Vec<JointReading>) -> usize {
        let Self { reader, decoder, interface, counters, last_rejection } = self;
        reader.poll(timeout, |frame| match decoder.decode(&frame, out) {
            Ok(()) => counters.can_decoded += 1,
            Err(r) => {
                tracing::debug!(interface = %*interface, "CAN frame skipped: {r}");
                r.count(counters);
                *last_rejection = Some(r);
            }
        })
    }
}
