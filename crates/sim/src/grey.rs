//! Greyscale camera images by ray casting: Lambertian shading under
//! overhead light plus a camera-side fill light, the objects' albedo textures
//! (markers with their real bit patterns), uneven and varying lighting,
//! vignetting, anti-aliased edges (4 × 4 sub-samples where the pattern or the
//! geometry changes inside a pixel), lens blur and sensor noise.

use crate::caster::FrameCaster;
use crate::scene::{smooth_noise, Hit, Scene};
use image::GrayImage;
use kitpick_geometry::{PinholeIntrinsics, Pose, Vec3};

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

/// Working buffers of greyscale renders, kept between frames: a 640 × 480
/// frame's radiance, edge keys and blur pass (8 bytes a pixel each) are 7 MB,
/// and faulting in fresh pages for them every frame cost a tenth of its time.
#[derive(Debug, Clone, Default)]
pub struct GreyBuffers {
    radiance: Vec<f64>,
    keys: Vec<u64>,
    blur: Vec<f64>,
    /// Per pixel, how much of the full render it needs (a `need` level).
    need: Vec<u8>,
}

/// Fiducial detection reads a marker's pixels and its surroundings within
/// this many pixels: a pixel's threshold is its window's mean, and the
/// largest window (23 px in the detector's defaults) reaches 11 px; the
/// corner refinement reaches at most 8 px past the border, and its
/// interpolated samples a pixel more. So the contours inside a marker
/// plate, and all the detector reads of them, are found as in the whole
/// frame; a contour that runs out across the plate's edge could be shaped
/// by anything beyond it, and no margin would make it exact. A frame
/// rendered [`GreyCamera::render_around`] is exact this far around each
/// object.
pub const DETAIL_MARGIN_PX: f64 = 12.0;

/// Levels of what a pixel needs in a partial render, each including the ones
/// below: nothing (coarse fill), its first-pass sample (a neighbour's
/// anti-aliasing reads its key), its anti-aliasing (the blur reads it), and
/// its exact value.
mod need {
    pub const COARSE: u8 = 0;
    pub const SAMPLE: u8 = 1;
    pub const ANTI_ALIASED: u8 = 2;
    pub const EXACT: u8 = 3;
}

/// Side, pixels, of the blocks a partial render fills with one sample
/// outside its exact parts. It is also the first pass's cache group (the
/// lighting of a pixel may come from the pixels before it in its group of
/// four), so a sampled span starts at a multiple of it.
const COARSE_BLOCK: usize = 4;

/// Distance (metres) of the plane in front of the camera that a partial
/// render's object bounds are clipped at ([`GreyCamera::render_around`]).
const NEAR_M: f64 = 1e-3;

/// Display gamma (1/2.2) of linear light in [0, 1], through a table of
/// `GAMMA_STEPS + 1` entries: `powf` per pixel cost as much as the ray casting.
const GAMMA_STEPS: usize = 4096;

fn gamma_table() -> &'static [f64] {
    static TABLE: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (0..=GAMMA_STEPS)
            .map(|i| 255.0 * (i as f64 / GAMMA_STEPS as f64).powf(1.0 / 2.2))
            .collect()
    })
}

