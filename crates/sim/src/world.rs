//! The warehouse built from a scenario and a seed: racks with boards, shelf
//! fronts, rack and shelf-location markers, containers placed (with seeded
//! offsets) above their location markers, the trolley with its marker and
//! slot grid, obstacles, walls, and people walking their paths — with exact
//! ground truth for all of it.

use crate::grey::Lighting;
use crate::hard::{HardDraws, MarkerLook};
use crate::scenario::Scenario;
use crate::scene::{CastShadow, Object, ObjectKind, Scene, Texture};
use kitpick_geometry::{layout, pose_from_axes, Pose, Vec3};
use kitpick_markers::Dictionary;
use nalgebra::{Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::sync::Arc;

/// Board thickness, metres.
pub const BOARD_THICKNESS: f64 = 0.025;
/// Shelf front strip: how far it reaches below and above the board top, and its thickness.
pub const STRIP_BELOW: f64 = 0.065;
const STRIP_ABOVE: f64 = 0.012;
const STRIP_THICK: f64 = 0.012;
const POST: f64 = 0.05;
/// Thickness of a printed marker plate.
const PLATE: f64 = 0.001;
/// Radius of a cast shadow's patch around a marker, in marker sides: the
/// shadow of a post or a person reaches well past the label it crosses.
const SHADOW_REACH: f64 = 3.0;

pub use kitpick_geometry::PoseRecord;

/// What a marker marks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum MarkerRole {
    /// A rack marker (rack index).
    Rack {
        /// Index into `World::racks`.
        rack: usize,
    },
    /// A shelf-location marker.
    Location {
        /// Index into `World::racks`.
        rack: usize,
        /// Row, 1-based from the bottom.
        row: usize,
        /// Column, 1-based from the left.
        column: usize,
    },
    /// The trolley's marker.
    Trolley,
}

/// A marker in the world.
#[derive(Debug, Clone)]
pub struct MarkerTruth {
    /// Dictionary ID.
    pub id: u32,
    /// Side of the black square, metres.
    pub side: f64,
    /// Marker frame (centre of the print, x right, y up, z out of the face).
    pub t_world_marker: Pose,
    /// What it marks.
    pub role: MarkerRole,
    /// Index of its plate in the scene.
    pub object: usize,
}

/// A shelf location.
#[derive(Debug, Clone)]
pub struct Location {
    /// Row, 1-based from the bottom.
    pub row: usize,
    /// Column, 1-based from the left.
    pub column: usize,
    /// Index of its marker in `World::markers`.
    pub marker: usize,
    /// Height of the board top it stands on, metres (world z).
    pub board_height: f64,
    /// Centre of the location's front edge on the board top, world frame.
    pub front_center: Vec3,
}

/// A storage rack.
#[derive(Debug, Clone)]
pub struct Rack {
    /// Rack ID.
    pub id: String,
    /// Rack frame (floor, middle of the front, x right, y into the rack, z up).
    pub t_world_rack: Pose,
    /// Index of the rack marker in `World::markers`.
    pub marker: usize,
    /// Its locations, row by row.
    pub locations: Vec<Location>,
    /// Locations per row.
    pub columns: usize,
}

impl Rack {
    /// The location at row, column (1-based).
    pub fn location(&self, row: usize, column: usize) -> Option<&Location> {
        self.locations
            .iter()
            .find(|l| l.row == row && l.column == column)
    }
}

/// Where a container is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum ContainerState {
    /// On its shelf location.
    OnShelf,
    /// In the gripper.
    Held,
    /// Dropped somewhere (on the trolley, the floor, back on a shelf).
    Released,
}

/// A container.
#[derive(Debug, Clone)]
pub struct Container {
    /// Label printed on it.
    pub label: String,
    /// Width, depth, height, metres.
    pub size: Vec3,
    /// Index in the scene.
    pub object: usize,
    /// Rack index, row, column where it started.
    pub home: (usize, usize, usize),
    /// Where it is.
    pub state: ContainerState,
    /// Labels and straps stuck on it: scene index and pose in the container
    /// frame (they move with it).
    pub attachments: Vec<(usize, Pose)>,
}

/// A trolley slot.
#[derive(Debug, Clone)]
pub struct Slot {
    /// Row, 1-based from the trolley's front.
    pub row: usize,
    /// Column, 1-based from the left.
    pub column: usize,
    /// Slot centre on the top surface (x right, y away from the front, z up).
    pub t_world_slot: Pose,
}

/// The kitting trolley.
#[derive(Debug, Clone)]
pub struct Trolley {
    /// Trolley ID.
    pub id: String,
    /// Trolley frame (floor, middle of the front, x right, y into it, z up).
    pub t_world_trolley: Pose,
    /// Index of its marker in `World::markers`.
    pub marker: usize,
    /// Height of the top surface, metres.
    pub top_height: f64,
    /// Slots, row by row.
    pub slots: Vec<Slot>,
    /// Columns of slots.
    pub columns: usize,
    /// The reject slot's centre on the top (None: the trolley has none).
    pub t_world_reject_slot: Option<Pose>,
}

