//! Planar-square pose: IPPE (Collins & Bartoli, "Infinitesimal Plane-based
//! Pose Estimation", 2014) gives the two poses a square's homography allows;
//! both are refined by Gauss–Newton on the pixel reprojection error, and the
//! ratio of their errors tells how ambiguous the view is (the classic flip of
//! a small marker seen nearly head-on).
//!
//! Marker frame: origin at the centre, x to the marker's right, y to its top,
//! z out of the printed face.

use crate::detect::homography;
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use nalgebra::{Matrix2, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector2};

/// Brown–Conrady lens distortion (OpenCV's k1 k2 p1 p2 k3).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Distortion {
    /// Radial r².
    pub k1: f64,
    /// Radial r⁴.
    pub k2: f64,
    /// Tangential 1.
    pub p1: f64,
    /// Tangential 2.
    pub p2: f64,
    /// Radial r⁶.
    pub k3: f64,
}

impl Distortion {
    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2;
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverts `distort` by fixed-point iteration (converges for real lenses).
    fn undistort(&self, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.distort(x, y);
            x += xd - dx;
            y += yd - dy;
        }
        (x, y)
    }
}

/// One pose hypothesis.
#[derive(Debug, Clone, Copy)]
pub struct PoseSolution {
    /// `T_camera_marker`.
    pub t_camera_marker: Pose,
    /// RMS reprojection error of the four corners, pixels.
    pub reprojection_error_px: f64,
    /// 1-σ orientation uncertainty (largest axis), radians, for corners
    /// good to `CORNER_SIGMA_PX`: small, far, face-on markers have a poorly
    /// determined orientation even when the two solutions are not confused.
    pub orientation_std: f64,
    /// 1-σ position uncertainty (largest axis), metres.
    pub position_std: f64,
}

/// Corner accuracy assumed for the uncertainty estimate, pixels.
pub const CORNER_SIGMA_PX: f64 = 0.2;

/// Both IPPE solutions, best first.
#[derive(Debug, Clone, Copy)]
pub struct MarkerPose {
    /// The solution with the lower reprojection error.
    pub best: PoseSolution,
    /// The other (flipped) solution.
    pub alternative: PoseSolution,
    /// `best.error / alternative.error` in [0, 1]: near 1 the two poses
    /// explain the corners equally well and the orientation is ambiguous.
    pub ambiguity: f64,
}

fn object_points(side: f64) -> [Vec3; 4] {
    let h = side / 2.0;
    [
        Vec3::new(-h, h, 0.0),
        Vec3::new(h, h, 0.0),
        Vec3::new(h, -h, 0.0),
        Vec3::new(-h, -h, 0.0),
    ]
}

fn project(k: &PinholeIntrinsics, dist: &Distortion, p: &Vec3) -> Option<[f64; 2]> {
    if p.z <= 1e-9 {
        return None;
    }
    let (x, y) = dist.distort(p.x / p.z, p.y / p.z);
    Some([k.fx * x + k.cx, k.fy * y + k.cy])
}

fn rms_error(
    pose: &Pose,
    obj: &[Vec3; 4],
    px: &[[f64; 2]; 4],
    k: &PinholeIntrinsics,
    dist: &Distortion,
) -> f64 {
    let mut s = 0.0;
    for (o, p) in obj.iter().zip(px) {
        match project(k, dist, &(pose * nalgebra::Point3::from(*o)).coords) {
            Some(q) => s += (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2),
            None => return f64::INFINITY,
        }
    }
    (s / 4.0).sqrt()
}

