//! The operator HTTP API: status, mission control, clusters and their evidence images, run log
//! listing and download (HTTP Range, SHA-256 header). The `vigil` CLI is its client; the
//! routes and their shapes are documented in `agent/openapi.yaml` (a test keeps the two equal).
//!
//! Architecture (why it stays out of the mission loop):
//! - The API runs on its own thread with a current-thread tokio runtime (`server`); the
//!   single-threaded mission loop is untouched but for starting and stopping it.
//! - Status, runs, queries and clusters go to the mission through the same iceoryx2 `control`
//!   service every local program uses ([`bridge`]: one thread owning a control client behind a
//!   bounded queue), so the API cannot see or do anything the control protocol does not allow.
//! - Files (run logs, evidence JPEGs) are read directly from the configured folders
//!   ([`files`]); a requested name is only ever looked up in that folder's listing, never
//!   joined into a path, so traversal is impossible by construction.
//!
//! Routing is axum's ([`routes::router`]), with tower-http's body limit and timeouts as layers;
//! hyper serves the connections under our own admission control ([`admission`], `server`).
//!
//! Security and bounds: a bearer token read from `api.token_file`; with no token the API only
//! serves a loopback address (else [`ApiError::NoToken`] and the agent refuses to start).
//! Request bodies at most `api.max_body_bytes` (413), requests done within
//! `api.request_timeout_s` (503), request heads at most 64 KiB (431) and
//! complete within `api.header_read_timeout_s` (the connection is closed otherwise), at most
//! `api.max_pending_connections` connections still sending headers (`api.max_pending_per_address`
//! from one address; the oldest is shed at a bound, see [`admission`]), at most
//! `api.max_connections` requests served at once (more wait their turn), at most
//! `api.control_queue` control requests waiting (503 beyond), a bounded SHA-256 cache.
//!
//! Logs still being written (the recorder's open file) are listed with `writing: true` and
//! refused with 409 on download: their size and checksum change under the reader, and a pull
//! is only worth verifying against a finished file. Files a crash left unfinished are served
//! (`finished: false`) so `vigil logs recover` can be run on them off the vehicle.

pub mod admission;
pub mod bridge;
pub mod files;
pub mod model;
pub mod routes;
mod server;

use std::net::{SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Deserialize;
use tracing::{info, warn};

use crate::record::RecordWatch;

/// Port the API binds by default (and the CLI's default URL uses).
pub const DEFAULT_PORT: u16 = 7476;
/// Default bind address: loopback only.
pub const DEFAULT_BIND: &str = "127.0.0.1:7476";
/// The kernel's queue of connections not accepted yet. std's 128 overflows under a flood of
/// reconnecting clients, and each SYN dropped at the full queue costs a real client a
/// retransmit (1 s, then 3 s); the server accepts at once, so a longer queue drains quickly.
const ACCEPT_BACKLOG: libc::c_int = 1024;

/// `[api]` section of the agent configuration.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiConfig {
    /// Serve the HTTP API.
    pub enabled: bool,
    /// Address and port to listen on (`127.0.0.1:0` picks a free port).
    pub bind: String,
    /// File holding the bearer token (trimmed); without it only loopback binds are allowed.
    pub token_file: Option<PathBuf>,
    /// Largest request body, bytes (413 beyond).
    pub max_body_bytes: u64,
    /// Requests served at once (from their complete headers until the answer is handed over);
    /// further authenticated requests wait their turn.
    pub max_connections: usize,
    /// Time a connection gets to send a request's headers, seconds (idle keep-alive included);
    /// it is closed then.
    pub header_read_timeout_s: f64,
    /// Connections still sending a request's headers at most (idle keep-alive included); at the
    /// bound the oldest of the address holding the most is closed for a new one.
    pub max_pending_connections: usize,
    /// Of those, at most this many from one address (its oldest is closed for a new one).
    pub max_pending_per_address: usize,
    /// Longest wait for the mission's answer to one control request, seconds.
    pub control_timeout_s: f64,
    /// Longest time a request may take, seconds: reading its body, and the answer up to its
    /// first byte (a download's streaming is not cut); 503 `timeout` beyond.
    pub request_timeout_s: f64,
    /// Control requests waiting for the mission at most (503 beyond).
    pub control_queue: usize,
    /// Log files whose SHA-256 is remembered (keyed by name, size and mtime), oldest forgotten.
    pub sha256_cache_entries: usize,
    /// Threads reading and hashing files at most.
    pub file_threads: usize,
}

