//! The active-stereo depth model (RealSense D4xx-like), beside the Kinect-like one in
//! [`super::render`]: what a stereo camera makes of the true depths the caster found.
//!
//! A stereo camera measures disparity `d = f·b / z` and inverts it, so a constant disparity
//! error becomes a depth error growing with `z²`: `σ_z ≈ z² / (f·b) · σ_d`. Its matching
//! window straddles depth edges, which mixes foreground and background ("flying pixels");
//! the left imager's leftmost columns have no partner in the right image (an invalid band as
//! wide as the disparity search); dark surfaces return too little of the projector's pattern
//! and shiny ones (screens, glass) reflect it away, leaving holes. The agent has to live with
//! all four on a real robot; the Kinect-like model has none of them.
//!
//! Values ([`StereoModel::default`], D435-like at its default settings):
//! - baseline `b` = 50 mm; focal length `f` = the frame's `fx` (depth registered to colour:
//!   525 px at 640 px width, scaled with the width);
//! - disparity noise σ = 0.08 px (subpixel matching on a textured surface) and quantisation to
//!   1/32 px (5 subpixel bits), so `σ_d = √(0.08² + (1/32)²/12) ≈ 0.0805 px`:
//!   σ_z = 4.9 cm at 4 m, 1.2 cm at 2 m for 640 × 480;
//! - range 0.3–6 m; surfaces met at more than 80° from their normal read 0;
//! - invalid band: the leftmost `ceil(f·b / 0.3 m)` columns (88 px at 640) read 0;
//! - flying pixels: where the true disparities within ±2 columns and ±1 row differ by more
//!   than 1.5 px, a pixel reads, with probability 0.5, a disparity mixed 15–85 % of the way
//!   towards the other side of the edge (so its depth lies between foreground and background);
//! - holes: in 4 × 4 pixel blocks, with a per-pixel probability from the renderer: rising from
//!   0 at albedo luminance 0.1 to 0.85 at 0.04 and below, 0.75 on screens and windows.
//!
//! Every draw is a hash of (frame key, pixel) or (frame key, block): deterministic per frame.

use crate::rng::mix64;

/// Parameters of the stereo depth model; see the module documentation for the defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoModel {
    /// Distance between the two imagers, metres.
    pub baseline_m: f32,
    /// Random subpixel matching error, pixels (standard deviation).
    pub subpixel_sigma_px: f32,
    /// Disparity quantisation step, pixels.
    pub quantum_px: f32,
    /// Closest measurable depth, metres; also sets the disparity search and the invalid band.
    pub min_m: f32,
    /// Farthest reported depth, metres.
    pub max_m: f32,
    /// Incidence angles above this read 0, radians.
    pub max_incidence_rad: f32,
    /// Half-width of the matching window along rows, pixels.
    pub window_half_px: usize,
    /// Disparity jump within the window that makes an edge, pixels.
    pub edge_jump_px: f32,
    /// Probability that a pixel within a window of an edge flies.
    pub flying_prob: f32,
    /// Side of the hole blocks, pixels.
    pub hole_block_px: usize,
}

impl Default for StereoModel {
    fn default() -> Self {
        Self {
            baseline_m: 0.05,
            subpixel_sigma_px: 0.08,
            quantum_px: 1.0 / 32.0,
            min_m: 0.3,
            max_m: 6.0,
            max_incidence_rad: 80f32.to_radians(),
            window_half_px: 2,
            edge_jump_px: 1.5,
            flying_prob: 0.5,
            hole_block_px: 4,
        }
    }
}

/// Hole probability (0..=255) of albedo luminance below which dark surfaces start to fail.
const DARK_START: f32 = 0.1;
/// Luminance at and below which the hole probability is [`DARK_HOLE_P`].
const DARK_FULL: f32 = 0.04;
/// Hole probability of the darkest surfaces.
const DARK_HOLE_P: f32 = 0.85;
/// Hole probability of shiny surfaces (screens, glass).
pub const SHINY_HOLE_P: f32 = 0.75;

/// The hole probability of a surface, 0..=255: from its albedo and whether it is shiny.
pub fn hole_probability(albedo: [f32; 3], shiny: bool) -> u8 {
    let l = 0.2126 * albedo[0] + 0.7152 * albedo[1] + 0.0722 * albedo[2];
    let dark = ((DARK_START - l) / (DARK_START - DARK_FULL)).clamp(0.0, 1.0) * DARK_HOLE_P;
    let p = if shiny { dark.max(SHINY_HOLE_P) } else { dark };
    (p * 255.0).round() as u8
}