/// Pose of a square marker of side `side` (metres) from its four corners
/// (pixels, OpenCV order). `None` for degenerate corners.
pub fn estimate_pose(
    corners: &[[f64; 2]; 4],
    side: f64,
    k: &PinholeIntrinsics,
    dist: Option<&Distortion>,
) -> Option<MarkerPose> {
    let dist = dist.copied().unwrap_or_default();
    let obj = object_points(side);
    // Normalised, undistorted image coordinates.
    let norm: [[f64; 2]; 4] = corners.map(|c| {
        let (x, y) = dist.undistort((c[0] - k.cx) / k.fx, (c[1] - k.cy) / k.fy);
        [x, y]
    });
    let src = obj.map(|o| [o.x, o.y]);
    let hm = homography(&src, &norm)?;
    let (r1, r2) = ippe_rotations(&hm)?;
    let mut sols: Vec<PoseSolution> = [r1, r2]
        .into_iter()
        .filter_map(|r| {
            let t = translation_for(&r, &obj, &norm)?;
            let pose = refine(
                Pose::from_parts(
                    Translation3::from(t),
                    UnitQuaternion::from_rotation_matrix(&r),
                ),
                &obj,
                corners,
                k,
                &dist,
            );
            let e = rms_error(&pose, &obj, corners, k, &dist);
            let (orientation_std, position_std) = uncertainty(&pose, &obj, k, &dist);
            e.is_finite().then_some(PoseSolution {
                t_camera_marker: pose,
                reprojection_error_px: e,
                orientation_std,
                position_std,
            })
        })
        .collect();
    if sols.is_empty() {
        return None;
    }
    sols.sort_by(|a, b| a.reprojection_error_px.total_cmp(&b.reprojection_error_px));
    let best = sols[0];
    let alternative = *sols.get(1).unwrap_or(&best);
    let ambiguity = if alternative.reprojection_error_px > 0.0 {
        (best.reprojection_error_px / alternative.reprojection_error_px).min(1.0)
    } else {
        1.0
    };
    Some(MarkerPose {
        best,
        alternative,
        ambiguity,
    })
}

/// The two rotations IPPE derives from the homography's Jacobian at the
/// marker centre.
fn ippe_rotations(hm: &Matrix3<f64>) -> Option<(Rotation3<f64>, Rotation3<f64>)> {
    let v = Vector2::new(hm[(0, 2)], hm[(1, 2)]);
    let jac = Matrix2::new(
        hm[(0, 0)] - hm[(2, 0)] * v.x,
        hm[(0, 1)] - hm[(2, 1)] * v.x,
        hm[(1, 0)] - hm[(2, 0)] * v.y,
        hm[(1, 1)] - hm[(2, 1)] * v.y,
    );
    // Rv turns the optical axis onto the ray through the marker centre.
    let t = Vec3::new(v.x, v.y, 1.0).normalize();
    let rv = Rotation3::rotation_between(&Vec3::z(), &t).unwrap_or_else(Rotation3::identity);
    let rvm = rv.matrix();
    let bmat = Matrix2::new(
        rvm[(0, 0)] - v.x * rvm[(2, 0)],
        rvm[(0, 1)] - v.x * rvm[(2, 1)],
        rvm[(1, 0)] - v.y * rvm[(2, 0)],
        rvm[(1, 1)] - v.y * rvm[(2, 1)],
    );
    let a = bmat.try_inverse()? * jac;
    let aat = a * a.transpose();
    let gamma = (0.5
        * (aat[(0, 0)]
            + aat[(1, 1)]
            + ((aat[(0, 0)] - aat[(1, 1)]).powi(2) + 4.0 * aat[(0, 1)].powi(2)).sqrt()))
    .sqrt();
    if gamma.is_nan() || gamma <= 1e-12 {
        return None;
    }
    let r22 = a / gamma;
    let hh = Matrix2::identity() - r22.transpose() * r22;
    let mut b = Vector2::new(hh[(0, 0)].max(0.0).sqrt(), hh[(1, 1)].max(0.0).sqrt());
    if hh[(0, 1)] < 0.0 {
        b.y = -b.y;
    }
    let d =
        Vec3::new(r22[(0, 0)], r22[(1, 0)], b.x).cross(&Vec3::new(r22[(0, 1)], r22[(1, 1)], b.y));
    let (c, aa) = (Vector2::new(d.x, d.y), d.z);
    let build = |sign: f64| {
        let m = Matrix3::new(
            r22[(0, 0)],
            r22[(0, 1)],
            sign * c.x,
            r22[(1, 0)],
            r22[(1, 1)],
            sign * c.y,
            sign * b.x,
            sign * b.y,
            aa,
        );
        Rotation3::from_matrix_eps(&(rvm * m), 1e-12, 50, Rotation3::identity())
    };
    Some((build(1.0), build(-1.0)))
}

