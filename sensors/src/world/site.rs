//! A site: one room, its furniture, posters, baseline clutter, lamps and patrol route, and the
//! placement rules shared by the baseline layouts and the change runs.
//!
//! The environments ([`super::home`], [`super::presentation`], [`super::office`]) only say
//! *what* goes where; this module turns that into named objects resting on real surfaces,
//! never overlapping one another, so that a change run can add a backpack "on the floor by
//! desk 2" and the ground truth box is exactly where the pixels are.

use std::collections::BTreeMap;

use super::config::Environment;
use super::geometry::V3;
use super::models;
use super::poster::{Picture, draw_poster};
use super::scene::{Model, ObjectSpec, Resting, Support, SupportKind, overlaps};
use super::texture::Material;
use crate::classes::ObjectClass;
use crate::rng::{self, SplitMix64};

/// A wall of the rectangular room.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wall {
    /// x = 0.
    West,
    /// x = room x.
    East,
    /// y = 0.
    South,
    /// y = room y.
    North,
}

/// One stop of the patrol route: drive to `at`, optionally turn to look at `look` and hold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    /// Position on the floor, metres.
    pub at: [f32; 2],
    /// Point to turn towards on arrival.
    pub look: Option<[f32; 2]>,
    /// Frames to hold the look.
    pub hold: u32,
}

/// A site as laid out for its baseline run.
#[derive(Debug)]
pub struct Site {
    /// Which environment.
    pub env: Environment,
    /// Room size x, y, z, metres (origin in the south-west floor corner).
    pub room: V3,
    /// Materials of the faces: west, east, south, north walls, floor, ceiling.
    pub room_materials: [Material; 6],
    /// Every object of the baseline (structure on walls, furniture, posters, things).
    pub objects: Vec<ObjectSpec>,
    /// Free floor areas where things may be put (world frame).
    pub floor_zones: Vec<Support>,
    /// Ceiling lamp positions.
    pub lamps: Vec<V3>,
    /// Direction towards the sun through the window, if there is one.
    pub window_towards: Option<V3>,
    /// The patrol route (a closed loop: the last stop leads back to the first).
    pub patrol: Vec<Stop>,
    /// Classes change runs add.
    pub addable: Vec<ObjectClass>,
    /// Poster pictures.
    pub pictures: Vec<Picture>,
    /// Lines people walk along (office).
    pub walk_lines: Vec<([f32; 2], [f32; 2])>,
    /// Objects (chairs) people may sit on.
    pub seats: Vec<usize>,
}

/// Builds a [`Site`]: names objects, puts them against walls, on surfaces, on the floor.
pub struct SiteBuilder {
    /// The site under construction.
    pub site: Site,
    /// The layout's random stream.
    pub r: SplitMix64,
    counters: BTreeMap<ObjectClass, u32>,
    seed: u64,
}

impl SiteBuilder {
    /// An empty room of `room` metres.
    pub fn new(env: Environment, room: V3, room_materials: [Material; 6], seed: u64) -> Self {
        Self {
            site: Site {
                env,
                room,
                room_materials,
                objects: Vec::new(),
                floor_zones: Vec::new(),
                lamps: Vec::new(),
                window_towards: None,
                patrol: Vec::new(),
                addable: Vec::new(),
                pictures: Vec::new(),
                walk_lines: Vec::new(),
                seats: Vec::new(),
            },
            r: SplitMix64::new(rng::hash(&[seed, env.code(), 0x517e])),
            counters: BTreeMap::new(),
            seed,
        }
    }

    /// The next free name of `class`: `mug-1`, `mug-2`, ...
    pub fn name(&mut self, class: ObjectClass) -> String {
        let k = self.counters.entry(class).or_insert(0);
        *k += 1;
        format!("{}-{k}", class.name().replace('_', "-"))
    }

    /// Adds `model` as a new object standing at `(x, y)` on height `z`, turned by `yaw`.
    pub fn add(
        &mut self,
        model: Model,
        class: ObjectClass,
        at: impl Into<V3>,
        yaw: f32,
        resting: Resting,
    ) -> usize {
        let name = self.name(class);
        let mut o = model.into_object(name, class);
        o.origin = at.into();
        o.yaw = yaw;
        o.resting = resting;
        self.site.objects.push(o);
        self.site.objects.len() - 1
    }

