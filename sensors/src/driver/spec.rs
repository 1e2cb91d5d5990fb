//! `--source`: the frame source named on `vigil-sensor`'s command line, parsed and printed.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use crate::world::{DepthSensor, Environment, LightModel, PathKind, Route, RunSpec};

/// Where frames come from. Parsed from `simple`, `tum:DIR`,
/// `world:ENV:RUN[:robot|:handheld][:route=ROUTE][:depth=kinect|stereo][:pose-noise]`,
/// `mcap:FILE` or `ros2:BAG.mcap`. `ROUTE` is one of `baseline`, `offset[:METRES]`,
/// `reversed`, `brisk`, `handheld` ([`crate::world::route`]); left out, change runs take
/// another route than their baseline.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum SourceSpec {
    /// The ray-cast room of [`crate::simple`].
    Simple,
    /// A TUM RGB-D sequence directory, read by [`crate::tum::TumSource`].
    Tum(PathBuf),
    /// A run of the synthetic world ([`crate::world`]), e.g. `world:office:change2`.
    World {
        /// The site.
        env: Environment,
        /// The run of the site.
        run: RunSpec,
        /// Robot (default) or handheld camera.
        path: PathKind,
        /// Which way round (`:route=offset`); `None` = the run's default.
        route: Option<Route>,
        /// Depth sensor model (`:depth=stereo`); Kinect-like by default.
        depth: DepthSensor,
        /// Simulated odometry error on the header poses (`:pose-noise`).
        pose_noise: bool,
        /// Light and colour camera model (`:light=field`); flat by default.
        light: LightModel,
        /// A change run in which nothing moved (`:lighting-only`).
        lighting_only: bool,
    },
    /// A run log recorded by the agent, replayed with its detections
    /// ([`crate::mcap_source`]).
    Mcap(PathBuf),
    /// A ROS 2 bag (MCAP with CDR messages), read by [`crate::ros2::Ros2Source`] with
    /// [`DriverConfig::ros2`](super::DriverConfig::ros2).
    Ros2(PathBuf),
}

impl SourceSpec {
    fn parse_world(rest: &str) -> Result<Self, String> {
        let usage = "expected world:ENV:RUN[:robot|:handheld][:route=ROUTE][:depth=kinect|stereo]\
                     [:light=flat|field][:pose-noise][:lighting-only], e.g. \
                     world:office:change2:route=offset:0.6";
        let mut parts = rest.split(':').peekable();
        let env = parts.next().filter(|p| !p.is_empty()).ok_or_else(|| usage.to_owned())?.parse()?;
        let run = parts.next().map_or(Ok(RunSpec::Baseline), str::parse)?;
        let (mut path, mut pose_noise, mut route, mut depth) =
            (PathKind::Robot, false, None, DepthSensor::Kinect);
        let (mut light, mut lighting_only) = (LightModel::Flat, false);
        while let Some(p) = parts.next() {
            if let Some(r) = p.strip_prefix("route=") {
                // `route=offset:0.6`: the distance is the next field when it starts like a number.
                let distance = parts
                    .next_if(|v| r == "offset" && v.starts_with(|c: char| c.is_ascii_digit() || c == '.'));
                let spelled = distance.map_or_else(|| r.to_owned(), |v| format!("{r}:{v}"));
                route = Some(spelled.parse::<Route>().map_err(|e| format!("{e}; {usage}"))?);
            } else if let Some(d) = p.strip_prefix("depth=") {
                depth = d.parse().map_err(|e| format!("{e}; {usage}"))?;
            } else if let Some(l) = p.strip_prefix("light=") {
                light = l.parse().map_err(|e| format!("{e}; {usage}"))?;
            } else if p == "pose-noise" {
                pose_noise = true;
            } else if p == "lighting-only" {
                if run == RunSpec::Baseline {
                    return Err(format!("lighting-only is a change run in which nothing moved; {usage}"));
                }
                lighting_only = true;
            } else {
                path = p.parse().map_err(|e| format!("{e}; {usage}"))?;
            }
        }
        Ok(SourceSpec::World { env, run, path, route, depth, pose_noise, light, lighting_only })
    }
}

impl fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceSpec::Simple => f.write_str("simple"),
            SourceSpec::Tum(dir) => write!(f, "tum:{}", dir.display()),
            SourceSpec::Mcap(file) => write!(f, "mcap:{}", file.display()),
            SourceSpec::Ros2(file) => write!(f, "ros2:{}", file.display()),
            SourceSpec::World { env, run, path, route, depth, pose_noise, light, lighting_only } => {
                write!(f, "world:{env}:{run}")?;
                if *path != PathKind::Robot {
                    write!(f, ":{path}")?;
                }
                if let Some(route) = route {
                    write!(f, ":route={route}")?;
                }
                if *depth != DepthSensor::Kinect {
                    write!(f, ":depth={depth}")?;
                }
                if *light != LightModel::Flat {
                    write!(f, ":light={light}")?;
                }
                if *pose_noise {
                    f.write_str(":pose-noise")?;
                }
                if *lighting_only {
                    f.write_str(":lighting-only")?;
                }
                Ok(())
            }
        }
    }
}

impl FromStr for SourceSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "simple" => Ok(SourceSpec::Simple),
            _ if s.starts_with("tum:") => match &s["tum:".len()..] {
                "" => Err("source \"tum:\" needs a directory: tum:DIR".into()),
                dir => Ok(SourceSpec::Tum(PathBuf::from(dir))),
            },
            _ if s.starts_with("world:") => SourceSpec::parse_world(&s["world:".len()..]),
            _ if s.starts_with("mcap:") => match &s["mcap:".len()..] {
                "" => Err("source \"mcap:\" needs a file: mcap:FILE".into()),
                file => Ok(SourceSpec::Mcap(PathBuf::from(file))),
            },
            _ if s.starts_with("ros2:") => match &s["ros2:".len()..] {
                "" => Err("source \"ros2:\" needs a bag: ros2:BAG.mcap".into()),
                file => Ok(SourceSpec::Ros2(PathBuf::from(file))),
            },
            _ => Err(format!(
                "unknown source {s:?}; available: simple, tum:DIR, world:ENV:RUN, mcap:FILE, ros2:BAG.mcap"
            )),
        }
    }
}
