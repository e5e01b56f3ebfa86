//! Seeded synthetic marker images with exact ground truth, for testing and
//! benchmarking the marker detector the way a warehouse camera challenges it:
//! markers from ~12 px to most of the frame, perspective up to ~65° of tilt,
//! blur, sensor noise, low contrast, uneven lighting, and clutter (including
//! dark squares with random patterns that must not decode as markers).
//!
//! Markers are drawn by inverse-mapping 4 × 4 sub-samples per pixel through
//! the marker's homography (area sampling), with their real bit patterns.

use image::GrayImage;
use kitpick_markers::{apply_homography, homography, Dictionary};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Ranges of the generator.
#[derive(Debug, Clone)]
pub struct MarkerImageConfig {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Markers per image (inclusive range).
    pub markers: (usize, usize),
    /// Marker side (black square) in pixels before perspective.
    pub side_px: (f64, f64),
    /// Largest tilt of the marker plane away from facing the camera, radians.
    pub max_tilt: f64,
    /// Gaussian blur σ, pixels.
    pub blur: (f32, f32),
    /// Sensor noise σ, grey levels.
    pub noise: (f64, f64),
    /// Difference between the white and black levels, grey levels.
    pub contrast: (f64, f64),
    /// Clutter shapes per image.
    pub clutter: usize,
}

impl Default for MarkerImageConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            markers: (1, 4),
            side_px: (14.0, 160.0),
            max_tilt: 65f64.to_radians(),
            blur: (0.0, 1.2),
            noise: (0.0, 5.0),
            contrast: (60.0, 220.0),
            clutter: 25,
        }
    }
}

/// A marker drawn into a synthetic image.
#[derive(Debug, Clone)]
pub struct TrueMarker {
    /// Its ID.
    pub id: u32,
    /// Corners of the black square (printed TL, TR, BR, BL), pixels, OpenCV convention.
    pub corners: [[f64; 2]; 4],
}

/// One synthetic image and what is in it.
#[derive(Debug, Clone)]
pub struct MarkerImage {
    /// The greyscale image.
    pub image: GrayImage,
    /// The markers drawn.
    pub markers: Vec<TrueMarker>,
}

/// Corners of a square of side `side` px centred at `c`, tilted by `tilt`
/// about an in-plane axis at angle `axis`, turned by `roll`, seen through a
/// pinhole of focal length `f` from distance `f` (so `side` is the face-on size).
fn perspective_square(
    c: [f64; 2],
    side: f64,
    tilt: f64,
    axis: f64,
    roll: f64,
    f: f64,
    margin: f64,
) -> [[f64; 2]; 4] {
    let h = side / 2.0 + margin;
    let rot = nalgebra::Rotation3::from_axis_angle(
        &nalgebra::Unit::new_normalize(nalgebra::Vector3::new(axis.cos(), axis.sin(), 0.0)),
        tilt,
    ) * nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), roll);
    // Printed TL, TR, BR, BL with image y down.
    [[-h, -h], [h, -h], [h, h], [-h, h]].map(|[x, y]| {
        let p = rot * nalgebra::Vector3::new(x, y, 0.0) + nalgebra::Vector3::new(0.0, 0.0, f);
        [c[0] + f * p.x / p.z, c[1] + f * p.y / p.z]
    })
}

/// Paints a marker (its full grid including the border, plus one cell of
/// white quiet zone) whose quiet-zone corners land on `quiet` (TL, TR, BR,
/// BL), by 4 × 4 sub-samples per pixel. `light` = (level, x slope, y slope)
/// of the illumination across the marker. False when the quad is degenerate.
#[allow(clippy::too_many_arguments)]
fn draw_marker(
    img: &mut [f64],
    w: usize,
    h: usize,
    grid: &[Vec<bool>],
    quiet: &[[f64; 2]; 4],
    black: f64,
    white: f64,
    light: (f64, f64, f64),
) -> bool {
    let n = grid.len() - 2;
    let src = [
        [-1.0, -1.0],
        [n as f64 + 3.0, -1.0],
        [n as f64 + 3.0, n as f64 + 3.0],
        [-1.0, n as f64 + 3.0],
    ];
    let Some(hm) = homography(&src, quiet).and_then(|m| m.try_inverse()) else {
        return false;
    };
    let xs = quiet.iter().map(|p| p[0]);
    let ys = quiet.iter().map(|p| p[1]);
    let (x0, x1) = (
        xs.clone().fold(f64::MAX, f64::min).floor().max(0.0) as usize,
        (xs.fold(f64::MIN, f64::max).ceil() as usize).min(w - 1),
    );
    let (y0, y1) = (
        ys.clone().fold(f64::MAX, f64::min).floor().max(0.0) as usize,
        (ys.fold(f64::MIN, f64::max).ceil() as usize).min(h - 1),
    );
    let cells = (n + 2) as f64;
    for py in y0..=y1 {
        for px in x0..=x1 {
            let (mut acc, mut hits) = (0.0, 0);
            for sy in 0..4 {
                for sx in 0..4 {
                    let (x, y) = (
                        px as f64 - 0.375 + 0.25 * sx as f64,
                        py as f64 - 0.375 + 0.25 * sy as f64,
                    );
                    // Marker coordinates in cells: the grid spans [0, n + 2), the quiet zone one more cell.
                    let m = apply_homography(&hm, x, y);
                    if m[0] < -1.0 || m[1] < -1.0 || m[0] >= cells + 1.0 || m[1] >= cells + 1.0 {
                        continue;
                    }
                    let (cx, cy) = (m[0].floor(), m[1].floor());
                    let is_white = cx < 0.0
                        || cy < 0.0
                        || cx >= cells
                        || cy >= cells
                        || grid[cy as usize][cx as usize];
                    let l =
                        (light.0 + light.1 * (m[0] / cells - 0.5) + light.2 * (m[1] / cells - 0.5))
                            .clamp(0.5, 1.0);
                    acc += if is_white {
                        white * l
                    } else {
                        black + (white - black) * 0.03
                    };
                    hits += 1;
                }
            }
            if hits > 0 {
                let i = py * w + px;
                img[i] = (img[i] * (16 - hits) as f64 + acc) / 16.0;
            }
        }
    }
    true
}