impl GreyCamera {
    /// Radiance of a hit (before exposure and vignetting); `cache` holds (object, unevenness) of a nearby pixel. The
    /// lighting field varies over metres, so neighbours on the same object
    /// may share it.
    fn shade_cached(
        &self,
        scene: &Scene,
        hit: &Option<Hit>,
        dir: &Vec3,
        light: &Lighting,
        cache: &mut Option<(usize, f64, f64)>,
    ) -> (f64, u64) {
        let Some(h) = hit else {
            return (0.08 * light.gain, u64::MAX);
        };
        let o = &scene.objects[h.object];
        let (a, key) = o.albedo_at(&h.p_local, &h.n_local);
        // Illumination (Lambert terms × the lighting field) of a nearby pixel
        // on the same face is reused: it changes by well under 1 % over the
        // few pixels a cache entry lives.
        let face = h.n_local.x * 1.0 + h.n_local.y * 3.0 + h.n_local.z * 9.0;
        let light_factor = match *cache {
            Some((obj, f, val)) if obj == h.object && f == face => val,
            _ => {
                let p = self.t_world_camera.translation.vector + dir * h.t;
                let inv_len = 1.0 / dir.norm();
                let lambert = light.ambient
                    + light.overhead * h.normal.dot(&light.to_light).max(0.0)
                    + light.fill * (-h.normal.dot(dir) * inv_len).max(0.0);
                let uneven = 1.0
                    + light.unevenness
                        * 2.0
                        * (smooth_noise(p * (1.0 / 1.5) + light.pattern_offset) - 0.5);
                let val = lambert * light.gain * uneven;
                *cache = Some((h.object, face, val));
                val
            }
        };
        // Cast shadows vary per pixel (their edge crosses a face), so they
        // are not cached; their edge is a texture edge for anti-aliasing.
        let (shade, key) = if scene.shadows.is_empty() {
            (1.0, key)
        } else {
            let p = self.t_world_camera.translation.vector + dir * h.t;
            match scene.light_at(&p) {
                (l, true) => (l, key | 1 << 31),
                (l, false) => (l, key),
            }
        };
        (
            a * light_factor * shade,
            ((h.object as u64) << 32) | key as u64,
        )
    }
    /// Renders the image; `seed` fixes the sensor noise.
    pub fn render(&self, scene: &Scene, light: &Lighting, seed: u64) -> GreyFrame {
        self.render_with(scene, light, seed, &mut GreyBuffers::default())
    }

    /// As [`GreyCamera::render`], in working buffers kept by the caller.
    pub fn render_with(
        &self,
        scene: &Scene,
        light: &Lighting,
        seed: u64,
        buffers: &mut GreyBuffers,
    ) -> GreyFrame {
        self.render_needed(scene, light, seed, buffers, false)
    }

    /// A frame for a consumer that reads only the surroundings of some
    /// objects (a fiducial detector: the marker plates): within
    /// [`DETAIL_MARGIN_PX`] of where each of `objects` projects, the image
    /// and the labels are those of [`GreyCamera::render_with`], bit for bit;
    /// elsewhere each 4 × 4 block shows one sample of its scene, without
    /// anti-aliasing (the lens blur, vignetting and noise still apply).
    /// An object within a millimetre or two of the camera makes the whole
    /// frame exact.
    pub fn render_around(
        &self,
        scene: &Scene,
        light: &Lighting,
        seed: u64,
        buffers: &mut GreyBuffers,
        objects: &[usize],
    ) -> GreyFrame {
        self.mark_needs(scene, objects, &mut buffers.need);
        self.render_needed(scene, light, seed, buffers, true)
    }

    /// Radius, pixels, of the lens blur's kernel (0 without blur).
    fn blur_radius(&self) -> usize {
        if self.look.blur > 0.05 {
            (3.0 * self.look.blur as f64).ceil() as usize
        } else {
            0
        }
    }

    /// The image rectangle (pixel coordinates, unclipped) that object `o`
    /// can cover, None when it lies wholly behind the camera
    /// (`t_camera_world`: this camera's inverse pose).
    ///
    /// The projection of the part of its box at least [`NEAR_M`] in front of
    /// the camera is bounded by the projections of that part's corners: the
    /// box's own and where its edges cross the plane at `NEAR_M`. Nearer than
    /// that, only the tip of the view pyramid lies in the image; a box that
    /// reaches into the tip ([`GreyCamera::tip_radius`]) takes the whole image.
    fn image_bounds(
        &self,
        o: &crate::scene::Object,
        t_camera_world: &Pose,
        tip_radius: f64,
    ) -> Option<([f64; 2], [f64; 2])> {
        let k = &self.intrinsics;
        let half = o.local_half();
        let t_camera_object = t_camera_world * o.t_world_object;
        let camera_local = t_camera_object.inverse() * nalgebra::Point3::origin();
        let nearest = camera_local.coords.sup(&-half).inf(&half);
        if (camera_local.coords - nearest).norm() <= tip_radius {
            return Some(([f64::NEG_INFINITY; 2], [f64::INFINITY; 2]));
        }
        let corners: [Vec3; 8] = std::array::from_fn(|c| {
            let s = |b: usize| if c >> b & 1 == 1 { 1.0 } else { -1.0 };
            (t_camera_object * nalgebra::Point3::new(s(0) * half.x, s(1) * half.y, s(2) * half.z))
                .coords
        });
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        // Every point added lies at least NEAR_M in front of the camera.
        let mut add = |p: &Vec3| {
            if let Some((u, v)) = k.project(p) {
                lo = [lo[0].min(u), lo[1].min(v)];
                hi = [hi[0].max(u), hi[1].max(v)];
            }
        };
        for (c, p) in corners.iter().enumerate() {
            if p.z >= NEAR_M {
                add(p);
            }
            // The edges to the corners differing in one axis, each once.
            for b in 0..3 {
                let q = &corners[c | 1 << b];
                if c & 1 << b == 0 && (p.z >= NEAR_M) != (q.z >= NEAR_M) {
                    let t = (NEAR_M - p.z) / (q.z - p.z);
                    let mut x = p + (q - p) * t;
                    x.z = NEAR_M;
                    add(&x);
                }
            }
        }
        (lo[0] <= hi[0]).then_some((lo, hi))
    }