/// Least-squares translation for a known rotation (linear in t).
fn translation_for(r: &Rotation3<f64>, obj: &[Vec3; 4], norm: &[[f64; 2]; 4]) -> Option<Vec3> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vec3::zeros();
    for (o, x) in obj.iter().zip(norm) {
        let p = r * o;
        // u(p.z + tz) = p.x + tx  →  [-1, 0, u]·t = p.x − u p.z
        for (row, rhs) in [
            (Vec3::new(-1.0, 0.0, x[0]), p.x - x[0] * p.z),
            (Vec3::new(0.0, -1.0, x[1]), p.y - x[1] * p.z),
        ] {
            ata += row * row.transpose();
            atb += row * rhs;
        }
    }
    let t = ata.try_inverse()? * atb;
    (t.z > 0.0).then_some(t)
}

/// Local 6-DoF covariance σ²(JᵀJ)⁻¹ of the pixel projections; the largest
/// standard deviations of its rotation and translation blocks.
fn uncertainty(
    pose: &Pose,
    obj: &[Vec3; 4],
    k: &PinholeIntrinsics,
    dist: &Distortion,
) -> (f64, f64) {
    let proj = |p: &Pose| -> Option<nalgebra::SVector<f64, 8>> {
        let mut r = nalgebra::SVector::<f64, 8>::zeros();
        for (i, o) in obj.iter().enumerate() {
            let q = project(k, dist, &(p * nalgebra::Point3::from(*o)).coords)?;
            r[2 * i] = q[0];
            r[2 * i + 1] = q[1];
        }
        Some(r)
    };
    let Some(r0) = proj(pose) else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let mut jac = nalgebra::SMatrix::<f64, 8, 6>::zeros();
    for j in 0..6 {
        let h = if j < 3 {
            1e-6
        } else {
            1e-6 * pose.translation.vector.norm().max(0.1)
        };
        let mut d = Vec3::zeros();
        d[j % 3] = h;
        let p = if j < 3 {
            Pose::from_parts(
                pose.translation,
                UnitQuaternion::from_scaled_axis(d) * pose.rotation,
            )
        } else {
            Pose::from_parts(
                Translation3::from(pose.translation.vector + d),
                pose.rotation,
            )
        };
        let Some(r1) = proj(&p) else {
            return (f64::INFINITY, f64::INFINITY);
        };
        jac.set_column(j, &((r1 - r0) / h));
    }
    let Some(cov) = (jac.transpose() * jac).try_inverse() else {
        return (f64::INFINITY, f64::INFINITY);
    };
    let cov = cov * CORNER_SIGMA_PX * CORNER_SIGMA_PX;
    let largest = |m: nalgebra::Matrix3<f64>| {
        nalgebra::SymmetricEigen::new(m)
            .eigenvalues
            .max()
            .max(0.0)
            .sqrt()
    };
    (
        largest(cov.fixed_view::<3, 3>(0, 0).into_owned()),
        largest(cov.fixed_view::<3, 3>(3, 3).into_owned()),
    )
}

