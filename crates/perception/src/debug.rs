//! The study's two figures in one picture: left, the cloud as the camera
//! sees it with each surface coloured by role; right, the container front in
//! its plane with convex hull, bounding box, the study's hull corners, our
//! fitted corners and the grasp point.

use crate::{Localization, Role};
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_hollow_rect_mut, draw_line_segment_mut};
use imageproc::rect::Rect;

/// Colour of a role in the picture.
pub fn role_colour(r: Role) -> Rgb<u8> {
    match r {
        Role::ContainerFront => Rgb([40, 200, 80]),
        Role::ShelfFront => Rgb([60, 110, 230]),
        Role::Horizontal => Rgb([150, 150, 150]),
        Role::Other => Rgb([230, 150, 50]),
    }
}

/// Renders the debug picture (about 1000 × 480 pixels).
pub fn render(loc: &Localization) -> RgbImage {
    let (gw, gh) = loc.grid_size;
    let panel_h = 480u32;
    let scale = (panel_h as f64 / gh.max(1) as f64).min(640.0 / gw.max(1) as f64);
    let left_w = ((gw as f64 * scale).round() as u32).max(1);
    let right_w = 480u32;
    let mut img = RgbImage::from_pixel(left_w + right_w + 10, panel_h, Rgb([20, 20, 24]));
    // Left: the grid. Unassigned points are shaded by depth.
    let (zmin, zmax) = loc
        .grid_points
        .iter()
        .filter(|p| p[2].is_finite())
        .fold((f32::MAX, f32::MIN), |a, p| (a.0.min(p[2]), a.1.max(p[2])));
    for y in 0..panel_h.min((gh as f64 * scale).ceil() as u32) {
        for x in 0..left_w {
            let (u, v) = (
                ((x as f64 + 0.5) / scale) as usize,
                ((y as f64 + 0.5) / scale) as usize,
            );
            if u >= gw || v >= gh {
                continue;
            }
            let i = v * gw + u;
            let p = loc.grid_points[i];
            let c = match loc.cell_surface[i] {
                s if (s as usize) < loc.planes.len() => {
                    // Same hue per role, a different shade per surface.
                    let base = role_colour(loc.planes[s as usize].role);
                    let f = 0.55 + 0.45 * (((s as usize * 7) % 11) as f64 / 10.0);
                    Rgb(base.0.map(|c| (c as f64 * f) as u8))
                }
                _ if p[2].is_finite() => {
                    let t = ((p[2] - zmin) / (zmax - zmin).max(1e-6)).clamp(0.0, 1.0);
                    let g = (200.0 - 150.0 * t) as u8;
                    Rgb([g / 2, g / 2, g / 2])
                }
                _ => Rgb([0, 0, 0]),
            };
            img.put_pixel(x, y, c);
        }
    }
    // Right: the front in 2-D.
    let x_off = left_w + 10;
    if let Some(c) = &loc.container {
        let f = &c.front2d;
        let (a0, b0) = (
            f.bbox[0][0].min(f.corners.iter().map(|p| p[0]).fold(f64::MAX, f64::min)),
            f.bbox[0][1].min(f.corners.iter().map(|p| p[1]).fold(f64::MAX, f64::min)),
        );
        let (a1, b1) = (
            f.bbox[1][0].max(f.corners.iter().map(|p| p[0]).fold(f64::MIN, f64::max)),
            f.bbox[1][1].max(f.corners.iter().map(|p| p[1]).fold(f64::MIN, f64::max)),
        );
        let span = (a1 - a0).max(b1 - b0).max(1e-3) * 1.15;
        let s = (right_w.min(panel_h) as f64 - 20.0) / span;
        let (ca, cb) = ((a0 + a1) / 2.0, (b0 + b1) / 2.0);
        let to_px = |p: &[f64; 2]| -> (f32, f32) {
            (
                (x_off as f64 + right_w as f64 / 2.0 + (p[0] - ca) * s) as f32,
                (panel_h as f64 / 2.0 - (p[1] - cb) * s) as f32,
            )
        };
        let plot = |img: &mut RgbImage, p: &[f64; 2], c: Rgb<u8>| {
            let (x, y) = to_px(p);
            if x >= x_off as f32
                && (x as u32) < img.width()
                && y >= 0.0
                && (y as u32) < img.height()
            {
                img.put_pixel(x as u32, y as u32, c);
            }
        };
        for p in &f.points {
            plot(&mut img, p, Rgb([120, 160, 120]));
        }
        for p in f.edge_samples.iter().flatten() {
            plot(&mut img, p, Rgb([255, 255, 255]));
        }
        for k in 0..f.hull.len() {
            draw_line_segment_mut(
                &mut img,
                to_px(&f.hull[k]),
                to_px(&f.hull[(k + 1) % f.hull.len()]),
                Rgb([240, 220, 60]),
            );
        }
        let (bx0, by0) = to_px(&[f.bbox[0][0], f.bbox[1][1]]);
        let (bx1, by1) = to_px(&[f.bbox[1][0], f.bbox[0][1]]);
        if bx1 > bx0 && by1 > by0 {
            draw_hollow_rect_mut(
                &mut img,
                Rect::at(bx0 as i32, by0 as i32)
                    .of_size((bx1 - bx0) as u32 + 1, (by1 - by0) as u32 + 1),
                Rgb([80, 140, 255]),
            );
        }
        for k in 0..4 {
            draw_line_segment_mut(
                &mut img,
                to_px(&f.corners[k]),
                to_px(&f.corners[(k + 1) % 4]),
                Rgb([255, 60, 60]),
            );
            let (x, y) = to_px(&f.hull_corners[k]);
            draw_filled_circle_mut(&mut img, (x as i32, y as i32), 4, Rgb([230, 60, 230]));
            let (x, y) = to_px(&f.corners[k]);
            draw_filled_circle_mut(&mut img, (x as i32, y as i32), 3, Rgb([255, 60, 60]));
        }
        let (x, y) = to_px(&f.grasp);
        draw_filled_circle_mut(&mut img, (x as i32, y as i32), 6, Rgb([40, 255, 90]));
    }
    img
}
