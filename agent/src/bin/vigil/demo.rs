//! `vigil demo`: the main job on built-in defaults. Starts the real processes — `vigil-agent`,
//! `vigil-sim-detector` and `vigil-sensor` on the synthetic office — on a private service
//! prefix, runs a baseline and a patrol (change run 1) of the site, waits for the change
//! filter's verdicts and prints every cluster with its query, prefilter score, likelihood,
//! verdict and the ground truth, plus counts and timings. Evidence images, the run archive,
//! logs and a JSON table go to the output folder.
//!
//! In field conditions, not our bench's: a stereo depth camera (flying pixels, holes), masks
//! whose edges are off by up to 3 px, and a patrol that does not retrace its baseline (change
//! run 1's default route, 0.4 m to the side).
//!
//! Ground truth comes from `vigil-sensor truth` (the world's object table), labelled by the one
//! rule the bench and the report use too ([`agent::report::truth`]): a cluster is a real change
//! when its centroid lies inside an object added since the baseline (box grown by 5 cm); the
//! demo prints the precision and recall of its flagged clusters and the IoU of their boxes.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use agent::client::ControlClient;
use agent::report::truth::{TruthObject, box_iou, changed_object, truth_objects};
use agent::status::status_line;
use anyhow::{Context, bail};
use ipc_types::{ChangeState, ClusterStatus, ControlRequest, RunKind};

use crate::cli::DemoArgs;
use crate::term::{self, esc};

/// With `--json` the human report goes to stderr and stdout carries only the cluster table.
static JSON: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

macro_rules! say {
    ($($t:tt)*) => {
        if JSON.load(std::sync::atomic::Ordering::Relaxed) { eprintln!($($t)*) } else { println!($($t)*) }
    };
}

/// The paper's queries for the office (§5.1).
const QUERIES: [&str; 4] = ["electronics", "general clutter", "small items", "trash"];

/// Kills the child on drop unless it already exited, so an error path leaves no orphan.
struct Guard {
    name: &'static str,
    child: Child,
}

impl Guard {
    fn terminate(&mut self, grace: Duration) -> anyhow::Result<()> {
        if self.child.try_wait()?.is_some() {
            return Ok(());
        }
        let pid = libc::pid_t::try_from(self.child.id()).context("pid")?;
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if self.child.try_wait()?.is_some() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.child.kill()?;
        bail!("{} did not stop within {:?} of SIGTERM", self.name, grace);
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn binary(dir: &Path, name: &str) -> anyhow::Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!(
            "{} not found; build the workspace first (cargo build --release --workspace --bins)",
            p.display()
        );
    }
    Ok(p)
}

fn spawn(dir: &Path, name: &'static str, args: &[&str], log: &Path) -> anyhow::Result<Guard> {
    let err = File::create(log).with_context(|| format!("creating {}", log.display()))?;
    let child = Command::new(binary(dir, name)?)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {name}"))?;
    Ok(Guard { name, child })
}

/// The added object a cluster is a true change of, by the one ground-truth rule
/// ([`agent::report::truth`]), with the 3D IoU of their boxes.
fn truth_of<'a>(objects: &'a [TruthObject], c: &ClusterStatus) -> Option<(&'a TruthObject, f64)> {
    changed_object(objects, &c.centroid_m).map(|o| (o, box_iou((c.min_m, c.max_m), o.aabb())))
}

/// The depth model of the demo's camera, both runs (`vigil-sensor` `depth=`).
const DEPTH_MODEL: &str = "stereo";
/// Edge error of the demo detector's masks, pixels (`vigil-sim-detector --mask-edge-px`).
const MASK_EDGE_PX: u32 = 3;

