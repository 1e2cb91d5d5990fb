//! An unregistered patrol in the mission, as separate processes: `vigil-sensor`,
//! `vigil-sim-detector` and `vigil-agent`. A baseline of the synthetic office is recorded
//! (its vocabulary tree trained and saved with it when it stops); the patrol `change1` runs
//! once with its true poses and once with its odometry in another frame (`--pose-offset`),
//! declared unregistered. The second run must be aligned to the baseline (status) and give
//! the same clusters as the first: same count per query, centroids within a few centimetres;
//! and, what the operator cares about, the same **verdicts**: the same changed clusters by
//! query and place, the same prefilter decisions for at least 90 % of the clusters, and every
//! evidence image pairing the patrol view with a baseline keyframe taken from near the same
//! viewpoint (the patrol camera put into the baseline's frame with the saved alignment).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use agent::archive::ArchivedRun;
use agent::change::worker::EvidencePair;
use agent::client::ControlClient;
use ipc_types::geometry::WorldFromCamera;
use ipc_types::{AgentStatus, ClusterStatus, ControlRequest, RunKind};
use tests::{Proc, bin, command, free_port, start_agent, status_when, unique_prefix};

/// Frames per run (the first part of the office lap), published at [`fps`]: slow enough that
/// a loaded 2-core machine loses few frames, whose keyframes would make the runs differ.
const FRAMES: u64 = 300;
/// `VIGIL_REGISTRATION_FPS` overrides it (to measure what registration drops at 30 fps).
fn fps() -> String {
    std::env::var("VIGIL_REGISTRATION_FPS").unwrap_or_else(|_| "15".into())
}
const QUERIES: [&str; 3] = ["small items", "electronics", "general clutter"];

fn start(client: &ControlClient, kind: RunKind, unregistered: bool) {
    command(client, ControlRequest::StartRun { kind, site: "office".into(), baseline: None, unregistered });
}

/// Publishes `FRAMES` frames of `source` and waits until they are fused.
fn publish(prefix: &str, client: &ControlClient, source: &str, extra: &[&str]) -> AgentStatus {
    tests::publish_and_join(prefix, client, source, FRAMES, &fps(), extra)
}

/// Per query: (voxels, centroid) of its clusters (for the log).
type Summary = Vec<(String, Vec<(u64, [f64; 3])>)>;

fn by_query(c: &[ClusterStatus]) -> Summary {
    QUERIES
        .iter()
        .map(|q| {
            (q.to_string(), c.iter().filter(|k| k.query == *q).map(|k| (k.voxels, k.centroid_m)).collect())
        })
        .collect()
}

/// Stops the active patrol and waits until every cluster of it has its verdict.
fn stop_and_judge(client: &ControlClient) -> Vec<ClusterStatus> {
    command(client, ControlRequest::StopRun);
    let mut last = Vec::new();
    let judged = tests::wait_for(Duration::from_secs(120), || {
        let s = client.status(Duration::from_secs(2)).ok()?;
        let idle = s.bounded.iter().any(|b| b.name == "change_queue_batches" && b.len == 0);
        let c = client.clusters(None, Duration::from_secs(2)).ok()?;
        let done = idle && !c.is_empty() && c.iter().all(|k| k.state != ipc_types::ChangeState::Candidate);
        last = c.clone();
        done.then_some(c)
    });
    judged.unwrap_or_else(|| panic!("clusters still without a verdict: {last:?}"))
}

/// Where two clusters of the same query are the same place: centroid within 5 cm of the
/// other's, or inside its box grown by 5 cm.
fn same_place(c: &ClusterStatus, o: &ClusterStatus) -> bool {
    let d2: f64 = (0..3).map(|i| (c.centroid_m[i] - o.centroid_m[i]).powi(2)).sum();
    let inside = (0..3).all(|i| c.centroid_m[i] >= o.min_m[i] - 0.05 && c.centroid_m[i] <= o.max_m[i] + 0.05);
    c.query == o.query && (d2.sqrt() <= 0.05 || inside)
}

/// The counterpart of `c` in `other`: the nearest cluster of its query at the same place.
fn counterpart<'a>(c: &ClusterStatus, other: &'a [ClusterStatus]) -> Option<&'a ClusterStatus> {
    let d2 = |o: &ClusterStatus| (0..3).map(|i| (c.centroid_m[i] - o.centroid_m[i]).powi(2)).sum::<f64>();
    other.iter().filter(|o| same_place(c, o)).min_by(|a, b| d2(a).total_cmp(&d2(b)))
}

