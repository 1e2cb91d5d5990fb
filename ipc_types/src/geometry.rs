//! The one geometry of every Vigil process: camera poses as [`WorldFromCamera`] over
//! nalgebra's `Isometry3<f64>`, and the [`Intrinsics`] / [`PinholeCamera`] that map between the
//! camera frame and pixels.
//!
//! Frames carry their pose as plain numbers (translation + quaternion `x, y, z, w`, see
//! [`crate::FrameHeader`]); [`WorldFromCamera::from_parts`] and [`WorldFromCamera::parts`] are
//! the only crossings between that wire form and the maths. Conventions: the camera frame is
//! the optical frame (x right, y down, z forward); pixel centres are at integer coordinates.

mod rigid;

pub use nalgebra::{
    Isometry3, Matrix3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3,
};
pub use rigid::{
    Rigid, absolute_orientation, angle_between, exp_so3, rigid, rigid_is_finite, rotation_angle,
    transform_point,
};

/// A rigid `world_from_camera` transform: maps points of the camera's optical frame into the
/// world frame. Also used for any `a_from_b` between two such frames (a run's alignment to its
/// baseline), since the maths is the same.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldFromCamera(pub Isometry3<f64>);

impl Default for WorldFromCamera {
    fn default() -> Self {
        Self::identity()
    }
}

impl WorldFromCamera {
    /// The identity (camera frame = world frame).
    pub fn identity() -> Self {
        Self(Isometry3::identity())
    }

