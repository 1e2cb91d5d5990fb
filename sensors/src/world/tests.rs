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

fn frame_from(w: &World, pose: &WorldFromCamera, i: u64) -> Frame {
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
        let (h, t) = (meta.world_from_camera.translation_m(), truth.translation_m());
        let d = (0..3).map(|k| (h[k] - t[k]).powi(2)).sum::<f64>().sqrt();
        assert!(d > 0.0 && d < 0.06, "frame {i}: header {d} m off");
        let dot: f64 =
            meta.world_from_camera.quat_xyzw().iter().zip(truth.quat_xyzw()).map(|(a, b)| a * b).sum();
        assert!(2.0 * dot.abs().min(1.0).acos() < 0.012);
    }
    // Robot and handheld heights.
    for (path, lo, hi) in [(PathKind::Robot, 0.89, 0.91), (PathKind::Handheld, 1.47, 1.53)] {
        let w =
            World::new(&WorldConfig { path, ..cfg(Environment::Office, RunSpec::Baseline, 16, 12) }).unwrap();
        for i in (0..w.lap_len()).step_by(37) {
            let z = w.true_pose(i).translation_m()[2];
            assert!((lo..=hi).contains(&z), "{path}: {z}");
        }
    }
}

const ROUTES: [Route; 6] = [
    Route::Baseline,
    Route::Offset { mm: 400 },
    Route::Offset { mm: 800 },
    Route::Reversed,
    Route::Brisk,
    Route::Handheld,
];

#[test]
fn cameras_stay_in_the_room_and_out_of_the_furniture() {
    for env in Environment::ALL {
        for path in [PathKind::Robot, PathKind::Handheld] {
            for route in ROUTES {
                let c = WorldConfig { path, route: Some(route), ..cfg(env, RunSpec::Change(3), 16, 12) };
                let w = World::new(&c).unwrap();
                let room = w.room_m();
                for i in (0..w.lap_len()).step_by(5) {
                    let p = w.true_pose(i).translation_m();
                    let ok = (0..3).all(|a| p[a] > 0.25 && p[a] < room[a] - 0.25);
                    assert!(ok, "{env} {path} {route} {i}: {p:?}");
                    for part in w.renderer.parts() {
                        let (lo, hi) = part.aabb();
                        let inside =
                            (0..3).all(|a| (p[a] as f32) > lo[a] - 0.05 && (p[a] as f32) < hi[a] + 0.05);
                        assert!(
                            !inside,
                            "{env} {path} {route} frame {i}: camera {p:?} inside {}",
                            part.object
                        );
                    }
                }
            }
        }
    }
}

/// Where the camera holds still (looking at something), in the order of the lap.
fn hold_positions(w: &World) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::new();
    let mut prev = w.true_pose(0);
    let mut held = false;
    for i in 1..=w.lap_len() {
        let p = w.true_pose(i);
        let still = p == prev;
        if still && !held {
            out.push([p.translation_m()[0], p.translation_m()[1]]);
        }
        held = still;
        prev = p;
    }
    out
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[test]
fn offset_route_holds_are_the_set_distance_from_the_baselines() {
    for env in Environment::ALL {
        let base = World::new(&cfg(env, RunSpec::Baseline, 16, 12)).unwrap();
        let b = hold_positions(&base);
        assert_eq!(b.len(), base.route_stops().stops.len(), "{env}: one hold per stop");
        for mm in [200, 400, 600, 800] {
            let d = f64::from(mm) / 1000.0;
            let c = WorldConfig { route: Some(Route::Offset { mm }), ..cfg(env, RunSpec::Change(1), 16, 12) };
            let w = World::new(&c).unwrap();
            let o = hold_positions(&w);
            assert_eq!(o.len(), b.len(), "{env} {mm}");
            let offsets = &w.route_stops().offsets_m;
            for ((h, hb), m) in o.iter().zip(&b).zip(offsets) {
                let got = dist(*h, *hb);
                // What the route says it did is what the camera does, and never more than set.
                assert!((got - f64::from(m.abs())).abs() < 1e-4, "{env} {mm}: {got} vs {m}");
                assert!(got <= d + 1e-4, "{env} {mm}: {got}");
            }
            // Furniture clamps some stops (the presentation table and chairs, the home's
            // coffee table: the routes already pass them at ~0.22 m), but the route as a whole
            // is well off the baseline's: on average at least half the set distance, or 0.175 m
            // for the larger ones; up to the default 0.4 m some stop gets all of it, and at the
            // default a quarter of the stops at least three quarters of it.
            let mean = offsets.iter().map(|m| f64::from(m.abs())).sum::<f64>() / offsets.len() as f64;
            assert!(mean >= 0.5 * d.min(0.35) - 1e-6, "{env} {mm}: mean {mean}, {offsets:?}");
            if mm <= 400 {
                assert!(
                    offsets.iter().any(|m| (f64::from(m.abs()) - d).abs() < 1e-4),
                    "{env} {mm}: {offsets:?}"
                );
            }
            if mm == 400 {
                let most = offsets.iter().filter(|m| f64::from(m.abs()) >= 0.75 * d - 1e-6).count();
                assert!(4 * most >= offsets.len(), "{env}: {offsets:?}");
            }
            assert!(offsets.iter().any(|m| m.abs() >= 0.15), "{env} {mm}: {offsets:?}");
        }
    }
}

