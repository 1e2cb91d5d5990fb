//! The synthetic world: the three sites of the paper (home, presentation space, office), their
//! baseline and change runs, a ray-cast RGB-D camera patrolling them, and the ground truth
//! that says what changed, per object and per pixel.
//!
//! No public RGB-D change-detection data can be fetched here, so this is how the pipeline is
//! developed, tested and evaluated; it is hard in the ways the paper's data was hard: posters
//! whose pictures fool the detector, look-alike furniture (monitors, bins, plants), lighting
//! that differs between runs, things nudged and furniture shifted a little (not changes),
//! people in the office, depth noise growing with range, optional odometry drift, change runs
//! that take another route than their baseline, an optional stereo depth sensor, and an
//! optional field light model (cast shadows, exposure and white balance that change between
//! runs, sensor noise, JPEG artefacts) with lighting-only runs in which nothing moved.
//!
//! Everything is a pure function of the [`WorldConfig`]: `(environment, run, seed)` decide the
//! scene, the frame index decides the camera, the people and the depth noise. Layout:
//! [`config`] (what a run is), [`site`] and the sites [`home`], [`presentation`], [`office`]
//! (what stands where), [`changes`] (what a change run does), [`models`], [`scene`],
//! [`geometry`], [`texture`], [`poster`], [`lighting`], [`shadow`], [`camera`], [`people`]
//! (how things look and move),
//! [`route`] (which way round), [`trajectory`] (the camera), [`render`] (the caster and the
//! Kinect-like depth model), [`stereo`] (the stereo depth model), [`source`] (the
//! [`crate::FrameSource`]), [`truth`], [`snapshot`], [`stats`] (what comes out).

pub mod camera;
pub mod changes;
pub mod config;
pub mod geometry;
pub mod home;
pub mod lighting;
pub mod models;
pub mod office;
pub mod people;
pub mod poster;
pub mod presentation;
pub mod render;
pub mod route;
pub mod scene;
pub mod shadow;
pub mod site;
pub mod snapshot;
pub mod source;
pub mod stats;
pub mod stereo;
pub mod texture;
pub mod trajectory;
pub mod truth;
pub mod visibility;

use std::path::PathBuf;

use ipc_types::FrameLayout;

pub use config::{DepthSensor, Environment, LightModel, PathKind, RunSpec, WorldConfig};
pub use render::Hit;
pub use route::Route;
pub use source::WorldSource;
pub use truth::GroundTruth;

use crate::classes::{ChangeKind, ObjectClass, ObjectInfo, ObjectTable};
use crate::rng;
use crate::source::{FrameMeta, Intrinsics, SourceError, WorldFromCamera, check_buffers};
use camera::CameraResponse;
use geometry::{Part, V3};
use lighting::Lighting;
use people::Person;
use render::{Renderer, Targets};
use scene::Resting;
use site::Site;
use texture::TextureBank;
use trajectory::Trajectory;

/// Metres per depth unit of every world frame (millimetres).
pub const DEPTH_M_PER_UNIT: f64 = 0.001;

/// Errors writing world outputs (ground truth, snapshots).
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] SourceError),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// JSON encoding failed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: serde_json::Error,
    },
    /// PNG encoding failed.
    #[error("{path}: {source}")]
    Png {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: png::EncodingError,
    },
}

/// The baseline layout of a site.
pub fn site_for(env: Environment, seed: u64) -> Site {
    match env {
        Environment::Home => home::build(seed),
        Environment::Presentation => presentation::build(seed),
        Environment::Office => office::build(seed),
    }
}

/// Names and classes of the six room faces, in face order (ids 1..=6).
const ROOM_FACES: [(&str, ObjectClass); 6] = [
    ("wall-west", ObjectClass::Wall),
    ("wall-east", ObjectClass::Wall),
    ("wall-south", ObjectClass::Wall),
    ("wall-north", ObjectClass::Wall),
    ("floor", ObjectClass::Floor),
    ("ceiling", ObjectClass::Ceiling),
];

/// Ids of the room faces (walls, floor, ceiling) are `1..=ROOM_FACE_IDS`.
pub const ROOM_FACE_IDS: u16 = 6;

fn room_face_info(face: usize, room: V3) -> ObjectInfo {
    let (name, class) = ROOM_FACES[face];
    let axis = face / 2;
    let mut centre = room.to_array().map(|v| f64::from(v) * 0.5);
    centre[axis] = if face % 2 == 1 { f64::from(room[axis]) } else { 0.0 };
    let mut extent = room.to_array().map(f64::from);
    extent[axis] = 0.0;
    ObjectInfo {
        id: face as u16 + 1,
        name: name.into(),
        class,
        depicts: None,
        centre_world_m: centre,
        extent_m: extent,
        yaw_rad: 0.0,
        change: ChangeKind::Unchanged,
    }
}

