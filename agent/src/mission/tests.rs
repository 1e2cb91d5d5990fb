//! The mission driven in-process, without ports or other processes: the state is given control
//! requests and frames exactly as the ports layer hands them over, and what an operator would
//! see (status, the run's keyframes, the baseline a patrol is compared with) is checked.

use super::*;
use ipc_types::{ChangeState, FrameLayout, RunKind};

// The loopback servers that speak the exact Ollama and OpenAI wire formats (no model runs here).
#[path = "../../../tests/src/vlm_server.rs"]
mod vlm_server;

/// A fresh data and log folder for one test.
fn config(tag: &str) -> AgentConfig {
    let dir = std::env::temp_dir().join(format!("vigil-mission-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut cfg = AgentConfig::default();
    cfg.archive.data_dir = dir.join("data");
    cfg.record.dir = dir.join("logs").display().to_string();
    cfg.record.enabled = false;
    cfg.vlm.provider = crate::vlm::Provider::None;
    cfg
}

/// The wall time the tests' clocks start at: 2027-01-15 08:00 UTC, in ns.
const T0_NS: u64 = 1_800_000_000_000_000_000;

/// A mission on a manual clock standing at [`T0_NS`]: time moves only when a test says so.
fn state(cfg: &AgentConfig) -> State {
    state_at(cfg, T0_NS)
}

/// A mission on a manual clock standing at `wall_ns`.
fn state_at(cfg: &AgentConfig, wall_ns: u64) -> State {
    State::new(cfg.clone(), ServiceNames::new("vigil/mission-test").unwrap(), Clock::manual(wall_ns))
}

/// A valid 64×48 frame of a wall 2 m ahead, the camera `y` metres along the world y axis
/// looking along world x.
fn frame(frame_id: u64, y: f64) -> (FrameHeader, Vec<u8>) {
    let mut h = FrameHeader {
        stream_id: 7,
        frame_id,
        stamp_ns: 1_000_000_000 + frame_id * 33_000_000,
        fx_px: 50.0,
        fy_px: 50.0,
        cx_px: 31.5,
        cy_px: 23.5,
        depth_m_per_unit: 0.001,
        world_from_camera_translation_m: [0.0, y, 1.0],
        world_from_camera_quat_xyzw: [-0.5, 0.5, -0.5, 0.5],
        ..FrameHeader::default()
    };
    FrameLayout { width_px: 64, height_px: 48 }.apply(&mut h);
    let mut payload = vec![90u8; 64 * 48 * 3];
    payload.extend((0..64 * 48).flat_map(|_| 2000u16.to_le_bytes()));
    h.payload_crc32 = crc32fast::hash(&payload);
    (h, payload)
}

/// A control request through [`State::handle`], as the ports layer hands it over: its reply
/// and the query set to publish.
fn control(s: &mut State, request: ControlRequest) -> (ControlResponse, Option<QuerySet>) {
    let fx = s.handle(Event::Control(request));
    (fx.reply.expect("every request is answered"), fx.queries)
}

/// A frame through [`State::handle`]: the keyframe notice for the detector, if any.
fn frame_event(s: &mut State, header: &FrameHeader, payload: &[u8]) -> Option<KeyframeNotice> {
    s.handle(Event::Frame { header: *header, payload }).keyframe
}

/// A detection through [`State::handle`]; true when it was fused.
fn detection_event(s: &mut State, header: &DetectionHeader, masks: &[u8]) -> bool {
    let fused = s.detections_run[0];
    let fx = s.handle(Event::Detection { header: *header, payload: masks });
    assert!(fx.keyframe.is_none() && fx.reply.is_none());
    s.detections_run[0] == fused + 1
}

/// Hands the workers' outcomes to the state and ticks until `done` holds, waiting on the
/// workers' doorbell between rounds (no sleep: a round starts when a worker has handed
/// something over); fails after `limit` of real time. The mission's clock does not move: what
/// is decided here does not wait on a timer. Returns the change events published meanwhile.
fn until(
    s: &mut State,
    what: &str,
    limit: Duration,
    done: impl Fn(&State) -> bool,
) -> Vec<ipc_types::ChangeEvent> {
    let deadline = Instant::now() + limit;
    let mut events = Vec::new();
    loop {
        // Read before collecting: a ring after this is not missed by the wait below.
        let seen = s.doorbell.rings();
        let outcomes = s.collect_outcomes();
        events.extend(s.handle(Event::Outcomes(outcomes)).events);
        events.extend(s.handle(Event::Tick).events);
        if done(s) {
            return events;
        }
        let st = s.status();
        assert!(
            Instant::now() < deadline,
            "{what}: not done after {limit:?}: {:?} {:?}",
            st.registration,
            st.counters
        );
        s.wait_for_outcomes(seen, deadline);
    }
}

fn start(state: &mut State, kind: RunKind, site: &str) -> ipc_types::RunStatus {
    let request = ControlRequest::StartRun { kind, site: site.into(), baseline: None, unregistered: false };
    match control(state, request).0 {
        ControlResponse::Ok { run: Some(run), .. } => run,
        other => panic!("start refused: {other:?}"),
    }
}

fn rejected(status: &AgentStatus, reason: &str) -> u64 {
    status.frames_rejected.iter().find(|c| c.name == reason).map_or(0, |c| c.count)
}

#[test]
fn a_baseline_keeps_its_keyframes_and_a_restarted_agent_compares_the_next_patrol_with_it() {
    let cfg = config("baseline");
    let mut s = state(&cfg);
    let baseline = start(&mut s, RunKind::Baseline, "lab");
    // Five poses 10 cm apart are keyframes; the same pose again is redundant; a NaN pose is
    // rejected with its reason and never reaches the run.
    let mut notices = 0;
    for i in 0..5 {
        let (h, p) = frame(i, 0.1 * i as f64);
        notices += usize::from(frame_event(&mut s, &h, &p).is_some());
    }
    let (h, p) = frame(5, 0.4);
    assert!(frame_event(&mut s, &h, &p).is_none(), "a frame at a kept keyframe's pose is redundant");
    let (mut h, p) = frame(6, 0.9);
    h.world_from_camera_translation_m[1] = f64::NAN;
    assert!(frame_event(&mut s, &h, &p).is_none());
    assert_eq!(notices, 5);
    let status = s.status();
    assert_eq!((status.frames_received, status.frames_accepted, status.keyframes), (7, 6, 5));
    assert_eq!(rejected(&status, RejectReason::NonFinitePose.name()), 1);
    assert_eq!(status.run.as_ref().map(|r| r.keyframes), Some(5));

    let (stop, _) = control(&mut s, ControlRequest::StopRun);
    let ControlResponse::Ok { message, .. } = stop else { panic!("stop refused: {stop:?}") };
    assert!(message.contains("5 keyframes archived, 0 lost"), "{message}");
    assert_eq!(s.status().run.map(|r| r.active), Some(false), "the last run, stopped");
    drop(s);

    // A new process on the same disk: the baseline is found again, and a patrol of the same
    // site is compared with it (and one of another site with nothing).
    let mut s = state(&cfg);
    let patrol = start(&mut s, RunKind::Patrol, "lab");
    assert_eq!(patrol.baseline.as_deref(), Some(baseline.name.as_str()));
    assert!(patrol.run_id > baseline.run_id, "run ids keep growing across restarts");
    let (h, p) = frame(0, 0.0);
    assert!(frame_event(&mut s, &h, &p).is_some(), "a new run starts with an empty keyframe map");
    let _ = control(&mut s, ControlRequest::StopRun);
    let other = ControlRequest::StartRun {
        kind: RunKind::Patrol,
        site: "yard".into(),
        baseline: None,
        unregistered: false,
    };
    assert!(matches!(control(&mut s, other).0, ControlResponse::Error(_)), "no baseline for the yard");
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

#[test]
fn frames_outside_a_run_and_a_second_start_change_nothing() {
    let cfg = config("idle");
    let mut s = state(&cfg);
    let (h, p) = frame(0, 0.0);
    assert!(frame_event(&mut s, &h, &p).is_none(), "no run: no keyframe");
    assert_eq!(s.status().keyframes, 0);
    let run = start(&mut s, RunKind::Baseline, "lab");
    let again = ControlRequest::StartRun {
        kind: RunKind::Baseline,
        site: "lab".into(),
        baseline: None,
        unregistered: false,
    };
    assert!(matches!(control(&mut s, again).0, ControlResponse::Error(_)), "one run at a time");
    assert_eq!(s.status().run.map(|r| r.run_id), Some(run.run_id));
    let (h, p) = frame(1, 0.0);
    assert!(frame_event(&mut s, &h, &p).is_some());
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

#[test]
fn each_run_hands_its_freed_memory_back_and_status_shows_the_heap() {
    let cfg = config("heap");
    let mut s = state(&cfg);
    let trims = |s: &State| s.status().counter("heap_trims");
    assert_eq!(trims(&s), 0);
    start(&mut s, RunKind::Baseline, "lab");
    assert_eq!(trims(&s), 1, "the previous run's maps are dropped at a start");
    assert!(matches!(control(&mut s, ControlRequest::StopRun).0, ControlResponse::Ok { .. }));
    assert_eq!(trims(&s), 2, "a baseline's log is finished at its stop");
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    assert!(s.status().counter("heap_in_use_bytes") > 0, "{:?}", s.status().counters);
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

/// A detection of every query over the whole keyframe, at likelihood 1.
fn detection(h: &FrameHeader, run_id: u64, set: &QuerySet) -> (DetectionHeader, Vec<u8>) {
    let header = DetectionHeader {
        frame_id: h.frame_id,
        stream_id: h.stream_id,
        run_id,
        query_set_version: set.version,
        stamp_ns: h.stamp_ns,
        mask_width_px: h.width_px,
        mask_height_px: h.height_px,
        mask_count: set.len() as u32,
        ..DetectionHeader::default()
    };
    (header, vec![255u8; (h.width_px * h.height_px) as usize * set.len()])
}

#[test]
fn detections_of_the_active_queries_are_fused_and_the_query_set_survives_a_restart() {
    let cfg = config("queries");
    let mut s = state(&cfg);
    let (reply, published) =
        control(&mut s, ControlRequest::SetQueries { texts: vec!["box".into(), "chair".into()] });
    assert!(matches!(reply, ControlResponse::Ok { .. }), "{reply:?}");
    let set = published.expect("a new set is published to the detector");
    assert_eq!(set.to_vec(), ["box", "chair"]);
    let run = start(&mut s, RunKind::Baseline, "lab");
    let (h, p) = frame(0, 0.0);
    assert!(frame_event(&mut s, &h, &p).is_some());
    // A detection for an old query-set version is refused and counted, never fused.
    let (mut stale, masks) = detection(&h, run.run_id, &set);
    stale.query_set_version = set.version + 7;
    assert!(!detection_event(&mut s, &stale, &masks));
    assert_eq!(s.detections_run, [0, 1]);
    let (good, masks) = detection(&h, run.run_id, &set);
    assert!(detection_event(&mut s, &good, &masks));
    let status = s.status();
    let voxels: Vec<(String, u64)> = status.fusion.iter().map(|q| (q.query.clone(), q.voxels)).collect();
    assert_eq!(voxels.len(), 2, "{voxels:?}");
    assert!(voxels.iter().all(|(_, v)| *v > 0), "every query's map holds the wall: {voxels:?}");
    let _ = control(&mut s, ControlRequest::StopRun);
    drop(s);
    let s = state(&cfg);
    assert_eq!(s.status().queries, (set.version, vec!["box".to_owned(), "chair".to_owned()]));
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

/// A detection of every query over a 12×12 pixel patch in the middle of the keyframe.
fn patch_detection(h: &FrameHeader, run_id: u64, set: &QuerySet) -> (DetectionHeader, Vec<u8>) {
    let (header, _) = detection(h, run_id, set);
    let mask: Vec<u8> = (0..64 * 48)
        .map(|i| if (26..38).contains(&(i % 64)) && (18..30).contains(&(i / 64)) { 255 } else { 0 })
        .collect();
    (header, mask.repeat(set.len()))
}

/// One run over the same wall with the same detections.
/// The patch's pixels, row-major.
fn in_patch(i: usize) -> bool {
    (26..38).contains(&(i % 64)) && (18..30).contains(&(i / 64))
}

/// One run over the wall; `object_mm` puts a box in front of the wall where the patch is.
fn drive(
    s: &mut State,
    kind: RunKind,
    set: &QuerySet,
    first_frame: u64,
    object_mm: Option<u16>,
) -> ipc_types::RunStatus {
    let run = start(s, kind, "lab");
    for i in 0..8 {
        let (mut h, mut p) = frame(first_frame + i, 0.1 * i as f64);
        if let Some(mm) = object_mm {
            for px in (0..64 * 48).filter(|&i| in_patch(i)) {
                p[64 * 48 * 3 + 2 * px..64 * 48 * 3 + 2 * px + 2].copy_from_slice(&mm.to_le_bytes());
            }
            h.payload_crc32 = crc32fast::hash(&p);
        }
        assert!(frame_event(s, &h, &p).is_some());
        let (d, masks) = patch_detection(&h, run.run_id, set);
        assert!(detection_event(s, &d, &masks), "detection of frame {} fused", h.frame_id);
    }
    run
}

/// Baseline over the bare wall, then a patrol (with `object_mm`); the patrol's verdicts.
fn verdicts(
    tag: &str,
    object_mm: Option<u16>,
) -> (Vec<ipc_types::ClusterStatus>, Vec<ipc_types::ChangeEvent>) {
    verdicts_with(config(tag), object_mm)
}

/// [`verdicts`] under the given configuration.
fn verdicts_with(
    cfg: AgentConfig,
    object_mm: Option<u16>,
) -> (Vec<ipc_types::ClusterStatus>, Vec<ipc_types::ChangeEvent>) {
    let mut s = state(&cfg);
    let (_, set) = control(&mut s, ControlRequest::SetQueries { texts: vec!["box".into()] });
    let set = set.expect("published");
    drive(&mut s, RunKind::Baseline, &set, 0, None);
    let _ = control(&mut s, ControlRequest::StopRun);
    let patrol = drive(&mut s, RunKind::Patrol, &set, 100, object_mm);
    assert!(!s.status().clusters.is_empty(), "the patch is a cluster");
    let (stop, _) = control(&mut s, ControlRequest::StopRun);
    let ControlResponse::Ok { message, .. } = stop else { panic!("{stop:?}") };
    assert!(message.contains("clusters queued for the change filter"), "{message}");
    // The worker thread assesses the clusters (and the VLM answers); their outcomes come in as
    // events.
    let decided = |s: &State| {
        let st = s.status();
        !st.clusters.is_empty()
            && st.clusters.iter().all(|c| {
                c.state != ChangeState::Candidate && !c.reason.starts_with(crate::verdicts::AWAITING_VLM)
            })
    };
    let events = until(&mut s, "verdicts", Duration::from_secs(60), decided);
    let clusters = s.status().clusters;
    assert!(clusters.iter().all(|c| c.run_id == patrol.run_id));
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
    (clusters, events)
}

#[test]
fn a_patrol_that_sees_what_its_baseline_saw_reports_no_change() {
    let (clusters, events) = verdicts("unchanged", None);
    assert!(
        clusters.iter().all(|c| c.state == ipc_types::ChangeState::Unchanged),
        "the baseline saw the same wall: {:?}",
        clusters.iter().map(|c| (c.cluster_id, c.state)).collect::<Vec<_>>()
    );
    assert!(events.iter().all(|e| e.state != ipc_types::ChangeState::Changed as u32), "no change event");
}

#[test]
fn a_box_where_the_baseline_saw_through_to_the_wall_is_a_change() {
    let (clusters, events) = verdicts("changed", Some(1500));
    assert!(
        clusters.iter().any(|c| c.state == ipc_types::ChangeState::Changed),
        "the baseline saw the wall through where the box stands: {:?}",
        clusters.iter().map(|c| (c.cluster_id, c.state)).collect::<Vec<_>>()
    );
    assert!(
        events.iter().any(|e| e.state == ipc_types::ChangeState::Changed as u32),
        "a change event is published"
    );
}

#[test]
fn the_vlm_decides_the_clusters_it_is_asked_about_with_exactly_its_votes() {
    // The geometry alone calls the patrol's box a change (the test above). Here every cluster
    // goes to the VLM, and it answers "not new" for every view: the VLM's answer is what the
    // operator must see, not the prefilter's.
    use vlm_server::{Protocol, Reply, Server};
    let server = Server::start(Protocol::Ollama, vec![], Reply::Answer(r#"{"is_new_object": false}"#.into()));
    let mut cfg = config("vlm");
    cfg.vlm.provider = crate::vlm::Provider::Ollama;
    cfg.vlm.url = server.url();
    cfg.vlm.model = "vigil-test-vlm".into();
    cfg.change.prefilter_skips_vlm = false;
    let (clusters, events) = verdicts_with(cfg, Some(1500));
    let summary: Vec<_> =
        clusters.iter().map(|c| (c.cluster_id, c.state, c.decided_by.clone(), c.vlm_votes)).collect();
    assert!(
        clusters.iter().all(|c| c.state == ChangeState::Unchanged && c.decided_by == "vlm"),
        "{summary:?}"
    );
    assert!(clusters.iter().all(|c| c.vlm_votes[0] == 0 && c.vlm_votes[1] > 0), "{summary:?}");
    let answered: u32 = clusters.iter().map(|c| c.vlm_votes[1]).sum();
    assert_eq!(answered as usize, server.request_count(), "every view asked is counted once: {summary:?}");
    assert!(events.iter().all(|e| e.state != ChangeState::Changed as u32), "no change event");
}

#[test]
fn runs_are_stamped_by_the_missions_clock_and_one_that_stepped_back_never_reuses_an_id() {
    let cfg = config("clock");
    let mut s = state(&cfg);
    let first = start(&mut s, RunKind::Baseline, "lab");
    assert_eq!(first.run_id, T0_NS / 1_000_000, "the first run's id is the wall clock's ms at boot");
    let (h, p) = frame(0, 0.0);
    assert!(frame_event(&mut s, &h, &p).is_some());
    s.clock.advance(Duration::from_secs(90));
    let _ = control(&mut s, ControlRequest::StopRun);
    drop(s);
    let manifests = list_runs(&cfg.archive.data_dir);
    let m = manifests.iter().find(|m| m.run_id == first.run_id).expect("the baseline is archived");
    assert_eq!((m.started_ms, m.stopped_ms), (T0_NS / 1_000_000, Some(T0_NS / 1_000_000 + 90_000)));

    // The next boot's clock is an hour behind (an RTC wrong at boot): the new run still gets
    // an id, a name and a folder of its own, above the one on disk.
    let mut s = state_at(&cfg, T0_NS - 3_600_000_000_000);
    let second = start(&mut s, RunKind::Baseline, "lab");
    assert!(second.run_id > first.run_id, "{} after {}", second.run_id, first.run_id);
    assert_ne!(second.name, first.name);
    let _ = control(&mut s, ControlRequest::StopRun);
    assert_eq!(list_runs(&cfg.archive.data_dir).len(), 2, "both runs kept");
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

#[test]
fn a_sensor_silent_for_longer_than_its_bound_is_a_warning_until_it_speaks_again() {
    let mut cfg = config("silent");
    cfg.ingest.sensor_silent_after_s = 5.0;
    let mut s = state(&cfg);
    let silent = |s: &State| s.warnings().into_iter().find(|w| w.contains("no frame from the sensor"));
    let run = start(&mut s, RunKind::Baseline, "lab");
    s.clock.advance(Duration::from_millis(4900));
    assert_eq!(silent(&s), None, "4.9 s without a frame is within the bound");
    s.clock.advance(Duration::from_millis(200));
    let w = silent(&s).expect("5.1 s without a frame since the start is a warning");
    assert!(
        w.starts_with(&format!("run {}: no frame from the sensor for 5 s since the run started", run.name)),
        "{w}"
    );
    let (h, p) = frame(3, 0.0);
    assert!(frame_event(&mut s, &h, &p).is_some());
    assert_eq!(silent(&s), None, "a frame ends the silence");
    s.clock.advance(Duration::from_secs(12));
    let w = silent(&s).expect("silent again");
    assert!(w.contains("for 12 s (last: frame 3)"), "{w}");
    let _ = control(&mut s, ControlRequest::StopRun);
    assert_eq!(silent(&s), None, "no run, no sensor expected");
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

#[test]
fn a_running_patrol_is_assessed_one_interval_after_its_start_on_the_missions_clock() {
    let mut cfg = config("interval");
    cfg.change.interval_s = 30.0;
    let mut s = state(&cfg);
    let (_, set) = control(&mut s, ControlRequest::SetQueries { texts: vec!["box".into()] });
    let set = set.expect("published");
    drive(&mut s, RunKind::Baseline, &set, 0, None);
    let _ = control(&mut s, ControlRequest::StopRun);
    // The agent idles 25 s between the runs: the patrol's interval counts from its own start.
    s.clock.advance(Duration::from_secs(25));
    let _ = s.handle(Event::Tick);
    let patrol = drive(&mut s, RunKind::Patrol, &set, 100, Some(1500));
    let decided = |s: &State| s.status().clusters.iter().any(|c| c.state != ChangeState::Candidate);
    // Ticks before the interval has passed assess nothing: the clusters stay candidates.
    s.clock.advance(Duration::from_secs(29));
    let _ = s.handle(Event::Tick);
    let outcomes = s.collect_outcomes();
    let _ = s.handle(Event::Outcomes(outcomes));
    assert!(s.pending_batches.is_empty() && s.worker.as_ref().is_some_and(ChangeWorker::idle));
    assert!(!decided(&s), "{:?}", s.status().clusters);
    // Thirty seconds after the start the running patrol's clusters are assessed, and the box
    // is reported while the patrol still runs.
    s.clock.advance(Duration::from_secs(1));
    let events = until(&mut s, "the periodic assessment", Duration::from_secs(60), |s| {
        s.status().clusters.iter().any(|c| c.state == ChangeState::Changed)
    });
    assert_eq!(s.status().run.map(|r| (r.run_id, r.active)), Some((patrol.run_id, true)));
    assert!(events.iter().any(|e| e.state == ChangeState::Changed as u32), "a change event is published");
    let _ = control(&mut s, ControlRequest::StopRun);
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}

mod registration;
