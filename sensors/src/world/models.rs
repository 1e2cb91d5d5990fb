//! The object catalogue: how a desk, a sofa, a mug or a backpack is put together from boxes and
//! cylinders, with sizes and colours varied from a seed.
//!
//! Every model is built in its own frame (origin at the base centre, z up, front facing −y)
//! so a site only has to say where it stands and which way it faces. Sizes follow real
//! furniture and things closely enough that the detector's pixel counts and the clusters'
//! extents are plausible.

use super::scene::{Model, SupportKind};
use super::texture::{Material, Pattern, palette};
use crate::classes::ObjectClass;
use crate::rng::SplitMix64;

fn uniform(r: &mut SplitMix64, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * r.next_f64() as f32
}

fn pick<T: Copy>(r: &mut SplitMix64, items: &[T]) -> T {
    items[(r.next_u64() % items.len() as u64) as usize]
}

fn mat(base: [f32; 3], pattern: Pattern, r: &mut SplitMix64) -> Material {
    Material::new(base, pattern).with_variant((r.next_u64() & 0xffff) as u16)
}

const WOODS: [[f32; 3]; 4] = [[0.62, 0.45, 0.28], [0.38, 0.25, 0.16], [0.78, 0.68, 0.52], [0.55, 0.36, 0.22]];
const LAMINATES: [[f32; 3]; 3] = [[0.86, 0.86, 0.83], [0.72, 0.72, 0.70], [0.25, 0.25, 0.27]];
const FABRICS: [[f32; 3]; 5] =
    [[0.42, 0.45, 0.52], [0.70, 0.62, 0.50], [0.30, 0.42, 0.33], [0.55, 0.22, 0.20], [0.25, 0.25, 0.28]];
const METAL: [f32; 3] = [0.55, 0.56, 0.58];
const BLACK: [f32; 3] = [0.07, 0.07, 0.08];

/// A desk or table: top slab and four legs; its top is a support.
pub fn table(r: &mut SplitMix64, w: f32, d: f32, h: f32, office: bool) -> Model {
    let top = if office {
        mat(pick(r, &LAMINATES), Pattern::Plain, r)
    } else {
        mat(pick(r, &WOODS), Pattern::Wood, r)
    };
    let leg = if office { mat(METAL, Pattern::Plain, r) } else { top };
    let (hw, hd) = (w * 0.5, d * 0.5);
    let mut m = Model::new();
    m.bx([-hw, -hd, h - 0.03], [hw, hd, h], top);
    let l = 0.05;
    for (x, y) in [
        (-hw + 0.03, -hd + 0.03),
        (hw - 0.03 - l, -hd + 0.03),
        (-hw + 0.03, hd - 0.03 - l),
        (hw - 0.03 - l, hd - 0.03 - l),
    ] {
        m.bx([x, y, 0.0], [x + l, y + l, h - 0.03], leg);
    }
    if office {
        // A modesty panel at the back.
        m.bx([-hw + 0.08, hd - 0.05, 0.35], [hw - 0.08, hd - 0.03, h - 0.03], leg);
    }
    m.support(SupportKind::Top, h, [-hw + 0.04, -hd + 0.04], [hw - 0.04, hd - 0.04], 1.2);
    m
}

/// A low coffee table.
pub fn coffee_table(r: &mut SplitMix64, w: f32, d: f32) -> Model {
    let h = uniform(r, 0.40, 0.45);
    let top = mat(pick(r, &WOODS), Pattern::Wood, r);
    let (hw, hd) = (w * 0.5, d * 0.5);
    let mut m = Model::new();
    m.bx([-hw, -hd, h - 0.04], [hw, hd, h], top);
    m.bx([-hw + 0.05, -hd + 0.05, 0.0], [-hw + 0.1, hd - 0.05, h - 0.04], top);
    m.bx([hw - 0.1, -hd + 0.05, 0.0], [hw - 0.05, hd - 0.05, h - 0.04], top);
    m.support(SupportKind::Top, h, [-hw + 0.04, -hd + 0.04], [hw - 0.04, hd - 0.04], 1.2);
    m
}