/// A person walking a path back and forth.
#[derive(Debug, Clone)]
pub struct Person {
    /// Way points (world x, y).
    pub path: Vec<[f64; 2]>,
    /// Walking speed, m/s.
    pub speed: f64,
    /// Start of the walk, seconds.
    pub start_s: f64,
    /// When the person leaves, seconds.
    pub end_s: f64,
    /// Seconds the person's arrival was held back because the robot's base
    /// stood where they would have appeared (their walk and stay then start
    /// that much later): nobody steps into the robot's body.
    pub delay: f64,
    /// Scene objects (legs, torso, arms, head) and their offsets in the person frame.
    parts: Vec<(usize, Pose)>,
}

impl Person {
    /// Position (x, y) and heading at time `t`, or `None` before the walk starts.
    pub fn pose_at(&self, t: f64) -> Option<(f64, f64, f64)> {
        let (start, end) = (self.start_s + self.delay, self.end_s + self.delay);
        if t < start || t >= end {
            return None;
        }
        let seg: Vec<f64> = self
            .path
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .collect();
        let total: f64 = seg.iter().sum();
        if total <= 1e-9 {
            return Some((self.path[0][0], self.path[0][1], 0.0));
        }
        // Back and forth: distance along the path folded into [0, total].
        let s = ((t - start) * self.speed) % (2.0 * total);
        let (s, dir) = if s <= total {
            (s, 1.0)
        } else {
            (2.0 * total - s, -1.0)
        };
        let mut acc = 0.0;
        for (i, l) in seg.iter().enumerate() {
            if s <= acc + l || i == seg.len() - 1 {
                let f = if *l > 0.0 {
                    ((s - acc) / l).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (a, b) = (self.path[i], self.path[i + 1]);
                let x = a[0] + f * (b[0] - a[0]);
                let y = a[1] + f * (b[1] - a[1]);
                let heading = (dir * (b[1] - a[1])).atan2(dir * (b[0] - a[0]));
                return Some((x, y, heading));
            }
            acc += l;
        }
        None
    }
}

/// Adds a person's body parts (legs, arms, torso, head) as dynamic objects;
/// returns them with their offsets in the person frame (x forward, z up).
/// A crouching person is 1.2 m tall instead of 1.75 m, knees forward.
fn person_parts(
    scene: &mut Scene,
    cloth: f64,
    trousers: f64,
    crouching: bool,
) -> Vec<(usize, Pose)> {
    let mut parts = Vec::new();
    let mut part = |scene: &mut Scene, o: Object, offset: Pose| {
        let i = scene.add_dynamic(o);
        parts.push((i, offset));
    };
    // Leg length, knee reach forward, torso centre height, head height.
    let (leg, knee, torso, head) = if crouching {
        (0.5, 0.12, 0.75, 1.1)
    } else {
        (0.85, 0.0, 1.15, 1.6)
    };
    for side in [-1.0, 1.0] {
        part(
            scene,
            Object::upright_cylinder(Vec3::zeros(), 0.075, leg, ObjectKind::Person)
                .with_albedo(trousers),
            Pose::translation(knee, side * 0.1, leg / 2.0),
        );
        part(
            scene,
            Object::upright_cylinder(Vec3::zeros(), 0.045, 0.6, ObjectKind::Person)
                .with_albedo(cloth),
            Pose::translation(knee, side * 0.23, torso),
        );
    }
    part(
        scene,
        Object::cuboid(
            Vec3::zeros(),
            0.0,
            Vec3::new(0.24, 0.38, 0.6),
            ObjectKind::Person,
        )
        .with_albedo(cloth),
        Pose::translation(0.0, 0.0, torso),
    );
    part(
        scene,
        Object::sphere(Vec3::zeros(), 0.11, ObjectKind::Person).with_albedo(0.55),
        Pose::translation(0.0, 0.0, head),
    );
    parts
}

/// An oriented rectangle on the floor that the base must not enter.
pub use kitpick_geometry::Footprint;

/// The warehouse.
#[derive(Debug, Clone)]
pub struct World {
    /// The scenario it was built from.
    pub scenario: Scenario,
    /// The seed of its variation.
    pub seed: u64,
    /// Geometry.
    pub scene: Scene,
    /// Marker dictionary.
    pub dictionary: Dictionary,
    /// Racks.
    pub racks: Vec<Rack>,
    /// The trolley.
    pub trolley: Trolley,
    /// All containers.
    pub containers: Vec<Container>,
    /// All markers.
    pub markers: Vec<MarkerTruth>,
    /// People.
    pub people: Vec<Person>,
    /// Lighting of this seed.
    pub lighting: Lighting,
    /// Things the base must keep clear of (racks, trolley, obstacles, walls).
    pub footprints: Vec<Footprint>,
    /// Simulated time, seconds.
    pub time: f64,
    /// The robot's base on the floor, set by the robot each step: a person
    /// does not arrive within [`PERSON_KEEP_CLEAR`] of the circle it sweeps
    /// when it turns on the spot (None: no robot).
    pub robot_base: Option<Footprint>,
}

/// How close to the circle the robot's base sweeps when it turns (its
/// corners' circle) a person's centre may arrive, metres: a body reaches
/// 0.28 m from its centre (arms; a crouching person's knees 0.2 m), and a
/// few centimetres more. The hard tier's people come close to the robot,
/// but from outside its reach: before this, a person could crouch or appear
/// where the robot stood, inside its body, or at its side as it turned.
pub const PERSON_KEEP_CLEAR: f64 = 0.33;

fn yaw_pose(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
    )
}

