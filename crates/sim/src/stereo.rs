//! A stereo depth camera (Spot's body cameras): depth from disparity, so the
//! error grows with the square of the distance and comes in disparity steps;
//! no depth on untextured surfaces (in blobs, as block matching fails there),
//! in the occlusion shadow beside near objects, and on grazing surfaces.

use crate::camera::DepthFrame;
use crate::caster::{CastKey, FrameCaster, SceneStates};
use crate::scene::{smooth_noise, Scene, Texture};
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Noise of a stereo depth camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoNoise {
    /// Baseline between the two imagers, metres.
    pub baseline: f64,
    /// Disparity noise σ, pixels.
    pub disparity_sigma: f64,
    /// Disparity resolution, pixels (sub-pixel step of the matcher).
    pub disparity_step: f64,
    /// Fraction of untextured area without depth (0 = none).
    pub untextured_holes: f64,
    /// Below this |cos(incidence)| there is no depth.
    pub grazing_cos: f64,
    /// Measurable range, metres.
    pub range: (f64, f64),
    /// Focal length (pixels) the disparity is matched at, when the frame is
    /// a decimated copy of a finer matcher output (`None`: the frame's own).
    pub matcher_focal: Option<f64>,
}

impl Default for StereoNoise {
    fn default() -> Self {
        Self {
            baseline: 0.05,
            disparity_sigma: 0.08,
            disparity_step: 1.0 / 8.0,
            untextured_holes: 0.35,
            grazing_cos: 0.15,
            range: (0.2, 6.0),
            matcher_focal: None,
        }
    }
}

/// A stereo depth camera placed in the world (pose of the left imager's optical frame).
#[derive(Debug, Clone)]
pub struct StereoCamera {
    /// Intrinsics of the depth image.
    pub intrinsics: PinholeIntrinsics,
    /// Pose of the optical frame in the world.
    pub t_world_camera: Pose,
    /// Noise model.
    pub noise: StereoNoise,
}

/// A stereo frame's ray cast before its noise: kept by the caller and
/// handed back to [`StereoCamera::render_reusing`], which skips the cast
/// when nothing the frame can see has moved ([`CastKey`]) and the noise
/// model is the same (from a camera that has not moved, most often known
/// from the scene's states alone: [`CastKey::holds`]). The noise is drawn
/// anew for each frame, so a reused cast gives the same frame, bit for
/// bit, as casting again.
#[derive(Debug, Clone)]
pub struct StereoCast {
    key: CastKey,
    /// The scene's states when `key` was last found to hold.
    states: SceneStates,
    noise: StereoNoise,
    labels: Vec<u16>,
    /// Per pixel: the true disparity `f·b / z` where the matcher can find the
    /// surface (hit, not grazing, not in the occlusion shadow) unless it is a
    /// plain one's hole; NaN elsewhere.
    disparity: Vec<f64>,
    /// Per pixel on plain (untextured) surfaces: the hit point in the world
    /// over the hole pattern's scale (0.12 m); the holes depend on the seed.
    plain_at: Vec<Option<Vec3>>,
    /// Ray direction per column and per row (camera frame, z = 1).
    ray_x: Vec<f64>,
    ray_y: Vec<f64>,
    /// Measured depth per quantised disparity `m · step` (index `m`), NaN
    /// out of range: the frame's one division per pixel looked up. Larger
    /// `m` are computed.
    depth_of_step: Vec<f64>,
}

impl StereoCamera {
    /// Ray-casts the scene and applies the stereo noise model; `seed` fixes the noise.
    pub fn render(&self, scene: &Scene, seed: u64) -> DepthFrame {
        self.render_reusing(scene, seed, &mut None)
    }

