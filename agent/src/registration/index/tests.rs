//! Unit tests of the keyframe index: relocalising known views of a synthetic textured wall,
//! rejecting uncertain poses, and typed errors for bad input.

use super::*;
use ipc_types::geometry::{Intrinsics, angle_between, exp_so3, rigid};
use ipc_types::rng;

const W: u32 = 320;
const H: u32 = 240;

fn k() -> Intrinsics {
    Intrinsics { fx_px: 262.5, fy_px: 262.5, cx_px: 159.5, cy_px: 119.5 }
}

/// Gray value of the textured wall `z = 2` at world `(x, y)`: 4 cm cells of hashed gray.
fn wall(x: f64, y: f64, seed: u64) -> f64 {
    let (cx, cy) = ((x / 0.04).floor() as i64, (y / 0.04).floor() as i64);
    let mut s = seed ^ (cx as u64).wrapping_mul(0x9e37_79b9) ^ (cy as u64).wrapping_mul(0x85eb_ca6b);
    let v = (rng::step(&mut s) % 200) as f64 + 30.0;
    v + 20.0 * (x * 7.0).sin() * (y * 5.0).cos()
}

/// RGB + depth of the wall seen from `pose` (2×2 supersampled colour, z-depth in mm).
fn view(pose: &WorldFromCamera, seed: u64) -> Rgbd {
    let wfc = pose.to_rigid();
    let k = k();
    let mut rgb = Vec::with_capacity((W * H * 3) as usize);
    let mut depth = Vec::with_capacity((W * H) as usize);
    for v in 0..H {
        for u in 0..W {
            let mut acc = 0.0;
            let mut z_px = 0.0;
            for (du, dv) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25), (0.0, 0.0)] {
                let d = Vector3::new(
                    (f64::from(u) + du - k.cx_px) / k.fx_px,
                    (f64::from(v) + dv - k.cy_px) / k.fy_px,
                    1.0,
                );
                let dw = wfc.rotation * d;
                let t = (2.0 - wfc.translation.vector[2]) / dw[2];
                let p = wfc.translation.vector + dw * t;
                if (du, dv) == (0.0, 0.0) {
                    z_px = t;
                } else {
                    acc += wall(p[0], p[1], seed) / 4.0;
                }
            }
            let g = acc.clamp(0.0, 255.0) as u8;
            rgb.extend_from_slice(&[g, g, g]);
            depth.push((z_px * 1000.0).round() as u16);
        }
    }
    (ColorImage::from_raw(W, H, rgb).unwrap(), DepthImage::from_raw(W, H, depth).unwrap())
}

fn pose_at(x: f64, y: f64, yaw: f64) -> WorldFromCamera {
    WorldFromCamera::from_rigid(&rigid(exp_so3(&Vector3::new(0.0, yaw, 0.0)), Vector3::new(x, y, 0.0)))
}

fn frame(img: &Rgbd, depth: bool) -> FrameImage<'_> {
    FrameImage {
        camera: PinholeCamera { intrinsics: k(), width_px: W, height_px: H },
        color: &img.0,
        depth: depth.then_some(&img.1),
        depth_m_per_unit: 0.001,
    }
}

fn small_cfg(mode: Mode) -> RegistrationConfig {
    RegistrationConfig {
        mode,
        orb: features::OrbConfig { max_features: 500, ..features::OrbConfig::default() },
        vocabulary: vocab::VocabularyConfig { levels: 3, ..vocab::VocabularyConfig::default() },
        ..RegistrationConfig::default()
    }
}

/// An RGB8 image and its depth in millimetres.
type Rgbd = (ColorImage, DepthImage);

/// Six keyframes of the wall along x, 12 cm apart: images and poses.
fn wall_keyframes() -> (Vec<Rgbd>, Vec<WorldFromCamera>) {
    let poses: Vec<WorldFromCamera> = (0..6).map(|i| pose_at(-0.3 + 0.12 * f64::from(i), 0.0, 0.0)).collect();
    (poses.iter().map(|p| view(p, 5)).collect(), poses)
}