/// A uniform in [0, 1) from a hash.
fn unit(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// A unit-variance deviate from a hash: Irwin–Hall of four 16-bit uniforms (as the Kinect
/// model draws its noise).
fn gauss(h: u64) -> f32 {
    let s = ((h & 0xffff) + ((h >> 16) & 0xffff) + ((h >> 32) & 0xffff) + (h >> 48)) as f32;
    (s / 65536.0 - 2.0) * 1.732_050_8
}

impl StereoModel {
    /// Disparity of depth `z` for focal length `fx_px`, pixels.
    pub fn disparity_px(&self, fx_px: f32, z_m: f32) -> f32 {
        fx_px * self.baseline_m / z_m
    }

    /// Width of the invalid band on the left, pixels: the disparity search of the closest range.
    pub fn invalid_band_px(&self, fx_px: f32) -> usize {
        self.disparity_px(fx_px, self.min_m).ceil().max(0.0) as usize
    }

    /// The effective disparity error, pixels: matching noise and quantisation together.
    pub fn sigma_disparity_px(&self) -> f32 {
        (self.subpixel_sigma_px.powi(2) + self.quantum_px.powi(2) / 12.0).sqrt()
    }

    /// The expected depth standard deviation at `z`, metres (first order).
    pub fn sigma_z_m(&self, fx_px: f32, z_m: f32) -> f32 {
        z_m * z_m / (fx_px * self.baseline_m) * self.sigma_disparity_px()
    }

    /// Turns true z-depths (`z_m`, metres, 0 = no return) and per-pixel hole probabilities
    /// (`hole_p`, 0..=255) of a `width`-wide image into measured depth, u16-LE millimetres,
    /// into `depth` (0 = no measurement). `key` seeds this frame's draws.
    pub fn measure(&self, fx_px: f32, width: usize, z_m: &[f32], hole_p: &[u8], key: u64, depth: &mut [u8]) {
        let n = z_m.len().min(hole_p.len()).min(depth.len() / 2);
        if width == 0 || n == 0 {
            return;
        }
        let height = n / width;
        let fb = fx_px * self.baseline_m;
        let band = self.invalid_band_px(fx_px);
        let disp = |z: f32| if z > 0.0 { fb / z } else { 0.0 };
        let block = self.hole_block_px.max(1);
        let blocks_x = width.div_ceil(block) as u64;
        let w = self.window_half_px;
        for v in 0..height {
            for u in 0..width {
                let i = v * width + u;
                let z = z_m[i];
                let units = 'px: {
                    if u < band || !(z >= self.min_m && z <= self.max_m) {
                        break 'px 0;
                    }
                    let h = mix64(key ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
                    let b = ((v / block) as u64) * blocks_x + (u / block) as u64;
                    let hb = mix64(key ^ 0x4f1e_5ab1 ^ b.wrapping_mul(0xd6e8_feb8_6659_fd93));
                    if unit(hb) * 255.0 < f32::from(hole_p[i]) {
                        break 'px 0;
                    }
                    let own = disp(z);
                    // The window's disparity extremes among pixels with a return.
                    let (mut lo, mut hi) = (own, own);
                    for y in v.saturating_sub(1)..=(v + 1).min(height - 1) {
                        for x in u.saturating_sub(w)..=(u + w).min(width - 1) {
                            let zz = z_m[y * width + x];
                            if zz > 0.0 {
                                let d = fb / zz;
                                lo = lo.min(d);
                                hi = hi.max(d);
                            }
                        }
                    }
                    let mut d = own;
                    if hi - lo > self.edge_jump_px && unit(mix64(h ^ 0xf1e5)) < self.flying_prob {
                        // Mixed towards the other side of the edge.
                        let other = if hi - own > own - lo { hi } else { lo };
                        let t = 0.15 + 0.7 * unit(mix64(h ^ 0x7a11));
                        d = own + t * (other - own);
                    }
                    let d = d + self.subpixel_sigma_px * gauss(h);
                    let d = (d / self.quantum_px).round() * self.quantum_px;
                    if d <= 0.0 {
                        break 'px 0;
                    }
                    let zm = fb / d;
                    if zm > self.max_m { 0 } else { (zm * 1000.0).round().clamp(1.0, 65535.0) as u16 }
                };
                let le = units.to_le_bytes();
                depth[2 * i] = le[0];
                depth[2 * i + 1] = le[1];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 160;
    const H: usize = 40;
    const FX: f32 = 131.25; // 525 px at 640 scaled to 160.

    fn run(m: &StereoModel, z: &[f32], holes: &[u8], key: u64) -> Vec<f32> {
        let mut out = vec![0u8; 2 * z.len()];
        m.measure(FX, W, z, holes, key, &mut out);
        out.chunks_exact(2).map(|c| f32::from(u16::from_le_bytes([c[0], c[1]])) / 1000.0).collect()
    }

    fn stats(v: &[f32]) -> (f32, f32) {
        let n = v.len() as f32;
        let mean = v.iter().sum::<f32>() / n;
        (mean, (v.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / n).sqrt())
    }

    #[test]
    fn depth_error_grows_with_z_squared_as_disparity_error() {
        let m = StereoModel::default();
        let band = m.invalid_band_px(FX);
        assert_eq!(band, 22);
        assert_eq!(StereoModel::default().invalid_band_px(525.0), 88);
        let mut sigmas = Vec::new();
        for z in [1.0f32, 2.0, 4.0] {
            let img = vec![z; W * H];
            let mut vals = Vec::new();
            for key in 0..4 {
                let d = run(&m, &img, &vec![0; W * H], key);
                vals.extend(d.iter().enumerate().filter(|(i, _)| i % W >= band).map(|(_, v)| *v));
            }
            assert!(vals.iter().all(|v| *v > 0.0), "no holes on a bright flat wall at {z} m");
            let (mean, sigma) = stats(&vals);
            let want = m.sigma_z_m(FX, z);
            assert!((mean - z).abs() < 0.01 * z, "{z} m: mean {mean}");
            assert!((sigma / want - 1.0).abs() < 0.12, "{z} m: σ {sigma} vs z²/(f·b)·σ_d = {want}");
            sigmas.push(sigma);
        }
        // Quadratic growth: twice the range, about four times the error.
        assert!((sigmas[2] / sigmas[1] - 4.0).abs() < 0.6, "{sigmas:?}");
        assert!((m.sigma_z_m(525.0, 4.0) - 0.049).abs() < 0.001);
    }

    #[test]
    fn invalid_band_on_the_left_and_range_limits() {
        let m = StereoModel::default();
        let band = m.invalid_band_px(FX);
        let mut img = vec![2.0f32; W * H];
        img[10 * W + 80] = 0.2; // closer than the minimum
        img[10 * W + 90] = 7.0; // farther than the maximum
        img[10 * W + 100] = 0.0; // no return
        let d = run(&m, &img, &vec![0; W * H], 3);
        for v in 0..H {
            assert!(d[v * W..v * W + band].iter().all(|x| *x == 0.0), "row {v}");
            assert!(d[v * W + band..(v + 1) * W].iter().filter(|x| **x == 0.0).count() <= 3);
        }
        assert_eq!((d[10 * W + 80], d[10 * W + 90], d[10 * W + 100]), (0.0, 0.0, 0.0));
    }

    #[test]
    fn flying_pixels_only_at_edges_and_between_foreground_and_background() {
        let m = StereoModel::default();
        let (fg, bg) = (1.5f32, 3.0f32);
        // A box in front of a wall: columns 70..110 of rows 10..30.
        let is_fg = |u: usize, v: usize| (70..110).contains(&u) && (10..30).contains(&v);
        let img: Vec<f32> = (0..W * H).map(|i| if is_fg(i % W, i / W) { fg } else { bg }).collect();
        let near_edge = |u: usize, v: usize| {
            (v.saturating_sub(1)..=(v + 1).min(H - 1))
                .any(|y| (u.saturating_sub(2)..=(u + 2).min(W - 1)).any(|x| is_fg(x, y) != is_fg(u, v)))
        };
        let (mut flying, mut edge_px) = (0, 0);
        for key in 0..6 {
            let d = run(&m, &img, &vec![0; W * H], key);
            for v in 0..H {
                for u in m.invalid_band_px(FX)..W {
                    let (got, truth) = (d[v * W + u], if is_fg(u, v) { fg } else { bg });
                    let tol = 4.5 * m.sigma_z_m(FX, truth) + 0.001;
                    let off = (got - truth).abs() > tol;
                    if near_edge(u, v) {
                        edge_px += 1;
                        flying += usize::from(off);
                        let (lo, hi) = (fg - 4.5 * m.sigma_z_m(FX, fg), bg + 4.5 * m.sigma_z_m(FX, bg));
                        assert!(got > lo && got < hi, "({u}, {v}): {got} outside {fg}..{bg}");
                    } else {
                        assert!(!off, "({u}, {v}) far from any edge reads {got}, truth {truth}");
                    }
                }
            }
        }
        let frac = flying as f64 / edge_px as f64;
        assert!(frac > 0.3 && frac < 0.6, "{flying} of {edge_px} edge pixels fly ({frac})");
    }

    #[test]
    fn holes_on_dark_and_shiny_surfaces_deterministic_per_frame() {
        let m = StereoModel::default();
        assert_eq!(hole_probability([0.8, 0.8, 0.8], false), 0);
        assert!(hole_probability([0.02, 0.02, 0.02], false) > 200);
        assert!(hole_probability([0.8, 0.8, 0.8], true) > 180);
        let img = vec![2.0f32; W * H];
        let mut holes = vec![0u8; W * H];
        for (i, h) in holes.iter_mut().enumerate() {
            if i % W >= 100 {
                *h = hole_probability([0.03; 3], false);
            }
        }
        let a = run(&m, &img, &holes, 9);
        assert_eq!(a, run(&m, &img, &holes, 9));
        assert_ne!(a, run(&m, &img, &holes, 10));
        let zero = |from: usize, to: usize| {
            let n = (0..H).flat_map(|v| (from..to).map(move |u| v * W + u)).filter(|&i| a[i] == 0.0).count();
            n as f64 / ((to - from) * H) as f64
        };
        assert!(zero(30, 100) == 0.0);
        let dark = zero(100, W);
        assert!((dark - 0.85).abs() < 0.1, "{dark}");
    }
}
