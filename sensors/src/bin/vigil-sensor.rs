//! `vigil-sensor`: publishes RGB-D frames from a source on the `frames` service, or, with
//! `export-tum` / `export-ros2`, writes a source's frames as a TUM RGB-D sequence directory or
//! a ROS 2 bag.
//!
//! Thin by design: parse arguments, set up logging, call [`sensors::driver::run`],
//! [`sensors::tum::export`] or [`sensors::ros2::export`], print the one-line JSON summary on stdout (the only thing ever
//! written there; logs go to stderr). Publishing is the default: `vigil-sensor --source ...
//! --fps ...` without a subcommand behaves as it always has.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use sensors::driver::{self, DriverConfig, SourceSpec};
use tracing_subscriber::EnvFilter;

/// Publish RGB-D frames over iceoryx2 shared memory (the default), or export them.
#[derive(Debug, Parser)]
#[command(name = "vigil-sensor", version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Publish frames (what `vigil-sensor` does without a subcommand).
    Run(RunArgs),
    /// Write frames of a source as a TUM RGB-D sequence directory (rgb/, depth/, rgb.txt,
    /// depth.txt, groundtruth.txt, camera.txt).
    ExportTum(ExportArgs),
    /// Write frames of a source as a ROS 2 bag (MCAP, CDR): colour, aligned depth, camera
    /// info, and TF map → odom → base_link → camera_link → camera_color_optical_frame.
    ExportRos2(ExportRos2Args),
    /// Write PNGs of one frame of the synthetic world: colour, depth (false colour), object
    /// ids, and the simulated detector's mask for each of the paper's six queries.
    Snapshot(SnapshotArgs),
    /// Per environment and run: objects, changes, posters, and the pixels the simulated
    /// detector flags per query on changes versus static scenery, posters and people.
    Stats(StatsArgs),
    /// Write a run's ground truth (objects, changes, optionally the true poses) as JSON.
    Truth(TruthArgs),
}

#[derive(Debug, Args)]
struct WorldArgs {
    /// Environment: home, presentation or office.
    #[arg(long, default_value = "office")]
    env: sensors::world::Environment,
    /// Run: baseline or changeN.
    #[arg(long, default_value = "change1")]
    run: sensors::world::RunSpec,
    /// Camera path: robot or handheld.
    #[arg(long, default_value = "robot")]
    path: sensors::world::PathKind,
    /// Route: baseline, `offset[:METRES]`, reversed, brisk or handheld (default: the run's,
    /// i.e. baseline for the baseline run, another route for change runs).
    #[arg(long)]
    route: Option<sensors::world::Route>,
    /// Depth sensor model: kinect or stereo.
    #[arg(long, default_value = "kinect")]
    depth: sensors::world::DepthSensor,
    /// Light and colour camera model: flat, or field (cast shadows, exposure and white balance
    /// per run, sensor noise, JPEG artefacts).
    #[arg(long, default_value = "flat")]
    light: sensors::world::LightModel,
    /// A change run in which nothing moved: the baseline's objects under this run's light.
    #[arg(long)]
    lighting_only: bool,
    /// Image width, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// World seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

impl WorldArgs {
    fn config(&self) -> sensors::world::WorldConfig {
        sensors::world::WorldConfig {
            env: self.env,
            run: self.run,
            path: self.path,
            route: self.route,
            depth: self.depth,
            light: self.light,
            lighting_only: self.lighting_only,
            width_px: self.width,
            height_px: self.height,
            seed: self.seed,
            ..sensors::world::WorldConfig::default()
        }
    }
}

#[derive(Debug, Args)]
struct SnapshotArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Frame of the patrol lap.
    #[arg(long, default_value_t = 300)]
    frame: u64,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// The simulated detector's knobs for the masks (a TOML file of the `[masks]` keys, e.g.
    /// `mask_edge_px = 4`); default: the built-in defaults.
    #[arg(long)]
    detector_config: Option<PathBuf>,
    /// Also draw the run's route over the baseline's, seen from above.
    #[arg(long)]
    route_map: bool,
}

