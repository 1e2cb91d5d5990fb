//! Frames cross from the real `vigil-sensor` process to the real `vigil-agent` process over
//! shared memory: bit-exact, with the keyframes the trajectory implies, and the agent survives
//! a sensor that is SIGKILLed and restarted.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::time::Duration;

use iceoryx2::prelude::*;
use ipc_types::services::{self, Ipc};
use ipc_types::{KeyframeNotice, ServiceNames};
use sensors::simple::{SimpleConfig, SimpleSource};
use sensors::source::FrameSource;
use tests::{Proc, sensor_summary, start_agent, status_when, unique_prefix};

/// Angle between two unit quaternions (independent of the agent's code on purpose).
fn angle(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    2.0 * d.abs().min(1.0).acos()
}

/// Keyframe ids by the rule, scanning every kept keyframe (no index, no shortcuts).
fn expected_keyframes(src: &SimpleSource, frames: u64) -> Vec<u64> {
    let mut kept: Vec<(u64, [f64; 3], [f64; 4])> = Vec::new();
    for i in 0..frames {
        let p = src.pose(i);
        let redundant = kept.iter().any(|(_, t, q)| {
            let d2: f64 = t.iter().zip(&p.translation_m()).map(|(a, b)| (a - b) * (a - b)).sum();
            d2 <= 0.05 * 0.05 && angle(q, &p.quat_xyzw()) <= 0.05
        });
        if !redundant {
            kept.push((i, p.translation_m(), p.quat_xyzw()));
        }
    }
    kept.into_iter().map(|(i, _, _)| i).collect()
}

/// CRC-32 of every frame the source renders, computed here from a second, independent source.
fn frame_crcs(cfg: SimpleConfig, frames: u64) -> Vec<u32> {
    let mut src = SimpleSource::new(cfg).unwrap();
    let layout = src.layout();
    let mut color = vec![0u8; layout.color_len()];
    let mut depth = vec![0u8; layout.depth_len()];
    (0..frames)
        .map(|_| {
            src.next_into(&mut color, &mut depth).unwrap().expect("frame");
            let mut h = crc32fast::Hasher::new();
            h.update(&color);
            h.update(&depth);
            h.finalize()
        })
        .collect()
}