    /// As [`StereoCamera::render`], reusing `last`'s cast when its key
    /// matches this frame's, and leaving this frame's cast in `last`.
    pub fn render_reusing(
        &self,
        scene: &Scene,
        seed: u64,
        last: &mut Option<StereoCast>,
    ) -> DepthFrame {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        // Most reused casts are told apart from the scene's states alone,
        // without preparing the frame's caster for its key.
        let known = last.as_ref().is_some_and(|c| {
            c.noise == self.noise && c.key.holds(&c.states, scene, k, &self.t_world_camera)
        });
        if !known {
            let fc = FrameCaster::new(scene, k, &self.t_world_camera);
            let key = fc.key();
            match last {
                Some(c) if c.key == key && c.noise == self.noise => c.states.refresh(scene),
                _ => *last = Some(self.cast(&fc, scene, key)),
            }
        }
        let cast = last.as_ref().expect("cast just made");
        let nz = self.noise;
        let fb = nz.matcher_focal.unwrap_or(k.fx) * nz.baseline;
        let offset = Vec3::repeat(seed as f64 % 97.0);
        let unit = Normal::new(0.0, 1.0).expect("unit normal");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // A matcher step that is a power of two (⅛ px by default) has an
        // exact reciprocal: multiplying by it gives the quotient bit for bit
        // (the same real number, rounded once), without a division per pixel.
        let step_recip = exact_reciprocal(nz.disparity_step);
        let mut pts = vec![[f32::NAN; 3]; w * h];
        for (v, row) in pts.chunks_exact_mut(w.max(1)).enumerate() {
            let ry = cast.ray_y[v];
            for (u, p) in row.iter_mut().enumerate() {
                let i = v * w + u;
                // One draw per pixel, hit or not, so each pixel keeps its draw.
                let eps = unit.sample(&mut rng);
                let d = cast.disparity[i];
                if d.is_nan() {
                    continue;
                }
                // Disparity in the matcher's steps: `m` steps of `step`.
                let x = d + nz.disparity_sigma * eps;
                let m = match step_recip {
                    Some(r) => x * r,
                    None => x / nz.disparity_step,
                }
                .round();
                let d_meas = m * nz.disparity_step;
                if d_meas <= 0.0 {
                    continue;
                }
                let zm = match cast.depth_of_step.get(m as usize) {
                    Some(&zm) => zm,
                    None => in_range(fb / d_meas, nz.range),
                };
                if zm.is_nan() {
                    continue;
                }
                if let Some(q) = cast.plain_at[i] {
                    if smooth_noise(q + offset) < nz.untextured_holes {
                        continue;
                    }
                }
                let rx = cast.ray_x[u];
                *p = [(rx * zm) as f32, (ry * zm) as f32, zm as f32];
            }
        }
        DepthFrame::organized(pts, cast.labels.clone(), k)
    }

    fn cast(&self, fc: &FrameCaster, scene: &Scene, key: CastKey) -> StereoCast {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let mut z = vec![f64::NAN; w * h];
        let mut labels = vec![u16::MAX; w * h];
        let mut facing = vec![false; w * h];
        let mut plain_at = vec![None; w * h];
        let mut hint = None;
        let vis = fc.visibility();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let hit = fc.cast_pixel(&vis, u, v, hint);
                hint = hit.map(|h| h.object);
                let Some(hit) = hit else {
                    continue;
                };
                let dir = fc.dir(u as f64, v as f64);
                z[i] = hit.t;
                labels[i] = hit.object.min(u16::MAX as usize - 1) as u16;
                let o = &scene.objects[hit.object];
                facing[i] = faces(hit.normal.dot(&dir), &dir, self.noise.grazing_cos);
                if matches!(o.texture, Texture::Plain) {
                    plain_at[i] = Some((fc.origin() + dir * hit.t) / 0.12);
                }
            }
        }
        // Occlusion shadow: the right imager cannot see what a nearer object
        // to its side hides; the matcher finds nothing there.
        // (In this frame's pixels: a decimated frame's disparities are smaller.)
        let fkb = k.fx * self.noise.baseline;
        let nz = self.noise;
        let fb = nz.matcher_focal.unwrap_or(k.fx) * nz.baseline;
        let mut disparity = vec![f64::NAN; w * h];
        unshadowed(&z, w, fkb, |i| facing[i], |i| disparity[i] = fb / z[i]);
        // Up to the first step whose depth is nearer than the range (the
        // table stops there, or at 2^16 steps for a range that starts at 0).
        let steps = (fb / (nz.range.0 * nz.disparity_step)).clamp(0.0, 65_535.0) as usize + 2;
        let depth_of_step = (0..steps)
            .map(|m| in_range(fb / (m as f64 * nz.disparity_step), nz.range))
            .collect();
        StereoCast {
            key,
            states: SceneStates::of(scene),
            noise: nz,
            labels,
            disparity,
            plain_at,
            ray_x: (0..w).map(|u| k.ray(u as f64, 0.0).x).collect(),
            ray_y: (0..h).map(|v| k.ray(0.0, v as f64).y).collect(),
            depth_of_step,
        }
    }
}

