//! Statistics of a run: how many objects, changes and posters it has, and how many pixels of
//! each class a patrol lap sees, split into static scenery versus changes.
//!
//! This is the raw material of the paper's Table 1 (clusters per query on unchanged versus
//! changed objects): a query that matches many static pixels (monitors for "electronics",
//! posters showing keyboards) will produce many unchanged clusters for the change filter to
//! throw away. The simulated detector's per-query counts are built on top of these.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::World;
use super::changes::is_thing;
use super::config::{Environment, RunSpec, WorldConfig};
use crate::classes::{ChangeKind, ObjectClass};
use crate::source::SourceError;

/// Frame step of [`run_stats`]: every 10th frame of the lap.
pub const DEFAULT_FRAME_STEP: u64 = 10;

/// Pixels of one class over the sampled frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassPixels {
    /// The class.
    pub class: ObjectClass,
    /// Objects of this class in the run's table (removed ones included).
    pub objects: usize,
    /// Pixels on objects that are not changes (unchanged, moved slightly, shifted).
    pub static_px: u64,
    /// Pixels on added objects (the changes).
    pub changed_px: u64,
    /// Pixels on people.
    pub transient_px: u64,
    /// Pixels on posters whose picture shows this class (detector bait).
    pub poster_depicting_px: u64,
}

/// The statistics of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunStats {
    /// Site.
    pub environment: Environment,
    /// Run.
    pub run: RunSpec,
    /// Seed.
    pub seed: u64,
    /// Image width of the sampled frames, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Frames rendered for the pixel counts.
    pub frames_sampled: u64,
    /// Every how many frames of the lap one was sampled.
    pub frame_step: u64,
    /// Objects in the table (room faces, furniture, posters, things, people, removed ones).
    pub objects: usize,
    /// Small things (what the queries look for), removed ones included.
    pub things: usize,
    /// Furniture.
    pub furniture: usize,
    /// Added objects (changes to find).
    pub added: usize,
    /// Added objects with at least one pixel in the sampled frames.
    pub added_seen: usize,
    /// Removed objects.
    pub removed: usize,
    /// Objects moved slightly.
    pub moved: usize,
    /// Furniture shifted.
    pub shifted: usize,
    /// People.
    pub transient: usize,
    /// Posters.
    pub posters: usize,
    /// Per class, in class order; classes with no objects and no pixels are left out.
    pub classes: Vec<ClassPixels>,
}

/// Statistics of `run` of `env` at 640 × 480 from the robot, every
/// [`DEFAULT_FRAME_STEP`]th frame of one lap.
pub fn run_stats(env: Environment, run: RunSpec, seed: u64) -> Result<RunStats, SourceError> {
    let cfg = WorldConfig { env, run, seed, ..WorldConfig::default() };
    run_stats_with(&cfg, DEFAULT_FRAME_STEP)
}

/// Statistics of the run of `cfg`, sampling every `frame_step`th frame of one lap.
pub fn run_stats_with(cfg: &WorldConfig, frame_step: u64) -> Result<RunStats, SourceError> {
    let world = World::new(cfg)?;
    let table = world.objects();
    let step = frame_step.max(1);
    let l = world.layout();
    let mut color = vec![0u8; l.color_len()];
    let mut depth = vec![0u8; l.depth_len()];
    let mut ids = vec![0u16; cfg.pixels()];
    let mut per_id = vec![0u64; table.objects.len() + 1];
    let mut sampled = 0;
    for i in (0..world.lap_len()).step_by(step as usize) {
        world.render(i, &mut color, &mut depth, &mut ids)?;
        for &id in &ids {
            if let Some(n) = per_id.get_mut(usize::from(id)) {
                *n += 1;
            }
        }
        sampled += 1;
    }
    let mut classes: BTreeMap<ObjectClass, ClassPixels> = BTreeMap::new();
    let row = |classes: &mut BTreeMap<ObjectClass, ClassPixels>, class: ObjectClass| {
        *classes.entry(class).or_insert(ClassPixels {
            class,
            objects: 0,
            static_px: 0,
            changed_px: 0,
            transient_px: 0,
            poster_depicting_px: 0,
        })
    };
    let count = |kind: ChangeKind| table.objects.iter().filter(|o| o.change == kind).count();
    let mut added_seen = 0;
    for o in &table.objects {
        let px = per_id.get(usize::from(o.id)).copied().unwrap_or(0);
        let mut r = row(&mut classes, o.class);
        r.objects += 1;
        match o.change {
            ChangeKind::Added => {
                r.changed_px += px;
                added_seen += usize::from(px > 0);
            }
            ChangeKind::Transient => r.transient_px += px,
            _ => r.static_px += px,
        }
        classes.insert(o.class, r);
        if let Some(d) = o.depicts {
            let mut r = row(&mut classes, d);
            r.poster_depicting_px += px;
            classes.insert(d, r);
        }
    }
    Ok(RunStats {
        environment: cfg.env,
        run: cfg.run,
        seed: cfg.seed,
        width_px: cfg.width_px,
        height_px: cfg.height_px,
        frames_sampled: sampled,
        frame_step: step,
        objects: table.objects.len(),
        things: table.objects.iter().filter(|o| is_thing(o.class)).count(),
        furniture: table.objects.iter().filter(|o| o.class.is_furniture()).count(),
        added: count(ChangeKind::Added),
        added_seen,
        removed: count(ChangeKind::Removed),
        moved: count(ChangeKind::MovedSlightly),
        shifted: count(ChangeKind::Shifted),
        transient: count(ChangeKind::Transient),
        posters: table.objects.iter().filter(|o| o.class == ObjectClass::Poster).count(),
        classes: classes.into_values().collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_add_up() {
        let cfg = WorldConfig {
            env: Environment::Presentation,
            run: RunSpec::Change(1),
            width_px: 32,
            height_px: 24,
            ..WorldConfig::default()
        };
        let s = run_stats_with(&cfg, 100).unwrap();
        assert!(s.frames_sampled >= 3);
        assert_eq!(s.posters, 11);
        assert!((3..=6).contains(&s.added) && s.removed >= 1 && s.moved >= 1 && s.shifted >= 1);
        let total: u64 = s.classes.iter().map(|c| c.static_px + c.changed_px + c.transient_px).sum();
        assert_eq!(total, s.frames_sampled * 32 * 24);
        let poster = s.classes.iter().find(|c| c.class == ObjectClass::Poster).unwrap();
        let depicted: u64 = s.classes.iter().map(|c| c.poster_depicting_px).sum();
        assert!(depicted > 0 && depicted <= poster.static_px);
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<RunStats>(&json).unwrap(), s);
        assert!(run_stats(Environment::Home, RunSpec::Change(0), 1).is_err());
    }
}