/// A bookcase or open shelf with `boards` shelf boards; every board is a support.
pub fn bookcase(r: &mut SplitMix64, w: f32, d: f32, h: f32, boards: usize) -> Model {
    let wood = if r.next_f64() < 0.5 {
        mat(pick(r, &WOODS), Pattern::Wood, r)
    } else {
        mat(pick(r, &LAMINATES), Pattern::Plain, r)
    };
    let back = Material { base: wood.base.map(|c| c * 0.8), ..wood };
    let (hw, hd, t) = (w * 0.5, d * 0.5, 0.02);
    let mut m = Model::new();
    m.bx([-hw, -hd, 0.0], [-hw + t, hd, h], wood);
    m.bx([hw - t, -hd, 0.0], [hw, hd, h], wood);
    m.bx([-hw + t, hd - 0.012, 0.0], [hw - t, hd, h], back);
    m.bx([-hw + t, -hd, 0.0], [hw - t, hd, 0.08], wood);
    let levels = boards.max(1);
    let step = (h - 0.08) / levels as f32;
    for k in 0..=levels {
        let z = 0.08 + k as f32 * step;
        let top = (z + t).min(h);
        m.bx([-hw + t, -hd, z - if k == 0 { 0.0 } else { t }], [hw - t, hd - 0.012, top], wood);
        let headroom = if k == levels { 0.6 } else { step - t - 0.01 };
        let kind = if k == levels { SupportKind::Top } else { SupportKind::Shelf };
        m.support(kind, top, [-hw + t + 0.01, -hd + 0.02], [hw - t - 0.01, hd - 0.03], headroom);
    }
    m
}

/// A cabinet or sideboard with two doors on its front; the top is a support.
pub fn cabinet(r: &mut SplitMix64, w: f32, d: f32, h: f32) -> Model {
    let body = mat(pick(r, &[WOODS[0], WOODS[2], LAMINATES[0], LAMINATES[1]]), Pattern::Plain, r);
    let door = Material { pattern: Pattern::Door, base: body.base.map(|c| c * 0.93), ..body };
    let (hw, hd) = (w * 0.5, d * 0.5);
    let mut m = Model::new();
    m.bx([-hw, -hd + 0.015, 0.0], [hw, hd, h], body);
    m.bx([-hw + 0.01, -hd, 0.06], [-0.005, -hd + 0.015, h - 0.02], door);
    m.bx([0.005, -hd, 0.06], [hw - 0.01, -hd + 0.015, h - 0.02], door);
    m.support(SupportKind::Top, h, [-hw + 0.03, -hd + 0.03], [hw - 0.03, hd - 0.03], 1.0);
    m
}

/// A sofa facing −y: base, cushions, backrest and armrests; the seat is a support.
pub fn sofa(r: &mut SplitMix64, w: f32, d: f32) -> Model {
    let f = mat(pick(r, &FABRICS), Pattern::Fabric, r);
    let cushion = Material { base: f.base.map(|c| (c * 1.1).min(1.0)), ..f };
    let (hw, hd) = (w * 0.5, d * 0.5);
    let mut m = Model::new();
    m.bx([-hw, -hd, 0.08], [hw, hd, 0.4], f);
    m.bx([-hw + 0.05, -hd + 0.05, 0.0], [hw - 0.05, hd - 0.05, 0.08], Material::plain(BLACK));
    m.bx([-hw, hd - 0.22, 0.4], [hw, hd, 0.85], f);
    m.bx([-hw, -hd, 0.4], [-hw + 0.18, hd - 0.22, 0.62], f);
    m.bx([hw - 0.18, -hd, 0.4], [hw, hd - 0.22, 0.62], f);
    let inner = hw - 0.18;
    m.bx([-inner, -hd + 0.02, 0.4], [-0.005, hd - 0.22, 0.5], cushion);
    m.bx([0.005, -hd + 0.02, 0.4], [inner, hd - 0.22, 0.5], cushion);
    m.support(SupportKind::Seat, 0.5, [-inner + 0.03, -hd + 0.06], [inner - 0.03, hd - 0.26], 0.6);
    m
}

