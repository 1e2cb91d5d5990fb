//! The presentation space: a ~4 × 4 m lecture room after the paper's (§4) — a table with
//! chairs, a low cabinet, and posters on every wall whose pictures (keyboards, phones,
//! bottles, jackets, ...) "generate significant false positive detections with all
//! classifiers". Things left behind: phones, chargers, notepads, bags, soda bottles, hats,
//! gloves, jackets.

use std::f32::consts::PI;

use super::config::Environment;
use super::geometry::V3;
use super::models;
use super::scene::Resting;
use super::site::{Site, SiteBuilder, Stop, Wall, lamp_grid};
use super::texture::{Material, Pattern};
use crate::classes::ObjectClass as C;

/// Room size, metres.
pub const ROOM: V3 = V3::new(4.0, 4.0, 3.0);

/// What the posters show, wall by wall (`None`: text and shapes only).
const DEPICTS: [Option<C>; 11] = [
    Some(C::Keyboard),
    Some(C::Phone),
    Some(C::SodaBottle),
    Some(C::Jacket),
    Some(C::Laptop),
    Some(C::Backpack),
    None,
    Some(C::Glove),
    Some(C::Hat),
    Some(C::Bottle),
    Some(C::Charger),
];

/// Builds the presentation space for `seed`.
pub fn build(seed: u64) -> Site {
    let mats = [
        Material::new([0.8, 0.8, 0.78], Pattern::Mottled),
        Material::new([0.62, 0.38, 0.3], Pattern::Brick),
        Material::new([0.78, 0.8, 0.84], Pattern::Mottled),
        Material::new([0.84, 0.82, 0.76], Pattern::Mottled),
        Material::new([0.35, 0.38, 0.45], Pattern::Carpet),
        Material::new([0.9, 0.9, 0.88], Pattern::Panels),
    ];
    let mut b = SiteBuilder::new(Environment::Presentation, ROOM, mats, seed);

    let m = models::door(&mut b.r, 0.9, 2.1);
    b.on_wall(m, C::Door, Wall::West, 0.9);

    let m = models::table(&mut b.r, 1.6, 0.8, 0.74, true);
    let table = b.add(m, C::Table, [2.0, 2.2, 0.0], 0.0, Resting::Floor);
    let mut chairs = Vec::new();
    for (x, y, yaw) in [(1.6, 1.45, PI), (2.4, 1.45, PI), (1.6, 2.95, 0.0), (2.4, 2.95, 0.0)] {
        let m = models::chair(&mut b.r);
        chairs.push(b.add(m, C::Chair, [x, y, 0.0], yaw, Resting::Floor));
    }
    let m = models::cabinet(&mut b.r, 1.0, 0.45, 0.9);
    let cabinet = b.furniture_at_wall(m, C::Cabinet, Wall::South, 2.0, 0.45);
    let m = models::bin(&mut b.r);
    b.add(m, C::Bin, [3.7, 0.3, 0.0], 0.0, Resting::Floor);
    let m = models::plant(&mut b.r, false);
    b.add(m, C::Plant, [3.75, 3.75, 0.0], 0.0, Resting::Floor);

    // Posters on every wall: portrait and landscape, at eye height.
    let mut k = 0;
    let mut hang = |b: &mut SiteBuilder, wall: Wall, along: f32, portrait: bool| {
        let (w, h) = if portrait { (0.6, 0.85) } else { (0.85, 0.6) };
        let z0 = if portrait { 0.95 } else { 1.1 };
        b.poster(wall, along, z0, w, h, DEPICTS[k % DEPICTS.len()]);
        k += 1;
    };
    for (along, portrait) in [(0.8, true), (2.0, false), (3.2, true)] {
        hang(&mut b, Wall::North, along, portrait);
    }
    for (along, portrait) in [(0.8, false), (2.0, true), (3.2, false)] {
        hang(&mut b, Wall::East, along, portrait);
    }
    for (along, portrait) in [(0.7, true), (2.0, false), (3.3, true)] {
        hang(&mut b, Wall::South, along, portrait);
    }
    for (along, portrait) in [(2.3, true), (3.3, false)] {
        hang(&mut b, Wall::West, along, portrait);
    }

    b.floor_zone([0.95, 1.2], [1.15, 3.1]);
    b.floor_zone([2.85, 1.2], [3.05, 3.1]);
    b.floor_zone([0.4, 0.08], [1.4, 0.45]);
    b.floor_zone([2.6, 0.08], [3.45, 0.45]);
    b.floor_zone([0.4, 3.72], [3.4, 3.95]);
    b.floor_zone([3.65, 0.7], [3.95, 3.4]);

    for c in [C::Notepad, C::Notepad, C::Bottle, C::Charger, C::Paper] {
        b.thing_on(c, table, None);
    }
    b.thing_on(C::Bag, chairs[3], None);
    b.thing_on(C::Paper, cabinet, None);
    b.thing_on(C::SodaBottle, cabinet, None);
    b.thing_on_floor(C::Backpack, 3);
    b.scatter(&[C::Notepad, C::Paper, C::Bottle, C::SodaBottle, C::Charger, C::Bag, C::Trash, C::Phone], 10);

    b.site.lamps = lamp_grid(ROOM, 2, 2);
    let hold = 15;
    let centre = Some([2.0, 2.2]);
    b.site.patrol = vec![
        Stop { at: [0.65, 0.75], look: centre, hold },
        Stop { at: [2.0, 0.75], look: centre, hold },
        Stop { at: [3.35, 0.75], look: centre, hold },
        Stop { at: [3.35, 2.1], look: Some([4.0, 2.1]), hold },
        Stop { at: [3.35, 3.45], look: centre, hold },
        Stop { at: [2.0, 3.45], look: Some([2.0, 4.0]), hold },
        Stop { at: [0.65, 3.45], look: centre, hold },
        Stop { at: [0.65, 2.1], look: Some([0.0, 2.2]), hold },
    ];
    b.site.addable = vec![
        C::Phone,
        C::Charger,
        C::Notepad,
        C::Bag,
        C::SodaBottle,
        C::Hat,
        C::Glove,
        C::Jacket,
        C::Trash,
        C::Bottle,
        C::Laptop,
    ];
    b.site
}
