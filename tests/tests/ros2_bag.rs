//! A patrol replayed from ROS 2 bags gives the same changed clusters as the synthetic world
//! published directly: the office's baseline and change run 1 are written as bags by
//! `vigil-sensor export-ros2` (raw colour, millimetre depth, TF tree, and Vigil's simulation
//! ground truth for the simulated detector), then two missions run through the real processes
//! (`vigil-sensor`, `vigil-sim-detector`, `vigil-agent`): one from `world:office:...`, one from
//! `ros2:...`. Both must give the same clusters with the same verdicts (changed ones among
//! them). Small images, part of the route and a fast frame rate keep it at about 45 s.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use agent::client::ControlClient;
use ipc_types::{ChangeState, ControlRequest, RunKind};
use tests::{Proc, Scratch, bin, command, start_agent, unique_prefix};

const QUERIES: [&str; 2] = ["small items", "electronics"];
/// Enough of the office's route to see its changes; 90 fps keeps each run at 5 s (the agent
/// keeps up at 320×240).
const FRAMES: u64 = 450;
const FPS: &str = "90";
const SIZE: [&str; 4] = ["--width", "320", "--height", "240"];

fn start(client: &ControlClient, kind: RunKind) {
    tests::start_run(client, kind, "office");
}

/// A cluster as compared: query, verdict, centroid.
type Seen = (String, ChangeState, [f64; 3]);

/// Baseline from `baseline`, patrol from `patrol`; every cluster of the patrol with its verdict,
/// in a stable order.
fn mission(tag: &str, baseline: &str, patrol: &str) -> Vec<Seen> {
    let prefix = unique_prefix(tag);
    let (mut agent, client) = start_agent(&prefix, &[]);
    let mut detector = Proc::spawn("vigil-sim-detector", &["--prefix", &prefix]);
    command(&client, ControlRequest::SetQueries { texts: QUERIES.iter().map(|q| q.to_string()).collect() });
    start(&client, RunKind::Baseline);
    tests::publish_and_join(&prefix, &client, baseline, FRAMES, FPS, &SIZE);
    tests::stop_run(&client, false);
    start(&client, RunKind::Patrol);
    tests::publish_and_join(&prefix, &client, patrol, FRAMES, FPS, &SIZE);
    let judged = tests::stop_run(&client, true);
    detector.signal(libc::SIGTERM);
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(20)).is_some(), "the agent did not stop");
    detector.wait_exit(Duration::from_secs(3));
    let mut seen: Vec<Seen> = judged.iter().map(|c| (c.query.clone(), c.state, c.centroid_m)).collect();
    seen.sort_by(|a, b| a.0.cmp(&b.0).then(a.2[0].total_cmp(&b.2[0])).then(a.2[1].total_cmp(&b.2[1])));
    let changed: Vec<_> = seen.iter().filter(|c| c.1 == ChangeState::Changed).collect();
    eprintln!("{tag}: {} clusters, changed: {changed:?}", seen.len());
    seen
}

fn far(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn export(source: &str, out: &std::path::Path) {
    let frames = FRAMES.to_string();
    let o = std::process::Command::new(bin("vigil-sensor"))
        .args(["export-ros2", "--source", source, "--frames", &frames, "--fps", FPS])
        .args(SIZE)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "export-ros2 {source}: {}", String::from_utf8_lossy(&o.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["frames_written"], FRAMES);
    assert_eq!(summary["sim_truth"], true, "the bag must carry the simulated detector's ground truth");
}

#[test]
fn a_patrol_replayed_from_ros2_bags_finds_the_same_changes_as_the_world() {
    let scratch = Scratch::new("ros2-bag");
    let (base_bag, patrol_bag) = (scratch.join("baseline.mcap"), scratch.join("change1.mcap"));
    export("world:office:baseline", &base_bag);
    export("world:office:change1", &patrol_bag);

    let direct = mission("ros2-direct", "world:office:baseline", "world:office:change1");
    let replayed = mission(
        "ros2-replayed",
        &format!("ros2:{}", base_bag.display()),
        &format!("ros2:{}", patrol_bag.display()),
    );
    let changed = |v: &[Seen]| v.iter().filter(|c| c.1 == ChangeState::Changed).count();
    assert!(changed(&direct) > 0, "the direct patrol found no change: {direct:?}");
    // Raw colour and millimetre depth are exact in the bag, poses exact to rounding: the same
    // clusters with the same verdicts, not merely the same number of changes.
    assert_eq!(
        direct.iter().map(|c| (&c.0, c.1)).collect::<Vec<_>>(),
        replayed.iter().map(|c| (&c.0, c.1)).collect::<Vec<_>>(),
        "clusters or verdicts differ:\n direct   {direct:?}\n replayed {replayed:?}"
    );
    for (a, b) in direct.iter().zip(&replayed) {
        let d = far(&a.2, &b.2);
        assert!(
            d < 0.01,
            "{} {:?}: cluster at {:?} directly, {:?} from the bag ({d:.3} m apart)",
            a.0,
            a.1,
            a.2,
            b.2
        );
    }
}