#[test]
fn frames_arrive_bit_exact_and_keyframes_follow_the_trajectory() {
    const FRAMES: u64 = 240;
    let prefix = unique_prefix("exact");
    let (mut agent, client) = start_agent(&prefix, &[]);
    tests::start_baseline(&client, "lab");

    // Listen to the agent's keyframe notices like the detector would.
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let names = ServiceNames::new(&prefix).unwrap();
    let notices = services::keyframes_service(&node, &names).unwrap().subscriber_builder().create().unwrap();

    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix", &prefix, "--frames", "240", "--fps", "60", "--width", "320", "--height", "240",
            "--seed", "7",
        ],
    );
    let mut got: BTreeMap<u64, KeyframeNotice> = BTreeMap::new();
    let exit = tests::wait_for(Duration::from_secs(60), || {
        while let Ok(Some(n)) = notices.receive() {
            got.insert(n.frame_id, *n);
        }
        sensor.wait_exit(Duration::from_millis(5))
    })
    .expect("sensor did not finish");
    assert!(exit.success());
    let summary = sensor_summary(&sensor.stdout());
    assert_eq!(summary["frames_published"], FRAMES);

    let s = status_when(&client, Duration::from_secs(10), |s| s.frames_received >= FRAMES);
    for _ in 0..50 {
        while let Ok(Some(n)) = notices.receive() {
            got.insert(n.frame_id, *n);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(s.frames_received, FRAMES, "{s:?}");
    assert_eq!(s.frames_accepted, FRAMES, "rejections: {:?}", s.frames_rejected);
    assert_eq!(s.frames_lost, 0);
    assert_eq!(s.rejected("checksum"), 0);

    let cfg =
        SimpleConfig { width_px: 320, height_px: 240, frames: FRAMES, seed: 7, ..SimpleConfig::default() };
    let expected = expected_keyframes(&SimpleSource::new(cfg).unwrap(), FRAMES);
    assert!(
        expected.len() > 10 && (expected.len() as u64) < FRAMES / 2,
        "trajectory too trivial: {}",
        expected.len()
    );
    assert_eq!(s.keyframes, expected.len() as u64);
    assert_eq!(got.keys().copied().collect::<Vec<_>>(), expected);

    // Bit-exact: the CRC the agent computed over the bytes it read from shared memory equals
    // the CRC of the same frame rendered here.
    let crcs = frame_crcs(cfg, FRAMES);
    for (id, n) in &got {
        assert_eq!(n.payload_crc32, crcs[*id as usize], "frame {id} differs");
        assert_eq!(n.stream_id, summary["stream_id"].as_u64().unwrap());
    }
    agent.signal(libc::SIGTERM);
    assert!(agent.wait_exit(Duration::from_secs(2)).is_some(), "agent did not stop within 2 s");
}

#[test]
fn agent_keeps_receiving_after_the_sensor_is_killed_and_restarted() {
    let prefix = unique_prefix("restart");
    let (mut agent, client) = start_agent(&prefix, &[]);
    let args = ["--prefix", prefix.as_str(), "--fps", "50", "--width", "160", "--height", "120"];
    let mut first = Proc::spawn("vigil-sensor", &args);
    let s = status_when(&client, Duration::from_secs(20), |s| s.frames_accepted >= 30);
    assert!(s.frames_accepted >= 30, "{s:?}");
    first.signal(libc::SIGKILL);
    assert!(first.wait_exit(Duration::from_secs(5)).is_some());
    let before = client.status(Duration::from_secs(1)).unwrap();

    let mut second = Proc::spawn("vigil-sensor", &[&args[..], &["--frames", "60"]].concat());
    assert!(second.wait_exit(Duration::from_secs(30)).expect("second sensor hangs").success());
    let after =
        status_when(&client, Duration::from_secs(10), |s| s.frames_accepted >= before.frames_accepted + 60);
    assert!(agent.running(), "the agent must not need a restart");
    assert_eq!(after.frames_accepted, before.frames_accepted + 60, "{after:?}");
    assert_eq!(after.streams_seen, 2);
    assert_eq!(after.rejected_total(), 0);

    agent.signal(libc::SIGINT);
    assert!(agent.wait_exit(Duration::from_secs(2)).is_some(), "agent did not stop within 2 s of SIGINT");
}

#[test]
fn a_lagging_agent_gets_the_newest_frames_and_counts_the_lost() {
    let prefix = unique_prefix("lag");
    let (agent, client) = start_agent(&prefix, &[]);
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix",
            &prefix,
            "--fps",
            "200",
            "--width",
            "64",
            "--height",
            "48",
            "--wait-for-subscriber",
            "10",
        ],
    );
    // The agent must have taken frames (and so mapped the sensor's memory) before it lags.
    let s0 = status_when(&client, Duration::from_secs(20), |s| s.frames_accepted >= 20);
    assert!(s0.frames_accepted >= 20, "{s0:?}");
    // Freeze the agent for about 200 frames: its buffer holds 4, the rest must be counted.
    agent.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(1000));
    agent.signal(libc::SIGCONT);
    std::thread::sleep(Duration::from_millis(300));
    sensor.signal(libc::SIGINT);
    assert!(sensor.wait_exit(Duration::from_secs(5)).expect("sensor did not stop").success());
    let summary = sensor_summary(&sensor.stdout());
    let published = summary["frames_published"].as_u64().expect("sensor summary");
    let last = summary["last_frame_id"].as_u64().expect("last frame id");
    let s = status_when(&client, Duration::from_secs(10), |s| s.last_frame.map(|(_, f)| f) == Some(last));
    assert_eq!(s.last_frame.map(|(_, f)| f), Some(last), "the newest frame must arrive: {s:?}");
    assert_eq!(published, last + 1);
    assert_eq!(s.frames_accepted + s.frames_lost, published, "every frame is taken or counted lost: {s:?}");
    // The publisher never blocked on the frozen agent (about 200 frames went out meanwhile),
    // and the frozen agent lost all but its buffer's worth of them.
    assert!(s.frames_lost >= 100, "the frozen agent must have lost frames: {s:?}");
    assert_eq!(s.rejected_total(), 0);
}

