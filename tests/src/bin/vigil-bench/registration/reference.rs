//! The OpenCV side of the `registration` benchmark: the files handed to
//! `tests/interop/opencv_registration.py`, the subprocess that runs it, and its answer.
//!
//! Protocol (one work folder per environment): `kf_gray.u8` (every baseline keyframe's 8-bit
//! luma, concatenated), `kf_depth.u16` (their little-endian u16 depth), `q_gray.u8` (the
//! queries' luma) and `manifest.json` (sizes, camera, depth scale, keyframe poses, ORB /
//! matching / RANSAC settings). The script precomputes ORB and 3D points of every keyframe
//! (untimed, like our index build), then per query times ORB + BFMatcher k=2 with the ratio
//! test against every keyframe + `solvePnPRansac` on the keyframe with most matches (the
//! thesis' naive pipeline), and prints one JSON object (`{"error": ...}` when OpenCV cannot
//! be imported).

use std::path::{Path, PathBuf};
use std::time::Duration;

use agent::registration::RegistrationConfig;
use agent::registration::features::rgb_to_gray;
use anyhow::{Context, Result, bail};
use ipc_types::geometry::{Vector3, WorldFromCamera, exp_so3, rigid, rigid_is_finite};
use sensors::world::{DEPTH_M_PER_UNIT, WorldConfig};
use serde::Deserialize;
use serde_json::json;

/// The script: `VIGIL_REGISTRATION_SCRIPT`, else `tests/interop/opencv_registration.py`.
fn script() -> PathBuf {
    std::env::var_os("VIGIL_REGISTRATION_SCRIPT").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("interop/opencv_registration.py"),
        PathBuf::from,
    )
}

/// The reference's answer for one query.
#[derive(Debug, Clone, Deserialize)]
pub struct QueryResult {
    /// `solvePnPRansac` returned a pose.
    pub ok: bool,
    /// Rodrigues vector of `camera_from_world`.
    pub rvec: Option<[f64; 3]>,
    /// Translation of `camera_from_world`.
    pub tvec: Option<[f64; 3]>,
    /// Inliers.
    pub inliers: Option<u64>,
    /// Wall time of the query (ORB + matching against every keyframe + PnP), ms.
    pub ms: f64,
}

impl QueryResult {
    /// The pose found, as `world_from_camera`.
    pub fn pose(&self) -> Option<WorldFromCamera> {
        let (r, t) = (self.rvec?, self.tvec?);
        if !self.ok {
            return None;
        }
        let cfw = rigid(exp_so3(&Vector3::from(r)), Vector3::from(t));
        rigid_is_finite(&cfw).then(|| WorldFromCamera::from_rigid(&cfw.inverse()))
    }
}

/// What the script prints.
#[derive(Debug, Clone, Deserialize)]
pub struct ScriptOutput {
    /// `cv2.__version__`.
    pub opencv_version: String,
    /// Per query, in order.
    pub results: Vec<QueryResult>,
    /// How the timings were taken.
    pub timing: String,
}

/// Writes the work files of one environment, runs the script and reads its answer.
#[allow(clippy::too_many_arguments)]
pub fn run_reference(
    parent: &Path,
    keep: bool,
    name: &str,
    world: &WorldConfig,
    keyframes: &[(&[u8], &[u16])],
    poses: &[WorldFromCamera],
    queries: &[&[u8]],
    cfg: &RegistrationConfig,
    timeout: Duration,
) -> Result<ScriptOutput> {
    let script = script();
    if !script.is_file() {
        bail!("the interop script {} is missing", script.display());
    }
    let dir = parent.join(format!("vigil-bench-registration-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let result = (|| {
        let (w, h) = (world.width_px, world.height_px);
        let mut gray = Vec::with_capacity(keyframes.len() * (w * h) as usize);
        let mut depth = Vec::with_capacity(keyframes.len() * (w * h) as usize * 2);
        for (c, d) in keyframes {
            gray.extend_from_slice(&rgb_to_gray(c, w, h)?);
            depth.extend(d.iter().flat_map(|u| u.to_le_bytes()));
        }
        std::fs::write(dir.join("kf_gray.u8"), &gray).context("writing kf_gray.u8")?;
        std::fs::write(dir.join("kf_depth.u16"), &depth).context("writing kf_depth.u16")?;
        drop((gray, depth));
        let mut qg = Vec::with_capacity(queries.len() * (w * h) as usize);
        for c in queries {
            qg.extend_from_slice(&rgb_to_gray(c, w, h)?);
        }
        std::fs::write(dir.join("q_gray.u8"), &qg).context("writing q_gray.u8")?;
        let k = world.intrinsics();
        let manifest = json!({
            "version": 1,
            "width": w,
            "height": h,
            "fx": k.fx_px, "fy": k.fy_px, "cx": k.cx_px, "cy": k.cy_px,
            "depth_m_per_unit": DEPTH_M_PER_UNIT,
            "min_depth_m": cfg.min_depth_m,
            "max_depth_m": cfg.max_depth_m,
            "keyframes": keyframes.len(),
            "queries": queries.len(),
            "keyframe_poses_xyz_qxyzw": poses.iter().map(|p| {
                let t = p.translation_m(); let q = p.quat_xyzw();
                [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
            }).collect::<Vec<_>>(),
            "orb_features": cfg.orb.max_features,
            "ratio": cfg.matching.ratio,
            "ransac_reprojection_px": cfg.inlier_threshold_px,
            "ransac_confidence": cfg.ransac_confidence,
            "ransac_iterations": 100,
        });
        std::fs::write(dir.join("manifest.json"), serde_json::to_vec(&manifest)?)
            .context("writing the manifest")?;
        run_script(&script, &dir, timeout, queries.len())
    })();
    if keep {
        eprintln!("registration: work files kept in {}", dir.display());
    } else {
        let _ = std::fs::remove_dir_all(&dir);
    }
    result
}

fn run_script(script: &Path, dir: &Path, timeout: Duration, queries: usize) -> Result<ScriptOutput> {
    let parsed: ScriptOutput = crate::pyref::run_json(script, &dir.join("manifest.json"), timeout, "opencv")?;
    if parsed.results.len() != queries {
        bail!("the script answered {} queries of {queries}", parsed.results.len());
    }
    Ok(parsed)
}