/// Whether pixel `i` (column `u`) of a row-major depth image lies in the
/// occlusion shadow: some pixel `s` to its left, nearer by 5 % or more,
/// whose disparity (`fkb / z`, in pixels) exceeds this one's by `s` or more.
fn in_shadow(z: &[f64], inv: &[f64], fkb: f64, i: usize, u: usize) -> bool {
    let zi = z[i];
    let span = (fkb / zi).ceil() as usize;
    (1..=span.min(u)).any(|s| {
        let zj = z[i - s];
        zj.is_finite() && zj < zi * 0.95 && fkb * (inv[i - s] - inv[i]) >= s as f64
    })
}

/// Calls `found` for each pixel with a finite depth that `wanted` and not in
/// the occlusion shadow ([`in_shadow`]), rows of `w` pixels.
///
/// A pixel is in the shadow of one `s` to its left only if `inv[i - s] -
/// s / fkb ≥ inv[i]`: the largest left-hand side over the row so far
/// (`reach`, one subtraction a pixel) rules most pixels out without looking
/// at their neighbours (that look was a fifth of a decimated frame). Its
/// rounding is some 10⁻¹⁴ relative, far inside the 10⁻⁹ allowed before it
/// rules a pixel out.
fn unshadowed(
    z: &[f64],
    w: usize,
    fkb: f64,
    wanted: impl Fn(usize) -> bool,
    mut found: impl FnMut(usize),
) {
    // Inverse depths once per pixel, not once per neighbour looked at.
    let inv: Vec<f64> = z.iter().map(|&z| 1.0 / z).collect();
    let step = 1.0 / fkb;
    for (v, row) in z.chunks(w.max(1)).enumerate() {
        let mut reach = f64::NEG_INFINITY;
        for (u, &zi) in row.iter().enumerate() {
            let i = v * w + u;
            if zi.is_finite() && wanted(i) {
                let may_shadow =
                    reach.is_finite() && reach >= inv[i] - 1e-9 * (reach.abs() + inv[i].abs());
                if !(may_shadow && in_shadow(z, &inv, fkb, i, u)) {
                    found(i);
                }
            }
            if zi.is_finite() {
                reach = reach.max(inv[i]);
            }
            reach -= step;
        }
    }
}

/// Whether a surface is seen at least `cos_min` head-on: `|n·d| / |d| ≥
/// cos_min` for `n_dot_d` = n·d, decided as written. Squared, the test needs
/// no square root or division; it decides alone outside a relative 10⁻⁹ of
/// the threshold (rounding moves either side by ~10⁻¹⁵), and within it, or
/// for a threshold ≤ 0, the quotient is formed as written.
#[inline]
fn faces(n_dot_d: f64, d: &Vec3, cos_min: f64) -> bool {
    if cos_min > 0.0 {
        let (lhs, rhs) = (n_dot_d * n_dot_d, cos_min * cos_min * d.norm_squared());
        if lhs > rhs * (1.0 + 1e-9) {
            return true;
        }
        if lhs < rhs * (1.0 - 1e-9) {
            return false;
        }
    }
    (n_dot_d / d.norm()).abs() >= cos_min
}

