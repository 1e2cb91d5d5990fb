//! Whole-world tests: determinism, geometry against ground truth (depths of known walls, ids
//! of known objects, camera poses), the sensor model, and what change runs contain.
//! Small images keep them fast in unoptimised builds.

use super::trajectory::camera_pose;
use super::*;
use crate::classes::{ChangeKind, ObjectClass};
use crate::source::FrameSource;

fn cfg(env: Environment, run: RunSpec, w: u32, h: u32) -> WorldConfig {
    WorldConfig { env, run, width_px: w, height_px: h, seed: 11, ..WorldConfig::default() }
}

struct Frame {
    color: Vec<u8>,
    depth: Vec<u16>,
    ids: Vec<u16>,
}

fn buffers(w: &World) -> (Vec<u8>, Vec<u8>, Vec<u16>) {
    let l = w.layout();
    (vec![0; l.color_len()], vec![0; l.depth_len()], vec![0; w.config().pixels()])
}

fn unpack(c: Vec<u8>, d: Vec<u8>, ids: Vec<u16>) -> Frame {
    Frame { color: c, depth: d.chunks_exact(2).map(|p| u16::from_le_bytes([p[0], p[1]])).collect(), ids }
}

fn frame(w: &World, i: u64) -> Frame {
    let (mut c, mut d, mut ids) = buffers(w);
    w.render(i, &mut c, &mut d, &mut ids).unwrap();
    unpack(c, d, ids)
}

fn frame_from(w: &World, pose: &Pose, i: u64) -> Frame {
    let (mut c, mut d, mut ids) = buffers(w);
    w.render_from(pose, i, &mut c, &mut d, &mut ids).unwrap();
    unpack(c, d, ids)
}

fn id_of(w: &World, name: &str) -> u16 {
    w.objects().objects.iter().find(|o| o.name == name).map(|o| o.id).unwrap()
}

#[test]
fn same_config_same_bytes_any_thread_count() {
    let c = cfg(Environment::Office, RunSpec::Change(2), 64, 48);
    let a = World::new(&c).unwrap();
    let mut b = World::new(&c).unwrap();
    b.set_threads(1);
    let mut t3 = World::new(&c).unwrap();
    t3.set_threads(3);
    for i in [0, 77] {
        let (fa, fb, f3) = (frame(&a, i), frame(&b, i), frame(&t3, i));
        assert!(fa.color == fb.color && fa.depth == fb.depth && fa.ids == fb.ids, "frame {i}");
        assert!(fa.color == f3.color && fa.depth == f3.depth && fa.ids == f3.ids, "frame {i}");
    }
    assert_eq!(a.ground_truth(), b.ground_truth());
    // Another seed is another site.
    let other = World::new(&WorldConfig { seed: 12, ..c }).unwrap();
    assert_ne!(frame(&other, 0).color, frame(&a, 0).color);
    // Depth noise differs between frames from the same pose.
    let p = a.true_pose(5);
    assert_ne!(frame_from(&a, &p, 5).depth, frame_from(&a, &p, 6).depth);
}

#[test]
fn depth_of_known_walls_and_ceiling() {
    let w = World::new(&cfg(Environment::Presentation, RunSpec::Baseline, 64, 48)).unwrap();
    let room = w.room_m();
    // Above the posters, looking east at the bare wall 2 m away.
    let pose = camera_pose([2.0, 2.0, 2.5], 0.0, 0.0, 0.0);
    let f = frame_from(&w, &pose, 0);
    let centre = |f: &Frame| (24 * 64 + 32, f.depth[24 * 64 + 32]);
    let (i, d) = centre(&f);
    assert_eq!(f.ids[i], 2, "east wall");
    let want = (room[0] - 2.0) * 1000.0;
    assert!((f64::from(d) - want).abs() <= 25.0, "{d} vs {want}");
    // Averaged over the central patch the noise mostly cancels (pixel rays off-centre are
    // longer in range, not in z-depth: z stays 2 m on a fronto-parallel wall).
    let mut sum = 0.0;
    for v in 20..28 {
        for u in 28..36 {
            assert_eq!(f.ids[v * 64 + u], 2);
            sum += f64::from(f.depth[v * 64 + u]);
        }
    }
    assert!((sum / 64.0 - want).abs() < 4.0, "{}", sum / 64.0);
    // Straight up at the ceiling, 1.5 m above.
    let up = camera_pose([1.0, 1.0, 1.5], 0.0, -std::f64::consts::FRAC_PI_2, 0.0);
    let f = frame_from(&w, &up, 0);
    let (i, d) = centre(&f);
    assert_eq!(f.ids[i], 6, "ceiling");
    assert!((f64::from(d) - (room[2] - 1.5) * 1000.0).abs() <= 12.0, "{d}");
    assert_eq!(w.objects().get(6).map(|o| o.class), Some(ObjectClass::Ceiling));
}

