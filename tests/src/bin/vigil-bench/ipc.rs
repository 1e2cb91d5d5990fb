//! `vigil-bench ipc`: publish→receive latency of one message between two processes, for
//! iceoryx2 publish-subscribe (zero-copy shared memory, Vigil's `frames` shape) and, side by
//! side in the same run, a Unix domain stream socket carrying the same bytes.
//!
//! Sizes: 4 KiB, 1.5 MB (640×480 RGB8 + u16 depth) and 6 MB (1280×960). This process is the
//! sender; it spawns itself (`ipc-receiver`) as the receiver, one receiver process per size and
//! transport, and kills it on any failure. Both stamp `CLOCK_MONOTONIC`: the sender right before
//! `send()` / `write_all`, the receiver as soon as it holds the sample / has the complete
//! message in its buffer; latency = receive stamp − send stamp. One message is in flight at a
//! time: the sender waits for the receiver's acknowledgement, then pauses, so no queue ever
//! inflates a figure. The first `--warmup` messages are discarded. The receiver returns its
//! latencies as one JSON line on its stdout.
//!
//! Both sides also note which CPU they ran on for each message (outside the timed part): on a
//! loaded 2-core machine the scheduler sometimes puts both peers on one CPU, and then a message
//! waits for a context switch (~10 µs here instead of ~1 µs). The report gives that share per
//! series (`*_same_cpu_pct`) so such figures are recognised rather than hidden.
//!
//! Expectation (what the design relies on): iceoryx2 latency does not grow with the payload
//! (6 MB median ≤ 2 × 4 KiB median) and, at 1.5 MB, the socket is at least 100× slower.

mod child;
mod iox;
mod report;
mod socket;
mod wire;

use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use ipc_types::{FrameHeader, FrameLayout};
use serde::{Deserialize, Serialize};

use crate::host::Host;
use crate::stats::Summary;

/// Arguments of `vigil-bench ipc`.
#[derive(Debug, Clone, Args)]
pub struct IpcArgs {
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed messages per size and transport [default: 2000 at 4 KiB, 1000 at 1.5 MB, 300 at 6 MB].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub iterations: Option<u32>,
    /// Messages sent first and discarded (page faults, cold caches, connection set-up).
    #[arg(long, default_value_t = 50)]
    pub warmup: u32,
    /// Pause after each acknowledged message, microseconds (lets the system settle).
    #[arg(long, default_value_t = 200)]
    pub pause_us: u64,
    /// How the socket receiver reads: busy-polled non-blocking reads (best case, like the
    /// iceoryx2 receiver) or plain blocking reads.
    #[arg(long, value_enum, default_value_t = SocketRead::Busy)]
    pub socket_read: SocketRead,
    /// Give up when a peer makes no progress for this long, seconds.
    #[arg(long, default_value_t = 10)]
    pub timeout_s: u64,
    /// Do not pin sender and receiver to separate CPUs (by default they run on CPUs 0 and 1
    /// when the machine has two or more, so they never wait for each other's time slice).
    #[arg(long)]
    pub no_pin: bool,
}

/// The transports compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    /// iceoryx2 publish-subscribe over shared memory.
    Iceoryx2,
    /// Unix domain stream socket.
    Socket,
}

/// How the socket receiver waits for data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SocketRead {
    /// Non-blocking reads in a spin loop.
    Busy,
    /// Blocking reads.
    Blocking,
}

impl SocketRead {
    /// The command-line spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Busy => "busy",
            Self::Blocking => "blocking",
        }
    }
}

/// Arguments of the hidden `ipc-receiver` role.
#[derive(Debug, Clone, Args)]
pub struct ReceiverArgs {
    /// Transport to receive on.
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// Payload bytes of every message.
    #[arg(long)]
    pub bytes: usize,
    /// Messages to receive (warm-up included).
    #[arg(long)]
    pub count: usize,
    /// iceoryx2 service name, or socket path.
    #[arg(long)]
    pub endpoint: String,
    /// Socket read mode.
    #[arg(long, value_enum, default_value_t = SocketRead::Busy)]
    pub socket_read: SocketRead,
    /// The sender's process id: the receiver exits when it is no longer its parent.
    #[arg(long)]
    pub parent_pid: u32,
    /// Exit when nothing arrives for this long, seconds.
    #[arg(long, default_value_t = 10)]
    pub timeout_s: u64,
    /// CPU to pin the receiver to.
    #[arg(long)]
    pub pin_cpu: Option<usize>,
}

