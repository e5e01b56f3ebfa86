//! Seeded shelf scenes as the hand camera sees them after marker alignment:
//! a target container on a shelf board, tight neighbours (some standing
//! closer), the shelf front strip, the board above, a back panel and
//! sometimes a strap hanging in front of the target.

use crate::camera::{DepthCamera, TofNoise};
use crate::scene::{Object, ObjectKind, Scene};
use kitpick_geometry::{pose_from_axes, Pose, Vec3};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Ranges the generator draws from (SI units).
#[derive(Debug, Clone)]
pub struct ShelfSceneConfig {
    /// Container front width range, metres.
    pub width: (f64, f64),
    /// Container height range, metres.
    pub height: (f64, f64),
    /// Container yaw range (±), radians.
    pub max_yaw: f64,
    /// Camera distance to the container front, metres (raised when the container would not fit the view).
    pub distance: (f64, f64),
    /// Camera pointing error (±, yaw and pitch), radians.
    pub pointing_error: f64,
    /// Gap to each neighbour, metres.
    pub gap: (f64, f64),
    /// Neighbours stand up to this much closer or deeper than the target, metres.
    pub neighbour_depth_offset: f64,
    /// Probability of a strap hanging in front of the target.
    pub strap_probability: f64,
    /// Use the 640 × 480 camera instead of the 224 × 171 hand ToF.
    pub vga: bool,
    /// Range noise σ at 0.4 m, metres (None: the camera's default).
    pub sigma_at_0_4: Option<f64>,
    /// An ideal sensor: no noise, dropouts or flying pixels (for bias checks).
    pub ideal: bool,
}

impl Default for ShelfSceneConfig {
    fn default() -> Self {
        Self {
            width: (0.18, 0.36),
            height: (0.14, 0.26),
            max_yaw: 10f64.to_radians(),
            distance: (0.3, 0.6),
            pointing_error: 2f64.to_radians(),
            gap: (0.005, 0.05),
            neighbour_depth_offset: 0.04,
            strap_probability: 0.25,
            vga: false,
            sigma_at_0_4: None,
            ideal: false,
        }
    }
}

/// A generated scene with its camera and ground truth.
#[derive(Debug, Clone)]
pub struct ShelfScene {
    /// The world.
    pub scene: Scene,
    /// The hand depth camera.
    pub camera: DepthCamera,
    /// Index of the target container in `scene.objects`.
    pub target: usize,
    /// True grasp pose of the target in the world: origin at the middle of
    /// the front top edge, z into the container, x along the edge to the right.
    pub t_world_grasp: Pose,
    /// Target container front width and height, metres.
    pub target_size: (f64, f64),
    /// Whether a strap hangs in front of the target.
    pub has_strap: bool,
    /// The seed the scene was made from.
    pub seed: u64,
}

const SHELF_DEPTH: f64 = 0.45;
const BOARD: f64 = 0.025;
const CONTAINER_DEPTH: f64 = 0.28;