    /// How near the camera (metres, a hundredth more for rounding) a box
    /// must come to reach into the tip of the view pyramid in front of the
    /// plane at [`NEAR_M`]: NEAR_M·√(1 + a²), `a` the slope of the widest ray
    /// (to a pixel beyond the image's corners).
    fn tip_radius(&self) -> f64 {
        let k = &self.intrinsics;
        let a = [(-1.0, -1.0), (k.width as f64, k.height as f64)]
            .iter()
            .map(|&(u, v)| k.ray(u, v).xy().abs())
            .fold(Vec3::zeros().xy(), |m, r| m.sup(&r))
            .norm();
        1.01 * NEAR_M * (1.0 + a * a).sqrt()
    }

    /// Sets each pixel's [`need`] level for a render exact around `objects`.
    fn mark_needs(&self, scene: &Scene, objects: &[usize], need: &mut Vec<u8>) {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        need.clear();
        need.resize(w * h, need::COARSE);
        let r = self.blur_radius() as f64;
        let (t_camera_world, tip_radius) = (self.t_world_camera.inverse(), self.tip_radius());
        for &i in objects {
            let Some(o) = scene.objects.get(i) else {
                continue;
            };
            let Some((lo, hi)) = self.image_bounds(o, &t_camera_world, tip_radius) else {
                continue;
            };
            // The exact pixels; the blur reads `r` further, the
            // anti-aliasing one more, and a sample's lighting the pixels
            // before it in its group.
            for (level, grow) in [
                (need::SAMPLE, DETAIL_MARGIN_PX + r + 1.0),
                (need::ANTI_ALIASED, DETAIL_MARGIN_PX + r),
                (need::EXACT, DETAIL_MARGIN_PX),
            ] {
                let span = |a: f64, b: f64, n: usize| -> Option<(usize, usize)> {
                    let (a, b) = ((a - grow).floor(), (b + grow).ceil());
                    (b >= 0.0 && a < n as f64)
                        .then(|| (a.max(0.0) as usize, (b.min(n as f64 - 1.0)) as usize + 1))
                };
                let (Some((u0, u1)), Some((v0, v1))) =
                    (span(lo[0], hi[0], w), span(lo[1], hi[1], h))
                else {
                    break;
                };
                let u0 = if level == need::SAMPLE {
                    u0 / COARSE_BLOCK * COARSE_BLOCK
                } else {
                    u0
                };
                for row in need[v0 * w..v1 * w].chunks_exact_mut(w) {
                    for x in &mut row[u0..u1] {
                        *x = (*x).max(level);
                    }
                }
            }
        }
    }

