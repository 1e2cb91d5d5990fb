//! Logging set-up shared by the binaries: `tracing` to stderr (journald under systemd),
//! filtered by `RUST_LOG` (default `info`). Per-frame events are DEBUG/TRACE.

use tracing_subscriber::EnvFilter;

/// Installs the global subscriber; harmless if one is already installed.
pub fn init() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .try_init();
}