#[derive(Debug, Args)]
struct StatsArgs {
    /// Environments (default: all three).
    #[arg(long, value_delimiter = ',')]
    env: Vec<sensors::world::Environment>,
    /// Runs (default: baseline and change1..change3).
    #[arg(long, value_delimiter = ',')]
    run: Vec<sensors::world::RunSpec>,
    /// Sample every N-th frame of the lap.
    #[arg(long, default_value_t = 10)]
    step: u64,
    /// Image width, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// World seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
struct TruthArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Include the true camera pose of every frame of the lap.
    #[arg(long)]
    poses: bool,
    /// Output file.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// Frame source: `simple` (synthetic room),
    /// `world:ENV:RUN[:robot|:handheld][:route=ROUTE][:depth=kinect|stereo][:light=flat|field]`
    /// `[:pose-noise][:lighting-only]` (the synthetic world, e.g.
    /// `world:office:change2:route=offset:0.6`; ROUTE is baseline, `offset[:METRES]`, reversed,
    /// brisk or handheld, by default another than the baseline's for change runs; `light=field`
    /// casts shadows and varies exposure, with sensor noise and JPEG; `lighting-only` keeps the
    /// baseline's objects), `tum:DIR` (a TUM RGB-D sequence),
    /// `ros2:BAG.mcap` (a ROS 2 bag; see the --ros2-* options) or `mcap:FILE` (replay of a run
    /// the agent recorded, its detections included).
    #[arg(long, default_value = "simple")]
    source: SourceSpec,
    /// Frames per second; 0 = as fast as possible.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Frames to publish; 0 = endless.
    #[arg(long, default_value_t = 0)]
    frames: u64,
    /// Image width of synthetic sources, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height of synthetic sources, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Service name prefix.
    #[arg(long, default_value = "vigil/default")]
    prefix: String,
    /// Seed of synthetic sources.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run id stamped on every frame (0 = unknown).
    #[arg(long, default_value_t = 0)]
    run_id: u64,
    /// Seconds to wait for a first subscriber before publishing; 0 = do not wait.
    #[arg(long, default_value = "0", value_parser = parse_seconds)]
    wait_for_subscriber: Duration,
    /// Seconds between INFO status lines; 0 = none.
    #[arg(long, default_value = "5", value_parser = parse_seconds)]
    log_every: Duration,
    /// Publish header poses in another frame: `x,y,z,yaw_deg` (a rigid offset; the truth
    /// channel keeps the true poses), e.g. for an unregistered run.
    #[arg(long)]
    pose_offset: Option<sensors::offset::PoseOffset>,
    /// With `--pose-offset`: slow drift per 1000 frames, `dx,dy,dz,dyaw_deg`.
    #[arg(long, requires = "pose_offset", value_parser = parse_drift)]
    pose_drift: Option<([f64; 3], f64)>,
    /// Step the frame stamps by SECONDS (negative: back) from frame FRAME on, as a clock
    /// stepped by NTP or a GPS fix would: `FRAME:SECONDS`, e.g. `120:-3600`.
    #[arg(long)]
    stamp_step: Option<sensors::clock::StampStep>,
    #[command(flatten)]
    ros2: Ros2Args,
}

/// How a `ros2:BAG.mcap` source reads its bag; every default is found from the bag.
#[derive(Debug, Clone, Args)]
struct Ros2Args {
    /// ROS 2 bag: colour topic (sensor_msgs/msg/Image or CompressedImage); default: the first
    /// colour image topic.
    #[arg(long, value_name = "TOPIC")]
    ros2_color_topic: Option<String>,
    /// ROS 2 bag: depth topic (16UC1/mono16 mm, 32FC1 m, 16-bit PNG); default: the first depth
    /// image topic.
    #[arg(long, value_name = "TOPIC")]
    ros2_depth_topic: Option<String>,
    /// ROS 2 bag: colour camera's sensor_msgs/msg/CameraInfo; default: the one beside the
    /// colour topic.
    #[arg(long, value_name = "TOPIC")]
    ros2_camera_info_topic: Option<String>,
    /// ROS 2 bag: depth camera's CameraInfo (only for depth not registered to colour).
    #[arg(long, value_name = "TOPIC")]
    ros2_depth_info_topic: Option<String>,
    /// ROS 2 bag: the camera's optical frame; default: the colour images' frame_id.
    #[arg(long, value_name = "FRAME")]
    ros2_camera_frame: Option<String>,
    /// ROS 2 bag: the fixed (world) frame; default: map if the TF tree has it, else odom.
    #[arg(long, value_name = "FRAME")]
    ros2_fixed_frame: Option<String>,
    /// ROS 2 bag: take poses from this geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry
    /// topic instead of /tf (/tf_static still completes the chain).
    #[arg(long, value_name = "TOPIC")]
    ros2_pose_topic: Option<String>,
    /// ROS 2 bag, with a PoseStamped topic: the frame whose pose it is; default: the camera
    /// frame.
    #[arg(long, value_name = "FRAME", requires = "ros2_pose_topic")]
    ros2_pose_frame: Option<String>,
    /// ROS 2 bag: largest colour/depth stamp difference that pairs two images, seconds.
    #[arg(long, default_value_t = 0.02, value_name = "SECONDS")]
    ros2_slop: f64,
    /// ROS 2 bag: largest gap between TF samples a pose is interpolated across, seconds.
    #[arg(long, default_value_t = 1.0, value_name = "SECONDS")]
    ros2_max_tf_gap: f64,
    /// ROS 2 bag: the images are rectified (intrinsics from CameraInfo P, distortion ignored).
    #[arg(long)]
    ros2_rectified: bool,
}