#[test]
fn ids_of_a_known_poster_and_agreement_with_brute_force() {
    let w = World::new(&cfg(Environment::Presentation, RunSpec::Change(1), 64, 48)).unwrap();
    // The first poster hangs on the north wall at x = 0.8, 0.6 × 0.85 m from z = 0.95.
    let poster = w.objects().objects.iter().find(|o| o.class == ObjectClass::Poster).unwrap();
    assert_eq!(poster.depicts, Some(ObjectClass::Keyboard));
    let [x, y, z] = poster.centre_world_m;
    assert!((y - 3.997).abs() < 0.01 && (x - 0.8).abs() < 1e-6, "{:?}", poster.centre_world_m);
    let pose = camera_pose([x, 3.0, z], std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let f = frame_from(&w, &pose, 0);
    let i = 24 * 64 + 32;
    assert_eq!(f.ids[i], poster.id);
    assert!((f64::from(f.depth[i]) - 994.0).abs() <= 7.0, "{}", f.depth[i]);

    // Every pixel of patrol frames agrees with casting the ray against every part.
    for env in Environment::ALL {
        let w = World::new(&cfg(env, RunSpec::Change(1), 48, 36)).unwrap();
        for i in [40, w.lap_len() / 2] {
            let pose = w.true_pose(i);
            let f = frame(&w, i);
            let mut mismatched = 0;
            for v in 0..36 {
                for u in 0..48 {
                    let hit = w.cast_pixel(&pose, f64::from(u), f64::from(v), i);
                    let k = v as usize * 48 + u as usize;
                    if hit.id != f.ids[k] {
                        mismatched += 1;
                        continue;
                    }
                    let d = f.depth[k];
                    if d != 0 {
                        let sigma = 1.5 * f64::from(hit.t).powi(2);
                        assert!((f64::from(d) - f64::from(hit.t) * 1000.0).abs() <= 3.5 * sigma + 1.0);
                    }
                }
            }
            assert!(mismatched <= 36 * 48 / 200, "{env} frame {i}: {mismatched} pixels differ");
        }
    }
}

#[test]
fn sensor_model_noise_range_and_grazing() {
    let w = World::new(&cfg(Environment::Office, RunSpec::Baseline, 64, 48)).unwrap();
    // Looking east along the corridor from 0.3 m above the floor.
    let low = camera_pose([0.5, 0.8, 0.3], 0.0, 0.0, 0.0);
    let f = frame_from(&w, &low, 0);
    let at = |v: usize| (f.ids[v * 64 + 32], f.depth[v * 64 + 32]);
    // Row 33: ~10° below the horizon, the floor is met at ~80° incidence: no depth.
    assert_eq!(at(33), (5, 0));
    // Row 47: ~24° below, 66° incidence, 0.67 m away: measured.
    let (id, d) = at(47);
    assert_eq!(id, 5);
    let want = 0.3 / (23.5f64 / 52.5).atan().tan() * 1000.0;
    assert!((f64::from(d) - want).abs() < 8.0, "{d} vs {want}");
    // Too close: a wall 0.3 m ahead reads 0; beyond 6 m would too.
    let close = camera_pose([6.2, 2.2, 1.2], 0.0, 0.0, 0.0);
    let f = frame_from(&w, &close, 0);
    assert_eq!(f.ids[24 * 64 + 32], 2);
    assert_eq!(f.depth[24 * 64 + 32], 0);
    // Noise grows with range: spread on a wall at 1 m versus 5 m.
    let spread = |dist: f64| {
        let p = camera_pose([6.5 - dist, 2.2, 2.3], 0.0, 0.0, 0.0);
        let mut vals = Vec::new();
        for k in 0..8 {
            let f = frame_from(&w, &p, k);
            for v in 22..26 {
                for u in 30..34 {
                    vals.push(f64::from(f.depth[v * 64 + u]));
                }
            }
        }
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        (mean, (vals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt())
    };
    let (m1, s1) = spread(1.0);
    let (m5, s5) = spread(5.0);
    assert!((m1 - 1000.0).abs() < 2.0 && (m5 - 5000.0).abs() < 15.0, "{m1} {m5}");
    assert!(s1 < 3.0 && s5 > 15.0 && s5 < 60.0, "σ(1 m) = {s1}, σ(5 m) = {s5}");
}

#[test]
fn truth_pose_and_pose_noise() {
    let c = WorldConfig { frames: 4, pose_noise: true, ..cfg(Environment::Home, RunSpec::Change(1), 32, 24) };
    let mut src = WorldSource::new(c).unwrap();
    let l = src.layout();
    let (mut col, mut dep) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
    for i in 0..4 {
        let meta = src.next_into(&mut col, &mut dep).unwrap().unwrap();
        let truth = src.truth().unwrap().world_from_camera;
        assert_eq!(truth, src.world().true_pose(i));
        let (h, t) = (meta.world_from_camera.translation_m, truth.translation_m);
        let d = (0..3).map(|k| (h[k] - t[k]).powi(2)).sum::<f64>().sqrt();
        assert!(d > 0.0 && d < 0.06, "frame {i}: header {d} m off");
        let dot: f64 = meta.world_from_camera.quat_xyzw.iter().zip(truth.quat_xyzw).map(|(a, b)| a * b).sum();
        assert!(2.0 * dot.abs().min(1.0).acos() < 0.012);
    }
    // Robot and handheld heights.
    for (path, lo, hi) in [(PathKind::Robot, 0.89, 0.91), (PathKind::Handheld, 1.47, 1.53)] {
        let w =
            World::new(&WorldConfig { path, ..cfg(Environment::Office, RunSpec::Baseline, 16, 12) }).unwrap();
        for i in (0..w.lap_len()).step_by(37) {
            let z = w.true_pose(i).translation_m[2];
            assert!((lo..=hi).contains(&z), "{path}: {z}");
        }
    }
}

#[test]
fn cameras_stay_in_the_room_and_out_of_the_furniture() {
    for env in Environment::ALL {
        for path in [PathKind::Robot, PathKind::Handheld] {
            let w = World::new(&WorldConfig { path, ..cfg(env, RunSpec::Change(3), 16, 12) }).unwrap();
            let room = w.room_m();
            for i in (0..w.lap_len()).step_by(5) {
                let p = w.true_pose(i).translation_m;
                assert!((0..3).all(|a| p[a] > 0.25 && p[a] < room[a] - 0.25), "{env} {path} {i}: {p:?}");
                for part in w.renderer.parts() {
                    let (lo, hi) = part.aabb();
                    let inside = (0..3).all(|a| (p[a] as f32) > lo[a] - 0.05 && (p[a] as f32) < hi[a] + 0.05);
                    assert!(!inside, "{env} {path} frame {i}: camera {p:?} inside object {}", part.object);
                }
            }
        }
    }
}

#[test]
fn change_runs_in_the_table_and_removed_objects_have_no_pixels() {
    for env in Environment::ALL {
        let base = World::new(&cfg(env, RunSpec::Baseline, 16, 12)).unwrap();
        assert!(base.objects().objects.iter().all(|o| o.change == ChangeKind::Unchanged));
        for (k, o) in base.objects().objects.iter().enumerate() {
            assert_eq!(usize::from(o.id), k + 1);
        }
        for n in 1..=3 {
            let w = World::new(&cfg(env, RunSpec::Change(n), 40, 30)).unwrap();
            let t = w.ground_truth();
            assert!((3..=6).contains(&t.counts.added), "{env} change{n}: {:?}", t.counts);
            // Baseline objects keep id and name.
            for o in &base.objects().objects {
                assert_eq!(w.objects().get(o.id).map(|x| x.name.as_str()), Some(o.name.as_str()));
            }
            let removed: Vec<u16> = w
                .objects()
                .objects
                .iter()
                .filter(|o| o.change == ChangeKind::Removed)
                .map(|o| o.id)
                .collect();
            assert!(!removed.is_empty());
            for i in (0..w.lap_len()).step_by(90) {
                let f = frame(&w, i);
                assert!(f.ids.iter().all(|id| !removed.contains(id)), "{env} change{n} frame {i}");
            }
        }
    }
    let w = World::new(&cfg(Environment::Home, RunSpec::Baseline, 16, 12)).unwrap();
    assert!(id_of(&w, "sofa-1") > ROOM_FACE_IDS);
}

#[test]
fn a_person_moves_between_office_frames() {
    let w = World::new(&cfg(Environment::Office, RunSpec::Change(1), 64, 48)).unwrap();
    let people: Vec<u16> =
        w.objects().objects.iter().filter(|o| o.class == ObjectClass::Person).map(|o| o.id).collect();
    assert!(!people.is_empty());
    assert!(
        w.objects()
            .objects
            .iter()
            .filter(|o| o.class == ObjectClass::Person)
            .all(|o| o.change == ChangeKind::Transient)
    );
    let seen = |f: &Frame| f.ids.iter().filter(|id| people.contains(id)).count();
    let i = (0..w.lap_len()).step_by(15).find(|&i| seen(&frame(&w, i)) > 30).unwrap();
    // Same camera pose, a few frames later: only the people moved.
    let pose = w.true_pose(i);
    let (a, b) = (frame_from(&w, &pose, i), frame_from(&w, &pose, i + 3));
    let mask = |f: &Frame| f.ids.iter().map(|id| people.contains(id)).collect::<Vec<_>>();
    assert_ne!(mask(&a), mask(&b), "frame {i}");
}

#[test]
fn lighting_changes_between_runs_geometry_does_not() {
    let base = World::new(&cfg(Environment::Presentation, RunSpec::Baseline, 32, 24)).unwrap();
    let change = World::new(&cfg(Environment::Presentation, RunSpec::Change(2), 32, 24)).unwrap();
    let pose = camera_pose([2.0, 2.0, 2.5], 0.0, 0.0, 0.0);
    let (a, b) = (frame_from(&base, &pose, 0), frame_from(&change, &pose, 0));
    assert_eq!(a.ids, b.ids);
    assert_ne!(a.color, b.color);
    assert_ne!(base.lighting(), change.lighting());
    let posters = base.objects().objects.iter().filter(|o| o.class == ObjectClass::Poster).count();
    let depicting = base.objects().objects.iter().filter(|o| o.depicts.is_some()).count();
    assert!(posters >= 8 && depicting >= 8, "{posters} posters, {depicting} depicting");
}