/// A four-legged chair facing −y (backrest at +y); the seat is a support.
pub fn chair(r: &mut SplitMix64) -> Model {
    let wood = mat(pick(r, &WOODS), Pattern::Wood, r);
    let (hw, hd, h) = (0.22, 0.21, 0.46);
    let mut m = Model::new();
    m.bx([-hw, -hd, h - 0.04], [hw, hd, h], wood);
    for (x, y) in
        [(-hw + 0.03, -hd + 0.03), (hw - 0.03, -hd + 0.03), (-hw + 0.03, hd - 0.03), (hw - 0.03, hd - 0.03)]
    {
        m.cyl(x, y, 0.0, h - 0.04, 0.016, wood);
    }
    m.bx([-hw, hd - 0.03, h], [hw, hd, h + 0.42], wood);
    m.support(SupportKind::Seat, h, [-hw + 0.03, -hd + 0.03], [hw - 0.03, hd - 0.05], 0.5);
    m
}

/// An office chair facing −y: padded seat and back on a post and a five-star base.
pub fn office_chair(r: &mut SplitMix64) -> Model {
    let pad = mat(pick(r, &[FABRICS[0], FABRICS[4], [0.15, 0.2, 0.35]]), Pattern::Fabric, r);
    let plastic = Material::plain([0.1, 0.1, 0.11]);
    let mut m = Model::new();
    m.bx([-0.24, -0.23, 0.42], [0.24, 0.23, 0.5], pad);
    m.bx([-0.22, 0.2, 0.55], [0.22, 0.26, 1.0], pad);
    m.bx([-0.03, 0.19, 0.45], [0.03, 0.22, 0.6], plastic);
    m.cyl(0.0, 0.0, 0.06, 0.42, 0.028, Material::plain(METAL));
    m.bx_at([0.0, 0.0, 0.04], [0.6, 0.05, 0.04], 0.0, plastic);
    m.bx_at([0.0, 0.0, 0.04], [0.6, 0.05, 0.04], 1.2566, plastic);
    m.bx_at([0.0, 0.0, 0.04], [0.6, 0.05, 0.04], 2.5133, plastic);
    m.support(SupportKind::Seat, 0.5, [-0.2, -0.2], [0.2, 0.16], 0.5);
    m
}

/// A floor lamp: base, pole, shade.
pub fn floor_lamp(r: &mut SplitMix64) -> Model {
    let shade = mat(pick(r, &[[0.95, 0.9, 0.78], [0.9, 0.9, 0.9], [0.85, 0.75, 0.55]]), Pattern::Fabric, r);
    let mut m = Model::new();
    m.cyl(0.0, 0.0, 0.0, 0.03, 0.15, Material::plain(BLACK));
    m.cyl(0.0, 0.0, 0.03, 1.45, 0.013, Material::plain(METAL));
    m.cyl(0.0, 0.0, 1.35, 1.65, 0.2, shade);
    m
}

/// A potted plant: pot, stem, three tiers of foliage.
pub fn plant(r: &mut SplitMix64, tall: bool) -> Model {
    let pot = mat(pick(r, &[[0.62, 0.32, 0.2], [0.85, 0.85, 0.82], [0.2, 0.2, 0.22]]), Pattern::Mottled, r);
    let green = [0.16 + 0.08 * r.next_f64() as f32, 0.38 + 0.12 * r.next_f64() as f32, 0.14];
    let leaves = mat(green, Pattern::Leaves, r);
    let h = if tall { uniform(r, 1.2, 1.5) } else { uniform(r, 0.5, 0.7) };
    let rp = if tall { 0.17 } else { 0.11 };
    let mut m = Model::new();
    m.cyl(0.0, 0.0, 0.0, 0.3 * h, rp, pot);
    m.cyl(0.0, 0.0, 0.3 * h, 0.5 * h, 0.015, Material::plain([0.3, 0.22, 0.12]));
    m.cyl(0.0, 0.0, 0.45 * h, 0.7 * h, rp * 1.8, leaves);
    m.bx_at([0.02, -0.01, 0.78 * h], [rp * 2.6, rp * 2.2, 0.2 * h], 0.6, leaves);
    m.cyl(-0.02, 0.02, 0.85 * h, h, rp * 1.2, leaves);
    m
}