/// Marker frame on a vertical face whose outward normal is the parent's -y.
fn front_marker_pose(t_world_parent: &Pose, x: f64, y: f64, z: f64) -> Pose {
    t_world_parent * pose_from_axes(Vec3::x(), Vec3::z(), -Vec3::y(), Vec3::new(x, y, z))
}

impl World {
    /// Builds the world of `scenario` with the variation of `seed`.
    pub fn new(scenario: &Scenario, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x005E_ED0F_3A12);
        let mut uni = move |lo: f64, hi: f64| if hi > lo { rng.gen_range(lo..hi) } else { lo };
        let dictionary = Dictionary::by_name(scenario.dictionary.get_ref())
            .expect("scenario validated: dictionary exists");
        let rz = &scenario.randomize;
        // The hard tier draws from a stream of its own (nominal draws unchanged).
        let mut hard =
            (rz.tier == crate::scenario::Tier::Hard).then(|| HardDraws::new(&rz.hard, seed));
        // A marker's look: the nominal wear, or the hard tier's draws.
        let look = |hard: &mut Option<HardDraws>, wear: f64, side: f64, on_front: bool| match hard {
            Some(h) => h.marker(side, on_front),
            None => MarkerLook {
                wear,
                shadow: None,
                tilt: (0.0, 0.0),
                cover: None,
            },
        };
        let mut scene = Scene::default();
        let mut markers = Vec::new();
        let mut footprints = Vec::new();
        let [fx, fy] = scenario.floor.size;

        // Floor (concrete with speckle), aisle strips, walls.
        scene.add(
            Object::cuboid(
                Vec3::new(fx / 2.0, fy / 2.0, -0.025),
                0.0,
                Vec3::new(fx, fy, 0.05),
                ObjectKind::Floor,
            )
            .with_albedo(0.4)
            .with_texture(Texture::Speckle {
                scale: 0.05,
                amplitude: 0.25,
            }),
        );
        for a in &scenario.aisles {
            let (dx, dy) = (a.to[0] - a.from[0], a.to[1] - a.from[1]);
            let len = dx.hypot(dy);
            if len > 1e-6 {
                let c = Vec3::new(
                    (a.from[0] + a.to[0]) / 2.0,
                    (a.from[1] + a.to[1]) / 2.0,
                    0.0005,
                );
                scene.add(
                    Object::cuboid(
                        c,
                        dy.atan2(dx),
                        Vec3::new(len, a.width, 0.001),
                        ObjectKind::Floor,
                    )
                    .with_albedo(0.5)
                    .with_texture(Texture::Speckle {
                        scale: 0.05,
                        amplitude: 0.2,
                    }),
                );
            }
        }
        let wall_h = 3.0;
        for (c, s) in [
            (
                Vec3::new(fx / 2.0, -0.05, wall_h / 2.0),
                Vec3::new(fx + 0.2, 0.1, wall_h),
            ),
            (
                Vec3::new(fx / 2.0, fy + 0.05, wall_h / 2.0),
                Vec3::new(fx + 0.2, 0.1, wall_h),
            ),
            (
                Vec3::new(-0.05, fy / 2.0, wall_h / 2.0),
                Vec3::new(0.1, fy + 0.2, wall_h),
            ),
            (
                Vec3::new(fx + 0.05, fy / 2.0, wall_h / 2.0),
                Vec3::new(0.1, fy + 0.2, wall_h),
            ),
        ] {
            scene.add(Object::cuboid(c, 0.0, s, ObjectKind::Structure).with_albedo(0.7));
            footprints.push(Footprint {
                center: [c.x, c.y],
                yaw: 0.0,
                half: [s.x / 2.0, s.y / 2.0],
                what: "wall".into(),
            });
        }

        let mut add_marker = |scene: &mut Scene,
                              id: u32,
                              side: f64,
                              t_world_marker: Pose,
                              role: MarkerRole,
                              look: MarkerLook| {
            let grid = dictionary
                .marker_grid(id as usize)
                .expect("scenario validated: ID in dictionary");
            let cell = side / grid.len() as f64;
            let half = side / 2.0 + cell; // one cell of white quiet zone
            let t_world_marker = crate::hard::tilted(&t_world_marker, look.tilt, half);
            if let Some(([cx, cy], a, albedo)) = look.cover {
                let mut cover = Object::cuboid(
                    Vec3::zeros(),
                    0.0,
                    Vec3::new(a, a, 0.0005),
                    ObjectKind::Strap,
                )
                .with_albedo(albedo);
                cover.t_world_object = t_world_marker * Pose::translation(cx, cy, 0.0008);
                scene.add(cover);
            }
            let plate = Object {
                shape: crate::scene::Shape::Cuboid {
                    half: Vec3::new(half, half, PLATE / 2.0),
                },
                t_world_object: t_world_marker * Pose::translation(0.0, 0.0, -PLATE / 2.0),
                kind: ObjectKind::Marker,
                albedo: 0.85,
                texture: Texture::Marker {
                    grid: Arc::new(grid),
                    side,
                    wear: look.wear,
                },
                tof: Default::default(),
            };
            if let Some(edge) = look.shadow {
                scene
                    .shadows
                    .push(CastShadow::new(&t_world_marker, edge, SHADOW_REACH * side));
            }
            let object = scene.add(plate);
            markers.push(MarkerTruth {
                id,
                side,
                t_world_marker,
                role,
                object,
            });
            markers.len() - 1
        };

