//! Geometry at the bottom of kitpick: rigid poses with named frames, planes,
//! and the error metrics the study reports (Euclidean translation error and the
//! angle of `q_truth · q_est⁻¹`, its equation 2).
//!
//! All lengths are metres and all angles radians. Naming follows
//! `T_a_b`: the pose of frame `b` expressed in frame `a`, so that
//! `p_a = T_a_b * p_b`.

pub mod floor;
pub mod layout;

pub use floor::{yaw_of, Footprint, Pose2, PoseRecord};

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform `T_parent_child` (rotation + translation), in metres.
pub type Pose = Isometry3<f64>;

/// A 3-D point or vector, metres.
pub type Vec3 = Vector3<f64>;

/// Builds a pose from a rotation whose columns are the child's x, y, z axes
/// expressed in the parent frame, and the child's origin in the parent frame.
///
/// The columns are re-orthonormalised (via the nearest rotation), so slightly
/// noisy axes are accepted.
pub fn pose_from_axes(x: Vec3, y: Vec3, z: Vec3, origin: Vec3) -> Pose {
    let m = Matrix3::from_columns(&[x, y, z]);
    let rot = nalgebra::Rotation3::from_matrix_eps(&m, 1e-12, 100, nalgebra::Rotation3::identity());
    Isometry3::from_parts(
        Translation3::from(origin),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// Translation error between two poses: the Euclidean distance of their origins (metres).
pub fn translation_error(truth: &Pose, estimate: &Pose) -> f64 {
    (truth.translation.vector - estimate.translation.vector).norm()
}

/// Orientation error as in the study's equation 2: the rotation angle of
/// `q_truth · q_est⁻¹`, in radians, in `[0, π]`.
pub fn orientation_error(truth: &Pose, estimate: &Pose) -> f64 {
    let q = truth.rotation * estimate.rotation.inverse();
    q.angle()
}

/// An oriented plane `n · p + d = 0` with unit normal `n`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vec3,
    /// Offset: the signed distance of the frame origin is `d`.
    pub d: f64,
}

impl Plane {
    /// Plane through `point` with the given (not necessarily unit) normal.
    /// Returns `None` for a zero normal.
    pub fn from_point_normal(point: &Vec3, normal: &Vec3) -> Option<Self> {
        let n = normal.try_normalize(1e-12)?;
        Some(Self {
            normal: n,
            d: -n.dot(point),
        })
    }

    /// Plane through three points, `None` when they are (nearly) collinear.
    pub fn from_points(a: &Vec3, b: &Vec3, c: &Vec3) -> Option<Self> {
        Self::from_point_normal(a, &(b - a).cross(&(c - a)))
    }

    /// Signed distance of `p` to the plane (positive on the normal's side).
    #[inline]
    pub fn signed_distance(&self, p: &Vec3) -> f64 {
        self.normal.dot(p) + self.d
    }

    /// The same plane with the normal flipped.
    pub fn flipped(&self) -> Self {
        Self {
            normal: -self.normal,
            d: -self.d,
        }
    }

    /// Oriented so that the frame origin (the camera centre, for clouds in the
    /// camera frame) lies on the positive side, i.e. the normal points towards it.
    pub fn facing_origin(&self) -> Self {
        if self.d < 0.0 {
            self.flipped()
        } else {
            *self
        }
    }

    /// Where the ray from the origin through `dir` meets the plane, if it does
    /// in front of the origin.
    // Inline: the localizer calls it per pixel from another crate.
    #[inline]
    pub fn intersect_ray_from_origin(&self, dir: &Vec3) -> Option<Vec3> {
        let denom = self.normal.dot(dir);
        if denom.abs() < 1e-12 {
            return None;
        }
        let t = -self.d / denom;
        (t > 0.0).then(|| dir * t)
    }

    /// Orthogonal projection of `p` onto the plane.
    pub fn project(&self, p: &Vec3) -> Vec3 {
        p - self.normal * self.signed_distance(p)
    }
}

/// Least-squares plane of a set of points (total least squares: the normal is
/// the eigenvector of the scatter matrix with the smallest eigenvalue).
///
/// Returns the plane and the RMS orthogonal residual, or `None` for fewer than
/// three points or a degenerate (collinear) set.
pub fn fit_plane<I>(points: I) -> Option<(Plane, f64)>
where
    I: IntoIterator<Item = Vec3> + Clone,
{
    let mut n = 0usize;
    let mut sum = Vec3::zeros();
    for p in points.clone() {
        sum += p;
        n += 1;
    }
    if n < 3 {
        return None;
    }
    let mean = sum / n as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let q = p - mean;
        cov += q * q.transpose();
    }
    fit_plane_from_moments(mean, cov, n)
}

