//! Unit tests of the archive: a run written, read back through the image cache and surviving a
//! torn index line, and the disk budget deleting old patrols but never baselines.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use super::*;
use crate::keyframe::KeyframeGeometry;

fn geometry(index: u32) -> KeyframeGeometry {
    let (w, h) = (32u32, 24u32);
    KeyframeGeometry {
        keyframe_index: index,
        camera: PinholeCamera {
            intrinsics: Intrinsics { fx_px: 30.0, fy_px: 30.0, cx_px: 15.5, cy_px: 11.5 },
            width_px: w,
            height_px: h,
        },
        world_from_camera: WorldFromCamera::from_parts([index as f64, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]),
        depth_m_per_unit: 0.001,
        depth: DepthImage::from_raw(w, h, (0..w * h).map(|i| 1000 + i as u16).collect()).unwrap(),
        color: ColorImage::from_raw(w, h, (0..w * h * 3).map(|i| (i % 251) as u8).collect()).unwrap(),
        encoded: Default::default(),
    }
}

fn manifest(name: &str, kind: RunKind, started_ms: u64) -> RunManifest {
    RunManifest {
        version: ARCHIVE_VERSION,
        run_id: started_ms,
        name: name.into(),
        site: "lab".into(),
        kind,
        baseline: None,
        started_ms,
        stopped_ms: None,
        keyframes: 0,
        keyframes_lost: 0,
    }
}

#[test]
fn a_run_is_written_read_back_and_survives_a_torn_index_line() {
    let tmp = tempdir();
    let cfg = ArchiveConfig { data_dir: tmp.clone(), ..ArchiveConfig::default() };
    let w = ArchiveWriter::start(&cfg, manifest("lab-baseline-1", RunKind::Baseline, 1)).unwrap();
    for i in 0..5 {
        assert!(w.offer(Arc::new(geometry(i)), 7, 100 + u64::from(i), 0));
    }
    let m = w.finish(99).unwrap();
    assert_eq!(m.keyframes, 5);
    assert_eq!(m.stopped_ms, Some(99));
    // A crash mid-append leaves a torn line: it is skipped and counted.
    let idx = tmp.join("sites/lab/lab-baseline-1/keyframes.jsonl");
    let mut f = fs::OpenOptions::new().append(true).open(&idx).unwrap();
    f.write_all(b"{\"index\": 5, \"stre").unwrap();
    let run = ArchivedRun::open(&tmp, "lab", "lab-baseline-1").unwrap();
    assert_eq!(run.records.len(), 5);
    assert_eq!(run.bad_lines, 1);
    let img = run.load(3).unwrap();
    assert_eq!(img.depth, geometry(3).depth);
    assert_eq!(img.record.translation_m, [3.0, 0.0, 1.0]);
    assert_eq!(img.color.dimensions(), (32, 24));
    let mut cache = ImageCache::new(img.bytes() * 2);
    for i in [0, 1, 0, 2, 3] {
        cache.get(&run, i).unwrap();
    }
    assert_eq!((cache.hits, cache.misses), (1, 4));
    assert!(cache.fill().0 <= cache.fill().1);
    assert!(cache.evicted >= 2);
    assert_eq!(latest_baseline(&tmp, "lab").map(|m| m.name), Some("lab-baseline-1".to_owned()));
    assert!(latest_baseline(&tmp, "elsewhere").is_none());
    assert!(matches!(ArchivedRun::open(&tmp, "lab", "../etc"), Err(ArchiveError::BadName(_))));
    assert!(matches!(ArchivedRun::open(&tmp, "lab", "nope"), Err(ArchiveError::NotFound(_))));
    let _ = fs::remove_dir_all(&tmp);
}

