//! The `ipc` benchmark's output: one JSON object (`--json`) or a table, both from the same
//! figures, with the expectation the design relies on and whether this run met it.

use anyhow::{Context, Result};
use serde::{Serialize, Serializer};

use super::CaseResult;
use crate::host::Host;
use crate::stats::{Summary, us};

/// Rounds a percentage for display in JSON (one decimal).
fn pct(v: Option<f64>) -> Option<f64> {
    v.map(|p| (p * 10.0).round() / 10.0)
}

/// iceoryx2 median at 6 MB over the one at 4 KiB must not exceed this (latency is flat).
const FLATNESS_MAX: f64 = 2.0;
/// The socket median at 1.5 MB over iceoryx2's must reach at least this.
const SOCKET_OVER_ICEORYX2_1_5MB_MIN: f64 = 100.0;

/// How the figures were taken.
#[derive(Debug, Clone, Serialize)]
pub struct Config {
    /// Messages discarded before timing.
    pub warmup: usize,
    /// Pause after each acknowledged message.
    pub pause_us: u64,
    /// Socket receiver read mode (`busy`: non-blocking reads in a spin loop; `blocking`).
    pub socket_read: &'static str,
    /// How acknowledgements travel.
    pub ack: &'static str,
    /// Process arrangement.
    pub processes: &'static str,
    /// Clock both sides stamp with.
    pub clock: &'static str,
    /// What `*_same_cpu_pct` means.
    pub same_cpu: &'static str,
    /// Whether sender and receiver were pinned to CPUs 0 and 1.
    pub pinned: bool,
    /// What the headline iceoryx2 series measures.
    pub iceoryx2_payload: &'static str,
}

#[derive(Debug, Serialize)]
struct SizeReport {
    bytes: usize,
    iceoryx2_median_us: f64,
    iceoryx2_p99_us: f64,
    socket_median_us: f64,
    socket_p99_us: f64,
    iterations: usize,
    iceoryx2_min_us: f64,
    iceoryx2_max_us: f64,
    socket_min_us: f64,
    socket_max_us: f64,
    iceoryx2_same_cpu_pct: Option<f64>,
    socket_same_cpu_pct: Option<f64>,
    /// iceoryx2 when the sender rewrites the whole payload before each send (cache effect).
    iceoryx2_rewrite_median_us: f64,
    iceoryx2_rewrite_p99_us: f64,
}

