//! A ray-casting depth camera with a time-of-flight noise model.

use crate::caster::FrameCaster;
use crate::scene::Scene;
use kitpick_cloud::{DepthImage, PointCloud};
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Noise of a time-of-flight depth camera (the study's hand camera).
#[derive(Debug, Clone, Copy)]
pub struct TofNoise {
    /// Range noise σ at 0.4 m; σ grows with the square of the distance.
    pub sigma_at_0_4: f64,
    /// Probability that a pixel returns nothing.
    pub dropout: f64,
    /// Probability that a pixel on a depth edge mixes the two depths (flying pixel).
    pub flying: f64,
    /// Depth difference to a neighbour that makes a pixel an edge pixel, metres.
    pub edge_jump: f64,
    /// Below this |cos(incidence)| the return is lost (grazing surfaces).
    pub grazing_cos: f64,
    /// Surfaces darker than this albedo drop out half the time.
    pub dark_albedo: f64,
    /// Closest measurable range, metres.
    pub min_range: f64,
    /// Farthest measurable range, metres.
    pub max_range: f64,
}

impl Default for TofNoise {
    fn default() -> Self {
        Self {
            sigma_at_0_4: 0.002,
            dropout: 0.05,
            flying: 0.5,
            edge_jump: 0.02,
            grazing_cos: 0.1,
            dark_albedo: 0.12,
            min_range: 0.1,
            max_range: 4.0,
        }
    }
}

impl TofNoise {
    /// No noise at all: ideal ray-cast depth (for tests of exactness).
    pub fn none() -> Self {
        Self {
            sigma_at_0_4: 0.0,
            dropout: 0.0,
            flying: 0.0,
            grazing_cos: 0.0,
            dark_albedo: 0.0,
            ..Self::default()
        }
    }
}

/// Transparent wrap: the range reads short by this much (the film's own
/// return mixes in), metres.
const WRAP_BIAS: f64 = -0.003;
/// Transparent wrap: extra range noise σ, metres.
const WRAP_SIGMA: f64 = 0.004;
/// How far from a concave corner the multipath bias falls to 1/e, metres.
const MULTIPATH_REACH: f64 = 0.02;

/// Range bias of a glossy box face at `p_local` (object frame): light
/// reaching the pixel by a second bounce off the board below or a side
/// neighbour makes the range read long, most near those concave edges.
/// Shapes other than boxes get none.
fn multipath_bias(o: &crate::scene::Object, p_local: &Vec3) -> f64 {
    let crate::scene::Shape::Cuboid { half } = o.shape else {
        return 0.0;
    };
    let to_edge = (p_local.z + half.z).min(half.x - p_local.x.abs()).max(0.0);
    o.tof.multipath_bias * (-to_edge / MULTIPATH_REACH).exp()
}

/// A depth camera placed in the world.
#[derive(Debug, Clone)]
pub struct DepthCamera {
    /// Intrinsics (optical frame: x right, y down, z forward).
    pub intrinsics: PinholeIntrinsics,
    /// Pose of the optical frame in the world.
    pub t_world_camera: Pose,
    /// Sensor noise.
    pub noise: TofNoise,
}

/// One rendered depth frame with its ground truth.
#[derive(Debug, Clone)]
pub struct DepthFrame {
    /// Organized cloud in the camera optical frame (NaN = no return).
    pub cloud: PointCloud,
    /// Index of the object each pixel's ray hit (before noise), `u16::MAX` for none.
    pub labels: Vec<u16>,
    /// The camera's intrinsics.
    pub intrinsics: PinholeIntrinsics,
}

impl DepthFrame {
    /// A frame of `k`'s size from its points and labels in pixel order.
    pub(crate) fn organized(
        points: Vec<[f32; 3]>,
        labels: Vec<u16>,
        k: &PinholeIntrinsics,
    ) -> Self {
        Self {
            cloud: PointCloud {
                points,
                width: k.width as usize,
                height: k.height as usize,
            },
            labels,
            intrinsics: *k,
        }
    }

    /// The frame as a 16-bit depth image (millimetres along the optical axis).
    pub fn to_depth_image(&self) -> DepthImage {
        let data = self
            .cloud
            .points
            .iter()
            .map(|p| {
                if p[2].is_finite() && p[2] > 0.0 {
                    (p[2] as f64 * 1000.0).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        DepthImage {
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            data,
        }
    }
}

impl DepthCamera {
    /// The hand ToF camera of a Spot-like arm: 224 × 171 pixels, about 56° × 44°.
    pub fn hand_tof(t_world_camera: Pose) -> Self {
        Self {
            intrinsics: PinholeIntrinsics::from_fov(
                224,
                171,
                56f64.to_radians(),
                44f64.to_radians(),
            ),
            t_world_camera,
            noise: TofNoise::default(),
        }
    }

    /// A 640 × 480 depth camera with the same field of view (a stereo-class resolution).
    pub fn vga(t_world_camera: Pose) -> Self {
        Self {
            intrinsics: PinholeIntrinsics::from_fov(
                640,
                480,
                56f64.to_radians(),
                44f64.to_radians(),
            ),
            t_world_camera,
            noise: TofNoise {
                sigma_at_0_4: 0.0015,
                ..TofNoise::default()
            },
        }
    }

    /// Ray-casts the scene and applies the noise model; `seed` fixes the noise.
    pub fn render(&self, scene: &Scene, seed: u64) -> DepthFrame {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let fc = FrameCaster::new(scene, k, &self.t_world_camera);
        // Ideal depth z (along the optical axis), |cos incidence|, label, albedo.
        let mut z = vec![f64::NAN; w * h];
        let mut cos_inc = vec![0.0f64; w * h];
        let mut labels = vec![u16::MAX; w * h];
        let mut albedo = vec![1.0f64; w * h];
        // Glossy and wrapped surfaces (hard tier only): per pixel the
        // multipath bias and the surface; empty when the scene has none.
        let special = scene
            .objects
            .iter()
            .any(|o| o.tof != crate::scene::TofSurface::default());
        let mut surface: Vec<(f64, crate::scene::TofSurface)> = Vec::new();
        if special {
            surface = vec![(0.0, Default::default()); w * h];
        }
        let mut hint = None;
        let vis = fc.visibility();
        for v in 0..h {
            for u in 0..w {
                let hit = fc.cast_pixel(&vis, u, v, hint);
                hint = hit.map(|h| h.object);
                if let Some(hit) = hit {
                    let i = v * w + u;
                    let dir = fc.dir(u as f64, v as f64);
                    z[i] = hit.t; // ray has z = 1 in the camera frame, so t is the depth
                    cos_inc[i] = (hit.normal.dot(&dir) / dir.norm()).abs();
                    labels[i] = hit.object.min(u16::MAX as usize - 1) as u16;
                    let o = &scene.objects[hit.object];
                    albedo[i] = o.albedo_at(&hit.p_local, &hit.n_local).0;
                    if special && o.tof != crate::scene::TofSurface::default() {
                        surface[i] = (multipath_bias(o, &hit.p_local), o.tof);
                    }
                }
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let nz = self.noise;
        // Flying pixels: a ToF pixel whose footprint straddles a depth edge
        // returns a mix of the depths it covers (weighted by coverage, found
        // by 8 sub-rays), so its depth lies between the two surfaces.
        let mut z_mixed = z.clone();
        if nz.flying > 0.0 {
            for v in 0..h {
                for u in 0..w {
                    let i = v * w + u;
                    if !z[i].is_finite() {
                        continue;
                    }
                    let nbs = [
                        (u > 0).then(|| i - 1),
                        (u + 1 < w).then(|| i + 1),
                        (v > 0).then(|| i - w),
                        (v + 1 < h).then(|| i + w),
                    ];
                    let edge = nbs
                        .into_iter()
                        .flatten()
                        .any(|j| !z[j].is_finite() || (z[j] - z[i]).abs() > nz.edge_jump);
                    if !edge || rng.gen::<f64>() >= nz.flying {
                        continue;
                    }
                    let (mut sum, mut cnt) = (0.0, 0usize);
                    // Coverage from 8 sub-rays in an "8 rooks" pattern.
                    const ROOKS: [usize; 8] = [5, 2, 7, 0, 3, 6, 1, 4];
                    let label = Some(labels[i] as usize).filter(|&l| l < scene.objects.len());
                    for (sx, &sy) in ROOKS.iter().enumerate() {
                        let (fu, fv) = (
                            u as f64 - 0.4375 + 0.125 * sx as f64,
                            v as f64 - 0.4375 + 0.125 * sy as f64,
                        );
                        if let Some(hit) = fc.cast_hinted(u, v, fu, fv, label) {
                            sum += hit.t;
                            cnt += 1;
                        }
                    }
                    // Sub-rays that miss everything return no light: they do not pull the mix.
                    if cnt > 0 {
                        z_mixed[i] = sum / cnt as f64;
                    }
                }
            }
        }
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut surface_rng: Option<ChaCha8Rng> = None;
        let mut pts = vec![[f32::NAN; 3]; w * h];
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let zi = z_mixed[i];
                if !zi.is_finite() {
                    continue;
                }
                let albedo = albedo[i];
                let drop = rng.gen::<f64>() < nz.dropout
                    || cos_inc[i] < nz.grazing_cos
                    || (albedo < nz.dark_albedo && rng.gen::<f64>() < 0.5);
                let eps = unit.sample(&mut rng);
                if drop {
                    continue;
                }
                let ray: Vec3 = k.ray(u as f64, v as f64);
                let range = zi * ray.norm();
                let sigma = nz.sigma_at_0_4 * (zi / 0.4).powi(2);
                let mut r_noisy = range + sigma * eps;
                if special {
                    let (bias, tof) = surface[i];
                    // Its own stream: the nominal draws above stay as they were.
                    let rng2 = surface_rng
                        .get_or_insert_with(|| ChaCha8Rng::seed_from_u64(seed ^ 0x7A11_5EED_0F0F));
                    // A glossy face's specular highlight saturates the pixel.
                    if tof.multipath_bias > 0.0 && cos_inc[i] > 0.985 && rng2.gen::<f64>() < 0.6 {
                        continue;
                    }
                    r_noisy += bias;
                    if tof.wrap {
                        r_noisy += WRAP_BIAS + WRAP_SIGMA * unit.sample(rng2);
                    }
                }
                if r_noisy < nz.min_range || r_noisy > nz.max_range {
                    continue;
                }
                // ToF noise is along the ray: scale the ideal point radially.
                let p = ray * (zi * r_noisy / range);
                pts[i] = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
        DepthFrame::organized(pts, labels, k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Object, ObjectKind, TofSurface};
    use kitpick_geometry::pose_from_axes;

    /// A 30 × 20 cm box front 0.4 m ahead of a camera looking along world +y,
    /// standing on a board (its bottom edge is a concave corner).
    fn front(tof: TofSurface, albedo: f64) -> (Scene, DepthCamera) {
        let mut scene = Scene::default();
        scene.add(
            Object::cuboid(
                Vec3::new(0.0, 0.55, 0.1),
                0.0,
                Vec3::new(0.3, 0.3, 0.2),
                ObjectKind::Container,
            )
            .with_albedo(albedo)
            .with_tof(tof),
        );
        scene.build_index();
        // Optical frame: x right (world x), y down (world -z), z forward (world y).
        let t = pose_from_axes(Vec3::x(), -Vec3::z(), Vec3::y(), Vec3::new(0.0, 0.0, 0.12));
        (scene, DepthCamera::hand_tof(t))
    }

    /// Mean depth of the valid pixels on rows `rows`, and how many there are.
    fn rows_mean(f: &DepthFrame, rows: std::ops::Range<usize>) -> (f64, usize) {
        let w = f.cloud.width;
        let zs: Vec<f64> = rows
            .flat_map(|v| (0..w).map(move |u| v * w + u))
            .filter(|&i| f.labels[i] == 0 && f.cloud.points[i][2].is_finite())
            .map(|i| f.cloud.points[i][2] as f64)
            .collect();
        (zs.iter().sum::<f64>() / zs.len().max(1) as f64, zs.len())
    }

    #[test]
    fn glossy_fronts_read_long_at_their_bottom_edge_and_saturate_head_on() {
        let (matte, cam) = front(TofSurface::default(), 0.5);
        let glossy = TofSurface {
            multipath_bias: 0.015,
            wrap: false,
        };
        let (shiny, _) = front(glossy, 0.5);
        let (m, s) = (cam.render(&matte, 3), cam.render(&shiny, 3));
        // The box's bottom edge (z = 0) is 0.12 m below the optical axis at 0.4 m.
        let k = cam.intrinsics;
        let v_bottom = (k.cy + k.fy * 0.12 / 0.4) as usize;
        let near_edge = v_bottom - 3..v_bottom;
        let (zm, nm) = rows_mean(&m, near_edge.clone());
        let (zs, ns) = rows_mean(&s, near_edge);
        assert!(nm > 50 && ns > 50);
        assert!(
            zs - zm > 0.005,
            "bias at the corner {:.1} mm",
            (zs - zm) * 1e3
        );
        // Head-on, around the optical axis, the highlight drops pixels.
        let centre = k.cy as usize - 4..k.cy as usize + 4;
        let (_, n_matte) = rows_mean(&m, centre.clone());
        let (_, n_shiny) = rows_mean(&s, centre);
        assert!(
            n_shiny * 10 < n_matte * 8,
            "{n_shiny} of {n_matte} pixels kept"
        );
    }

    #[test]
    fn wrap_reads_short_and_noisy_and_matte_fronts_are_unchanged() {
        let (matte, cam) = front(TofSurface::default(), 0.5);
        let (wrapped, _) = front(
            TofSurface {
                multipath_bias: 0.0,
                wrap: true,
            },
            0.5,
        );
        let (m, w) = (cam.render(&matte, 5), cam.render(&wrapped, 5));
        let k = cam.intrinsics;
        let mid = k.cy as usize - 10..k.cy as usize + 10;
        let (zm, _) = rows_mean(&m, mid.clone());
        let (zw, _) = rows_mean(&w, mid);
        assert!(zm - zw > 0.002, "wrap bias {:.1} mm", (zm - zw) * 1e3);
        // A matte front renders exactly as a scene without special surfaces.
        let (again, _) = front(TofSurface::default(), 0.5);
        let bits = |f: &DepthFrame| -> Vec<[u32; 3]> {
            f.cloud.points.iter().map(|p| p.map(f32::to_bits)).collect()
        };
        assert!(
            bits(&cam.render(&again, 5)) == bits(&m),
            "a matte front renders the same"
        );
    }
}