/// Publishes one run of the office and waits for the sensor to finish.
fn drive_run(
    dir: &Path,
    prefix: &str,
    run: &str,
    args: &DemoArgs,
    client: &ControlClient,
    log: &Path,
) -> anyhow::Result<u64> {
    // Field conditions (issue 17): a stereo camera (flying pixels at depth edges, holes), and
    // the patrol on its default route, which is not the baseline's (change1: offset 0.4 m).
    let source = format!("world:office:{run}:depth={DEPTH_MODEL}");
    let frames = args.frames.to_string();
    let fps = args.fps.to_string();
    let mut sensor = spawn(
        dir,
        "vigil-sensor",
        &[
            "--prefix",
            prefix,
            "--source",
            &source,
            "--frames",
            &frames,
            "--fps",
            &fps,
            "--wait-for-subscriber",
            "10",
        ],
        log,
    )?;
    let started = Instant::now();
    let exit = loop {
        if let Some(code) = sensor.child.try_wait()? {
            break code;
        }
        std::thread::sleep(Duration::from_secs(2));
        if let Ok(s) = client.status(Duration::from_secs(1)) {
            say!("  [{:>5.1}s] {}", started.elapsed().as_secs_f64(), status_line(&s));
        }
    };
    let mut out = String::new();
    if let Some(mut o) = sensor.child.stdout.take() {
        std::io::Read::read_to_string(&mut o, &mut out)?;
    }
    if !exit.success() {
        bail!("vigil-sensor ({source}) failed ({exit}); see {}", log.display());
    }
    let summary: serde_json::Value =
        serde_json::from_str(out.lines().last().unwrap_or("{}")).context("reading vigil-sensor's summary")?;
    Ok(summary["frames_published"].as_u64().unwrap_or(0))
}

fn command(client: &ControlClient, req: ControlRequest) -> anyhow::Result<String> {
    match client.command(&req, Duration::from_secs(10))? {
        ipc_types::ControlResponse::Ok { message, .. } => Ok(message),
        other => bail!("unexpected answer {other:?}"),
    }
}

fn all_clusters(client: &ControlClient) -> anyhow::Result<Vec<ClusterStatus>> {
    Ok(client.clusters(None, Duration::from_secs(5))?)
}

fn state_name(s: ChangeState) -> &'static str {
    match s {
        ChangeState::Candidate => "candidate",
        ChangeState::Changed => "CHANGED",
        ChangeState::Unchanged => "unchanged",
        ChangeState::Unverified => "unverified",
    }
}

fn f(x: f32) -> String {
    if x.is_finite() { format!("{x:.2}") } else { "-".into() }
}

