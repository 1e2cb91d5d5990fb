//! What distinguishes a change run from its site's baseline: things added (the changes to
//! find), things removed, things nudged by a few centimetres, furniture shifted by one to
//! three, and, in the office, people at work.
//!
//! Only *added* things are changes to report. The others are the nuisances that make change
//! detection hard in practice (the paper's §4: "natural variations in object placement, while
//! maintaining a largely stable scene structure"): a mug moved 4 cm is the same mug, and a
//! chair pushed 2 cm is the same chair. Everything is drawn from `(seed, environment, run)`;
//! baseline objects keep their names and order in every run, so ids and names line up.

use super::config::RunSpec;
use super::geometry::{Part, V3};
use super::models::fits_on;
use super::people::{Activity, Person};
use super::scene::{ObjectSpec, Resting, SupportKind, wrap_angle};
use super::site::{Site, fits, place_thing};
use super::visibility::Views;
use crate::classes::{ChangeKind, ObjectClass};
use crate::rng::{self, SplitMix64};

/// Sampled robot views (of [`Views`]) in which an added thing must be visible.
pub const MIN_VIEWS: usize = 3;
/// Object id standing for a candidate addition in visibility checks.
const CANDIDATE: u16 = u16::MAX;

/// The objects of one run.
#[derive(Debug, Clone)]
pub struct RunScene {
    /// The site's objects (same order in every run), then the added ones.
    pub objects: Vec<ObjectSpec>,
    /// How each object relates to the baseline (parallel to `objects`).
    pub kinds: Vec<ChangeKind>,
    /// People present during the run.
    pub people: Vec<Person>,
}

/// Is `class` a small thing (what changes), as opposed to structure, furniture, posters, people?
pub fn is_thing(class: ObjectClass) -> bool {
    !class.is_structure()
        && !class.is_furniture()
        && !matches!(class, ObjectClass::Poster | ObjectClass::Person)
}

fn uniform(r: &mut SplitMix64, lo: f64, hi: f64) -> f32 {
    (lo + (hi - lo) * r.next_f64()) as f32
}

/// Picks up to `n` distinct items of `from` (order random).
fn choose(r: &mut SplitMix64, mut from: Vec<usize>, n: usize) -> Vec<usize> {
    // Fisher-Yates on the prefix.
    let n = n.min(from.len());
    for i in 0..n {
        let j = i + (r.next_u64() % (from.len() - i) as u64) as usize;
        from.swap(i, j);
    }
    from.truncate(n);
    from
}

fn supports_something(objects: &[ObjectSpec], k: usize) -> bool {
    objects.iter().any(|o| matches!(o.resting, Resting::On { object, .. } if object == k))
}