/// One run of one site, ready to render any frame.
pub struct World {
    cfg: WorldConfig,
    room: V3,
    table: ObjectTable,
    people: Vec<(Person, u16)>,
    renderer: Renderer,
    trajectory: Trajectory,
    route: route::RouteStops,
    lighting: Lighting,
    camera: Option<CameraResponse>,
    noise_seed: u64,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("cfg", &self.cfg)
            .field("objects", &self.table.objects.len())
            .field("people", &self.people.len())
            .field("lap_len", &self.trajectory.lap_len())
            .finish_non_exhaustive()
    }
}

impl World {
    /// Builds the run described by `cfg`: a few milliseconds, plus the lamps' shadow maps under
    /// the field light model (six 256² depth views per lamp, drawn once here).
    pub fn new(cfg: &WorldConfig) -> Result<Self, SourceError> {
        cfg.validate()?;
        let site = site_for(cfg.env, cfg.seed);
        // A lighting-only run keeps the baseline's objects; everything else is the change run's.
        let objects_of = if cfg.lighting_only { RunSpec::Baseline } else { cfg.run };
        let run = changes::apply(&site, objects_of, cfg.seed);
        let mut table = ObjectTable { objects: (0..6).map(|f| room_face_info(f, site.room)).collect() };
        let mut parts = Vec::new();
        let max_ids = usize::from(u16::MAX) - usize::from(ROOM_FACE_IDS);
        if run.objects.len() + run.people.len() > max_ids {
            return Err(SourceError::InvalidConfig(format!(
                "{} objects exceed the id space",
                run.objects.len()
            )));
        }
        for (k, (o, kind)) in run.objects.iter().zip(&run.kinds).enumerate() {
            let id = ROOM_FACE_IDS + 1 + k as u16;
            table.objects.push(o.info(id, *kind));
            if *kind != ChangeKind::Removed {
                parts.extend(o.world_parts(id));
            }
        }
        let mut people = Vec::with_capacity(run.people.len());
        for p in run.people {
            let id = table.objects.len() as u16 + 1;
            let (centre, extent) = p.bounds();
            table.objects.push(ObjectInfo {
                id,
                name: p.name.clone(),
                class: ObjectClass::Person,
                depicts: None,
                centre_world_m: centre.to_array().map(f64::from),
                extent_m: extent.to_array().map(f64::from),
                yaw_rad: 0.0,
                change: ChangeKind::Transient,
            });
            people.push((p, id));
        }
        let env_seed = rng::hash(&[cfg.seed, cfg.env.code()]);
        let lighting = Lighting::for_run(&site.lamps, site.window_towards, env_seed, cfg.run);
        let bank = TextureBank::new(env_seed, site.pictures);
        let mut renderer = Renderer::new(
            cfg.width_px as usize,
            cfg.height_px as usize,
            cfg.intrinsics(),
            site.room,
            site.room_materials,
            bank,
            lighting.shader(),
            parts,
        );
        renderer.set_depth_sensor(cfg.depth);
        let field = cfg.light == LightModel::Field;
        renderer.set_shadows(field);
        let camera = field.then(|| CameraResponse::for_run(env_seed, cfg.run));
        // The route avoids what stands on the floor in this run, as a robot's planner would.
        let obstacles = run
            .objects
            .iter()
            .zip(&run.kinds)
            .filter(|(o, k)| {
                **k != ChangeKind::Removed && matches!(o.resting, Resting::Floor | Resting::FloorZone(_))
            })
            .map(|(o, _)| o.footprint())
            .collect();
        let stops = route::stops_for(cfg.route(), &site.patrol, &route::Floor::new(site.room, obstacles));
        let trajectory = Trajectory::with_pace(
            &stops.stops,
            cfg.carry(),
            rng::hash(&[env_seed, u64::from(cfg.run.number())]),
            stops.pace,
        );
        let noise_seed = rng::hash(&[env_seed, u64::from(cfg.run.number()), 0xde9]);
        Ok(Self {
            cfg: *cfg,
            room: site.room,
            table,
            people,
            renderer,
            trajectory,
            route: stops,
            lighting,
            camera,
            noise_seed,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// Every object of the run (removed ones included, with no pixels), indexed by id.
    pub fn objects(&self) -> &ObjectTable {
        &self.table
    }

    /// Room size x, y, z, metres (world origin in the south-west floor corner, z up).
    pub fn room_m(&self) -> [f64; 3] {
        self.room.to_array().map(f64::from)
    }

    /// This run's lighting.
    pub fn lighting(&self) -> &Lighting {
        &self.lighting
    }

    /// The colour camera's response (field light model only).
    pub fn camera(&self) -> Option<&CameraResponse> {
        self.camera.as_ref()
    }

    /// Whether lamps cast shadows in this run.
    pub fn has_shadows(&self) -> bool {
        self.renderer.has_shadows()
    }

    /// Each lamp with the lit fraction of the point `p` (unit normal `n`) by its shadow map.
    pub fn lamp_visibility(&self, p: [f64; 3], n: [f64; 3]) -> Vec<([f64; 3], f32)> {
        let (p, n) = (V3::from(p.map(|v| v as f32)), V3::from(n.map(|v| v as f32)));
        self.renderer
            .lamp_visibility(p, n)
            .into_iter()
            .map(|(o, v)| (o.to_array().map(f64::from), v))
            .collect()
    }

    /// What the ray `o + t d` (world, `t` in units of `d`) hits first among the static parts
    /// and the room, by brute force.
    pub fn cast_ray(&self, o: [f64; 3], d: [f64; 3]) -> Hit {
        self.renderer.cast_brute(V3::from(o.map(|v| v as f32)), V3::from(d.map(|v| v as f32)), &[])
    }

    /// The stops this run's route visits (after any offset and its clamping) and its pace.
    pub fn route_stops(&self) -> &route::RouteStops {
        &self.route
    }

    /// Frames in one patrol lap.
    pub fn lap_len(&self) -> u64 {
        self.trajectory.lap_len()
    }

    /// Frames the source produces: the configured count, or one lap.
    pub fn frames(&self) -> u64 {
        if self.cfg.frames == 0 { self.lap_len() } else { self.cfg.frames }
    }

    /// The camera model.
    pub fn intrinsics(&self) -> Intrinsics {
        self.cfg.intrinsics()
    }

    /// The payload layout.
    pub fn layout(&self) -> FrameLayout {
        self.cfg.layout()
    }

    /// The true `world_from_camera` of frame `i`.
    pub fn true_pose(&self, i: u64) -> WorldFromCamera {
        self.trajectory.pose(i)
    }

    /// The pose frame `i`'s header carries (with odometry error when `pose_noise` is on).
    pub fn header_pose(&self, i: u64) -> WorldFromCamera {
        self.trajectory.header_pose(i, self.cfg.pose_noise)
    }

    /// Time of frame `i` since the start of the run, seconds.
    pub fn time_s(&self, i: u64) -> f64 {
        i as f64 / self.cfg.fps
    }

    /// Worker threads per frame (default: the machine's parallelism, at most 4).
    pub fn set_threads(&mut self, threads: usize) {
        self.renderer.set_threads(threads);
    }

    /// Worker threads per frame.
    pub fn render_threads(&self) -> usize {
        self.renderer.threads()
    }

    /// The people's parts at frame `i` with the camera at `camera`.
    fn dynamic_parts(&self, i: u64, camera: &WorldFromCamera) -> Vec<Part> {
        let t = self.time_s(i) as f32;
        let c = V3::from(camera.translation_m().map(|v| v as f32));
        let mut out = Vec::new();
        for (p, id) in &self.people {
            p.parts(t, c, *id, &mut out);
        }
        out
    }

    /// Renders frame `i` from its true pose. The returned stamp counts from the start of the
    /// run (nominal frame periods); the pose is the header pose.
    pub fn render(
        &self,
        i: u64,
        color: &mut [u8],
        depth: &mut [u8],
        ids: &mut [u16],
    ) -> Result<FrameMeta, SourceError> {
        let pose = self.true_pose(i);
        self.render_from(&pose, i, color, depth, ids)?;
        Ok(FrameMeta {
            stamp_ns: (i as f64 * 1e9 / self.cfg.fps).round() as u64,
            intrinsics: self.intrinsics(),
            depth_m_per_unit: DEPTH_M_PER_UNIT,
            world_from_camera: self.header_pose(i),
        })
    }

    /// Renders the scene as it is at frame `i` (people, depth noise) from any `pose`.
    pub fn render_from(
        &self,
        pose: &WorldFromCamera,
        i: u64,
        color: &mut [u8],
        depth: &mut [u8],
        ids: &mut [u16],
    ) -> Result<(), SourceError> {
        check_buffers(&self.layout(), color, depth)?;
        if ids.len() != self.cfg.pixels() {
            return Err(SourceError::BufferSize {
                buffer: "ids",
                expected: self.cfg.pixels(),
                actual: ids.len(),
            });
        }
        let dynamic = self.dynamic_parts(i, pose);
        let key = rng::hash(&[self.noise_seed, i]);
        self.renderer.render(pose, &dynamic, key, Targets { color, depth, ids });
        if let Some(cam) = &self.camera {
            let gain = cam.gain_at(i, self.cfg.fps);
            cam.develop(color, self.cfg.width_px, self.cfg.height_px, gain, key ^ 0xc010)
                .map_err(|e| SourceError::InvalidConfig(format!("colour camera: {e}")))?;
        }
        Ok(())
    }

    /// What the ray through pixel `(u, v)` from `pose` hits at frame `i`, by brute force
    /// (every part tested): an independent check of the rendered ids and depths.
    pub fn cast_pixel(&self, pose: &WorldFromCamera, u: f64, v: f64, i: u64) -> Hit {
        let k = self.intrinsics();
        let p = pose.to_world(&[(u - k.cx_px) / k.fx_px, (v - k.cy_px) / k.fy_px, 1.0]);
        let o = pose.translation_m();
        let d = V3::from([p[0] - o[0], p[1] - o[1], p[2] - o[2]].map(|x| x as f32));
        self.renderer.cast_brute(V3::from(o.map(|x| x as f32)), d, &self.dynamic_parts(i, pose))
    }
}

#[cfg(test)]
mod tests;
