//! The in-process pipeline of the `change` benchmark: the synthetic world renders a run's
//! keyframes, the simulated detector masks them, the agent's own fusion stage clusters them,
//! the agent's archive stores them, and the agent's change filter assesses every cluster of a
//! change run against the baseline — the same code the daemon runs, without the processes and
//! their real-time pacing.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use agent::archive::{ARCHIVE_VERSION, ArchiveConfig, ArchiveWriter, ArchivedRun, ImageCache, RunManifest};
use agent::change::matching::BaselineIndex;
use agent::change::{Assessment, ChangeConfig, ClusterCase, Sources, assess};
use agent::fusion::FusionConfig;
use agent::fusion::{ClusterSummary, FusionStage, KeyframeGeometry};
use agent::images::{self, ColorImage};
use agent::keyframe::KeyframeConfig;
use agent::keyframe::{Decision, KeyframeSelector};
use agent::registration::online::load_index;
use agent::registration::{AlignmentStatus, FrameImage, RegistrationConfig, RegistrationIndex, RunAligner};
use agent::report::truth::TruthObject;
use anyhow::{Context, Result, anyhow};
use ipc_types::geometry::{PinholeCamera, Rigid, Vector3, WorldFromCamera, exp_so3, rigid};
use ipc_types::{DetectionHeader, QuerySet, RunKind};
use sensors::classes::ObjectTable;
use sensors::detector::{DetectorConfig, IdImage, MaskGenerator, QueryProfile};
use sensors::world::{DepthSensor, Environment, LightModel, Route, RunSpec, World, WorldConfig};

/// The conditions of one evaluation: how the patrols differ from our kindest world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditions {
    /// The change runs' route (`None`: each run's default, which is not the baseline's).
    pub route: Option<Route>,
    /// The depth sensor of both runs (the same camera patrols and records the baseline).
    pub depth: DepthSensor,
    /// Edge error of the detector's masks, pixels (grown or shrunk by 0..=N per frame).
    pub mask_edge_px: u32,
    /// Odometry error on the change runs' header poses (fused as the agent would).
    pub pose_noise: bool,
    /// Light and colour camera of both runs (`Field`: shadows, exposure per run, noise, JPEG).
    pub light: LightModel,
    /// The change runs are unregistered: their header poses are in another frame (rotated
    /// and shifted by a transform the agent is not told), and the poses fused are the ones the
    /// agent's registration pipeline finds (relocalisation against the baseline's archive, then
    /// the run alignment).
    pub relocalised: bool,
}

impl Conditions {
    /// Today's conditions: every patrol retraces its baseline, Kinect-like depth, masks that
    /// bleed only as the detector model chooses, true poses.
    pub const TODAY: Self = Self {
        route: Some(Route::Baseline),
        depth: DepthSensor::Kinect,
        mask_edge_px: 0,
        pose_noise: false,
        light: LightModel::Flat,
        relocalised: false,
    };
}

/// One assessed cluster with what the ground truth says of it.
#[derive(Debug, Clone)]
pub struct Case {
    /// Query.
    pub query: String,
    /// Change run number.
    pub run: u32,
    /// The cluster.
    pub summary: ClusterSummary,
    /// The change filter's assessment.
    pub assessment: Assessment,
    /// Ground truth: the cluster is on an added object (the shared rule).
    pub changed: bool,
    /// For a changed cluster: the 3D IoU of its box with its object's.
    pub box_iou: Option<f64>,
    /// Names of the objects its voxels lie on (most voxels first).
    pub objects: Vec<String>,
}