    /// From the wire form: translation in metres and a unit quaternion `x, y, z, w`, taken as it
    /// is, so that [`Self::is_unit`] still refuses a corrupt one (a stored pose read back, a
    /// zero or NaN quaternion) instead of it becoming a silent identity.
    pub fn from_parts(translation_m: [f64; 3], quat_xyzw: [f64; 4]) -> Self {
        let [x, y, z, w] = quat_xyzw;
        let rotation = UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z));
        Self(Isometry3::from_parts(Translation3::from(Vector3::from(translation_m)), rotation))
    }

    /// From the wire form with the quaternion renormalised (a frame's header after its norm was
    /// checked to be near 1). A zero or non-finite quaternion is kept as it is.
    pub fn from_parts_normalized(translation_m: [f64; 3], quat_xyzw: [f64; 4]) -> Self {
        let n = quat_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
        if n > 0.0 && n.is_finite() {
            Self::from_parts(translation_m, quat_xyzw.map(|v| v / n))
        } else {
            Self::from_parts(translation_m, quat_xyzw)
        }
    }

    /// From a rotation matrix given as rows (columns = the camera axes in the world) and a
    /// translation. The quaternion's sign is chosen so that `w >= 0`: equal rotations give equal
    /// bytes on the wire.
    ///
    /// Shepperd's method (pivot on the largest of the trace and the diagonal), written out as the
    /// sensors had it, rather than nalgebra's `from_rotation_matrix`: the synthetic world builds
    /// its camera poses this way, and its frames must stay byte-identical.
    pub fn from_rotation_rows(translation_m: [f64; 3], m: &[[f64; 3]; 3]) -> Self {
        let trace = m[0][0] + m[1][1] + m[2][2];
        let q = if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, 0.25 * s]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s, (m[2][1] - m[1][2]) / s]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [(m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s, (m[0][2] - m[2][0]) / s]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [(m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s, (m[1][0] - m[0][1]) / s]
        };
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let k = if q[3] < 0.0 { -1.0 } else { 1.0 } / n;
        Self::from_parts(translation_m, [q[0] * k, q[1] * k, q[2] * k, q[3] * k])
    }

    /// The wire form: translation (metres) and quaternion `x, y, z, w`.
    pub fn parts(&self) -> ([f64; 3], [f64; 4]) {
        (self.translation_m(), self.quat_xyzw())
    }

    /// The camera centre in the world frame, metres.
    pub fn translation_m(&self) -> [f64; 3] {
        self.0.translation.vector.into()
    }

    /// The rotation as a unit quaternion `x, y, z, w`.
    pub fn quat_xyzw(&self) -> [f64; 4] {
        let q = self.0.rotation.quaternion();
        [q.i, q.j, q.k, q.w]
    }

    /// The rotation as rows of a 3×3 matrix; its columns are the camera axes in the world. The
    /// quaternion is normalised first, so a slightly denormalised one (a TUM file's four
    /// decimals) still gives a proper rotation.
    ///
    /// Written out (`1 − 2(y² + z²)`, …) rather than nalgebra's `to_rotation_matrix` (`w² + x² −
    /// y² − z²`, …): the two differ in the last bit, and every pixel the renderer casts, the
    /// fusion back-projects and the change filter projects goes through these rows, so the
    /// published figures stay bit-identical with the maths this replaced.
    pub fn rotation_rows(&self) -> [[f64; 3]; 3] {
        let [x, y, z, w] = self.quat_xyzw();
        let n = (x * x + y * y + z * z + w * w).sqrt();
        quaternion_rows(if n > 0.0 { [x / n, y / n, z / n, w / n] } else { [0.0, 0.0, 0.0, 1.0] })
    }

    /// `self ∘ other`: with `self = a_from_b` and `other = b_from_c`, the transform `a_from_c`
    /// (e.g. `baseline_from_run ∘ run_from_camera = baseline_from_camera`).
    ///
    /// The Hamilton product and the rotation are written out in the order the agent used before
    /// this type existed, so that an unregistered patrol's cameras keep their exact bytes.
    pub fn compose(&self, other: &WorldFromCamera) -> WorldFromCamera {
        let [x1, y1, z1, w1] = self.quat_xyzw();
        let [x2, y2, z2, w2] = other.quat_xyzw();
        let q = [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ];
        let r = self.rotate(&other.translation_m());
        let t = self.translation_m();
        WorldFromCamera::from_parts_normalized([r[0] + t[0], r[1] + t[1], r[2] + t[2]], q)
    }

    /// A vector rotated by this transform's rotation (no translation).
    pub fn rotate(&self, v: &[f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.quat_xyzw();
        // v + 2w (u × v) + 2 u × (u × v), u = (x, y, z).
        let c = [y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]];
        let cc = [y * c[2] - z * c[1], z * c[0] - x * c[2], x * c[1] - y * c[0]];
        [v[0] + 2.0 * (w * c[0] + cc[0]), v[1] + 2.0 * (w * c[1] + cc[1]), v[2] + 2.0 * (w * c[2] + cc[2])]
    }

    /// A camera-frame point in the world frame (through [`Self::rotation_rows`], as the
    /// renderer's rays are).
    pub fn to_world(&self, p_camera: &[f64; 3]) -> [f64; 3] {
        let (r, t, p) = (self.rotation_rows(), self.translation_m(), p_camera);
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, p_world: &[f64; 3]) -> [f64; 3] {
        self.0.inverse_transform_point(&Point3::from(*p_world)).coords.into()
    }

    /// Geodesic angle between the two orientations, radians in `[0, pi]`.
    pub fn angle_to(&self, other: &WorldFromCamera) -> f64 {
        quaternion_angle(&self.0.rotation, &other.0.rotation)
    }

    /// Squared distance between the two camera centres, square metres.
    pub fn distance2_to(&self, other: &WorldFromCamera) -> f64 {
        (self.0.translation.vector - other.0.translation.vector).norm_squared()
    }

    /// Every number finite.
    pub fn is_finite(&self) -> bool {
        let (t, q) = self.parts();
        t.iter().chain(q.iter()).all(|v| v.is_finite())
    }

    /// Every number finite and the quaternion of unit norm (within `1e-3`): a usable pose.
    pub fn is_unit(&self) -> bool {
        self.is_finite() && (self.0.rotation.quaternion().norm() - 1.0).abs() < 1e-3
    }
}

