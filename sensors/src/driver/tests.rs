//! The driver's unit tests: source specs, pacing, summaries.

use std::path::PathBuf;

use super::*;
use crate::world::{DepthSensor, Environment, LightModel, PathKind, Route, RunSpec};

#[test]
fn source_spec_parsing() {
    assert_eq!("simple".parse::<SourceSpec>(), Ok(SourceSpec::Simple));
    let tum = "tum:/data/fr1".parse::<SourceSpec>().unwrap();
    assert_eq!(tum, SourceSpec::Tum(PathBuf::from("/data/fr1")));
    assert_eq!(tum.to_string(), "tum:/data/fr1");
    assert!("tum:".parse::<SourceSpec>().is_err());
    let m = "mcap:/logs/run.mcap".parse::<SourceSpec>().unwrap();
    assert_eq!(m, SourceSpec::Mcap(PathBuf::from("/logs/run.mcap")));
    assert_eq!(m.to_string(), "mcap:/logs/run.mcap");
    assert!("mcap:".parse::<SourceSpec>().is_err());
    let r = "ros2:/bags/robot.mcap".parse::<SourceSpec>().unwrap();
    assert_eq!(r, SourceSpec::Ros2(PathBuf::from("/bags/robot.mcap")));
    assert_eq!(r.to_string(), "ros2:/bags/robot.mcap");
    assert!("ros2:".parse::<SourceSpec>().is_err());
    assert!("camera".parse::<SourceSpec>().is_err());
    assert_eq!(SourceSpec::Simple.to_string(), "simple");
}

#[test]
fn world_spec_parsing() {
    let w = "world:office:change2".parse::<SourceSpec>().unwrap();
    assert_eq!(
        w,
        SourceSpec::World {
            env: Environment::Office,
            run: RunSpec::Change(2),
            path: PathKind::Robot,
            route: None,
            depth: DepthSensor::Kinect,
            pose_noise: false,
            light: LightModel::Flat,
            lighting_only: false,
        }
    );
    assert_eq!(w.to_string(), "world:office:change2");
    for s in [
        "world:office:change1:route=offset",
        "world:office:change1:route=offset:0.6",
        "world:home:baseline:handheld:route=reversed:depth=stereo:pose-noise",
        "world:presentation:change3:route=brisk",
        "world:presentation:change2:route=handheld",
        "world:office:change1:route=baseline:depth=stereo",
        "world:office:change1:light=field",
        "world:home:change2:route=offset:0.6:depth=stereo:light=field:pose-noise:lighting-only",
    ] {
        let spec = s.parse::<SourceSpec>().unwrap();
        assert_eq!(spec.to_string(), s);
        assert_eq!(spec.to_string().parse::<SourceSpec>(), Ok(spec));
    }
    let o = "world:office:change1:depth=stereo:route=offset:0.45".parse::<SourceSpec>().unwrap();
    assert!(matches!(
        o,
        SourceSpec::World { route: Some(Route::Offset { mm: 450 }), depth: DepthSensor::Stereo, .. }
    ));
    for bad in [
        "world:office:change1:route=offset:5",
        "world:office:change1:route=offset:0.1",
        "world:office:change1:route=sideways",
        "world:office:change1:route=",
        "world:office:change1:depth=lidar",
        "world:office:change1:route=reversed:0.5",
        "world:office:change1:light=studio",
        "world:office:baseline:lighting-only",
    ] {
        let e = bad.parse::<SourceSpec>().unwrap_err();
        assert!(e.contains("expected world:"), "{bad}: {e}");
    }
    let h = "world:home:baseline:handheld:pose-noise".parse::<SourceSpec>().unwrap();
    assert_eq!(h.to_string(), "world:home:baseline:handheld:pose-noise");
    assert_eq!(h.to_string().parse::<SourceSpec>(), Ok(h));
    assert_eq!(
        "world:presentation".parse::<SourceSpec>().map(|s| s.to_string()),
        Ok("world:presentation:baseline".to_owned())
    );
    for bad in ["world:", "world:kitchen:baseline", "world:home:change0", "world:home:baseline:drone"] {
        assert!(bad.parse::<SourceSpec>().is_err(), "{bad}");
    }
}

