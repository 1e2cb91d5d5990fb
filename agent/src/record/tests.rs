//! Recorder tests: a run written and read back, a crash copy recovered, the drop policy.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ipc_types::{ChangeState, ClusterStatus, DetectionHeader, RunKind, RunStatus};

use super::*;
use crate::fusion::KeyframeGeometry;
use ipc_types::geometry::WorldFromCamera;
use ipc_types::geometry::{Intrinsics, PinholeCamera};

fn tmp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vigil-record-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn info() -> RunInfo {
    RunInfo {
        run: RunStatus {
            run_id: 3,
            name: "office-patrol-1".into(),
            site: "office".into(),
            kind: RunKind::Patrol,
            baseline: None,
            active: true,
            keyframes: 0,
        },
        version: "test".into(),
        config: "cfg".into(),
        service_prefix: "vigil/test".into(),
    }
}

fn keyframe(frame_id: u64) -> RecordItem {
    let (w, h) = (64u32, 48u32);
    let color = crate::images::ColorImage::from_raw(w, h, (0..w * h * 3).map(|i| (i % 251) as u8).collect());
    // Noisy depth (as a sensor's is): barely compressible.
    let mut x = frame_id.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let depth = (0..w * h)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            1000 + (x % 4000) as u16
        })
        .collect();
    let (color, depth) = (color.unwrap(), crate::images::DepthImage::from_raw(w, h, depth).unwrap());
    RecordItem::Keyframe(Box::new(KeyframeRecord {
        stream_id: 9,
        frame_id,
        stamp_ns: 1_700_000_000_000_000_000 + frame_id,
        received_quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        parent_frame: "world",
        geometry: std::sync::Arc::new(KeyframeGeometry {
            keyframe_index: frame_id as u32,
            camera: PinholeCamera {
                intrinsics: Intrinsics { fx_px: 50.0, fy_px: 50.0, cx_px: 31.5, cy_px: 23.5 },
                width_px: w,
                height_px: h,
            },
            world_from_camera: WorldFromCamera::from_parts(
                [0.1 * frame_id as f64, 0.0, 1.0],
                [0.0, 0.0, 0.0, 1.0],
            ),
            depth_m_per_unit: 0.001,
            depth,
            color,
            encoded: Default::default(),
        }),
    }))
}

fn detection(frame_id: u64) -> RecordItem {
    RecordItem::Detection(Box::new(DetectionRecord {
        header: DetectionHeader {
            frame_id,
            stream_id: 9,
            query_set_version: 1,
            mask_width_px: 16,
            mask_height_px: 12,
            mask_count: 2,
            ..DetectionHeader::default()
        },
        masks: vec![200; 16 * 12 * 2],
        queries: vec!["trash".into(), "dishes".into()],
        outcome: DetectionOutcome::Fused { points: 12 },
    }))
}

fn cluster() -> ClusterStatus {
    ClusterStatus {
        cluster_id: 4,
        run_id: 3,
        query: "trash".into(),
        voxels: 30,
        points: 300,
        mean_likelihood: 0.8,
        centroid_m: [1.0, 2.0, 0.5],
        min_m: [0.9, 1.9, 0.4],
        max_m: [1.1, 2.1, 0.6],
        keyframes: 3,
        state: ChangeState::Changed,
        retired: false,
        likelihood: 0.8,
        local_likelihood: 0.7,
        prefilter_score: 0.9,
        prefilter: "new".into(),
        decided_by: "prefilter".into(),
        vlm_votes: [0, 0],
        reason: String::new(),
    }
}

fn cfg(dir: &Path) -> RecordConfig {
    RecordConfig { dir: dir.display().to_string(), flush_interval_ms: 50, ..RecordConfig::default() }
}

