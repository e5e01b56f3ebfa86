//! The hard tier's draws: what physical shelves do to the study's method
//! (tight and uneven container placement, dark, glossy and wrapped fronts,
//! labels and straps, worn, covered, shadowed and tilted markers, harsh to
//! dim light). The settings and the reason for each are in
//! [`HardWorld`]; this module only draws them for one seed.
//!
//! The draws come from a random stream of their own, so a nominal world's
//! draws (and with them every nominal result per seed) are untouched.

use crate::scenario::HardWorld;
use crate::scene::{Object, ObjectKind, ShadowEdge, TofSurface};
use kitpick_geometry::{Pose, Vec3};
use nalgebra::UnitQuaternion;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Where a container stands in its location, in the rack frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Placement {
    /// Offset of the front centre from the location centre along the shelf, metres.
    pub dx: f64,
    /// Yaw about the front centre, radians.
    pub yaw: f64,
    /// Distance of the front centre behind the shelf edge, metres.
    pub y_front: f64,
}

/// The look of one marker.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct MarkerLook {
    /// Ink wear.
    pub wear: f64,
    /// Cast shadow edge, if any.
    pub shadow: Option<ShadowEdge>,
    /// Tilt about the marker's x and y axes, radians (bent shelf fronts).
    pub tilt: (f64, f64),
    /// A cover over one corner region: centre (marker frame x, y), side and albedo.
    pub cover: Option<([f64; 2], f64, f64)>,
}

/// Hard-tier draws for one world.
pub(crate) struct HardDraws {
    h: HardWorld,
    rng: ChaCha8Rng,
}

impl HardDraws {
    /// The draws of `seed`.
    pub fn new(h: &HardWorld, seed: u64) -> Self {
        Self {
            h: h.clone(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x4A2D_0000_5EED),
        }
    }

    fn uni(&mut self, lo: f64, hi: f64) -> f64 {
        if hi > lo {
            self.rng.gen_range(lo..hi)
        } else {
            lo
        }
    }

    fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.rng.gen::<f64>() < p
    }

    /// Placement of a `w` × `d` container in a location `lw` wide on a board
    /// `depth` deep: turned by up to the tier's yaw, pushed sideways until
    /// `min_gap / 2` from its location's edge (so neighbours come within
    /// `min_gap` of each other but never overlap), and its front `front_spread`
    /// deep at most behind the foremost position that keeps it on the board.
    pub fn placement(&mut self, lw: f64, w: f64, d: f64, depth: f64) -> Placement {
        let half_room = lw / 2.0 - self.h.min_gap / 2.0;
        let mut yaw = self
            .uni(-self.h.container_yaw_deg, self.h.container_yaw_deg)
            .to_radians();
        // Footprint corners relative to the front centre, turned by `yaw`.
        let corners = |yaw: f64| {
            let (s, c) = yaw.sin_cos();
            [(-w / 2.0, 0.0), (w / 2.0, 0.0), (-w / 2.0, d), (w / 2.0, d)]
                .map(|(x, y)| (c * x - s * y, s * x + c * y))
        };
        // A turned box is wider: turn it less until it fits between its neighbours.
        let (lo, hi, ys) = loop {
            let cs = corners(yaw);
            let min_x = cs.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
            let max_x = cs.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
            let (lo, hi) = (-half_room - min_x, half_room - max_x);
            if lo <= hi || yaw == 0.0 {
                break (lo, hi, cs.map(|p| p.1));
            }
            // Down to square on: a box exactly as wide as the room fits only
            // unturned (turned by even 1e-4 rad it is wider).
            yaw = if yaw.abs() < 1e-4 { 0.0 } else { yaw * 0.8 };
        };
        let dx = if lo <= hi { self.uni(lo, hi) } else { 0.0 };
        // Foremost: the front-most corner 12 mm behind the shelf edge (the strip).
        let min_y = ys.iter().copied().fold(f64::INFINITY, f64::min);
        let max_y = ys.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let fore = 0.012 - min_y;
        let back = (depth - 0.01 - max_y).max(fore);
        let y_front = self.uni(fore, (fore + self.h.front_spread).min(back));
        Placement { dx, yaw, y_front }
    }

    /// A container's albedo and ToF behaviour: dark, glossy and wrapped
    /// fronts by their shares (`albedo` is the nominal draw, kept otherwise).
    pub fn container_surface(&mut self, albedo: f64) -> (f64, TofSurface) {
        let dark = self.chance(self.h.dark_share);
        let dark_albedo = self.uni(0.05, 0.12);
        let glossy = self.chance(self.h.glossy_share);
        let wrap = self.chance(self.h.wrap_share);
        (
            if dark { dark_albedo } else { albedo },
            TofSurface {
                multipath_bias: if glossy { self.h.multipath_bias } else { 0.0 },
                wrap,
            },
        )
    }

    /// What is stuck on a container of `size` (width, depth, height): a
    /// paper label on the front and a strap down the front and over the
    /// lip, each by its share. Objects in the container's frame (centre of
    /// the box, x along the front, y into it, z up).
    pub fn attachments(&mut self, size: Vec3) -> Vec<Object> {
        let mut out = Vec::new();
        let (w, d, h) = (size.x, size.y, size.z);
        if self.chance(self.h.label_share) {
            let (lw, lh) = (self.uni(0.06, 0.10).min(w - 0.02), self.uni(0.04, 0.07));
            let x = self.uni(-(w - lw) / 2.0 + 0.01, (w - lw) / 2.0 - 0.01);
            let z = self.uni(-h / 2.0 + lh / 2.0 + 0.01, h / 2.0 - lh / 2.0 - 0.02);
            let albedo = self.uni(0.7, 0.9);
            out.push(
                Object::cuboid(
                    Vec3::new(x, -d / 2.0 - 0.001, z),
                    0.0,
                    Vec3::new(lw, 0.002, lh),
                    ObjectKind::Strap,
                )
                .with_albedo(albedo),
            );
        }
        if self.chance(self.h.strap_share) {
            let x = self.uni(-w / 2.0 + 0.03, w / 2.0 - 0.03);
            let albedo = self.uni(0.08, 0.5);
            // Down the front, and over the lip onto the top.
            out.push(
                Object::cuboid(
                    Vec3::new(x, -d / 2.0 - 0.0015, 0.0015),
                    0.0,
                    Vec3::new(0.02, 0.003, h + 0.003),
                    ObjectKind::Strap,
                )
                .with_albedo(albedo),
            );
            out.push(
                Object::cuboid(
                    Vec3::new(x, -d / 2.0 + 0.03, h / 2.0 + 0.0015),
                    0.0,
                    Vec3::new(0.02, 0.06, 0.003),
                    ObjectKind::Strap,
                )
                .with_albedo(albedo),
            );
        }
        out
    }

    /// The look of a marker of `side` metres; `on_shelf_front` markers may be tilted.
    pub fn marker(&mut self, side: f64, on_shelf_front: bool) -> MarkerLook {
        let wear = self.uni(self.h.marker_wear[0], self.h.marker_wear[1]);
        let shadow = self.chance(self.h.shadow_share).then(|| ShadowEdge {
            angle: self.uni(0.0, std::f64::consts::TAU),
            offset: self.uni(-side / 2.0, side / 2.0),
            light: self.uni(0.4, 0.75),
        });
        let t = self.h.marker_tilt_deg.to_radians();
        let tilt = if on_shelf_front {
            (self.uni(-t, t), self.uni(-t / 2.0, t / 2.0))
        } else {
            (0.0, 0.0)
        };
        let cover = self.chance(self.h.marker_cover_share).then(|| {
            // Overlapping a corner of the square by a × a (6–14 % of it),
            // reaching 30 % of a beyond it over the quiet zone.
            let a = side * self.uni(0.25, 0.38);
            let (sx, sy) = (
                if self.rng.gen::<bool>() { 1.0 } else { -1.0 },
                if self.rng.gen::<bool>() { 1.0 } else { -1.0 },
            );
            let c = side / 2.0 - a / 2.0 + 0.15 * a;
            // Black tape or a white sticker.
            let albedo = if self.rng.gen::<bool>() { 0.06 } else { 0.8 };
            ([sx * c, sy * c], 1.3 * a, albedo)
        });
        MarkerLook {
            wear,
            shadow,
            tilt,
            cover,
        }
    }

    /// Lighting gain of the world.
    pub fn lighting_gain(&mut self) -> f64 {
        self.uni(self.h.lighting_gain[0], self.h.lighting_gain[1])
    }
}