impl ShelfScene {
    /// Draws a scene from `seed`.
    pub fn generate(seed: u64, cfg: &ShelfSceneConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut u = |lo: f64, hi: f64| if hi > lo { rng.gen_range(lo..hi) } else { lo };
        let mut scene = Scene::default();
        let w = u(cfg.width.0, cfg.width.1);
        let h = u(cfg.height.0, cfg.height.1);
        let yaw = u(-cfg.max_yaw, cfg.max_yaw);
        let x_off = u(-0.03, 0.03);
        let y_front = u(0.02, 0.08);
        let clearance = h + u(0.04, 0.12);

        // Shelf board, its front strip (protruding above the board), the board
        // above with its strip, and a back panel.
        let span = 2.5;
        scene.add(Object::cuboid(
            Vec3::new(0.0, SHELF_DEPTH / 2.0, -BOARD / 2.0),
            0.0,
            Vec3::new(span, SHELF_DEPTH, BOARD),
            ObjectKind::ShelfBoard,
        ));
        scene.add(Object::cuboid(
            Vec3::new(0.0, -0.006, -0.01),
            0.0,
            Vec3::new(span, 0.012, 0.055),
            ObjectKind::ShelfFront,
        ));
        scene.add(Object::cuboid(
            Vec3::new(0.0, SHELF_DEPTH / 2.0, clearance + BOARD / 2.0),
            0.0,
            Vec3::new(span, SHELF_DEPTH, BOARD),
            ObjectKind::ShelfBoard,
        ));
        scene.add(Object::cuboid(
            Vec3::new(0.0, -0.006, clearance + 0.01),
            0.0,
            Vec3::new(span, 0.012, 0.055),
            ObjectKind::ShelfFront,
        ));
        let mut back = Object::cuboid(
            Vec3::new(0.0, SHELF_DEPTH + 0.01, 0.5),
            0.0,
            Vec3::new(span, 0.02, 2.0),
            ObjectKind::Structure,
        );
        back.albedo = 0.3;
        scene.add(back);

        // The target: front face centre at (x_off, y_front), yawed about its front centre.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
        let front_center = Vec3::new(x_off, y_front, h / 2.0);
        let center = front_center + rot * Vec3::new(0.0, CONTAINER_DEPTH / 2.0, 0.0);
        let mut target_box = Object::cuboid(
            center,
            yaw,
            Vec3::new(w, CONTAINER_DEPTH, h),
            ObjectKind::Container,
        );
        target_box.albedo = u(0.3, 0.9);
        let target = scene.add(target_box);

        // Neighbours on both sides, two deep, gaps measured between front corners.
        for side in [-1.0f64, 1.0] {
            let mut edge = front_center + rot * Vec3::new(side * w / 2.0, 0.0, 0.0);
            for _ in 0..2 {
                let nw = u(cfg.width.0, cfg.width.1);
                let nh = u(cfg.height.0, cfg.height.1).min(clearance - 0.02);
                let nyaw = yaw + u(-2f64.to_radians(), 2f64.to_radians());
                let gap = u(cfg.gap.0, cfg.gap.1);
                let dy = u(-cfg.neighbour_depth_offset, cfg.neighbour_depth_offset);
                let nrot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), nyaw);
                let fx = edge.x + side * (gap + nw / 2.0 * nyaw.cos());
                let fy = (y_front + dy).max(0.015);
                let nfront = Vec3::new(fx, fy, nh / 2.0);
                let ncenter = nfront + nrot * Vec3::new(0.0, CONTAINER_DEPTH / 2.0, 0.0);
                let mut b = Object::cuboid(
                    ncenter,
                    nyaw,
                    Vec3::new(nw, CONTAINER_DEPTH, nh),
                    ObjectKind::Container,
                );
                b.albedo = u(0.2, 0.9);
                scene.add(b);
                edge = nfront + nrot * Vec3::new(side * nw / 2.0, 0.0, 0.0);
            }
        }

        // Sometimes a strap hangs from the board above in front of the target.
        let has_strap = u(0.0, 1.0) < cfg.strap_probability;
        if has_strap {
            let sx = x_off + u(-0.35, 0.35) * w;
            let sw = u(0.008, 0.02);
            let sy = y_front - u(0.01, 0.03);
            let bottom = u(0.01, 0.5 * h);
            let mut strap = Object::cuboid(
                Vec3::new(sx, sy, (bottom + clearance) / 2.0),
                0.0,
                Vec3::new(sw, 0.004, clearance - bottom),
                ObjectKind::Strap,
            );
            strap.albedo = 0.5;
            scene.add(strap);
        }

        scene.build_index();

        // Grasp truth: middle of the front top edge, z into the container, x to the right, y down.
        let x_g = rot * Vec3::x();
        let z_g = rot * Vec3::y();
        let y_g = z_g.cross(&x_g);
        let t_world_grasp = pose_from_axes(x_g, y_g, z_g, Vec3::new(x_off, y_front, h));

        // Camera in front of the container, far enough for the front to fit the view.
        let (hfov, vfov) = (56f64.to_radians(), 44f64.to_radians());
        let cam_z = h / 2.0 + u(0.0, 0.08);
        let fit_h = (w / 2.0 + 0.035 + x_off.abs()) / (hfov / 2.0 - cfg.pointing_error).tan();
        let fit_v = (h / 2.0 + 0.03 + (cam_z - h / 2.0)) / (vfov / 2.0 - cfg.pointing_error).tan();
        let dmin = cfg.distance.0.max(fit_h).max(fit_v);
        let dist = u(dmin, cfg.distance.1.max(dmin + 1e-3));
        let cam_pos = Vec3::new(u(-0.005, 0.005), y_front - dist, cam_z);
        // Look at the front centre, plus pointing error.
        let look = front_center - cam_pos;
        let yaw_c = -look.x.atan2(look.y) + u(-cfg.pointing_error, cfg.pointing_error);
        let pitch =
            (look.z / (look.x.hypot(look.y))).atan() + u(-cfg.pointing_error, cfg.pointing_error);
        let r_yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_c);
        // Base optical axes when looking along +y: x = world x, y = -world z, z = world y.
        let fwd = r_yaw * Vec3::new(0.0, pitch.cos(), pitch.sin());
        let right = r_yaw * Vec3::x();
        let down = fwd.cross(&right);
        let t_world_camera = pose_from_axes(right, down, fwd, cam_pos);
        let mut camera = if cfg.vga {
            DepthCamera::vga(t_world_camera)
        } else {
            DepthCamera::hand_tof(t_world_camera)
        };
        if cfg.ideal {
            camera.noise = TofNoise::none();
        } else if let Some(s) = cfg.sigma_at_0_4 {
            camera.noise = TofNoise {
                sigma_at_0_4: s,
                ..camera.noise
            };
        }
        ShelfScene {
            scene,
            camera,
            target,
            t_world_grasp,
            target_size: (w, h),
            has_strap,
            seed,
        }
    }

    /// True grasp pose in the camera optical frame.
    pub fn t_camera_grasp(&self) -> Pose {
        self.camera.t_world_camera.inverse() * self.t_world_grasp
    }

    /// Gravity up (world +z) expressed in the camera frame.
    pub fn up_in_camera(&self) -> Vec3 {
        self.camera.t_world_camera.rotation.inverse() * Vec3::z()
    }

    /// Renders the hand depth frame; the noise seed derives from the scene seed.
    pub fn render(&self) -> crate::DepthFrame {
        self.camera.render(
            &self.scene,
            self.seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(1),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_scene_and_frame() {
        let cfg = ShelfSceneConfig::default();
        let a = ShelfScene::generate(7, &cfg).render();
        let b = ShelfScene::generate(7, &cfg).render();
        let c = ShelfScene::generate(8, &cfg).render();
        let bits = |f: &crate::DepthFrame| {
            f.cloud
                .points
                .iter()
                .flat_map(|p| p.map(f32::to_bits))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_ne!(bits(&a), bits(&c));
    }

    #[test]
    fn target_is_centred_and_grasp_faces_away_from_camera() {
        for seed in 0..20 {
            let s = ShelfScene::generate(seed, &ShelfSceneConfig::default());
            let g = s.t_camera_grasp();
            let z_axis = g.rotation * Vec3::z();
            assert!(z_axis.z > 0.8, "grasp z should point away from the camera");
            let f = s.render();
            let target_px = f.labels.iter().filter(|&&l| l as usize == s.target).count();
            assert!(
                target_px > 2000,
                "seed {seed}: target covers {target_px} px"
            );
            // The whole front must be in view: its top corners project inside the image.
            let k = f.intrinsics;
            for sx in [-0.5, 0.5] {
                let corner =
                    s.t_world_grasp * nalgebra::Point3::new(sx * s.target_size.0, 0.0, 0.0);
                let pc = s.camera.t_world_camera.inverse() * corner;
                let (u, v) = k.project(&pc.coords).unwrap();
                assert!(
                    u > 0.0 && u < k.width as f64 && v > 0.0 && v < k.height as f64,
                    "seed {seed}: corner at {u},{v}"
                );
            }
        }
    }
}