    /// The render; with `partial`, only as much of each pixel as
    /// `buffers.need` says, the rest filled by coarse samples.
    fn render_needed(
        &self,
        scene: &Scene,
        light: &Lighting,
        seed: u64,
        buffers: &mut GreyBuffers,
        partial: bool,
    ) -> GreyFrame {
        let k = &self.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let fc = FrameCaster::new(scene, k, &self.t_world_camera);
        let GreyBuffers {
            radiance: rad,
            keys,
            blur: blur_tmp,
            need: need_buf,
        } = buffers;
        let need: Option<&[u8]> = partial.then_some(&need_buf[..]);
        // Every pixel of both is written by the first pass.
        rad.resize(w * h, 0.0);
        keys.resize(w * h, 0);
        let mut labels = vec![u16::MAX; w * h];
        let mut hint = None;
        let mut cache = None;
        // A partial frame's first pass needs the visibility of its sampled
        // pixels only: per row, from the first to the last.
        let rows: Option<Vec<(usize, usize)>> = need.map(|n| {
            n.chunks_exact(w.max(1))
                .map(|row| {
                    let first = row.iter().position(|&x| x != need::COARSE);
                    let last = row.iter().rposition(|&x| x != need::COARSE);
                    first.zip(last).map_or((0, 0), |(a, b)| (a, b + 1))
                })
                .collect()
        });
        let vis = fc.visibility_in(rows.as_deref());
        for v in 0..h {
            for u in 0..w {
                if need.is_some_and(|n| n[v * w + u] == need::COARSE) {
                    continue;
                }
                let (uf, vf) = (u as f64, v as f64);
                let hit = fc.cast_pixel(&vis, u, v, hint);
                hint = hit.map(|h| h.object);
                if u % 4 == 0 {
                    cache = None;
                }
                let (r, key) = self.shade_cached(scene, &hit, &fc.dir(uf, vf), light, &mut cache);
                let i = v * w + u;
                rad[i] = r;
                keys[i] = key;
                if let Some(hh) = hit {
                    labels[i] = hh.object.min(u16::MAX as usize - 1) as u16;
                }
            }
        }
        if let (Some(need), Some(rows)) = (need, rows.as_deref()) {
            fill_coarse(
                self,
                &fc,
                &vis,
                rows,
                scene,
                light,
                need,
                w,
                h,
                rad,
                &mut labels,
            );
        }
        // Anti-aliasing: where a pixel's key differs from a neighbour's, an
        // edge (geometry or print) crosses it: average 8 sub-samples in an
        // "8 rooks" pattern (8 levels along any near-axis edge, half the rays
        // of a 4 × 4 grid). Inside one object (a print edge) the sub-rays test
        // only that object. A pixel's sub-samples do not read the first
        // pass's radiance, so they replace it in place.
        const ROOKS: [usize; 8] = [5, 2, 7, 0, 3, 6, 1, 4];
        let out = rad;
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if need.is_some_and(|n| n[i] < need::ANTI_ALIASED) {
                    continue;
                }
                let kk = keys[i];
                let nb = [
                    (u > 0).then(|| keys[i - 1]),
                    (u + 1 < w).then(|| keys[i + 1]),
                    (v > 0).then(|| keys[i - w]),
                    (v + 1 < h).then(|| keys[i + w]),
                ];
                if nb.iter().flatten().all(|&n| n == kk) {
                    continue;
                }
                let same_object =
                    kk != u64::MAX && nb.iter().flatten().all(|&n| n >> 32 == kk >> 32);
                let label = Some(labels[i] as usize).filter(|&l| l < scene.objects.len());
                let mut sum = 0.0;
                let mut cache = None;
                if same_object {
                    // A print edge (marker cells): 8 rooks, one object to test.
                    let obj = (kk >> 32) as usize;
                    for (sx, &sy) in ROOKS.iter().enumerate() {
                        let (fu, fv) = (
                            u as f64 - 0.4375 + 0.125 * sx as f64,
                            v as f64 - 0.4375 + 0.125 * sy as f64,
                        );
                        let hit = fc
                            .cast_object(obj, fu, fv)
                            .or_else(|| fc.cast_hinted(u, v, fu, fv, label));
                        sum += self
                            .shade_cached(scene, &hit, &fc.dir(fu, fv), light, &mut cache)
                            .0;
                    }
                    out[i] = sum / ROOKS.len() as f64;
                } else {
                    // A silhouette: four rotated-grid samples are enough (marker
                    // plates carry a white quiet zone, so no marker corner lies on one).
                    const RGSS: [(f64, f64); 4] = [
                        (-0.375, -0.125),
                        (0.125, -0.375),
                        (0.375, 0.125),
                        (-0.125, 0.375),
                    ];
                    for (du, dv) in RGSS {
                        let (fu, fv) = (u as f64 + du, v as f64 + dv);
                        let hit = fc.cast_hinted(u, v, fu, fv, label);
                        sum += self
                            .shade_cached(scene, &hit, &fc.dir(fu, fv), light, &mut cache)
                            .0;
                    }
                    out[i] = sum / 4.0;
                }
            }
        }
        // Exposure and vignetting in linear light, lens blur, display gamma
        // (through a table: powf per pixel cost as much as the ray casting),
        // sensor noise.
        let (cx, cy) = (k.cx, k.cy);
        let r2max = cx * cx + cy * cy;
        for (v, row) in out.chunks_exact_mut(w.max(1)).enumerate() {
            let dv2 = (v as f64 - cy).powi(2);
            for (u, x) in row.iter_mut().enumerate() {
                let r2 = ((u as f64 - cx).powi(2) + dv2) / r2max;
                *x = (*x * self.look.exposure * (1.0 - self.look.vignetting * r2)).clamp(0.0, 1.0);
            }
        }
        if self.blur_radius() > 0 {
            blur(out, w, h, self.look.blur as f64, blur_tmp, need);
        }
        let gamma = gamma_table();
        let sigma = self.look.noise.max(0.0);
        let mut img = GrayImage::new(k.width, k.height);
        for (i, px) in img.as_mut().iter_mut().enumerate() {
            let g = gamma[(out[i] * GAMMA_STEPS as f64) as usize];
            let n = if sigma > 0.0 {
                sigma * gauss(seed, i as u64)
            } else {
                0.0
            };
            *px = (g + n).round().clamp(0.0, 255.0) as u8;
        }
        GreyFrame {
            image: img,
            labels,
            intrinsics: *k,
        }
    }
}