/// A monitor (or, larger, a TV) facing −y on a stand.
pub fn monitor(r: &mut SplitMix64, w: f32, h: f32) -> Model {
    let screen =
        Material::new([0.08, 0.08, 0.09], Pattern::Screen).with_variant((r.next_u64() & 0xffff) as u16);
    let plastic = Material::plain([0.1, 0.1, 0.11]);
    let stand_h = 0.1 + 0.05 * h;
    let mut m = Model::new();
    m.bx([-0.12 - 0.1 * w, -0.09, 0.0], [0.12 + 0.1 * w, 0.09, 0.015], plastic);
    m.bx([-0.025, 0.0, 0.015], [0.025, 0.03, stand_h + 0.05], plastic);
    m.bx([-w * 0.5, -0.015, stand_h], [w * 0.5, 0.015, stand_h + h], screen);
    m
}

/// A waste bin.
pub fn bin(r: &mut SplitMix64) -> Model {
    let c = mat(pick(r, &[[0.2, 0.2, 0.22], [0.15, 0.3, 0.5], [0.6, 0.6, 0.6]]), Pattern::Mottled, r);
    let mut m = Model::new();
    m.cyl(0.0, 0.0, 0.0, uniform(r, 0.3, 0.38), 0.14, c);
    m
}

/// A door (front face −y), `w × h`, standing 3 cm proud of its wall.
pub fn door(r: &mut SplitMix64, w: f32, h: f32) -> Model {
    let c = mat(pick(r, &[[0.85, 0.85, 0.82], WOODS[0], WOODS[1]]), Pattern::Door, r);
    let mut m = Model::new();
    m.bx([-w * 0.5, -0.03, 0.0], [w * 0.5, 0.0, h], c);
    m
}

/// A window pane (front face −y), `w × h`, from `z0`.
pub fn window(w: f32, h: f32, z0: f32) -> Model {
    let mut m = Model::new();
    m.bx([-w * 0.5, -0.02, z0], [w * 0.5, 0.0, z0 + h], Material::new([0.9, 0.9, 0.88], Pattern::Window));
    m
}

/// A poster (front face −y) showing picture `picture`, `w × h`, from `z0`.
pub fn poster(picture: u16, w: f32, h: f32, z0: f32) -> Model {
    let mut m = Model::new();
    m.bx([-w * 0.5, -0.006, z0], [w * 0.5, 0.0, z0 + h], Material::new([0.9; 3], Pattern::Picture(picture)));
    m
}

