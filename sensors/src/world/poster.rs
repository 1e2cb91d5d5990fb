//! Poster pictures: small rasters showing silhouettes of things (a phone, a keyboard, a
//! bottle, a jacket, ...), drawn once per world.
//!
//! The paper's detector flagged "a keyboard in a hanging poster" as electronics (§4, Fig. 4):
//! pictures of things are the classic false positive of open-vocabulary detectors. A poster's
//! [`crate::classes::ObjectInfo::depicts`] names the class its picture shows, so the
//! simulated detector can fire on it and the evaluation can count those false positives.

use crate::classes::ObjectClass;
use crate::rng::{self, SplitMix64};

/// A picture: `width × height` linear-RGB texels, row 0 at the bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    width: usize,
    height: usize,
    texels: Vec<[f32; 3]>,
}

impl Picture {
    /// The texel at `(x, y)` in `[0, 1]²` (y up), clamped.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> [f32; 3] {
        let i = ((x * self.width as f32) as usize).min(self.width - 1);
        let j = ((y * self.height as f32) as usize).min(self.height - 1);
        self.texels[j * self.width + i]
    }

    /// Width and height, texels.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
}

/// A drawing surface in unit coordinates: x in `[0, 1]` left to right, y in `[0, aspect]`
/// bottom to top (so circles stay round on a portrait poster).
struct Canvas {
    w: usize,
    h: usize,
    aspect: f32,
    px: Vec<[f32; 3]>,
}

impl Canvas {
    fn new(w: usize, h: usize, bg: [f32; 3]) -> Self {
        Self { w, h, aspect: h as f32 / w as f32, px: vec![bg; w * h] }
    }

    /// Paints every texel inside `[x0, x1] × [y0, y1]` for which `inside(x, y)` holds.
    fn fill(&mut self, bbox: [f32; 4], colour: [f32; 3], inside: impl Fn(f32, f32) -> bool) {
        let to_i = |v: f32, n: usize, k: f32| ((v * k).floor().max(0.0) as usize).min(n);
        let kx = self.w as f32;
        let ky = self.h as f32 / self.aspect;
        let (i0, i1) = (to_i(bbox[0], self.w, kx), to_i(bbox[2], self.w, kx) + 1);
        let (j0, j1) = (to_i(bbox[1], self.h, ky), to_i(bbox[3], self.h, ky) + 1);
        for j in j0..j1.min(self.h) {
            let y = (j as f32 + 0.5) / ky;
            for i in i0..i1.min(self.w) {
                let x = (i as f32 + 0.5) / kx;
                if inside(x, y) {
                    self.px[j * self.w + i] = colour;
                }
            }
        }
    }

    fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, c: [f32; 3]) {
        self.fill([x0, y0, x1, y1], c, |x, y| x >= x0 && x <= x1 && y >= y0 && y <= y1);
    }

    fn rounded(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, r: f32, c: [f32; 3]) {
        self.fill([x0, y0, x1, y1], c, |x, y| {
            let dx = (x0 + r - x).max(x - (x1 - r)).max(0.0);
            let dy = (y0 + r - y).max(y - (y1 - r)).max(0.0);
            x >= x0 && x <= x1 && y >= y0 && y <= y1 && dx * dx + dy * dy <= r * r
        });
    }

    fn ellipse(&mut self, cx: f32, cy: f32, rx: f32, ry: f32, c: [f32; 3]) {
        self.fill([cx - rx, cy - ry, cx + rx, cy + ry], c, |x, y| {
            let (u, v) = ((x - cx) / rx, (y - cy) / ry);
            u * u + v * v <= 1.0
        });
    }

    fn ring(&mut self, cx: f32, cy: f32, r: f32, width: f32, c: [f32; 3]) {
        self.fill([cx - r, cy - r, cx + r, cy + r], c, |x, y| {
            let d = ((x - cx) * (x - cx) + (y - cy) * (y - cy)).sqrt();
            (d - r + width * 0.5).abs() <= width * 0.5
        });
    }

    /// A convex or concave polygon (even-odd rule).
    fn polygon(&mut self, pts: &[[f32; 2]], c: [f32; 3]) {
        let mut bbox = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
        for p in pts {
            bbox = [bbox[0].min(p[0]), bbox[1].min(p[1]), bbox[2].max(p[0]), bbox[3].max(p[1])];
        }
        self.fill(bbox, c, |x, y| {
            let mut inside = false;
            let mut j = pts.len() - 1;
            for i in 0..pts.len() {
                let (a, b) = (pts[i], pts[j]);
                if (a[1] > y) != (b[1] > y) && x < (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]) + a[0] {
                    inside = !inside;
                }
                j = i;
            }
            inside
        });
    }
}