#[test]
fn reversed_route_visits_the_stops_in_reverse_order() {
    for env in Environment::ALL {
        let b = hold_positions(&World::new(&cfg(env, RunSpec::Baseline, 16, 12)).unwrap());
        let c = WorldConfig { route: Some(Route::Reversed), ..cfg(env, RunSpec::Change(2), 16, 12) };
        let r = hold_positions(&World::new(&c).unwrap());
        let mut want = vec![b[0]];
        want.extend(b[1..].iter().rev());
        assert_eq!(r.len(), want.len());
        for (got, want) in r.iter().zip(&want) {
            assert!(dist(*got, *want) < 1e-6, "{env}: {got:?} vs {want:?}");
        }
    }
}

#[test]
fn change_runs_default_to_another_route_than_the_baseline() {
    for env in Environment::ALL {
        let base = World::new(&cfg(env, RunSpec::Baseline, 16, 12)).unwrap();
        let b = hold_positions(&base);
        let explicit = WorldConfig { route: Some(Route::Baseline), ..cfg(env, RunSpec::Change(1), 16, 12) };
        assert_eq!(hold_positions(&World::new(&explicit).unwrap()), b, "{env}");
        for n in 1..=3 {
            let w = World::new(&cfg(env, RunSpec::Change(n), 16, 12)).unwrap();
            assert_ne!(w.config().route(), Route::Baseline);
            let h = hold_positions(&w);
            assert_ne!(h, b, "{env} change{n} retraces its baseline");
        }
        // Brisk (change3) is faster: a shorter lap for the same loop.
        let brisk = World::new(&cfg(env, RunSpec::Change(3), 16, 12)).unwrap();
        assert!(brisk.lap_len() < base.lap_len(), "{env}");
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
    // Walkers move from frame to frame; people sitting at a desk barely do.
    let walkers: Vec<u16> = w
        .people
        .iter()
        .filter(|(p, _)| matches!(p.activity, people::Activity::Walking { .. }))
        .map(|(_, id)| *id)
        .collect();
    assert!(!walkers.is_empty());
    let people = walkers;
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

#[test]
fn stereo_depth_has_a_left_band_flying_pixels_at_edges_only_and_holes_on_screens() {
    let (w, h) = (160usize, 120usize);
    let c =
        WorldConfig { depth: DepthSensor::Stereo, ..cfg(Environment::Office, RunSpec::Baseline, 160, 120) };
    let world = World::new(&c).unwrap();
    assert_eq!(world.renderer_depth_range(), (0.3, 6.0));
    let m = world.renderer.stereo_model();
    let fx = world.intrinsics().fx_px as f32;
    let band = m.invalid_band_px(fx);
    assert_eq!(band, 22);
    // Looking north at the middle desk's monitor from the corridor.
    let pose = camera_pose([2.7, 1.0, 1.0], std::f64::consts::FRAC_PI_2, 0.1, 0.0);
    let f = frame_from(&world, &pose, 4);
    let truth: Vec<f32> =
        (0..w * h).map(|i| world.cast_pixel(&pose, (i % w) as f64, (i / w) as f64, 4).t).collect();
    let (mut flying, mut screen, mut screen_holes, mut wall, mut wall_holes) = (0, 0, 0, 0, 0);
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let d = f64::from(f.depth[i]) / 1000.0;
            if u < band {
                assert_eq!(d, 0.0, "({u}, {v}) in the invalid band");
                continue;
            }
            let class = world.objects().get(f.ids[i]).map(|o| o.class);
            if class == Some(ObjectClass::Monitor) {
                screen += 1;
                screen_holes += usize::from(d == 0.0);
            }
            if f.ids[i] == 4 {
                wall += 1;
                wall_holes += usize::from(d == 0.0);
            }
            let t = truth[i];
            if d == 0.0 || !(m.min_m..=m.max_m).contains(&t) {
                continue;
            }
            if (d - f64::from(t)).abs() > f64::from(4.5 * m.sigma_z_m(fx, t)) + 0.002 {
                flying += 1;
                // Only where the true disparity jumps within the matching window.
                let disp = |z: f32| fx * m.baseline_m / z;
                let (mut lo, mut hi) = (f32::MAX, f32::MIN);
                for y in v.saturating_sub(1)..=(v + 1).min(h - 1) {
                    for x in u.saturating_sub(2)..=(u + 2).min(w - 1) {
                        lo = lo.min(disp(truth[y * w + x]));
                        hi = hi.max(disp(truth[y * w + x]));
                    }
                }
                assert!(hi - lo > m.edge_jump_px, "({u}, {v}): {d} m vs {t} m, window disparity {lo}..{hi}");
            }
        }
    }
    assert!(flying > 10, "flying pixels at the desk's and monitor's edges: {flying}");
    assert!(screen > 50 && screen_holes * 2 > screen, "screen holes {screen_holes} of {screen}");
    assert!(wall > 50 && wall_holes * 10 < wall, "wall holes {wall_holes} of {wall}");
    // The Kinect-like model has no band and no holes on the wall.
    let kinect = World::new(&cfg(Environment::Office, RunSpec::Baseline, 160, 120)).unwrap();
    let k = frame_from(&kinect, &pose, 4);
    assert!((0..h).all(|v| k.depth[v * w + 5] != 0 || k.ids[v * w + 5] != 4));
    assert_eq!(k.ids, f.ids);
}

