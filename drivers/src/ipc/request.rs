//! The request-response plumbing every query service shares (predictions, operator
//! commands): a server that answers whatever is pending without blocking, and a client that
//! waits a bounded time for its answer.
//!
//! iceoryx2 0.10's request-response has no wake-up of its own, so each service is paired
//! with two events ([`Wake`]): a client notifies "requested" after sending, so
//! a server blocked in [`Responder::wait`] answers at once instead of at its next poll, and
//! the server notifies "answered" after replying, so the client sleeps in the kernel until
//! its reply is there instead of polling on a timer. A client that does not notify (an older
//! or a plain iceoryx2 one) is still answered at the server's next poll.
//!
//! Both sides sleep in one `ppoll` on the listener's socket ([`wait_readable`]) and then
//! drain it without blocking, rather than in the listener's own `timed_wait`: that switches
//! the socket to blocking mode, sets a receive timeout and back again on every wake, five
//! system calls more per side and round trip (counted with `strace -c`), which a 1 kHz
//! controller pays in its latency.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use super::config::{ipc_err, IpcError, IpcNode};
use super::services;

/// The two events of one request-response service (`shm_types::service_names`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Wake {
    /// Notified by a client after it sent a request.
    pub(crate) requested: &'static str,
    /// Notified by the server after it replied.
    pub(crate) answered: &'static str,
}

/// Answers requests on one service.
pub(crate) struct Responder<Req: ZeroCopySend + Debug + 'static, Resp: ZeroCopySend + Debug + 'static> {
    service: &'static str,
    wake: Wake,
    server: Server<ipc::Service, Req, (), Resp, ()>,
    requested: Listener<ipc::Service>,
    answered: Notifier<ipc::Service>,
}

impl<Req, Resp> Responder<Req, Resp>
where
    Req: ZeroCopySend + Debug + Copy + 'static,
    Resp: ZeroCopySend + Debug + Copy + 'static,
{
    pub(crate) fn new(node: &IpcNode, service: &'static str, wake: Wake) -> Result<Self, IpcError> {
        let server = services::request_response::<Req, Resp>(node, service)?
            .server_builder()
            .create()
            .map_err(ipc_err(format!("create server on {service}")))?;
        let requested = services::wake_event(node, wake.requested)?
            .listener_builder()
            .create()
            .map_err(ipc_err(format!("create listener on {}", wake.requested)))?;
        let answered = services::wake_event(node, wake.answered)?
            .notifier_builder()
            .create()
            .map_err(ipc_err(format!("create notifier on {}", wake.answered)))?;
        Ok(Self { service, wake, server, requested, answered })
    }

    /// Blocks until a client signals a request or `timeout` passes. The signal is consumed
    /// by [`Self::serve_pending`].
    pub(crate) fn wait(&self, timeout: Duration) -> Result<(), IpcError> {
        wait_readable(&self.requested, timeout).map_err(ipc_err(format!("wait on {}", self.wake.requested)))
    }

    /// Connects new clients and answers every pending request with `answer`, then wakes the
    /// waiting clients; returns how many were answered.
    pub(crate) fn serve_pending(&self, mut answer: impl FnMut(&Req) -> Resp) -> Result<usize, IpcError> {
        let service = self.service;
        // Signals are consumed before the requests are read: one that arrives later is for a
        // request this call may or may not see, and at worst wakes the next wait for nothing.
        self.requested.try_wait(|_| {}).map_err(ipc_err(format!("wait on {}", self.wake.requested)))?;
        self.server.update_connections().map_err(ipc_err(format!("update connections on {service}")))?;
        let mut served = 0;
        while let Some(active) = self.server.receive().map_err(ipc_err(format!("receive on {service}")))? {
            let reply = answer(active.payload());
            active.send_copy(reply).map_err(ipc_err(format!("reply on {service}")))?;
            served += 1;
        }
        if served > 0 {
            self.answered.notify().map_err(ipc_err(format!("notify {}", self.wake.answered)))?;
        }
        Ok(served)
    }
}

/// Sends requests on one service.
pub(crate) struct Requester<Req: ZeroCopySend + Debug + 'static, Resp: ZeroCopySend + Debug + 'static> {
    service: &'static str,
    wake: Wake,
    client: Client<ipc::Service, Req, (), Resp, ()>,
    requested: Notifier<ipc::Service>,
    answered: Listener<ipc::Service>,
}

impl<Req, Resp> Requester<Req, Resp>
where
    Req: ZeroCopySend + Debug + Copy + 'static,
    Resp: ZeroCopySend + Debug + Copy + 'static,
{
    pub(crate) fn new(node: &IpcNode, service: &'static str, wake: Wake) -> Result<Self, IpcError> {
        let client = services::request_response::<Req, Resp>(node, service)?
            .client_builder()
            .create()
            .map_err(ipc_err(format!("create client on {service}")))?;
        let requested = services::wake_event(node, wake.requested)?
            .notifier_builder()
            .create()
            .map_err(ipc_err(format!("create notifier on {}", wake.requested)))?;
        // Created before the first request, so no "answered" signal can be missed.
        let answered = services::wake_event(node, wake.answered)?
            .listener_builder()
            .create()
            .map_err(ipc_err(format!("create listener on {}", wake.answered)))?;
        Ok(Self { service, wake, client, requested, answered })
    }

    /// Sends `request`, wakes the server and waits up to `timeout` for the reply (`None` on
    /// timeout). "Answered" signals for other clients' replies only make it look once more.
    pub(crate) fn request(&self, request: &Req, timeout: Duration) -> Result<Option<Resp>, IpcError> {
        let service = self.service;
        let deadline = Instant::now() + timeout;
        let pending =
            self.client.send_copy(*request).map_err(ipc_err(format!("send request on {service}")))?;
        self.requested.notify().map_err(ipc_err(format!("notify {}", self.wake.requested)))?;
        loop {
            if let Some(reply) = pending.receive().map_err(ipc_err(format!("receive reply on {service}")))? {
                return Ok(Some(*reply.payload()));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let waiting = format!("wait on {}", self.wake.answered);
            wait_readable(&self.answered, deadline - now).map_err(ipc_err(waiting.clone()))?;
            self.answered.try_wait(|_| {}).map_err(ipc_err(waiting))?;
        }
    }
}

/// Sleeps until `listener` has a signal to take or `timeout` passes (an interrupted sleep
/// returns early, as a timeout would), without taking the signal.
fn wait_readable(listener: &Listener<ipc::Service>, timeout: Duration) -> Result<(), std::io::Error> {
    // SAFETY: the descriptor belongs to `listener`, which outlives the call and does not close it.
    let fd = unsafe { listener.file_descriptor().native_handle() };
    let mut poll = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
    let timeout = libc::timespec {
        tv_sec: timeout.as_secs().min(libc::time_t::MAX as u64) as libc::time_t,
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    // SAFETY: one valid pollfd, a valid timespec, and no signal mask to change.
    if unsafe { libc::ppoll(&mut poll, 1, &timeout, std::ptr::null()) } < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() != std::io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
    Ok(())
}