    /// Origin and yaw of a model of depth `depth` standing with its back against `wall`,
    /// centred at `along` (x for north/south walls, y for east/west walls), front into the room.
    pub fn against(&self, wall: Wall, along: f32, depth: f32) -> ([f32; 2], f32) {
        use std::f32::consts::{FRAC_PI_2, PI};
        let [x, y, _] = self.site.room.to_array();
        let h = depth * 0.5;
        match wall {
            Wall::North => ([along, y - h], 0.0),
            Wall::South => ([along, h], PI),
            Wall::East => ([x - h, along], -FRAC_PI_2),
            Wall::West => ([h, along], FRAC_PI_2),
        }
    }

    /// Adds furniture against a wall.
    pub fn furniture_at_wall(
        &mut self,
        model: Model,
        class: ObjectClass,
        wall: Wall,
        along: f32,
        depth: f32,
    ) -> usize {
        let (p, yaw) = self.against(wall, along, depth);
        self.add(model, class, [p[0], p[1], 0.0], yaw, Resting::Floor)
    }

    /// Adds a flat item (door, window, poster) whose back (local y = 0) lies on `wall`.
    pub fn on_wall(&mut self, model: Model, class: ObjectClass, wall: Wall, along: f32) -> usize {
        let (p, yaw) = self.against(wall, along, 0.0);
        self.add(model, class, [p[0], p[1], 0.0], yaw, Resting::Wall)
    }

    /// Hangs a poster `w × h` from height `z0` on `wall` whose picture shows `depicts`.
    pub fn poster(
        &mut self,
        wall: Wall,
        along: f32,
        z0: f32,
        w: f32,
        h: f32,
        depicts: Option<ObjectClass>,
    ) -> usize {
        let index = self.site.pictures.len();
        let texels_w = 72;
        let texels_h = ((texels_w as f32) * h / w).round().max(8.0) as usize;
        let seed = rng::hash(&[self.seed, self.site.env.code(), index as u64]);
        self.site.pictures.push(draw_poster(seed, depicts, texels_w, texels_h));
        let o = self.on_wall(models::poster(index as u16, w, h, z0), ObjectClass::Poster, wall, along);
        self.site.objects[o].depicts = depicts;
        o
    }

    /// Adds a free floor zone (world rectangle) for things.
    pub fn floor_zone(&mut self, min: [f32; 2], max: [f32; 2]) {
        self.site.floor_zones.push(Support { kind: SupportKind::Floor, z: 0.0, min, max, headroom: 2.0 });
    }

    /// Puts a new thing of `class` on a random free spot of `object`'s supports (all of them
    /// when `support` is `None`). `None` when nothing fits.
    pub fn thing_on(&mut self, class: ObjectClass, object: usize, support: Option<usize>) -> Option<usize> {
        let n = self.site.objects.get(object)?.supports.len();
        let choices: Vec<usize> = match support {
            Some(s) => vec![s],
            None => (0..n).collect(),
        };
        let targets: Vec<Resting> =
            choices.into_iter().map(|support| Resting::On { object, support }).collect();
        self.thing_at(class, &targets)
    }

    /// Puts a new thing of `class` on a random free spot of floor zone `zone`.
    pub fn thing_on_floor(&mut self, class: ObjectClass, zone: usize) -> Option<usize> {
        self.thing_at(class, &[Resting::FloorZone(zone)])
    }

    /// Puts `count` more things of random classes from `classes` on random surfaces that
    /// suit them (furniture supports and floor zones): the seed-dependent part of the clutter.
    pub fn scatter(&mut self, classes: &[ObjectClass], count: usize) {
        let mut placed = 0;
        for _ in 0..count * 4 {
            if placed == count || classes.is_empty() {
                break;
            }
            let class = classes[(self.r.next_u64() % classes.len() as u64) as usize];
            let mut targets = Vec::new();
            for (object, o) in self.site.objects.iter().enumerate() {
                for (support, s) in o.supports.iter().enumerate() {
                    if models::fits_on(class, s.kind) {
                        targets.push(Resting::On { object, support });
                    }
                }
            }
            if models::fits_on(class, SupportKind::Floor) {
                targets.extend((0..self.site.floor_zones.len()).map(Resting::FloorZone));
            }
            placed += usize::from(self.thing_at(class, &targets).is_some());
        }
    }