/// `1 / x` when it is exact (`x` a power of two whose reciprocal is a
/// normal number), so that `y * (1 / x) == y / x` for every `y`.
fn exact_reciprocal(x: f64) -> Option<f64> {
    const MANTISSA: u64 = (1 << 52) - 1;
    let r = 1.0 / x;
    (x.is_normal() && r.is_normal() && x.to_bits() & MANTISSA == 0).then_some(r)
}

/// `z` when it lies in the measurable `range`, NaN otherwise.
#[inline]
fn in_range(z: f64, range: (f64, f64)) -> f64 {
    if z < range.0 || z > range.1 {
        f64::NAN
    } else {
        z
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Object, ObjectKind};
    use kitpick_geometry::pose_from_axes;

    proptest::proptest! {
        /// The shadow's quick rule-out leaves the pixels the neighbour
        /// test leaves, on rows of depths whose disparities lie on a grid of
        /// quarter pixels (so on and next to the test's threshold), with
        /// gaps, near and far.
        #[test]
        fn the_shadow_ruled_out_is_the_shadow_tested(
            quarters in proptest::collection::vec(proptest::option::of(1u32..200), 1..64),
            fkb in proptest::sample::select(vec![2.5, 5.0, 12.5, 31.25]),
            rows in 1usize..4,
        ) {
            let w = quarters.len().div_ceil(rows);
            let z: Vec<f64> = quarters
                .iter()
                .map(|q| q.map_or(f64::NAN, |q| fkb / (0.25 * q as f64)))
                .collect();
            let inv: Vec<f64> = z.iter().map(|&z| 1.0 / z).collect();
            let mut kept = Vec::new();
            unshadowed(&z, w, fkb, |_| true, |i| kept.push(i));
            let plain: Vec<usize> = (0..z.len())
                .filter(|&i| z[i].is_finite() && !in_shadow(&z, &inv, fkb, i, i % w))
                .collect();
            proptest::prop_assert_eq!(kept, plain);
        }

        /// The squared facing test answers as the quotient does, also at
        /// and next to the threshold.
        #[test]
        fn the_facing_test_is_the_quotient_test(
            d in proptest::array::uniform3(-10.0f64..10.0),
            n in proptest::array::uniform3(-1.0f64..1.0),
            cos_min in -0.1f64..1.0,
            nudge in -3i64..=3,
        ) {
            let d = Vec3::from(d);
            let nd = Vec3::from(n).dot(&d);
            let by_quotient = |nd: f64| (nd / d.norm()).abs() >= cos_min;
            proptest::prop_assert_eq!(faces(nd, &d, cos_min), by_quotient(nd));
            // n·d right at the threshold, and a few ulps either side.
            let at = f64::from_bits((cos_min.abs() * d.norm()).to_bits().wrapping_add_signed(nudge));
            proptest::prop_assert_eq!(faces(at, &d, cos_min), by_quotient(at));
        }

        /// Multiplying by the reciprocal of a power of two is dividing by
        /// it, bit for bit, down to subnormal quotients; other steps divide.
        #[test]
        fn an_exact_reciprocal_divides_bit_for_bit(
            y in proptest::num::f64::ANY,
            e in -1030i32..1030,
            m in 1.0f64..2.0,
        ) {
            let x = 2f64.powi(e);
            match exact_reciprocal(x) {
                Some(r) => proptest::prop_assert_eq!((y * r).to_bits(), (y / x).to_bits()),
                None => proptest::prop_assert!(!x.is_normal() || !(1.0 / x).is_normal()),
            }
            if m != 1.0 {
                proptest::prop_assert!(exact_reciprocal(m * x).is_none());
            }
        }
    }

    /// A wall of boxes 2 m ahead of a camera looking along world +y, and a
    /// box that moves (index returned).
    fn scene() -> (Scene, usize) {
        let mut s = Scene::default();
        for i in 0..12 {
            let x = -1.1 + 0.2 * i as f64;
            s.add(Object::cuboid(
                Vec3::new(x, 2.0 + 0.05 * (i % 3) as f64, 0.1 * (i % 4) as f64),
                0.1 * i as f64,
                Vec3::new(0.15, 0.2, 0.6),
                ObjectKind::Structure,
            ));
        }
        let mover = s.add_dynamic(Object::cuboid(
            Vec3::new(0.0, 1.0, 0.0),
            0.0,
            Vec3::new(0.2, 0.2, 0.2),
            ObjectKind::Person,
        ));
        s.build_index();
        (s, mover)
    }

    fn camera() -> StereoCamera {
        StereoCamera {
            intrinsics: PinholeIntrinsics::from_fov(106, 60, 1.4, 0.9),
            t_world_camera: pose_from_axes(Vec3::x(), -Vec3::z(), Vec3::y(), Vec3::zeros()),
            noise: StereoNoise::default(),
        }
    }

    fn same(a: &DepthFrame, b: &DepthFrame) -> bool {
        a.labels == b.labels
            && a.cloud
                .points
                .iter()
                .zip(&b.cloud.points)
                .all(|(p, q)| p.iter().zip(q).all(|(x, y)| x.to_bits() == y.to_bits()))
    }

    /// The noise model as written out per pixel (one ray, its hit, the
    /// shadow test and the noise, with every division done where the
    /// model says): what the per-cast tables must reproduce bit for bit.
    fn by_definition(cam: &StereoCamera, scene: &Scene, seed: u64) -> DepthFrame {
        let k = &cam.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let nz = cam.noise;
        let fc = FrameCaster::new(scene, k, &cam.t_world_camera);
        let hits: Vec<_> = (0..w * h)
            .map(|i| fc.cast(i % w, i / w, (i % w) as f64, (i / w) as f64))
            .collect();
        let z = |i: usize| hits[i].map_or(f64::NAN, |h| h.t);
        let shadowed = |i: usize| {
            let (u, zi) = (i % w, z(i));
            let span = (k.fx * nz.baseline / zi).ceil() as usize;
            (1..=span.min(u)).any(|s| {
                let zj = z(i - s);
                zj.is_finite()
                    && zj < zi * 0.95
                    && k.fx * nz.baseline * (1.0 / zj - 1.0 / zi) >= s as f64
            })
        };
        let f = nz.matcher_focal.unwrap_or(k.fx);
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut labels = vec![u16::MAX; w * h];
        let mut pts = vec![[f32::NAN; 3]; w * h];
        for i in 0..w * h {
            let eps = unit.sample(&mut rng);
            let Some(hit) = hits[i] else { continue };
            labels[i] = hit.object as u16;
            let dir = fc.dir((i % w) as f64, (i / w) as f64);
            if (hit.normal.dot(&dir) / dir.norm()).abs() < nz.grazing_cos || shadowed(i) {
                continue;
            }
            if matches!(scene.objects[hit.object].texture, Texture::Plain) {
                let p_world = fc.origin() + dir * hit.t;
                if smooth_noise(p_world / 0.12 + Vec3::repeat(seed as f64 % 97.0))
                    < nz.untextured_holes
                {
                    continue;
                }
            }
            let d = f * nz.baseline / hit.t;
            let d_meas =
                ((d + nz.disparity_sigma * eps) / nz.disparity_step).round() * nz.disparity_step;
            if d_meas <= 0.0 {
                continue;
            }
            let zm = f * nz.baseline / d_meas;
            if zm < nz.range.0 || zm > nz.range.1 {
                continue;
            }
            let r = k.ray((i % w) as f64, (i / w) as f64) * zm;
            pts[i] = [r.x as f32, r.y as f32, r.z as f32];
        }
        DepthFrame::organized(pts, labels, k)
    }

    #[test]
    fn a_frame_is_the_noise_model_by_definition() {
        let (mut s, mover) = scene();
        // Near (deep occlusion shadows; nearer than the third camera's
        // range, so past its depth table's end) and plain (holes) as well
        // as textured surfaces.
        s.set_pose(mover, Pose::translation(0.1, 0.5, 0.05));
        let marker = Texture::Marker {
            grid: std::sync::Arc::new(vec![vec![true, false], vec![false, true]]),
            side: 0.2,
            wear: 0.0,
        };
        for i in (0..s.objects.len()).step_by(3) {
            s.objects[i].texture = marker.clone();
        }
        s.build_index();
        let base = camera();
        let decimated = StereoCamera {
            intrinsics: PinholeIntrinsics::from_fov(53, 30, 1.4, 0.9),
            noise: StereoNoise {
                matcher_focal: Some(4.0 * base.intrinsics.fx),
                ..StereoNoise::default()
            },
            ..base.clone()
        };
        let short_range = StereoCamera {
            noise: StereoNoise {
                range: (0.45, 3.0),
                disparity_sigma: 3.0,
                ..StereoNoise::default()
            },
            ..base.clone()
        };
        let mut plain = 0;
        let mut shadow = 0;
        for cam in [&base, &decimated, &short_range] {
            let mut last = None;
            for seed in [0, 1, 96, 97, 12_345] {
                let f = cam.render_reusing(&s, seed, &mut last);
                assert!(same(&f, &by_definition(cam, &s, seed)), "seed {seed}");
            }
            let cast = last.expect("cast kept");
            plain += cast.plain_at.iter().flatten().count();
            shadow += (0..cast.labels.len())
                .filter(|&i| cast.labels[i] != u16::MAX && cast.disparity[i].is_nan())
                .count();
        }
        // The scene exercises what the tables replace.
        assert!(
            plain > 1000 && shadow > 50,
            "plain {plain}, shadow {shadow}"
        );
    }

    #[test]
    fn a_reused_cast_gives_the_frame_a_new_cast_gives() {
        let (mut s, mover) = scene();
        let cam = camera();
        let mut last = None;
        for seed in 0..3 {
            let reused = cam.render_reusing(&s, seed, &mut last);
            assert!(same(&reused, &cam.render(&s, seed)), "seed {seed}");
        }
        // The noise is the frame's own: another seed, another frame.
        assert!(!same(&cam.render(&s, 1), &cam.render(&s, 2)));
        let key = last.as_ref().map(|c| c.key.clone());

        // Moved in view: cast again, and the frame shows the move.
        s.set_pose(mover, Pose::translation(0.3, 1.0, 0.0));
        let moved = cam.render_reusing(&s, 7, &mut last);
        assert_ne!(last.as_ref().map(|c| c.key.clone()), key);
        assert!(same(&moved, &cam.render(&s, 7)));

        // Moved behind the camera, out of view twice over: the cast stands.
        s.set_pose(mover, Pose::translation(0.0, -3.0, 0.0));
        cam.render_reusing(&s, 8, &mut last);
        let key = last.as_ref().map(|c| c.key.clone());
        s.set_pose(mover, Pose::translation(0.5, -4.0, 0.0));
        let out = cam.render_reusing(&s, 9, &mut last);
        assert_eq!(last.as_ref().map(|c| c.key.clone()), key);
        assert!(same(&out, &cam.render(&s, 9)));

        // The camera turned: cast again.
        let turned = StereoCamera {
            t_world_camera: Pose::rotation(Vec3::z() * 0.1) * cam.t_world_camera,
            ..cam.clone()
        };
        let f = turned.render_reusing(&s, 10, &mut last);
        assert_ne!(last.as_ref().map(|c| c.key.clone()), key);
        assert!(same(&f, &turned.render(&s, 10)));
    }
}
