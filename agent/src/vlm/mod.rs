//! Asking a vision-language model (VLM) whether a composed view shows a new object, on a
//! schedule that spends the expensive calls well and loses no work when the server is away.
//!
//! This module knows nothing of clusters or maps (DESIGN.md): it takes JPEGs and a prompt and
//! returns answers. Pieces, bottom up:
//! - [`config`]: the `[vlm]` section ([`VlmConfig`]) with the paper's prompt as the default.
//! - [`ollama`] and [`openai`]: the two wire formats (request bodies, answer extraction).
//! - [`client`]: [`VlmClient`], one HTTP request per view over reqwest (rustls with ring),
//!   with connect and total timeouts, retries with exponential back-off and jitter, and
//!   https required for hosts that are not loopback.
//! - [`parse`]: [`parse_answer`], the tolerant reader of `{'is_new_object': True}` and its
//!   many variants.
//! - [`schedule`]: [`Scheduler`], its own thread with a tokio runtime behind a non-blocking
//!   API for the synchronous mission loop: a bounded priority queue, concurrency and rate
//!   limits, the `continuous` / `interval` / `end_of_run` modes, back-off while the server is
//!   unreachable, and [`persist`]ence of pending jobs across restarts.
//!
//! The mission loop's use, all calls non-blocking:
//! ```no_run
//! use agent::vlm::{ClusterJob, ClusterStatus, Provider, Scheduler, SubmitError, VlmConfig};
//!
//! let config = VlmConfig { provider: Provider::Ollama, model: "qwen2.5vl:7b".into(), ..VlmConfig::default() };
//! let vlm = Scheduler::new(&config)?;
//! let composed: Vec<u8> = std::fs::read("view-0.jpg")?; // baseline | current, blue box
//! let job = ClusterJob {
//!     run_id: 3, cluster_id: 17, query: "chair".into(), priority: 0.8,
//!     prompt: String::new(), // the configured prompt (the paper's by default)
//!     views: vec![composed],
//!     context: None,
//! };
//! match vlm.submit(job) {
//!     Ok(_) => {}
//!     Err(SubmitError::QueueFull { cluster_id, .. }) => println!("cluster {cluster_id} unverified"),
//!     Err(e) => return Err(e.into()),
//! }
//! // Every tick of the loop:
//! for r in vlm.poll() {
//!     match (r.status, r.likelihood()) {
//!         (ClusterStatus::Completed, Some(l)) => println!("cluster {}: likelihood {l}", r.cluster_id),
//!         _ => println!("cluster {} unverified", r.cluster_id),
//!     }
//! }
//! println!("{:?}", vlm.stats());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! No model runs on the development machines or in CI, so the clients are tested against
//! loopback HTTP servers written in the tests (`agent/tests/vlm_*.rs`) that speak the exact
//! Ollama and OpenAI request/response formats and misbehave on purpose.

pub mod client;
pub mod config;
pub mod job;
pub mod ollama;
pub mod openai;
pub mod parse;
pub mod persist;
pub mod rate;
pub mod schedule;

pub use client::{Reply, VlmClient};
pub use config::{AnswerFormat, ConfigError, Mode, PAPER_PROMPT, Provider, VlmConfig};
pub use job::{
    Admission, ClusterJob, ClusterResult, ClusterStatus, Exchange, JobContext, JobKey, SubmitError, query_id,
};
pub use parse::{ParseError, parse_answer};
pub use schedule::{Scheduler, SchedulerStats};

/// Why a VLM request (or setting one up) failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VlmError {
    /// `provider = "none"`: there is no VLM to ask.
    #[error("no VLM provider is configured")]
    Disabled,
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The API key file cannot be read or is empty.
    #[error("VLM API key file {path:?}: {reason}")]
    ApiKey {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// The HTTP client or the schedule's runtime cannot be built.
    #[error("cannot build the VLM client: {0}")]
    Client(String),
    /// No connection to the server (refused, unreachable, DNS, TLS handshake, connect timeout).
    #[error("cannot connect to the VLM server: {0}")]
    Connect(String),
    /// The request took longer than `timeout_s`.
    #[error("the VLM request timed out: {0}")]
    Timeout(String),
    /// The connection broke during the exchange (server gone mid-request).
    #[error("the VLM connection failed: {0}")]
    Transport(String),
    /// The server answered with a non-success status.
    #[error("the VLM server answered HTTP {status}: {body}")]
    Status {
        /// The HTTP status code.
        status: u16,
        /// The start of the body.
        body: String,
    },
    /// A success status whose body is not the protocol's JSON.
    #[error("unexpected VLM response: {0}")]
    BadResponse(String),
    /// Pending jobs cannot be written or read.
    #[error("VLM job persistence: {0}")]
    Persist(String),
}

impl VlmError {
    /// Whether the same request may succeed if sent again soon: connect errors, timeouts,
    /// broken connections, 5xx and 429. Other 4xx and bad bodies are final.
    pub fn is_retryable(&self) -> bool {
        match self {
            Self::Connect(_) | Self::Timeout(_) | Self::Transport(_) => true,
            Self::Status { status, .. } => *status == 429 || (500..600).contains(status),
            _ => false,
        }
    }

    /// Whether the server is unreachable (no HTTP exchange happened or it broke off).
    pub fn is_unreachable(&self) -> bool {
        matches!(self, Self::Connect(_) | Self::Transport(_))
    }

    /// Whether the server is away or overloaded — unreachable, 429, 502, 503, 504 — so the
    /// schedule keeps the work and backs off instead of giving up on the view.
    pub fn is_unavailable(&self) -> bool {
        self.is_unreachable() || matches!(self, Self::Status { status: 429 | 502 | 503 | 504, .. })
    }
}

/// The JSON schema of the answer: one required boolean `is_new_object`.
pub fn answer_schema() -> serde_json::Value {
    serde_json::json!({
        "type": "object",
        "properties": {"is_new_object": {"type": "boolean"}},
        "required": ["is_new_object"],
        "additionalProperties": false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_classes() {
        let s = |status| VlmError::Status { status, body: String::new() };
        assert!(VlmError::Connect("x".into()).is_retryable());
        assert!(VlmError::Connect("x".into()).is_unavailable());
        assert!(VlmError::Timeout("x".into()).is_retryable());
        assert!(!VlmError::Timeout("x".into()).is_unavailable());
        assert!(s(500).is_retryable() && !s(500).is_unavailable());
        assert!(s(503).is_retryable() && s(503).is_unavailable() && !s(503).is_unreachable());
        assert!(s(429).is_retryable() && s(429).is_unavailable());
        assert!(!s(400).is_retryable() && !s(404).is_retryable() && !s(401).is_unavailable());
        assert!(!VlmError::BadResponse("x".into()).is_retryable());
    }
}