/// The marker frame tilted by `(about_x, about_y)` and moved out along its
/// normal so that no part of a plate `half` wide sinks into the face behind it.
pub(crate) fn tilted(t_world_marker: &Pose, tilt: (f64, f64), half: f64) -> Pose {
    let (ax, ay) = tilt;
    if ax == 0.0 && ay == 0.0 {
        return *t_world_marker;
    }
    let r = UnitQuaternion::from_axis_angle(&Vec3::x_axis(), ax)
        * UnitQuaternion::from_axis_angle(&Vec3::y_axis(), ay);
    let out = half * (ax.sin().abs() + ay.sin().abs());
    t_world_marker * Pose::translation(0.0, 0.0, out) * Pose::from_parts(Default::default(), r)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// However it is drawn, a container stays inside its location less
        /// half the minimum gap (neighbours never overlap) and on the board.
        #[test]
        fn placements_keep_the_gap_and_stay_on_the_board(seed in 0u64..500, w in 0.20f64..0.35, d in 0.25f64..0.32) {
            let h = HardWorld::default();
            let mut draws = HardDraws::new(&h, seed);
            let (lw, depth) = (0.36, 0.45);
            let p = draws.placement(lw, w, d, depth);
            prop_assert!(p.yaw.abs() <= h.container_yaw_deg.to_radians() + 1e-12);
            let (s, c) = p.yaw.sin_cos();
            for (x, y) in [(-w / 2.0, 0.0), (w / 2.0, 0.0), (-w / 2.0, d), (w / 2.0, d)] {
                let (cx, cy) = (p.dx + c * x - s * y, p.y_front + s * x + c * y);
                prop_assert!(cx.abs() <= lw / 2.0 - h.min_gap / 2.0 + 1e-9, "corner x {cx}");
                prop_assert!(cy >= 0.012 - 1e-9 && cy <= depth, "corner y {cy}");
            }
        }
    }

    /// The hard tier with every surface and marker effect switched off.
    pub(crate) fn surfaces_and_markers_off() -> HardWorld {
        HardWorld {
            dark_share: 0.0,
            glossy_share: 0.0,
            wrap_share: 0.0,
            label_share: 0.0,
            strap_share: 0.0,
            shadow_share: 0.0,
            marker_cover_share: 0.0,
            marker_tilt_deg: 0.0,
            ..HardWorld::default()
        }
    }

    #[test]
    fn shares_of_zero_switch_the_effects_off() {
        let h = surfaces_and_markers_off();
        let mut d = HardDraws::new(&h, 7);
        for _ in 0..50 {
            assert_eq!(d.container_surface(0.5), (0.5, TofSurface::default()));
            assert!(d.attachments(Vec3::new(0.3, 0.3, 0.2)).is_empty());
            let m = d.marker(0.05, true);
            assert!(m.shadow.is_none() && m.cover.is_none() && m.tilt == (0.0, 0.0));
        }
    }

    #[test]
    fn a_tilted_plate_stands_clear_of_its_face() {
        let half = 0.03;
        let t = tilted(&Pose::identity(), (12f64.to_radians(), 0.0), half);
        // The plate's lower edge (marker y = -half) must not go behind z = 0.
        for y in [-half, half] {
            let p = t * nalgebra::Point3::new(0.0, y, 0.0);
            assert!(p.z >= -1e-12, "edge at z {}", p.z);
        }
    }
}