        // Racks.
        let mut racks = Vec::new();
        let mut containers = Vec::new();
        for (ri, r) in scenario.racks.iter().enumerate() {
            let r = r.get_ref();
            let yaw = r.yaw_deg.to_radians();
            let t_wr = yaw_pose(r.position[0], r.position[1], 0.0, yaw);
            let inner = r.columns as f64 * r.location_width;
            let width = inner + 2.0 * POST;
            let top = *r.board_heights.last().expect("validated: two boards");
            let add_local =
                |scene: &mut Scene, c: Vec3, size: Vec3, kind: ObjectKind, albedo: f64| {
                    let mut o = Object::cuboid(Vec3::zeros(), 0.0, size, kind).with_albedo(albedo);
                    o.t_world_object = t_wr * Pose::translation(c.x, c.y, c.z);
                    scene.add(o)
                };
            for (px, py) in [(-1.0, 0.0), (1.0, 0.0), (-1.0, 1.0), (1.0, 1.0)] {
                let x = px * (width / 2.0 - POST / 2.0);
                let y = if py == 0.0 {
                    POST / 2.0
                } else {
                    r.depth - POST / 2.0
                };
                add_local(
                    &mut scene,
                    Vec3::new(x, y, (top + 0.05) / 2.0),
                    Vec3::new(POST, POST, top + 0.05),
                    ObjectKind::Structure,
                    0.35,
                );
            }
            add_local(
                &mut scene,
                Vec3::new(0.0, r.depth + 0.01, (top + 0.05) / 2.0),
                Vec3::new(width, 0.02, top + 0.05),
                ObjectKind::Structure,
                0.3,
            );
            for &hb in &r.board_heights {
                add_local(
                    &mut scene,
                    Vec3::new(0.0, r.depth / 2.0, hb - BOARD_THICKNESS / 2.0),
                    Vec3::new(inner, r.depth, BOARD_THICKNESS),
                    ObjectKind::ShelfBoard,
                    0.55,
                );
                add_local(
                    &mut scene,
                    Vec3::new(
                        0.0,
                        -STRIP_THICK / 2.0,
                        hb + (STRIP_ABOVE - STRIP_BELOW) / 2.0,
                    ),
                    Vec3::new(inner, STRIP_THICK, STRIP_ABOVE + STRIP_BELOW),
                    ObjectKind::ShelfFront,
                    0.6,
                );
            }
            // Kick plate below the first board carries the rack marker.
            let kick_top = r.board_heights[0] - STRIP_BELOW;
            add_local(
                &mut scene,
                Vec3::new(0.0, -STRIP_THICK / 2.0, (0.05 + kick_top) / 2.0),
                Vec3::new(inner, STRIP_THICK, kick_top - 0.05),
                ObjectKind::Structure,
                0.6,
            );
            let wear = uni(rz.marker_wear[0], rz.marker_wear[1]);
            let rack_look = look(&mut hard, wear, r.marker_size, false);
            let rack_marker = add_marker(
                &mut scene,
                r.marker_id,
                r.marker_size,
                front_marker_pose(&t_wr, 0.0, -STRIP_THICK - PLATE, (0.05 + kick_top) / 2.0),
                MarkerRole::Rack { rack: ri },
                rack_look,
            );
            footprints.push(Footprint {
                center: {
                    let c = t_wr * nalgebra::Point3::new(0.0, r.depth / 2.0, 0.0);
                    [c.x, c.y]
                },
                yaw,
                half: [width / 2.0, r.depth / 2.0 + STRIP_THICK],
                what: format!("rack {}", r.id),
            });
            let rows = r.board_heights.len() - 1;
            let mut locations = Vec::new();
            for row in 1..=rows {
                let hb = r.board_heights[row - 1];
                for column in 1..=r.columns {
                    let x = layout::location_x(r.columns, r.location_width, column);
                    let id =
                        r.first_location_marker_id + ((row - 1) * r.columns + column - 1) as u32;
                    let wear = uni(rz.marker_wear[0], rz.marker_wear[1]);
                    let location_look = look(&mut hard, wear, r.location_marker_size, true);
                    let m = add_marker(
                        &mut scene,
                        id,
                        r.location_marker_size,
                        front_marker_pose(
                            &t_wr,
                            x,
                            -STRIP_THICK - PLATE,
                            hb - STRIP_BELOW / 2.0 + 0.006,
                        ),
                        MarkerRole::Location {
                            rack: ri,
                            row,
                            column,
                        },
                        location_look,
                    );
                    locations.push(Location {
                        row,
                        column,
                        marker: m,
                        board_height: hb,
                        front_center: (t_wr * nalgebra::Point3::new(x, 0.0, hb)).coords,
                    });
                }
            }
            for c in &r.containers {
                let c = c.get_ref();
                let [w, d, h] = c.size;
                let hb = r.board_heights[c.row - 1];
                let x = layout::location_x(r.columns, r.location_width, c.column);
                let slack = ((r.location_width - w) / 2.0 - 0.01).max(0.0);
                let mut dx = uni(-rz.container_offset, rz.container_offset).clamp(-slack, slack);
                let mut cyaw = uni(-rz.container_yaw_deg, rz.container_yaw_deg).to_radians();
                let mut y_front = (0.04
                    + uni(-rz.container_depth_offset, rz.container_depth_offset))
                .clamp(0.012, (r.depth - d - 0.01).max(0.012));
                let mut albedo = uni(0.35, 0.85);
                let mut tof = Default::default();
                let mut stuck = Vec::new();
                if let Some(hd) = hard.as_mut() {
                    let p = hd.placement(r.location_width, w, d, r.depth);
                    (dx, cyaw, y_front) = (p.dx, p.yaw, p.y_front);
                    (albedo, tof) = hd.container_surface(albedo);
                    stuck = hd.attachments(Vec3::new(w, d, h));
                }
                let front = Vec3::new(x + dx, y_front, hb);
                let centre_local = front
                    + UnitQuaternion::from_axis_angle(&Vec3::z_axis(), cyaw)
                        * Vec3::new(0.0, d / 2.0, h / 2.0);
                let centre = t_wr * nalgebra::Point3::from(centre_local);
                let obj = Object::cuboid(
                    centre.coords,
                    yaw + cyaw,
                    Vec3::new(w, d, h),
                    ObjectKind::Container,
                )
                .with_albedo(albedo)
                .with_tof(tof)
                .with_texture(Texture::Speckle {
                    scale: 0.03,
                    amplitude: 0.08,
                });
                let t_world_container = obj.t_world_object;
                let object = scene.add(obj);
                let attachments = stuck
                    .into_iter()
                    .map(|mut o| {
                        let t_container_part = o.t_world_object;
                        o.t_world_object = t_world_container * t_container_part;
                        (scene.add(o), t_container_part)
                    })
                    .collect();
                containers.push(Container {
                    label: c.label.clone(),
                    size: Vec3::new(w, d, h),
                    object,
                    home: (ri, c.row, c.column),
                    state: ContainerState::OnShelf,
                    attachments,
                });
            }
            racks.push(Rack {
                id: r.id.clone(),
                t_world_rack: t_wr,
                marker: rack_marker,
                locations,
                columns: r.columns,
            });
        }

