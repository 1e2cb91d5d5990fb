//! Unit tests of the simulated detector's masks: determinism, mask sizes, recall and
//! likelihoods, look-alikes and posters, background, edge error, merges, upsampling, timing.

use super::raster::{FAR, chamfer, to_u8};
use super::*;
use crate::classes::{ChangeKind, ObjectInfo};
use ObjectClass::*;

const W: u32 = 160;
const H: u32 = 120;

fn obj(id: u16, name: &str, class: ObjectClass, depicts: Option<ObjectClass>) -> ObjectInfo {
    ObjectInfo {
        id,
        name: name.into(),
        class,
        depicts,
        centre_world_m: [0.0; 3],
        extent_m: [0.1; 3],
        yaw_rad: 0.0,
        change: ChangeKind::Unchanged,
    }
}

/// A wall (1) with a desk (2), a laptop (3) on it, a keyboard poster (4), a mug (5) and a
/// monitor (6); pixel boxes are `[x0, y0, x1, y1)` at full resolution.
fn scene() -> (Vec<u16>, ObjectTable) {
    let boxes = [
        (2, [0, 80, 160, 120]),
        (3, [60, 60, 100, 82]),
        (4, [10, 10, 50, 50]),
        (5, [120, 70, 130, 82]),
        (6, [100, 20, 140, 50]),
    ];
    let mut ids = vec![1u16; (W * H) as usize];
    for (id, [x0, y0, x1, y1]) in boxes {
        for y in y0..y1 {
            for x in x0..x1 {
                ids[(y * W + x) as usize] = id;
            }
        }
    }
    let table = ObjectTable {
        objects: vec![
            obj(1, "wall-1", Wall, None),
            obj(2, "desk-1", Desk, None),
            obj(3, "laptop-1", Laptop, None),
            obj(4, "poster-1", Poster, Some(Keyboard)),
            obj(5, "mug-1", Mug, None),
            obj(6, "monitor-1", Monitor, None),
        ],
    };
    (ids, table)
}

fn quiet() -> DetectorConfig {
    DetectorConfig { noise_blobs: 0.0, spurious_rate: 0.0, ..DetectorConfig::default() }
}

fn profiles(texts: &[&str]) -> Vec<QueryProfile> {
    texts.iter().map(|t| QueryProfile::for_text(t)).collect()
}

/// Mask values (0..=1) of the pixels showing `id`, from one mask.
fn values_of(g: &MaskGenerator, mask: &[u8], id: u16) -> Vec<f64> {
    g.mask_ids().iter().zip(mask).filter(|(i, _)| **i == id).map(|(_, v)| f64::from(*v) / 255.0).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn deterministic_per_seed_and_frame() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["electronics", "small items", "general clutter", "unicorn"]);
    let cfg = DetectorConfig::default();
    let (s1, a) = render_masks(&cfg, img, &table, &qs, 17).unwrap();
    let mut g = MaskGenerator::new(cfg.clone()).unwrap();
    let (_, other_frame) = g.generate(img, &table, &qs, 18).unwrap();
    let (s2, b) = g.generate(img, &table, &qs, 17).unwrap();
    assert_eq!((s1, &a), (s2, &b));
    assert_ne!(a, other_frame);
    let other_seed = DetectorConfig { seed: 2, ..cfg };
    assert_ne!(render_masks(&other_seed, img, &table, &qs, 17).unwrap().1, a);
    // A query's mask does not depend on its position in the set or on the other queries.
    let (_, alone) = render_masks(&DetectorConfig::default(), img, &table, &qs[1..2], 17).unwrap();
    let px = s1.pixels();
    assert_eq!(&a[px..2 * px], &alone[..]);
}

#[test]
fn mask_sizes_follow_downscale() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["trash", "dishes"]);
    for (f, w, h) in [(1, 160, 120), (2, 80, 60), (3, 53, 40), (16, 10, 7)] {
        let cfg = DetectorConfig { downscale: f, ..DetectorConfig::default() };
        let (size, out) = render_masks(&cfg, img, &table, &qs, 1).unwrap();
        assert_eq!((size.width_px, size.height_px), (w, h), "downscale {f}");
        assert_eq!(out.len(), w as usize * h as usize * 2);
    }
    let cfg = DetectorConfig { downscale: 2, segment_downscale: 3, ..DetectorConfig::default() };
    let (size, out) = render_masks(&cfg, img, &table, &qs, 1).unwrap();
    assert_eq!((size.width_px, size.height_px, out.len()), (80, 60, 80 * 60 * 2));
    assert_eq!(mask_size(640, 480, 2), MaskSize { width_px: 320, height_px: 240 });
    assert_eq!(mask_size(3, 3, 8), MaskSize { width_px: 1, height_px: 1 });
    let mut g = MaskGenerator::new(DetectorConfig::default()).unwrap();
    assert!(matches!(
        g.generate_into(img, &table, &qs, 1, &mut [0u8; 10]),
        Err(MaskError::OutputSize { want: 9600, .. })
    ));
    let short = IdImage { ids: &ids[..10], width_px: W, height_px: H };
    assert!(matches!(g.generate(short, &table, &qs, 1), Err(MaskError::IdImageSize { .. })));
    let empty = IdImage { ids: &[], width_px: 0, height_px: 0 };
    assert!(matches!(g.generate(empty, &table, &qs, 1), Err(MaskError::IdImageSize { .. })));
    assert!(MaskGenerator::new(DetectorConfig { downscale: 0, ..DetectorConfig::default() }).is_err());
}