    fn thing_at(&mut self, class: ObjectClass, targets: &[Resting]) -> Option<usize> {
        let name =
            format!("{}-{}", class.name().replace('_', "-"), self.counters.get(&class).map_or(1, |k| k + 1));
        let mut r = self.r.clone();
        let placed = place_thing(&self.site, &self.site.objects, class, name, targets, &mut r);
        self.r = r;
        let o = placed?;
        self.name(class);
        self.site.objects.push(o);
        Some(self.site.objects.len() - 1)
    }
}

/// Support surface `resting` in world coordinates (floor zones, or an object's support
/// turned and moved with the object).
pub fn surface(site: &Site, objects: &[ObjectSpec], resting: Resting) -> Option<Support> {
    match resting {
        Resting::FloorZone(z) => site.floor_zones.get(z).copied(),
        Resting::On { object, support } => {
            let o = objects.get(object)?;
            let s = o.supports.get(support)?;
            let (z, min, max) = o.world_support(support)?;
            Some(Support { kind: s.kind, z, min, max, headroom: s.headroom })
        }
        Resting::Floor | Resting::Wall => None,
    }
}

/// Is `resting` a floor position (anything standing on the floor competes for space)?
fn on_floor(r: Resting) -> bool {
    matches!(r, Resting::Floor | Resting::FloorZone(_))
}

/// Whether `o` fits on its surface `resting` without overlapping anything else there.
pub fn fits(site: &Site, objects: &[ObjectSpec], o: &ObjectSpec, skip: Option<usize>) -> bool {
    let Some(Support { min, max, headroom, .. }) = surface(site, objects, o.resting) else {
        return false;
    };
    let (lo, hi) = o.local_bounds();
    if hi.z - lo.z > headroom {
        return false;
    }
    let fp = o.footprint();
    let margin = 0.005;
    if fp.0[0] < min[0] - margin
        || fp.0[1] < min[1] - margin
        || fp.1[0] > max[0] + margin
        || fp.1[1] > max[1] + margin
    {
        return false;
    }
    objects.iter().enumerate().all(|(k, other)| {
        let same = other.resting == o.resting || (on_floor(other.resting) && on_floor(o.resting));
        Some(k) == skip || !same || !overlaps(fp, other.footprint(), 0.02)
    })
}

/// A new object of `class` named `name`, put at a random free spot of one of `targets`
/// (tried in random order), or `None` when nothing fits after a bounded number of tries.
pub fn place_thing(
    site: &Site,
    objects: &[ObjectSpec],
    class: ObjectClass,
    name: String,
    targets: &[Resting],
    r: &mut SplitMix64,
) -> Option<ObjectSpec> {
    const TRIES: usize = 40;
    if targets.is_empty() {
        return None;
    }
    for _ in 0..TRIES {
        let resting = targets[(r.next_u64() % targets.len() as u64) as usize];
        let Support { kind, z, min, max, .. } = surface(site, objects, resting)?;
        let owner_yaw = match resting {
            Resting::On { object, .. } => objects.get(object).map_or(0.0, |o| o.yaw),
            _ => 0.0,
        };
        let model = models::thing(class, r, kind);
        let mut o = model.into_object(name.clone(), class);
        o.resting = resting;
        o.yaw = match kind {
            // Upright rows of books face the front of their shelf.
            SupportKind::Shelf => owner_yaw + (r.next_f64() as f32 - 0.5) * 0.1,
            _ => owner_yaw + (r.next_f64() as f32 - 0.5) * std::f32::consts::TAU,
        };
        let fx = r.next_f64() as f32;
        let fy = r.next_f64() as f32;
        o.origin = V3::new(min[0] + fx * (max[0] - min[0]), min[1] + fy * (max[1] - min[1]), z);
        // Re-centre the footprint on the sampled point (models need not be centred).
        let (lo, hi) = o.footprint();
        let c = [(lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5];
        o.origin.x += o.origin.x - c[0];
        o.origin.y += o.origin.y - c[1];
        if fits(site, objects, &o, None) {
            return Some(o);
        }
    }
    None
}

/// Lamp positions on a regular grid under the ceiling: `nx × ny` lamps.
pub fn lamp_grid(room: V3, nx: usize, ny: usize) -> Vec<V3> {
    let mut out = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            out.push(V3::new(
                room.x * (i as f32 + 0.5) / nx as f32,
                room.y * (j as f32 + 0.5) / ny as f32,
                room.z - 0.15,
            ));
        }
    }
    out
}
