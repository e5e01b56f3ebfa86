//! Standard robot viewpoints: an overview of each rack, and the hand in
//! front of each shelf location as it is after shelf alignment (the camera
//! 0.3 m in front of the location marker, raised to see the container).

use crate::robot::{look_pose, spot_cameras, yaw_of};
use crate::world::World;
use kitpick_geometry::{Pose, Vec3};
use nalgebra::{Translation3, UnitQuaternion};

/// A robot pose to render from.
#[derive(Debug, Clone)]
pub struct View {
    /// File-system friendly name (`rack_R1_overview`, `rack_R1_r1c2`).
    pub name: String,
    /// Base pose in the world.
    pub t_world_base: Pose,
    /// Hand pose in the base frame.
    pub t_base_hand: Pose,
    /// Container the hand camera looks at, if any (index into `World::containers`).
    pub target_container: Option<usize>,
}

/// Base pose `distance` metres straight in front of a marker, facing it.
pub fn base_facing_marker(world: &World, marker: usize, distance: f64) -> Pose {
    let m = &world.markers[marker].t_world_marker;
    let out = m.rotation * Vec3::z();
    let out = Vec3::new(out.x, out.y, 0.0).normalize();
    let p = m.translation.vector + out * distance;
    let yaw = (-out.y).atan2(-out.x);
    Pose::from_parts(
        Translation3::new(p.x, p.y, 0.0),
        UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
    )
}

/// Hand pose (base frame) that puts the hand camera's optical centre at
/// `p_world_camera` looking horizontally along the base heading.
pub fn hand_for_camera(t_world_base: &Pose, p_world_camera: Vec3, pitch_down: f64) -> Pose {
    let cams = spot_cameras();
    let t_hand_camera = cams
        .iter()
        .find(|c| c.name == "hand_depth")
        .expect("hand camera")
        .t_parent_camera;
    let yaw = yaw_of(t_world_base);
    let t_world_camera = look_pose(p_world_camera, yaw, pitch_down);
    t_world_base.inverse() * t_world_camera * t_hand_camera.inverse()
}

/// Distance of the hand camera from a location marker after alignment, metres.
pub const ALIGN_CAMERA_DISTANCE: f64 = 0.3;
/// Height of the hand camera above the location's board after alignment, metres.
pub const ALIGN_CAMERA_LIFT: f64 = 0.12;

/// The viewpoints `kitpick sim render` writes.
pub fn standard_views(world: &World) -> Vec<View> {
    let mut out = Vec::new();
    for rack in &world.racks {
        let base = base_facing_marker(world, rack.marker, 1.6);
        let mid = {
            let hs: Vec<f64> = rack.locations.iter().map(|l| l.board_height).collect();
            let lo = hs.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = hs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            (lo + hi) / 2.0 + 0.15
        };
        let cam = base * nalgebra::Point3::new(0.55, 0.0, mid);
        out.push(View {
            name: format!("rack_{}_overview", rack.id),
            t_world_base: base,
            t_base_hand: hand_for_camera(&base, cam.coords, 0.0),
            target_container: None,
        });
        for loc in &rack.locations {
            let m = &world.markers[loc.marker];
            let base = base_facing_marker(world, loc.marker, 1.0);
            let out_n = m.t_world_marker.rotation * Vec3::z();
            let cam = m.t_world_marker.translation.vector + out_n * ALIGN_CAMERA_DISTANCE;
            let cam = Vec3::new(cam.x, cam.y, loc.board_height + ALIGN_CAMERA_LIFT);
            let ri = world
                .racks
                .iter()
                .position(|r| r.id == rack.id)
                .expect("rack of this loop");
            out.push(View {
                name: format!("rack_{}_r{}c{}", rack.id, loc.row, loc.column),
                t_world_base: base,
                t_base_hand: hand_for_camera(&base, cam, 0.0),
                target_container: world.container_at_home(ri, loc.row, loc.column),
            });
        }
    }
    let t = &world.trolley;
    let base = base_facing_marker(world, t.marker, 1.0);
    let cam = base * nalgebra::Point3::new(0.5, 0.0, t.top_height + 0.45);
    out.push(View {
        name: format!("trolley_{}", t.id),
        t_world_base: base,
        t_base_hand: hand_for_camera(&base, cam.coords, 35f64.to_radians()),
        target_container: None,
    });
    out
}