        // Trolley.
        let t = scenario.trolley.get_ref();
        let tyaw = t.yaw_deg.to_radians();
        let t_wt = yaw_pose(t.position[0], t.position[1], 0.0, tyaw);
        let [tw, td] = t.size;
        let add_t = |scene: &mut Scene, c: Vec3, size: Vec3, albedo: f64| {
            let mut o =
                Object::cuboid(Vec3::zeros(), 0.0, size, ObjectKind::Trolley).with_albedo(albedo);
            o.t_world_object = t_wt * Pose::translation(c.x, c.y, c.z);
            scene.add(o)
        };
        add_t(
            &mut scene,
            Vec3::new(0.0, td / 2.0, t.top_height - 0.015),
            Vec3::new(tw, td, 0.03),
            0.5,
        );
        add_t(
            &mut scene,
            Vec3::new(0.0, td / 2.0, 0.16),
            Vec3::new(tw, td, 0.02),
            0.45,
        );
        let panel_bottom = 0.18;
        let panel_top = t.top_height - 0.03;
        add_t(
            &mut scene,
            Vec3::new(0.0, 0.005, (panel_bottom + panel_top) / 2.0),
            Vec3::new(tw - 0.06, 0.01, panel_top - panel_bottom),
            0.6,
        );
        for (sx, sy) in [(-1.0, 0.0), (1.0, 0.0), (-1.0, 1.0), (1.0, 1.0)] {
            let (x, y) = (sx * (tw / 2.0 - 0.02), 0.02 + sy * (td - 0.04));
            add_t(
                &mut scene,
                Vec3::new(x, y, (0.1 + t.top_height) / 2.0),
                Vec3::new(0.03, 0.03, t.top_height - 0.1),
                0.3,
            );
            let mut wheel =
                Object::upright_cylinder(Vec3::zeros(), 0.05, 0.03, ObjectKind::Trolley)
                    .with_albedo(0.1);
            wheel.t_world_object = t_wt
                * Pose::from_parts(
                    Translation3::new(x, y, 0.05),
                    UnitQuaternion::from_axis_angle(&Vec3::y_axis(), std::f64::consts::FRAC_PI_2),
                );
            scene.add(wheel);
        }
        let tmarker = add_marker(
            &mut scene,
            t.marker_id,
            t.marker_size,
            front_marker_pose(&t_wt, 0.0, -PLATE, (panel_bottom + panel_top) / 2.0),
            MarkerRole::Trolley,
            {
                let wear = uni(rz.marker_wear[0], rz.marker_wear[1]);
                look(&mut hard, wear, t.marker_size, false)
            },
        );
        let mut slots = Vec::new();
        for row in 1..=t.rows {
            for column in 1..=t.columns {
                let [x, y] = layout::slot_xy(t.rows, t.columns, t.slot_pitch, td, row, column);
                slots.push(Slot {
                    row,
                    column,
                    t_world_slot: t_wt * Pose::translation(x, y, t.top_height),
                });
            }
        }
        footprints.push(Footprint {
            center: {
                let c = t_wt * nalgebra::Point3::new(0.0, td / 2.0, 0.0);
                [c.x, c.y]
            },
            yaw: tyaw,
            half: [tw / 2.0, td / 2.0],
            what: format!("trolley {}", t.id),
        });
        let trolley = Trolley {
            id: t.id.clone(),
            t_world_trolley: t_wt,
            marker: tmarker,
            top_height: t.top_height,
            slots,
            columns: t.columns,
            t_world_reject_slot: t
                .reject_slot
                .map(|[x, y]| t_wt * Pose::translation(x, y, t.top_height)),
        };

