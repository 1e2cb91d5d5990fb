//! `vigil status [--watch [SECS]]`: the agent's status (`GET /v1/status`): run, rates, every
//! bound with its fill, the VLM queue and link, disk use. `--watch` redraws it in place on a
//! terminal (a new block per refresh otherwise) and adds the frame rate seen between refreshes.
//! Every text from the agent is shown through [`esc`].

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use agent::api::model::Status;

use crate::cli::StatusArgs;
use crate::http::Api;
use crate::term::{self, esc};

fn bytes(b: u64) -> String {
    const U: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut i = 0;
    while v >= 1024.0 && i < U.len() - 1 {
        v /= 1024.0;
        i += 1;
    }
    if i == 0 { format!("{b} B") } else { format!("{v:.1} {}", U[i]) }
}

fn bar(fill: f64) -> String {
    let n = (fill.clamp(0.0, 1.0) * 10.0).round() as usize;
    format!("[{}{}]", "#".repeat(n), ".".repeat(10 - n))
}

/// The status screen. `seen` is the client-side frame rate between two refreshes (watch).
pub fn render(s: &Status, url: &str, seen: Option<f64>) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "vigil-agent {}  prefix {}  up {:.0} s  api {}",
        esc(&s.version),
        esc(&s.service_prefix),
        s.uptime_s,
        esc(url)
    );
    let run = match &s.run {
        Some(r) => format!(
            "{} ({:?}, {}{}) site {}, {} keyframes",
            esc(&r.name),
            r.kind,
            if r.active { "active" } else { "stopped" },
            r.baseline.as_ref().map_or(String::new(), |b| format!(", against {}", esc(b))),
            esc(&r.site),
            r.keyframes
        ),
        None => "none".into(),
    };
    let _ = writeln!(o, "run       {run}");
    for w in &s.warnings {
        let _ = writeln!(o, "WARNING   {}", esc(w));
    }
    if let Some(r) = &s.registration {
        let cm_deg = |m: Option<f64>, d: Option<f64>| match (m, d) {
            (Some(m), Some(d)) => format!("{:.1} cm / {d:.2}°", m * 100.0),
            _ => "-".into(),
        };
        let transform = match (r.baseline_from_run_translation_m, r.baseline_from_run_quat_xyzw) {
            (Some(t), Some(q)) => {
                let yaw = (2.0 * (q[3] * q[2] + q[0] * q[1])).atan2(1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]));
                format!(
                    "  baseline_from_run t [{:.3}, {:.3}, {:.3}] m yaw {:.2}°",
                    t[0],
                    t[1],
                    t[2],
                    yaw.to_degrees()
                )
            }
            _ => String::new(),
        };
        let _ = writeln!(
            o,
            "register  {}{}: {} of {} relocalised keyframes agree, rms {}, newest {}{transform}",
            esc(&r.state),
            if r.state == "stale" { " (the newest keyframes drift from the alignment)" } else { "" },
            r.inliers,
            r.pairs,
            cm_deg(r.rms_m, r.rms_deg),
            cm_deg(r.recent_m, r.recent_deg),
        );
    }
    let _ = writeln!(
        o,
        "queries   v{}: {}",
        s.query_version,
        if s.queries.is_empty() {
            "(none)".into()
        } else {
            s.queries.iter().map(|q| esc(q)).collect::<Vec<_>>().join(", ")
        }
    );
    let rejected: u64 = s.frames_rejected.iter().map(|c| c.count).sum();
    let reasons: Vec<String> = s
        .frames_rejected
        .iter()
        .filter(|c| c.count > 0)
        .map(|c| format!("{}={}", esc(&c.name), c.count))
        .collect();
    let _ = writeln!(
        o,
        "frames    received {}  accepted {}  rejected {}{}  lost {}",
        s.frames_received,
        s.frames_accepted,
        rejected,
        if reasons.is_empty() { String::new() } else { format!(" [{}]", reasons.join(" ")) },
        s.frames_lost
    );
    let _ = writeln!(
        o,
        "rates     frames {:.1} Hz  keyframes {:.1} Hz{}  keyframes total {}",
        s.frame_rate_hz,
        s.keyframe_rate_hz,
        seen.map_or(String::new(), |r| format!("  (seen by this view {r:.1} Hz)")),
        s.keyframes
    );
    let sensor = match s.last_frame {
        Some((stream, frame)) => {
            format!("{} stream(s), last frame {frame} of stream {stream}", s.streams_seen)
        }
        None => "no frame yet".into(),
    };
    let vlm = if s.vlm.enabled {
        format!(
            "{}, queue {}/{}, in flight {}, median {}, sent {} answered {} failed {}",
            match s.vlm.reachable {
                Some(true) => "reachable",
                Some(false) => "UNREACHABLE",
                None => "?",
            },
            s.vlm.queue_depth,
            s.vlm.queue_capacity,
            s.vlm.in_flight,
            s.vlm.median_latency_ms.map_or("-".into(), |ms| format!("{ms} ms")),
            s.vlm.sent,
            s.vlm.answered,
            s.vlm.failed
        )
    } else {
        "off (local scorer decides)".into()
    };
    let _ =
        writeln!(o, "link      sensor: {sensor}; detector: {} detections joined", s.counter("join_joined"));
    let _ = writeln!(o, "vlm       {vlm}");
    let _ = writeln!(
        o,
        "change    {} clusters; {} assessed, {} events published, {} evidence images",
        s.clusters_total,
        s.counter("change_clusters_assessed"),
        s.counter("change_events_published"),
        s.counter("change_evidence_written")
    );
    let d = &s.disk;
    let _ = writeln!(
        o,
        "disk      logs {} of {} ({} free)  archive {} of {} ({} free)",
        bytes(d.record_bytes),
        bytes(d.record_budget_bytes),
        d.record_fs_free_bytes.map_or("?".into(), bytes),
        d.archive_bytes.map_or("-".into(), bytes),
        bytes(d.archive_budget_bytes),
        d.data_fs_free_bytes.map_or("?".into(), bytes)
    );
    let _ = writeln!(
        o,
        "bounds    {:<26} {:>12} / {:<12} {:>6}  {:<12} dropped",
        "name", "len", "capacity", "fill", ""
    );
    for b in &s.bounds {
        let _ = writeln!(
            o,
            "          {:<26} {:>12} / {:<12} {:>5.1}%  {} {}",
            esc(&b.name),
            b.len,
            b.capacity,
            100.0 * b.fill,
            bar(b.fill),
            b.dropped
        );
    }
    let a = &s.api;
    let _ = writeln!(
        o,
        "api       {} requests, {} unauthorized, {} bad paths, {} too large, {} busy, {} served, {} connections",
        a.requests,
        a.unauthorized,
        a.bad_paths,
        a.too_large,
        a.busy,
        bytes(a.file_bytes_served),
        a.connections
    );
    let _ = writeln!(
        o,
        "          {} sending headers; closed unfinished: {} shed, {} timed out; {} heads too large",
        a.reading_headers, a.shed, a.header_timeouts, a.headers_too_large
    );
    o
}