/// Draws one synthetic image. Same seed, same image.
pub fn marker_image(seed: u64, dict: &Dictionary, cfg: &MarkerImageConfig) -> MarkerImage {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let contrast = rng.gen_range(cfg.contrast.0..=cfg.contrast.1);
    let black = rng.gen_range(10.0..(250.0 - contrast).max(11.0));
    let white = black + contrast;
    // Background: a smooth gradient between mid greys.
    let (g0, gx, gy) = (
        rng.gen_range(0.3..0.7),
        rng.gen_range(-0.3..0.3),
        rng.gen_range(-0.3..0.3),
    );
    let mut img: Vec<f64> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 / w as f64, (i / w) as f64 / h as f64);
            black + contrast * (g0 + gx * (x - 0.5) + gy * (y - 0.5)).clamp(0.05, 0.95)
        })
        .collect();
    let mut occupied: Vec<[f64; 4]> = Vec::new();
    let overlaps = |b: &[f64; 4], occ: &[[f64; 4]]| {
        occ.iter()
            .any(|o| b[0] < o[2] && b[2] > o[0] && b[1] < o[3] && b[3] > o[1])
    };
    let bbox = |q: &[[f64; 2]; 4]| {
        let xs = q.iter().map(|p| p[0]);
        let ys = q.iter().map(|p| p[1]);
        [
            xs.clone().fold(f64::MAX, f64::min),
            ys.clone().fold(f64::MAX, f64::min),
            xs.fold(f64::MIN, f64::max),
            ys.fold(f64::MIN, f64::max),
        ]
    };
    let n = dict.bits + 2;
    let focal = 800.0;
    let mut markers = Vec::new();
    let want = rng.gen_range(cfg.markers.0..=cfg.markers.1);
    let max_side = cfg.side_px.1.min(0.7 * cfg.width.min(cfg.height) as f64);
    for _ in 0..want * 20 {
        if markers.len() == want {
            break;
        }
        // Log-uniform size: small markers are as common as large ones.
        let side =
            (rng.gen_range(cfg.side_px.0.ln()..max_side.max(cfg.side_px.0 + 1.0).ln())).exp();
        let tilt = rng.gen_range(0.0..cfg.max_tilt);
        let (axis, roll) = (
            rng.gen_range(0.0..std::f64::consts::TAU),
            rng.gen_range(0.0..std::f64::consts::TAU),
        );
        let c = [rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64)];
        let cell = side / n as f64;
        let quiet = perspective_square(c, side, tilt, axis, roll, focal, cell);
        let bb = bbox(&quiet);
        if bb[0] < 2.0
            || bb[1] < 2.0
            || bb[2] > w as f64 - 3.0
            || bb[3] > h as f64 - 3.0
            || overlaps(&bb, &occupied)
        {
            continue;
        }
        let corners = perspective_square(c, side, tilt, axis, roll, focal, 0.0);
        // Skip views whose foreshortened side is below ~12 px: not a target.
        let min_edge = (0..4)
            .map(|k| {
                ((corners[k][0] - corners[(k + 1) % 4][0]).powi(2)
                    + (corners[k][1] - corners[(k + 1) % 4][1]).powi(2))
                .sqrt()
            })
            .fold(f64::MAX, f64::min);
        if min_edge < 12.0 {
            continue;
        }
        let id = rng.gen_range(0..dict.codes.len());
        let grid = dict.marker_grid(id).unwrap();
        // Uneven lighting across the marker.
        let light = (
            rng.gen_range(0.85..1.0),
            rng.gen_range(-0.15..0.15),
            rng.gen_range(-0.15..0.15),
        );
        if !draw_marker(&mut img, w, h, &grid, &quiet, black, white, light) {
            continue;
        }
        occupied.push([bb[0] - 4.0, bb[1] - 4.0, bb[2] + 4.0, bb[3] + 4.0]);
        markers.push(TrueMarker {
            id: id as u32,
            corners,
        });
    }
    // Clutter: rectangles, bars and fake markers (dark squares with random
    // inner patterns), never over a marker.
    for _ in 0..cfg.clutter {
        let (cx, cy) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
        let (sw, sh) = (rng.gen_range(4.0..90.0), rng.gen_range(4.0..90.0));
        let bb = [cx - sw / 2.0, cy - sh / 2.0, cx + sw / 2.0, cy + sh / 2.0];
        if overlaps(&bb, &occupied) {
            continue;
        }
        let kind = rng.gen_range(0..3);
        let level = rng.gen_range(black..=white);
        let fake_bits: Vec<bool> = (0..n * n).map(|_| rng.gen_bool(0.5)).collect();
        for py in bb[1].max(0.0) as usize..(bb[3].min(h as f64 - 1.0)) as usize {
            for px in bb[0].max(0.0) as usize..(bb[2].min(w as f64 - 1.0)) as usize {
                let (u, v) = ((px as f64 - bb[0]) / sw, (py as f64 - bb[1]) / sh);
                let val = match kind {
                    0 => level,
                    1 => {
                        if ((u * 6.0) as i32) % 2 == 0 {
                            black
                        } else {
                            white
                        }
                    }
                    _ => {
                        // A dark frame with random cells: marker-like, but no valid code.
                        let (ci, cj) = (
                            ((v * n as f64) as usize).min(n - 1),
                            ((u * n as f64) as usize).min(n - 1),
                        );
                        if ci == 0
                            || cj == 0
                            || ci == n - 1
                            || cj == n - 1
                            || !fake_bits[ci * n + cj]
                        {
                            black
                        } else {
                            white
                        }
                    }
                };
                img[py * w + px] = val;
            }
        }
    }
    let mut grey = GrayImage::from_raw(
        cfg.width,
        cfg.height,
        img.iter().map(|v| v.clamp(0.0, 255.0) as u8).collect(),
    )
    .unwrap();
    let sigma = rng.gen_range(cfg.blur.0..=cfg.blur.1);
    if sigma > 0.05 {
        grey = imageproc::filter::gaussian_blur_f32(&grey, sigma);
    }
    let noise = rng.gen_range(cfg.noise.0..=cfg.noise.1);
    if noise > 0.0 {
        let dist = Normal::new(0.0, noise).unwrap();
        for p in grey.pixels_mut() {
            p.0[0] = (p.0[0] as f64 + dist.sample(&mut rng))
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    MarkerImage {
        image: grey,
        markers,
    }
}

/// Image degradations of a single-marker render.
#[derive(Debug, Clone, Copy)]
pub struct Look {
    /// Gaussian blur σ, pixels.
    pub blur: f32,
    /// Sensor noise σ, grey levels.
    pub noise: f64,
    /// Seed of the noise.
    pub seed: u64,
}

/// One marker of side `side` metres at `t_camera_marker` (marker frame: x
/// right, y up, z out of the face) seen by a camera with intrinsics `k`, on a
/// mid-grey background, degraded as `look` says. `None` when any part of the marker is outside the image or behind
/// the camera.
pub fn marker_at_pose(
    dict: &Dictionary,
    id: usize,
    side: f64,
    t_camera_marker: &kitpick_geometry::Pose,
    k: &kitpick_geometry::PinholeIntrinsics,
    look: &Look,
) -> Option<MarkerImage> {
    let (w, h) = (k.width as usize, k.height as usize);
    let grid = dict.marker_grid(id)?;
    let cell = side / grid.len() as f64;
    let project = |half: f64| -> Option<[[f64; 2]; 4]> {
        let pts = [[-half, half], [half, half], [half, -half], [-half, -half]];
        let mut out = [[0.0; 2]; 4];
        for (o, p) in out.iter_mut().zip(pts) {
            let c = t_camera_marker * nalgebra::Point3::new(p[0], p[1], 0.0);
            let (u, v) = k.project(&c.coords)?;
            if u < 1.0 || v < 1.0 || u > w as f64 - 2.0 || v > h as f64 - 2.0 {
                return None;
            }
            *o = [u, v];
        }
        Some(out)
    };
    let corners = project(side / 2.0)?;
    let quiet = project(side / 2.0 + cell)?;
    let mut img = vec![128.0; w * h];
    if !draw_marker(&mut img, w, h, &grid, &quiet, 20.0, 230.0, (1.0, 0.0, 0.0)) {
        return None;
    }
    let mut grey = GrayImage::from_raw(
        k.width,
        k.height,
        img.iter().map(|v| v.clamp(0.0, 255.0) as u8).collect(),
    )?;
    if look.blur > 0.05 {
        grey = imageproc::filter::gaussian_blur_f32(&grey, look.blur);
    }
    if look.noise > 0.0 {
        let mut rng = ChaCha8Rng::seed_from_u64(look.seed);
        let dist = Normal::new(0.0, look.noise).ok()?;
        for p in grey.pixels_mut() {
            p.0[0] = (p.0[0] as f64 + dist.sample(&mut rng))
                .round()
                .clamp(0.0, 255.0) as u8;
        }
    }
    Some(MarkerImage {
        image: grey,
        markers: vec![TrueMarker {
            id: id as u32,
            corners,
        }],
    })
}
