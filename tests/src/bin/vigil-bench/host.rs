//! What the benchmark ran on, so that figures from different machines are not compared blindly.

use serde::Serialize;

/// Host description stamped into every JSON report.
#[derive(Debug, Clone, Serialize)]
pub struct Host {
    /// CPUs this process may run on.
    pub cpus: usize,
    /// CPU model name from `/proc/cpuinfo`, if readable.
    pub cpu_model: Option<String>,
    /// Kernel release (`/proc/sys/kernel/osrelease`).
    pub kernel: Option<String>,
    /// Target architecture.
    pub arch: &'static str,
    /// 1-minute load average when the benchmark started: a noisy machine shows here.
    pub loadavg_1m: Option<f64>,
    /// `release` or `debug` (debug figures are not meaningful).
    pub profile: &'static str,
}

impl Host {
    /// Reads the host description (missing pieces become `None`).
    pub fn detect() -> Self {
        let read = |path: &str| std::fs::read_to_string(path).ok();
        let cpu_model = read("/proc/cpuinfo").and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        });
        Self {
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model,
            kernel: read("/proc/sys/kernel/osrelease").map(|s| s.trim().to_owned()),
            arch: std::env::consts::ARCH,
            loadavg_1m: read("/proc/loadavg")
                .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok())),
            profile: if cfg!(debug_assertions) { "debug" } else { "release" },
        }
    }
}
