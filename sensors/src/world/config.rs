//! What one synthetic-world run is: which site, which run of it, which way round and how the
//! camera moves, and the camera and depth sensor models. Parsed from command lines (`home`,
//! `change2`, `handheld`, `offset`, `stereo`), so every name here has a stable spelling that
//! round-trips through `FromStr` and `Display`.

use std::fmt;
use std::str::FromStr;

use ipc_types::FrameLayout;
use serde::{Deserialize, Serialize};

use super::route::Route;
use crate::source::{Intrinsics, SourceError};

pub use crate::source::{MAX_PIXELS, MAX_SIDE_PX, MIN_SIDE_PX};
/// Highest change-run number accepted (`change1` ..= `change99`).
pub const MAX_CHANGE_RUN: u32 = 99;

/// The three sites of the paper's evaluation (§4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Environment {
    /// A ~5 × 4 m living room: sofa, coffee table, TV, shelf; clothing, dishes, toys, books.
    Home,
    /// A ~4 × 4 m lecture space with posters on every wall, a table and chairs.
    Presentation,
    /// A ~6.5 × 2.5 m office: desks with monitors, shelves, people at work.
    Office,
}

impl Environment {
    /// Every environment, in a fixed order.
    pub const ALL: [Environment; 3] = [Environment::Home, Environment::Presentation, Environment::Office];

    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Environment::Home => "home",
            Environment::Presentation => "presentation",
            Environment::Office => "office",
        }
    }

    /// A small number distinguishing the environments in seeds.
    pub(crate) fn code(self) -> u64 {
        match self {
            Environment::Home => 1,
            Environment::Presentation => 2,
            Environment::Office => 3,
        }
    }
}

impl fmt::Display for Environment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Environment {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Environment::ALL
            .into_iter()
            .find(|e| e.name() == s)
            .ok_or_else(|| format!("unknown environment {s:?}; available: home, presentation, office"))
    }
}

/// Which run of a site: the cleared baseline, or a numbered change run compared against it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum RunSpec {
    /// The baseline ("cleared") run: nothing added, removed or moved.
    Baseline,
    /// Change run `n` (1..=[`MAX_CHANGE_RUN`]).
    Change(u32),
}

impl RunSpec {
    /// The change-run number; 0 for the baseline.
    pub fn number(self) -> u32 {
        match self {
            RunSpec::Baseline => 0,
            RunSpec::Change(n) => n,
        }
    }
}

impl fmt::Display for RunSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunSpec::Baseline => f.write_str("baseline"),
            RunSpec::Change(n) => write!(f, "change{n}"),
        }
    }
}

impl FromStr for RunSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "baseline" {
            return Ok(RunSpec::Baseline);
        }
        let n = s
            .strip_prefix("change")
            .and_then(|n| n.parse::<u32>().ok())
            .filter(|n| (1..=MAX_CHANGE_RUN).contains(n) && !s.contains('+'));
        n.map(RunSpec::Change).ok_or_else(|| {
            format!("unknown run {s:?}; expected \"baseline\" or \"change1\" ..= \"change{MAX_CHANGE_RUN}\"")
        })
    }
}

impl From<RunSpec> for String {
    fn from(r: RunSpec) -> String {
        r.to_string()
    }
}

impl TryFrom<String> for RunSpec {
    type Error = String;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

/// How the camera is carried along the patrol path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PathKind {
    /// On a robot: low (0.9 m), steady, pitched slightly down.
    Robot,
    /// Held by a walking person: 1.5 m, pitched down more, swaying with the steps.
    Handheld,
}

impl PathKind {
    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            PathKind::Robot => "robot",
            PathKind::Handheld => "handheld",
        }
    }
}

impl fmt::Display for PathKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PathKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "robot" => Ok(PathKind::Robot),
            "handheld" => Ok(PathKind::Handheld),
            _ => Err(format!("unknown camera path {s:?}; available: robot, handheld")),
        }
    }
}

/// Which depth sensor the camera carries (see [`super::render`] and [`super::stereo`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthSensor {
    /// Structured light (Kinect-like): σ = 1.5 mm · z², clean edges. The default.
    #[default]
    Kinect,
    /// Active stereo (RealSense D4xx-like): disparity noise and quantisation (error ∝ z²),
    /// flying pixels at depth edges, an invalid band on the left, holes on dark and shiny
    /// surfaces.
    Stereo,
}

