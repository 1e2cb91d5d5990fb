//! Registration in-process: a change run whose odometry lives in another frame (a rigid
//! offset) is relocalised keyframe by keyframe against its baseline, and the run aligner
//! brings its poses back onto the true ones; the vocabulary survives a save/load round trip.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use agent::images::{self, ColorImage, DepthImage};
use agent::registration::{
    AlignmentStatus, FrameImage, RegistrationConfig, RegistrationIndex, RunAligner, RunAlignerConfig,
    Vocabulary,
};
use ipc_types::geometry::{Intrinsics, PinholeCamera};
use ipc_types::geometry::{Vector3, WorldFromCamera, exp_so3, rigid};
use sensors::world::{DEPTH_M_PER_UNIT, Environment, RunSpec, World, WorldConfig};

/// A rendered frame as the agent holds it: colour and depth images.
type Rgbd = (ColorImage, DepthImage);

fn render(w: &World, i: u64) -> Rgbd {
    let n = w.config().pixels();
    let (mut c, mut d, mut ids) = (vec![0u8; 3 * n], vec![0u8; 2 * n], vec![0u16; n]);
    w.render(i, &mut c, &mut d, &mut ids).unwrap();
    let (width, height) = (w.config().width_px, w.config().height_px);
    (ColorImage::from_raw(width, height, c).unwrap(), images::depth_from_le_bytes(&d, width, height).unwrap())
}

fn frame<'a>(cfg: &WorldConfig, k: Intrinsics, img: &'a Rgbd) -> FrameImage<'a> {
    FrameImage {
        camera: PinholeCamera { intrinsics: k, width_px: cfg.width_px, height_px: cfg.height_px },
        color: &img.0,
        depth: Some(&img.1),
        depth_m_per_unit: DEPTH_M_PER_UNIT,
    }
}

fn error(a: &WorldFromCamera, b: &WorldFromCamera) -> (f64, f64) {
    (a.distance2_to(b).sqrt(), a.angle_to(b).to_degrees())
}

#[test]
fn offset_run_is_relocalised_and_aligned_back() {
    let base_cfg =
        WorldConfig { env: Environment::Presentation, run: RunSpec::Baseline, ..WorldConfig::default() };
    let base = World::new(&base_cfg).unwrap();
    let si = base.intrinsics();
    let k = si;
    let kf: Vec<u64> = (0..base.frames()).step_by(8).collect();
    let imgs: Vec<Rgbd> = kf.iter().map(|&i| render(&base, i)).collect();
    let pairs: Vec<(FrameImage<'_>, WorldFromCamera)> =
        kf.iter().zip(&imgs).map(|(&i, img)| (frame(&base_cfg, k, img), base.true_pose(i))).collect();
    let cfg = RegistrationConfig::default();
    let index = RegistrationIndex::build(&pairs, &cfg).unwrap();

    // The vocabulary saved with the baseline rebuilds the same index.
    let dir = std::env::temp_dir().join(format!("vigil-registration-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("baseline.voc");
    index.vocabulary().save(&path).unwrap();
    let loaded = Vocabulary::load(&path).unwrap();
    assert_eq!(&loaded, index.vocabulary());
    let index2 = RegistrationIndex::build_with_vocabulary(&pairs, loaded, &cfg).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();

    // The change run's odometry: rotated 100° about z and shifted by metres.
    let offset =
        rigid(exp_so3(&Vector3::new(0.05, -0.03, 100f64.to_radians())), Vector3::new(3.0, -7.5, 0.4));
    // On the baseline's route: this test is about an offset *frame*; relocalising from other
    // routes is measured by the evaluation matrix (issue 17), not asserted here.
    let qcfg =
        WorldConfig { run: RunSpec::Change(2), route: Some(sensors::world::Route::Baseline), ..base_cfg };
    let q = World::new(&qcfg).unwrap();
    let mut aligner = RunAligner::new(RunAlignerConfig::default());
    let frames: Vec<u64> = (0..q.frames()).step_by(40).collect();
    let mut accepted = 0;
    for &i in &frames {
        let img = render(&q, i);
        let truth = q.true_pose(i);
        let header = truth.transformed_by(&offset);
        let r = index.relocalise(&frame(&qcfg, k, &img));
        assert_eq!(r, index2.relocalise(&frame(&qcfg, k, &img)), "frame {i}: same vocabulary, same answer");
        if let Ok(e) = r {
            let (d, a) = error(&e.world_from_camera, &truth);
            assert!(d <= 0.05 && a <= 5.0, "frame {i}: accepted a wrong pose ({d} m, {a} deg)");
            accepted += 1;
            aligner.add(&header, &e.world_from_camera);
        }
    }
    assert!(accepted * 10 >= frames.len() * 7, "{accepted} of {} relocalised", frames.len());
    let AlignmentStatus::Aligned(al) = aligner.status() else {
        panic!("not aligned: {:?}", aligner.status())
    };
    for &i in &frames {
        let truth = q.true_pose(i);
        let header = truth.transformed_by(&offset);
        let (d, a) = error(&al.apply(&header), &truth);
        assert!(d <= 0.03 && a <= 1.0, "frame {i}: aligned pose {d} m, {a} deg off");
    }
    let s = index.stats();
    assert_eq!(
        s.accepted.load(std::sync::atomic::Ordering::Relaxed) as usize
            + s.failed.load(std::sync::atomic::Ordering::Relaxed) as usize,
        frames.len()
    );
}
