//! A stereo depth camera (Spot's body cameras): depth from disparity, so the
//! error grows with the square of the distance and comes in disparity steps;
//! no depth on untextured surfaces (in blobs, as block matching fails there),
//! in the occlusion shadow beside near objects, and on grazing surfaces.

use crate::camera::DepthFrame;
use crate::caster::FrameCaster;
use crate::scene::{smooth_noise, Scene, Texture};
use kitpick_cloud::PointCloud;
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Noise of a stereo depth camera.
#[derive(Debug, Clone, Copy)]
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

impl StereoCamera {
    /// Ray-casts the scene and applies the stereo noise model; `seed` fixes the noise.
    pub fn render(&self, scene: &Scene, seed: u64) -> DepthFrame {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let fc = FrameCaster::new(scene, k, &self.t_world_camera);
        let nz = self.noise;
        let mut z = vec![f64::NAN; w * h];
        let mut labels = vec![u16::MAX; w * h];
        let mut keep = vec![false; w * h];
        let mut hint = None;
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let hit = fc.cast_hinted(u, v, u as f64, v as f64, hint);
                hint = hit.map(|h| h.object);
                let Some(hit) = hit else {
                    continue;
                };
                let dir = fc.dir(u as f64, v as f64);
                z[i] = hit.t;
                labels[i] = hit.object.min(u16::MAX as usize - 1) as u16;
                let o = &scene.objects[hit.object];
                let cos = (hit.normal.dot(&dir) / dir.norm()).abs();
                let p_world = fc.origin() + dir * hit.t;
                let untextured = matches!(o.texture, Texture::Plain)
                    && smooth_noise(p_world / 0.12 + Vec3::repeat(seed as f64 % 97.0))
                        < nz.untextured_holes;
                keep[i] = cos >= nz.grazing_cos && !untextured;
            }
        }
        let f = nz.matcher_focal.unwrap_or(k.fx);
        let unit = Normal::new(0.0, 1.0).expect("unit normal");
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut pts = vec![[f32::NAN; 3]; w * h];
        // Occlusion shadow: the right imager cannot see what a nearer object
        // to its side hides; the matcher finds nothing there.
        // (In this frame's pixels: a decimated frame's disparities are smaller.)
        let fk = k.fx;
        let shadow = |u: usize, v: usize| -> bool {
            let zi = z[v * w + u];
            let span = (fk * nz.baseline / zi).ceil() as usize;
            (1..=span.min(u)).any(|s| {
                let zj = z[v * w + u - s];
                zj.is_finite()
                    && zj < zi * 0.95
                    && fk * nz.baseline * (1.0 / zj - 1.0 / zi) >= s as f64
            })
        };
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let eps = unit.sample(&mut rng);
                if !keep[i] || !z[i].is_finite() || shadow(u, v) {
                    continue;
                }
                let d = f * nz.baseline / z[i];
                let d_meas = ((d + nz.disparity_sigma * eps) / nz.disparity_step).round()
                    * nz.disparity_step;
                if d_meas <= 0.0 {
                    continue;
                }
                let zm = f * nz.baseline / d_meas;
                if zm < nz.range.0 || zm > nz.range.1 {
                    continue;
                }
                let p = k.ray(u as f64, v as f64) * zm;
                pts[i] = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
        DepthFrame {
            cloud: PointCloud {
                points: pts,
                width: w,
                height: h,
            },
            labels,
            intrinsics: *k,
        }
    }
}