/// The rows of the rotation matrix of the quaternion `x, y, z, w`, taken as it is.
fn quaternion_rows([x, y, z, w]: [f64; 4]) -> [[f64; 3]; 3] {
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Geodesic angle between two orientations, radians in `[0, pi]`: `2 acos |⟨a, b⟩|`, the dot
/// product summed in `x, y, z, w` order. nalgebra's `angle_to` sums the same terms in another
/// order; the keyframe rule compares this angle with its threshold, and synthetic routes turn
/// by exactly that threshold, so the order is kept.
pub fn quaternion_angle(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let (a, b) = (a.quaternion(), b.quaternion());
    let dot = (a.i * b.i + a.j * b.j + a.k * b.k + a.w * b.w).abs().min(1.0);
    2.0 * dot.acos()
}

/// Why a camera model is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// A focal length is not positive and finite.
    #[error("focal lengths must be positive and finite (fx {fx_px}, fy {fy_px})")]
    Focal {
        /// Focal length x, pixels.
        fx_px: f64,
        /// Focal length y, pixels.
        fy_px: f64,
    },
    /// The principal point is not finite.
    #[error("principal point must be finite ({cx_px}, {cy_px})")]
    Principal {
        /// Principal point x, pixels.
        cx_px: f64,
        /// Principal point y, pixels.
        cy_px: f64,
    },
    /// The image has no pixels.
    #[error("image size {width_px}×{height_px} has no pixels")]
    Size {
        /// Width, pixels.
        width_px: u32,
        /// Height, pixels.
        height_px: u32,
    },
}

/// Pinhole intrinsics, pixels (colour and depth are registered and share them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx_px: f64,
    /// Focal length along y, pixels.
    pub fy_px: f64,
    /// Principal point x, pixels from the left edge (pixel centres are at integer coordinates).
    pub cx_px: f64,
    /// Principal point y, pixels from the top edge.
    pub cy_px: f64,
}

impl Intrinsics {
    /// Pixel of a camera-frame point in front of the camera (`z > 0`; callers check).
    #[inline]
    pub fn project(&self, c: &[f64; 3]) -> [f64; 2] {
        [self.fx_px * c[0] / c[2] + self.cx_px, self.fy_px * c[1] / c[2] + self.cy_px]
    }

    /// Camera-frame point of pixel `(u, v)` at depth `z` (metres along the optical axis).
    #[inline]
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx_px) / self.fx_px * z, (v - self.cy_px) / self.fy_px * z, z]
    }

    /// Checks that the model can project: positive finite focal lengths, a finite principal
    /// point.
    pub fn validate(&self) -> Result<(), CameraError> {
        let ok = |f: f64| f.is_finite() && f > 0.0;
        if !ok(self.fx_px) || !ok(self.fy_px) {
            return Err(CameraError::Focal { fx_px: self.fx_px, fy_px: self.fy_px });
        }
        if !self.cx_px.is_finite() || !self.cy_px.is_finite() {
            return Err(CameraError::Principal { cx_px: self.cx_px, cy_px: self.cy_px });
        }
        Ok(())
    }
}

/// A pinhole camera: intrinsics and image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    /// The intrinsics.
    pub intrinsics: Intrinsics,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
}

impl PinholeCamera {
    /// Checks that the model can project and the image has pixels.
    pub fn validate(&self) -> Result<(), CameraError> {
        self.intrinsics.validate()?;
        if self.width_px == 0 || self.height_px == 0 {
            return Err(CameraError::Size { width_px: self.width_px, height_px: self.height_px });
        }
        Ok(())
    }

    /// Pixel of a camera-frame point in front of the camera (`z > 0`; callers check).
    #[inline]
    pub fn project(&self, c: &[f64; 3]) -> [f64; 2] {
        self.intrinsics.project(c)
    }

    /// Camera-frame point of pixel `(u, v)` at depth `z`.
    #[inline]
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        self.intrinsics.unproject(u, v, z)
    }

    /// Whether pixel `(u, v)` lies inside the image with `margin_px` to spare on every side.
    #[inline]
    pub fn contains(&self, px: &[f64; 2], margin_px: f64) -> bool {
        px[0] >= margin_px
            && px[1] >= margin_px
            && px[0] < f64::from(self.width_px) - margin_px
            && px[1] < f64::from(self.height_px) - margin_px
    }
}

/// A camera at a pose: world ↔ camera ↔ pixel. The rotation's rows are computed once, since a
/// posed camera projects thousands of points (the change filter's voxels, a cluster's views).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosedCamera {
    camera: PinholeCamera,
    world_from_camera: WorldFromCamera,
    rows: [[f64; 3]; 3],
}

impl PosedCamera {
    /// The camera `camera` at `world_from_camera`.
    pub fn new(camera: PinholeCamera, world_from_camera: WorldFromCamera) -> Self {
        Self { camera, world_from_camera, rows: world_from_camera.rotation_rows() }
    }

