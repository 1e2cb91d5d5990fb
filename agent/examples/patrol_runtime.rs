//! A minimal patrol runtime: the program on the vehicle computer that steers the agent over
//! shared memory (no HTTP, no token — it is a local peer) and reacts to change events.
//!
//! It sets the text queries, starts a baseline or patrol run on the iceoryx2 `control`
//! service, follows the agent's status while the vehicle drives (here: until frames stop
//! arriving), stops the run, and then consumes the `events` stream until every cluster of the
//! run has a verdict — printing one JSON line per event (what a real runtime would turn into
//! "re-route to inspect") and a JSON summary at the end.
//!
//! ```text
//! cargo run -p agent --example patrol_runtime -- --prefix vigil/default --site office \
//!     --kind patrol --query trash --query "small items"
//! ```

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use agent::client::ControlClient;
use anyhow::{Context, bail};
use clap::Parser;
use iceoryx2::prelude::*;
use ipc_types::services::{self, Ipc};
use ipc_types::{ChangeState, ControlRequest, ControlResponse, RunKind, ServiceNames};

/// Example patrol runtime steering vigil-agent over iceoryx2.
#[derive(Debug, Parser)]
struct Args {
    /// Service prefix of the agent.
    #[arg(long, default_value = "vigil/default")]
    prefix: String,
    /// Site of the run.
    #[arg(long)]
    site: String,
    /// `baseline` or `patrol`.
    #[arg(long, default_value = "patrol")]
    kind: String,
    /// Text queries to set before the run (repeat).
    #[arg(long = "query")]
    queries: Vec<String>,
    /// Stop the run after frames stopped arriving for this many seconds (once some arrived).
    #[arg(long, default_value_t = 3.0)]
    idle_stop_s: f64,
    /// Longest wait for the first frame, seconds.
    #[arg(long, default_value_t = 60.0)]
    first_frame_timeout_s: f64,
    /// Longest wait for the verdicts after the stop, seconds.
    #[arg(long, default_value_t = 60.0)]
    verdict_timeout_s: f64,
}

fn ok(resp: ControlResponse) -> anyhow::Result<String> {
    match resp {
        ControlResponse::Ok { message, .. } => Ok(message),
        other => bail!("unexpected answer {other:?}"),
    }
}

fn state_name(s: Option<ChangeState>) -> &'static str {
    match s {
        Some(ChangeState::Candidate) => "candidate",
        Some(ChangeState::Changed) => "changed",
        Some(ChangeState::Unchanged) => "unchanged",
        Some(ChangeState::Unverified) => "unverified",
        None => "unknown",
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let kind = match args.kind.as_str() {
        "baseline" => RunKind::Baseline,
        "patrol" => RunKind::Patrol,
        k => bail!("--kind {k:?}: baseline or patrol"),
    };
    let t = Duration::from_secs(5);
    let control = ControlClient::connect(&args.prefix).context("control service")?;
    // Subscribe before the run starts so no event of it is missed (the service keeps no history).
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("node: {e:?}"))?;
    let names = ServiceNames::new(&args.prefix)?;
    let events = services::events_service(&node, &names)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("events subscriber: {e:?}"))?;
    // Woken when the agent publishes events, instead of polling the subscriber.
    let events_ready = services::events_ready_service(&node, &names)?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("events/ready listener: {e:?}"))?;

    let status = control.status(t).context("the agent does not answer")?;
    eprintln!("patrol-runtime: agent {} on {}", status.version, status.service_prefix);
    if !args.queries.is_empty() {
        let m = ok(control.command(&ControlRequest::SetQueries { texts: args.queries.clone() }, t)?)?;
        eprintln!("patrol-runtime: {m}");
    }
    let started = control.command(
        &ControlRequest::StartRun { kind, site: args.site.clone(), baseline: None, unregistered: false },
        t,
    )?;
    let run = match started {
        ControlResponse::Ok { run: Some(r), message } => {
            eprintln!("patrol-runtime: {message}");
            r
        }
        other => bail!("start refused: {other:?}"),
    };

    // Drive: follow the status until the frames stop.
    let begin = Instant::now();
    let (mut last_count, mut last_change) = (status.frames_accepted, Instant::now());
    let mut saw_frames = false;
    loop {
        std::thread::sleep(Duration::from_millis(250));
        let s = control.status(t)?;
        if s.frames_accepted != last_count {
            last_count = s.frames_accepted;
            last_change = Instant::now();
            saw_frames = true;
        }
        if saw_frames && last_change.elapsed().as_secs_f64() >= args.idle_stop_s {
            break;
        }
        if !saw_frames && begin.elapsed().as_secs_f64() >= args.first_frame_timeout_s {
            let _ = control.command(&ControlRequest::StopRun, t);
            bail!("no frame arrived within {} s", args.first_frame_timeout_s);
        }
    }
    let stopped = ok(control.command(&ControlRequest::StopRun, t)?)?;
    eprintln!("patrol-runtime: {stopped}");

    // React: consume change events until every cluster of this run has a verdict.
    let mut latest: BTreeMap<(String, u64), Option<ChangeState>> = BTreeMap::new();
    let mut received = 0u64;
    let deadline = Instant::now() + Duration::from_secs_f64(args.verdict_timeout_s);
    let settled = loop {
        while let Some(sample) = events.receive().map_err(|e| anyhow::anyhow!("events: {e:?}"))? {
            let e = *sample.payload();
            if e.run_id != run.run_id {
                continue;
            }
            received += 1;
            let query = e.query_text().unwrap_or("?").to_owned();
            let state = e.change_state();
            println!(
                "{}",
                serde_json::json!({
                    "event": "change", "run_id": e.run_id, "cluster_id": e.cluster_id, "query": query,
                    "state": state_name(state), "centroid_m": e.centroid_world_m, "extent_m": e.extent_m,
                    "likelihood": if e.likelihood.is_finite() { Some(e.likelihood) } else { None },
                })
            );
            latest.insert((query, e.cluster_id), state);
        }
        let clusters = control.clusters(None, t)?;
        let open =
            clusters.iter().filter(|c| c.run_id == run.run_id && c.state == ChangeState::Candidate).count();
        if kind == RunKind::Baseline || (open == 0 && !clusters.is_empty()) {
            break true;
        }
        let now = Instant::now();
        if now >= deadline {
            break false;
        }
        // Until the next events, at most a second (the cluster list is looked at again then).
        let _ = events_ready.timed_wait(|_| {}, (deadline - now).min(Duration::from_secs(1)));
    };
    let mut by_state: BTreeMap<&str, u64> = BTreeMap::new();
    for s in latest.values() {
        *by_state.entry(state_name(*s)).or_default() += 1;
    }
    println!(
        "{}",
        serde_json::json!({
            "event": "summary", "run": run.name, "run_id": run.run_id, "kind": args.kind,
            "events": received, "clusters_with_events": latest.len(), "by_state": by_state,
            "settled": settled,
        })
    );
    if !settled {
        bail!("not every cluster got a verdict within {} s", args.verdict_timeout_s);
    }
    Ok(())
}
