//! Pictures of the world for people: one frame's colour image, its depth in false colour and
//! its object ids in distinct colours, as PNG files.
//!
//! A reader of the README (or an engineer debugging the detector imitation) needs to *see*
//! the rooms; these are also the quickest check that a change run put its backpack where
//! the ground truth says. [`write_route_map`] draws a run's route over the baseline's, seen
//! from above; with `depth = stereo` the depth picture shows the stereo model's flying pixels,
//! holes and left band.

use std::path::{Path, PathBuf};

use super::route::Route;
use super::trajectory::camera_pose;
use super::{RunSpec, World, WorldConfig, WorldError};
use crate::rng;
use crate::source::Intrinsics;

/// Writes colour, depth (false colour) and id PNGs of frame `frame_index` of `cfg` into
/// `out_dir` (created if missing), named `<env>-<run>-<frame>-{color,depth,ids}.png`.
/// Returns the paths written.
pub fn write_snapshot(
    cfg: &WorldConfig,
    frame_index: u64,
    out_dir: &Path,
) -> Result<Vec<PathBuf>, WorldError> {
    let world = World::new(cfg)?;
    let l = world.layout();
    let (w, h) = (l.width_px, l.height_px);
    let mut color = vec![0u8; l.color_len()];
    let mut depth = vec![0u8; l.depth_len()];
    let mut ids = vec![0u16; cfg.pixels()];
    world.render(frame_index, &mut color, &mut depth, &mut ids)?;
    std::fs::create_dir_all(out_dir).map_err(|source| WorldError::Io { path: out_dir.to_owned(), source })?;
    let stem = format!("{}-{}-{frame_index:05}", cfg.env, cfg.run);
    let depth_rgb: Vec<u8> = depth
        .chunks_exact(2)
        .flat_map(|c| depth_colour(u16::from_le_bytes([c[0], c[1]]), world.renderer_depth_range()))
        .collect();
    let id_rgb: Vec<u8> = ids.iter().flat_map(|&id| id_colour(id)).collect();
    let mut out = Vec::with_capacity(3);
    for (suffix, rgb) in [("color", &color), ("depth", &depth_rgb), ("ids", &id_rgb)] {
        let path = out_dir.join(format!("{stem}-{suffix}.png"));
        write_png(&path, w, h, rgb)?;
        out.push(path);
    }
    Ok(out)
}

/// Writes `<env>-<run>-route-<route>.png` into `out_dir`: the room seen from under the ceiling,
/// the baseline run's camera path in yellow, this run's in magenta, their holds (where the
/// camera stops to look) as larger dots. Returns the path written.
pub fn write_route_map(cfg: &WorldConfig, out_dir: &Path) -> Result<PathBuf, WorldError> {
    let run = World::new(cfg)?;
    let base = World::new(&WorldConfig { run: RunSpec::Baseline, route: Some(Route::Baseline), ..*cfg })?;
    let room = run.room_m();
    let (w, h) = (f64::from(cfg.width_px), f64::from(cfg.height_px));
    let height = room[2] - 0.05;
    // The whole floor in view, with a little margin.
    let f = 0.95 * (w / room[0]).min(h / room[1]) * height;
    let k = Intrinsics { fx_px: f, fy_px: f, cx_px: (w - 1.0) / 2.0, cy_px: (h - 1.0) / 2.0 };
    let top = World::new(&WorldConfig { intrinsics: Some(k), ..*cfg })?;
    let l = top.layout();
    let (mut color, mut depth, mut ids) =
        (vec![0u8; l.color_len()], vec![0u8; l.depth_len()], vec![0u16; cfg.pixels()]);
    let o = [room[0] / 2.0, room[1] / 2.0, height];
    let pose = camera_pose(o, std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2, 0.0);
    top.render_from(&pose, 0, &mut color, &mut depth, &mut ids)?;
    // Image right is east (+x), image up is north (+y); paths drawn where they meet the floor.
    let mut dot = |x: f64, y: f64, r: i64, rgb: [u8; 3]| {
        let u = (k.cx_px + f * (x - o[0]) / height).round() as i64;
        let v = (k.cy_px - f * (y - o[1]) / height).round() as i64;
        for dv in -r..=r {
            for du in -r..=r {
                let (uu, vv) = (u + du, v + dv);
                if uu >= 0 && vv >= 0 && (uu as f64) < w && (vv as f64) < h {
                    let i = 3 * (vv as usize * cfg.width_px as usize + uu as usize);
                    color[i..i + 3].copy_from_slice(&rgb);
                }
            }
        }
    };
    for (world, rgb) in [(&base, [255, 220, 0]), (&run, [255, 0, 255])] {
        for i in (0..world.lap_len()).step_by(2) {
            let p = world.true_pose(i).translation_m();
            dot(p[0], p[1], 0, rgb);
        }
        for s in &world.route_stops().stops {
            if s.look.is_some() {
                dot(f64::from(s.at[0]), f64::from(s.at[1]), 2, rgb);
            }
        }
    }
    std::fs::create_dir_all(out_dir).map_err(|source| WorldError::Io { path: out_dir.to_owned(), source })?;
    let route = cfg.route().to_string().replace(':', "-");
    let path = out_dir.join(format!("{}-{}-route-{route}.png", cfg.env, cfg.run));
    write_png(&path, cfg.width_px, cfg.height_px, &color)?;
    Ok(path)
}

