//! The gripper as oriented boxes in the hand frame, and the hard tier's arm
//! collision check: the gripper and a held container against the scene.
//!
//! Boxes are tested pairwise by the separating axis theorem, written here
//! rather than taken from a collision crate: the scene's solids that matter
//! to the arm are all oriented boxes, and a crate (parry, ncollide) would add
//! a large dependency build on a 2-core CI for fifteen axis tests.
//!
//! Only the gripper and the held container are checked (not the arm's links),
//! and only while the hand moves. A real arm would push what it meets; here
//! the contact only stops the motion (see [`crate::robot::SimRobot::step`]).

use crate::scene::{Object, ObjectKind};
use crate::world::World;
use kitpick_geometry::{Pose, Vec3};
use nalgebra::Matrix3;

/// Jaw width across the hand (hand y), metres. Spot's jaws are about 2 cm
/// wide at the tips.
pub const JAW_WIDTH: f64 = 0.02;
/// Jaw thickness (hand z), metres: the plate each jaw closes with.
pub const JAW_THICKNESS: f64 = 0.012;
/// How far the jaws reach behind the grasp point (hand −x), metres: the
/// length of Spot's jaws from their root in the gripper body to the tips.
pub const JAW_BACK: f64 = 0.06;
/// How far the jaw tips reach past the grasp point (hand +x), metres: the
/// grasp point sits just inside the tips, where a lip is held.
pub const JAW_FRONT: f64 = 0.01;
/// Gripper body and wrist across (hand y and z), metres: Spot's gripper
/// housing behind the jaws is about 9 cm square.
pub const BODY_SIDE: f64 = 0.09;
/// Gripper body and wrist length behind the jaw roots (hand −x), metres:
/// the housing and the wrist joints, about 20 cm.
pub const BODY_LENGTH: f64 = 0.20;
/// How far a container's rim stands out from its front wall, metres: the
/// jaws pinch the rim, the lower jaw under it in front of the wall. 2.5 cm:
/// a stacking bin's rim, and room for a grasp up to 2.5 cm too deep (the
/// grasp tolerance is 1.2 cm) before the jaw tips meet the wall.
pub const RIM_DEPTH: f64 = 0.025;
/// Thickness of a container's rim, metres.
pub const RIM_THICKNESS: f64 = 0.005;
/// Contact allowed before a touch counts as a collision, metres: the moving
/// boxes are shrunk by this on every side, so a container resting on a
/// board or a jaw brushing a lip does not count.
pub const CONTACT_ALLOWANCE: f64 = 0.003;

/// An oriented box in the world: centre pose and half extents.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Box frame in the world (centre, axes along the box edges).
    pub t_world_box: Pose,
    /// Half extents along the box axes, metres.
    pub half: Vec3,
}

impl Obb {
    /// The box shrunk by `d` on every side (never below zero).
    pub fn shrunk(mut self, d: f64) -> Self {
        self.half = self.half.map(|h| (h - d).max(0.0));
        self
    }

    /// The box of a scene object: cuboids as they are; cylinders and spheres
    /// by their bounding box in their own frame (conservative).
    pub fn of_object(o: &Object) -> Self {
        let half = o.local_half();
        Self {
            t_world_box: o.t_world_object,
            half,
        }
    }

