#![allow(dead_code)] // each test binary uses a different subset
//! The shelf the front tests stand their containers on: a board at z = 0
//! (top) with its front strip, the board above at `clearance`, and a dark
//! back panel; containers stand with their fronts at y = [`Y_FRONT`].

use kitpick_geometry::{pose_from_axes, Pose, Vec3};
use kitpick_perception::{locate, ContainerEstimate, LocateConfig};
use kitpick_sim::{DepthCamera, Object, ObjectKind, Scene};

/// Where the container fronts stand, metres (world y).
pub const Y_FRONT: f64 = 0.04;

/// The empty shelf with the board above at `clearance` metres.
pub fn shelf(clearance: f64) -> Scene {
    let mut s = Scene::default();
    s.add(Object::cuboid(
        Vec3::new(0.0, 0.225, -0.0125),
        0.0,
        Vec3::new(2.5, 0.45, 0.025),
        ObjectKind::ShelfBoard,
    ));
    s.add(Object::cuboid(
        Vec3::new(0.0, -0.006, -0.01),
        0.0,
        Vec3::new(2.5, 0.012, 0.055),
        ObjectKind::ShelfFront,
    ));
    s.add(Object::cuboid(
        Vec3::new(0.0, 0.225, clearance + 0.0125),
        0.0,
        Vec3::new(2.5, 0.45, 0.025),
        ObjectKind::ShelfBoard,
    ));
    s.add(
        Object::cuboid(
            Vec3::new(0.0, 0.46, 0.5),
            0.0,
            Vec3::new(2.5, 0.02, 2.0),
            ObjectKind::Structure,
        )
        .with_albedo(0.3),
    );
    s
}

/// A container `width` × `depth` × `h` with its front centred at x, on the board.
pub fn container(x: f64, width: f64, depth: f64, h: f64) -> Object {
    Object::cuboid(
        Vec3::new(x, Y_FRONT + depth / 2.0, h / 2.0),
        0.0,
        Vec3::new(width, depth, h),
        ObjectKind::Container,
    )
}

/// A camera `dist` metres in front of the fronts at height `z`, looking
/// at them (optical frame: x right, y down, z forward), and where the
/// grasp point of a front `h` tall centred at x = 0 lies in its frame.
pub fn camera_facing(dist: f64, z: f64, h: f64) -> (Pose, Vec3) {
    let cam = Vec3::new(0.0, Y_FRONT - dist, z);
    let t_world_camera = pose_from_axes(Vec3::x(), -Vec3::z(), Vec3::y(), cam);
    let grasp = t_world_camera.inverse() * nalgebra::Point3::new(0.0, Y_FRONT, h);
    (t_world_camera, grasp.coords)
}

/// The container front `camera` finds in `scene` (a frame of `seed`'s noise).
pub fn front_seen(scene: &Scene, camera: &DepthCamera, seed: u64) -> ContainerEstimate {
    let frame = camera.render(scene, seed);
    let up = camera.t_world_camera.rotation.inverse() * Vec3::z();
    let loc = locate(&frame.cloud, up, &LocateConfig::default()).unwrap();
    loc.container
        .unwrap_or_else(|| panic!("no container: {:?}", loc.reason))
}