#[test]
fn relocalises_a_known_view_of_a_textured_wall() {
    let (imgs, poses) = wall_keyframes();
    let kfs: Vec<(FrameImage<'_>, WorldFromCamera)> =
        imgs.iter().zip(&poses).map(|(i, p)| (frame(i, true), *p)).collect();
    for mode in [Mode::Shortlist, Mode::Naive] {
        let index = RegistrationIndex::build(&kfs, &small_cfg(mode)).unwrap();
        assert_eq!(index.len(), 6);
        let truth = pose_at(0.05, 0.04, 0.05);
        let q = view(&truth, 5);
        for with_depth in [true, false] {
            let e = index.relocalise(&frame(&q, with_depth)).unwrap();
            let (est, tr) = (e.world_from_camera.to_rigid(), truth.to_rigid());
            let d = (est.translation.vector - tr.translation.vector).norm();
            let a = angle_between(&est, &tr).to_degrees();
            assert!(d < 0.01 && a < 0.5, "{mode:?} depth {with_depth}: {d} m, {a} deg");
            assert!(e.inliers >= 30);
            assert_eq!(e.depth_agreement.is_some(), with_depth);
        }
        // A different wall: no pose, a reason.
        let other = view(&truth, 77);
        let f = index.relocalise(&frame(&other, true)).unwrap_err();
        assert!(!matches!(f.reason, FailureReason::BadInput(_)), "{f}");
        assert_eq!(index.stats().accepted.load(Ordering::Relaxed), 2);
        assert_eq!(index.stats().failed.load(Ordering::Relaxed), 1);
    }
}

#[test]
fn an_uncertain_pose_is_rejected_with_its_candidate() {
    let (imgs, poses) = wall_keyframes();
    let kfs: Vec<(FrameImage<'_>, WorldFromCamera)> =
        imgs.iter().zip(&poses).map(|(i, p)| (frame(i, true), *p)).collect();
    let truth = pose_at(0.05, 0.04, 0.05);
    let q = view(&truth, 5);
    let ok = RegistrationIndex::build(&kfs, &small_cfg(Mode::Shortlist)).unwrap();
    let e = ok.relocalise(&frame(&q, true)).unwrap();
    assert!(e.position_sigma_m > 0.0 && e.position_sigma_m <= 0.025, "{}", e.position_sigma_m);
    // The same pose faces limits below its own uncertainty: rejected, the candidate kept.
    let strict =
        RegistrationConfig { max_position_sigma_m: e.position_sigma_m / 2.0, ..small_cfg(Mode::Shortlist) };
    let index = RegistrationIndex::build(&kfs, &strict).unwrap();
    let f = index.relocalise(&frame(&q, true)).unwrap_err();
    assert!(matches!(f.reason, FailureReason::Uncertain { .. }), "{f}");
    assert!(f.candidate.is_some());
    assert_eq!(index.stats().rejected_by_sanity.load(Ordering::Relaxed), 1);
}

#[test]
fn bad_input_is_a_typed_error() {
    let p = pose_at(0.0, 0.0, 0.0);
    let img = view(&p, 5);
    let cfg = small_cfg(Mode::Shortlist);
    assert!(matches!(RegistrationIndex::build(&[], &cfg), Err(IndexError::Empty)));
    assert!(matches!(
        RegistrationIndex::build(&[(frame(&img, false), p)], &cfg),
        Err(IndexError::NoDepth(0))
    ));
    let bad_pose = WorldFromCamera::from_parts([0.0; 3], [0.0, 0.0, 0.0, 2.0]);
    assert!(matches!(
        RegistrationIndex::build(&[(frame(&img, true), bad_pose)], &cfg),
        Err(IndexError::BadPose(0))
    ));
    let too_many = RegistrationConfig { max_keyframes: 1, ..cfg.clone() };
    let two = [(frame(&img, true), p), (frame(&img, true), p)];
    assert!(matches!(
        RegistrationIndex::build(&two, &too_many),
        Err(IndexError::TooMany { given: 2, max: 1 })
    ));
    let index = RegistrationIndex::build(&[(frame(&img, true), p)], &cfg).unwrap();
    let mut q = frame(&img, true);
    let small_color = ColorImage::new(10, 10);
    q.color = &small_color;
    assert!(matches!(index.relocalise(&q).unwrap_err().reason, FailureReason::BadInput(_)));
    let mut q = frame(&img, true);
    let small_depth = DepthImage::new(5, 2);
    q.depth = Some(&small_depth);
    assert!(matches!(index.relocalise(&q).unwrap_err().reason, FailureReason::BadInput(_)));
    let mut q = frame(&img, true);
    q.camera.intrinsics.fx_px = 0.0;
    assert!(matches!(index.relocalise(&q).unwrap_err().reason, FailureReason::BadInput(_)));
}