        for o in &scenario.obstacles {
            let o = o.get_ref();
            let c = Vec3::new(o.position[0], o.position[1], o.size[2] / 2.0);
            let yaw = o.yaw_deg.to_radians();
            scene.add(
                Object::cuboid(c, yaw, Vec3::from(o.size), ObjectKind::Obstacle).with_albedo(0.45),
            );
            footprints.push(Footprint {
                center: o.position,
                yaw,
                half: [o.size[0] / 2.0, o.size[1] / 2.0],
                what: "obstacle".into(),
            });
        }

        // People: dynamic, posed by `set_time`.
        let mut people = Vec::new();
        for p in &scenario.people {
            let p = p.get_ref();
            let cloth = uni(0.15, 0.6);
            let trousers = uni(0.1, 0.4);
            let parts = person_parts(&mut scene, cloth, trousers, p.crouching);
            people.push(Person {
                path: p.path.clone(),
                speed: p.speed,
                start_s: p.start_s,
                end_s: p.end_s.unwrap_or(f64::INFINITY),
                delay: 0.0,
                parts,
            });
        }

        let mut gain = uni(rz.lighting_gain[0], rz.lighting_gain[1]);
        if let Some(h) = hard.as_mut() {
            gain = h.lighting_gain();
        }
        let lighting = Lighting {
            gain,
            pattern_offset: Vec3::new(uni(0.0, 100.0), uni(0.0, 100.0), uni(0.0, 100.0)),
            ..Lighting::default()
        };
        scene.build_index();
        let mut world = World {
            scenario: scenario.clone(),
            seed,
            scene,
            dictionary,
            racks,
            trolley,
            containers,
            markers,
            people,
            lighting,
            footprints,
            time: 0.0,
            robot_base: None,
        };
        world.set_time(0.0);
        world
    }

    /// Adds a person who stands at (x, y) facing `heading` from `from` to `to`
    /// seconds (fault tests: someone in the robot's way).
    pub fn add_standing_person(&mut self, x: f64, y: f64, from: f64, to: f64) {
        let parts = person_parts(&mut self.scene, 0.3, 0.2, false);
        self.people.push(Person {
            path: vec![[x, y], [x + 1e-3, y]],
            speed: 1e-6,
            start_s: from,
            end_s: to,
            delay: 0.0,
            parts,
        });
        self.set_time(self.time);
    }

    /// Moves container `c` (and what is stuck on it) to `t_world_container`.
    pub fn set_container_pose(&mut self, c: usize, t_world_container: Pose) {
        let container = &self.containers[c];
        self.scene.set_pose(container.object, t_world_container);
        for &(i, t_container_part) in &container.attachments {
            self.scene.set_pose(i, t_world_container * t_container_part);
        }
    }

    /// The hard tier's settings when this world is of the hard tier.
    pub fn hard(&self) -> Option<&crate::scenario::HardWorld> {
        let rz = &self.scenario.randomize;
        (rz.tier == crate::scenario::Tier::Hard).then_some(&rz.hard)
    }

    /// Moves the people to where they are at time `t` (seconds). A person
    /// who would arrive (appear in the warehouse) within the robot's reach
    /// ([`World::robot_base`]) waits outside until the base has moved: their
    /// arrival is held for the time since the last call, and so is
    /// everything after it. Once arrived, people keep to their paths.
    pub fn set_time(&mut self, t: f64) {
        let last = std::mem::replace(&mut self.time, t);
        for p in &mut self.people {
            // Only an arrival that falls in this step is held (walks are not).
            let arrival = p.start_s + p.delay;
            if !(last < arrival && arrival <= t) {
                continue;
            }
            if let (Some(base), Some((x, y, _))) = (&self.robot_base, p.pose_at(t)) {
                let (dx, dy) = (x - base.center[0], y - base.center[1]);
                if dx.hypot(dy) < base.half[0].hypot(base.half[1]) + PERSON_KEEP_CLEAR {
                    // The arrival moves past `t`, into a later step.
                    p.delay += t - last;
                }
            }
        }
        for p in &self.people {
            let base = match p.pose_at(t) {
                Some((x, y, heading)) => yaw_pose(x, y, 0.0, heading),
                None => Pose::translation(-100.0, -100.0, -100.0), // not in the warehouse yet
            };
            for (i, off) in &p.parts {
                self.scene.set_pose(*i, base * off);
            }
        }
    }

    /// Ground truth for the safety layer: the horizontal distance from
    /// (x, y) to the nearest part of anyone present now (to each body part's
    /// box, as the cameras' nearest points of a person would be), metres.
    pub fn nearest_person_distance(&self, x: f64, y: f64) -> Option<f64> {
        self.people
            .iter()
            .filter(|p| p.pose_at(self.time).is_some())
            .flat_map(|p| p.parts.iter())
            .map(|(i, _)| {
                let b = self.scene.objects[*i].aabb();
                let dx = (b.min.x - x).max(x - b.max.x).max(0.0);
                let dy = (b.min.y - y).max(y - b.max.y).max(0.0);
                dx.hypot(dy)
            })
            .min_by(f64::total_cmp)
    }

    /// Positions (x, y) of the people present at the current time.
    pub fn people_positions(&self) -> Vec<[f64; 2]> {
        self.people
            .iter()
            .filter_map(|p| p.pose_at(self.time).map(|(x, y, _)| [x, y]))
            .collect()
    }

    /// Current pose of a container's box centre.
    pub fn t_world_container(&self, c: usize) -> Pose {
        self.scene.objects[self.containers[c].object].t_world_object
    }

    /// The container's grasp frame: middle of the front top edge (the lip),
    /// x along the edge to the right, y down, z into the container.
    pub fn t_world_grasp(&self, c: usize) -> Pose {
        let t = self.t_world_container(c);
        let s = self.containers[c].size;
        t * pose_from_axes(
            Vec3::x(),
            -Vec3::z(),
            Vec3::y(),
            Vec3::new(0.0, -s.y / 2.0, s.z / 2.0),
        )
    }

    /// Index of the container labelled `label`.
    pub fn container_by_label(&self, label: &str) -> Option<usize> {
        self.containers.iter().position(|c| c.label == label)
    }

    /// Index of the rack with ID `id`.
    pub fn rack_by_id(&self, id: &str) -> Option<usize> {
        self.racks.iter().position(|r| r.id == id)
    }

    /// Index of the container whose home is (rack, row, column), if any.
    pub fn container_at_home(&self, rack: usize, row: usize, column: usize) -> Option<usize> {
        self.containers
            .iter()
            .position(|c| c.home == (rack, row, column))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hard_scenario(h: crate::scenario::HardWorld) -> Scenario {
        let mut s = Scenario::default_scenario();
        s.randomize.tier = crate::scenario::Tier::Hard;
        s.randomize.hard = h;
        // Wide containers, so neighbours come close.
        for c in s.racks[0].get_mut().containers.iter_mut() {
            c.get_mut().size[0] = 0.34;
        }
        s
    }

    #[test]
    fn hard_containers_come_within_the_gap_but_never_overlap() {
        let h = crate::scenario::HardWorld::default();
        let mut closest = f64::INFINITY;
        for seed in 0..40 {
            let w = World::new(&hard_scenario(h.clone()), seed);
            let t_rack_world = w.racks[0].t_world_rack.inverse();
            // Extent along the rack's x of each container's footprint, per row.
            let mut rows: std::collections::BTreeMap<usize, Vec<(f64, f64)>> = Default::default();
            for (i, c) in w.containers.iter().enumerate() {
                let t = t_rack_world * w.t_world_container(i);
                let xs: Vec<f64> = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
                    .iter()
                    .map(|(sx, sy)| {
                        (t * nalgebra::Point3::new(sx * c.size.x / 2.0, sy * c.size.y / 2.0, 0.0)).x
                    })
                    .collect();
                let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                rows.entry(c.home.1).or_default().push((lo, hi));
            }
            for mut row in rows.into_values() {
                row.sort_by(|a, b| a.0.total_cmp(&b.0));
                for p in row.windows(2) {
                    let gap = p[1].0 - p[0].1;
                    assert!(
                        gap >= h.min_gap - 1e-9,
                        "seed {seed}: gap {:.1} mm",
                        gap * 1e3
                    );
                    closest = closest.min(gap);
                }
            }
        }
        assert!(
            closest < 0.015,
            "the closest pair is {:.1} mm apart",
            closest * 1e3
        );
    }

    #[test]
    fn hard_worlds_have_their_effects_and_each_switches_off() {
        let (mut stuck, mut special, mut shadows) = (0, 0, 0);
        for seed in 0..10 {
            let w = World::new(&hard_scenario(Default::default()), seed);
            stuck += w
                .containers
                .iter()
                .map(|c| c.attachments.len())
                .sum::<usize>();
            special += w
                .scene
                .objects
                .iter()
                .filter(|o| o.tof != Default::default())
                .count();
            shadows += w.scene.shadows.len();
        }
        assert!(
            stuck > 0 && special > 0 && shadows > 0,
            "{stuck} {special} {shadows}"
        );
        let off = crate::hard::tests::surfaces_and_markers_off();
        let nominal = World::new(&Scenario::default_scenario(), 3);
        for w in [World::new(&hard_scenario(off), 3), nominal.clone()] {
            assert!(w.containers.iter().all(|c| c.attachments.is_empty()));
            assert!(w.scene.objects.iter().all(|o| o.tof == Default::default()));
            assert!(w.scene.shadows.is_empty());
            // No covers either: only the nominal objects.
            assert_eq!(w.scene.objects.len(), nominal.scene.objects.len());
        }
        assert!(nominal.hard().is_none());
    }

    #[test]
    fn what_is_stuck_on_a_container_moves_with_it() {
        let h = crate::scenario::HardWorld {
            label_share: 1.0,
            strap_share: 1.0,
            ..Default::default()
        };
        let mut w = World::new(&hard_scenario(h), 2);
        let c = 0;
        assert_eq!(w.containers[c].attachments.len(), 3);
        let before: Vec<Pose> = w.containers[c]
            .attachments
            .iter()
            .map(|(i, _)| w.t_world_container(c).inverse() * w.scene.objects[*i].t_world_object)
            .collect();
        let moved = Pose::translation(1.0, -0.5, 0.9) * w.t_world_container(c);
        w.set_container_pose(c, moved);
        for ((i, _), b) in w.containers[c].attachments.iter().zip(before) {
            let rel = moved.inverse() * w.scene.objects[*i].t_world_object;
            assert!((rel.translation.vector - b.translation.vector).norm() < 1e-12);
        }
    }

    #[test]
    fn default_world_has_the_study_setup() {
        let w = World::new(&Scenario::default_scenario(), 1);
        assert_eq!(w.racks.len(), 1);
        assert_eq!(w.racks[0].locations.len(), 6);
        assert_eq!(w.containers.len(), 6);
        assert_eq!(w.trolley.slots.len(), 6);
        assert_eq!(w.markers.len(), 8);
        // Containers stand on their boards, above their location marker.
        for (i, c) in w.containers.iter().enumerate() {
            let (r, row, col) = c.home;
            let loc = w.racks[r].location(row, col).unwrap();
            let t = w.t_world_container(i);
            assert!((t.translation.z - c.size.z / 2.0 - loc.board_height).abs() < 1e-9);
            let m = &w.markers[loc.marker];
            assert!((t.translation.x - m.t_world_marker.translation.x).abs() < 0.03);
            let g = w.t_world_grasp(i);
            assert!((g.translation.z - loc.board_height - c.size.z).abs() < 1e-9);
            // Grasp z points into the rack (world +y for the default rack).
            assert!((g.rotation * Vec3::z()).y > 0.99);
        }
    }

    #[test]
    fn a_person_does_not_arrive_within_the_robots_reach_but_waits_until_it_has_gone() {
        let mut w = World::new(&Scenario::default_scenario(), 1);
        w.people.clear();
        let (x, y) = (3.0, 1.0);
        w.add_standing_person(x, y, 10.0, 20.0);
        let base = |cx: f64| Footprint {
            center: [cx, y],
            yaw: 0.0,
            half: [0.55, 0.25],
            what: String::new(),
        };
        // The base's nose 0.05 m from the person: they would stand in its body.
        w.robot_base = Some(base(x - 0.6));
        let mut t = 9.0;
        while t < 15.0 - 1e-9 {
            t += 0.05;
            w.set_time(t);
            assert!(
                w.people_positions().is_empty(),
                "arrived at {t} s inside the robot's reach"
            );
        }
        // Corners' circle 0.60 m + 0.33 m: at 0.95 m from its centre they may come.
        w.robot_base = Some(base(x - 0.95));
        w.set_time(t + 0.05);
        assert_eq!(
            w.people_positions().len(),
            1,
            "the base has gone: they arrive"
        );
        let held = w.people[0].delay;
        assert!((held - 5.05).abs() < 1e-6, "held {held} s");
        // They stay their 10 s, and once there the robot does not move them.
        w.robot_base = Some(base(x - 0.6));
        w.set_time(t + 0.05 + 9.9);
        assert_eq!(w.people_positions().len(), 1);
        w.set_time(t + 0.05 + 10.1);
        assert!(w.people_positions().is_empty());
    }

    #[test]
    fn people_walk_back_and_forth() {
        let mut w = World::new(&Scenario::default_scenario(), 1);
        assert!(w.people_positions().is_empty(), "nobody before start_s");
        w.set_time(21.0);
        let p = w.people_positions()[0];
        assert!((p[0] - (7.5 - 1.2)).abs() < 1e-9 && (p[1] - 0.9).abs() < 1e-9);
        // The person is hit by a ray through their torso.
        let hit = w
            .scene
            .cast(&Vec3::new(p[0], 0.2, 1.1), &Vec3::new(0.0, 1.0, 0.0))
            .unwrap();
        assert_eq!(w.scene.objects[hit.object].kind, ObjectKind::Person);
    }
}