/// A partial render's coarse parts: each block of [`COARSE_BLOCK`]² pixels
/// with a pixel left out gets, there, the radiance and label of one ray
/// through the block (its pixel (1, 1)), shaded without anti-aliasing; the
/// visibility covers `rows[v].0..rows[v].1` of each row `v`.
#[allow(clippy::too_many_arguments)]
fn fill_coarse(
    cam: &GreyCamera,
    fc: &FrameCaster,
    vis: &crate::caster::Visibility,
    rows: &[(usize, usize)],
    scene: &Scene,
    light: &Lighting,
    need: &[u8],
    w: usize,
    h: usize,
    rad: &mut [f64],
    labels: &mut [u16],
) {
    let b = COARSE_BLOCK;
    let mut hint = None;
    for by in (0..h).step_by(b) {
        for bx in (0..w).step_by(b) {
            let (ys, xs) = (by..(by + b).min(h), bx..(bx + b).min(w));
            let left_out = |i: usize| need[i] == need::COARSE;
            if !ys.clone().any(|y| xs.clone().any(|x| left_out(y * w + x))) {
                continue;
            }
            let (u, v) = ((bx + 1).min(w - 1), (by + 1).min(h - 1));
            let hit = if (rows[v].0..rows[v].1).contains(&u) {
                fc.cast_pixel(vis, u, v, hint)
            } else {
                fc.cast_hinted(u, v, u as f64, v as f64, hint)
            };
            hint = hit.map(|h| h.object);
            let (r, _) =
                cam.shade_cached(scene, &hit, &fc.dir(u as f64, v as f64), light, &mut None);
            let label = hit.map_or(u16::MAX, |hh| hh.object.min(u16::MAX as usize - 1) as u16);
            for y in ys {
                for x in xs.clone() {
                    if left_out(y * w + x) {
                        rad[y * w + x] = r;
                        labels[y * w + x] = label;
                    }
                }
            }
        }
    }
}

