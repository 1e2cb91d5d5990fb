//! The office: a ~6.5 × 2.5 m working office after the paper's (§4) — three desks with
//! monitors, keyboards and office chairs along one wall, shelves and a cabinet along the
//! other, people walking the corridor and sitting at desks in the change runs. Things left
//! behind: papers, chargers, bottles, gloves, backpacks, lunch boxes.

use std::f32::consts::PI;

use super::config::Environment;
use super::geometry::V3;
use super::models;
use super::scene::Resting;
use super::site::{Site, SiteBuilder, Stop, Wall, lamp_grid};
use super::texture::{Material, Pattern};
use crate::classes::ObjectClass as C;

/// Room size, metres.
pub const ROOM: V3 = V3::new(6.5, 2.5, 2.7);

/// Desk centres along x.
const DESKS_X: [f32; 3] = [1.0, 2.6, 4.2];

/// Builds the office for `seed`.
pub fn build(seed: u64) -> Site {
    let mats = [
        Material::new([0.85, 0.85, 0.82], Pattern::Plain),
        Material::new([0.7, 0.76, 0.82], Pattern::Mottled),
        Material::new([0.86, 0.84, 0.78], Pattern::Mottled),
        Material::new([0.82, 0.83, 0.8], Pattern::Stripes),
        Material::new([0.45, 0.45, 0.43], Pattern::Tiles),
        Material::new([0.9, 0.9, 0.88], Pattern::Panels),
    ];
    let mut b = SiteBuilder::new(Environment::Office, ROOM, mats, seed);

    let m = models::door(&mut b.r, 0.9, 2.05);
    b.on_wall(m, C::Door, Wall::West, 0.9);
    b.on_wall(models::window(1.4, 1.0, 1.25), C::Window, Wall::North, 1.8);

    let mut desks = Vec::new();
    let mut chairs = Vec::new();
    for x in DESKS_X {
        let m = models::table(&mut b.r, 1.4, 0.65, 0.74, true);
        let desk = b.furniture_at_wall(m, C::Desk, Wall::North, x, 0.65);
        let m = models::monitor(&mut b.r, 0.55, 0.33);
        b.add(m, C::Monitor, [x + 0.1, 2.33, 0.74], 0.0, Resting::On { object: desk, support: 0 });
        let m = models::office_chair(&mut b.r);
        chairs.push(b.add(m, C::Chair, [x, 1.55, 0.0], PI, Resting::Floor));
        desks.push(desk);
    }
    let m = models::bookcase(&mut b.r, 1.2, 0.36, 1.8, 4);
    let shelf_a = b.furniture_at_wall(m, C::Shelf, Wall::South, 1.0, 0.36);
    let m = models::cabinet(&mut b.r, 1.2, 0.45, 0.9);
    let cabinet = b.furniture_at_wall(m, C::Cabinet, Wall::South, 2.8, 0.45);
    let m = models::bookcase(&mut b.r, 1.2, 0.32, 1.5, 3);
    let shelf_b = b.furniture_at_wall(m, C::Shelf, Wall::South, 4.4, 0.32);
    let m = models::bookcase(&mut b.r, 1.0, 0.38, 1.8, 4);
    let shelf_c = b.furniture_at_wall(m, C::Shelf, Wall::East, 1.25, 0.38);
    let m = models::plant(&mut b.r, true);
    b.add(m, C::Plant, [5.75, 0.4, 0.0], 0.4, Resting::Floor);
    let m = models::bin(&mut b.r);
    b.add(m, C::Bin, [5.25, 2.25, 0.0], 0.0, Resting::Floor);
    let m = models::bin(&mut b.r);
    b.add(m, C::Bin, [0.6, 2.2, 0.0], 0.0, Resting::Floor);

    b.poster(Wall::South, 2.8, 1.25, 0.7, 0.5, Some(C::Keyboard));
    b.poster(Wall::North, 4.2, 1.4, 0.5, 0.7, Some(C::Backpack));
    b.poster(Wall::East, 1.25, 1.9, 0.6, 0.5, Some(C::Bottle));
    b.poster(Wall::West, 2.0, 1.1, 0.4, 0.55, None);

    b.floor_zone([5.05, 1.45], [5.95, 2.4]);
    b.floor_zone([1.35, 1.3], [2.25, 1.75]);
    b.floor_zone([2.95, 1.3], [3.85, 1.75]);
    b.floor_zone([4.55, 1.3], [5.0, 1.75]);
    b.floor_zone([5.0, 0.3], [5.35, 0.5]);

    // Baseline clutter: every desk has its keyboard and a few things.
    for (k, &desk) in desks.iter().enumerate() {
        b.thing_on(C::Keyboard, desk, None);
        let extra: &[C] = match k {
            0 => &[C::Mug, C::Paper],
            1 => &[C::Notepad, C::Phone, C::Mug],
            _ => &[C::Paper, C::Bottle],
        };
        for &c in extra {
            b.thing_on(c, desk, None);
        }
    }
    for board in 0..4 {
        b.thing_on(C::Book, shelf_a, Some(board));
    }
    b.thing_on(C::LunchBox, shelf_a, Some(2));
    b.thing_on(C::Book, shelf_b, Some(1));
    b.thing_on(C::Bottle, shelf_b, Some(2));
    b.thing_on(C::Book, shelf_c, Some(2));
    b.thing_on(C::Charger, shelf_c, Some(3));
    b.thing_on(C::Paper, cabinet, None);
    b.thing_on(C::Charger, cabinet, None);
    b.thing_on_floor(C::Backpack, 1);
    for (shelf, boards) in [(shelf_a, 4), (shelf_b, 3), (shelf_c, 4)] {
        for board in 0..boards {
            b.thing_on(C::Book, shelf, Some(board));
        }
    }
    b.scatter(
        &[C::Paper, C::Mug, C::Bottle, C::Charger, C::Notepad, C::Book, C::LunchBox, C::Trash, C::Cable],
        10,
    );

    b.site.lamps = lamp_grid(ROOM, 3, 1);
    b.site.window_towards = Some(V3::new(0.2, 1.0, 0.8));
    let hold = 15;
    b.site.patrol = vec![
        Stop { at: [0.7, 0.8], look: Some([1.0, 2.3]), hold },
        Stop { at: [2.6, 0.8], look: Some([2.6, 2.3]), hold },
        Stop { at: [4.2, 0.8], look: Some([4.2, 2.3]), hold },
        Stop { at: [5.4, 0.8], look: Some([6.4, 1.25]), hold },
        Stop { at: [5.45, 1.05], look: Some([5.75, 0.4]), hold },
        Stop { at: [4.4, 1.0], look: Some([4.4, 0.0]), hold },
        Stop { at: [2.8, 1.0], look: Some([2.8, 0.0]), hold },
        Stop { at: [1.0, 1.0], look: Some([1.0, 0.0]), hold },
    ];
    b.site.walk_lines = vec![([0.6, 1.15], [5.7, 1.15]), ([5.7, 0.6], [5.7, 2.1])];
    b.site.seats = chairs;
    b.site.addable = vec![
        C::Paper,
        C::Charger,
        C::SodaBottle,
        C::Bottle,
        C::Glove,
        C::Backpack,
        C::LunchBox,
        C::Mug,
        C::Keyboard,
        C::Laptop,
        C::Trash,
        C::Phone,
    ];
    b.site
}