#[test]
fn recall_below_one_and_realistic_true_likelihoods() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["electronics"]);
    let mut g = MaskGenerator::new(quiet()).unwrap();
    let frames = 400;
    let (mut found, mut partial, mut bled, mut medians) = (0, 0, 0, Vec::new());
    for frame in 0..frames {
        let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
        let v = values_of(&g, &m, 3);
        let lit = v.iter().filter(|x| **x > 0.5).count();
        if v.iter().any(|x| *x > 0.3) {
            found += 1;
            medians.push(median(v.iter().copied().filter(|x| *x > 0.3).collect()));
            if (lit as f64) < 0.7 * v.len() as f64 {
                partial += 1;
            }
            // Bleeding: the desk/wall right next to the laptop lights up.
            if values_of(&g, &m, 2).iter().chain(values_of(&g, &m, 1).iter()).any(|x| *x > 0.3) {
                bled += 1;
            }
        }
        // The mug is not electronics.
        assert!(values_of(&g, &m, 5).iter().all(|x| *x < 0.25), "frame {frame}");
    }
    let recall = found as f64 / frames as f64;
    assert!((0.6..0.97).contains(&recall), "recall {recall}");
    assert!(partial > found / 10 && partial < found / 2, "partial {partial} of {found}");
    assert!(bled > found / 3, "bled {bled} of {found}");
    let typical = medians.iter().filter(|m| (0.6..=0.97).contains(*m)).count();
    assert!(typical as f64 > 0.85 * medians.len() as f64, "{typical} of {}", medians.len());
    let spread =
        medians.iter().copied().fold(f64::MIN, f64::max) - medians.iter().copied().fold(f64::MAX, f64::min);
    assert!(spread > 0.15, "likelihoods vary between frames ({spread})");
}

#[test]
fn keyboard_poster_and_monitor_fool_electronics() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["electronics", "dishes"]);
    let mut g = MaskGenerator::new(quiet()).unwrap();
    let frames = 300;
    let (mut poster_hits, mut monitor_hits, mut monitor_above) = (0, 0, 0);
    let mut poster_cover = Vec::new();
    for frame in 0..frames {
        let (size, m) = g.generate(img, &table, &qs, frame).unwrap();
        let (e, d) = m.split_at(size.pixels());
        let poster = values_of(&g, e, 4);
        let lit = poster.iter().filter(|x| **x > 0.5).count();
        if lit > 0 {
            poster_hits += 1;
            poster_cover.push(lit as f64 / poster.len() as f64);
        }
        let monitor = values_of(&g, e, 6);
        if monitor.iter().any(|x| *x > 0.3) {
            monitor_hits += 1;
            if median(monitor.iter().copied().filter(|x| *x > 0.3).collect()) > 0.5 {
                monitor_above += 1;
            }
        }
        // A keyboard picture is not a dish.
        assert!(values_of(&g, d, 4).iter().all(|x| *x < 0.25));
    }
    assert!(poster_hits > frames / 5 && poster_hits < frames * 9 / 10, "poster {poster_hits}");
    // Only the picture part of the poster fires.
    assert!(median(poster_cover) < 0.75);
    assert!(monitor_hits > frames / 4 && monitor_hits < frames * 3 / 4, "monitor {monitor_hits}");
    assert!(monitor_above as f64 > 0.6 * monitor_hits as f64, "{monitor_above} of {monitor_hits}");
}

#[test]
fn unknown_query_is_background_and_noise_only() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["unicorn"]);
    let (_, m) = render_masks(&quiet(), img, &table, &qs, 5).unwrap();
    assert!(m.iter().all(|v| *v <= to_u8(0.2)), "max {:?}", m.iter().max());
    let mut g = MaskGenerator::new(DetectorConfig::default()).unwrap();
    let (mut above, mut total, mut frames_with_blobs) = (0usize, 0usize, 0);
    for frame in 0..100 {
        let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
        let n = m.iter().filter(|v| **v > 127).count();
        above += n;
        total += m.len();
        frames_with_blobs += usize::from(n > 0);
    }
    let frac = above as f64 / total as f64;
    assert!(frac < 0.02, "{frac}");
    assert!(frames_with_blobs > 20, "some blobs cross the threshold ({frames_with_blobs})");
}