#[test]
fn a_restarted_agent_cleans_up_after_a_killed_one() {
    // A SIGKILLed agent leaves its ports (the control server's single slot among them) in
    // shared memory; the next agent on the same prefix must remove them and serve again.
    let prefix = unique_prefix("agent-restart");
    let (first, _client) = start_agent(&prefix, &[]);
    first.signal(libc::SIGKILL);
    let mut first = first;
    assert!(first.wait_exit(Duration::from_secs(5)).is_some());

    let (mut second, client) = start_agent(&prefix, &[]);
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &[
            "--prefix",
            &prefix,
            "--frames",
            "30",
            "--fps",
            "100",
            "--width",
            "64",
            "--height",
            "48",
            "--wait-for-subscriber",
            "10",
        ],
    );
    assert!(sensor.wait_exit(Duration::from_secs(20)).expect("sensor hangs").success());
    let s = status_when(&client, Duration::from_secs(10), |s| s.frames_accepted >= 30);
    assert_eq!(s.frames_accepted, 30, "{s:?}");
    second.signal(libc::SIGTERM);
    assert!(second.wait_exit(Duration::from_secs(2)).is_some());
}

/// Control answers, keyframe notices and detections travel on wake-ups, not on the agent's
/// tick. With the tick at its slowest (1 s), every request below must be answered, and every
/// detection handled, within 600 ms; an agent that served them only on its tick would meet
/// that by chance at most 60% of the time each (under 1% for the eight of each).
#[test]
fn wake_ups_not_the_tick_carry_requests_notices_and_detections() {
    const WITHIN: Duration = Duration::from_millis(600);
    let prefix = unique_prefix("wake");
    let scratch = tests::Scratch::new("wake");
    let cfg = scratch.join("agent.toml");
    std::fs::write(&cfg, "[ipc]\ntick_ms = 1000\n").unwrap();
    let (mut agent, client) = start_agent(&prefix, &["--config", cfg.to_str().unwrap()]);
    for i in 0..8 {
        client.status(WITHIN).unwrap_or_else(|e| panic!("request {i}: {e}"));
    }
    tests::start_baseline(&client, "lab");

    // The detector's side: woken on keyframes/ready, answering with a wake-up on detections/ready.
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().unwrap();
    let names = ServiceNames::new(&prefix).unwrap();
    let notices = services::keyframes_service(&node, &names).unwrap().subscriber_builder().create().unwrap();
    let woken =
        services::keyframes_ready_service(&node, &names).unwrap().listener_builder().create().unwrap();
    let detections = services::detections_service(&node, &names)
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(64)
        .create()
        .unwrap();
    let wake_agent =
        services::detections_ready_service(&node, &names).unwrap().notifier_builder().create().unwrap();
    let mut sensor = Proc::spawn(
        "vigil-sensor",
        &["--prefix", &prefix, "--frames", "30", "--fps", "30", "--width", "160", "--height", "120"],
    );
    let mut wake_ups = 0;
    let notice = tests::wait_for(Duration::from_secs(20), || {
        wake_ups += woken.timed_wait(|_| {}, Duration::from_millis(200)).unwrap();
        notices.receive().unwrap().map(|n| *n)
    })
    .expect("a keyframe notice");
    assert!(wake_ups > 0, "the agent published a notice without waking the detector");
    assert!(sensor.wait_exit(Duration::from_secs(20)).expect("sensor hangs").success());

    // Answers for a query set the agent does not have: each is refused (counted), which is
    // what shows that it was taken.
    for i in 1..=8u64 {
        let header = ipc_types::DetectionHeader {
            frame_id: notice.frame_id,
            stream_id: notice.stream_id,
            run_id: notice.run_id,
            query_set_version: 999,
            mask_width_px: 1,
            mask_height_px: 1,
            mask_count: 1,
            ..Default::default()
        };
        let mut sample = detections.loan_slice_uninit(1).unwrap();
        *sample.user_header_mut() = header;
        sample.write_from_fn(|_| 0).send().unwrap();
        wake_agent.notify().unwrap();
        let sent = std::time::Instant::now();
        let handled = tests::wait_for(WITHIN, || {
            let s = client.status(WITHIN).ok()?;
            (s.counter("run_detections_refused") >= i).then_some(())
        });
        assert!(handled.is_some(), "detection {i} not handled within {WITHIN:?} ({:?})", sent.elapsed());
    }
    agent.signal(libc::SIGINT);
    assert!(agent.wait_exit(Duration::from_secs(5)).is_some());
}