pub fn run(api: &Api, args: StatusArgs, json: bool) -> anyhow::Result<()> {
    let tty = std::io::stdout().is_terminal();
    let mut prev: Option<(Instant, u64)> = None;
    let mut shown = 0u64;
    loop {
        let s: Status = api.get("/v1/status")?;
        let now = Instant::now();
        let seen = prev.map(|(t, n)| {
            s.frames_accepted.saturating_sub(n) as f64 / now.duration_since(t).as_secs_f64().max(1e-3)
        });
        prev = Some((now, s.frames_accepted));
        if json {
            // One document per refresh (a line each while watching).
            println!("{}", term::json(&s, args.watch.is_none())?);
        } else {
            let screen = render(&s, api.base().as_str(), seen);
            if args.watch.is_some() && tty {
                print!("\x1b[2J\x1b[H{screen}");
            } else {
                if shown > 0 {
                    println!();
                }
                print!("{screen}");
            }
        }
        shown += 1;
        match args.watch {
            Some(every) if args.count == 0 || shown < args.count => {
                std::thread::sleep(Duration::from_secs_f64(every.max(0.2)));
            }
            _ => return Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use agent::api::model::{ApiCounters, DiskInfo};
    use ipc_types::{AgentStatus, CounterEntry, QueueFill, RunKind, RunStatus};

    /// A status whose every text holds terminal control sequences (an agent that let them
    /// through, or a hostile one) renders with them escaped.
    #[test]
    fn agent_texts_are_rendered_escaped() {
        let hostile = "\u{1b}]0;PWNED\u{7}\u{1b}[2J";
        let st = AgentStatus {
            version: format!("0.1{hostile}"),
            service_prefix: format!("vigil/{hostile}"),
            uptime_s: 1.0,
            frames_received: 0,
            frames_accepted: 0,
            frames_rejected: vec![CounterEntry { name: format!("crc{hostile}"), count: 1 }],
            frames_lost: 0,
            streams_seen: 0,
            keyframes: 0,
            frame_rate_hz: 0.0,
            keyframe_rate_hz: 0.0,
            last_frame: None,
            queries: (3, vec!["trash".into(), format!("x{hostile}"), "tr\0ash".into()]),
            run: Some(RunStatus {
                run_id: 1,
                name: format!("lab{hostile}"),
                site: format!("lab\u{202e}{hostile}"),
                kind: RunKind::Patrol,
                baseline: Some(format!("b{hostile}")),
                active: true,
                keyframes: 0,
            }),
            bounded: vec![QueueFill { name: format!("q{hostile}"), len: 1, capacity: 2, dropped: 0 }],
            counters: Vec::new(),
            fusion: Vec::new(),
            clusters: Vec::new(),
            clusters_total: 0,
            registration: None,
            warnings: vec![format!("run lab: every detection refused{hostile}")],
        };
        let disk = DiskInfo {
            record_dir: "/r".into(),
            record_bytes: 0,
            record_budget_bytes: 1,
            record_fs_free_bytes: None,
            data_dir: "/d".into(),
            archive_bytes: None,
            archive_budget_bytes: 1,
            data_fs_free_bytes: None,
        };
        let status = Status::from_agent(st, disk, ApiCounters::default());
        let screen = render(&status, "http://127.0.0.1:7476/", None);
        assert!(!screen.chars().any(|c| c != '\n' && !term::printable(c)), "{screen:?}");
        assert!(screen.contains("x\\u{1b}]0;PWNED\\u{7}\\u{1b}[2J"), "{screen}");
        assert!(screen.contains("tr\\u{0}ash"), "{screen}");
        assert!(screen.contains("lab\\u{202e}\\u{1b}"), "{screen}");
        assert!(screen.contains("against b\\u{1b}"), "{screen}");
        assert!(screen.contains("WARNING   run lab: every detection refused\\u{1b}"), "{screen}");
        let json = term::json(&status, true).unwrap();
        assert!(!json.chars().any(|c| c != '\n' && !term::printable(c)), "{json:?}");
    }
}