fn shade(c: [f32; 3], k: f32) -> [f32; 3] {
    [(c[0] * k).min(1.0), (c[1] * k).min(1.0), (c[2] * k).min(1.0)]
}

/// Draws a silhouette of `class` centred at `(cx, cy)`, `s` units tall.
fn draw_thing(cv: &mut Canvas, class: ObjectClass, cx: f32, cy: f32, s: f32, c: [f32; 3]) {
    let dark = shade(c, 0.45);
    let light = shade(c, 1.5);
    match class {
        ObjectClass::Phone => {
            let (hw, hh) = (0.24 * s, 0.5 * s);
            cv.rounded(cx - hw, cy - hh, cx + hw, cy + hh, 0.06 * s, [0.08, 0.08, 0.1]);
            cv.rect(cx - hw * 0.85, cy - hh * 0.8, cx + hw * 0.85, cy + hh * 0.85, light);
            cv.ellipse(cx, cy - hh * 0.9, 0.03 * s, 0.03 * s, [0.3, 0.3, 0.3]);
        }
        ObjectClass::Keyboard => {
            let (hw, hh) = (0.9 * s, 0.3 * s);
            cv.rounded(cx - hw, cy - hh, cx + hw, cy + hh, 0.04 * s, [0.15, 0.15, 0.17]);
            let (nx, ny) = (12, 4);
            let kw = 2.0 * hw / nx as f32;
            let kh = 2.0 * hh / ny as f32;
            for j in 0..ny {
                for i in 0..nx {
                    let x0 = cx - hw + i as f32 * kw + 0.15 * kw;
                    let y0 = cy - hh + j as f32 * kh + 0.15 * kh;
                    cv.rect(x0, y0, x0 + 0.7 * kw, y0 + 0.7 * kh, [0.82, 0.82, 0.8]);
                }
            }
        }
        ObjectClass::Bottle | ObjectClass::SodaBottle => {
            let hw = 0.16 * s;
            let body_top = cy + 0.15 * s;
            cv.rounded(cx - hw, cy - 0.5 * s, cx + hw, body_top, 0.05 * s, c);
            cv.polygon(
                &[
                    [cx - hw, body_top - 0.01],
                    [cx + hw, body_top - 0.01],
                    [cx + 0.06 * s, cy + 0.33 * s],
                    [cx - 0.06 * s, cy + 0.33 * s],
                ],
                c,
            );
            cv.rect(cx - 0.06 * s, cy + 0.32 * s, cx + 0.06 * s, cy + 0.45 * s, c);
            cv.rect(cx - 0.07 * s, cy + 0.44 * s, cx + 0.07 * s, cy + 0.5 * s, dark);
            cv.rect(cx - hw, cy - 0.2 * s, cx + hw, cy, [0.95, 0.95, 0.9]);
        }
        ObjectClass::Jacket | ObjectClass::Clothing => {
            let w = 0.32 * s;
            cv.polygon(
                &[
                    [cx - w, cy - 0.5 * s],
                    [cx + w, cy - 0.5 * s],
                    [cx + w, cy + 0.25 * s],
                    [cx + 0.75 * s, cy - 0.3 * s],
                    [cx + 0.85 * s, cy - 0.2 * s],
                    [cx + 0.45 * s, cy + 0.45 * s],
                    [cx + 0.12 * s, cy + 0.5 * s],
                    [cx, cy + 0.38 * s],
                    [cx - 0.12 * s, cy + 0.5 * s],
                    [cx - 0.45 * s, cy + 0.45 * s],
                    [cx - 0.85 * s, cy - 0.2 * s],
                    [cx - 0.75 * s, cy - 0.3 * s],
                    [cx - w, cy + 0.25 * s],
                ],
                c,
            );
            if class == ObjectClass::Jacket {
                cv.rect(cx - 0.01 * s, cy - 0.5 * s, cx + 0.01 * s, cy + 0.38 * s, dark);
                cv.rect(cx - 0.25 * s, cy - 0.25 * s, cx - 0.1 * s, cy - 0.2 * s, dark);
                cv.rect(cx + 0.1 * s, cy - 0.25 * s, cx + 0.25 * s, cy - 0.2 * s, dark);
            }
        }
        ObjectClass::Mug => {
            cv.ring(cx + 0.3 * s, cy, 0.2 * s, 0.07 * s, c);
            cv.rounded(cx - 0.3 * s, cy - 0.4 * s, cx + 0.3 * s, cy + 0.4 * s, 0.05 * s, c);
            cv.rect(cx - 0.3 * s, cy + 0.3 * s, cx + 0.3 * s, cy + 0.4 * s, dark);
        }
        ObjectClass::Backpack | ObjectClass::Bag => {
            cv.ring(cx, cy + 0.4 * s, 0.15 * s, 0.05 * s, dark);
            cv.rounded(cx - 0.38 * s, cy - 0.5 * s, cx + 0.38 * s, cy + 0.42 * s, 0.15 * s, c);
            cv.rounded(cx - 0.25 * s, cy - 0.42 * s, cx + 0.25 * s, cy - 0.05 * s, 0.07 * s, dark);
            cv.rect(cx - 0.2 * s, cy - 0.06 * s, cx + 0.2 * s, cy - 0.03 * s, light);
        }
        ObjectClass::Laptop => {
            cv.polygon(
                &[
                    [cx - 0.6 * s, cy - 0.5 * s],
                    [cx + 0.6 * s, cy - 0.5 * s],
                    [cx + 0.5 * s, cy - 0.35 * s],
                    [cx - 0.5 * s, cy - 0.35 * s],
                ],
                [0.6, 0.6, 0.62],
            );
            cv.rect(cx - 0.5 * s, cy - 0.33 * s, cx + 0.5 * s, cy + 0.4 * s, [0.2, 0.2, 0.22]);
            cv.rect(cx - 0.45 * s, cy - 0.28 * s, cx + 0.45 * s, cy + 0.35 * s, light);
        }
        ObjectClass::Glove => {
            cv.rounded(cx - 0.2 * s, cy - 0.5 * s, cx + 0.2 * s, cy + 0.05 * s, 0.08 * s, c);
            for k in 0..4 {
                let x = cx - 0.18 * s + k as f32 * 0.12 * s;
                cv.rounded(
                    x,
                    cy,
                    x + 0.09 * s,
                    cy + 0.45 * s - (k as f32 - 1.5).abs() * 0.07 * s,
                    0.04 * s,
                    c,
                );
            }
            cv.polygon(
                &[
                    [cx + 0.18 * s, cy - 0.25 * s],
                    [cx + 0.4 * s, cy],
                    [cx + 0.33 * s, cy + 0.06 * s],
                    [cx + 0.15 * s, cy - 0.1 * s],
                ],
                c,
            );
            cv.rect(cx - 0.22 * s, cy - 0.5 * s, cx + 0.22 * s, cy - 0.4 * s, dark);
        }
        ObjectClass::Hat => {
            cv.ellipse(cx, cy - 0.25 * s, 0.6 * s, 0.12 * s, dark);
            cv.ellipse(cx, cy - 0.2 * s, 0.35 * s, 0.45 * s, c);
            cv.rect(cx - 0.35 * s, cy - 0.2 * s, cx + 0.35 * s, cy - 0.1 * s, light);
        }
        ObjectClass::Dish => {
            cv.ellipse(cx, cy, 0.6 * s, 0.3 * s, [0.92, 0.92, 0.9]);
            cv.ellipse(cx, cy, 0.4 * s, 0.2 * s, c);
            cv.ellipse(cx - 0.1 * s, cy + 0.03 * s, 0.12 * s, 0.07 * s, shade(c, 1.3));
        }
        ObjectClass::Book | ObjectClass::Notepad | ObjectClass::Paper => {
            cv.rect(cx - 0.35 * s, cy - 0.5 * s, cx + 0.35 * s, cy + 0.5 * s, c);
            cv.rect(cx - 0.35 * s, cy - 0.5 * s, cx - 0.27 * s, cy + 0.5 * s, dark);
            for k in 0..5 {
                let y = cy + 0.3 * s - k as f32 * 0.12 * s;
                cv.rect(cx - 0.2 * s, y, cx + 0.25 * s, y + 0.03 * s, light);
            }
        }
        ObjectClass::Charger | ObjectClass::Cable => {
            cv.rounded(cx - 0.25 * s, cy - 0.1 * s, cx + 0.25 * s, cy + 0.35 * s, 0.05 * s, [0.9, 0.9, 0.88]);
            cv.rect(cx - 0.1 * s, cy + 0.35 * s, cx - 0.05 * s, cy + 0.5 * s, [0.6, 0.6, 0.6]);
            cv.rect(cx + 0.05 * s, cy + 0.35 * s, cx + 0.1 * s, cy + 0.5 * s, [0.6, 0.6, 0.6]);
            for k in 0..12 {
                let x = cx - 0.02 * s + (k as f32 * 0.9).sin() * 0.2 * s;
                let y = cy - 0.1 * s - k as f32 * 0.035 * s;
                cv.ellipse(x, y, 0.04 * s, 0.03 * s, dark);
            }
        }
        ObjectClass::LunchBox => {
            cv.rounded(cx - 0.5 * s, cy - 0.3 * s, cx + 0.5 * s, cy + 0.25 * s, 0.06 * s, c);
            cv.rect(cx - 0.5 * s, cy + 0.1 * s, cx + 0.5 * s, cy + 0.15 * s, dark);
            cv.ring(cx, cy + 0.3 * s, 0.12 * s, 0.04 * s, dark);
        }
        _ => {
            // Toys and anything else: a teddy of circles.
            cv.ellipse(cx, cy - 0.15 * s, 0.28 * s, 0.32 * s, c);
            cv.ellipse(cx, cy + 0.28 * s, 0.2 * s, 0.2 * s, c);
            cv.ellipse(cx - 0.15 * s, cy + 0.45 * s, 0.07 * s, 0.07 * s, dark);
            cv.ellipse(cx + 0.15 * s, cy + 0.45 * s, 0.07 * s, 0.07 * s, dark);
            cv.ellipse(cx, cy + 0.25 * s, 0.05 * s, 0.04 * s, [0.05, 0.05, 0.05]);
        }
    }
}