#[test]
fn the_prefilter_s_depth_only_reads_skip_the_colour_and_a_whole_read_replaces_them() {
    let tmp = tempdir();
    let cfg = ArchiveConfig { data_dir: tmp.clone(), ..ArchiveConfig::default() };
    let w = ArchiveWriter::start(&cfg, manifest("lab-baseline-1", RunKind::Baseline, 1)).unwrap();
    for i in 0..3 {
        assert!(w.offer(Arc::new(geometry(i)), 7, 100 + u64::from(i), 0));
    }
    w.finish(99).unwrap();
    let run = ArchivedRun::open(&tmp, "lab", "lab-baseline-1").unwrap();
    let whole = run.load(1).unwrap();
    let depth = run.load_depth(1).unwrap();
    assert_eq!(depth.depth, whole.depth, "the same depth, pixel for pixel");
    assert_eq!(depth.record, whole.record);
    assert_eq!(depth.color.dimensions(), (0, 0), "the colour is not decoded");
    assert!(depth.bytes() < whole.bytes());
    // A JPEG that does not decode fails a whole read, not a depth-only one.
    fs::write(tmp.join("sites/lab/lab-baseline-1/kf/000002.jpg"), b"not a jpeg").unwrap();
    assert!(matches!(run.load(2), Err(ArchiveError::Codec { .. })));
    assert_eq!(run.load_depth(2).unwrap().depth, geometry(2).depth);

    let mut cache = ImageCache::new(whole.bytes() * 8);
    assert_eq!(cache.get_depth(&run, 0).unwrap().color.dimensions(), (0, 0));
    assert_eq!(cache.fill().0, depth.bytes());
    // The whole keyframe replaces its depth-only entry instead of holding the depth twice.
    assert_eq!(cache.get(&run, 0).unwrap().color.dimensions(), (32, 24));
    assert_eq!(cache.fill().0, whole.bytes());
    // A whole entry answers a depth-only lookup.
    assert_eq!(cache.get_depth(&run, 0).unwrap().color.dimensions(), (32, 24));
    assert_eq!((cache.hits, cache.misses), (1, 2));
    let _ = fs::remove_dir_all(&tmp);
}

#[test]
fn the_disk_budget_deletes_old_patrols_never_baselines() {
    let tmp = tempdir();
    let one = {
        let cfg = ArchiveConfig { data_dir: tmp.clone(), ..ArchiveConfig::default() };
        let w = ArchiveWriter::start(&cfg, manifest("lab-baseline-1", RunKind::Baseline, 1)).unwrap();
        w.offer(Arc::new(geometry(0)), 1, 1, 0);
        w.finish(2).unwrap();
        let w = ArchiveWriter::start(&cfg, manifest("lab-patrol-2", RunKind::Patrol, 3)).unwrap();
        w.offer(Arc::new(geometry(0)), 1, 1, 0);
        w.finish(4).unwrap();
        dir_bytes(&tmp.join("sites/lab/lab-patrol-2"))
    };
    // Room for what exists plus about one more keyframe: the old patrol must go.
    let used = dir_bytes(&tmp.join("sites"));
    let cfg = ArchiveConfig { data_dir: tmp.clone(), max_bytes: used + one / 2, ..ArchiveConfig::default() };
    let w = ArchiveWriter::start(&cfg, manifest("lab-patrol-3", RunKind::Patrol, 5)).unwrap();
    w.offer(Arc::new(geometry(0)), 1, 1, 0);
    let counters = w.counters().clone();
    w.finish(6).unwrap();
    assert_eq!(counters.runs_deleted.load(Ordering::Relaxed), 1);
    assert!(!tmp.join("sites/lab/lab-patrol-2").exists());
    assert!(tmp.join("sites/lab/lab-baseline-1").exists());
    // A budget smaller than the baseline alone: the finished patrol goes, the baseline stays,
    // and the keyframe is refused (counted), not written.
    let cfg = ArchiveConfig { max_bytes: 1, ..cfg };
    let w = ArchiveWriter::start(&cfg, manifest("lab-patrol-4", RunKind::Patrol, 7)).unwrap();
    w.offer(Arc::new(geometry(0)), 1, 1, 0);
    let counters = w.counters().clone();
    let m = w.finish(8).unwrap();
    assert_eq!(m.keyframes, 0);
    assert_eq!(m.keyframes_lost, 1);
    assert_eq!(counters.refused_disk_budget.load(Ordering::Relaxed), 1);
    assert!(!tmp.join("sites/lab/lab-patrol-3").exists());
    assert!(tmp.join("sites/lab/lab-baseline-1").exists());
    let _ = fs::remove_dir_all(&tmp);
}

fn tempdir() -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let p = std::env::temp_dir().join(format!(
        "vigil-archive-test-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = fs::remove_dir_all(&p);
    fs::create_dir_all(&p).unwrap();
    p
}