/// Separable Gaussian blur of σ pixels (radius 3σ, edges clamped), in place;
/// `tmp` holds the horizontal pass. With `need`, only the pixels it marks
/// exact are blurred (the others keep their value), from the horizontal
/// pass over the pixels it marks anti-aliased, which are all such a pixel's
/// kernel reads; each blurred pixel is summed as in the whole frame.
fn blur(buf: &mut [f64], w: usize, h: usize, sigma: f64, tmp: &mut Vec<f64>, need: Option<&[u8]>) {
    let r = (3.0 * sigma).ceil() as usize;
    let mut k: Vec<f64> = (0..=2 * r)
        .map(|i| {
            let d = i as f64 - r as f64;
            (-d * d / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let sum: f64 = k.iter().sum();
    k.iter_mut().for_each(|x| *x /= sum);
    if w <= 2 * r || h <= 2 * r {
        return;
    }
    let clamped = |x: isize, n: usize| x.clamp(0, n as isize - 1) as usize;
    // The spans of row `y` at `level` or above (the whole row without `need`).
    let spans = |y: usize, level: u8, found: &mut Vec<(usize, usize)>| {
        found.clear();
        let Some(need) = need else {
            found.push((0, w));
            return;
        };
        let row = &need[y * w..(y + 1) * w];
        let mut x = 0;
        while x < w {
            if row[x] < level {
                x += 1;
                continue;
            }
            let start = x;
            while x < w && row[x] >= level {
                x += 1;
            }
            found.push((start, x));
        }
    };
    let mut runs = Vec::new();
    // Every element read below is written by the horizontal pass.
    tmp.resize(buf.len(), 0.0);
    for y in 0..h {
        let row = &buf[y * w..(y + 1) * w];
        let out = &mut tmp[y * w..(y + 1) * w];
        spans(y, need::ANTI_ALIASED, &mut runs);
        for &(a, b) in &runs {
            for x in a..b {
                if x >= r && x + r < w {
                    // Interior: no clamping, a straight dot product.
                    out[x] = row[x - r..=x + r].iter().zip(&k).map(|(a, b)| a * b).sum();
                } else {
                    out[x] = k
                        .iter()
                        .enumerate()
                        .map(|(j, kv)| kv * row[clamped(x as isize + j as isize - r as isize, w)])
                        .sum();
                }
            }
        }
    }
    for y in 0..h {
        let rows: Vec<usize> = (0..=2 * r)
            .map(|j| clamped(y as isize + j as isize - r as isize, h) * w)
            .collect();
        let out = &mut buf[y * w..(y + 1) * w];
        spans(y, need::EXACT, &mut runs);
        for &(a, b) in &runs {
            let out = &mut out[a..b];
            out.iter_mut().for_each(|v| *v = 0.0);
            for (kv, &ro) in k.iter().zip(&rows) {
                for (o, t) in out.iter_mut().zip(&tmp[ro + a..ro + b]) {
                    *o += kv * t;
                }
            }
        }
    }
}

/// Standard normal sample for pixel `i` of the frame with noise `seed`: a
/// counter-based hash (splitmix64) gives four 16-bit uniforms whose sum is
/// nearly Gaussian (Irwin–Hall, tails cut at ±3.5σ). A stream RNG with an
/// exact sampler cost more than the rest of the image.
#[inline]
fn gauss(seed: u64, i: u64) -> f64 {
    let mut z = seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    let s = (z & 0xFFFF) + ((z >> 16) & 0xFFFF) + ((z >> 32) & 0xFFFF) + (z >> 48);
    // Mean 2, variance 4/12 for the sum of four U(0,1).
    (s as f64 / 65536.0 - 2.0) * 3f64.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Object, ObjectKind, Texture};
    use kitpick_geometry::pose_from_axes;

    #[test]
    fn kept_buffers_give_the_frame_fresh_ones_give() {
        let mut s = Scene::default();
        for i in 0..6 {
            let mut o = Object::cuboid(
                Vec3::new(-0.5 + 0.2 * i as f64, 1.5 + 0.1 * (i % 2) as f64, 0.0),
                0.2 * i as f64,
                Vec3::new(0.08, 0.1, 0.3),
                ObjectKind::Structure,
            );
            if i % 2 == 0 {
                o.texture = Texture::Marker {
                    grid: std::sync::Arc::new(vec![vec![false, true], vec![true, false]]),
                    side: 0.1,
                    wear: 0.0,
                };
            }
            s.add(o);
        }
        s.build_index();
        let cam = |w: u32, h: u32| GreyCamera {
            intrinsics: PinholeIntrinsics::from_fov(w, h, 1.2, 0.9),
            t_world_camera: pose_from_axes(Vec3::x(), -Vec3::z(), Vec3::y(), Vec3::zeros()),
            look: GreyLook::default(),
        };
        let light = Lighting::default();
        let mut buffers = GreyBuffers::default();
        // Larger, then smaller, then larger again: stale contents and sizes.
        for (seed, (w, h)) in [(160, 120), (64, 48), (160, 120), (161, 97)]
            .into_iter()
            .enumerate()
        {
            let c = cam(w, h);
            let kept = c.render_with(&s, &light, seed as u64, &mut buffers);
            let fresh = c.render(&s, &light, seed as u64);
            assert_eq!(kept.image, fresh.image, "{w}×{h}");
            assert_eq!(kept.labels, fresh.labels);
        }
        // The frames show something: edges and both print colours.
        let f = cam(160, 120).render(&s, &light, 0);
        let (lo, hi) = f
            .image
            .iter()
            .fold((255, 0), |(l, h), &p| (l.min(p), h.max(p)));
        assert!(hi - lo > 100, "contrast {lo}..{hi}");
    }
}

/// Frames rendered exact only around the markers, against whole frames.
#[cfg(test)]
mod partial_tests {
    use super::*;
    use crate::robot::{look_pose, spot_cameras};
    use crate::scenario::{Scenario, Tier};
    use crate::world::{MarkerRole, World};
    use kitpick_markers::{DetectorConfig, MarkerDetector};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Camera `mount` of Spot's set at `dist` from marker `m`'s centre,
    /// `angle` off its normal (about the vertical), looking at a point `aim`
    /// (marker frame) beside it.
    fn camera_at(
        world: &World,
        m: usize,
        dist: f64,
        angle: f64,
        aim: Vec3,
        mount: &str,
    ) -> GreyCamera {
        let t = &world.markers[m].t_world_marker;
        let c = t * nalgebra::Point3::new(dist * angle.sin(), 0.0, dist * angle.cos());
        let fwd = (t * nalgebra::Point3::from(aim) - c).normalize();
        let mount = spot_cameras()
            .into_iter()
            .find(|c| c.name == mount)
            .expect("a Spot camera");
        GreyCamera {
            intrinsics: mount.intrinsics,
            t_world_camera: look_pose(c.coords, fwd.y.atan2(fwd.x), (-fwd.z).asin()),
            look: GreyLook::default(),
        }
    }

    /// The views the mission takes markers from, drawn at random: rack and
    /// trolley markers from the body cameras 1–3 m away and up to 35° off
    /// head-on, location markers from the hand camera 0.25–0.8 m away.
    /// Within the margin the partial frame is the whole frame bit for bit,
    /// and the detector finds the same markers at the same corners.
    #[test]
    fn a_frame_exact_around_the_markers_reads_as_the_whole_frame() {
        let mut detector = MarkerDetector::default();
        let cfg = DetectorConfig::default();
        let (mut frames, mut exact_px, mut all_px, mut found) = (0, 0usize, 0usize, 0);
        for (tier, seed) in [(Tier::Nominal, 3), (Tier::Hard, 5), (Tier::Hard, 8)] {
            let mut s = Scenario::default_scenario();
            s.randomize.tier = tier;
            let world = World::new(&s, seed);
            let plates: Vec<usize> = world.markers.iter().map(|m| m.object).collect();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            for m in (0..world.markers.len()).flat_map(|m| [m; 3]) {
                let location = matches!(world.markers[m].role, MarkerRole::Location { .. });
                let (dist, mount) = if location {
                    (rng.gen_range(0.25..0.8), "hand_grey")
                } else {
                    (rng.gen_range(1.0..3.0), "frontleft_grey")
                };
                let angle = rng.gen_range(-35f64..35.0).to_radians();
                let aim = Vec3::new(rng.gen_range(-0.3..0.3), rng.gen_range(-0.2..0.2), 0.0) * dist;
                let cam = camera_at(&world, m, dist, angle, aim, mount);
                let (light, seed) = (world.lighting, rng.gen());
                let whole = cam.render(&world.scene, &light, seed);
                let mut buffers = GreyBuffers::default();
                let part = cam.render_around(&world.scene, &light, seed, &mut buffers, &plates);
                for (i, &n) in buffers.need.iter().enumerate() {
                    if n == need::EXACT {
                        assert_eq!(part.image.as_raw()[i], whole.image.as_raw()[i], "pixel {i}");
                        assert_eq!(part.labels[i], whole.labels[i], "label {i}");
                        exact_px += 1;
                    }
                }
                all_px += buffers.need.len();
                let a = detector.detect(&whole.image, &world.dictionary, &cfg);
                let b = detector.detect(&part.image, &world.dictionary, &cfg);
                assert_eq!(a, b, "marker {m} of {tier:?} seed {seed}");
                frames += 1;
                found += a.iter().any(|d| d.id == world.markers[m].id) as usize;
            }
        }
        // The check means something: the markers are read, and most of
        // each frame is left out.
        assert!(
            found * 10 >= frames * 7,
            "{found} of {frames} frames read their marker"
        );
        let share = exact_px as f64 / all_px as f64;
        assert!(share < 0.2, "{:.0} % of the pixels exact", 100.0 * share);
    }
}