/// Counts of one run.
#[derive(Debug, Clone, Default)]
pub struct RunCounts {
    /// Frames of the lap.
    pub frames: u64,
    /// Keyframes.
    pub keyframes: u64,
    /// Seconds spent rendering and masking (the simulation, not our code).
    pub simulate_s: f64,
    /// Seconds in fusion.
    pub fusion_s: f64,
    /// Seconds in the change filter.
    pub assess_s: f64,
    /// Unregistered runs: keyframes relocalised / offered.
    pub relocalised: Option<(u64, u64)>,
    /// Unregistered runs: the alignment's state at the end, and its worst camera-centre
    /// error over the run's keyframes against the truth, metres.
    pub alignment: Option<(&'static str, Option<f64>)>,
}

/// The transform between an unregistered run's odometry frame and the baseline's: a turn of
/// 40° about z and a 3 m shift, as a robot restarted elsewhere would have.
fn unregistered_from_baseline() -> Rigid {
    rigid(exp_so3(&Vector3::new(0.0, 0.0, 40f64.to_radians())), Vector3::new(3.0, -2.0, 0.1))
}

/// A keyframe of an unregistered run waiting for the alignment.
struct Held {
    frame: u64,
    header_pose: WorldFromCamera,
    true_pose: WorldFromCamera,
    geometry: KeyframeGeometry,
    masks: Option<(sensors::detector::MaskSize, Vec<u8>)>,
    stamp_ns: u64,
}

fn manifest(
    env: Environment,
    run: RunSpec,
    kind: RunKind,
    run_id: u64,
    baseline: Option<String>,
) -> RunManifest {
    RunManifest {
        version: ARCHIVE_VERSION,
        run_id,
        name: format!("{}-{}", env.name(), run),
        site: env.name().to_owned(),
        kind,
        baseline,
        started_ms: run_id,
        stopped_ms: None,
        keyframes: 0,
        keyframes_lost: 0,
    }
}

/// Renders one run's keyframes, archives them and (for change runs) fuses the detections.
/// Returns the fusion stage, the run's object table and counts. With `registration` (an
/// unregistered change run) the header poses are in another frame and every keyframe waits
/// until the run's alignment is known: each is relocalised against the baseline's index, the
/// pairs feed the agent's [`RunAligner`], and the keyframes are then fused and archived with
/// their header poses carried into the baseline's frame (none when the run never aligns).
#[allow(clippy::too_many_arguments)]
fn run_once(
    env: Environment,
    run: RunSpec,
    lighting_only: bool,
    seed: u64,
    cond: &Conditions,
    queries: &QuerySet,
    archive: &ArchiveConfig,
    run_id: u64,
    baseline: Option<String>,
    registration: Option<&RegistrationIndex>,
) -> Result<(FusionStage, ObjectTable, RunCounts, ArchivedRun)> {
    let change = run != RunSpec::Baseline;
    let cfg = WorldConfig {
        env,
        run,
        seed,
        route: if change { cond.route } else { None },
        depth: cond.depth,
        light: cond.light,
        lighting_only,
        pose_noise: change && cond.pose_noise,
        ..WorldConfig::default()
    };
    let mut world = World::new(&cfg).map_err(|e| anyhow!("world {env}/{run}: {e}"))?;
    world.set_threads(2);
    let kind = if run == RunSpec::Baseline { RunKind::Baseline } else { RunKind::Patrol };
    let mut m = manifest(env, run, kind, run_id, baseline);
    if lighting_only {
        m.name += "-lighting-only";
    }
    let name = m.name.clone();
    let writer = ArchiveWriter::start(archive, m).context("archive")?;
    let mut selector = KeyframeSelector::new(KeyframeConfig::default());
    let mut fusion = FusionStage::new(FusionConfig::default());
    fusion.set_queries(queries);
    let dcfg = DetectorConfig { mask_edge_px: cond.mask_edge_px, ..DetectorConfig::default() };
    let mut detector = MaskGenerator::new(dcfg).map_err(|e| anyhow!("detector: {e}"))?;
    let profiles: Vec<QueryProfile> = queries.to_vec().iter().map(|q| QueryProfile::for_text(q)).collect();
    let layout = world.layout();
    let (w, h) = (cfg.width_px, cfg.height_px);
    let mut color = vec![0u8; layout.color_len()];
    let mut depth = vec![0u8; layout.depth_len()];
    let mut ids = vec![0u16; cfg.pixels()];
    let table = world.objects().clone();
    let mut counts = RunCounts { frames: world.lap_len(), ..RunCounts::default() };
    let registration = if change { registration } else { None };
    let offset = unregistered_from_baseline();
    let mut aligner = registration.map(|r| RunAligner::new(r.config().align));
    let mut held: Vec<Held> = Vec::new();
    let (mut offered, mut relocalised) = (0u64, 0u64);
    let fuse = |fusion: &mut FusionStage,
                i: u64,
                geometry: KeyframeGeometry,
                masks: Option<(sensors::detector::MaskSize, Vec<u8>)>,
                stamp_ns: u64,
                fusion_s: &mut f64|
     -> Result<()> {
        let geometry = Arc::new(geometry);
        if let Some((size, masks)) = masks {
            let t = Instant::now();
            let header = DetectionHeader {
                frame_id: i + 1,
                stream_id: 1,
                query_set_version: queries.version,
                mask_width_px: size.width_px,
                mask_height_px: size.height_px,
                mask_count: queries.len() as u32,
                ..DetectionHeader::default()
            };
            fusion.on_keyframe(1, i + 1, Arc::clone(&geometry), t);
            fusion
                .on_detection(&header, &masks, queries, t)
                .map_err(|e| anyhow!("detection refused: {}", e.name()))?;
            *fusion_s += t.elapsed().as_secs_f64();
        }
        if !writer.write_blocking(geometry, 1, i + 1, stamp_ns) {
            return Err(anyhow!("archive writer stopped"));
        }
        Ok(())
    };
    for i in 0..world.lap_len() {
        let odometry = world.header_pose(i);
        let header_pose = if registration.is_some() { odometry.transformed_by(&offset) } else { odometry };
        let Decision::Keyframe(index) = selector.offer(&header_pose) else { continue };
        counts.keyframes += 1;
        let t = Instant::now();
        let meta = world.render(i, &mut color, &mut depth, &mut ids).map_err(|e| anyhow!("render: {e}"))?;
        let masks = if kind == RunKind::Patrol {
            let image = IdImage { ids: &ids, width_px: w, height_px: h };
            Some(detector.generate(image, &table, &profiles, i).map_err(|e| anyhow!("masks: {e}"))?)
        } else {
            None
        };
        counts.simulate_s += t.elapsed().as_secs_f64();
        let geometry = KeyframeGeometry {
            keyframe_index: index as u32,
            camera: PinholeCamera { intrinsics: meta.intrinsics, width_px: w, height_px: h },
            world_from_camera: header_pose,
            depth_m_per_unit: meta.depth_m_per_unit,
            depth: images::depth_from_le_bytes(&depth, w, h).ok_or_else(|| anyhow!("render: depth size"))?,
            color: ColorImage::from_raw(w, h, color.clone()).ok_or_else(|| anyhow!("render: colour size"))?,
            encoded: Default::default(),
        };
        match (registration, aligner.as_mut()) {
            (Some(index), Some(aligner)) => {
                let query = FrameImage {
                    camera: geometry.camera,
                    color: &geometry.color,
                    depth: Some(&geometry.depth),
                    depth_m_per_unit: meta.depth_m_per_unit,
                };
                offered += 1;
                if let Ok(est) = index.relocalise(&query) {
                    relocalised += 1;
                    aligner.add(&header_pose, &est.world_from_camera);
                }
                let true_pose = world.true_pose(i);
                held.push(Held {
                    frame: i,
                    header_pose,
                    true_pose,
                    geometry,
                    masks,
                    stamp_ns: meta.stamp_ns,
                });
            }
            _ => fuse(&mut fusion, i, geometry, masks, meta.stamp_ns, &mut counts.fusion_s)?,
        }
    }
    if let Some(aligner) = &aligner {
        counts.relocalised = Some((relocalised, offered));
        let (state, alignment) = match aligner.status() {
            AlignmentStatus::Aligned(a) => ("aligned", Some(a)),
            AlignmentStatus::Stale { alignment, .. } => ("stale", Some(alignment)),
            AlignmentStatus::Unaligned { .. } => ("unaligned", None),
        };
        let mut worst: Option<f64> = None;
        for mut k in held.drain(..) {
            // Never aligned: the agent fuses nothing of the run (its held keyframes age out).
            let Some(a) = &alignment else { break };
            let pose = a.apply(&k.header_pose);
            let err = (0..3)
                .map(|j| (pose.translation_m()[j] - k.true_pose.translation_m()[j]).powi(2))
                .sum::<f64>();
            worst = Some(worst.map_or(err.sqrt(), |w: f64| w.max(err.sqrt())));
            k.geometry.world_from_camera = pose;
            fuse(&mut fusion, k.frame, k.geometry, k.masks, k.stamp_ns, &mut counts.fusion_s)?;
        }
        counts.alignment = Some((state, worst));
    }
    let m = writer.finish(run_id + 1).ok_or_else(|| anyhow!("archive writer failed"))?;
    if m.keyframes_lost > 0 {
        return Err(anyhow!("{name}: {} keyframes not archived", m.keyframes_lost));
    }
    let archived = ArchivedRun::open(&archive.data_dir, env.name(), &name)?;
    Ok((fusion, table, counts, archived))
}

/// Whether `p` lies in the object's (yawed) box grown by `margin` metres.
fn in_object(o: &sensors::classes::ObjectInfo, p: &[f64; 3], margin: f64) -> bool {
    let d = [p[0] - o.centre_world_m[0], p[1] - o.centre_world_m[1], p[2] - o.centre_world_m[2]];
    let (s, c) = o.yaw_rad.sin_cos();
    let local = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
    (0..3).all(|i| local[i].abs() <= o.extent_m[i] / 2.0 + margin)
}

/// The world's objects as the shared ground-truth rule reads them.
pub fn truth_objects(table: &ObjectTable) -> Vec<TruthObject> {
    serde_json::to_value(table).ok().and_then(|v| agent::report::truth::truth_objects(&v)).unwrap_or_default()
}

/// Ground truth of a cluster by the one rule of bench, demo and report
/// ([`agent::report::truth`]): *changed* when its centroid lies on an object added since the
/// baseline, with the 3D IoU of its box with that object's; plus (for reading the cases) the
/// objects its voxels lie on, by voxel count.
pub fn label(
    voxels: &[[f64; 3]],
    summary: &ClusterSummary,
    table: &ObjectTable,
    objects: &[TruthObject],
) -> (bool, Option<f64>, Vec<String>) {
    let truth = agent::report::truth::changed_object(objects, &summary.centroid_m)
        .map(|o| agent::report::truth::box_iou((summary.min_m, summary.max_m), o.aabb()));
    let mut per: Vec<(usize, usize)> = Vec::new(); // (object index, voxels)
    for p in voxels {
        // Smallest containing object (a mug on a desk: the mug).
        let best = table
            .objects
            .iter()
            .enumerate()
            .filter(|(_, o)| {
                o.id > 6 && o.change != sensors::classes::ChangeKind::Removed && in_object(o, p, 0.03)
            })
            .min_by(|a, b| {
                let vol = |o: &sensors::classes::ObjectInfo| o.extent_m.iter().product::<f64>();
                vol(a.1).total_cmp(&vol(b.1))
            });
        if let Some((i, _)) = best {
            match per.iter_mut().find(|(k, _)| *k == i) {
                Some(e) => e.1 += 1,
                None => per.push((i, 1)),
            }
        }
    }
    per.sort_by_key(|e| std::cmp::Reverse(e.1));
    let names =
        per.iter().take(3).filter_map(|(i, _)| table.objects.get(*i).map(|o| o.name.clone())).collect();
    (truth.is_some(), truth, names)
}

/// The paper's queries of an environment (§5.1).
pub fn paper_queries(env: Environment) -> [&'static str; 4] {
    match env {
        Environment::Home => ["clothing", "dishes", "general clutter", "small items"],
        _ => ["electronics", "general clutter", "small items", "trash"],
    }
}

/// Everything measured for one environment.
pub struct EnvResult {
    /// Assessed clusters of all change runs.
    pub cases: Vec<Case>,
    /// Assessed clusters of the lighting-only runs (nothing moved: none is a change).
    pub lighting_cases: Vec<Case>,
    /// Lighting-only runs made.
    pub lighting_runs: u32,
    /// Per run (baseline first).
    pub runs: Vec<(String, RunCounts)>,
    /// Wall time, seconds.
    pub wall_s: f64,
}

impl EnvResult {
    /// Nothing yet.
    pub fn empty() -> Self {
        Self {
            cases: Vec::new(),
            lighting_cases: Vec::new(),
            lighting_runs: 0,
            runs: Vec::new(),
            wall_s: 0.0,
        }
    }