fn wait_until(mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !f() {
        assert!(Instant::now() < deadline, "timed out");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_run_is_written_finished_and_reads_back() {
    let dir = tmp_dir("run");
    let mut rec = Recorder::spawn(cfg(&dir)).unwrap();
    assert!(!rec.try_record(keyframe(0)) || !rec.recording());
    rec.start_run(info());
    for i in 1..=5 {
        assert!(rec.try_record(keyframe(i)));
        assert!(rec.try_record(detection(i)));
    }
    rec.try_record(RecordItem::Clusters(vec![cluster()]));
    rec.try_record(RecordItem::Verdict(Verdict {
        cluster_id: 4,
        query: "trash".into(),
        likelihood: 0.9,
        state: ChangeState::Changed,
        prefilter_score: Some(0.7),
        prefilter: String::new(),
        decided_by: "local".into(),
        local_likelihood: None,
        vlm_votes: [0, 0],
        reason: String::new(),
        new_assessment: true,
    }));
    let rgb = crate::images::ColorImage::from_fn(32, 24, |u, v| image::Rgb([u as u8 * 8, v as u8 * 10, 99]));
    let jpeg = crate::codec::encode_jpeg(&rgb, 80).unwrap();
    assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
    rec.try_record(RecordItem::EvidenceImage(Box::new(EvidenceImage {
        cluster_id: 4,
        query: "trash".into(),
        jpeg,
    })));
    rec.try_record(RecordItem::VlmExchange(Box::new(VlmExchange {
        cluster_id: Some(4),
        model: "m".into(),
        url: "http://127.0.0.1:11434".into(),
        prompt: "is it new?".into(),
        answer: "yes".into(),
        latency_s: 1.5,
        ok: true,
        error: None,
    })));
    rec.try_record(RecordItem::CameraPose(PoseRecord {
        parent_frame: "world",
        child_frame: "camera",
        stamp_ns: 1,
        translation_m: [1.0, 2.0, 3.0],
        quat_xyzw: [0.0, 0.0, 0.0, 1.0],
    }));
    rec.try_record(RecordItem::MapPoints(Box::new(MapPointsRecord {
        query: "small items".into(),
        points: vec![([1.0, 2.0, 3.0], Some(4)), ([0.0, 0.0, 1.0], None)],
        truncated: 0,
    })));
    rec.try_record(RecordItem::Log(LogRecord {
        level: LogLevel::Info,
        target: "t".into(),
        message: "hello".into(),
        file: String::new(),
        line: 0,
    }));
    rec.stop_run();
    rec.shutdown();
    let st = rec.stats();
    assert_eq!(st.kinds["keyframe"].written, 5);
    assert_eq!(st.kinds["detection"].written, 5);
    assert_eq!(st.files_opened, 1);
    assert_eq!(st.channels[topics::KEYFRAME_COLOR].messages, 5);
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let r = logs::check(&files[0]).unwrap();
    assert!(r.ok(), "{r:?}");
    assert_eq!(r.topics[topics::KEYFRAME_DEPTH], 5);
    assert_eq!(r.topics[topics::DETECTION_MASKS], 5);
    assert_eq!(r.topics[topics::CLUSTERS], 1);
    assert_eq!(r.topics[topics::VERDICTS], 1);
    assert_eq!(r.topics[topics::LOG], 1);
    assert_eq!(r.topics[topics::EVIDENCE], 1);
    assert_eq!(r.topics[topics::VLM], 1);
    assert_eq!(r.topics[topics::TF], 6, "5 keyframes + 1 pose");
    assert_eq!(r.topics["/vigil/map_points/small_items"], 1);
    assert_eq!(r.metadata, vec!["vigil.run".to_owned(), "vigil.config".to_owned()]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_crash_copy_keeps_the_flushed_chunks_and_recovers() {
    let dir = tmp_dir("crash");
    let rec = Recorder::spawn(cfg(&dir)).unwrap();
    rec.start_run(info());
    for i in 1..=4 {
        rec.try_record(keyframe(i));
    }
    // Wait for the time-bound flush, then copy the open file: what a SIGKILL leaves.
    wait_until(|| rec.stats().flushes >= 1 && rec.stats().kinds["keyframe"].written == 4);
    std::thread::sleep(Duration::from_millis(120));
    let live = rec.stats().current_file.unwrap();
    let crashed = dir.join("crashed.bin");
    std::fs::copy(&live, &crashed).unwrap();
    drop(rec);
    let r = logs::check(&crashed).unwrap();
    assert!(!r.ok());
    assert!(r.problem.as_deref().unwrap().contains("no footer"), "{r:?}");
    assert_eq!(r.topics[topics::KEYFRAME_COLOR], 4, "{r:?}");
    // Cut into the middle of the last chunk, too: the complete chunks before it survive.
    let bytes = std::fs::read(&crashed).unwrap();
    let cut = dir.join("cut.bin");
    std::fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
    let rc = logs::check(&cut).unwrap();
    assert!(rc.problem.as_deref().unwrap().contains("truncated"), "{rc:?}");
    let out = dir.join("recovered.mcap");
    let rr = logs::recover(&crashed, &out).unwrap();
    assert_eq!(rr.messages, r.messages);
    let ro = logs::check(&out).unwrap();
    assert!(ro.ok(), "{ro:?}");
    assert_eq!(ro.messages, r.messages);
    assert_eq!(ro.metadata.len(), 2);
    assert!(logs::recover(&crashed, &out).is_err(), "never overwrites");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn images_are_dropped_first_at_the_queue_bound() {
    let dir = tmp_dir("queue");
    // Disabled thread: nothing drains, so the bound is hit deterministically.
    let inner = recorder::tests_support::inner(3);
    assert!(recorder::tests_support::push(&inner, keyframe(1)));
    assert!(recorder::tests_support::push(&inner, keyframe(2)));
    assert!(recorder::tests_support::push(&inner, detection(1)));
    // Full: a status evicts the oldest image, another detection the next image.
    assert!(recorder::tests_support::push(
        &inner,
        RecordItem::Verdict(Verdict {
            cluster_id: 1,
            query: "trash".into(),
            likelihood: 0.5,
            state: ChangeState::Unverified,
            prefilter_score: None,
            prefilter: String::new(),
            decided_by: "local".into(),
            local_likelihood: None,
            vlm_votes: [0, 0],
            reason: String::new(),
            new_assessment: true,
        })
    ));
    assert!(recorder::tests_support::push(&inner, detection(2)));
    // Only data and metadata are left: an image is refused, a detection too (equal or higher).
    assert!(!recorder::tests_support::push(&inner, keyframe(3)));
    assert!(!recorder::tests_support::push(&inner, detection(3)));
    let kinds = recorder::tests_support::kinds(&inner);
    assert_eq!(kinds, vec!["detection", "verdict", "detection"]);
    let st = recorder::tests_support::stats(&inner);
    assert_eq!(st.kinds["keyframe"].dropped_queue, 3);
    assert_eq!(st.kinds["detection"].dropped_queue, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn disk_budget_stops_images_first() {
    let dir = tmp_dir("budget");
    // A previous log fills the folder up to the image limit.
    std::fs::write(dir.join("old.mcap"), vec![0u8; 2 * 1024 * 1024]).unwrap();
    let c =
        RecordConfig { dir_budget_bytes: 3 * 1024 * 1024, metadata_reserve_bytes: 1024 * 1024, ..cfg(&dir) };
    let mut rec = Recorder::spawn(c).unwrap();
    rec.start_run(info());
    rec.try_record(keyframe(1));
    rec.try_record(detection(1));
    rec.stop_run();
    rec.shutdown();
    let st = rec.stats();
    assert!(st.images_stopped && !st.all_stopped, "{st:?}");
    assert_eq!(st.channels[topics::KEYFRAME_COLOR].dropped_budget, 1);
    assert_eq!(st.channels[topics::KEYFRAME_DEPTH].dropped_budget, 1);
    assert_eq!(st.channels[topics::KEYFRAME].messages, 1);
    assert_eq!(st.channels[topics::DETECTIONS].messages, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rotation_opens_numbered_parts() {
    let dir = tmp_dir("rotate");
    let mut rec =
        Recorder::spawn(RecordConfig { max_file_bytes: 1024 * 1024, chunk_bytes: 64 * 1024, ..cfg(&dir) })
            .unwrap();
    rec.start_run(info());
    // Incompressible colour: each keyframe adds ~10 KB of JPEG + depth.
    for i in 0..400 {
        rec.try_record(keyframe(i));
        if i % 50 == 0 {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    rec.stop_run();
    rec.shutdown();
    let st = rec.stats();
    assert!(st.rotations >= 1, "{st:?}");
    let mut total = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let r = logs::check(&e.unwrap().path()).unwrap();
        assert!(r.ok(), "{r:?}");
        total += r.topics.get(topics::KEYFRAME).copied().unwrap_or(0);
    }
    assert_eq!(total, st.kinds["keyframe"].written);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn damaged_files_give_reports_never_panics() {
    let dir = tmp_dir("damage");
    let mut rec = Recorder::spawn(cfg(&dir)).unwrap();
    rec.start_run(info());
    for i in 1..=3 {
        rec.try_record(keyframe(i));
        rec.try_record(detection(i));
    }
    rec.stop_run();
    rec.shutdown();
    let file = std::fs::read_dir(&dir).unwrap().next().unwrap().unwrap().path();
    let bytes = std::fs::read(&file).unwrap();
    let whole = logs::check(&file).unwrap();
    assert!(whole.ok());
    let probe = dir.join("probe.bin");
    // Every truncation point (in steps) and some flipped bytes: a report or a typed error.
    for cut in (0..bytes.len()).step_by(61) {
        std::fs::write(&probe, &bytes[..cut]).unwrap();
        if let Ok(r) = logs::check(&probe) {
            assert!(!r.ok(), "a file cut at {cut} of {} cannot check ok", bytes.len());
            assert!(r.messages <= whole.messages);
        }
    }
    for at in (8..bytes.len()).step_by(397) {
        let mut b = bytes.clone();
        b[at] ^= 0x5A;
        std::fs::write(&probe, &b).unwrap();
        let _ = logs::check(&probe);
        let out = dir.join(format!("rec-{at}.mcap"));
        if let Ok(r) = logs::recover(&probe, &out) {
            let again = logs::check(&out).unwrap();
            assert!(again.ok() && again.messages == r.messages, "{again:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stopped_run_keeps_its_file_for_post_run_verdicts_until_finished() {
    let dir = tmp_dir("postrun");
    let mut rec = Recorder::spawn(cfg(&dir)).unwrap();
    rec.start_run(info());
    rec.try_record(keyframe(1));
    rec.stop_run();
    // After the stop: the change filter's verdict and evidence belong to the run; a frame
    // (between runs) does not.
    rec.try_record(RecordItem::Verdict(Verdict {
        cluster_id: 7,
        query: "trash".into(),
        likelihood: 0.8,
        state: ChangeState::Changed,
        prefilter_score: None,
        prefilter: String::new(),
        decided_by: "local".into(),
        local_likelihood: None,
        vlm_votes: [0, 0],
        reason: String::new(),
        new_assessment: true,
    }));
    rec.try_record(keyframe(2));
    rec.finish_run();
    // Finished: nothing more goes into the file.
    let late = RecordItem::Verdict(Verdict {
        cluster_id: 8,
        query: "trash".into(),
        likelihood: 0.1,
        state: ChangeState::Unchanged,
        prefilter_score: None,
        prefilter: String::new(),
        decided_by: "local".into(),
        local_likelihood: None,
        vlm_votes: [0, 0],
        reason: String::new(),
        new_assessment: true,
    });
    wait_until(|| rec.stats().files_finished >= 1);
    rec.try_record(late);
    rec.shutdown();
    let st = rec.stats();
    assert_eq!(st.kinds["keyframe"].written, 1);
    assert_eq!(st.kinds["keyframe"].dropped_no_run, 1);
    assert_eq!(st.kinds["verdict"].written, 1);
    assert_eq!(st.kinds["verdict"].dropped_no_run, 1);
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let r = logs::check(&files[0]).unwrap();
    assert!(r.ok(), "{r:?}");
    assert_eq!(r.topics[topics::VERDICTS], 1);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stopped_run_file_is_finished_after_the_grace_period() {
    let dir = tmp_dir("grace");
    let mut rec = Recorder::spawn(RecordConfig { post_run_grace_s: 0.2, ..cfg(&dir) }).unwrap();
    rec.start_run(info());
    rec.try_record(keyframe(1));
    rec.stop_run();
    wait_until(|| rec.stats().files_finished >= 1);
    rec.shutdown();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn masks_are_recorded_with_what_fusion_discards_as_zero_and_depth_losslessly() {
    use foxglove::messages as fg;
    use prost::Message as _;
    let mut enc = channels::ChannelEncoder::new(90, 1).with_mask_floor(127);
    let RecordItem::Detection(mut d) = detection(3) else { unreachable!() };
    d.masks = (0..16 * 12 * 2).map(|i| (i * 7 % 256) as u8).collect();
    let out = enc.encode(&RecordItem::Detection(d.clone()), 0).unwrap();
    let meta: serde_json::Value = serde_json::from_slice(&out[0].data).unwrap();
    assert_eq!(meta["mask_floor"], 127);
    // Counted on the masks as received.
    let above: u64 = d.masks.iter().filter(|&&v| v > 127).count() as u64;
    assert_eq!(
        meta["pixels_above_half"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).sum::<u64>(),
        above
    );
    let img = fg::RawImage::decode(out[1].data.as_slice()).unwrap();
    let want: Vec<u8> = d.masks.iter().map(|&v| if v <= 127 { 0 } else { v }).collect();
    assert_eq!(img.data.as_ref(), want.as_slice(), "kept pixels exact, discarded ones 0");
    // raw_masks: as received.
    let out = channels::ChannelEncoder::new(90, 1).encode(&RecordItem::Detection(d.clone()), 0).unwrap();
    assert_eq!(fg::RawImage::decode(out[1].data.as_slice()).unwrap().data.as_ref(), d.masks.as_slice());

    // Depth: a 16-bit PNG that decodes to the keyframe's units exactly, the same bytes the
    // archive writes (encoded once).
    let RecordItem::Keyframe(k) = keyframe(5) else { unreachable!() };
    let out = enc.encode(&RecordItem::Keyframe(k.clone()), 0).unwrap();
    let depth = out.iter().find(|e| e.topic == topics::KEYFRAME_DEPTH).unwrap();
    assert_eq!(depth.schema, channels::SchemaKind::CompressedImage);
    let png = fg::CompressedImage::decode(depth.data.as_slice()).unwrap();
    assert_eq!(png.format, "png");
    assert_eq!(crate::codec::decode_png16(&png.data).unwrap(), k.geometry.depth);
    assert_eq!(png.data.as_ref(), &*k.geometry.encoded.png16(&k.geometry.depth).unwrap());
}
