//! Greyscale camera images by ray casting: Lambertian shading under
//! overhead light plus a camera-side fill light, the objects' albedo textures
//! (markers with their real bit patterns), uneven and varying lighting,
//! vignetting, anti-aliased edges (4 × 4 sub-samples where the pattern or the
//! geometry changes inside a pixel), lens blur and sensor noise.

use crate::caster::FrameCaster;
use crate::scene::{smooth_noise, Hit, Scene};
use image::GrayImage;
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Scene lighting (shared by all cameras of a frame).
#[derive(Debug, Clone, Copy)]
pub struct Lighting {
    /// Uniform ambient term.
    pub ambient: f64,
    /// Unit direction towards the overhead light, world frame.
    pub to_light: Vec3,
    /// Strength of the overhead light.
    pub overhead: f64,
    /// Strength of a light at the camera (Spot's cameras see by ambient light;
    /// this models light reflected back from the robot's surroundings).
    pub fill: f64,
    /// Overall brightness factor (varies between scenes).
    pub gain: f64,
    /// Relative amplitude of smooth spatial brightness variation (uneven lighting).
    pub unevenness: f64,
    /// Offset of the unevenness pattern (varies it per seed).
    pub pattern_offset: Vec3,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            ambient: 0.35,
            to_light: Vec3::new(0.3, -0.4, 1.0).normalize(),
            overhead: 0.35,
            fill: 0.35,
            gain: 1.0,
            unevenness: 0.25,
            pattern_offset: Vec3::zeros(),
        }
    }
}

/// How the camera degrades the image.
#[derive(Debug, Clone, Copy)]
pub struct GreyLook {
    /// Exposure: radiance 1/exposure saturates.
    pub exposure: f64,
    /// Gaussian sensor noise σ, grey levels.
    pub noise: f64,
    /// Lens blur σ, pixels (0 = none).
    pub blur: f32,
    /// Brightness loss at the image corners (0 = none).
    pub vignetting: f64,
}

impl Default for GreyLook {
    fn default() -> Self {
        Self {
            exposure: 1.2,
            noise: 2.0,
            blur: 0.6,
            vignetting: 0.3,
        }
    }
}

/// A greyscale camera placed in the world.
#[derive(Debug, Clone)]
pub struct GreyCamera {
    /// Intrinsics (optical frame: x right, y down, z forward).
    pub intrinsics: PinholeIntrinsics,
    /// Pose of the optical frame in the world.
    pub t_world_camera: Pose,
    /// Degradations.
    pub look: GreyLook,
}

/// One rendered greyscale image and which object each pixel shows.
#[derive(Debug, Clone)]
pub struct GreyFrame {
    /// The image.
    pub image: GrayImage,
    /// Object index per pixel (pixel centre), `u16::MAX` for none.
    pub labels: Vec<u16>,
    /// The camera's intrinsics.
    pub intrinsics: PinholeIntrinsics,
}

impl GreyCamera {
    /// Radiance of a hit (before exposure and vignetting).
    fn shade(&self, scene: &Scene, hit: &Option<Hit>, dir: &Vec3, light: &Lighting) -> (f64, u64) {
        let Some(h) = hit else {
            return (0.08 * light.gain, u64::MAX);
        };
        let o = &scene.objects[h.object];
        let (a, key) = o.albedo_at(&h.p_local, &h.n_local);
        let p = self.t_world_camera.translation.vector + dir * h.t;
        let d = dir.normalize();
        let lambert = light.ambient
            + light.overhead * h.normal.dot(&light.to_light).max(0.0)
            + light.fill * (-h.normal.dot(&d)).max(0.0);
        let uneven =
            1.0 + light.unevenness * 2.0 * (smooth_noise(p / 1.5 + light.pattern_offset) - 0.5);
        (
            a * lambert * light.gain * uneven,
            ((h.object as u64) << 32) | key as u64,
        )
    }

    /// Renders the image; `seed` fixes the sensor noise.
    pub fn render(&self, scene: &Scene, light: &Lighting, seed: u64) -> GreyFrame {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let fc = FrameCaster::new(scene, k, &self.t_world_camera);
        let mut rad = vec![0.0f64; w * h];
        let mut keys = vec![0u64; w * h];
        let mut labels = vec![u16::MAX; w * h];
        for v in 0..h {
            for u in 0..w {
                let (uf, vf) = (u as f64, v as f64);
                let hit = fc.cast(u, v, uf, vf);
                let (r, key) = self.shade(scene, &hit, &fc.dir(uf, vf), light);
                let i = v * w + u;
                rad[i] = r;
                keys[i] = key;
                if let Some(hh) = hit {
                    labels[i] = hh.object.min(u16::MAX as usize - 1) as u16;
                }
            }
        }
        // Anti-aliasing: where a pixel's key differs from a neighbour's, an
        // edge (geometry or print) crosses it: average 4 × 4 sub-samples.
        let mut out = rad.clone();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let kk = keys[i];
                let edge = (u > 0 && keys[i - 1] != kk)
                    || (u + 1 < w && keys[i + 1] != kk)
                    || (v > 0 && keys[i - w] != kk)
                    || (v + 1 < h && keys[i + w] != kk);
                if !edge {
                    continue;
                }
                let mut sum = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (fu, fv) = (
                            u as f64 - 0.375 + 0.25 * sx as f64,
                            v as f64 - 0.375 + 0.25 * sy as f64,
                        );
                        let hit = fc.cast(u, v, fu, fv);
                        sum += self.shade(scene, &hit, &fc.dir(fu, fv), light).0;
                    }
                }
                out[i] = sum / 16.0;
            }
        }
        // Exposure, vignetting, display gamma.
        let (cx, cy) = (k.cx, k.cy);
        let r2max = cx * cx + cy * cy;
        let mut img = GrayImage::new(k.width, k.height);
        for v in 0..h {
            for u in 0..w {
                let r2 = ((u as f64 - cx).powi(2) + (v as f64 - cy).powi(2)) / r2max;
                let x = (out[v * w + u] * self.look.exposure * (1.0 - self.look.vignetting * r2))
                    .clamp(0.0, 1.0);
                img.put_pixel(
                    u as u32,
                    v as u32,
                    image::Luma([(255.0 * x.powf(1.0 / 2.2)).round() as u8]),
                );
            }
        }
        if self.look.blur > 0.05 {
            img = imageproc::filter::gaussian_blur_f32(&img, self.look.blur);
        }
        if self.look.noise > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            if let Ok(n) = Normal::new(0.0, self.look.noise) {
                for p in img.pixels_mut() {
                    p.0[0] = (p.0[0] as f64 + n.sample(&mut rng))
                        .round()
                        .clamp(0.0, 255.0) as u8;
                }
            }
        }
        GreyFrame {
            image: img,
            labels,
            intrinsics: *k,
        }
    }
}