/// A small thing of `class`, shaped for the kind of surface it will rest on.
pub fn thing(class: ObjectClass, r: &mut SplitMix64, on: SupportKind) -> Model {
    let colour = palette(r.next_u64());
    let fabric = mat(colour, Pattern::Fabric, r);
    let plain = mat(colour, Pattern::Plain, r);
    let mut m = Model::new();
    match class {
        ObjectClass::Clothing => {
            let (w, d) = (uniform(r, 0.3, 0.45), uniform(r, 0.25, 0.35));
            m.bx_at([0.0, 0.0, 0.02], [w, d, 0.04], 0.0, fabric);
            m.bx_at([0.05, 0.03, 0.05], [w * 0.6, d * 0.5, 0.03], 0.4, fabric);
        }
        ObjectClass::Jacket => {
            let dark = mat(
                pick(r, &[[0.1, 0.12, 0.2], [0.3, 0.2, 0.12], [0.15, 0.15, 0.15], colour]),
                Pattern::Fabric,
                r,
            );
            m.bx_at([0.0, 0.0, 0.04], [0.55, 0.4, 0.08], 0.0, dark);
            m.bx_at([0.2, -0.05, 0.1], [0.45, 0.12, 0.05], 0.5, dark);
        }
        ObjectClass::Hat => {
            m.cyl(0.0, 0.0, 0.0, 0.012, 0.15, fabric);
            m.cyl(0.0, 0.0, 0.012, 0.11, 0.095, fabric);
        }
        ObjectClass::Glove => {
            m.bx_at([-0.05, 0.0, 0.0125], [0.22, 0.1, 0.025], 0.1, fabric);
            m.bx_at([0.06, 0.02, 0.0125], [0.22, 0.1, 0.025], -0.2, fabric);
        }
        ObjectClass::Blanket => {
            m.bx_at([0.0, 0.0, 0.045], [uniform(r, 0.5, 0.7), uniform(r, 0.35, 0.45), 0.09], 0.0, fabric);
        }
        ObjectClass::Dish => {
            let china = mat(pick(r, &[[0.92, 0.92, 0.9], colour]), Pattern::Plain, r);
            if r.next_f64() < 0.5 {
                m.cyl(0.0, 0.0, 0.0, 0.022, uniform(r, 0.1, 0.13), china);
            } else {
                m.cyl(0.0, 0.0, 0.0, 0.02, 0.05, china);
                m.cyl(0.0, 0.0, 0.02, 0.07, 0.08, china);
            }
        }
        ObjectClass::Mug => {
            let h = uniform(r, 0.09, 0.11);
            m.cyl(0.0, 0.0, 0.0, h, 0.04, plain);
            m.bx([0.038, -0.008, 0.02], [0.07, 0.008, h - 0.02], plain);
        }
        ObjectClass::Toy => {
            let toy = |r: &mut SplitMix64| mat(palette(r.next_u64()), Pattern::Plain, r);
            let (a, b, c) = (toy(r), toy(r), toy(r));
            m.bx_at([0.0, 0.0, 0.03], [0.06, 0.06, 0.06], 0.3, a);
            m.bx_at([0.07, 0.03, 0.03], [0.06, 0.06, 0.06], -0.2, b);
            m.cyl(-0.02, 0.08, 0.0, 0.09, 0.045, c);
        }
        ObjectClass::Cable => {
            let black = Material::plain([0.05, 0.05, 0.05]);
            let len = uniform(r, 0.25, 0.4);
            m.bx_at([0.0, 0.0, 0.006], [len, 0.012, 0.012], 0.0, black);
            m.bx_at([len * 0.45, len * 0.25, 0.006], [len * 0.6, 0.012, 0.012], 1.1, black);
            m.bx_at([-len * 0.55, 0.02, 0.012], [0.05, 0.03, 0.024], 0.0, black);
        }
        ObjectClass::Book => {
            let cover = mat(colour, Pattern::Spines, r);
            if on == SupportKind::Shelf {
                // A row of standing books, spines to the front.
                let n = 3 + (r.next_u64() % 5) as usize;
                let mut x = 0.0;
                let mut widths = Vec::with_capacity(n);
                for _ in 0..n {
                    widths.push(uniform(r, 0.025, 0.05));
                }
                let total: f32 = widths.iter().sum();
                for w in widths {
                    let h = uniform(r, 0.18, 0.27);
                    let c = mat(palette(r.next_u64()), Pattern::Spines, r);
                    m.bx([x - total * 0.5, -0.1, 0.0], [x - total * 0.5 + w - 0.002, 0.08, h], c);
                    x += w;
                }
            } else {
                let page = Material::plain([0.9, 0.88, 0.8]);
                let t = uniform(r, 0.02, 0.04);
                m.bx_at([0.0, 0.0, t * 0.5], [0.23, 0.16, t], 0.0, cover);
                m.bx_at([0.005, 0.0, t * 0.5], [0.225, 0.15, t * 0.8], 0.0, page);
            }
        }
        ObjectClass::Paper => {
            let paper = mat([0.93, 0.93, 0.9], Pattern::Text, r);
            m.bx_at([0.0, 0.0, 0.002], [0.297, 0.21, 0.004], 0.0, paper);
            if r.next_f64() < 0.5 {
                m.bx_at([0.02, 0.01, 0.005], [0.297, 0.21, 0.002], 0.15, paper);
            }
        }
        ObjectClass::Notepad => {
            let cover = mat(colour, Pattern::Plain, r);
            m.bx_at([0.0, 0.0, 0.004], [0.21, 0.15, 0.008], 0.0, cover);
            m.bx_at([0.0, 0.0, 0.01], [0.2, 0.14, 0.004], 0.0, mat([0.95, 0.95, 0.85], Pattern::Text, r));
        }
        ObjectClass::Phone => {
            m.bx_at([0.0, 0.0, 0.0045], [0.072, 0.15, 0.009], 0.0, Material::plain([0.06, 0.06, 0.07]));
            m.bx_at([0.0, 0.0, 0.0095], [0.064, 0.135, 0.001], 0.0, Material::plain([0.12, 0.18, 0.3]));
        }
        ObjectClass::Charger => {
            let white = Material::plain([0.9, 0.9, 0.88]);
            m.bx_at([0.0, 0.0, 0.015], [0.07, 0.045, 0.03], 0.0, white);
            m.bx_at([0.16, 0.0, 0.004], [0.25, 0.008, 0.008], 0.0, white);
        }
        ObjectClass::Laptop => {
            let shell = mat(pick(r, &[[0.6, 0.6, 0.62], [0.12, 0.12, 0.13]]), Pattern::Plain, r);
            let screen =
                Material::new([0.1, 0.1, 0.1], Pattern::Screen).with_variant((r.next_u64() & 0xffff) as u16);
            m.bx_at([0.0, 0.0, 0.009], [0.32, 0.22, 0.018], 0.0, shell);
            m.bx_at([0.0, 0.11, 0.018 + 0.105], [0.32, 0.008, 0.21], 0.0, screen);
        }
        ObjectClass::Keyboard => {
            m.bx_at(
                [0.0, 0.0, 0.0125],
                [0.44, 0.14, 0.025],
                0.0,
                Material::new([0.16, 0.16, 0.17], Pattern::Keys),
            );
        }
        ObjectClass::Bag => {
            let leather = mat(pick(r, &[[0.35, 0.2, 0.12], [0.1, 0.1, 0.1], colour]), Pattern::Mottled, r);
            let (w, d, h) = (uniform(r, 0.3, 0.4), uniform(r, 0.12, 0.16), uniform(r, 0.22, 0.3));
            m.bx_at([0.0, 0.0, h * 0.5], [w, d, h], 0.0, leather);
            m.bx_at([-w * 0.3, 0.0, h + 0.06], [0.02, 0.02, 0.12], 0.0, leather);
            m.bx_at([w * 0.3, 0.0, h + 0.06], [0.02, 0.02, 0.12], 0.0, leather);
            m.bx_at([0.0, 0.0, h + 0.12], [w * 0.62, 0.02, 0.02], 0.0, leather);
        }
        ObjectClass::Backpack => {
            let nylon = mat(
                pick(r, &[[0.1, 0.15, 0.3], [0.15, 0.15, 0.15], [0.5, 0.12, 0.1], colour]),
                Pattern::Fabric,
                r,
            );
            let (w, d, h) = (uniform(r, 0.28, 0.33), uniform(r, 0.16, 0.22), uniform(r, 0.4, 0.46));
            m.bx_at([0.0, 0.0, h * 0.5], [w, d, h], 0.0, nylon);
            m.bx_at([0.0, -d * 0.5 - 0.03, h * 0.3], [w * 0.8, 0.06, h * 0.45], 0.0, nylon);
            m.bx_at([0.0, 0.0, h + 0.02], [0.1, 0.02, 0.04], 0.0, Material::plain(BLACK));
        }
        ObjectClass::SodaBottle => {
            let label = mat(colour, Pattern::Plain, r);
            if r.next_f64() < 0.5 {
                m.cyl(0.0, 0.0, 0.0, 0.122, 0.033, label);
            } else {
                let clear = Material::plain([0.35, 0.45, 0.35]);
                m.cyl(0.0, 0.0, 0.0, 0.17, 0.034, clear);
                m.cyl(0.0, 0.0, 0.06, 0.12, 0.0345, label);
                m.cyl(0.0, 0.0, 0.17, 0.22, 0.014, clear);
                m.cyl(0.0, 0.0, 0.22, 0.235, 0.016, plain);
            }
        }
        ObjectClass::Bottle => {
            let body = mat(pick(r, &[[0.6, 0.7, 0.8], [0.75, 0.75, 0.78], colour]), Pattern::Plain, r);
            let h = uniform(r, 0.2, 0.26);
            m.cyl(0.0, 0.0, 0.0, h, 0.036, body);
            m.cyl(0.0, 0.0, h, h + 0.03, 0.02, Material::plain(BLACK));
        }
        ObjectClass::LunchBox => {
            m.bx_at([0.0, 0.0, 0.035], [0.22, 0.15, 0.07], 0.0, plain);
            let lid = mat(palette(r.next_u64()), Pattern::Plain, r);
            m.bx_at([0.0, 0.0, 0.08], [0.225, 0.155, 0.02], 0.0, lid);
        }
        ObjectClass::Trash => {
            let paper = mat([0.85, 0.84, 0.8], Pattern::Mottled, r);
            m.bx_at([0.0, 0.0, 0.03], [0.06, 0.065, 0.06], 0.5, paper);
            m.bx_at([0.08, 0.04, 0.025], [0.05, 0.05, 0.05], 1.1, paper);
            m.bx_at([-0.06, 0.07, 0.003], [0.14, 0.08, 0.006], 0.3, mat(colour, Pattern::Plain, r));
        }
        _ => {
            m.bx_at([0.0, 0.0, 0.05], [0.1, 0.1, 0.1], 0.0, plain);
        }
    }
    m
}