    /// Whether two oriented boxes overlap (separating axis theorem: the three
    /// face normals of each and the nine edge cross products).
    pub fn intersects(&self, other: &Obb) -> bool {
        let ra: Matrix3<f64> = *self.t_world_box.rotation.to_rotation_matrix().matrix();
        let rb: Matrix3<f64> = *other.t_world_box.rotation.to_rotation_matrix().matrix();
        // `other`'s axes and centre in `self`'s frame.
        let r = ra.transpose() * rb;
        let t = ra.transpose()
            * (other.t_world_box.translation.vector - self.t_world_box.translation.vector);
        // Small epsilon: parallel edges give near-zero cross products.
        let abs_r = r.map(|v| v.abs() + 1e-12);
        let (a, b) = (self.half, other.half);
        for i in 0..3 {
            let ra_i = a[i];
            let rb_i = b[0] * abs_r[(i, 0)] + b[1] * abs_r[(i, 1)] + b[2] * abs_r[(i, 2)];
            if t[i].abs() > ra_i + rb_i {
                return false;
            }
        }
        for j in 0..3 {
            let ra_j = a[0] * abs_r[(0, j)] + a[1] * abs_r[(1, j)] + a[2] * abs_r[(2, j)];
            let proj = t[0] * r[(0, j)] + t[1] * r[(1, j)] + t[2] * r[(2, j)];
            if proj.abs() > ra_j + b[j] {
                return false;
            }
        }
        for i in 0..3 {
            let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
            for j in 0..3 {
                let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
                let ra_ij = a[i1] * abs_r[(i2, j)] + a[i2] * abs_r[(i1, j)];
                let rb_ij = b[j1] * abs_r[(i, j2)] + b[j2] * abs_r[(i, j1)];
                let proj = t[i2] * r[(i1, j)] - t[i1] * r[(i2, j)];
                if proj.abs() > ra_ij + rb_ij {
                    return false;
                }
            }
        }
        true
    }

    /// World-aligned bounds (min, max).
    fn bounds(&self) -> (Vec3, Vec3) {
        let abs = self
            .t_world_box
            .rotation
            .to_rotation_matrix()
            .matrix()
            .abs();
        let ext = abs * self.half;
        let c = self.t_world_box.translation.vector;
        (c - ext, c + ext)
    }
}

/// A part of the gripper.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GripperPart {
    /// The upper jaw (hand +z).
    UpperJaw,
    /// The lower jaw (hand −z).
    LowerJaw,
    /// The gripper body and wrist behind the jaws.
    Body,
}

impl GripperPart {
    /// All parts, in the order their scene objects are added.
    pub const ALL: [GripperPart; 3] = [
        GripperPart::UpperJaw,
        GripperPart::LowerJaw,
        GripperPart::Body,
    ];

    /// Whether the part is a jaw (a jaw may straddle a lip).
    pub fn is_jaw(self) -> bool {
        self != GripperPart::Body
    }
}

/// The part's box in the hand frame with the jaws `opening` metres apart:
/// its centre pose (axes along the hand's) and half extents.
pub fn t_hand_part(part: GripperPart, opening: f64) -> (Pose, Vec3) {
    match part {
        GripperPart::UpperJaw | GripperPart::LowerJaw => {
            let s = if part == GripperPart::UpperJaw {
                1.0
            } else {
                -1.0
            };
            (
                Pose::translation(
                    (JAW_FRONT - JAW_BACK) / 2.0,
                    0.0,
                    s * (opening / 2.0 + JAW_THICKNESS / 2.0),
                ),
                Vec3::new(
                    (JAW_FRONT + JAW_BACK) / 2.0,
                    JAW_WIDTH / 2.0,
                    JAW_THICKNESS / 2.0,
                ),
            )
        }
        GripperPart::Body => (
            Pose::translation(-JAW_BACK - BODY_LENGTH / 2.0, 0.0, 0.0),
            Vec3::new(BODY_LENGTH / 2.0, BODY_SIDE / 2.0, BODY_SIDE / 2.0),
        ),
    }
}

/// The part's box in the world for the hand at `t_world_hand`.
pub fn part_obb(part: GripperPart, t_world_hand: &Pose, opening: f64) -> Obb {
    let (t_hand_box, half) = t_hand_part(part, opening);
    Obb {
        t_world_box: t_world_hand * t_hand_box,
        half,
    }
}

/// Whether the arm may run into objects of this kind: the solid furniture
/// and containers; not prints, straps, the floor (the reach envelope keeps
/// the hand above it), people (the safety layer's business) or the robot.
fn solid_for_arm(kind: ObjectKind) -> bool {
    matches!(
        kind,
        ObjectKind::ShelfBoard
            | ObjectKind::ShelfFront
            | ObjectKind::Container
            | ObjectKind::Structure
            | ObjectKind::Trolley
            | ObjectKind::Obstacle
    )
}