/// Gauss–Newton on the pixel residuals (numeric Jacobian: 8 residuals, 6 unknowns).
fn refine(
    pose: Pose,
    obj: &[Vec3; 4],
    px: &[[f64; 2]; 4],
    k: &PinholeIntrinsics,
    dist: &Distortion,
) -> Pose {
    let residuals = |p: &Pose| -> Option<nalgebra::SVector<f64, 8>> {
        let mut r = nalgebra::SVector::<f64, 8>::zeros();
        for (i, (o, obs)) in obj.iter().zip(px).enumerate() {
            let q = project(k, dist, &(p * nalgebra::Point3::from(*o)).coords)?;
            r[2 * i] = q[0] - obs[0];
            r[2 * i + 1] = q[1] - obs[1];
        }
        Some(r)
    };
    let perturb = |p: &Pose, d: &nalgebra::SVector<f64, 6>| -> Pose {
        let rot = UnitQuaternion::from_scaled_axis(Vec3::new(d[0], d[1], d[2])) * p.rotation;
        Pose::from_parts(
            Translation3::from(p.translation.vector + Vec3::new(d[3], d[4], d[5])),
            rot,
        )
    };
    let mut cur = pose;
    for _ in 0..10 {
        let Some(r0) = residuals(&cur) else { break };
        let mut jac = nalgebra::SMatrix::<f64, 8, 6>::zeros();
        for j in 0..6 {
            let mut d = nalgebra::SVector::<f64, 6>::zeros();
            let h = if j < 3 {
                1e-6
            } else {
                1e-6 * cur.translation.vector.norm().max(0.1)
            };
            d[j] = h;
            let Some(r1) = residuals(&perturb(&cur, &d)) else {
                return cur;
            };
            jac.set_column(j, &((r1 - r0) / h));
        }
        let jtj = jac.transpose() * jac + nalgebra::SMatrix::<f64, 6, 6>::identity() * 1e-9;
        let Some(inv) = jtj.try_inverse() else { break };
        let step = -(inv * jac.transpose() * r0);
        let next = perturb(&cur, &step);
        match residuals(&next) {
            Some(r1) if r1.norm() < r0.norm() => cur = next,
            _ => break,
        }
        if step.norm() < 1e-10 {
            break;
        }
    }
    cur
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> PinholeIntrinsics {
        PinholeIntrinsics {
            fx: 600.0,
            fy: 600.0,
            cx: 320.0,
            cy: 240.0,
            width: 640,
            height: 480,
        }
    }

    fn corners_of(pose: &Pose, side: f64, dist: &Distortion) -> [[f64; 2]; 4] {
        object_points(side)
            .map(|o| project(&k(), dist, &(pose * nalgebra::Point3::from(o)).coords).unwrap())
    }

    #[test]
    fn recovers_a_tilted_pose() {
        let truth = Pose::from_parts(
            Translation3::new(0.05, -0.03, 0.4),
            UnitQuaternion::from_euler_angles(2.6, 0.3, 0.2),
        );
        for dist in [
            Distortion::default(),
            Distortion {
                k1: -0.2,
                k2: 0.05,
                p1: 0.001,
                p2: -0.001,
                k3: 0.0,
            },
        ] {
            let c = corners_of(&truth, 0.05, &dist);
            let p = estimate_pose(&c, 0.05, &k(), Some(&dist)).unwrap();
            let e = p.best.t_camera_marker;
            assert!((e.translation.vector - truth.translation.vector).norm() < 1e-6);
            assert!(kitpick_geometry::orientation_error(&truth, &e) < 1e-5);
            assert!(p.best.reprojection_error_px < 1e-6);
            assert!(
                p.ambiguity < 0.1,
                "a 35° tilt at 0.4 m is not ambiguous: {}",
                p.ambiguity
            );
        }
    }

    #[test]
    fn face_on_and_far_is_ambiguous() {
        // Rotated 180° about x: the marker's z axis points back at the camera.
        let truth = Pose::from_parts(
            Translation3::new(0.0, 0.0, 3.0),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.02, 0.0),
        );
        let mut c = corners_of(&truth, 0.05, &Distortion::default());
        // Half a pixel of corner noise swamps the perspective cue.
        c[0][0] += 0.3;
        c[2][1] -= 0.3;
        let p = estimate_pose(&c, 0.05, &k(), None).unwrap();
        assert!(p.ambiguity > 0.5, "{}", p.ambiguity);
    }
}