/// One message size under test.
#[derive(Debug, Clone, Copy)]
struct Case {
    label: &'static str,
    bytes: usize,
    layout: Option<FrameLayout>,
    default_iterations: u32,
}

const VGA: FrameLayout = FrameLayout { width_px: 640, height_px: 480 };
const SXGA: FrameLayout = FrameLayout { width_px: 1280, height_px: 960 };

const CASES: [Case; 3] = [
    Case { label: "4KiB", bytes: 4096, layout: None, default_iterations: 2000 },
    Case { label: "1.5MB", bytes: 640 * 480 * 5, layout: Some(VGA), default_iterations: 1000 },
    Case { label: "6MB", bytes: 1280 * 960 * 5, layout: Some(SXGA), default_iterations: 300 },
];

/// What one transport run needs on the sender side.
#[derive(Clone)]
pub struct Plan<'a> {
    /// Payload bytes per message.
    pub bytes: usize,
    /// Messages to send, warm-up included.
    pub total: usize,
    /// Pause after each acknowledgement.
    pub pause: Duration,
    /// Progress timeout for both peers.
    pub timeout: Duration,
    /// Header template (frame id and stamp are set per message).
    pub header: FrameHeader,
    /// Payload bytes.
    pub payload: &'a [u8],
    /// Socket receiver read mode.
    pub socket_read: SocketRead,
    /// Rewrite the whole iceoryx2 payload before every send (see `iox`).
    pub rewrite: bool,
    /// CPU for the receiver, when pinning.
    pub receiver_cpu: Option<usize>,
}

/// The command that starts a receiver for `plan` on `transport` at `endpoint`.
fn receiver_command(plan: &Plan<'_>, transport: Transport, endpoint: &str) -> Result<Command> {
    let exe = std::env::current_exe().context("locating the vigil-bench executable")?;
    let mut cmd = Command::new(exe);
    let transport = match transport {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::Socket => "socket",
    };
    cmd.arg("ipc-receiver")
        .args(["--transport", transport])
        .args(["--bytes", &plan.bytes.to_string()])
        .args(["--count", &plan.total.to_string()])
        .args(["--endpoint", endpoint])
        .args(["--socket-read", plan.socket_read.as_str()])
        .args(["--parent-pid", &std::process::id().to_string()])
        .args(["--timeout-s", &plan.timeout.as_secs().max(1).to_string()]);
    if let Some(cpu) = plan.receiver_cpu {
        cmd.args(["--pin-cpu", &cpu.to_string()]);
    }
    Ok(cmd)
}

/// What a receiver prints on stdout: one JSON line.
#[derive(Debug, Serialize, Deserialize)]
struct ReceiverReport {
    /// Receive stamp minus send stamp per message, in message order, nanoseconds.
    latencies_ns: Vec<u64>,
    /// CPU the receiver was on when it took each message (read after the stamp).
    cpus: Vec<Option<u16>>,
}

/// One transport run: per message, its latency and where both peers ran.
pub struct Measured {
    /// Latencies in message order, nanoseconds.
    pub latencies_ns: Vec<u64>,
    /// Receiver CPU per message.
    pub receiver_cpus: Vec<Option<u16>>,
    /// Sender CPU per message (read after the acknowledgement, outside the timed part).
    pub sender_cpus: Vec<Option<u16>>,
}