impl Default for ApiConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            bind: DEFAULT_BIND.into(),
            token_file: None,
            max_body_bytes: 64 * 1024,
            max_connections: 16,
            header_read_timeout_s: 3.0,
            max_pending_connections: 256,
            max_pending_per_address: 64,
            control_timeout_s: 5.0,
            request_timeout_s: 60.0,
            control_queue: 16,
            sha256_cache_entries: 64,
            file_threads: 4,
        }
    }
}

impl ApiConfig {
    /// The parsed bind address.
    pub fn bind_addr(&self) -> Result<SocketAddr, ApiError> {
        self.bind.parse().map_err(|_| ApiError::BadBind(self.bind.clone()))
    }

    /// Checks ranges and the loopback-without-token rule.
    pub fn validate(&self) -> Result<(), ApiError> {
        let addr = self.bind_addr()?;
        if self.enabled && self.token_file.is_none() && !addr.ip().is_loopback() {
            return Err(ApiError::NoToken(addr));
        }
        let bad = |m: &str| Err(ApiError::Invalid(m.to_owned()));
        if self.max_body_bytes < 1024 || self.max_body_bytes > 16 * 1024 * 1024 {
            return bad("api.max_body_bytes must be in 1 KiB..=16 MiB");
        }
        if self.max_connections == 0 || self.max_connections > 1024 {
            return bad("api.max_connections must be in 1..=1024");
        }
        if !(self.header_read_timeout_s > 0.0 && self.header_read_timeout_s <= 60.0) {
            return bad("api.header_read_timeout_s must be in (0, 60]");
        }
        if self.max_pending_connections == 0 || self.max_pending_connections > 4096 {
            return bad("api.max_pending_connections must be in 1..=4096");
        }
        if self.max_pending_per_address == 0 || self.max_pending_per_address > self.max_pending_connections {
            return bad("api.max_pending_per_address must be in 1..=api.max_pending_connections");
        }
        if !(self.control_timeout_s > 0.0 && self.control_timeout_s <= 600.0) {
            return bad("api.control_timeout_s must be in (0, 600]");
        }
        if !(self.request_timeout_s >= self.control_timeout_s && self.request_timeout_s <= 3600.0) {
            return bad("api.request_timeout_s must be in [api.control_timeout_s, 3600]");
        }
        if self.control_queue == 0 || self.sha256_cache_entries == 0 || self.file_threads == 0 {
            return bad("api.control_queue, sha256_cache_entries and file_threads must be > 0");
        }
        if self.file_threads > 64 {
            return bad("api.file_threads must be at most 64");
        }
        Ok(())
    }
}

/// Why the API did not start.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// `api.bind` is not `address:port`.
    #[error("api.bind {0:?} is not an address:port")]
    BadBind(String),
    /// A non-loopback bind without a token.
    #[error(
        "api.bind {0} is not a loopback address and no api.token_file is configured: refusing to \
         serve the API unauthenticated on the network (set api.token_file or bind 127.0.0.1)"
    )]
    NoToken(SocketAddr),
    /// A value out of range.
    #[error("invalid config value: {0}")]
    Invalid(String),
    /// The token file could not be used.
    #[error("api.token_file {path}: {reason}")]
    Token {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// The address could not be bound (in use, no permission).
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// A thread or the runtime could not be started.
    #[error("cannot start the API: {0}")]
    Start(std::io::Error),
}