impl DepthSensor {
    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            DepthSensor::Kinect => "kinect",
            DepthSensor::Stereo => "stereo",
        }
    }
}

impl fmt::Display for DepthSensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for DepthSensor {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "kinect" => Ok(DepthSensor::Kinect),
            "stereo" => Ok(DepthSensor::Stereo),
            _ => Err(format!("unknown depth sensor {s:?}; available: kinect, stereo")),
        }
    }
}

/// How light and the colour camera behave (see [`super::lighting`], [`super::shadow`] and
/// [`super::camera`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LightModel {
    /// Lambert shading without shadows, exact colour: each change run still gets its own
    /// lamps, tint and daylight. The default.
    #[default]
    Flat,
    /// As the field sees it: lamps cast shadows (shadow maps of the static scene), the camera's
    /// exposure and white balance differ between runs and drift within one, and every frame
    /// carries shot and read noise and JPEG artefacts (quality 80).
    Field,
}

impl LightModel {
    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            LightModel::Flat => "flat",
            LightModel::Field => "field",
        }
    }
}

impl fmt::Display for LightModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for LightModel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "flat" => Ok(LightModel::Flat),
            "field" => Ok(LightModel::Field),
            _ => Err(format!("unknown light model {s:?}; available: flat, field")),
        }
    }
}

/// Settings of one synthetic-world run. Everything rendered is a pure function of these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldConfig {
    /// The site.
    pub env: Environment,
    /// The run of the site.
    pub run: RunSpec,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Seed of the site layout, its change runs, textures, lighting and noise.
    pub seed: u64,
    /// How the camera is carried (`route = Some(Route::Handheld)` also carries it by hand).
    pub path: PathKind,
    /// Which way round the site; `None` = the run's default ([`Route::default_for`]: the
    /// baseline route for the baseline run, another variant for change runs).
    pub route: Option<Route>,
    /// The depth sensor model.
    pub depth: DepthSensor,
    /// How light and the colour camera behave.
    pub light: LightModel,
    /// A change run in which nothing moved: the baseline's objects under this run's light,
    /// route and noise (a false-positive test; every cluster it reports is a false change).
    pub lighting_only: bool,
    /// Frames before the end of the source; 0 = one patrol lap.
    pub frames: u64,
    /// Nominal frame rate, used for stamps and people's motion (pacing is the driver's job).
    pub fps: f64,
    /// Simulated odometry error: the header pose gets per-frame jitter plus slow drift, the
    /// true pose goes to [`crate::FrameTruth`]. Off: header pose = true pose.
    pub pose_noise: bool,
    /// Camera model; `None` = Kinect-like: fx = fy = 525 px at 640 px width (scaled with the
    /// width), principal point in the image centre.
    pub intrinsics: Option<Intrinsics>,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            env: Environment::Office,
            run: RunSpec::Baseline,
            width_px: 640,
            height_px: 480,
            seed: 1,
            path: PathKind::Robot,
            route: None,
            depth: DepthSensor::Kinect,
            light: LightModel::Flat,
            lighting_only: false,
            frames: 0,
            fps: 30.0,
            pose_noise: false,
            intrinsics: None,
        }
    }
}

impl WorldConfig {
    /// The route this run takes: the one set, else the run's default.
    pub fn route(&self) -> Route {
        self.route.unwrap_or_else(|| Route::default_for(self.run))
    }

    /// How the camera is carried: by hand when `path` or the route says so.
    pub fn carry(&self) -> PathKind {
        if self.route() == Route::Handheld { PathKind::Handheld } else { self.path }
    }