/// The objects of `run` of `site`.
pub fn apply(site: &Site, run: RunSpec, seed: u64) -> RunScene {
    let mut objects = site.objects.clone();
    let mut kinds = vec![ChangeKind::Unchanged; objects.len()];
    let RunSpec::Change(n) = run else {
        return RunScene { objects, kinds, people: Vec::new() };
    };
    let mut r = SplitMix64::new(rng::hash(&[seed, site.env.code(), u64::from(n), 0xc4a9]));

    // People first: a seat someone sits on is neither shifted nor cluttered.
    let mut people = Vec::new();
    let mut occupied = Vec::new();
    if !site.walk_lines.is_empty() {
        let walkers = 1 + (r.next_u64() % 2) as usize;
        for line in choose(&mut r, (0..site.walk_lines.len()).collect(), walkers) {
            let (a, b) = site.walk_lines[line];
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            let offset_m = uniform(&mut r, 0.0, 2.0 * f64::from(len));
            let name = format!("person-{}", people.len() + 1);
            people.push(Person::new(name, Activity::Walking { a, b, offset_m }, &mut r));
        }
        let sitters = 1 + (r.next_u64() % 2) as usize;
        for seat in choose(&mut r, site.seats.clone(), sitters) {
            let Some((z, min, max)) = objects[seat].world_support(0) else {
                continue;
            };
            let centre = V3::new((min[0] + max[0]) * 0.5, (min[1] + max[1]) * 0.5, z);
            let name = format!("person-{}", people.len() + 1);
            people.push(Person::new(
                name,
                Activity::Sitting { seat: centre, yaw: objects[seat].yaw },
                &mut r,
            ));
            occupied.push(seat);
        }
    }

    // Furniture standing free on the floor, carrying nothing, shifted by 1-3 cm.
    let free: Vec<usize> = (0..objects.len())
        .filter(|&k| {
            objects[k].class.is_furniture()
                && objects[k].resting == Resting::Floor
                && !supports_something(&objects, k)
                && !occupied.contains(&k)
        })
        .collect();
    let room = site.room;
    let n_shift = 1 + (r.next_u64() % 3) as usize;
    for k in choose(&mut r, free, n_shift) {
        let (lo, hi) = objects[k].footprint();
        let at_wall = lo[0] < 0.05 || lo[1] < 0.05 || hi[0] > room.x - 0.05 || hi[1] > room.y - 0.05;
        let a = uniform(&mut r, 0.0, std::f64::consts::TAU);
        let d = uniform(&mut r, 0.01, 0.03);
        let mut delta = [d * a.cos(), d * a.sin()];
        // Never into a wall: flip the component that would cross it.
        if lo[0] + delta[0] < 0.0 || hi[0] + delta[0] > room.x {
            delta[0] = -delta[0];
        }
        if lo[1] + delta[1] < 0.0 || hi[1] + delta[1] > room.y {
            delta[1] = -delta[1];
        }
        let o = &mut objects[k];
        o.origin.x += delta[0];
        o.origin.y += delta[1];
        if !at_wall {
            o.yaw = wrap_angle(o.yaw + uniform(&mut r, -0.02, 0.02));
        }
        kinds[k] = ChangeKind::Shifted;
    }
    let shifted: Vec<usize> = (0..objects.len()).filter(|&k| kinds[k] == ChangeKind::Shifted).collect();

    // Things taken away.
    let things: Vec<usize> = (0..objects.len()).filter(|&k| is_thing(objects[k].class)).collect();
    let n_removed = (1 + (r.next_u64() % 3) as usize).min(things.len() / 3);
    for k in choose(&mut r, things.clone(), n_removed) {
        kinds[k] = ChangeKind::Removed;
    }

    // Things nudged by a few centimetres (and turned a little) on their surface.
    let left: Vec<usize> = things.into_iter().filter(|&k| kinds[k] == ChangeKind::Unchanged).collect();
    let n_moved = 2 + (r.next_u64() % 2) as usize;
    for k in choose(&mut r, left, n_moved) {
        for _ in 0..12 {
            let mut moved = objects[k].clone();
            let a = uniform(&mut r, 0.0, std::f64::consts::TAU);
            let d = uniform(&mut r, 0.02, 0.06);
            moved.origin.x += d * a.cos();
            moved.origin.y += d * a.sin();
            let on_shelf = matches!(moved.resting, Resting::On { object, support }
                if objects[object].supports.get(support).is_some_and(|s| s.kind == SupportKind::Shelf));
            let turn = if on_shelf { 0.05 } else { 0.25 };
            moved.yaw = wrap_angle(moved.yaw + uniform(&mut r, -turn, turn));
            if fits(site, &objects, &moved, Some(k)) {
                objects[k] = moved;
                kinds[k] = ChangeKind::MovedSlightly;
                break;
            }
        }
    }

    // New things: the changes to find, each where the robot's patrol sees it in a few views.
    let views = Views::robot(site);
    let mut parts: Vec<Part> = objects
        .iter()
        .zip(&kinds)
        .enumerate()
        .filter(|(_, (_, kind))| **kind != ChangeKind::Removed)
        .flat_map(|(k, (o, _))| o.world_parts(k as u16 + 1).collect::<Vec<_>>())
        .collect();
    let wanted = 3 + (r.next_u64() % 4) as usize;
    let mut added = 0;
    let mut tries = 0;
    while added < wanted && tries < 20 * wanted && !site.addable.is_empty() {
        tries += 1;
        let class = site.addable[(r.next_u64() % site.addable.len() as u64) as usize];
        let mut targets = Vec::new();
        for (k, o) in objects.iter().enumerate() {
            if kinds[k] == ChangeKind::Removed || shifted.contains(&k) || occupied.contains(&k) {
                continue;
            }
            for (s, sup) in o.supports.iter().enumerate() {
                if fits_on(class, sup.kind) {
                    targets.push(Resting::On { object: k, support: s });
                }
            }
        }
        if fits_on(class, SupportKind::Floor) {
            targets.extend((0..site.floor_zones.len()).map(Resting::FloorZone));
        }
        let name = format!("{}-r{n}-{}", class.name().replace('_', "-"), added + 1);
        if let Some(o) = place_thing(site, &objects, class, name, &targets, &mut r) {
            let own: Vec<Part> = o.world_parts(CANDIDATE).collect();
            if views.object_views(&parts, &own, CANDIDATE) < MIN_VIEWS {
                continue;
            }
            parts.extend(o.world_parts(objects.len() as u16 + 1));
            objects.push(o);
            kinds.push(ChangeKind::Added);
            added += 1;
        }
    }
    RunScene { objects, kinds, people }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::config::Environment;
    use crate::world::site_for;

    #[test]
    fn change_runs_change_and_baselines_do_not() {
        for env in Environment::ALL {
            let site = site_for(env, 4);
            let base = apply(&site, RunSpec::Baseline, 4);
            assert!(base.kinds.iter().all(|k| *k == ChangeKind::Unchanged));
            assert!(base.people.is_empty());
            for n in 1..=3 {
                let run = apply(&site, RunSpec::Change(n), 4);
                let count = |kind| run.kinds.iter().filter(|k| **k == kind).count();
                assert!((3..=6).contains(&count(ChangeKind::Added)), "{env} change{n}");
                assert!(count(ChangeKind::Removed) >= 1, "{env} change{n}");
                assert!(count(ChangeKind::MovedSlightly) >= 1, "{env} change{n}");
                assert!(count(ChangeKind::Shifted) >= 1, "{env} change{n}");
                assert_eq!(!run.people.is_empty(), env == Environment::Office, "{env} change{n}");
                // Baseline objects keep their names and order.
                for (a, b) in base.objects.iter().zip(&run.objects) {
                    assert_eq!(a.name, b.name);
                }
                // Moved things moved a few centimetres, shifted furniture at most 3.
                for (k, kind) in run.kinds.iter().enumerate().take(base.objects.len()) {
                    let (a, b) = (base.objects[k].origin, run.objects[k].origin);
                    let d = (a.x - b.x).hypot(a.y - b.y);
                    match kind {
                        ChangeKind::MovedSlightly => assert!((0.019..=0.061).contains(&d), "{d}"),
                        ChangeKind::Shifted => assert!((0.009..=0.031).contains(&d), "{d}"),
                        _ => assert_eq!(d, 0.0),
                    }
                }
                let again = apply(&site, RunSpec::Change(n), 4);
                assert_eq!(again.objects, run.objects);
            }
        }
    }
}