#[test]
fn background_mostly_low_for_paper_queries() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["small items", "electronics", "trash", "clothing", "dishes", "general clutter"]);
    let mut g = MaskGenerator::new(DetectorConfig::default()).unwrap();
    let (mut high, mut total) = (0, 0);
    for frame in 0..50 {
        let (size, m) = g.generate(img, &table, &qs, frame).unwrap();
        for mask in m.chunks_exact(size.pixels()) {
            let wall = values_of(&g, mask, 1);
            high += wall.iter().filter(|v| **v > 0.5).count();
            total += wall.len();
            assert!(median(wall) < 0.15);
        }
    }
    // Blobs and bleeding reach the wall now and then, but rarely.
    let frac = high as f64 / total as f64;
    assert!(frac > 0.0 && frac < 0.03, "{frac}");
}

/// A detector that finds every laptop whole, with nothing else in its masks.
fn exact() -> DetectorConfig {
    DetectorConfig {
        downscale: 1,
        noise_blobs: 0.0,
        spurious_rate: 0.0,
        partial_prob: 0.0,
        bleed_px: 0,
        pixel_jitter: 0.0,
        background_max: 0.0,
        per_object_variation: 0.0,
        recall: crate::detector::RecallConfig { small_thing: 1.0, large_thing: 1.0, ..Default::default() },
        ..DetectorConfig::default()
    }
}

/// Lit pixels (> 0.3) around the laptop of [`scene`] (box 60..100 × 60..82, 880 pixels,
/// perimeter 124), at full resolution.
fn laptop_area(m: &[u8]) -> f64 {
    (54..88).flat_map(|y| (54..106).map(move |x| m[y * W as usize + x])).filter(|v| *v > to_u8(0.3)).count()
        as f64
}

#[test]
fn edge_error_changes_mask_area_by_about_perimeter_times_pixels() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["laptop"]);
    let (area, perimeter) = (880.0, 124.0);
    // Off (the default): every detection covers exactly the laptop.
    let mut g = MaskGenerator::new(exact()).unwrap();
    for frame in 0..40 {
        let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
        let a = laptop_area(&m);
        assert!(a == 0.0 || a == area, "frame {frame}: {a}");
    }
    for (shrink_prob, sign, lo, hi) in [(0.0, 1.0, 1.8, 2.4), (1.0, -1.0, 1.6, 2.1)] {
        let cfg = DetectorConfig { mask_edge_px: 4, mask_edge_shrink_prob: shrink_prob, ..exact() };
        let mut g = MaskGenerator::new(cfg).unwrap();
        let mut px = Vec::new();
        for frame in 0..300 {
            let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
            let a = laptop_area(&m);
            if a > 0.0 {
                px.push(sign * (a - area) / perimeter);
            }
        }
        assert!(px.len() > 200, "{} detections", px.len());
        // Whole pixels 0..=4, uniformly: about 2 on average, both ends reached (corners add
        // a little to growth and take a little from shrinkage).
        let mean = px.iter().sum::<f64>() / px.len() as f64;
        assert!((lo..hi).contains(&mean), "shrink {shrink_prob}: {mean} px");
        let (min, max) = px.iter().fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(min.abs() < 1e-9 && max > 3.4 && max < 4.4, "{min}..{max}");
    }
    // At downscale 2 the same error is half as many (mask) pixels.
    let cfg = DetectorConfig { mask_edge_px: 4, mask_edge_shrink_prob: 0.0, downscale: 2, ..exact() };
    let (size, m) = render_masks(&cfg, img, &table, &qs, 3).unwrap();
    let (mw, m) = (size.width_px as usize, &m);
    let lit = (27..44).flat_map(|y| (27..53).map(move |x| m[y * mw + x])).filter(|v| *v > to_u8(0.3)).count();
    assert!((220..=220 + 62 * 2 + 8).contains(&lit), "{lit}");
}

/// A mug (2) touching a book (3), a phone (4) apart, all on a big table (5), on a wall (1).
fn pair_scene() -> (Vec<u16>, ObjectTable) {
    let mut ids = vec![1u16; (W * H) as usize];
    for (id, [x0, y0, x1, y1]) in
        [(5, [0, 60, 160, 120]), (2, [40, 40, 60, 60]), (3, [60, 40, 90, 60]), (4, [120, 40, 132, 48])]
    {
        for y in y0..y1 {
            for x in x0..x1 {
                ids[(y * W + x) as usize] = id;
            }
        }
    }
    let table = ObjectTable {
        objects: vec![
            obj(1, "wall-1", Wall, None),
            obj(2, "mug-1", Mug, None),
            obj(3, "book-1", Book, None),
            obj(4, "phone-1", Phone, None),
            obj(5, "table-1", Table, None),
        ],
    };
    (ids, table)
}

