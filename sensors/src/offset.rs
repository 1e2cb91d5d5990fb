//! Header poses in another frame: a source wrapper that publishes every frame's
//! `world_from_camera` as `O(i) · pose`, a rigid offset `O` (translation and yaw) plus an
//! optional slow drift linear in the frame index — what a robot whose odometry restarted
//! would report. The pixels, and the simulation ground truth ([`crate::source::FrameSource::truth`]), are
//! untouched, so a test knows the true poses. Used by `vigil-sensor --pose-offset`.

use std::str::FromStr;

use crate::source::{FrameMeta, MetaRewrite, Rewritten, WorldFromCamera};

/// `run_from_world(i)`: yaw about z, then a translation; drift grows both per frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseOffset {
    /// Translation, metres.
    pub translation_m: [f64; 3],
    /// Rotation about the world z axis, degrees.
    pub yaw_deg: f64,
    /// Translation drift per 1000 frames, metres.
    pub drift_m_per_1000: [f64; 3],
    /// Yaw drift per 1000 frames, degrees.
    pub drift_yaw_deg_per_1000: f64,
}

/// Why a `--pose-offset` / `--pose-drift` text was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("expected four finite numbers x,y,z,yaw_deg, got {0:?}")]
pub struct ParseOffsetError(pub String);

/// Parses `x,y,z,yaw_deg` (four finite numbers).
pub fn parse_xyz_yaw(s: &str) -> Result<([f64; 3], f64), ParseOffsetError> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| ParseOffsetError(s.into()))?;
    if v.len() != 4 || !v.iter().all(|x| x.is_finite()) {
        return Err(ParseOffsetError(s.into()));
    }
    Ok(([v[0], v[1], v[2]], v[3]))
}

impl FromStr for PoseOffset {
    type Err = ParseOffsetError;
    /// `x,y,z,yaw_deg` (no drift).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (translation_m, yaw_deg) = parse_xyz_yaw(s)?;
        Ok(Self { translation_m, yaw_deg, ..Self::default() })
    }
}

type M3 = [[f64; 3]; 3];

fn rz(deg: f64) -> M3 {
    let (s, c) = deg.to_radians().sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

fn mul(a: &M3, b: &M3) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

impl PoseOffset {
    /// The header pose of frame `i` whose true pose is `pose`.
    pub fn apply(&self, i: u64, pose: &WorldFromCamera) -> WorldFromCamera {
        let f = i as f64 / 1000.0;
        let r = rz(self.yaw_deg + self.drift_yaw_deg_per_1000 * f);
        let t: [f64; 3] = std::array::from_fn(|a| self.translation_m[a] + self.drift_m_per_1000[a] * f);
        let c = pose.translation_m();
        let rc: [f64; 3] = std::array::from_fn(|a| r[a][0] * c[0] + r[a][1] * c[1] + r[a][2] * c[2] + t[a]);
        WorldFromCamera::from_rotation_rows(rc, &mul(&r, &pose.rotation_rows()))
    }
}

impl MetaRewrite for PoseOffset {
    fn rewrite(&mut self, i: u64, meta: &mut FrameMeta) {
        meta.world_from_camera = self.apply(i, &meta.world_from_camera);
    }
}

/// A source whose header poses are put in another frame by a [`PoseOffset`].
pub type OffsetSource = Rewritten<PoseOffset>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_is_a_rigid_yaw_and_shift_with_linear_drift() {
        let o = PoseOffset {
            translation_m: [1.0, 2.0, 0.5],
            yaw_deg: 90.0,
            drift_m_per_1000: [0.01, 0.0, 0.0],
            drift_yaw_deg_per_1000: 0.0,
        };
        let p = WorldFromCamera::from_parts([1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]);
        let h = o.apply(0, &p);
        assert!((h.translation_m()[0] - 1.0).abs() < 1e-12 && (h.translation_m()[1] - 3.0).abs() < 1e-12);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((h.quat_xyzw()[2] - s).abs() < 1e-9 && (h.quat_xyzw()[3] - s).abs() < 1e-9);
        let h2 = o.apply(1000, &p);
        assert!((h2.translation_m()[0] - 1.01).abs() < 1e-12);
        assert_eq!("1,2,0.5,90".parse::<PoseOffset>().unwrap().yaw_deg, 90.0);
        assert!("1,2,3".parse::<PoseOffset>().is_err());
        assert!("1,2,3,nan".parse::<PoseOffset>().is_err());
    }
}
