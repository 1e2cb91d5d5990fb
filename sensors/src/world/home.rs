//! The home: a ~5 × 4 m living room after the paper's "Home 1" (§4) — sofa, coffee table, TV
//! on a stand, bookcase, sideboard, plants; clothing, blankets, dishes, mugs, toys, cables and
//! books lying around; a framed picture of a fruit bowl that a "dishes" query will flag.

use std::f32::consts::PI;

use super::config::Environment;
use super::geometry::V3;
use super::models;
use super::scene::Resting;
use super::site::{Site, SiteBuilder, Stop, Wall, lamp_grid};
use super::texture::{Material, Pattern};
use crate::classes::ObjectClass as C;

/// Room size, metres.
pub const ROOM: V3 = V3::new(5.0, 4.0, 2.6);

/// Builds the home for `seed`.
pub fn build(seed: u64) -> Site {
    let mats = [
        Material::new([0.62, 0.7, 0.8], Pattern::Stripes),
        Material::new([0.82, 0.74, 0.6], Pattern::Mottled),
        Material::new([0.86, 0.82, 0.72], Pattern::Mottled),
        Material::new([0.75, 0.8, 0.7], Pattern::Stripes),
        Material::new([0.6, 0.42, 0.26], Pattern::Planks),
        Material::new([0.92, 0.92, 0.9], Pattern::Plain),
    ];
    let mut b = SiteBuilder::new(Environment::Home, ROOM, mats, seed);

    // Structure on the walls.
    let m = models::door(&mut b.r, 0.85, 2.05);
    b.on_wall(m, C::Door, Wall::West, 0.75);
    b.on_wall(models::window(0.9, 1.25, 0.9), C::Window, Wall::South, 0.9);

    // Furniture.
    let m = models::sofa(&mut b.r, 2.0, 0.85);
    let sofa = b.furniture_at_wall(m, C::Sofa, Wall::North, 2.3, 0.85);
    let m = models::coffee_table(&mut b.r, 1.0, 0.55);
    let table = b.add(m, C::Table, [2.3, 2.3, 0.0], 0.0, Resting::Floor);
    let m = models::cabinet(&mut b.r, 1.4, 0.45, 0.5);
    let tv_stand = b.furniture_at_wall(m, C::Cabinet, Wall::South, 2.3, 0.45);
    let m = models::monitor(&mut b.r, 1.1, 0.62);
    b.add(m, C::Monitor, [2.3, 0.26, 0.5], PI, Resting::On { object: tv_stand, support: 0 });
    let m = models::cabinet(&mut b.r, 1.2, 0.42, 0.8);
    let sideboard = b.furniture_at_wall(m, C::Cabinet, Wall::East, 2.2, 0.42);
    let m = models::bookcase(&mut b.r, 1.0, 0.34, 1.9, 4);
    let shelf = b.furniture_at_wall(m, C::Shelf, Wall::West, 2.0, 0.34);
    let m = models::plant(&mut b.r, true);
    b.add(m, C::Plant, [4.62, 3.62, 0.0], 0.3, Resting::Floor);
    let m = models::plant(&mut b.r, false);
    b.add(m, C::Plant, [0.35, 3.65, 0.0], 1.0, Resting::Floor);
    let m = models::floor_lamp(&mut b.r);
    b.add(m, C::Lamp, [4.6, 0.4, 0.0], 0.0, Resting::Floor);
    let m = models::bin(&mut b.r);
    b.add(m, C::Bin, [3.62, 3.75, 0.0], 0.0, Resting::Floor);

    // Pictures.
    b.poster(Wall::North, 2.3, 1.2, 0.8, 0.55, Some(C::Dish));
    b.poster(Wall::East, 2.2, 1.3, 0.55, 0.75, Some(C::Clothing));
    b.poster(Wall::West, 3.2, 1.2, 0.5, 0.7, None);

    // Free floor.
    b.floor_zone([1.5, 0.5], [3.1, 0.78]);
    b.floor_zone([4.2, 1.45], [4.55, 3.0]);
    b.floor_zone([0.4, 1.4], [0.85, 3.3]);
    b.floor_zone([1.55, 1.5], [3.55, 1.95]);
    b.floor_zone([2.9, 1.95], [3.55, 2.55]);
    b.floor_zone([3.35, 3.3], [4.3, 3.9]);

    // Baseline clutter.
    for c in [C::Blanket, C::Clothing, C::Toy] {
        b.thing_on(c, sofa, None);
    }
    for c in [C::Mug, C::Mug, C::Dish, C::Book] {
        b.thing_on(c, table, None);
    }
    for board in 0..4 {
        b.thing_on(C::Book, shelf, Some(board));
    }
    b.thing_on(C::Toy, shelf, Some(1));
    b.thing_on(C::Dish, shelf, Some(2));
    b.thing_on(C::Dish, sideboard, None);
    b.thing_on(C::Book, sideboard, None);
    b.thing_on(C::Cable, tv_stand, None);
    b.thing_on_floor(C::Toy, 3);
    b.thing_on_floor(C::Cable, 0);
    b.thing_on_floor(C::Clothing, 2);
    for board in 0..3 {
        b.thing_on(C::Book, shelf, Some(board));
    }
    b.scatter(&[C::Clothing, C::Dish, C::Mug, C::Toy, C::Cable, C::Book, C::Blanket, C::Paper, C::Bottle], 8);

    b.site.lamps = lamp_grid(ROOM, 2, 1);
    b.site.window_towards = Some(V3::new(0.3, -1.0, 0.7));
    let hold = 18;
    b.site.patrol = vec![
        Stop { at: [1.2, 1.15], look: Some([0.2, 2.0]), hold },
        Stop { at: [2.4, 1.15], look: Some([2.3, 0.2]), hold },
        Stop { at: [3.9, 1.15], look: Some([4.8, 2.2]), hold },
        Stop { at: [3.9, 2.85], look: Some([2.3, 2.3]), hold },
        Stop { at: [2.4, 2.85], look: Some([2.3, 3.8]), hold },
        Stop { at: [1.2, 2.85], look: Some([2.3, 2.2]), hold },
    ];
    b.site.addable =
        vec![C::Clothing, C::Dish, C::Mug, C::Toy, C::Cable, C::Book, C::Blanket, C::Laptop, C::Jacket];
    b.site
}
