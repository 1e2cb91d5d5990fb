//! The API's way into the mission: one thread owns an iceoryx2 control client (its ports stay
//! on the thread that made them) and carries out requests from a bounded queue, one at a
//! time, answering each through a oneshot channel. A full queue is refused at once
//! ([`BridgeError::Busy`], 503), so a burst of HTTP requests cannot pile up behind a slow
//! mission.

use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

use ipc_types::{ControlRequest, ControlResponse};
use tracing::debug;

use crate::client::{ClientError, ControlClient};

/// Why a control request through the bridge got no answer.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// Too many requests waiting.
    #[error("too many control requests waiting; retry")]
    Busy,
    /// The bridge thread is gone (agent shutting down).
    #[error("the agent is shutting down")]
    Gone,
    /// The control client failed (no agent, timeout, undecodable answer).
    #[error(transparent)]
    Client(#[from] ClientError),
}

struct Job {
    request: ControlRequest,
    reply: tokio::sync::oneshot::Sender<Result<ControlResponse, ClientError>>,
}

/// Handle to the bridge thread; cheap to clone. The thread ends when every handle is dropped.
#[derive(Clone)]
pub struct Bridge {
    tx: SyncSender<Job>,
}

impl Bridge {
    /// Starts the thread serving `prefix`'s control service with at most `queue` waiting jobs.
    pub fn spawn(prefix: String, timeout: Duration, queue: usize) -> std::io::Result<Self> {
        let (tx, rx) = sync_channel(queue.max(1));
        std::thread::Builder::new()
            .name("vigil-api-control".into())
            .spawn(move || run(&prefix, timeout, rx))?;
        Ok(Self { tx })
    }

    /// Sends one request and waits (asynchronously) for the answer.
    pub async fn call(&self, request: ControlRequest) -> Result<ControlResponse, BridgeError> {
        let (reply, answer) = tokio::sync::oneshot::channel();
        match self.tx.try_send(Job { request, reply }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => return Err(BridgeError::Busy),
            Err(TrySendError::Disconnected(_)) => return Err(BridgeError::Gone),
        }
        Ok(answer.await.map_err(|_| BridgeError::Gone)??)
    }
}

fn run(prefix: &str, timeout: Duration, rx: Receiver<Job>) {
    // Connected lazily and again after a failure (the agent's own service may be recreated).
    let mut client: Option<ControlClient> = None;
    while let Ok(job) = rx.recv() {
        if client.is_none() {
            match ControlClient::connect(prefix) {
                Ok(c) => client = Some(c),
                Err(e) => {
                    let _ = job.reply.send(Err(e));
                    continue;
                }
            }
        }
        let Some(c) = &client else { continue };
        let result = c.request(&job.request, timeout);
        if let Err(e) = &result {
            debug!("control request through the API failed: {e}");
            if matches!(e, ClientError::Iceoryx(_) | ClientError::NoAgent(_)) {
                client = None;
            }
        }
        let _ = job.reply.send(result);
    }
}