/// Writes an RGB8 image as PNG.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), WorldError> {
    let file =
        std::fs::File::create(path).map_err(|source| WorldError::Io { path: path.to_owned(), source })?;
    let png_err = |source| WorldError::Png { path: path.to_owned(), source };
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(rgb).map_err(png_err)?;
    writer.finish().map_err(png_err)
}

/// Depth in millimetres as a turbo-like false colour over `range_m`; 0 (no measurement) black.
pub fn depth_colour(mm: u16, range_m: (f32, f32)) -> [u8; 3] {
    if mm == 0 {
        return [0, 0, 0];
    }
    let t = ((f32::from(mm) * 0.001 - range_m.0) / (range_m.1 - range_m.0)).clamp(0.0, 1.0);
    // Polynomial fit of Google's Turbo colour map (Mikhailov 2019).
    let r = 0.135_721_38
        + t * (4.615_392_6 + t * (-42.660_324 + t * (132.131_08 + t * (-152.942_39 + t * 59.286_38))));
    let g = 0.091_402_61
        + t * (2.194_188_4 + t * (4.842_966_6 + t * (-14.185_033 + t * (4.277_298_6 + t * 2.829_566))));
    let b = 0.106_673_3
        + t * (12.641_946 + t * (-60.582_05 + t * (110.362_77 + t * (-89.903_11 + t * 27.348_25))));
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0) as u8)
}

/// A distinct bright colour per object id (hashed hue); 0 black.
pub fn id_colour(id: u16) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    let hsh = rng::mix64(u64::from(id));
    let hue = rng::unit_f64(hsh) as f32 * 6.0;
    let sat = 0.55 + 0.45 * rng::unit_f64(hsh >> 7) as f32;
    let val = 0.6 + 0.4 * rng::unit_f64(hsh >> 23) as f32;
    let c = val * sat;
    let x = c * (1.0 - ((hue % 2.0) - 1.0).abs());
    let (r, g, b) = match hue as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = val - c;
    [r, g, b].map(|v| ((v + m) * 255.0) as u8)
}

impl World {
    /// The depth sensor's valid range `(min, max)`, metres.
    pub fn renderer_depth_range(&self) -> (f32, f32) {
        self.renderer.depth_range_m()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Environment, RunSpec};

    #[test]
    fn writes_three_decodable_pngs() {
        let dir = std::env::temp_dir().join(format!("vigil-snapshot-{}", std::process::id()));
        let cfg = WorldConfig {
            env: Environment::Presentation,
            run: RunSpec::Change(1),
            width_px: 48,
            height_px: 36,
            ..WorldConfig::default()
        };
        let paths = write_snapshot(&cfg, 10, &dir).unwrap();
        assert_eq!(paths.len(), 3);
        for p in &paths {
            let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
            let reader = decoder.read_info().unwrap();
            let info = reader.info();
            assert_eq!((info.width, info.height), (48, 36));
        }
        assert!(paths[0].to_string_lossy().ends_with("presentation-change1-00010-color.png"));
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(depth_colour(0, (0.4, 6.0)), [0, 0, 0]);
        assert_ne!(depth_colour(500, (0.4, 6.0)), depth_colour(5000, (0.4, 6.0)));
        assert_ne!(id_colour(7), id_colour(8));
    }

    #[test]
    fn route_map_draws_both_paths() {
        let dir = std::env::temp_dir().join(format!("vigil-route-map-{}", std::process::id()));
        let cfg = WorldConfig {
            env: Environment::Home,
            run: RunSpec::Change(1),
            route: Some(Route::Offset { mm: 600 }),
            width_px: 80,
            height_px: 64,
            ..WorldConfig::default()
        };
        let p = write_route_map(&cfg, &dir).unwrap();
        assert!(p.to_string_lossy().ends_with("home-change1-route-offset-0.6.png"), "{p:?}");
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&p).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0u8; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        let count = |rgb: [u8; 3]| buf.chunks_exact(3).filter(|c| *c == rgb).count();
        assert!(count([255, 220, 0]) > 20 && count([255, 0, 255]) > 20);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
