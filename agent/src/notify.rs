//! systemd's `sd_notify` protocol without libsystemd: one datagram per state change to the
//! unix socket named by `$NOTIFY_SOCKET` (a path, or `@name` for the abstract namespace).
//!
//! The mission sends `READY=1` once its services are up (the unit is `Type=notify`),
//! `WATCHDOG=1` from its loop every half `$WATCHDOG_USEC` (so a hung loop gets the agent
//! restarted by `WatchdogSec=`), `STATUS=…` with the status line, and `STOPPING=1` when the
//! shutdown ladder begins. Outside systemd (`NOTIFY_SOCKET` unset) every call is a no-op.
//! A failed send is counted and logged once per power of two; it never stops the agent.

use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

use tracing::{debug, warn};

/// Longest `STATUS=` text sent (systemd truncates long ones anyway).
const MAX_STATUS_BYTES: usize = 512;

/// How often `STATUS=` is refreshed when no watchdog is asked for.
const STATUS_INTERVAL: Duration = Duration::from_secs(10);

/// Where notifications go, and the watchdog schedule.
#[derive(Debug)]
pub struct Notifier {
    target: Option<Target>,
    /// Ping interval: half of `$WATCHDOG_USEC`, None when no watchdog is configured.
    watchdog: Option<Duration>,
    last_ping: Instant,
    failures: u64,
}

#[derive(Debug)]
struct Target {
    socket: UnixDatagram,
    addr: Addr,
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Addr {
    Path(std::path::PathBuf),
    Abstract(Vec<u8>),
}

/// Why `$NOTIFY_SOCKET` / `$WATCHDOG_USEC` could not be used.
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// Neither an absolute path nor `@name`.
    #[error("NOTIFY_SOCKET={0:?} is neither an absolute path nor an abstract @name")]
    BadAddress(String),
    /// The datagram socket could not be created.
    #[error("cannot create the notification socket: {0}")]
    Socket(std::io::Error),
}

fn parse_addr(s: &str) -> Result<Addr, NotifyError> {
    if let Some(name) = s.strip_prefix('@') {
        if name.is_empty() {
            return Err(NotifyError::BadAddress(s.into()));
        }
        return Ok(Addr::Abstract(name.as_bytes().to_vec()));
    }
    if s.starts_with('/') {
        return Ok(Addr::Path(s.into()));
    }
    Err(NotifyError::BadAddress(s.into()))
}

/// Ping interval from `$WATCHDOG_USEC` (half of it), honouring `$WATCHDOG_PID` (a watchdog
/// meant for another process of the unit is not ours).
fn watchdog_interval(usec: Option<&str>, pid: Option<&str>) -> Option<Duration> {
    if let Some(p) = pid
        && p.trim().parse::<u32>().ok() != Some(std::process::id())
    {
        return None;
    }
    let us: u64 = usec?.trim().parse().ok().filter(|&u| u > 0)?;
    Some(Duration::from_micros(us / 2).max(Duration::from_millis(1)))
}

impl Notifier {
    /// A notifier that sends nothing.
    pub fn disabled() -> Self {
        Self { target: None, watchdog: None, last_ping: Instant::now(), failures: 0 }
    }

    /// From the environment systemd sets. An unusable `NOTIFY_SOCKET` is logged and ignored.
    pub fn from_env() -> Self {
        let sock = std::env::var("NOTIFY_SOCKET").ok().filter(|s| !s.is_empty());
        let Some(sock) = sock else { return Self::disabled() };
        match Self::new(
            &sock,
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
        ) {
            Ok(n) => n,
            Err(e) => {
                warn!("sd_notify disabled: {e}");
                Self::disabled()
            }
        }
    }

    /// A notifier for `socket` with the given watchdog settings (`WATCHDOG_USEC`, `WATCHDOG_PID`).
    pub fn new(
        socket: &str,
        watchdog_usec: Option<&str>,
        watchdog_pid: Option<&str>,
    ) -> Result<Self, NotifyError> {
        let addr = parse_addr(socket)?;
        let socket = UnixDatagram::unbound().map_err(NotifyError::Socket)?;
        let watchdog = watchdog_interval(watchdog_usec, watchdog_pid);
        debug!(?addr, ?watchdog, "sd_notify enabled");
        Ok(Self { target: Some(Target { socket, addr }), watchdog, last_ping: Instant::now(), failures: 0 })
    }

    /// Whether notifications are sent at all.
    pub fn enabled(&self) -> bool {
        self.target.is_some()
    }