/// The container (index into `world.containers`) whose lip lies between
/// the jaws of the hand at `t_world_hand` opened `opening` metres: the hand
/// level with the lip within the opening, both jaws inside the lip's width,
/// and the hand turned less than 20° from the grasp. The jaws pinch its rim,
/// so they are not tested against the rim (but against its wall behind it).
pub fn straddled_container(world: &World, t_world_hand: &Pose, opening: f64) -> Option<usize> {
    world.containers.iter().enumerate().position(|(i, c)| {
        let e = world.t_world_grasp(i).inverse() * t_world_hand;
        let p = e.translation.vector;
        let ax = e.rotation * Vec3::x();
        let az = e.rotation * Vec3::z();
        let ang = ax.angle(&Vec3::z()).max(az.angle(&-Vec3::y()));
        p.x.abs() + JAW_WIDTH / 2.0 <= c.size.x / 2.0
            && p.y.abs() < opening / 2.0
            && ang < 20f64.to_radians()
    })
}

/// What a moving box ran into, in words (`above`/`below` from `z`, the moving box's centre height).
fn describe(world: &World, object: usize, z: f64) -> String {
    let o = &world.scene.objects[object];
    let side = if o.t_world_object.translation.z > z {
        "above"
    } else {
        "below"
    };
    match o.kind {
        ObjectKind::Container => match world.containers.iter().find(|c| c.object == object) {
            Some(c) => format!("container {}", c.label),
            None => "a container".into(),
        },
        ObjectKind::ShelfBoard => format!("the shelf board {side}"),
        ObjectKind::ShelfFront => format!("the shelf front {side}"),
        ObjectKind::Structure => "the rack structure".into(),
        ObjectKind::Trolley => "the trolley".into(),
        ObjectKind::Obstacle => "an obstacle".into(),
        other => format!("{other:?}"),
    }
}

/// A container's solid as boxes in its frame (x across, y from the front
/// into it, z up; centred): the walls recessed behind the rim, and the rim
/// along the top of the front, which is what the jaws pinch.
fn container_boxes(t_world_container: &Pose, size: Vec3) -> [(Obb, bool); 2] {
    let body = Obb {
        t_world_box: t_world_container * Pose::translation(0.0, RIM_DEPTH / 2.0, 0.0),
        half: Vec3::new(size.x, size.y - RIM_DEPTH, size.z) / 2.0,
    };
    let rim = Obb {
        t_world_box: t_world_container
            * Pose::translation(
                0.0,
                (RIM_DEPTH - size.y) / 2.0,
                (size.z - RIM_THICKNESS) / 2.0,
            ),
        half: Vec3::new(size.x, RIM_DEPTH, RIM_THICKNESS) / 2.0,
    };
    [(body, false), (rim, true)]
}

/// An object's solid as boxes, each with whether it is a container's rim.
fn object_boxes(world: &World, object: usize) -> Vec<(Obb, bool)> {
    let o = &world.scene.objects[object];
    match world.containers.iter().find(|c| c.object == object) {
        Some(c) => container_boxes(&o.t_world_object, c.size).to_vec(),
        None => vec![(Obb::of_object(o), false)],
    }
}

/// Scene objects the box `b` overlaps, among those `candidate` accepts;
/// with `skip_rim_of`, that object's rim does not count.
fn overlapping(
    world: &World,
    b: &Obb,
    skip_rim_of: Option<usize>,
    candidate: impl Fn(usize) -> bool,
) -> Vec<usize> {
    let (lo, hi) = b.bounds();
    world
        .scene
        .objects
        .iter()
        .enumerate()
        .filter(|(i, o)| {
            if !solid_for_arm(o.kind) || !candidate(*i) {
                return false;
            }
            let a = o.aabb();
            // Cheap world-aligned rejection before the axis tests.
            (0..3).all(|k| a.min[k] <= hi[k] && a.max[k] >= lo[k])
                && object_boxes(world, *i)
                    .iter()
                    .any(|(ob, rim)| !(*rim && skip_rim_of == Some(*i)) && b.intersects(ob))
        })
        .map(|(i, _)| i)
        .collect()
}

/// One contact of the gripper or the held container.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Contact {
    /// Whether the held container (else the gripper) touches.
    pub held: bool,
    /// Scene index of what it touches.
    pub object: usize,
}

