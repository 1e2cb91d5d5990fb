//! The whole front of the pipeline as separate processes: `vigil-sensor` publishing a change
//! run of the synthetic office, `vigil-sim-detector` answering keyframes with masks, and
//! `vigil-agent` fusing them into clusters. Every object the change run added, and the camera
//! saw well, must lie inside some cluster's box.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use ipc_types::{ControlRequest, ControlResponse};
use sensors::classes::ChangeKind;
use sensors::world::{Environment, RunSpec, World, WorldConfig};
use tests::{Proc, sensor_summary, start_agent, status_when, unique_prefix};

const W: u32 = 640;
const H: u32 = 480;

/// Pixels of each added object over the frames the sensor publishes (every 5th frame, ids at
/// a quarter of the resolution), computed here from the world itself.
fn added_objects_seen(cfg: &WorldConfig, frames: u64) -> Vec<(String, [f64; 3], u64)> {
    let small = WorldConfig { width_px: W / 4, height_px: H / 4, ..*cfg };
    let world = World::new(&small).unwrap();
    let l = world.layout();
    let mut color = vec![0u8; l.color_len()];
    let mut depth = vec![0u8; l.depth_len()];
    let mut ids = vec![0u16; (l.width_px * l.height_px) as usize];
    let added: Vec<_> =
        world.objects().objects.iter().filter(|o| o.change == ChangeKind::Added).cloned().collect();
    let mut px = vec![0u64; added.len()];
    for i in (0..frames).step_by(5) {
        world.render(i, &mut color, &mut depth, &mut ids).unwrap();
        for id in &ids {
            if let Some(k) = added.iter().position(|o| o.id == *id) {
                px[k] += 1;
            }
        }
    }
    added.into_iter().zip(px).map(|(o, p)| (o.name, o.centre_world_m, p)).collect()
}

#[test]
fn added_objects_of_a_change_run_end_up_inside_clusters() {
    let prefix = unique_prefix("pipeline");
    let (mut agent, client) = start_agent(&prefix, &[]);
    let mut detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    let queries = ["small items", "electronics", "clothing", "general clutter"];
    let texts = queries.iter().map(|q| q.to_string()).collect();
    match client.command(&ControlRequest::SetQueries { texts }, Duration::from_secs(2)).unwrap() {
        ControlResponse::Ok { .. } => {}
        other => panic!("{other:?}"),
    }
    tests::start_baseline(&client, "office");

    let cfg = WorldConfig {
        env: Environment::Office,
        run: RunSpec::Change(1),
        width_px: W,
        height_px: H,
        ..WorldConfig::default()
    };
    let lap = World::new(&cfg).unwrap().frames();
    let frames = lap.to_string();
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix",
            &prefix,
            "--source",
            "world:office:change1",
            "--frames",
            &frames,
            // 30 fps, a camera's rate.
            "--fps",
            "30",
            "--wait-for-subscriber",
            "10",
        ],
    );
    let seen = added_objects_seen(&cfg, lap);
    let exit = sensor.wait_exit(Duration::from_secs(240)).expect("sensor did not finish");
    assert!(exit.success());
    let published = sensor_summary(&sensor.stdout())["frames_published"].as_u64().unwrap();
    assert_eq!(published, lap);

    // Let the last detections arrive and be fused.
    let s = status_when(&client, Duration::from_secs(20), |s| {
        s.frames_received >= published
            && s.counter("join_joined") + s.counter("join_expired") >= s.keyframes * 9 / 10
    });
    eprintln!(
        "frames {} keyframes {} joined {} expired {} clusters {} (lost {})",
        s.frames_received,
        s.keyframes,
        s.counter("join_joined"),
        s.counter("join_expired"),
        s.clusters_total,
        s.frames_lost
    );
    assert!(
        s.counter("join_joined") * 10 >= s.keyframes * 8,
        "most keyframes must be joined: {:?}",
        s.counters
    );
    assert!(s.clusters_total > 0);
    let clusters = client.clusters(None, Duration::from_secs(2)).unwrap();
    assert_eq!(clusters.len() as u64, s.clusters_total, "every page listed");

    let margin = 0.05;
    let mut checked = 0;
    let mut missed = Vec::new();
    for (name, c, px) in &seen {
        // Well seen: at least ~1500 full-resolution pixels summed over the sampled frames.
        if *px < 100 {
            eprintln!("{name}: barely visible ({px} px at 1/16 scale), not checked");
            continue;
        }
        checked += 1;
        let inside = clusters
            .iter()
            .any(|k| (0..3).all(|i| c[i] >= k.min_m[i] - margin && c[i] <= k.max_m[i] + margin));
        if !inside {
            eprintln!("added object {name} at {c:?} is in no cluster box ({px} px seen)");
            missed.push(name.clone());
        }
    }
    assert!(missed.is_empty(), "added objects in no cluster box: {missed:?} of {checked} checked");
    assert!(checked >= 3, "too few added objects were visible to check: {seen:?}");

    detector.signal(libc::SIGTERM);
    assert!(detector.wait_exit(Duration::from_secs(3)).is_some());
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(2)).is_some());
}
