//! Registration driven in-process: a baseline of the synthetic presentation room is recorded
//! (its vocabulary trained when it stops); then a patrol whose odometry lives in another frame
//! (turned 40° and shifted 3 m, as after a restart elsewhere) is declared unregistered. Its
//! keyframes must be held, relocalised against the baseline, aligned, and then fused in the
//! baseline's frame: what the operator sees lands where the baseline saw it.

use super::*;
use ipc_types::geometry::{Vector3, exp_so3, rigid};
use sensors::world::{DEPTH_M_PER_UNIT, Environment, Route, RunSpec, World, WorldConfig};

/// Frame `i` of `w`, with `pose` in its header.
fn world_frame(w: &World, i: u64, pose: &WorldFromCamera, frame_id: u64) -> (FrameHeader, Vec<u8>) {
    let n = w.config().pixels();
    let (mut colour, mut depth, mut ids) = (vec![0u8; 3 * n], vec![0u8; 2 * n], vec![0u16; n]);
    w.render(i, &mut colour, &mut depth, &mut ids).unwrap();
    let k = w.intrinsics();
    let (t, q) = pose.parts();
    let mut h = FrameHeader {
        stream_id: 7,
        frame_id,
        stamp_ns: 1_000_000_000 + frame_id * 33_000_000,
        fx_px: k.fx_px,
        fy_px: k.fy_px,
        cx_px: k.cx_px,
        cy_px: k.cy_px,
        depth_m_per_unit: DEPTH_M_PER_UNIT,
        world_from_camera_translation_m: t,
        world_from_camera_quat_xyzw: q,
        ..FrameHeader::default()
    };
    w.layout().apply(&mut h);
    colour.extend_from_slice(&depth);
    h.payload_crc32 = crc32fast::hash(&colour);
    (h, colour)
}

/// Hands the workers' outcomes over until `done` holds (at most two minutes).
fn tick_until(s: &mut State, what: &str, done: impl Fn(&AgentStatus) -> bool) -> AgentStatus {
    let _ = until(s, what, Duration::from_secs(120), |s| done(&s.status()));
    s.status()
}

#[test]
fn an_unregistered_patrol_is_aligned_to_its_baseline_and_fused_in_its_frame() {
    let cfg = config("registration");
    let mut s = state(&cfg);
    let (_, set) = control(&mut s, ControlRequest::SetQueries { texts: vec!["anything".into()] });
    let set = set.expect("published");

    // Quarter-size frames keep the test short; ORB still finds plenty on the room's posters.
    let base_cfg = WorldConfig {
        env: Environment::Presentation,
        run: RunSpec::Baseline,
        width_px: 320,
        height_px: 240,
        ..WorldConfig::default()
    };
    let base = World::new(&base_cfg).unwrap();
    start(&mut s, RunKind::Baseline, "lab");
    let mut baseline_keyframes = 0;
    for i in (0..base.frames()).step_by(6) {
        let (h, p) = world_frame(&base, i, &base.header_pose(i), i);
        baseline_keyframes += usize::from(frame_event(&mut s, &h, &p).is_some());
    }
    let (stop, _) = control(&mut s, ControlRequest::StopRun);
    assert!(
        matches!(&stop, ControlResponse::Ok { message, .. } if message.contains("vocabulary training started")),
        "{stop:?}"
    );
    tick_until(&mut s, "vocabulary", |st| st.counter("registration_vocabularies_saved") == 1);

    // The patrol's odometry frame: 40° about z and metres away from the baseline's.
    let run_from_baseline =
        rigid(exp_so3(&Vector3::new(0.0, 0.0, 40f64.to_radians())), Vector3::new(3.0, -2.0, 0.1));
    let patrol_cfg = WorldConfig { run: RunSpec::Change(2), route: Some(Route::Baseline), ..base_cfg };
    let patrol = World::new(&patrol_cfg).unwrap();
    let request = ControlRequest::StartRun {
        kind: RunKind::Patrol,
        site: "lab".into(),
        baseline: None,
        unregistered: true,
    };
    let ControlResponse::Ok { run: Some(run), .. } = control(&mut s, request).0 else {
        panic!("patrol refused")
    };
    let mut detections = 0u64;
    // Half a lap: enough keyframes to align and to hold some before the alignment.
    for i in (0..patrol.frames() / 2).step_by(6) {
        let odometry = patrol.header_pose(i).transformed_by(&run_from_baseline);
        let (h, p) = world_frame(&patrol, i, &odometry, 10_000 + i);
        if frame_event(&mut s, &h, &p).is_some() {
            let (d, masks) = detection(&h, run.run_id, &set);
            // Held until the run is aligned, then fused: accepted either way.
            let _ = detection_event(&mut s, &d, &masks);
            assert_eq!(s.detections_run[1], 0, "no detection refused");
            detections += 1;
            // The worker keeps up, as at 30 fps on the vehicle: the next keyframe comes once it
            // has relocalised this one (this loop renders faster than real time).
            tick_until(&mut s, "relocalisation", |st| {
                st.bounded.iter().any(|b| b.name == "registration_queue" && b.len == 0)
            });
        }
    }
    let st = tick_until(&mut s, "alignment", |st| {
        st.registration.as_ref().is_some_and(|r| r.state == "aligned")
            && st.counter("registration_held_fused") + st.counter("registration_poses_transformed")
                >= detections
    });

    // The alignment found is the inverse of the odometry's offset.
    let r = st.registration.clone().unwrap();
    let found = WorldFromCamera::from_parts(
        r.baseline_from_run_translation_m.unwrap(),
        r.baseline_from_run_quat_xyzw.unwrap(),
    );
    let truth = WorldFromCamera::from_rigid(&run_from_baseline.inverse());
    let (metres, degrees) = (found.distance2_to(&truth).sqrt(), found.angle_to(&truth).to_degrees());
    assert!(metres < 0.05 && degrees < 1.0, "baseline_from_run off by {metres} m, {degrees}°: {r:?}");
    // Nothing the patrol saw was lost or fused in the wrong frame: every keyframe's detection
    // was fused (held ones once aligned), none discarded, and the map lies in the baseline's room.
    assert!(
        detections >= 10 && baseline_keyframes >= 10,
        "{detections} patrol, {baseline_keyframes} baseline keyframes"
    );
    assert_eq!(st.counter("registration_held_discarded"), 0);
    assert_eq!(st.counter("registration_held_evicted"), 0, "{detections} patrol keyframes");
    assert!(st.counter("registration_held_fused") > 0, "the first keyframes wait for the alignment");
    let room = base.room_m();
    let inside = |p: &[f64; 3]| (0..3).all(|a| p[a] > -0.3 && p[a] < room[a] + 0.3);
    assert!(!st.clusters.is_empty());
    let outside: Vec<[f64; 3]> = st.clusters.iter().map(|c| c.centroid_m).filter(|p| !inside(p)).collect();
    assert!(outside.is_empty(), "clusters outside the baseline's room {room:?}: {outside:?}");
    let _ = control(&mut s, ControlRequest::StopRun);
    let _ = std::fs::remove_dir_all(cfg.archive.data_dir.parent().unwrap());
}