/// Parses a receiver's stdout, checks it reported every message, joins the sender's CPUs.
fn parse_report(out: &str, total: usize, sender_cpus: Vec<Option<u16>>) -> Result<Measured> {
    let line = out.lines().rev().find(|l| !l.trim().is_empty()).context("the receiver printed no report")?;
    let report: ReceiverReport = serde_json::from_str(line).context("parsing the receiver's report")?;
    if report.latencies_ns.len() != total || report.cpus.len() != total || sender_cpus.len() != total {
        bail!(
            "the receiver reported {} latencies and {} CPUs, the sender {} CPUs, expected {total}",
            report.latencies_ns.len(),
            report.cpus.len(),
            sender_cpus.len()
        );
    }
    Ok(Measured { latencies_ns: report.latencies_ns, receiver_cpus: report.cpus, sender_cpus })
}

/// Percentage of `sender` / `receiver` pairs on the same CPU, over the pairs where both are
/// known; `None` when none is.
fn same_cpu_pct(sender: &[Option<u16>], receiver: &[Option<u16>]) -> Option<f64> {
    let known: Vec<bool> =
        sender.iter().zip(receiver).filter_map(|(s, r)| Some(s.as_ref()? == r.as_ref()?)).collect();
    let same = known.iter().filter(|b| **b).count();
    (!known.is_empty()).then(|| 100.0 * same as f64 / known.len() as f64)
}

/// Ends a receiver that lost its sender (parent gone, or silent for longer than the timeout).
/// Cheap enough for busy loops: it looks at the clock and the parent only every 1024 ticks.
pub struct Watchdog {
    parent_pid: u32,
    timeout: Duration,
    last: Instant,
    ticks: u32,
}

impl Watchdog {
    /// Starts the timeout now.
    pub fn new(parent_pid: u32, timeout: Duration) -> Self {
        Self { parent_pid, timeout, last: Instant::now(), ticks: 0 }
    }

    /// Progress was made.
    pub fn reset(&mut self) {
        self.last = Instant::now();
    }

    /// One idle iteration; fails when the sender is gone or silent too long.
    pub fn tick(&mut self) -> Result<()> {
        self.ticks = self.ticks.wrapping_add(1);
        if !self.ticks.is_multiple_of(1024) {
            return Ok(());
        }
        if std::os::unix::process::parent_id() != self.parent_pid {
            bail!("the sender (pid {}) is gone", self.parent_pid);
        }
        if self.last.elapsed() > self.timeout {
            bail!("nothing received for {:?}", self.timeout);
        }
        Ok(())
    }
}

/// Latency summary of one size on one transport (warm-up discarded).
#[derive(Debug, Clone, Copy)]
struct Series {
    latency: Summary,
    /// Share of timed messages whose sender and receiver were on the same CPU, percent.
    same_cpu_pct: Option<f64>,
}

/// Measured latencies of one size on both transports.
#[derive(Debug, Clone)]
struct CaseResult {
    case: Case,
    iterations: usize,
    iceoryx2: Series,
    iceoryx2_rewrite: Series,
    socket: Series,
}