#[derive(Debug, Serialize)]
struct Expected {
    flatness_max: f64,
    socket_over_iceoryx2_1_5mb_min: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    bench: &'static str,
    host: Host,
    config: Config,
    #[serde(serialize_with = "in_order")]
    sizes: Vec<(&'static str, SizeReport)>,
    flatness: Option<f64>,
    socket_over_iceoryx2_1_5mb: Option<f64>,
    expected: Expected,
    meets_expectations: bool,
}

/// A map in the given order (serde_json's own map would sort "1.5MB" before "4KiB").
fn in_order<S: Serializer>(entries: &[(&'static str, SizeReport)], s: S) -> Result<S::Ok, S::Error> {
    s.collect_map(entries.iter().map(|(k, v)| (k, v)))
}

/// `a / b`, `None` when it is not a finite number.
fn ratio(a: u64, b: u64) -> Option<f64> {
    let r = a as f64 / b as f64;
    r.is_finite().then_some(r)
}

fn find<'a>(results: &'a [CaseResult], label: &str) -> Option<&'a CaseResult> {
    results.iter().find(|r| r.case.label == label)
}

/// Prints the report on stdout.
pub(super) fn print(json: bool, host: Host, config: Config, results: &[CaseResult]) -> Result<()> {
    let median =
        |label: &str, pick: fn(&CaseResult) -> Summary| find(results, label).map(|r| pick(r).median_ns);
    let flatness = median("6MB", |r| r.iceoryx2.latency)
        .zip(median("4KiB", |r| r.iceoryx2.latency))
        .and_then(|(a, b)| ratio(a, b));
    let socket_over = median("1.5MB", |r| r.socket.latency)
        .zip(median("1.5MB", |r| r.iceoryx2.latency))
        .and_then(|(a, b)| ratio(a, b));
    let meets = flatness.is_some_and(|f| f <= FLATNESS_MAX)
        && socket_over.is_some_and(|r| r >= SOCKET_OVER_ICEORYX2_1_5MB_MIN);

    if json {
        let report = Report {
            bench: "ipc",
            host,
            config,
            sizes: results
                .iter()
                .map(|r| {
                    let (iox, sock) = (r.iceoryx2.latency, r.socket.latency);
                    (
                        r.case.label,
                        SizeReport {
                            bytes: r.case.bytes,
                            iceoryx2_median_us: us(iox.median_ns),
                            iceoryx2_p99_us: us(iox.p99_ns),
                            socket_median_us: us(sock.median_ns),
                            socket_p99_us: us(sock.p99_ns),
                            iterations: r.iterations,
                            iceoryx2_min_us: us(iox.min_ns),
                            iceoryx2_max_us: us(iox.max_ns),
                            socket_min_us: us(sock.min_ns),
                            socket_max_us: us(sock.max_ns),
                            iceoryx2_same_cpu_pct: pct(r.iceoryx2.same_cpu_pct),
                            socket_same_cpu_pct: pct(r.socket.same_cpu_pct),
                            iceoryx2_rewrite_median_us: us(r.iceoryx2_rewrite.latency.median_ns),
                            iceoryx2_rewrite_p99_us: us(r.iceoryx2_rewrite.latency.p99_ns),
                        },
                    )
                })
                .collect(),
            flatness,
            socket_over_iceoryx2_1_5mb: socket_over,
            expected: Expected {
                flatness_max: FLATNESS_MAX,
                socket_over_iceoryx2_1_5mb_min: SOCKET_OVER_ICEORYX2_1_5MB_MIN,
            },
            meets_expectations: meets,
        };
        println!("{}", serde_json::to_string(&report).context("encoding the report")?);
        return Ok(());
    }

    let opt = |v: Option<f64>| v.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.2}"));
    println!(
        "vigil-bench ipc: publish→receive latency of one message, sender and receiver in separate processes"
    );
    println!(
        "host: {} CPUs, {}, kernel {}, load {}, {} build; warm-up {}, pause {} µs, socket reads {}",
        host.cpus,
        host.cpu_model.as_deref().unwrap_or("unknown CPU"),
        host.kernel.as_deref().unwrap_or("?"),
        host.loadavg_1m.map_or_else(|| "?".to_owned(), |l| format!("{l:.2}")),
        host.profile,
        config.warmup,
        config.pause_us,
        config.socket_read,
    );
    println!();
    println!(
        "{:<6} {:>9} {:>6} | {:>12} {:>10} {:>6} | {:>12} {:>10} {:>6} | {:>9}",
        "size",
        "bytes",
        "iters",
        "iox2 med µs",
        "p99 µs",
        "same%",
        "sock med µs",
        "p99 µs",
        "same%",
        "sock/iox2"
    );
    let pct_cell = |v: Option<f64>| v.map_or_else(|| "?".to_owned(), |p| format!("{p:.0}"));
    for r in results {
        let (iox, sock) = (r.iceoryx2.latency, r.socket.latency);
        println!(
            "{:<6} {:>9} {:>6} | {:>12.3} {:>10.3} {:>6} | {:>12.3} {:>10.3} {:>6} | {:>9}",
            r.case.label,
            r.case.bytes,
            r.iterations,
            us(iox.median_ns),
            us(iox.p99_ns),
            pct_cell(r.iceoryx2.same_cpu_pct),
            us(sock.median_ns),
            us(sock.p99_ns),
            pct_cell(r.socket.same_cpu_pct),
            opt(ratio(sock.median_ns, iox.median_ns)),
        );
    }
    for r in results {
        println!(
            "{:<6} iceoryx2 with the payload rewritten before each send: median {:.3} µs, p99 {:.3} µs",
            r.case.label,
            us(r.iceoryx2_rewrite.latency.median_ns),
            us(r.iceoryx2_rewrite.latency.p99_ns)
        );
    }
    println!(
        "(same%: share of messages whose sender and receiver ran on the same CPU; those wait for a context switch)"
    );
    println!();
    println!("flatness (iceoryx2 median 6MB / 4KiB): {}  (expected ≤ {FLATNESS_MAX})", opt(flatness));
    println!(
        "socket / iceoryx2 median at 1.5MB:     {}  (expected ≥ {SOCKET_OVER_ICEORYX2_1_5MB_MIN})",
        opt(socket_over)
    );
    println!("meets expectations: {}", if meets { "yes" } else { "no" });
    Ok(())
}