/// Floor points of a frame (id 5 = the floor face) with their world position.
fn floor_points(w: &World, i: u64, step: usize) -> Vec<[f64; 3]> {
    let f = frame(w, i);
    let (wd, ht) = (w.config().width_px as usize, w.config().height_px as usize);
    let k = w.intrinsics();
    let pose = w.true_pose(i);
    let mut out = Vec::new();
    for v in (0..ht).step_by(step) {
        for u in (0..wd).step_by(step) {
            let hit = w.cast_pixel(&pose, u as f64, v as f64, i);
            if f.ids[v * wd + u] == 5 && hit.id == 5 {
                let z = f64::from(hit.t);
                out.push(pose.to_world(&[
                    z * (u as f64 - k.cx_px) / k.fx_px,
                    z * (v as f64 - k.cy_px) / k.fy_px,
                    z,
                ]));
            }
        }
    }
    out
}

#[test]
fn shadow_maps_agree_with_rays_cast_to_every_lamp() {
    // Home: a sofa, a coffee table and clutter on the floor under two lamps.
    let c = WorldConfig { light: LightModel::Field, ..cfg(Environment::Home, RunSpec::Baseline, 160, 120) };
    let w = World::new(&c).unwrap();
    assert!(w.has_shadows());
    let (mut agree, mut total, mut shadowed) = (0usize, 0usize, 0usize);
    for i in (0..w.lap_len()).step_by(97) {
        for p in floor_points(&w, i, 4) {
            for (lamp, lit) in w.lamp_visibility(p, [0.0, 0.0, 1.0]) {
                if lit > 0.0 && lit < 1.0 {
                    continue; // a shadow's soft edge
                }
                // Brute force: does anything lie between the lamp and the floor point?
                let d = [p[0] - lamp[0], p[1] - lamp[1], p[2] - lamp[2]];
                let hit = w.cast_ray(lamp, d);
                let blocked =
                    f64::from(hit.t) < 1.0 - 0.02 / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                total += 1;
                shadowed += usize::from(blocked);
                agree += usize::from(blocked == (lit == 0.0));
            }
        }
    }
    assert!(total > 1000, "{total} floor samples");
    assert!(shadowed * 50 > total, "only {shadowed} of {total} floor samples in shadow: no test");
    assert!(agree as f64 >= 0.97 * total as f64, "shadow maps agree with rays on {agree} of {total}");
    // Flat light: every lamp reaches every floor point.
    let flat = World::new(&cfg(Environment::Home, RunSpec::Baseline, 160, 120)).unwrap();
    assert!(!flat.has_shadows());
    assert!(flat.lamp_visibility([1.0, 1.0, 0.0], [0.0, 0.0, 1.0]).iter().all(|(_, v)| *v == 1.0));
}