/// What the API reads besides the control service.
#[derive(Clone)]
pub struct Context {
    /// Service prefix of the agent (the control service the API talks to).
    pub service_prefix: String,
    /// Run archive root (`<data_dir>/sites/<site>/<run>/evidence/`).
    pub data_dir: PathBuf,
    /// Folder of the run logs.
    pub record_dir: PathBuf,
    /// Which log is being written now (none when recording is off).
    pub record: Option<RecordWatch>,
    /// Budget of the run logs' folder, bytes (for the status' disk section).
    pub record_budget_bytes: u64,
    /// Budget of the run archive, bytes.
    pub archive_budget_bytes: u64,
}

/// The running API; stops (and joins its thread) on drop.
pub struct ApiHandle {
    addr: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl ApiHandle {
    /// The address actually bound (the port chosen when `bind` ended in `:0`).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for ApiHandle {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            warn!("the API thread panicked");
        }
    }
}

/// Reads and checks the bearer token.
fn read_token(path: &std::path::Path) -> Result<Vec<u8>, ApiError> {
    let err = |reason: String| ApiError::Token { path: path.display().to_string(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let token = text.trim();
    if token.len() < 16 {
        return Err(err("the token must be at least 16 characters".into()));
    }
    if token.bytes().any(|b| !b.is_ascii_graphic()) {
        return Err(err("the token must be printable ASCII without spaces".into()));
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(m) = std::fs::metadata(path)
            && m.permissions().mode() & 0o004 != 0
        {
            warn!(file = %path.display(), "the API token file is world-readable; chmod 600 it");
        }
    }
    Ok(token.as_bytes().to_vec())
}

/// Starts the API (`Ok(None)` when `api.enabled` is false). Configuration errors — a
/// non-loopback bind without a token, an unreadable or short token — are errors the agent
/// must not start with; [`ApiError::Bind`] is the caller's to judge.
pub fn start(cfg: &ApiConfig, ctx: Context) -> Result<Option<ApiHandle>, ApiError> {
    if !cfg.enabled {
        info!("HTTP API disabled (api.enabled = false)");
        return Ok(None);
    }
    cfg.validate()?;
    let addr = cfg.bind_addr()?;
    let token = cfg.token_file.as_deref().map(read_token).transpose()?;
    let listener = TcpListener::bind(addr).map_err(|source| ApiError::Bind { addr, source })?;
    {
        use std::os::fd::AsRawFd;
        // SAFETY: listen(2) on the socket just bound and owned by `listener`; on a listening
        // socket it only resizes the accept queue.
        if unsafe { libc::listen(listener.as_raw_fd(), ACCEPT_BACKLOG) } != 0 {
            warn!("HTTP API: cannot lengthen the accept queue: {}", std::io::Error::last_os_error());
        }
    }
    let bound = listener.local_addr().map_err(ApiError::Start)?;
    listener.set_nonblocking(true).map_err(ApiError::Start)?;
    let bridge = bridge::Bridge::spawn(
        ctx.service_prefix.clone(),
        Duration::from_secs_f64(cfg.control_timeout_s),
        cfg.control_queue,
    )
    .map_err(ApiError::Start)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .max_blocking_threads(cfg.file_threads)
        .thread_name("vigil-api-files")
        .build()
        .map_err(ApiError::Start)?;
    let shared = Arc::new(routes::Shared::new(cfg.clone(), token.clone(), bridge, ctx));
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("vigil-api".into())
        .spawn(move || {
            runtime.block_on(server::serve(listener, shared, stop_rx));
            // In-flight downloads are cut here; the CLI resumes them with a Range request.
            runtime.shutdown_timeout(Duration::from_secs(1));
        })
        .map_err(ApiError::Start)?;
    info!(
        addr = %bound,
        auth = if token.is_some() { "bearer token" } else { "none (loopback only)" },
        "HTTP API listening"
    );
    Ok(Some(ApiHandle { addr: bound, stop: Some(stop_tx), thread: Some(thread) }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_token_refuses_public_binds() {
        let public = ApiConfig { bind: "0.0.0.0:7476".into(), ..ApiConfig::default() };
        assert!(matches!(public.validate(), Err(ApiError::NoToken(_))));
        let v6 = ApiConfig { bind: "[::]:7476".into(), ..ApiConfig::default() };
        assert!(matches!(v6.validate(), Err(ApiError::NoToken(_))));
        let with_token = ApiConfig { token_file: Some("/etc/vigil/token".into()), ..public.clone() };
        assert!(with_token.validate().is_ok());
        assert!(ApiConfig::default().validate().is_ok());
        let off = ApiConfig { enabled: false, ..public };
        assert!(off.validate().is_ok());
        let bad = ApiConfig { bind: "localhost".into(), ..ApiConfig::default() };
        assert!(matches!(bad.validate(), Err(ApiError::BadBind(_))));
    }

    /// An API without a mission (the file routes answer) on a free loopback port, over a
    /// scratch folder.
    fn test_api(tag: &str, cfg: ApiConfig) -> (ApiHandle, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("vigil-api-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let ctx = Context {
            service_prefix: format!("vigil/test-api-{tag}-{}", std::process::id()),
            data_dir: dir.clone(),
            record_dir: dir.clone(),
            record: None,
            record_budget_bytes: 1,
            archive_budget_bytes: 1,
        };
        let cfg = ApiConfig { bind: "127.0.0.1:0".into(), ..cfg };
        (start(&cfg, ctx).unwrap().unwrap(), dir)
    }

    const LIST: &[u8] = b"GET /v1/logs HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n";

    /// Sends `request` on a new connection and reads the whole answer within `timeout`.
    fn ask(addr: SocketAddr, request: &[u8], timeout: Duration) -> std::io::Result<String> {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(addr)?;
        s.write_all(request)?;
        s.set_read_timeout(Some(timeout))?;
        let mut answer = String::new();
        s.read_to_string(&mut answer)?;
        Ok(answer)
    }

    /// How long until the agent closes `s` (reads return end of file or an error).
    fn time_to_close(s: &mut std::net::TcpStream, limit: Duration) -> Option<Duration> {
        use std::io::Read;
        let t0 = std::time::Instant::now();
        s.set_read_timeout(Some(limit)).unwrap();
        let mut buf = [0u8; 4096];
        loop {
            match s.read(&mut buf) {
                Ok(0) => return Some(t0.elapsed()),
                Ok(_) => continue,
                Err(e)
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        || e.kind() == std::io::ErrorKind::TimedOut =>
                {
                    return None;
                }
                Err(_) => return Some(t0.elapsed()),
            }
        }
    }

    /// At most `max_connections` requests are served at once: a download the client does not
    /// read holds the only turn and a second request waits until it is gone. Connections that
    /// have not sent a request hold no turn.
    #[test]
    fn requests_served_are_bounded() {
        use std::io::{Read, Write};
        let (api, dir) = test_api("bound", ApiConfig { max_connections: 1, ..ApiConfig::default() });
        let addr = api.addr();
        // Larger than every socket buffer on the way: the answer cannot be handed over unread.
        std::fs::write(dir.join("big.mcap"), vec![7u8; 32 * 1024 * 1024]).unwrap();
        let idle: Vec<_> = (0..4).map(|_| std::net::TcpStream::connect(addr).unwrap()).collect();
        let answer = ask(addr, LIST, Duration::from_secs(5)).unwrap();
        assert!(answer.starts_with("HTTP/1.1 200"), "idle connections hold no turn: {answer}");
        drop(idle);

        let mut download = std::net::TcpStream::connect(addr).unwrap();
        download.write_all(b"GET /v1/logs/big.mcap HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut first = [0u8; 12];
        download.read_exact(&mut first).unwrap();
        assert_eq!(&first, b"HTTP/1.1 200");
        let mut second = std::net::TcpStream::connect(addr).unwrap();
        second.write_all(LIST).unwrap();
        second.set_read_timeout(Some(Duration::from_millis(400))).unwrap();
        let mut buf = [0u8; 12];
        assert!(second.read(&mut buf).is_err(), "served beyond the bound");
        drop(download);
        second.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut answer = String::new();
        second.read_to_string(&mut answer).unwrap();
        assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
        drop(api);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A connection that does not complete its headers in time is closed, and so is an idle
    /// keep-alive connection after its answer.
    #[test]
    fn unfinished_headers_are_closed_in_time() {
        use std::io::{Read, Write};
        let (api, dir) =
            test_api("deadline", ApiConfig { header_read_timeout_s: 0.3, ..ApiConfig::default() });
        let addr = api.addr();
        let mut slow = std::net::TcpStream::connect(addr).unwrap();
        slow.write_all(b"GET /v1/logs HTTP/1.1\r\nHo").unwrap();
        let closed = time_to_close(&mut slow, Duration::from_secs(3));
        assert!(closed.is_some_and(|t| t >= Duration::from_millis(250)), "closed after {closed:?}");

        let mut kept = std::net::TcpStream::connect(addr).unwrap();
        kept.write_all(b"GET /v1/logs HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut head = [0u8; 12];
        kept.read_exact(&mut head).unwrap();
        assert_eq!(&head, b"HTTP/1.1 200");
        let closed = time_to_close(&mut kept, Duration::from_secs(3));
        assert!(closed.is_some(), "an idle keep-alive connection stays open");
        drop(api);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// At the per-address bound a new connection sheds that address's oldest unfinished one; a
    /// request sent at once is answered however many unfinished ones came before it.
    #[test]
    fn the_oldest_unfinished_connection_is_shed() {
        let cfg =
            ApiConfig { max_pending_connections: 8, max_pending_per_address: 4, ..ApiConfig::default() };
        let (api, dir) = test_api("shed", cfg);
        let addr = api.addr();
        let mut oldest = std::net::TcpStream::connect(addr).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let rest: Vec<_> = (0..20).map(|_| std::net::TcpStream::connect(addr).unwrap()).collect();
        let closed = time_to_close(&mut oldest, Duration::from_secs(2));
        assert!(closed.is_some(), "the oldest unfinished connection is shed");
        let answer = ask(addr, LIST, Duration::from_secs(5)).unwrap();
        assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
        drop(rest);
        drop(api);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn pending_bounds_are_checked() {
        let bad = ApiConfig { max_pending_per_address: 300, ..ApiConfig::default() };
        assert!(matches!(bad.validate(), Err(ApiError::Invalid(_))));
        let bad = ApiConfig { max_pending_connections: 0, ..ApiConfig::default() };
        assert!(matches!(bad.validate(), Err(ApiError::Invalid(_))));
        let bad = ApiConfig { header_read_timeout_s: 600.0, ..ApiConfig::default() };
        assert!(matches!(bad.validate(), Err(ApiError::Invalid(_))));
    }

    #[test]
    fn tokens_are_checked() {
        let dir = std::env::temp_dir().join(format!("vigil-api-token-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let short = dir.join("short");
        std::fs::write(&short, "abc\n").unwrap();
        assert!(matches!(read_token(&short), Err(ApiError::Token { .. })));
        let good = dir.join("good");
        std::fs::write(&good, "  0123456789abcdef0123\n").unwrap();
        assert_eq!(read_token(&good).unwrap(), b"0123456789abcdef0123");
        assert!(matches!(read_token(&dir.join("missing")), Err(ApiError::Token { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