impl Ros2Args {
    fn options(&self) -> sensors::ros2::Ros2Options {
        sensors::ros2::Ros2Options {
            color_topic: self.ros2_color_topic.clone(),
            depth_topic: self.ros2_depth_topic.clone(),
            camera_info_topic: self.ros2_camera_info_topic.clone(),
            depth_info_topic: self.ros2_depth_info_topic.clone(),
            camera_frame: self.ros2_camera_frame.clone(),
            fixed_frame: self.ros2_fixed_frame.clone(),
            pose_topic: self.ros2_pose_topic.clone(),
            pose_child_frame: self.ros2_pose_frame.clone(),
            slop_s: self.ros2_slop,
            max_tf_gap_s: self.ros2_max_tf_gap,
            rectified: self.ros2_rectified,
            ..sensors::ros2::Ros2Options::default()
        }
    }
}

fn parse_drift(s: &str) -> Result<([f64; 3], f64), String> {
    sensors::offset::parse_xyz_yaw(s).map_err(|e| e.to_string())
}

#[derive(Debug, Args)]
struct ExportArgs {
    /// Frame source: `simple`, `world:ENV:RUN[...]`, `tum:DIR` or `ros2:BAG.mcap` (see `run --help`).
    #[arg(long)]
    source: SourceSpec,
    /// Frames to write (fewer if the source ends first).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    frames: u64,
    /// Output directory (export-tum: created if needed, existing files overwritten) or bag file
    /// (export-ros2: replaced).
    #[arg(long)]
    out: PathBuf,
    /// Image width of synthetic sources, pixels.
    #[arg(long, default_value_t = 640)]
    width: u32,
    /// Image height of synthetic sources, pixels.
    #[arg(long, default_value_t = 480)]
    height: u32,
    /// Seed of synthetic sources.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Nominal frame rate of synthetic sources' timestamps, frames per second.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    #[command(flatten)]
    ros2: Ros2Args,
}

#[derive(Debug, Args)]
struct ExportRos2Args {
    #[command(flatten)]
    export: ExportArgs,
    /// Compressed images: JPEG colour and compressedDepth PNG depth (raw rgb8 / 16UC1 otherwise).
    #[arg(long)]
    compressed: bool,
    /// JPEG quality with --compressed, 1..=100.
    #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: u8,
}

fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    Duration::try_from_secs_f64(v).map_err(|e| format!("{s:?} is not a valid duration: {e}"))
}

fn run(args: RunArgs) -> anyhow::Result<String> {
    let summary = driver::run(DriverConfig {
        source: args.source,
        fps: args.fps,
        frames: args.frames,
        width_px: args.width,
        height_px: args.height,
        prefix: args.prefix,
        seed: args.seed,
        run_id: args.run_id,
        wait_for_subscriber: args.wait_for_subscriber,
        log_every: args.log_every,
        pose_offset: args.pose_offset.map(|mut o| {
            if let Some((d, yaw)) = args.pose_drift {
                o.drift_m_per_1000 = d;
                o.drift_yaw_deg_per_1000 = yaw;
            }
            o
        }),
        stamp_step: args.stamp_step,
        ros2: args.ros2.options(),
    })
    .context("vigil-sensor failed")?;
    Ok(summary.to_json())
}

fn open_for_export(args: &ExportArgs) -> anyhow::Result<driver::OpenedSource> {
    driver::open_source_with_objects(
        &args.source,
        args.width,
        args.height,
        args.seed,
        args.frames,
        args.fps,
        &args.ros2.options(),
    )
    .with_context(|| format!("cannot open source {}", args.source))
}