/// Every contact of the gripper (jaws `opening` apart) at `t_world_hand`
/// and of `held` (index into `world.containers` and its pose in the hand
/// frame), beyond [`CONTACT_ALLOWANCE`]. The jaws are not tested against
/// the straddled container's rim, the gripper not against the held one.
pub fn contacts(
    world: &World,
    t_world_hand: &Pose,
    opening: f64,
    held: Option<(usize, Pose)>,
) -> Vec<Contact> {
    let held_object = held.map(|(c, _)| world.containers[c].object);
    let straddled =
        straddled_container(world, t_world_hand, opening).map(|c| world.containers[c].object);
    let mut out = Vec::new();
    for part in GripperPart::ALL {
        let b = part_obb(part, t_world_hand, opening).shrunk(CONTACT_ALLOWANCE);
        let rim = if part.is_jaw() { straddled } else { None };
        for object in overlapping(world, &b, rim, |i| Some(i) != held_object) {
            out.push(Contact {
                held: false,
                object,
            });
        }
    }
    if let Some((c, t_hand_container)) = held {
        let own = world.containers[c].object;
        let t_world_container = t_world_hand * t_hand_container;
        for (b, _) in container_boxes(&t_world_container, world.containers[c].size) {
            let b = b.shrunk(CONTACT_ALLOWANCE);
            for object in overlapping(world, &b, None, |i| i != own) {
                out.push(Contact { held: true, object });
            }
        }
    }
    out.sort();
    out.dedup();
    out
}

/// The fault text of a contact: "gripper hit container C-1002", "held
/// container C-1001 hit the shelf board above".
pub fn describe_contact(
    world: &World,
    contact: &Contact,
    t_world_hand: &Pose,
    held: Option<usize>,
) -> String {
    let z = t_world_hand.translation.z;
    let what = describe(world, contact.object, z);
    match (contact.held, held) {
        (true, Some(c)) => format!("held container {} hit {what}", world.containers[c].label),
        _ => format!("gripper hit {what}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn obb(c: Vec3, yaw: f64, half: Vec3) -> Obb {
        Obb {
            t_world_box: Pose::from_parts(
                c.into(),
                UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
            ),
            half,
        }
    }

    #[test]
    fn separating_axes_tell_touching_from_apart_boxes() {
        let a = obb(Vec3::zeros(), 0.0, Vec3::repeat(0.5));
        // Face to face, 1 mm apart and 1 mm overlapping.
        assert!(!a.intersects(&obb(Vec3::new(1.001, 0.0, 0.0), 0.0, Vec3::repeat(0.5))));
        assert!(a.intersects(&obb(Vec3::new(0.999, 0.0, 0.0), 0.0, Vec3::repeat(0.5))));
        // A box turned 45° whose corner reaches into `a` only along the diagonal.
        let r = 0.5 * std::f64::consts::SQRT_2;
        assert!(a.intersects(&obb(
            Vec3::new(0.5 + r - 0.01, 0.0, 0.0),
            std::f64::consts::FRAC_PI_4,
            Vec3::repeat(0.5)
        )));
        assert!(!a.intersects(&obb(
            Vec3::new(0.5 + r + 0.01, 0.0, 0.0),
            std::f64::consts::FRAC_PI_4,
            Vec3::repeat(0.5)
        )));
        // Edge against edge: one cube turned about y (an edge on top, along
        // y), one about x (an edge below, along x); only the edges' cross
        // product, z, separates them.
        let turned = |axis: nalgebra::Unit<Vec3>, c: Vec3| Obb {
            t_world_box: Pose::from_parts(
                c.into(),
                UnitQuaternion::from_axis_angle(&axis, std::f64::consts::FRAC_PI_4),
            ),
            half: Vec3::repeat(0.5),
        };
        let b = turned(Vec3::y_axis(), Vec3::zeros());
        assert!(!b.intersects(&turned(Vec3::x_axis(), Vec3::new(0.0, 0.0, 2.0 * r + 0.01))));
        assert!(b.intersects(&turned(Vec3::x_axis(), Vec3::new(0.0, 0.0, 2.0 * r - 0.01))));
    }
}