    /// The camera model of every frame.
    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
            .unwrap_or_else(|| crate::source::kinect_like_intrinsics(self.width_px, self.height_px))
    }

    /// The payload layout of this resolution.
    pub fn layout(&self) -> FrameLayout {
        FrameLayout { width_px: self.width_px, height_px: self.height_px }
    }

    /// Pixels per frame.
    pub fn pixels(&self) -> usize {
        self.width_px as usize * self.height_px as usize
    }

    /// Checks sizes, rate, run number and camera model.
    pub fn validate(&self) -> Result<(), SourceError> {
        crate::source::check_size_and_rate(self.width_px, self.height_px, self.fps)?;
        if let RunSpec::Change(n) = self.run
            && !(1..=MAX_CHANGE_RUN).contains(&n)
        {
            return Err(SourceError::InvalidConfig(format!("change run {n} outside 1..={MAX_CHANGE_RUN}")));
        }
        if self.lighting_only && self.run == RunSpec::Baseline {
            return Err(SourceError::InvalidConfig(
                "a lighting-only run is a change run (change1 ..) in which nothing moved".into(),
            ));
        }
        self.route().validate().map_err(|e| SourceError::InvalidConfig(e.to_string()))?;
        let k = self.intrinsics();
        let finite = [k.fx_px, k.fy_px, k.cx_px, k.cy_px].iter().all(|v| v.is_finite());
        if !finite || k.fx_px <= 0.0 || k.fy_px <= 0.0 {
            return Err(SourceError::InvalidConfig(format!("intrinsics {k:?} must be finite, focal > 0")));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for e in Environment::ALL {
            assert_eq!(e.name().parse::<Environment>(), Ok(e));
            assert_eq!(e.to_string(), e.name());
        }
        assert!("kitchen".parse::<Environment>().is_err());
        for r in [RunSpec::Baseline, RunSpec::Change(1), RunSpec::Change(3), RunSpec::Change(99)] {
            assert_eq!(r.to_string().parse::<RunSpec>(), Ok(r));
            let json = serde_json::to_string(&r).unwrap();
            assert_eq!(serde_json::from_str::<RunSpec>(&json).unwrap(), r);
        }
        for bad in ["change0", "change", "change100", "change+1", "Baseline", "change-1"] {
            assert!(bad.parse::<RunSpec>().is_err(), "{bad}");
        }
        assert_eq!("handheld".parse::<PathKind>(), Ok(PathKind::Handheld));
        assert!("drone".parse::<PathKind>().is_err());
        for d in [DepthSensor::Kinect, DepthSensor::Stereo] {
            assert_eq!(d.to_string().parse::<DepthSensor>(), Ok(d));
        }
        assert!("lidar".parse::<DepthSensor>().is_err());
        for l in [LightModel::Flat, LightModel::Field] {
            assert_eq!(l.to_string().parse::<LightModel>(), Ok(l));
        }
        assert!("studio".parse::<LightModel>().is_err());
    }

    #[test]
    fn route_defaults_per_run_and_handheld_route_carries_by_hand() {
        let c = WorldConfig::default();
        assert_eq!(c.route(), Route::Baseline);
        let change = WorldConfig { run: RunSpec::Change(1), ..c };
        assert_ne!(change.route(), Route::Baseline);
        assert_eq!(WorldConfig { route: Some(Route::Baseline), ..change }.route(), Route::Baseline);
        assert_eq!(change.carry(), PathKind::Robot);
        assert_eq!(WorldConfig { route: Some(Route::Handheld), ..c }.carry(), PathKind::Handheld);
        assert_eq!(WorldConfig { path: PathKind::Handheld, ..change }.carry(), PathKind::Handheld);
        let bad = WorldConfig { route: Some(Route::Offset { mm: 5000 }), ..c };
        assert!(matches!(bad.validate(), Err(SourceError::InvalidConfig(_))));
    }

    #[test]
    fn default_intrinsics_and_validation() {
        let c = WorldConfig::default();
        assert_eq!(c.intrinsics(), Intrinsics { fx_px: 525.0, fy_px: 525.0, cx_px: 319.5, cy_px: 239.5 });
        assert!(c.validate().is_ok());
        for bad in [
            WorldConfig { width_px: 0, ..c },
            WorldConfig { height_px: 5000, ..c },
            WorldConfig { fps: 0.0, ..c },
            WorldConfig { run: RunSpec::Change(0), ..c },
            WorldConfig {
                intrinsics: Some(Intrinsics { fx_px: 0.0, fy_px: 1.0, cx_px: 0.0, cy_px: 0.0 }),
                ..c
            },
        ] {
            assert!(matches!(bad.validate(), Err(SourceError::InvalidConfig(_))), "{bad:?}");
        }
    }
}
