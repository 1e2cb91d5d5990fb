//! Client side of the agent's `control` service, used by the `vigil` CLI, the demo, tests and
//! any local program (the patrol runtime) that wants to steer the agent.
//!
//! A request is followed by a `control/ready` wake-up, so the agent answers at once; the client
//! then sleeps on `control/answered` (woken by every answer the agent sends, to any client)
//! until its own answer is there or its deadline passes. Nothing spins.

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use ipc_types::control::{CodecError, decode, encode};
use ipc_types::services::{self, Ipc};
use ipc_types::{AgentStatus, ControlError, ControlRequest, ControlResponse, ServiceNames};

/// Why a control request got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// Bad prefix.
    #[error(transparent)]
    Name(#[from] ipc_types::ServiceNameError),
    /// The service could not be opened (incompatible settings from another version?).
    #[error(transparent)]
    Service(#[from] ipc_types::services::ServiceError),
    /// iceoryx2 failure.
    #[error("iceoryx2 {0}")]
    Iceoryx(String),
    /// No agent serves this prefix.
    #[error("no agent is serving prefix {0:?} (is vigil-agent running with this prefix?)")]
    NoAgent(String),
    /// The agent did not answer in time.
    #[error("the agent did not answer within {0:?}")]
    Timeout(Duration),
    /// The answer could not be decoded.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The agent answered with an error.
    #[error("agent refused: {0}")]
    Refused(ControlError),
    /// The agent answered with an unexpected variant.
    #[error("unexpected answer from the agent")]
    Unexpected,
}

/// A connection to one agent's control service.
pub struct ControlClient {
    // Field order matters: the port must drop before the node.
    client: Client<Ipc, [u8], (), [u8], ()>,
    request_sent: Notifier<Ipc>,
    answered: Listener<Ipc>,
    _node: Node<Ipc>,
    prefix: String,
}

impl ControlClient {
    /// Opens the control service of the agent serving `prefix`. Does not install signal
    /// handlers (the caller owns the process's signals).
    pub fn connect(prefix: &str) -> Result<Self, ClientError> {
        let names = ServiceNames::new(prefix)?;
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| ClientError::Iceoryx(format!("node: {e:?}")))?;
        let client = services::control_service(&node, &names)?
            .client_builder()
            .initial_max_slice_len(1024)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| ClientError::Iceoryx(format!("control client: {e:?}")))?;
        let request_sent = services::control_ready_service(&node, &names)?
            .notifier_builder()
            .create()
            .map_err(|e| ClientError::Iceoryx(format!("control/ready notifier: {e:?}")))?;
        // Created before any request is sent, so no answer's wake-up can be missed.
        let answered = services::control_answered_service(&node, &names)?
            .listener_builder()
            .create()
            .map_err(|e| ClientError::Iceoryx(format!("control/answered listener: {e:?}")))?;
        Ok(Self { client, request_sent, answered, _node: node, prefix: names.prefix().to_owned() })
    }

    /// Sends one request and waits up to `timeout` for the answer.
    pub fn request(
        &self,
        request: &ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, ClientError> {
        let bytes = encode(request)?;
        let deadline = Instant::now() + timeout;
        let pending = self
            .client
            .loan_slice_uninit(bytes.len())
            .map_err(|e| ClientError::Iceoryx(format!("loan: {e:?}")))?
            .write_from_slice(&bytes)
            .send()
            .map_err(|e| ClientError::Iceoryx(format!("send: {e:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Err(ClientError::NoAgent(self.prefix.clone()));
        }
        // Without the wake-up the agent still answers at its next tick.
        let _ = self.request_sent.notify();
        loop {
            match pending.receive() {
                Ok(Some(response)) => return Ok(decode::<ControlResponse>(response.payload())?),
                Ok(None) => {}
                Err(e) => return Err(ClientError::Iceoryx(format!("receive: {e:?}"))),
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(ClientError::Timeout(timeout));
            }
            // Woken by any answer (another client's too: then look and wait again); the cap
            // bounds the wait should a wake-up be lost.
            let wait = (deadline - now).min(services::IDLE_WAKE);
            match self.answered.timed_wait(|_| {}, wait) {
                // A signal (SIGWINCH, SIGCONT, ...) cut the wait short: look and wait again.
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ClientError::Iceoryx(format!("wait for the answer: {e:?}"))),
            }
        }
    }

    /// Requests the agent's status.
    pub fn status(&self, timeout: Duration) -> Result<AgentStatus, ClientError> {
        match self.request(&ControlRequest::GetStatus, timeout)? {
            ControlResponse::Status(s) => Ok(*s),
            ControlResponse::Error(e) => Err(ClientError::Refused(e)),
            ControlResponse::Ok { .. } | ControlResponse::Clusters { .. } => Err(ClientError::Unexpected),
        }
    }

    /// Every object hypothesis (all pages), optionally of one query.
    pub fn clusters(
        &self,
        query: Option<&str>,
        timeout: Duration,
    ) -> Result<Vec<ipc_types::ClusterStatus>, ClientError> {
        let mut out = Vec::new();
        loop {
            let request = ControlRequest::ListClusters {
                query: query.map(str::to_owned),
                offset: u32::try_from(out.len()).unwrap_or(u32::MAX),
                limit: ipc_types::control::MAX_CLUSTERS_PER_PAGE,
            };
            match self.request(&request, timeout)? {
                ControlResponse::Clusters { total, clusters } => {
                    let done = clusters.is_empty() || out.len() + clusters.len() >= total as usize;
                    out.extend(clusters);
                    if done {
                        return Ok(out);
                    }
                }
                ControlResponse::Error(e) => return Err(ClientError::Refused(e)),
                _ => return Err(ClientError::Unexpected),
            }
        }
    }

    /// Sends a request that answers `Ok` on success; turns `Error` into [`ClientError::Refused`].
    pub fn command(
        &self,
        request: &ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, ClientError> {
        match self.request(request, timeout)? {
            ControlResponse::Error(e) => Err(ClientError::Refused(e)),
            other => Ok(other),
        }
    }
}