/// A poster of `width × height` texels (portrait when `height > width`) whose picture shows
/// `depicts` (or only blocks of "text" and shapes when `None`), styled from `seed`.
pub fn draw_poster(seed: u64, depicts: Option<ObjectClass>, width: usize, height: usize) -> Picture {
    let mut r = SplitMix64::new(rng::hash(&[seed, 0x9057e5]));
    let pick = |r: &mut SplitMix64| crate::world::texture::palette(r.next_u64());
    let bg = shade(pick(&mut r), 0.6 + 0.7 * r.next_f64() as f32);
    let mut cv = Canvas::new(width, height, bg);
    let a = cv.aspect;
    // A contrasting band, a title, lines of text.
    let band = pick(&mut r);
    let band_y = a * (0.15 + 0.1 * r.next_f64() as f32);
    cv.rect(0.0, band_y, 1.0, band_y + 0.12 * a, band);
    let title = if band == [0.8, 0.78, 0.72] { [0.1, 0.1, 0.1] } else { [0.95, 0.95, 0.93] };
    cv.rect(0.1, a * 0.86, 0.9, a * 0.93, title);
    for k in 0..4 {
        let y = a * (0.06 + 0.025 * k as f32);
        let len = 0.4 + 0.5 * r.next_f64() as f32;
        cv.rect(0.08, y, 0.08 + len * 0.84, y + 0.012 * a, [0.1, 0.1, 0.12]);
    }
    match depicts {
        Some(class) => {
            // One large picture of the thing, sometimes with two smaller copies.
            let colour = pick(&mut r);
            let s = 0.55 * a.min(1.4);
            draw_thing(&mut cv, class, 0.5, a * 0.55, s, colour);
            if r.next_f64() < 0.5 {
                let c2 = pick(&mut r);
                draw_thing(&mut cv, class, 0.2, a * 0.3, 0.25 * s, c2);
                draw_thing(&mut cv, class, 0.8, a * 0.3, 0.25 * s, c2);
            }
        }
        None => {
            for _ in 0..4 {
                let c = pick(&mut r);
                let (x, y) = (0.15 + 0.7 * r.next_f64() as f32, a * (0.35 + 0.45 * r.next_f64() as f32));
                let rr = 0.08 + 0.15 * r.next_f64() as f32;
                if r.next_f64() < 0.5 {
                    cv.ellipse(x, y, rr, rr, c);
                } else {
                    cv.rect(x - rr, y - rr, x + rr, y + rr * 0.6, c);
                }
            }
        }
    }
    // A thin dark frame.
    let f = 0.02;
    cv.fill([0.0, 0.0, 1.0, a], [0.06, 0.06, 0.07], |x, y| x < f || x > 1.0 - f || y < f || y > a - f);
    Picture { width, height, texels: cv.px }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn posters_are_deterministic_and_show_something() {
        let a = draw_poster(3, Some(ObjectClass::Keyboard), 60, 80);
        assert_eq!(a, draw_poster(3, Some(ObjectClass::Keyboard), 60, 80));
        assert_ne!(a, draw_poster(3, Some(ObjectClass::Phone), 60, 80));
        assert_eq!(a.size(), (60, 80));
        // The centre (where the thing is drawn) differs from the background corner.
        let centre = a.sample(0.5, 0.55);
        let corner = a.sample(0.3, 0.97);
        assert_ne!(centre, corner);
        let distinct: std::collections::BTreeSet<[u8; 3]> =
            a.texels.iter().map(|c| c.map(|v| (v * 255.0) as u8)).collect();
        assert!(distinct.len() >= 4);
    }
}