/// Runs `vigil-bench ipc`.
pub fn run(args: &IpcArgs) -> Result<()> {
    let host = Host::detect();
    let warmup = args.warmup as usize;
    let pinned = !args.no_pin && host.cpus >= 2 && crate::sched::pin_to_cpu(0);
    eprintln!("ipc: sender and receiver pinned to CPUs 0 and 1: {pinned}");
    let started = Instant::now();
    let mut results = Vec::with_capacity(CASES.len());
    for case in CASES {
        let iterations = args.iterations.unwrap_or(case.default_iterations) as usize;
        let payload = wire::payload(case.bytes);
        let plan = Plan {
            bytes: case.bytes,
            total: warmup + iterations,
            pause: Duration::from_micros(args.pause_us),
            timeout: Duration::from_secs(args.timeout_s.max(1)),
            header: wire::header_for(case.bytes, case.layout, u64::from(std::process::id())),
            payload: &payload,
            socket_read: args.socket_read,
            rewrite: false,
            receiver_cpu: pinned.then_some(1),
        };
        let summarize = |name: &str, m: Measured| -> Result<Series> {
            let s = Summary::of(&m.latencies_ns[warmup..]).context("no timed messages")?;
            let same_cpu_pct = same_cpu_pct(&m.sender_cpus[warmup..], &m.receiver_cpus[warmup..]);
            eprintln!(
                "ipc: {:>5} {name:<8}: {} messages, median {:.3} µs, p99 {:.3} µs, same CPU {}",
                case.label,
                s.n,
                crate::stats::us(s.median_ns),
                crate::stats::us(s.p99_ns),
                same_cpu_pct.map_or_else(|| "unknown".to_owned(), |p| format!("{p:.1} %")),
            );
            Ok(Series { latency: s, same_cpu_pct })
        };
        let iceoryx2 = summarize(
            "iceoryx2",
            iox::measure(&plan).with_context(|| format!("iceoryx2 at {}", case.label))?,
        )?;
        let iceoryx2_rewrite = summarize(
            "iox+write",
            iox::measure(&Plan { rewrite: true, ..plan.clone() })
                .with_context(|| format!("iceoryx2 (payload rewritten) at {}", case.label))?,
        )?;
        let socket = summarize(
            "socket",
            socket::measure(&plan).with_context(|| format!("socket at {}", case.label))?,
        )?;
        results.push(CaseResult { case, iterations, iceoryx2, iceoryx2_rewrite, socket });
    }
    eprintln!("ipc: done in {:.1} s", started.elapsed().as_secs_f64());
    let config = report::Config {
        warmup,
        pause_us: args.pause_us,
        socket_read: args.socket_read.as_str(),
        ack: "iceoryx2: u64 service back, sender polls with yield; socket: 8 bytes back, blocking read",
        same_cpu: "share of timed messages whose sender and receiver ran on the same CPU",
        pinned,
        iceoryx2_payload: "headline: each pool chunk written once, then sent as is (transport only, like the socket's one buffer); iceoryx2_rewrite_*: whole payload written before every send",
        processes: "sender and receiver in separate processes",
        clock: "CLOCK_MONOTONIC",
    };
    report::print(args.json, host, config, &results)
}

/// Runs the hidden receiver role and prints its report on stdout.
pub fn run_receiver(args: &ReceiverArgs) -> Result<()> {
    if let Some(cpu) = args.pin_cpu
        && !crate::sched::pin_to_cpu(cpu)
    {
        eprintln!("ipc-receiver: could not pin to CPU {cpu}; running unpinned");
    }
    let (latencies_ns, cpus) = match args.transport {
        Transport::Iceoryx2 => iox::receive(args)?,
        Transport::Socket => socket::receive(args)?,
    };
    let line =
        serde_json::to_string(&ReceiverReport { latencies_ns, cpus }).context("encoding the report")?;
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}").and_then(|()| out.flush()).context("writing the report")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn same_cpu_share_ignores_unknown() {
        let s = [Some(0), Some(1), None, Some(1)];
        let r = [Some(0), Some(0), Some(1), Some(1)];
        assert_eq!(same_cpu_pct(&s, &r), Some(100.0 * 2.0 / 3.0));
        assert_eq!(same_cpu_pct(&[None], &[Some(1)]), None);
    }

    #[test]
    fn report_must_cover_every_message() {
        let line = r#"{"latencies_ns":[1,2],"cpus":[0,null]}"#;
        let m = parse_report(&format!("noise\n{line}\n"), 2, vec![Some(1), Some(1)]).unwrap();
        assert_eq!(m.latencies_ns, vec![1, 2]);
        assert_eq!(m.receiver_cpus, vec![Some(0), None]);
        assert!(parse_report(line, 3, vec![None; 3]).is_err());
        assert!(parse_report("", 0, vec![]).is_err());
    }

    #[test]
    fn cases_match_the_frame_layouts() {
        assert_eq!(CASES[1].bytes, VGA.payload_len());
        assert_eq!(CASES[2].bytes, SXGA.payload_len());
        assert_eq!((CASES[1].bytes, CASES[2].bytes), (1_536_000, 6_144_000));
    }
}