#[test]
fn field_light_darkens_shadows_varies_exposure_and_adds_noise_but_moves_nothing() {
    let (wd, ht) = (160u32, 120u32);
    let flat_cfg = cfg(Environment::Home, RunSpec::Change(1), wd, ht);
    let field_cfg = WorldConfig { light: LightModel::Field, ..flat_cfg };
    let (flat, field) = (World::new(&flat_cfg).unwrap(), World::new(&field_cfg).unwrap());
    let i = 300;
    let (a, b) = (frame(&flat, i), frame(&field, i));
    assert_eq!(a.ids, b.ids, "light moves nothing");
    assert_eq!(a.depth, b.depth, "nor the depth");
    assert_ne!(a.color, b.color);
    // The same frame twice: identical (noise is a function of frame and pixel).
    assert_eq!(frame(&field, i).color, b.color);
    // Exposure differs between runs of the field model; the baseline keeps gain 1.
    let base = World::new(&WorldConfig { run: RunSpec::Baseline, ..field_cfg }).unwrap();
    assert_eq!(base.camera().map(|c| c.gain), Some(1.0));
    assert_ne!(field.camera().map(|c| c.gain), Some(1.0));
    assert!(flat.camera().is_none());
    // Noise: neighbouring pixels of one flat wall differ more under the field model.
    let rough = |f: &Frame| {
        let mut s = 0u64;
        for (j, id) in f.ids.iter().enumerate().skip(1) {
            if *id == f.ids[j - 1] {
                s += u64::from(f.color[3 * j].abs_diff(f.color[3 * j - 3]));
            }
        }
        s
    };
    assert!(rough(&b) > rough(&a) + rough(&a) / 2, "field {} vs flat {}", rough(&b), rough(&a));
}

#[test]
fn a_lighting_only_run_keeps_the_baselines_objects_under_its_own_light() {
    let c = cfg(Environment::Office, RunSpec::Change(2), 64, 48);
    let still = World::new(&WorldConfig { lighting_only: true, light: LightModel::Field, ..c }).unwrap();
    let changed = World::new(&c).unwrap();
    let base = World::new(&cfg(Environment::Office, RunSpec::Baseline, 64, 48)).unwrap();
    let movable = |w: &World| {
        w.objects()
            .objects
            .iter()
            .filter(|o| o.class != ObjectClass::Person)
            .map(|o| (o.name.clone(), o.change))
            .collect::<Vec<_>>()
    };
    assert_eq!(movable(&still), movable(&base), "nothing added, removed or moved");
    assert!(movable(&still).iter().all(|(_, k)| *k == ChangeKind::Unchanged));
    assert_ne!(movable(&changed), movable(&base));
    assert_eq!(still.lighting(), changed.lighting(), "the change run's light");
    assert_ne!(still.lighting(), base.lighting());
    assert_eq!(still.route_stops().stops.len(), changed.route_stops().stops.len(), "and its route");
    let bad = WorldConfig { lighting_only: true, ..cfg(Environment::Office, RunSpec::Baseline, 64, 48) };
    assert!(matches!(World::new(&bad), Err(SourceError::InvalidConfig(_))));
}