/// Plane from the centroid and the (unnormalised) scatter matrix of `n` points.
pub fn fit_plane_from_moments(mean: Vec3, scatter: Matrix3<f64>, n: usize) -> Option<(Plane, f64)> {
    if n < 3 || !scatter.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = nalgebra::SymmetricEigen::new(scatter);
    let ev = eig.eigenvalues;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| ev[a].total_cmp(&ev[b]));
    let (imin, imid) = (order[0], order[1]);
    // A plane needs two well-spread directions: reject collinear sets.
    if ev[imid] <= 1e-12 * (1.0 + ev[order[2]]) {
        return None;
    }
    let normal: Vec3 = eig.eigenvectors.column(imin).into_owned();
    let plane = Plane::from_point_normal(&mean, &normal)?;
    let rms = (ev[imin].max(0.0) / n as f64).sqrt();
    Some((plane, rms))
}

/// Angle between two vectors, radians (0 for a zero vector).
pub fn angle_between(a: &Vec3, b: &Vec3) -> f64 {
    let na = a.norm();
    let nb = b.norm();
    if na == 0.0 || nb == 0.0 {
        return 0.0;
    }
    (a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn orientation_error_of_known_rotation() {
        let a = Pose::identity();
        let b = Pose::from_parts(
            Translation3::new(0.003, 0.0, 0.004),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.01),
        );
        assert!((orientation_error(&a, &b) - 0.01).abs() < 1e-12);
        assert!((translation_error(&a, &b) - 0.005).abs() < 1e-12);
    }

    #[test]
    fn plane_fit_recovers_plane() {
        let pts: Vec<Vec3> = (0..100)
            .map(|i| {
                let x = (i % 10) as f64 * 0.01;
                let y = (i / 10) as f64 * 0.01;
                Vec3::new(x, y, 0.5 + 0.1 * x)
            })
            .collect();
        let (pl, rms) = fit_plane(pts.iter().copied()).unwrap();
        assert!(rms < 1e-9);
        let expect = Vec3::new(-0.1, 0.0, 1.0).normalize();
        assert!(angle_between(&pl.normal, &expect).min(angle_between(&-pl.normal, &expect)) < 1e-9);
    }

    #[test]
    fn collinear_points_give_no_plane() {
        let pts: Vec<Vec3> = (0..10).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        assert!(fit_plane(pts.iter().copied()).is_none());
        assert!(fit_plane(pts[..2].iter().copied()).is_none());
    }

    proptest! {
        #[test]
        fn orientation_error_is_symmetric_and_bounded(ax in -1.0f64..1.0, ay in -1.0f64..1.0, az in -1.0f64..1.0, ang in 0.0f64..3.1) {
            let axis = Vector3::new(ax, ay, az);
            prop_assume!(axis.norm() > 1e-3);
            let q = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), ang);
            let a = Pose::identity();
            let b = Pose::from_parts(Translation3::identity(), q);
            let e1 = orientation_error(&a, &b);
            let e2 = orientation_error(&b, &a);
            prop_assert!((e1 - e2).abs() < 1e-9);
            prop_assert!((e1 - ang).abs() < 1e-7);
        }

        #[test]
        fn ray_intersection_lies_on_plane(nx in -1.0f64..1.0, ny in -1.0f64..1.0, d in 0.1f64..2.0, dx in -0.5f64..0.5, dy in -0.5f64..0.5) {
            let n = Vector3::new(nx, ny, -1.0).normalize();
            let pl = Plane { normal: n, d };
            if let Some(p) = pl.intersect_ray_from_origin(&Vector3::new(dx, dy, 1.0)) {
                prop_assert!(pl.signed_distance(&p).abs() < 1e-9);
            }
        }
    }
}