fn export_ros2(args: ExportRos2Args) -> anyhow::Result<String> {
    let (mut source, objects) = open_for_export(&args.export)?;
    let opts = sensors::ros2::ExportOptions { compressed: args.compressed, jpeg_quality: args.jpeg_quality };
    let a = &args.export;
    let summary = sensors::ros2::export(source.as_mut(), objects.as_ref(), &a.out, a.frames, &opts)
        .with_context(|| format!("exporting {} to {}", a.source, a.out.display()))?;
    Ok(summary.to_json())
}

fn export_tum(args: ExportArgs) -> anyhow::Result<String> {
    let (mut source, _) = open_for_export(&args)?;
    let summary = sensors::tum::export(source.as_mut(), &args.out, args.frames)
        .with_context(|| format!("exporting {} to {}", args.source, args.out.display()))?;
    Ok(summary.to_json())
}

fn snapshot(args: SnapshotArgs) -> anyhow::Result<String> {
    let detector = match &args.detector_config {
        None => sensors::detector::DetectorConfig::default(),
        Some(path) => {
            let text =
                std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            sensors::detector::DetectorConfig::from_toml_str(&text)
                .with_context(|| path.display().to_string())?
        }
    };
    let cfg = args.world.config();
    let mut files = sensors::simreport::write_snapshot_with_masks(&cfg, args.frame, &args.out, &detector)
        .context("writing the snapshot")?;
    if args.route_map {
        files.push(
            sensors::world::snapshot::write_route_map(&cfg, &args.out).context("writing the route map")?,
        );
    }
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    Ok(serde_json::json!({ "files": names }).to_string())
}

fn stats(args: StatsArgs) -> anyhow::Result<String> {
    use sensors::world::{Environment, RunSpec, WorldConfig};
    let envs = if args.env.is_empty() { Environment::ALL.to_vec() } else { args.env.clone() };
    let runs = if args.run.is_empty() {
        vec![RunSpec::Baseline, RunSpec::Change(1), RunSpec::Change(2), RunSpec::Change(3)]
    } else {
        args.run.clone()
    };
    let detector = sensors::detector::DetectorConfig::default();
    let mut reports = Vec::new();
    for env in &envs {
        for run in &runs {
            let cfg = WorldConfig {
                env: *env,
                run: *run,
                width_px: args.width,
                height_px: args.height,
                seed: args.seed,
                ..WorldConfig::default()
            };
            let r = sensors::simreport::run_report(&cfg, args.step, &detector)
                .with_context(|| format!("statistics of {env} {run}"))?;
            if !args.json {
                let w = &r.world;
                eprintln!(
                    "{env} {run}: {} objects ({} things, {} furniture), added {} (seen {}), removed {}, moved {}, shifted {}, people {}, posters {}; {} frames sampled",
                    w.objects,
                    w.things,
                    w.furniture,
                    w.added,
                    w.added_seen,
                    w.removed,
                    w.moved,
                    w.shifted,
                    w.transient,
                    w.posters,
                    w.frames_sampled
                );
                eprintln!(
                    "  {:<16} {:>10} {:>10} {:>10} {:>10} {:>10}",
                    "query (px>0.5)", "changed", "static", "posters", "people", "void"
                );
                for q in &r.queries {
                    eprintln!(
                        "  {:<16} {:>10} {:>10} {:>10} {:>10} {:>10}",
                        q.query, q.changed_px, q.static_px, q.poster_px, q.person_px, q.background_px
                    );
                }
            }
            reports.push(r);
        }
    }
    Ok(serde_json::to_string(&reports)?)
}

fn truth(args: TruthArgs) -> anyhow::Result<String> {
    let world = sensors::world::World::new(&args.world.config()).context("building the world")?;
    world.write_truth_json(&args.out, args.poses).context("writing the ground truth")?;
    Ok(serde_json::json!({ "file": args.out.display().to_string(), "objects": world.objects().objects.len() })
        .to_string())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();

    let summary = match cli.command {
        None => run(cli.run)?,
        Some(Command::Run(args)) => run(args)?,
        Some(Command::ExportTum(args)) => export_tum(args)?,
        Some(Command::ExportRos2(args)) => export_ros2(args)?,
        Some(Command::Snapshot(args)) => snapshot(args)?,
        Some(Command::Stats(args)) => stats(args)?,
        Some(Command::Truth(args)) => truth(args)?,
    };
    println!("{summary}");
    Ok(())
}