#[test]
fn unregistered_patrol_is_aligned_and_gives_the_clusters_of_true_poses() {
    let prefix = unique_prefix("registration");
    let bind = format!("127.0.0.1:{}", free_port());
    let url = format!("http://{bind}");
    let (mut agent, client) = start_agent(&prefix, &["--api-bind", &bind]);
    let mut detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    command(&client, ControlRequest::SetQueries { texts: QUERIES.iter().map(|q| q.to_string()).collect() });

    // A baseline cannot be unregistered: it defines the frame.
    let r = client.command(
        &ControlRequest::StartRun {
            kind: RunKind::Baseline,
            site: "office".into(),
            baseline: None,
            unregistered: true,
        },
        Duration::from_secs(5),
    );
    assert!(matches!(r, Err(agent::client::ClientError::Refused(_))), "{r:?}");

    start(&client, RunKind::Baseline, false);
    publish(&prefix, &client, "world:office:baseline", &[]);
    command(&client, ControlRequest::StopRun);
    let s = status_when(&client, Duration::from_secs(60), |s| {
        s.counter("registration_vocabularies_saved") + s.counter("registration_vocabularies_failed") > 0
    });
    assert_eq!(s.counter("registration_vocabularies_saved"), 1, "{:?}", s.counters);

    // The patrol with its true poses.
    start(&client, RunKind::Patrol, false);
    // Both patrols on the baseline's route: the test compares an unregistered run with the
    // same run on true poses; other routes are measured by the evaluation matrix (issue 17).
    let s = publish(&prefix, &client, "world:office:change1:route=baseline", &[]);
    assert!(s.registration.is_none());
    let truth = client.clusters(None, Duration::from_secs(2)).unwrap();
    let truth_verdicts = stop_and_judge(&client);

    // The same patrol, its odometry rotated 70° and shifted by metres, declared unregistered.
    start(&client, RunKind::Patrol, true);
    let s = publish(
        &prefix,
        &client,
        "world:office:change1:route=baseline",
        &["--pose-offset", "3.0,-2.0,0.1,70"],
    );
    let s = if s.registration.as_ref().is_some_and(|r| r.state == "aligned") {
        s
    } else {
        status_when(&client, Duration::from_secs(20), |s| {
            s.registration.as_ref().is_some_and(|r| r.state == "aligned")
                && s.bounded.iter().any(|b| b.name == "registration_held_keyframes" && b.len == 0)
        })
    };
    let reg = s.registration.clone().expect("registration status of an unregistered run");
    eprintln!("registration: {reg:?}");
    let counters: Vec<_> = s.counters.iter().filter(|c| c.name.starts_with("registration")).collect();
    eprintln!("{counters:?}");
    assert_eq!(reg.state, "aligned", "{reg:?} {counters:?}");
    assert!(s.counter("registration_relocalised") >= 10, "{counters:?}");
    assert!(s.counter("registration_held_fused") > 0, "keyframes waited for the alignment: {counters:?}");
    assert_eq!(s.counter("registration_held_evicted"), 0, "{counters:?}");
    // The alignment undoes the offset (baseline_from_run = offset⁻¹): a yaw of -70°.
    let q = reg.baseline_from_run_quat_xyzw.unwrap();
    let yaw = 2.0 * q[2].atan2(q[3]).to_degrees();
    assert!((yaw + 70.0).abs() < 1.0, "alignment yaw {yaw} deg, expected -70");
    assert!(reg.rms_m < 0.03, "{reg:?}");
    // The operator sees it: the HTTP status and `vigil status`.
    let out =
        std::process::Command::new(bin("vigil")).args(["--url", &url, "--json", "status"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let api: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(api["registration"]["state"], "aligned", "{}", api["registration"]);
    assert!(api["registration"]["recent_m"].as_f64().is_some_and(|m| m < 0.03), "{}", api["registration"]);
    let out = std::process::Command::new(bin("vigil")).args(["--url", &url, "status"]).output().unwrap();
    let screen = String::from_utf8_lossy(&out.stdout);
    let line = screen.lines().find(|l| l.starts_with("register  ")).unwrap_or_else(|| panic!("{screen}"));
    eprintln!("{line}");
    let shown_yaw: f64 = line
        .split("yaw ")
        .nth(1)
        .and_then(|r| r.trim_end_matches('°').trim().parse().ok())
        .unwrap_or_else(|| panic!("no yaw in {line}"));
    assert!(line.starts_with("register  aligned:") && (shown_yaw + 70.0).abs() < 1.0, "{line}");
    let aligned = client.clusters(None, Duration::from_secs(2)).unwrap();
    let patrol = s.run.as_ref().expect("the patrol").name.clone();
    let baseline = s.run.as_ref().and_then(|r| r.baseline.clone()).expect("the patrol's baseline");
    let aligned_verdicts = stop_and_judge(&client);
    // The patrol's archive keeps its own poses and, beside them, the alignment.
    let data_dir = std::env::temp_dir().join(format!("vigil-test-data-{}", prefix.replace('/', "-")));
    let saved = data_dir.join("sites/office").join(&patrol).join("registration.json");
    let saved: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&saved).unwrap_or_else(|e| panic!("{}: {e}", saved.display())))
            .unwrap();
    assert_eq!(saved["state"], "aligned", "{saved}");
    assert_eq!(saved["baseline_from_run_quat_xyzw"].as_array().map(Vec::len), Some(4), "{saved}");

    eprintln!("true poses: {:?}\naligned: {:?}", by_query(&truth), by_query(&aligned));
    assert!(truth.iter().filter(|c| c.voxels >= 50).count() >= 5, "too few clusters to compare: {truth:?}");
    // Frames lost on a loaded machine change which keyframes a run keeps, and with them the
    // small clusters at the detector's noise floor and where neighbouring ones merge (seen
    // between two runs with true poses too). The hypotheses of substance (≥ 50 voxels) must
    // agree: as many per query (±15 %, at least ±2); each lies where the other run has one
    // (centroid within 5 cm of the other's centroid, or inside its box grown by 5 cm); and the
    // query's voxels in total within 10 %. A misalignment of a few centimetres fails this.
    const SUBSTANTIAL: u64 = 50;
    let matches = |c: &ClusterStatus, other: &[ClusterStatus]| {
        other.iter().filter(|o| o.query == c.query).any(|o| {
            let d2: f64 = (0..3).map(|i| (c.centroid_m[i] - o.centroid_m[i]).powi(2)).sum();
            let inside =
                (0..3).all(|i| c.centroid_m[i] >= o.min_m[i] - 0.05 && c.centroid_m[i] <= o.max_m[i] + 0.05);
            d2.sqrt() <= 0.05 || inside
        })
    };
    for q in QUERIES {
        let sa: Vec<_> = truth.iter().filter(|c| c.query == q && c.voxels >= SUBSTANTIAL).collect();
        let sb: Vec<_> = aligned.iter().filter(|c| c.query == q && c.voxels >= SUBSTANTIAL).collect();
        let slack = (sa.len() * 15 / 100).max(2);
        assert!(
            sa.len().abs_diff(sb.len()) <= slack,
            "query {q}: {} vs {} substantial clusters",
            sa.len(),
            sb.len()
        );
        for c in &sa {
            assert!(matches(c, &aligned), "query {q}: true-pose cluster {c:?} has no aligned counterpart");
        }
        for c in &sb {
            assert!(matches(c, &truth), "query {q}: aligned cluster {c:?} has no true-pose counterpart");
        }
        let voxels = |v: &[ClusterStatus]| v.iter().filter(|c| c.query == q).map(|c| c.voxels).sum::<u64>();
        let (va, vb) = (voxels(&truth), voxels(&aligned));
        assert!(va.abs_diff(vb) * 10 <= va.max(vb), "query {q}: {va} vs {vb} voxels");
        eprintln!("query {q}: {} / {} substantial clusters, {va} / {vb} voxels: agree", sa.len(), sb.len());
    }

    // The verdicts. Substantial clusters only, as above: the noise floor differs between runs.
    let decisions = |v: &[ClusterStatus]| {
        let mut d: Vec<_> =
            v.iter().filter(|c| c.voxels >= SUBSTANTIAL).map(|c| c.prefilter.clone()).collect();
        d.sort();
        d
    };
    eprintln!("prefilter decisions, true poses: {:?}", decisions(&truth_verdicts));
    eprintln!("prefilter decisions, unregistered: {:?}", decisions(&aligned_verdicts));
    let changed = |v: &[ClusterStatus]| -> Vec<ClusterStatus> {
        v.iter()
            .filter(|c| c.voxels >= SUBSTANTIAL && c.state == ipc_types::ChangeState::Changed)
            .cloned()
            .collect()
    };
    let (changed_t, changed_a) = (changed(&truth_verdicts), changed(&aligned_verdicts));
    eprintln!(
        "changed, true poses: {:?}\nchanged, unregistered: {:?}",
        changed_t.iter().map(|c| (&c.query, c.centroid_m, &c.prefilter)).collect::<Vec<_>>(),
        changed_a.iter().map(|c| (&c.query, c.centroid_m, &c.prefilter)).collect::<Vec<_>>()
    );
    assert!(!changed_t.is_empty(), "the true-pose patrol of change1 reports no change: {truth_verdicts:?}");
    for c in &changed_t {
        assert!(
            counterpart(c, &changed_a).is_some(),
            "changed with true poses, not unregistered: {} at {:?} ({})",
            c.query,
            c.centroid_m,
            c.prefilter
        );
    }
    for c in &changed_a {
        assert!(
            counterpart(c, &changed_t).is_some(),
            "changed unregistered, not with true poses: {} at {:?} ({})",
            c.query,
            c.centroid_m,
            c.prefilter
        );
    }
    let judged: Vec<_> = truth_verdicts.iter().filter(|c| c.voxels >= SUBSTANTIAL).collect();
    let same = judged
        .iter()
        .filter(|c| counterpart(c, &aligned_verdicts).is_some_and(|o| o.prefilter == c.prefilter))
        .count();
    eprintln!("prefilter decisions agree for {same} of {} substantial clusters", judged.len());
    assert!(same * 10 >= judged.len() * 9, "prefilter decisions agree for only {same} of {}", judged.len());
    let unknown = aligned_verdicts.iter().filter(|c| c.prefilter == "unknown").count();
    assert!(
        unknown < aligned_verdicts.len(),
        "the prefilter knows nothing of any cluster: {aligned_verdicts:?}"
    );

    // Every evidence pair: the baseline keyframe was taken near the patrol view, both in the
    // baseline's frame. The patrol's pose is its archived odometry pose mapped with the
    // alignment saved beside it (not the agent's own figure of it).
    let vec3 = |v: &serde_json::Value| -> [f64; 3] {
        let a: Vec<f64> = v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        [a[0], a[1], a[2]]
    };
    let baseline_from_run = WorldFromCamera::from_parts(vec3(&saved["baseline_from_run_translation_m"]), {
        let a: Vec<f64> = saved["baseline_from_run_quat_xyzw"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        [a[0], a[1], a[2], a[3]]
    });
    let patrol_run = ArchivedRun::open(&data_dir, "office", &patrol).unwrap();
    let baseline_run = ArchivedRun::open(&data_dir, "office", &baseline).unwrap();
    let evidence_dir = data_dir.join("sites/office").join(&patrol).join("evidence");
    let (mut pairs, mut worst) = (0, (0.0f64, 0.0f64));
    for entry in std::fs::read_dir(&evidence_dir).unwrap().flatten() {
        if entry.path().extension().is_none_or(|e| e != "json") {
            continue;
        }
        let listed: Vec<EvidencePair> =
            serde_json::from_slice(&std::fs::read(entry.path()).unwrap()).unwrap();
        for p in listed {
            let cur = baseline_from_run.compose(&patrol_run.record(p.current_keyframe).unwrap().pose());
            let base = baseline_run.record(p.baseline_keyframe).unwrap().pose();
            let d = cur.distance2_to(&base).sqrt();
            let a = cur.angle_to(&base).to_degrees();
            assert!(
                d <= 0.5 && a <= 20.0,
                "{}: patrol keyframe {} paired with baseline keyframe {} {d:.2} m and {a:.1}° away",
                entry.path().display(),
                p.current_keyframe,
                p.baseline_keyframe
            );
            pairs += 1;
            worst = (worst.0.max(d), worst.1.max(a));
        }
    }
    eprintln!("{pairs} evidence pairs, the farthest {:.2} m / {:.1}° from the patrol view", worst.0, worst.1);
    assert!(pairs >= 5, "too few evidence pairs in {}", evidence_dir.display());

    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some());
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(3)).is_some());
}