/// Which kinds of surface a thing of `class` may be put on.
pub fn fits_on(class: ObjectClass, kind: SupportKind) -> bool {
    use ObjectClass as C;
    match kind {
        SupportKind::Floor => matches!(
            class,
            C::Backpack
                | C::Bag
                | C::Toy
                | C::Cable
                | C::Clothing
                | C::Jacket
                | C::Blanket
                | C::SodaBottle
                | C::Bottle
                | C::Trash
                | C::Glove
                | C::Hat
                | C::Book
                | C::Paper
                | C::LunchBox
        ),
        SupportKind::Top => !matches!(class, C::Blanket),
        SupportKind::Shelf => matches!(
            class,
            C::Book
                | C::Mug
                | C::Dish
                | C::Toy
                | C::Bottle
                | C::SodaBottle
                | C::LunchBox
                | C::Charger
                | C::Notepad
                | C::Paper
                | C::Phone
                | C::Hat
                | C::Glove
                | C::Cable
                | C::Trash
        ),
        SupportKind::Seat => matches!(
            class,
            C::Clothing
                | C::Jacket
                | C::Blanket
                | C::Bag
                | C::Backpack
                | C::Hat
                | C::Glove
                | C::Phone
                | C::Toy
                | C::Notepad
                | C::Book
                | C::Laptop
                | C::Charger
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn things_are_small_and_rest_on_their_base() {
        let mut r = SplitMix64::new(9);
        for class in [
            ObjectClass::Clothing,
            ObjectClass::Jacket,
            ObjectClass::Hat,
            ObjectClass::Glove,
            ObjectClass::Blanket,
            ObjectClass::Dish,
            ObjectClass::Mug,
            ObjectClass::Toy,
            ObjectClass::Cable,
            ObjectClass::Book,
            ObjectClass::Paper,
            ObjectClass::Notepad,
            ObjectClass::Phone,
            ObjectClass::Charger,
            ObjectClass::Laptop,
            ObjectClass::Keyboard,
            ObjectClass::Bag,
            ObjectClass::Backpack,
            ObjectClass::SodaBottle,
            ObjectClass::Bottle,
            ObjectClass::LunchBox,
            ObjectClass::Trash,
        ] {
            for on in [SupportKind::Top, SupportKind::Shelf] {
                let o = thing(class, &mut r, on).into_object("x".into(), class);
                let (lo, hi) = o.local_bounds();
                assert!(lo[2].abs() < 1e-4, "{class:?} floats or sinks: {lo:?}");
                assert!((0..3).all(|a| hi[a] - lo[a] < 0.8 && hi[a] > lo[a]), "{class:?}: {lo:?} {hi:?}");
            }
        }
        let b = bookcase(&mut r, 1.0, 0.35, 1.8, 4);
        assert_eq!(b.supports.len(), 5);
        assert!(b.supports[..4].iter().all(|s| s.kind == SupportKind::Shelf && s.headroom > 0.3));
    }
}