    /// The camera model.
    pub fn camera(&self) -> &PinholeCamera {
        &self.camera
    }

    /// The pose.
    pub fn world_from_camera(&self) -> &WorldFromCamera {
        &self.world_from_camera
    }

    /// The rotation's rows ([`WorldFromCamera::rotation_rows`]).
    pub fn rotation_rows(&self) -> &[[f64; 3]; 3] {
        &self.rows
    }

    /// The camera centre, world metres.
    pub fn centre_m(&self) -> [f64; 3] {
        self.world_from_camera.translation_m()
    }

    /// The optical (z) axis in the world frame.
    pub fn z_axis(&self) -> [f64; 3] {
        [self.rows[0][2], self.rows[1][2], self.rows[2][2]]
    }

    /// Camera-frame coordinates of a world point.
    #[inline]
    pub fn to_camera(&self, p: &[f64; 3]) -> [f64; 3] {
        let t = self.world_from_camera.0.translation.vector;
        let d = [p[0] - t.x, p[1] - t.y, p[2] - t.z];
        let r = &self.rows;
        [
            r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
            r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
            r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
        ]
    }

    /// World coordinates of a camera-frame point.
    #[inline]
    pub fn to_world(&self, c: &[f64; 3]) -> [f64; 3] {
        let r = &self.rows;
        let t = self.world_from_camera.0.translation.vector;
        [
            r[0][0] * c[0] + r[0][1] * c[1] + r[0][2] * c[2] + t.x,
            r[1][0] * c[0] + r[1][1] * c[1] + r[1][2] * c[2] + t.y,
            r[2][0] * c[0] + r[2][1] * c[1] + r[2][2] * c[2] + t.z,
        ]
    }

    /// Pixel of a camera-frame point in front of the camera (`z > 0`; callers check).
    #[inline]
    pub fn project(&self, c: &[f64; 3]) -> [f64; 2] {
        self.camera.project(c)
    }

    /// Pixel of a world point at least `min_z` in front of the camera and inside the image with
    /// `margin_px` to spare, with its depth.
    #[inline]
    pub fn sees(&self, p_world: &[f64; 3], min_z: f64, margin_px: f64) -> Option<([f64; 2], f64)> {
        let c = self.to_camera(p_world);
        if c[2].is_nan() || c[2] <= min_z {
            return None;
        }
        let px = self.camera.project(&c);
        self.camera.contains(&px, margin_px).then_some((px, c[2]))
    }

    /// World point of pixel `(u, v)` at depth `z` (metres along the optical axis).
    #[inline]
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        self.to_world(&self.camera.unproject(u, v, z))
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    /// nalgebra's own answer for the written-out formulas: an independent reference (the
    /// formulas are kept for bit-identical figures, the maths must still be nalgebra's).
    fn reference(t: [f64; 3], q: [f64; 4]) -> Isometry3<f64> {
        let [x, y, z, w] = q;
        Isometry3::from_parts(
            Translation3::from(Vector3::from(t)),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        )
    }