#[test]
fn merged_detections_spill_onto_one_adjacent_object() {
    let (ids, table) = pair_scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["mug"]);
    for (merge_prob, lo, hi) in [(0.0, 0.0, 0.0), (0.3, 0.15, 0.45), (1.0, 1.0, 1.0)] {
        let mut g = MaskGenerator::new(DetectorConfig { merge_prob, ..exact() }).unwrap();
        let (mut found, mut merged) = (0, 0);
        for frame in 0..200 {
            let (_, m) = g.generate(img, &table, &qs, frame).unwrap();
            let lit = |id: u16| values_of(&g, &m, id).iter().filter(|v| **v > 0.3).count();
            if lit(2) == 0 {
                continue;
            }
            found += 1;
            let book = lit(3);
            assert!(book == 0 || book == 600, "the whole book or none: {book}");
            merged += usize::from(book > 0);
            // Not the phone (not adjacent), nor the table (much bigger), nor the wall.
            assert_eq!((lit(4), lit(5), lit(1)), (0, 0, 0), "frame {frame}");
        }
        let frac = merged as f64 / found as f64;
        assert!(found > 150 && (lo..=hi).contains(&frac), "merge {merge_prob}: {merged} of {found}");
    }
}

#[test]
fn masks_made_at_reduced_resolution_have_soft_blocky_edges() {
    let (ids, table) = scene();
    let img = IdImage { ids: &ids, width_px: W, height_px: H };
    let qs = profiles(&["laptop"]);
    let transition = |segment_downscale: u32| {
        let cfg = DetectorConfig { segment_downscale, ..exact() };
        let mut g = MaskGenerator::new(cfg).unwrap();
        let (size, m) = g.generate(img, &table, &qs, 2).unwrap();
        assert_eq!((size.width_px, size.height_px), (W, H));
        assert_eq!(g.mask_ids(), &ids[..], "statistics see the output pixels");
        let row = &m[71 * W as usize..72 * W as usize];
        let peak = f64::from(*row.iter().max().unwrap());
        let soft = row.iter().filter(|v| (0.1 * peak..0.85 * peak).contains(&f64::from(**v))).count();
        (soft, laptop_area(&m) / 880.0)
    };
    let (sharp, full) = transition(1);
    assert_eq!((sharp, full), (0, 1.0));
    let (soft, cover) = transition(4);
    assert!(soft >= 4, "{soft} soft pixels across the two edges");
    assert!((0.85..1.15).contains(&cover), "{cover}");
}

#[test]
fn chamfer_distances() {
    // A single seed in the middle of a 5x5 patch.
    let mut d = vec![FAR; 25];
    d[12] = 0;
    chamfer(&mut d, 5, 5);
    assert_eq!(d[12], 0);
    assert_eq!((d[13], d[18], d[14], d[24]), (3, 4, 6, 8));
}

/// Prints the time of 6 queries on a 640×480 frame (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn timing_640x480_six_queries() {
    let (w, h) = (640u32, 480u32);
    let mut ids = vec![1u16; (w * h) as usize];
    let mut objects = vec![obj(1, "wall", Wall, None)];
    let classes = [Laptop, Mug, Phone, Poster, Monitor, Bin, Jacket, Paper, Shelf, Book];
    for k in 0..40u16 {
        let id = k + 2;
        let class = classes[usize::from(k) % classes.len()];
        let depicts = (class == Poster).then_some(Keyboard);
        objects.push(obj(id, &format!("o{id}"), class, depicts));
        let (x0, y0) = (u32::from(k % 8) * 80 + 5, u32::from(k / 8) * 96 + 5);
        for y in y0..y0 + 40 {
            for x in x0..x0 + 50 {
                ids[(y * w + x) as usize] = id;
            }
        }
    }
    let table = ObjectTable { objects };
    let img = IdImage { ids: &ids, width_px: w, height_px: h };
    let qs = profiles(&["small items", "electronics", "trash", "clothing", "dishes", "general clutter"]);
    for downscale in [1, 2] {
        let mut g = MaskGenerator::new(DetectorConfig { downscale, ..DetectorConfig::default() }).unwrap();
        let size = g.mask_size(w, h);
        let mut out = vec![0u8; size.pixels() * qs.len()];
        let n = 50;
        let t = std::time::Instant::now();
        for frame in 0..n {
            g.generate_into(img, &table, &qs, frame, &mut out).unwrap();
        }
        println!("downscale {downscale}: {:.2} ms per frame", t.elapsed().as_secs_f64() * 1e3 / n as f64);
    }
}