/// Pinhole intrinsics of a camera in the optical frame (x right, y down,
/// z forward); pixel centres at integer coordinates, the top-left pixel's
/// centre is (0, 0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PinholeIntrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl PinholeIntrinsics {
    /// Intrinsics of an ideal camera with the given size and horizontal /
    /// vertical fields of view (radians), principal point at the image centre.
    pub fn from_fov(width: u32, height: u32, hfov: f64, vfov: f64) -> Self {
        let fx = 0.5 * width as f64 / (0.5 * hfov).tan();
        let fy = 0.5 * height as f64 / (0.5 * vfov).tan();
        Self {
            fx,
            fy,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
            width,
            height,
        }
    }

    /// Direction (not normalised, z = 1) of the ray through pixel (u, v).
    #[inline]
    pub fn ray(&self, u: f64, v: f64) -> Vec3 {
        Vec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Pixel coordinates of a point in the camera frame (`None` behind the camera).
    #[inline]
    pub fn project(&self, p: &Vec3) -> Option<(f64, f64)> {
        (p.z > 1e-9).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Checks that the values describe a usable camera.
    pub fn validate(&self) -> Result<(), String> {
        let all = [self.fx, self.fy, self.cx, self.cy];
        if !all.iter().all(|v| v.is_finite()) {
            return Err("intrinsics must be finite numbers".into());
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(format!(
                "focal lengths must be positive (fx={}, fy={})",
                self.fx, self.fy
            ));
        }
        Ok(())
    }
}

/// Least-squares plane constrained to contain the direction `up` (a vertical
/// plane for gravity-up): a 2-D line fit of the points projected along `up`.
/// Returns the plane and RMS residual, `None` for a degenerate set.
pub fn fit_vertical_plane<I>(points: I, up: &Vec3) -> Option<(Plane, f64)>
where
    I: IntoIterator<Item = Vec3> + Clone,
{
    let up = up.try_normalize(1e-12)?;
    let e1 = if up.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let e1 = (e1 - up * up.dot(&e1)).normalize();
    let e2 = up.cross(&e1);
    let (mut n, mut sa, mut sb) = (0usize, 0.0, 0.0);
    for p in points.clone() {
        sa += p.dot(&e1);
        sb += p.dot(&e2);
        n += 1;
    }
    if n < 2 {
        return None;
    }
    let (ma, mb) = (sa / n as f64, sb / n as f64);
    let (mut caa, mut cab, mut cbb) = (0.0, 0.0, 0.0);
    for p in points {
        let (a, b) = (p.dot(&e1) - ma, p.dot(&e2) - mb);
        caa += a * a;
        cab += a * b;
        cbb += b * b;
    }
    // Smallest eigenvector of [[caa, cab], [cab, cbb]].
    let tr = caa + cbb;
    let disc = ((caa - cbb).powi(2) + 4.0 * cab * cab).sqrt();
    let lmin = (tr - disc) / 2.0;
    let lmax = (tr + disc) / 2.0;
    if lmax <= 1e-12 {
        return None;
    }
    let (va, vb) = if cab.abs() > 1e-15 {
        (lmin - cbb, cab)
    } else if caa < cbb {
        (1.0, 0.0)
    } else {
        (0.0, 1.0)
    };
    let normal = e1 * va + e2 * vb;
    let mean = e1 * ma + e2 * mb;
    let plane = Plane::from_point_normal(&mean, &normal)?;
    Some((plane, (lmin.max(0.0) / n as f64).sqrt()))
}

/// Least-squares plane constrained to the normal `up` (a horizontal plane).
pub fn fit_horizontal_plane<I>(points: I, up: &Vec3) -> Option<(Plane, f64)>
where
    I: IntoIterator<Item = Vec3> + Clone,
{
    let up = up.try_normalize(1e-12)?;
    let (mut n, mut s, mut ss) = (0usize, 0.0, 0.0);
    for p in points {
        let h = p.dot(&up);
        s += h;
        ss += h * h;
        n += 1;
    }
    if n < 1 {
        return None;
    }
    let m = s / n as f64;
    Some((
        Plane { normal: up, d: -m },
        ((ss / n as f64 - m * m).max(0.0)).sqrt(),
    ))
}

#[cfg(test)]
mod constrained_tests {
    use super::*;

    #[test]
    fn vertical_fit_contains_up() {
        let up = Vec3::new(0.0, -0.98, 0.2).normalize();
        let n_true = Vec3::new(0.3, 0.0, -1.0);
        let n_true = (n_true - up * up.dot(&n_true)).normalize();
        let e = n_true.cross(&up);
        let pts: Vec<Vec3> = (0..50)
            .map(|i| n_true * -0.5 + e * (i % 10) as f64 * 0.02 + up * (i / 10) as f64 * 0.03)
            .collect();
        let (pl, rms) = fit_vertical_plane(pts.iter().copied(), &up).unwrap();
        assert!(rms < 1e-9);
        assert!(pl.normal.dot(&up).abs() < 1e-9);
        assert!(angle_between(&pl.normal, &n_true).min(angle_between(&-pl.normal, &n_true)) < 1e-9);
        let (h, _) = fit_horizontal_plane(pts.iter().copied(), &up).unwrap();
        assert!((h.normal - up).norm() < 1e-12);
    }
}