#[test]
fn world_source_publishes_ground_truth_next_to_each_frame() {
    use crate::truth_channel::TruthSubscriber;
    let prefix = format!("vigil/test-sensors-driver-world-{}", std::process::id());
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let names = ServiceNames::new(&prefix).unwrap();
    let sub = TruthSubscriber::new(&node, &names).unwrap();
    let cfg = DriverConfig {
        source: "world:office:change1".parse().unwrap(),
        fps: 20.0,
        frames: 3,
        width_px: 32,
        height_px: 24,
        prefix,
        log_every: Duration::ZERO,
        ..DriverConfig::default()
    };
    // Receive while the sensor runs: its ports (and their samples) go when it ends.
    let sensor = std::thread::spawn(move || run(cfg));
    let (mut table, mut truths) = (None, Vec::new());
    let deadline = Instant::now() + Duration::from_secs(20);
    while (table.is_none() || truths.len() < 3) && Instant::now() < deadline {
        if let Some(t) = sub.receive_objects().unwrap() {
            table = Some(t);
        }
        while let Some(t) = sub.receive().unwrap() {
            truths.push(t);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let s = sensor.join().unwrap().unwrap();
    assert_eq!((s.frames_published, s.stop), (3, StopReason::EndOfSource));
    let (version, table) = table.unwrap();
    assert_eq!(version, 1);
    assert!(table.objects.iter().any(|o| o.change == crate::classes::ChangeKind::Added));
    assert_eq!(truths.len(), 3);
    for (frame_id, t) in truths.iter().enumerate() {
        assert_eq!((t.header.frame_id, t.header.stream_id), (frame_id as u64, s.stream_id));
        assert_eq!(t.object_ids.len(), 32 * 24);
        assert!(t.object_ids.iter().all(|&id| table.get(id).is_some()));
    }
}

#[test]
fn summary_json() {
    let s = RunSummary {
        frames_published: 3,
        last_frame_id: Some(2),
        stream_id: 77,
        elapsed_s: 0.5,
        stop: StopReason::EndOfSource,
    };
    assert_eq!(
        s.to_json(),
        r#"{"frames_published":3,"last_frame_id":2,"stream_id":77,"rate_hz":6.000,"stop_reason":"end_of_source"}"#
    );
    let none = RunSummary { frames_published: 0, last_frame_id: None, elapsed_s: 0.0, ..s };
    assert!(none.to_json().contains(r#""last_frame_id":null"#));
    assert!(none.to_json().contains(r#""rate_hz":0.000"#));
}

#[test]
fn stream_ids_differ_and_are_nonzero() {
    let a = new_stream_id();
    std::thread::sleep(Duration::from_millis(1));
    assert_ne!(a, new_stream_id());
    assert_ne!(a, 0);
}

#[test]
fn runs_a_finite_unpaced_source() {
    let prefix = format!("vigil/test-sensors-driver-{}", std::process::id());
    let cfg =
        DriverConfig { fps: 0.0, frames: 5, width_px: 32, height_px: 24, prefix, ..DriverConfig::default() };
    let s = run(cfg).unwrap();
    assert_eq!((s.frames_published, s.last_frame_id, s.stop), (5, Some(4), StopReason::EndOfSource));
}

#[test]
fn gives_up_waiting_for_a_subscriber() {
    let prefix = format!("vigil/test-sensors-driver-wait-{}", std::process::id());
    let cfg = DriverConfig {
        frames: 1,
        width_px: 32,
        height_px: 24,
        prefix,
        wait_for_subscriber: Duration::from_millis(50),
        ..DriverConfig::default()
    };
    assert!(matches!(run(cfg), Err(DriverError::NoSubscriber { .. })));
}

#[test]
fn rejects_bad_settings() {
    assert!(matches!(
        run(DriverConfig { fps: -1.0, ..DriverConfig::default() }),
        Err(DriverError::InvalidConfig(_))
    ));
    assert!(matches!(
        run(DriverConfig { prefix: "a b".into(), ..DriverConfig::default() }),
        Err(DriverError::Names(_))
    ));
    assert!(matches!(
        run(DriverConfig { width_px: 0, ..DriverConfig::default() }),
        Err(DriverError::Source(SourceError::InvalidConfig(_)))
    ));
}