    /// The watchdog ping interval, if systemd asked for one.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog
    }

    /// Notifications that could not be sent.
    pub fn failures(&self) -> u64 {
        self.failures
    }

    /// Sends one notification (`KEY=value` lines).
    pub fn send(&mut self, state: &str) {
        let Some(t) = &self.target else { return };
        let r = match &t.addr {
            Addr::Path(p) => t.socket.send_to(state.as_bytes(), p),
            Addr::Abstract(name) => send_abstract(&t.socket, name, state.as_bytes()),
        };
        if let Err(e) = r {
            self.failures += 1;
            if self.failures.is_power_of_two() {
                warn!(failures = self.failures, "sd_notify send failed: {e}");
            }
        }
    }

    /// `READY=1` with a status text.
    pub fn ready(&mut self, status: &str) {
        self.send(&format!("READY=1\nSTATUS={}", clip(status)));
        self.last_ping = Instant::now();
    }

    /// `STOPPING=1` with a status text.
    pub fn stopping(&mut self, status: &str) {
        self.send(&format!("STOPPING=1\nSTATUS={}", clip(status)));
    }

    /// Called from the mission loop on each tick (which proves the loop is alive): sends
    /// `WATCHDOG=1` (with a fresh `STATUS=`) when half the watchdog period has passed, or only
    /// `STATUS=` every few seconds when no watchdog is configured. `status` is computed only
    /// when a message is due.
    pub fn tick(&mut self, now: Instant, status: impl FnOnce() -> String) {
        if self.target.is_none() {
            return;
        }
        let due = self.watchdog.unwrap_or(STATUS_INTERVAL);
        if now.saturating_duration_since(self.last_ping) < due {
            return;
        }
        self.last_ping = now;
        let text = status();
        if self.watchdog.is_some() {
            self.send(&format!("WATCHDOG=1\nSTATUS={}", clip(&text)));
        } else {
            self.send(&format!("STATUS={}", clip(&text)));
        }
    }
}

/// One line, at most [`MAX_STATUS_BYTES`] (on a char boundary).
fn clip(s: &str) -> String {
    let line = s.lines().next().unwrap_or("");
    let mut end = line.len().min(MAX_STATUS_BYTES);
    while !line.is_char_boundary(end) {
        end -= 1;
    }
    line[..end].to_owned()
}

#[cfg(target_os = "linux")]
fn send_abstract(socket: &UnixDatagram, name: &[u8], data: &[u8]) -> std::io::Result<usize> {
    use std::os::linux::net::SocketAddrExt;
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
    socket.send_to_addr(data, &addr)
}

#[cfg(not(target_os = "linux"))]
fn send_abstract(_: &UnixDatagram, _: &[u8], _: &[u8]) -> std::io::Result<usize> {
    Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "abstract unix sockets are Linux-only"))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn recv(s: &UnixDatagram) -> String {
        let mut buf = [0u8; 1024];
        let n = s.recv(&mut buf).unwrap();
        String::from_utf8_lossy(&buf[..n]).into_owned()
    }

    #[test]
    fn addresses_and_watchdog_parse() {
        assert_eq!(parse_addr("/run/x").unwrap(), Addr::Path("/run/x".into()));
        assert_eq!(parse_addr("@sd").unwrap(), Addr::Abstract(b"sd".to_vec()));
        assert!(parse_addr("@").is_err());
        assert!(parse_addr("relative").is_err());
        assert_eq!(watchdog_interval(Some("4000000"), None), Some(Duration::from_secs(2)));
        assert_eq!(watchdog_interval(Some("0"), None), None);
        assert_eq!(watchdog_interval(Some("x"), None), None);
        assert_eq!(watchdog_interval(None, None), None);
        let me = std::process::id().to_string();
        assert_eq!(watchdog_interval(Some("2000000"), Some(&me)), Some(Duration::from_secs(1)));
        assert_eq!(watchdog_interval(Some("2000000"), Some("1")), None, "another process's watchdog");
    }

    #[test]
    fn sends_to_a_path_and_an_abstract_socket() {
        let dir = std::env::temp_dir().join(format!("vigil-notify-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let server = UnixDatagram::bind(&path).unwrap();
        let mut n = Notifier::new(path.to_str().unwrap(), Some("20000"), None).unwrap();
        n.ready("up");
        assert_eq!(recv(&server), "READY=1\nSTATUS=up");
        let later = Instant::now() + Duration::from_millis(20);
        n.tick(later, || "fine\nsecond line".into());
        assert_eq!(recv(&server), "WATCHDOG=1\nSTATUS=fine");
        n.tick(later, || unreachable!("not due again yet"));
        n.stopping("bye");
        assert_eq!(recv(&server), "STOPPING=1\nSTATUS=bye");
        assert_eq!(n.failures(), 0);
        let _ = std::fs::remove_dir_all(&dir);

        let name = format!("vigil-notify-unit-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes());
        use std::os::linux::net::SocketAddrExt;
        let server = UnixDatagram::bind_addr(&addr.unwrap()).unwrap();
        let mut n = Notifier::new(&format!("@{name}"), None, None).unwrap();
        n.ready("abstract");
        assert_eq!(recv(&server), "READY=1\nSTATUS=abstract");
    }

    #[test]
    fn a_missing_socket_is_counted_not_fatal() {
        let mut n = Notifier::new("/nonexistent/vigil/notify.sock", None, None).unwrap();
        n.ready("x");
        n.stopping("y");
        assert_eq!(n.failures(), 2);
        assert!(!Notifier::disabled().enabled());
    }
}