    /// Adds `other`'s cases, runs and time.
    pub fn extend(&mut self, other: EnvResult) {
        self.cases.extend(other.cases);
        self.lighting_cases.extend(other.lighting_cases);
        self.lighting_runs += other.lighting_runs;
        self.runs.extend(other.runs);
        self.wall_s += other.wall_s;
    }
}

/// Runs the baseline, `change_runs` change runs and `lighting_runs` lighting-only runs of
/// `env` and assesses every cluster.
pub fn evaluate_env(
    env: Environment,
    seed: u64,
    change_runs: u32,
    lighting_runs: u32,
    cond: &Conditions,
    change_cfg: &ChangeConfig,
    work: &Path,
) -> Result<EnvResult> {
    let started = Instant::now();
    let queries = QuerySet::new(1, &paper_queries(env)).context("query set")?;
    let archive = ArchiveConfig { data_dir: work.join(env.name()), ..ArchiveConfig::default() };
    let (_, _, counts, baseline) =
        run_once(env, RunSpec::Baseline, false, seed, cond, &queries, &archive, 1_000, None, None)?;
    let mut runs = vec![("baseline".to_owned(), counts)];
    let index = BaselineIndex::new(&baseline.records);
    let registration = if cond.relocalised {
        let cfg = RegistrationConfig::default();
        let (index, _) = load_index(&archive.data_dir, env.name(), &baseline.manifest.name, &cfg)
            .map_err(|e| anyhow!("registration index of {}: {e}", baseline.manifest.name))?;
        Some(index)
    } else {
        None
    };
    let mut cache = ImageCache::new(archive.cache_bytes);
    let (mut cases, mut lighting_cases) = (Vec::new(), Vec::new());
    let plan = (1..=change_runs).map(|n| (n, false)).chain((1..=lighting_runs).map(|n| (n, true)));
    for (k, (n, lighting_only)) in plan.enumerate() {
        let run = RunSpec::Change(n);
        let (fusion, table, mut counts, current) = run_once(
            env,
            run,
            lighting_only,
            seed,
            cond,
            &queries,
            &archive,
            1_000 + 10 * (k as u64 + 1),
            Some(baseline.manifest.name.clone()),
            registration.as_ref(),
        )?;
        let t = Instant::now();
        let truth = truth_objects(&table);
        for (query, summary, _retired) in fusion.hypotheses() {
            let voxels = fusion.cluster_voxels(&query, summary.cluster_id);
            let views = fusion.views(&summary);
            // The run is in the baseline's frame: true poses, or registered ones.
            let mut src = Sources {
                current: &current,
                current_frame: Default::default(),
                baseline: &baseline,
                index: &index,
                cache: &mut cache,
            };
            let assessment = assess(
                ClusterCase { summary: &summary, voxels: &voxels, views: &views },
                &mut src,
                change_cfg,
            );
            let (changed, box_iou, objects) = label(&voxels, &summary, &table, &truth);
            let case = Case { query, run: n, summary, assessment, changed, box_iou, objects };
            if lighting_only { lighting_cases.push(case) } else { cases.push(case) }
        }
        counts.assess_s = t.elapsed().as_secs_f64();
        let label = if lighting_only { format!("{run}-lighting-only") } else { run.to_string() };
        runs.push((label, counts));
    }
    Ok(EnvResult { cases, lighting_cases, lighting_runs, runs, wall_s: started.elapsed().as_secs_f64() })
}