    fn rows_of(iso: &Isometry3<f64>) -> [[f64; 3]; 3] {
        let m = iso.rotation.to_rotation_matrix().into_inner();
        std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
    }

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
    }

    fn quat() -> impl Strategy<Value = [f64; 4]> {
        prop::array::uniform4(-1.0f64..1.0)
            .prop_filter("not near zero", |q| q.iter().map(|v| v * v).sum::<f64>() > 0.01)
    }

    fn point() -> impl Strategy<Value = [f64; 3]> {
        prop::array::uniform3(-50.0f64..50.0)
    }

    proptest! {
        #[test]
        fn rotation_rows_agree_with_nalgebra(q in quat()) {
            let ours = WorldFromCamera::from_parts_normalized([0.0; 3], q).rotation_rows();
            let theirs = rows_of(&reference([0.0; 3], q));
            prop_assert!(close(ours.as_flattened(), theirs.as_flattened(), 1e-12), "{ours:?} vs {theirs:?}");
        }

        #[test]
        fn from_rotation_rows_agrees_with_nalgebra(q in quat(), t in point()) {
            let rows = rows_of(&reference([0.0; 3], q));
            let ours = WorldFromCamera::from_rotation_rows(t, &rows);
            let theirs = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
            let s = if theirs.w < 0.0 { -1.0 } else { 1.0 };
            let theirs = [s * theirs.i, s * theirs.j, s * theirs.k, s * theirs.w];
            prop_assert!(close(&ours.quat_xyzw(), &theirs, 1e-9), "{:?} vs {theirs:?}", ours.quat_xyzw());
            prop_assert!(ours.quat_xyzw()[3] >= 0.0);
            prop_assert_eq!(ours.translation_m(), t);
        }

        #[test]
        fn compose_points_and_angles_agree_with_nalgebra(qa in quat(), qb in quat(), ta in point(), tb in point(), p in point()) {
            let (a, b) = (WorldFromCamera::from_parts_normalized(ta, qa), WorldFromCamera::from_parts_normalized(tb, qb));
            let (ra, rb) = (reference(ta, qa), reference(tb, qb));
            let (t, q) = a.compose(&b).parts();
            let ab = ra * rb;
            let (rt, rq): ([f64; 3], [f64; 4]) = (ab.translation.vector.into(), [ab.rotation.i, ab.rotation.j, ab.rotation.k, ab.rotation.w]);
            prop_assert!(close(&t, &rt, 1e-9));
            prop_assert!(close(&q, &rq, 1e-9) || close(&q, &rq.map(|v| -v), 1e-9));
            let w: [f64; 3] = (ra * Point3::from(p)).coords.into();
            prop_assert!(close(&a.to_world(&p), &w, 1e-9));
            prop_assert!(close(&a.to_camera(&w), &p, 1e-9));
            let turned: [f64; 3] = (ra.rotation * Vector3::from(p)).into();
            prop_assert!(close(&a.rotate(&p), &turned, 1e-9));
            prop_assert!((a.angle_to(&b) - ra.rotation.angle_to(&rb.rotation)).abs() < 1e-6);
        }

        #[test]
        fn project_inverts_unproject(u in 0.0f64..640.0, v in 0.0f64..480.0, z in 0.3f64..10.0, q in quat(), t in point()) {
            let cam = PosedCamera::new(
                PinholeCamera { intrinsics: Intrinsics { fx_px: 525.0, fy_px: 520.0, cx_px: 319.5, cy_px: 239.5 }, width_px: 640, height_px: 480 },
                WorldFromCamera::from_parts_normalized(t, q),
            );
            let w = cam.unproject(u, v, z);
            let (px, depth) = cam.sees(&w, 0.0, 0.0).ok_or_else(|| TestCaseError::fail("not seen"))?;
            prop_assert!(close(&px, &[u, v], 1e-6) && (depth - z).abs() < 1e-9);
        }
    }

    #[test]
    fn bad_poses_and_bad_cameras_are_refused() {
        assert!(!WorldFromCamera::from_parts_normalized([1.0, 2.0, 3.0], [0.0; 4]).is_unit());
        assert!(
            !WorldFromCamera::from_parts_normalized([1.0, 2.0, 3.0], [f64::NAN, 0.0, 0.0, 1.0]).is_unit()
        );
        assert!(
            !WorldFromCamera::from_parts_normalized([f64::NAN, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0]).is_unit()
        );
        assert!(WorldFromCamera::from_parts_normalized([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 2.0]).is_unit());
        assert!(!WorldFromCamera::from_parts([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 2.0]).is_unit());
        let k = Intrinsics { fx_px: 1.0, fy_px: 1.0, cx_px: 0.0, cy_px: 0.0 };
        let ok = PinholeCamera { intrinsics: k, width_px: 1, height_px: 1 };
        assert_eq!(ok.validate(), Ok(()));
        let nan = Intrinsics { fx_px: f64::NAN, ..k };
        assert!(matches!(PinholeCamera { intrinsics: nan, ..ok }.validate(), Err(CameraError::Focal { .. })));
        let inf = Intrinsics { cy_px: f64::INFINITY, ..k };
        assert!(matches!(
            PinholeCamera { intrinsics: inf, ..ok }.validate(),
            Err(CameraError::Principal { .. })
        ));
        assert!(matches!(PinholeCamera { width_px: 0, ..ok }.validate(), Err(CameraError::Size { .. })));
    }
}