pub fn run(args: DemoArgs, json: bool) -> anyhow::Result<()> {
    JSON.store(json, std::sync::atomic::Ordering::Relaxed);
    let t0 = Instant::now();
    let dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?.parent().context("executable has no folder")?.to_path_buf(),
    };
    let out = args.out.clone();
    let logs = out.join("logs");
    let data = out.join("data");
    // A fresh archive each time: the demo's baseline is the one it records now.
    let _ = std::fs::remove_dir_all(&data);
    let _ = std::fs::remove_dir_all(out.join("mcap"));
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let prefix = format!("vigil/demo-{}", std::process::id());
    say!("vigil demo: synthetic office, agent + simulated detector + sensor on {prefix}");
    say!("  output: {}", out.display());

    let data_s = data.to_string_lossy().into_owned();
    // The demo steers its agent over iceoryx2; its HTTP API takes a free port so the demo never
    // collides with an agent already serving the default one.
    let mcap_s = out.join("mcap").to_string_lossy().into_owned();
    let mut agent_args = vec![
        "--prefix",
        prefix.as_str(),
        "--status-interval",
        "5",
        "--data-dir",
        data_s.as_str(),
        "--api-bind",
        "127.0.0.1:0",
        "--record-dir",
        mcap_s.as_str(),
    ];
    let (url, model);
    if let Some(u) = &args.vlm_url {
        url = u.clone();
        model = args.vlm_model.clone().unwrap_or_default();
        agent_args.extend_from_slice(&["--vlm-url", url.as_str(), "--vlm-model", model.as_str()]);
        agent_args.extend_from_slice(&["--vlm-provider", args.vlm_provider.as_str()]);
    }
    let mut agent_proc = spawn(&dir, "vigil-agent", &agent_args, &logs.join("agent.log"))?;
    let client = ControlClient::connect(&prefix)?;
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        match client.status(Duration::from_millis(200)) {
            Ok(_) => break,
            Err(_) if agent_proc.child.try_wait()?.is_some() => {
                bail!("vigil-agent exited; see {}", logs.join("agent.log").display())
            }
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => return Err(e).context("the agent did not come up"),
        }
    }
    // A segmenter's masks overlap object edges: grown or shrunk by up to MASK_EDGE_PX pixels.
    let edge = MASK_EDGE_PX.to_string();
    let mut detector = spawn(
        &dir,
        "vigil-sim-detector",
        &["--prefix", &prefix, "--mask-edge-px", &edge],
        &logs.join("detector.log"),
    )?;
    say!("  {}", command(&client, ControlRequest::SetQueries { texts: QUERIES.map(String::from).to_vec() })?);

    let mut timings = Vec::new();
    let mut published = Vec::new();
    for (kind, run) in [(RunKind::Baseline, "baseline"), (RunKind::Patrol, "change1")] {
        let t = Instant::now();
        say!(
            "\n{run}: {}",
            command(
                &client,
                ControlRequest::StartRun { kind, site: "office".into(), baseline: None, unregistered: false }
            )?
        );
        let n = drive_run(&dir, &prefix, run, &args, &client, &logs.join(format!("sensor-{run}.log")))?;
        // Let the last keyframes' detections arrive before the run stops.
        std::thread::sleep(Duration::from_millis(1500));
        say!("  {}", command(&client, ControlRequest::StopRun)?);
        timings.push((run, t.elapsed().as_secs_f64()));
        published.push((run, n));
    }

    // Wait for the change filter to decide about every cluster of the patrol.
    let t = Instant::now();
    let clusters = loop {
        let c = all_clusters(&client)?;
        let open = c.iter().filter(|c| c.state == ChangeState::Candidate).count();
        if open == 0 || t.elapsed() > Duration::from_secs(args.verdict_timeout_s) {
            break c;
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    timings.push(("verdicts", t.elapsed().as_secs_f64()));
    let status = client.status(Duration::from_secs(2))?;
    detector.terminate(Duration::from_secs(3))?;
    agent_proc.terminate(Duration::from_secs(5))?;

    let truth_path = out.join("truth-office-change1.json");
    let st = Command::new(binary(&dir, "vigil-sensor")?)
        .args(["truth", "--env", "office", "--run", "change1", "--out"])
        .arg(&truth_path)
        .stdout(Stdio::null())
        .status()
        .context("vigil-sensor truth")?;
    if !st.success() {
        bail!("vigil-sensor truth failed ({st})");
    }
    let truth_json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&truth_path)?).context("reading the ground truth")?;
    let objects = truth_objects(&truth_json).context("the ground truth has no object table")?;

    say!(
        "\nclusters of the patrol (largest first; truth: the added object under the centroid, with the IoU of their boxes)"
    );
    say!(
        "  {:>4} {:<16} {:>6} {:>9} {:>6} {:>6} {:<10} {:<10} truth",
        "id",
        "query",
        "voxels",
        "prefilter",
        "score",
        "lik.",
        "verdict",
        "by"
    );
    let (mut tp, mut fp, mut tn, mut fn_, mut unv) = (0, 0, 0, 0, 0);
    let mut rows = Vec::new();
    let mut ious = Vec::new();
    for c in &clusters {
        let t = truth_of(&objects, c);
        if let (ChangeState::Changed, Some((_, iou))) = (c.state, t) {
            ious.push(iou);
        }
        match (c.state, t.is_some()) {
            (ChangeState::Changed, true) => tp += 1,
            (ChangeState::Changed, false) => fp += 1,
            (ChangeState::Unchanged, false) => tn += 1,
            (ChangeState::Unchanged, true) => fn_ += 1,
            _ => unv += 1,
        }
        say!(
            "  {:>4} {:<16} {:>6} {:>9} {:>6} {:>6} {:<10} {:<10} {}",
            c.cluster_id,
            esc(&c.query),
            c.voxels,
            esc(&c.prefilter),
            f(c.prefilter_score),
            f(c.likelihood),
            state_name(c.state),
            esc(&c.decided_by),
            t.map_or("-".to_owned(), |(o, iou)| format!("added {} (IoU {iou:.2})", o.name))
        );
        rows.push(serde_json::json!({
            "cluster_id": c.cluster_id, "query": c.query, "voxels": c.voxels, "centroid_m": c.centroid_m,
            "prefilter": c.prefilter, "prefilter_score": c.prefilter_score, "local_likelihood": c.local_likelihood,
            "likelihood": c.likelihood, "state": state_name(c.state), "decided_by": c.decided_by,
            "truth_added_object": t.map(|(o, _)| o.name.clone()), "truth_box_iou": t.map(|(_, iou)| iou),
        }));
    }
    let added = objects.iter().filter(|o| o.change == "added").count();
    let found: std::collections::BTreeSet<&str> = clusters
        .iter()
        .filter(|c| c.state == ChangeState::Changed)
        .filter_map(|c| truth_of(&objects, c).map(|(o, _)| o.name.as_str()))
        .collect();
    say!("\ncounts");
    say!(
        "  clusters {}: changed {} (true {tp}, false {fp}), unchanged {} (true {tn}, missed {fn_}), unverified {unv}",
        clusters.len(),
        tp + fp,
        tn + fn_
    );
    say!("  added objects in the run {added}; reported by a changed cluster {}: {:?}", found.len(), found);
    // Of the flagged clusters, by the shared rule: how many are changes (precision); of the
    // decided clusters that are changes, how many were flagged (recall).
    let ratio =
        |a: usize, b: usize| if b == 0 { "-".to_owned() } else { format!("{:.2}", a as f64 / b as f64) };
    ious.sort_by(f64::total_cmp);
    let median_iou = ious.get(ious.len() / 2).map_or("-".to_owned(), |m| format!("{m:.2}"));
    say!(
        "  flagged clusters: precision {} ({tp} of {}), recall {} ({tp} of {}); median box IoU of the true ones {median_iou}",
        ratio(tp, tp + fp),
        tp + fp,
        ratio(tp, tp + fn_),
        tp + fn_
    );
    for (run, n) in &published {
        say!("  {run}: {n} frames published");
    }
    say!("  {}", status_line(&status));
    let cnt = |name: &str| status.counters.iter().find(|c| c.name == name).map_or(0, |c| c.count);
    say!(
        "  change filter: {} clusters assessed, {} evidence images, {} events published",
        cnt("change_clusters_assessed"),
        cnt("change_evidence_written"),
        cnt("change_events_published")
    );
    say!("timings");
    for (what, s) in &timings {
        say!("  {what:<10} {s:>6.1} s");
    }
    say!("  total      {:>6.1} s", t0.elapsed().as_secs_f64());
    let table = out.join("clusters.json");
    std::fs::write(&table, serde_json::to_vec_pretty(&rows)?)?;
    say!("files");
    say!("  {} (this table), {} (evidence: data/sites/office/*/evidence/)", table.display(), data.display());
    say!("  logs: {}, run logs (MCAP): {}", logs.display(), out.join("mcap").display());
    if clusters.is_empty() {
        bail!("the patrol produced no cluster");
    }
    if unv == clusters.len() {
        bail!("no cluster was verified");
    }
    if json {
        println!("{}", term::json(&rows, true)?);
    }
    say!("demo ok");
    Ok(())
}
