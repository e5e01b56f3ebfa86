//! A Spot-like mobile manipulator in the simulated warehouse: a base moving
//! in the plane with velocity and acceleration limits, collision checks and
//! drifting odometry; an arm whose hand must stay inside a reach envelope;
//! a parallel gripper with force feedback and a grasp model for container
//! lips; the body and hand cameras.
//!
//! Frames: base `B` on the floor below the body centre, x forward, y left,
//! z up; hand `H` at the tool centre point between the jaw tips, x out of
//! the gripper, y left, z up (Spot's conventions).

use crate::arm::{self, GripperPart};
use crate::camera::{DepthCamera, DepthFrame};
use crate::grey::{GreyBuffers, GreyCamera, GreyFrame, GreyLook};
use crate::scene::{Object, ObjectKind, Shape, Texture};
use crate::stereo::{StereoCamera, StereoCast, StereoNoise};
use crate::world::{ContainerState, World};
use kitpick_geometry::{pose_from_axes, Footprint, PinholeIntrinsics, Pose, Vec3};
use nalgebra::{Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Limits and tolerances of the robot model.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    /// Largest base speed, m/s.
    pub max_speed: f64,
    /// Largest base yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Base acceleration limit, m/s².
    pub max_accel: f64,
    /// Base yaw acceleration limit, rad/s².
    pub max_yaw_accel: f64,
    /// Odometry position noise per metre travelled (σ, fraction).
    pub odom_noise: f64,
    /// Odometry heading noise per metre travelled (σ, radians).
    pub odom_yaw_noise: f64,
    /// Half length and width of the base footprint, metres.
    pub footprint_half: [f64; 2],
    /// Arm shoulder in the base frame.
    pub shoulder: Vec3,
    /// Reach envelope: hand distance from the shoulder, metres.
    pub reach: (f64, f64),
    /// Lowest hand height above the floor, metres.
    pub min_hand_height: f64,
    /// Hand speed along linear paths, m/s.
    pub hand_speed: f64,
    /// Widest gripper opening, metres.
    pub max_opening: f64,
    /// Largest gripper force, newtons.
    pub max_force: f64,
    /// Grasp tolerance of a container lip.
    pub grasp: GraspTolerance,
}

/// How far the hand may be from a lip's grasp frame for the grasp to hold.
#[derive(Debug, Clone, Copy)]
pub struct GraspTolerance {
    /// Lateral offset along the lip, as a fraction of the container width.
    pub lateral_fraction: f64,
    /// Vertical offset, metres (the lip must sit between the jaw tips).
    pub vertical: f64,
    /// Offset along the approach direction, metres.
    pub depth: f64,
    /// Angle between the hand and the grasp frame, radians.
    pub angle: f64,
    /// Beyond the tolerance but within this factor of it the jaws catch the
    /// lip but it slips out when the container is lifted.
    pub slip_factor: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            max_speed: 1.0,
            max_yaw_rate: 1.0,
            max_accel: 1.0,
            max_yaw_accel: 2.0,
            odom_noise: 0.01,
            odom_yaw_noise: 0.004,
            footprint_half: [0.55, 0.25],
            shoulder: Vec3::new(0.29, 0.0, 0.72),
            reach: (0.2, 0.95),
            min_hand_height: 0.05,
            hand_speed: 0.5,
            max_opening: 0.09,
            max_force: 130.0,
            grasp: GraspTolerance {
                lateral_fraction: 0.3,
                vertical: 0.008,
                depth: 0.012,
                angle: 5f64.to_radians(),
                slip_factor: 1.6,
            },
        }
    }
}

/// Kind of camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraKind {
    /// Greyscale image.
    Grey,
    /// Stereo depth (body cameras).
    StereoDepth,
    /// Time-of-flight depth (hand).
    TofDepth,
}

/// A camera on the robot.
#[derive(Debug, Clone)]
pub struct CameraMount {
    /// Name, e.g. `frontleft_grey`, `hand_depth`.
    pub name: &'static str,
    /// What it produces.
    pub kind: CameraKind,
    /// Whether it rides on the hand (else on the body).
    pub on_hand: bool,
    /// Optical frame in the base frame (body) or hand frame (hand).
    pub t_parent_camera: Pose,
    /// Intrinsics.
    pub intrinsics: PinholeIntrinsics,
}

/// Optical frame at `p` looking along heading `yaw` (left positive) pitched down by `pitch`.
pub fn look_pose(p: Vec3, yaw: f64, pitch: f64) -> Pose {
    let fwd = Vec3::new(
        pitch.cos() * yaw.cos(),
        pitch.cos() * yaw.sin(),
        -pitch.sin(),
    );
    let right = Vec3::new(yaw.sin(), -yaw.cos(), 0.0);
    let down = fwd.cross(&right);
    pose_from_axes(right, down, fwd, p)
}

/// Spot's camera set: five body cameras (greyscale 640 × 480 and stereo
/// depth 424 × 240 each) and the hand's greyscale and ToF cameras.
pub fn spot_cameras() -> Vec<CameraMount> {
    let grey = |hfov: f64| {
        let vfov = 2.0 * ((hfov / 2.0).tan() * 480.0 / 640.0).atan();
        PinholeIntrinsics::from_fov(640, 480, hfov, vfov)
    };
    let depth = {
        let hfov = 86f64.to_radians();
        let vfov = 2.0 * ((hfov / 2.0).tan() * 240.0 / 424.0).atan();
        PinholeIntrinsics::from_fov(424, 240, hfov, vfov)
    };
    let d = f64::to_radians;
    let body = [
        ("frontleft", Vec3::new(0.42, 0.04, 0.52), d(25.0), d(20.0)),
        (
            "frontright",
            Vec3::new(0.42, -0.04, 0.52),
            d(-25.0),
            d(20.0),
        ),
        ("left", Vec3::new(-0.15, 0.11, 0.48), d(90.0), d(15.0)),
        ("right", Vec3::new(-0.15, -0.11, 0.48), d(-90.0), d(15.0)),
        ("back", Vec3::new(-0.43, 0.0, 0.5), d(180.0), d(15.0)),
    ];
    let names_grey = [
        "frontleft_grey",
        "frontright_grey",
        "left_grey",
        "right_grey",
        "back_grey",
    ];
    let names_depth = [
        "frontleft_depth",
        "frontright_depth",
        "left_depth",
        "right_depth",
        "back_depth",
    ];
    let mut out = Vec::new();
    for (i, (_, p, yaw, pitch)) in body.iter().enumerate() {
        let pose = look_pose(*p, *yaw, *pitch);
        out.push(CameraMount {
            name: names_grey[i],
            kind: CameraKind::Grey,
            on_hand: false,
            t_parent_camera: pose,
            intrinsics: grey(d(100.0)),
        });
        out.push(CameraMount {
            name: names_depth[i],
            kind: CameraKind::StereoDepth,
            on_hand: false,
            t_parent_camera: pose,
            intrinsics: depth,
        });
    }
    // Hand cameras sit just behind and above the jaws, looking along hand x.
    let t_hand_camera = look_pose(Vec3::new(-0.02, 0.0, 0.025), 0.0, 0.0);
    out.push(CameraMount {
        name: "hand_grey",
        kind: CameraKind::Grey,
        on_hand: true,
        t_parent_camera: t_hand_camera,
        intrinsics: grey(d(60.0)),
    });
    out.push(CameraMount {
        name: "hand_depth",
        kind: CameraKind::TofDepth,
        on_hand: true,
        t_parent_camera: t_hand_camera,
        intrinsics: PinholeIntrinsics::from_fov(224, 171, d(56.0), d(44.0)),
    });
    out
}

/// Result of closing the gripper.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GripReading {
    /// Whether something is between the jaws (Spot's `is_gripper_holding_item`).
    pub holding: bool,
    /// Force the jaws press with, newtons.
    pub force: f64,
    /// Jaw opening, metres.
    pub opening: f64,
}

/// Why an arm command was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum ArmError {
    /// The pose lies outside the reach envelope.
    OutOfReach(String),
}

impl std::fmt::Display for ArmError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ArmError::OutOfReach(s) => write!(f, "hand pose out of reach: {s}"),
        }
    }
}

impl std::error::Error for ArmError {}

#[derive(Debug, Clone, Copy)]
struct Held {
    container: usize,
    t_hand_container: Pose,
    /// Hand height at closing; a slipping grasp loses the container when the hand rises.
    z_at_close: f64,
    slipping: bool,
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct SimRobot {
    /// Limits and tolerances.
    pub config: RobotConfig,
    /// Its cameras.
    pub cameras: Vec<CameraMount>,
    /// True base pose (ground truth).
    pub t_world_base: Pose,
    /// Odometry's estimate of the base pose in the odometry frame (= world at start).
    pub t_odom_base: Pose,
    vel: [f64; 3],
    cmd_vel: [f64; 3],
    /// Hand pose in the base frame.
    pub t_base_hand: Pose,
    hand_target: Option<Pose>,
    /// Jaw opening, metres.
    pub opening: f64,
    force: f64,
    held: Option<Held>,
    /// Set when the base ran into something (it stops there).
    pub collided: Option<String>,
    /// Set when the gripper or the held container ran into something (hard
    /// tier with `arm_collisions`): the hand stops at its last pose clear of
    /// it; cleared by the next hand command. A real arm would push on; here
    /// the contact only stops the motion.
    pub arm_collided: Option<String>,
    /// Scene indices of the gripper's parts in the order of
    /// [`GripperPart::ALL`] (hard tier with `self_occlusion`; empty otherwise).
    pub gripper_objects: Vec<usize>,
    /// Makes the next grasp slip (fault injection).
    pub inject_slip: bool,
    rng: ChaCha8Rng,
    frame_counter: u64,
    /// The last stereo cast of each body camera at each decimation, reused
    /// while nothing it sees moves.
    stereo_casts: std::collections::HashMap<(String, u32), Option<StereoCast>>,
    /// Working buffers of the greyscale renders.
    grey_buffers: GreyBuffers,
}

pub use kitpick_geometry::yaw_of;
pub use kitpick_robot::stow_pose;

fn planar(x: f64, y: f64, yaw: f64) -> Pose {
    kitpick_geometry::Pose2::new(x, y, yaw).to_pose()
}

impl SimRobot {
    /// A robot standing at (x, y, yaw) with the arm stowed and the gripper open; `seed` fixes odometry noise.
    pub fn new(x: f64, y: f64, yaw: f64, seed: u64) -> Self {
        let config = RobotConfig::default();
        Self {
            opening: config.max_opening,
            config,
            cameras: spot_cameras(),
            t_world_base: planar(x, y, yaw),
            t_odom_base: planar(x, y, yaw),
            vel: [0.0; 3],
            cmd_vel: [0.0; 3],
            t_base_hand: stow_pose(),
            hand_target: None,
            force: 0.0,
            held: None,
            collided: None,
            arm_collided: None,
            gripper_objects: Vec::new(),
            inject_slip: false,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0D0F_00D0),
            frame_counter: 0,
            stereo_casts: Default::default(),
            grey_buffers: GreyBuffers::default(),
        }
    }

    /// Commands a base velocity (vx, vy in the base frame, m/s; yaw rate, rad/s), clamped to the limits.
    pub fn command_velocity(&mut self, vx: f64, vy: f64, wz: f64) {
        let c = &self.config;
        let s = vx.hypot(vy);
        let k = if s > c.max_speed {
            c.max_speed / s
        } else {
            1.0
        };
        self.cmd_vel = [vx * k, vy * k, wz.clamp(-c.max_yaw_rate, c.max_yaw_rate)];
    }

    /// Whether the robot is commanded to move: a base velocity other than
    /// zero, or a hand target not yet reached (braking after a stop is not).
    pub fn commanded(&self) -> bool {
        self.cmd_vel.iter().any(|&v| v != 0.0) || self.hand_target.is_some()
    }

    /// Current base velocity (vx, vy, wz) in the base frame.
    pub fn velocity(&self) -> [f64; 3] {
        self.vel
    }

    /// Stops the base at once (the velocity command becomes zero; the base brakes at its limit).
    pub fn stop(&mut self) {
        self.cmd_vel = [0.0; 3];
        self.hand_target = None;
    }

    /// Stops the hand where it is (the base keeps its command).
    pub fn stop_hand(&mut self) {
        self.hand_target = None;
    }

    /// Commands the hand to move linearly to `t_base_hand`; refused outside
    /// the reach envelope. An accepted command clears an arm collision (the
    /// caller moves on from where the hand stopped).
    pub fn command_hand(&mut self, t_base_hand: Pose) -> Result<(), ArmError> {
        self.check_reach(&t_base_hand)?;
        self.hand_target = Some(t_base_hand);
        self.arm_collided = None;
        Ok(())
    }

    /// Whether a hand pose (base frame) is inside the reach envelope.
    pub fn check_reach(&self, t_base_hand: &Pose) -> Result<(), ArmError> {
        let p = t_base_hand.translation.vector;
        let d = (p - self.config.shoulder).norm();
        if d < self.config.reach.0 || d > self.config.reach.1 {
            return Err(ArmError::OutOfReach(format!(
                "{:.0} mm from the shoulder (envelope {:.0}–{:.0} mm)",
                d * 1e3,
                self.config.reach.0 * 1e3,
                self.config.reach.1 * 1e3
            )));
        }
        if p.z < self.config.min_hand_height {
            return Err(ArmError::OutOfReach(format!(
                "{:.0} mm above the floor",
                p.z * 1e3
            )));
        }
        if p.x < 0.0 && p.z < 0.8 {
            return Err(ArmError::OutOfReach(
                "behind the shoulder, inside the body".into(),
            ));
        }
        Ok(())
    }

    /// Whether the hand has reached its target.
    pub fn hand_settled(&self) -> bool {
        self.hand_target.is_none()
    }

    /// True hand pose in the world.
    pub fn t_world_hand(&self) -> Pose {
        self.t_world_base * self.t_base_hand
    }

    /// Advances the robot by `dt` seconds in `world` (people move with the world's clock).
    pub fn step(&mut self, world: &mut World, dt: f64) {
        let c = self.config.clone();
        // Base: accelerate towards the command within the limits.
        for (i, lim) in [(0, c.max_accel), (1, c.max_accel), (2, c.max_yaw_accel)] {
            let dv = (self.cmd_vel[i] - self.vel[i]).clamp(-lim * dt, lim * dt);
            self.vel[i] += dv;
        }
        let [vx, vy, wz] = self.vel;
        if vx != 0.0 || vy != 0.0 || wz != 0.0 {
            let delta = planar(vx * dt, vy * dt, wz * dt);
            let next = self.t_world_base * delta;
            if let Some(what) = self.collision(world, &next) {
                self.vel = [0.0; 3];
                self.cmd_vel = [0.0; 3];
                self.collided = Some(what);
            } else {
                self.t_world_base = next;
                // Odometry integrates the same motion with noise that grows with distance.
                let dist = (vx * dt).hypot(vy * dt);
                let n = Normal::new(0.0, 1.0).expect("unit normal");
                let ex = c.odom_noise * dist * n.sample(&mut self.rng);
                let ey = c.odom_noise * dist * n.sample(&mut self.rng);
                let eyaw = c.odom_yaw_noise * dist * n.sample(&mut self.rng);
                self.t_odom_base *= planar(vx * dt + ex, vy * dt + ey, wz * dt + eyaw);
            }
        }
        // Arm: straight-line motion towards the target at the hand speed.
        if let Some(target) = self.hand_target {
            let before = self.t_base_hand;
            let p = self.t_base_hand.translation.vector;
            let q = target.translation.vector;
            let dist = (q - p).norm();
            let step = c.hand_speed * dt;
            let ang = self.t_base_hand.rotation.angle_to(&target.rotation);
            if dist <= step && ang <= 1.5 * dt {
                self.t_base_hand = target;
                self.hand_target = None;
            } else {
                // Neither the linear nor the angular speed limit is exceeded.
                let f_lin = if dist > 1e-12 { step / dist } else { 1.0 };
                let f_ang = if ang > 1e-12 { 1.5 * dt / ang } else { 1.0 };
                let f = f_lin.min(f_ang).min(1.0);
                let rot = self.t_base_hand.rotation.slerp(&target.rotation, f);
                self.t_base_hand = Pose::from_parts(Translation3::from(p + (q - p) * f), rot);
            }
            if let Some(what) = self.arm_collision(world, &before) {
                // Stopped at the last pose clear of it.
                self.t_base_hand = before;
                self.hand_target = None;
                self.arm_collided = Some(what);
            }
        }
        let b = self.t_world_base.translation.vector;
        world.robot_base = Some(Footprint {
            center: [b.x, b.y],
            yaw: yaw_of(&self.t_world_base),
            half: c.footprint_half,
            what: String::new(),
        });
        world.set_time(world.time + dt);
        self.carry(world);
        self.sync_gripper(world);
    }

    /// Whether the hard tier checks the arm for collisions in `world`.
    fn arm_collisions_on(world: &World) -> bool {
        world.hard().is_some_and(|h| h.arm_collisions)
    }

    /// What the gripper and the held container touch where the hand is now
    /// (whatever the world's arm-collision setting): for checks and tests.
    pub fn arm_contacts(&self, world: &World) -> Vec<arm::Contact> {
        let held = self.held.map(|h| (h.container, h.t_hand_container));
        arm::contacts(world, &self.t_world_hand(), self.opening, held)
    }

    /// A new contact of the gripper or the held container after the hand
    /// moved from `before` (base frame) to its current pose, in words.
    /// Contacts already present at `before` do not count, so the hand can
    /// always back out of a touch it started in.
    fn arm_collision(&self, world: &World, before: &Pose) -> Option<String> {
        if !Self::arm_collisions_on(world) {
            return None;
        }
        let held = self.held.map(|h| (h.container, h.t_hand_container));
        let t_world_hand = self.t_world_hand();
        let now = arm::contacts(world, &t_world_hand, self.opening, held);
        if now.is_empty() {
            return None;
        }
        let was = arm::contacts(world, &(self.t_world_base * before), self.opening, held);
        now.iter()
            .find(|c| !was.contains(c))
            .map(|c| arm::describe_contact(world, c, &t_world_hand, self.held.map(|h| h.container)))
    }

    /// Puts the gripper's parts where the hand is (hard tier with
    /// `self_occlusion`: the cameras see them); adds them to the scene, as
    /// dynamic objects, on the first call. Nothing in other worlds, so their
    /// object indices (ground-truth labels) stay as they are.
    pub fn sync_gripper(&mut self, world: &mut World) {
        if !world.hard().is_some_and(|h| h.self_occlusion) {
            return;
        }
        if self.gripper_objects.is_empty() {
            for _ in GripperPart::ALL {
                // Spot's gripper is dark grey: about a third of the light back.
                let o = Object::cuboid(Vec3::zeros(), 0.0, Vec3::repeat(0.01), ObjectKind::Robot)
                    .with_albedo(0.3);
                self.gripper_objects.push(world.scene.add_dynamic(o));
            }
        }
        let t_world_hand = self.t_world_hand();
        for (part, &i) in GripperPart::ALL.iter().zip(&self.gripper_objects) {
            let (t_hand_part, half) = arm::t_hand_part(*part, self.opening);
            world.scene.objects[i].shape = Shape::Cuboid { half };
            world.scene.set_pose(i, t_world_hand * t_hand_part);
        }
    }

    fn carry(&mut self, world: &mut World) {
        let Some(h) = self.held else { return };
        let t_world_hand = self.t_world_hand();
        if h.slipping && t_world_hand.translation.z > h.z_at_close + 0.01 {
            // The lip was caught only by the jaw tips: it slips out on the lift.
            self.held = None;
            self.drop_container(world, h.container);
            return;
        }
        world.set_container_pose(h.container, t_world_hand * h.t_hand_container);
    }

    fn collision(&self, world: &World, t_world_base: &Pose) -> Option<String> {
        let [hx, hy] = self.config.footprint_half;
        for f in &world.footprints {
            for (sx, sy) in [
                (-1.0, -1.0),
                (-1.0, 1.0),
                (1.0, -1.0),
                (1.0, 1.0),
                (0.0, 0.0),
                (1.0, 0.0),
                (-1.0, 0.0),
                (0.0, 1.0),
                (0.0, -1.0),
            ] {
                let p = t_world_base * nalgebra::Point3::new(sx * hx, sy * hy, 0.0);
                if f.distance(p.x, p.y) <= 0.0 {
                    return Some(f.what.clone());
                }
            }
        }
        None
    }

    /// Closes the jaws with `force` newtons and reports what they hold.
    pub fn close_gripper(&mut self, world: &mut World, force: f64) -> GripReading {
        let force = force.clamp(0.0, self.config.max_force);
        if let Some(h) = self.held {
            return GripReading {
                holding: true,
                force,
                opening: world.containers[h.container].size.x.min(0.004),
            };
        }
        let t_world_hand = self.t_world_hand();
        let tol = self.config.grasp;
        let mut best: Option<(usize, f64)> = None;
        for (i, c) in world.containers.iter().enumerate() {
            if c.state == ContainerState::Held {
                continue;
            }
            let g = world.t_world_grasp(i);
            // Hand expressed in the grasp frame (x along the lip, y down, z into the container).
            let e = g.inverse() * t_world_hand;
            let p = e.translation.vector;
            // Hand x should be grasp z, hand z should be grasp -y.
            let ax = e.rotation * Vec3::x();
            let az = e.rotation * Vec3::z();
            let ang = ax.angle(&Vec3::z()).max(az.angle(&-Vec3::y()));
            let score = [
                p.x.abs() / (tol.lateral_fraction * c.size.x),
                p.y.abs() / tol.vertical,
                p.z.abs() / tol.depth,
                ang / tol.angle,
            ]
            .into_iter()
            .fold(0.0, f64::max);
            if best.is_none_or(|b| score < b.1) {
                best = Some((i, score));
            }
        }
        match best {
            Some((i, score)) if score <= tol.slip_factor => {
                let slipping = score > 1.0 || std::mem::take(&mut self.inject_slip);
                let t_hand_container = t_world_hand.inverse() * world.t_world_container(i);
                self.held = Some(Held {
                    container: i,
                    t_hand_container,
                    z_at_close: t_world_hand.translation.z,
                    slipping,
                });
                world.containers[i].state = ContainerState::Held;
                self.opening = 0.004;
                self.sync_gripper(world);
                // A grip on the jaw tips builds only part of the force.
                self.force = if slipping {
                    force * self.rng.gen_range(0.3..0.6)
                } else {
                    force
                };
                GripReading {
                    holding: true,
                    force: self.force,
                    opening: self.opening,
                }
            }
            _ => {
                self.opening = 0.0;
                self.force = 0.0;
                self.sync_gripper(world);
                GripReading {
                    holding: false,
                    force: 0.0,
                    opening: 0.0,
                }
            }
        }
    }

    /// Current gripper reading.
    pub fn grip(&self) -> GripReading {
        GripReading {
            holding: self.held.is_some(),
            force: if self.held.is_some() { self.force } else { 0.0 },
            opening: self.opening,
        }
    }

    /// Index of the container in the gripper.
    pub fn held_container(&self) -> Option<usize> {
        self.held.map(|h| h.container)
    }

    /// Opens the jaws; a held container drops onto whatever is below it.
    pub fn open_gripper(&mut self, world: &mut World) {
        self.opening = self.config.max_opening;
        self.force = 0.0;
        if let Some(h) = self.held.take() {
            self.drop_container(world, h.container);
        }
        self.sync_gripper(world);
    }

    fn drop_container(&self, world: &mut World, c: usize) {
        let t = world.t_world_container(c);
        let s = world.containers[c].size;
        let yaw = yaw_of(&t);
        let centre = t.translation.vector;
        // Lowest point of the (possibly tilted) box, then straight down to the support.
        let mut lowest = f64::INFINITY;
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let p =
                        t * nalgebra::Point3::new(sx * s.x / 2.0, sy * s.y / 2.0, sz * s.z / 2.0);
                    lowest = lowest.min(p.z);
                }
            }
        }
        // From just above the lowest point (inside the box, so the box itself
        // does not count): a container resting on a board finds that board.
        let start = Vec3::new(centre.x, centre.y, lowest + 2e-3);
        let support = world
            .scene
            .cast(&start, &Vec3::new(0.0, 0.0, -1.0))
            .map(|h| start.z - h.t)
            .unwrap_or(0.0);
        let pose = Pose::from_parts(
            Translation3::new(centre.x, centre.y, support + s.z / 2.0),
            UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
        );
        world.set_container_pose(c, pose);
        world.containers[c].state = ContainerState::Released;
    }

    /// World pose of a camera's optical frame.
    pub fn t_world_camera(&self, cam: &CameraMount) -> Pose {
        if cam.on_hand {
            self.t_world_hand() * cam.t_parent_camera
        } else {
            self.t_world_base * cam.t_parent_camera
        }
    }

    /// The camera called `name`.
    pub fn camera(&self, name: &str) -> Option<&CameraMount> {
        self.cameras.iter().find(|c| c.name == name)
    }

    fn next_seed(&mut self, world: &World) -> u64 {
        self.frame_counter += 1;
        world.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ self.frame_counter.wrapping_mul(0xD1B5_4A32_D192_ED03)
    }

    /// Renders a greyscale camera.
    pub fn render_grey(&mut self, world: &World, name: &str) -> Option<GreyFrame> {
        let (gc, seed) = self.grey_camera(world, name)?;
        Some(gc.render_with(&world.scene, &world.lighting, seed, &mut self.grey_buffers))
    }

    /// Greyscale camera `name` where it is now, and the next frame's noise seed.
    fn grey_camera(&mut self, world: &World, name: &str) -> Option<(GreyCamera, u64)> {
        let cam = self.camera(name)?.clone();
        if cam.kind != CameraKind::Grey {
            return None;
        }
        let seed = self.next_seed(world);
        let gc = GreyCamera {
            intrinsics: cam.intrinsics,
            t_world_camera: self.t_world_camera(&cam),
            look: GreyLook::default(),
        };
        Some((gc, seed))
    }

    /// Renders a greyscale camera for fiducial detection: exact around every
    /// marker plate of the scene and around `also` (objects whose pixels the
    /// caller counts), coarse elsewhere ([`GreyCamera::render_around`]).
    /// Detection finds in it what it finds in [`SimRobot::render_grey`]'s
    /// frame, which takes several times as long.
    pub fn render_grey_for_markers(
        &mut self,
        world: &World,
        name: &str,
        also: &[usize],
    ) -> Option<GreyFrame> {
        let (gc, seed) = self.grey_camera(world, name)?;
        let mut objects: Vec<usize> = world
            .scene
            .objects
            .iter()
            .enumerate()
            .filter(|(_, o)| matches!(o.texture, Texture::Marker { .. }))
            .map(|(i, _)| i)
            .collect();
        objects.extend_from_slice(also);
        Some(gc.render_around(
            &world.scene,
            &world.lighting,
            seed,
            &mut self.grey_buffers,
            &objects,
        ))
    }

    /// Renders a depth camera (stereo on the body, ToF on the hand).
    pub fn render_depth(&mut self, world: &World, name: &str) -> Option<DepthFrame> {
        self.render_depth_decimated(world, name, 1)
    }

    /// Renders a depth camera at 1/`decimate` of its resolution per axis
    /// (same field of view and noise model), for cheap monitoring.
    pub fn render_depth_decimated(
        &mut self,
        world: &World,
        name: &str,
        decimate: u32,
    ) -> Option<DepthFrame> {
        let mut cam = self.camera(name)?.clone();
        let full_focal = cam.intrinsics.fx;
        if decimate > 1 {
            let f = decimate as f64;
            let k = cam.intrinsics;
            cam.intrinsics = PinholeIntrinsics {
                fx: k.fx / f,
                fy: k.fy / f,
                cx: (k.cx + 0.5) / f - 0.5,
                cy: (k.cy + 0.5) / f - 0.5,
                width: (k.width / decimate).max(1),
                height: (k.height / decimate).max(1),
            };
        }
        let seed = self.next_seed(world);
        let t = self.t_world_camera(&cam);
        match cam.kind {
            CameraKind::StereoDepth => {
                let last = self
                    .stereo_casts
                    .entry((name.to_string(), decimate))
                    .or_insert(None);
                Some(
                    StereoCamera {
                        intrinsics: cam.intrinsics,
                        t_world_camera: t,
                        noise: StereoNoise {
                            matcher_focal: Some(full_focal),
                            ..StereoNoise::default()
                        },
                    }
                    .render_reusing(&world.scene, seed, last),
                )
            }
            CameraKind::TofDepth => {
                let mut c = DepthCamera::hand_tof(t);
                c.intrinsics = cam.intrinsics;
                Some(c.render(&world.scene, seed))
            }
            CameraKind::Grey => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    fn hand_at_grasp(robot: &SimRobot, world: &World, c: usize, err: Vec3) -> Pose {
        let g = world.t_world_grasp(c);
        let t_world_hand = g * pose_from_axes(Vec3::z(), -Vec3::x(), -Vec3::y(), err);
        robot.t_world_base.inverse() * t_world_hand
    }

    fn settle(robot: &mut SimRobot, world: &mut World) {
        for _ in 0..2000 {
            if robot.hand_settled() {
                break;
            }
            robot.step(world, 0.02);
        }
    }

    #[test]
    fn grasp_within_tolerance_holds_and_carries() {
        let mut world = World::new(&Scenario::default_scenario(), 3);
        let g = world.t_world_grasp(1);
        let front = g.translation.vector - (g.rotation * Vec3::z()) * 0.75;
        let mut robot = SimRobot::new(front.x, front.y, std::f64::consts::FRAC_PI_2, 1);
        let target = hand_at_grasp(&robot, &world, 1, Vec3::new(0.01, 0.003, -0.004));
        robot.command_hand(target).unwrap();
        settle(&mut robot, &mut world);
        let r = robot.close_gripper(&mut world, 40.0);
        assert!(r.holding && (r.force - 40.0).abs() < 1e-9);
        let lift = Pose::translation(0.0, 0.0, 0.05) * target;
        robot.command_hand(lift).unwrap();
        settle(&mut robot, &mut world);
        assert!(robot.grip().holding);
        let z = world.t_world_container(1).translation.z;
        assert!(
            (z - (world.racks[0].locations[1].board_height
                + world.containers[1].size.z / 2.0
                + 0.05))
                .abs()
                < 1e-6
        );
        robot.open_gripper(&mut world);
        // Released, it falls back onto the board.
        let z = world.t_world_container(1).translation.z;
        assert!(
            (z - (world.racks[0].locations[1].board_height + world.containers[1].size.z / 2.0))
                .abs()
                < 1e-3,
            "z {z}"
        );
    }

    #[test]
    fn off_lip_grasps_miss_or_slip() {
        let mut world = World::new(&Scenario::default_scenario(), 3);
        let g = world.t_world_grasp(0);
        let front = g.translation.vector - (g.rotation * Vec3::z()) * 0.75;
        let mut robot = SimRobot::new(front.x, front.y, std::f64::consts::FRAC_PI_2, 1);
        // 3 cm too high: nothing between the jaws.
        let target = hand_at_grasp(&robot, &world, 0, Vec3::new(0.0, -0.03, 0.0));
        robot.command_hand(target).unwrap();
        settle(&mut robot, &mut world);
        assert!(!robot.close_gripper(&mut world, 40.0).holding);
        robot.open_gripper(&mut world);
        // 1.1 cm too high: caught by the tips, slips on the lift.
        let target = hand_at_grasp(&robot, &world, 0, Vec3::new(0.0, -0.011, 0.0));
        robot.command_hand(target).unwrap();
        settle(&mut robot, &mut world);
        let r = robot.close_gripper(&mut world, 40.0);
        assert!(r.holding && r.force < 40.0);
        robot
            .command_hand(Pose::translation(0.0, 0.0, 0.05) * target)
            .unwrap();
        settle(&mut robot, &mut world);
        assert!(!robot.grip().holding);
    }

    #[test]
    fn base_obeys_limits_and_stops_at_obstacles() {
        let mut world = World::new(&Scenario::default_scenario(), 3);
        let mut robot = SimRobot::new(2.5, 0.8, std::f64::consts::FRAC_PI_2, 1);
        robot.command_velocity(5.0, 0.0, 0.0);
        robot.step(&mut world, 0.1);
        assert!((robot.velocity()[0] - 0.1).abs() < 1e-12, "accel limited");
        for _ in 0..100 {
            robot.step(&mut world, 0.1);
        }
        assert!(robot.velocity()[0] <= 1.0 + 1e-12);
        // Driving north from (1.2, 0.8) runs into the rack (front at y = 3.2).
        for _ in 0..100 {
            robot.step(&mut world, 0.1);
        }
        assert!(
            robot.collided.as_deref().unwrap_or("").contains("rack"),
            "{:?}",
            robot.collided
        );
        let y = robot.t_world_base.translation.y;
        assert!(y < 3.2 - 0.5 && y > 2.4, "stopped at {y}");
        // Odometry drifted, but only a little.
        let drift =
            (robot.t_odom_base.translation.vector - robot.t_world_base.translation.vector).norm();
        assert!(drift > 0.0 && drift < 0.1, "drift {drift}");
        assert!(robot
            .command_hand(Pose::translation(1.5, 0.0, 0.5))
            .is_err());
    }
}
#[cfg(test)]
mod slip_tests {
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn an_injected_slip_then_release_leaves_the_container_where_it_stood() {
        let mut world = World::new(&Scenario::default_scenario(), 2);
        let before = world.t_world_container(0);
        let g = world.t_world_grasp(0);
        let front = g.translation.vector - (g.rotation * Vec3::z()) * 0.75;
        let mut robot = SimRobot::new(front.x, front.y, std::f64::consts::FRAC_PI_2, 1);
        let t_world_hand = g * pose_from_axes(Vec3::z(), -Vec3::x(), -Vec3::y(), Vec3::zeros());
        robot
            .command_hand(robot.t_world_base.inverse() * t_world_hand)
            .unwrap();
        for _ in 0..400 {
            robot.step(&mut world, 0.05);
        }
        robot.inject_slip = true;
        let r = robot.close_gripper(&mut world, 40.0);
        assert!(r.holding && r.force < 40.0);
        for _ in 0..10 {
            robot.step(&mut world, 0.05);
        }
        robot.open_gripper(&mut world);
        let after = world.t_world_container(0);
        let d = (after.translation.vector - before.translation.vector).norm();
        assert!(
            d < 1e-6,
            "moved {d} m: {:?} -> {:?}",
            before.translation,
            after.translation
        );
    }
}

/// The hard tier's arm: collisions of the gripper and the held container,
/// and the gripper in the cameras' view.
#[cfg(test)]
mod arm_tests {
    use super::*;
    use crate::driver::SimDriver;
    use crate::scenario::{HardWorld, Scenario, Tier};
    use kitpick_robot::{Robot, ARM_COLLISION_FAULT};

    /// The default warehouse of the hard tier with only the arm's effects chosen here.
    fn hard_world(seed: u64, arm_collisions: bool, self_occlusion: bool) -> World {
        let mut s = Scenario::default_scenario();
        s.randomize.tier = Tier::Hard;
        // No other hard effect: no labels or covers (object counts), no turned containers.
        s.randomize.hard = HardWorld {
            arm_collisions,
            self_occlusion,
            container_yaw_deg: 0.0,
            front_spread: 0.0,
            ..crate::hard::tests::surfaces_and_markers_off()
        };
        World::new(&s, seed)
    }

    /// A robot 0.85 m in front of container `c`'s lip, facing the rack
    /// (room to pull the container out 0.3 m within the reach).
    fn robot_facing(world: &World, c: usize) -> SimRobot {
        let g = world.t_world_grasp(c);
        let front = g.translation.vector - (g.rotation * Vec3::z()) * 0.85;
        SimRobot::new(front.x, front.y, std::f64::consts::FRAC_PI_2, 1)
    }

    /// The hand (base frame) at container `c`'s grasp, moved by `off` in the grasp frame.
    fn at_grasp(robot: &SimRobot, world: &World, c: usize, off: Vec3) -> Pose {
        let g = world.t_world_grasp(c) * Pose::translation(off.x, off.y, off.z);
        robot.t_world_base.inverse()
            * g
            * pose_from_axes(Vec3::z(), -Vec3::x(), -Vec3::y(), Vec3::zeros())
    }

    fn settle(robot: &mut SimRobot, world: &mut World) {
        for _ in 0..2000 {
            if robot.hand_settled() {
                break;
            }
            robot.step(world, 0.02);
        }
    }

    /// Into container `c`'s grasp by its pregrasp, 12 cm back (as the mission does).
    fn approach(robot: &mut SimRobot, world: &mut World, c: usize) -> Pose {
        for d in [-0.12, 0.0] {
            robot
                .command_hand(at_grasp(robot, world, c, Vec3::new(0.0, 0.0, d)))
                .unwrap();
            settle(robot, world);
            assert_eq!(
                robot.arm_collided, None,
                "container {c}, {d} m from the lip"
            );
        }
        at_grasp(robot, world, c, Vec3::zeros())
    }

    #[test]
    fn jaws_driven_into_the_neighbour_stop_there_and_report_it() {
        let world = hard_world(3, true, false);
        let mut d = SimDriver::new(world, 1);
        d.robot = robot_facing(&d.world, 1);
        approach(&mut d.robot, &mut d.world, 1);
        let neighbour_before = d.world.t_world_container(2);
        // A grasp of C-1002 misplaced by a location to the right, 10 cm too
        // deep: in front of C-1003 (column 3) and on into it.
        let off = |depth: f64| Vec3::new(0.36, 0.0, depth);
        let front = at_grasp(&d.robot, &d.world, 1, off(-0.12));
        Robot::command_hand(&mut d, front, 0.02).unwrap();
        d.wait(3.0);
        assert_eq!(d.state().fault, None, "in front of the containers");
        let into = at_grasp(&d.robot, &d.world, 1, off(0.10));
        Robot::command_hand(&mut d, into, 0.02).unwrap();
        d.wait(3.0);
        assert_eq!(
            d.state().fault.as_deref(),
            Some(format!("{ARM_COLLISION_FAULT}gripper hit container C-1003").as_str())
        );
        assert!(!d.arm_moving(), "the hand stopped");
        // Short of the target, with the jaw tips at most 2.5 cm (one step
        // of 0.05 s) plus the allowance past the neighbour's wall.
        let g3 = d.world.t_world_grasp(2);
        let tips = (g3.inverse() * d.robot.t_world_hand()).translation.z + arm::JAW_FRONT;
        assert!(
            tips < arm::RIM_DEPTH + arm::CONTACT_ALLOWANCE + 0.025,
            "jaw tips {tips} m past C-1003's front"
        );
        assert!((d.robot.t_base_hand.translation.vector - into.translation.vector).norm() > 0.02);
        // The neighbour is not pushed.
        assert_eq!(d.world.t_world_container(2), neighbour_before);
        // The next hand command clears the fault; backing out is free.
        Robot::command_hand(&mut d, front, 0.02).unwrap();
        assert_eq!(d.state().fault, None);
        d.wait(3.0);
        assert_eq!(d.state().fault, None);
        assert!((d.robot.t_base_hand.translation.vector - front.translation.vector).norm() < 1e-9);
    }

    #[test]
    fn a_lift_into_the_shelf_above_or_a_retract_without_lifting_is_stopped_and_reported() {
        // Lifted 25 cm (the board above is 17.5 cm over C-1001's top): the
        // gripper, which rises above the lip, meets the shelf front hanging
        // below the board above before the container reaches the board.
        let mut world = hard_world(3, true, false);
        let mut robot = robot_facing(&world, 0);
        let grasp = approach(&mut robot, &mut world, 0);
        assert!(robot.close_gripper(&mut world, 40.0).holding);
        robot
            .command_hand(Pose::translation(0.0, 0.0, 0.25) * grasp)
            .unwrap();
        settle(&mut robot, &mut world);
        assert_eq!(
            robot.arm_collided.as_deref(),
            Some("gripper hit the shelf front above")
        );
        // The body's top (4.5 cm over the lip) or the upper jaw's (1.4 cm)
        // at the strip's lower edge, 6.5 cm under the board top at 0.80 m.
        let lifted = (robot.t_base_hand.translation.vector - grasp.translation.vector).z;
        assert!((0.08..0.13).contains(&lifted), "lifted {lifted} m");
        assert!(robot.grip().holding);

        // Pulled out lifted only 5 mm: the container's bottom meets the shelf
        // front's upper edge (1.2 cm over the board).
        let mut world = hard_world(3, true, false);
        let mut robot = robot_facing(&world, 0);
        let grasp = approach(&mut robot, &mut world, 0);
        assert!(robot.close_gripper(&mut world, 40.0).holding);
        let lifted = Pose::translation(0.0, 0.0, 0.005) * grasp;
        robot.command_hand(lifted).unwrap();
        settle(&mut robot, &mut world);
        assert_eq!(
            robot.arm_collided, None,
            "resting on the board is no collision"
        );
        robot
            .command_hand(lifted * Pose::translation(-0.3, 0.0, 0.0))
            .unwrap();
        settle(&mut robot, &mut world);
        assert_eq!(
            robot.arm_collided.as_deref(),
            Some("held container C-1001 hit the shelf front below")
        );
        let out = (grasp.inverse() * robot.t_base_hand).translation.x;
        assert!(out < 0.0 && out > -0.1, "pulled {out} m");
    }

    #[test]
    fn every_container_of_the_default_world_is_picked_without_a_collision() {
        for seed in [1, 3] {
            for c in 0..6 {
                let mut world = hard_world(seed, true, true);
                let mut robot = robot_facing(&world, c);
                let grasp = approach(&mut robot, &mut world, c);
                assert!(robot.close_gripper(&mut world, 40.0).holding);
                // Lift and retract as the mission does.
                let lifted = Pose::translation(0.0, 0.0, 0.04) * grasp;
                for p in [lifted, lifted * Pose::translation(-0.3, 0.0, 0.0)] {
                    robot.command_hand(p).unwrap();
                    settle(&mut robot, &mut world);
                    assert_eq!(robot.arm_collided, None, "seed {seed}, container {c}");
                    let left = robot.t_base_hand.translation.vector - p.translation.vector;
                    assert!(left.norm() < 1e-9);
                }
                assert!(robot.grip().holding);
            }
        }
    }

    #[test]
    fn a_nominal_world_never_stops_the_arm_and_adds_nothing_to_the_scene() {
        let mut world = World::new(&Scenario::default_scenario(), 3);
        let objects = world.scene.objects.len();
        let mut robot = robot_facing(&world, 1);
        let grasp = approach(&mut robot, &mut world, 1);
        // Through the neighbour, and up through the board above: no fault.
        let through = at_grasp(&robot, &world, 1, Vec3::new(0.36, 0.0, 0.0));
        robot.command_hand(through).unwrap();
        settle(&mut robot, &mut world);
        assert_eq!(robot.arm_collided, None);
        assert!((robot.t_base_hand.translation.vector - through.translation.vector).norm() < 1e-9);
        robot.command_hand(grasp).unwrap();
        settle(&mut robot, &mut world);
        assert!(robot.close_gripper(&mut world, 40.0).holding);
        robot
            .command_hand(Pose::translation(0.0, 0.0, 0.25) * grasp)
            .unwrap();
        settle(&mut robot, &mut world);
        assert_eq!(robot.arm_collided, None);
        let d = SimDriver::new(world, 1);
        assert_eq!(d.state().fault, None);
        assert_eq!(d.world.scene.objects.len(), objects, "no gripper objects");
        assert!(d.robot.gripper_objects.is_empty());
    }

    /// Hand pose (base frame) putting the hand camera at `p` (world) looking
    /// level along `fwd` (world).
    fn hand_for_camera(robot: &SimRobot, p: Vec3, fwd: Vec3) -> Pose {
        let cam = robot.camera("hand_depth").unwrap().t_parent_camera;
        let right = fwd.cross(&Vec3::z()).normalize();
        let down = fwd.cross(&right);
        let t_world_camera = pose_from_axes(right, down, fwd, p);
        robot.t_world_base.inverse() * t_world_camera * cam.inverse()
    }

    /// Share of the frame's pixels showing the robot, and the lowest image row (fraction of the height) among them.
    fn robot_pixels(world: &World, labels: &[u16], width: u32) -> (f64, f64) {
        let mut n = 0usize;
        let mut top_row = f64::INFINITY;
        let rows = labels.len() as f64 / width as f64;
        for (k, &l) in labels.iter().enumerate() {
            let kind = world.scene.objects.get(l as usize).map(|o| o.kind);
            if kind == Some(ObjectKind::Robot) {
                n += 1;
                top_row = top_row.min((k / width as usize) as f64 / rows);
            }
        }
        (n as f64 / labels.len() as f64, top_row)
    }

    #[test]
    fn the_cameras_see_the_gripper_only_where_spots_do() {
        let world = hard_world(1, false, true);
        let nominal = World::new(&Scenario::default_scenario(), 1)
            .scene
            .objects
            .len();
        let mut d = SimDriver::new(world, 1);
        assert_eq!(
            d.world.scene.objects.len(),
            nominal + GripperPart::ALL.len()
        );
        let c = 1;
        d.robot = robot_facing(&d.world, c);
        d.robot.step(&mut d.world, 0.0);
        // The localization view: the hand camera 0.3 m in front of the
        // location marker at the container's mid-height, looking into the rack.
        let loc = &d.world.racks[0].locations[c];
        let m = d.world.markers[loc.marker].t_world_marker;
        let normal = m.rotation * Vec3::z();
        let p = m.translation.vector + normal * 0.3;
        let p = Vec3::new(
            p.x,
            p.y,
            loc.board_height + d.world.containers[c].size.z / 2.0 + 0.02,
        );
        d.robot.t_base_hand = hand_for_camera(&d.robot, p, -normal);
        d.robot.step(&mut d.world, 0.0);
        let f = d.robot.render_depth(&d.world, "hand_depth").unwrap();
        let w = f.intrinsics.width;
        let (share, _) = robot_pixels(&d.world, &f.labels, w);
        assert!(
            share < 0.02,
            "open jaws fill {share} of the localization view"
        );
        let containers = f
            .labels
            .iter()
            .filter(|&&l| {
                d.world
                    .scene
                    .objects
                    .get(l as usize)
                    .is_some_and(|o| o.kind == ObjectKind::Container)
            })
            .count();
        assert!(
            containers as f64 > 0.2 * f.labels.len() as f64,
            "the container is in view"
        );

        // Closed (on a lip), the upper jaw's tip shows at the bottom edge.
        d.robot.opening = 0.004;
        d.robot.step(&mut d.world, 0.0);
        let f = d.robot.render_depth(&d.world, "hand_depth").unwrap();
        let (share, top) = robot_pixels(&d.world, &f.labels, w);
        assert!(share > 0.001 && share < 0.05, "closed jaws fill {share}");
        assert!(top > 0.8, "jaw tip from {top} of the height down");

        // The body cameras see the gripper low out in front, not stowed.
        let grey_share = |d: &mut SimDriver| {
            let mut s = 0.0;
            for name in ["frontleft_grey", "frontright_grey"] {
                let g = d.robot.render_grey(&d.world, name).unwrap();
                s += robot_pixels(&d.world, &g.labels, g.image.width()).0;
            }
            s
        };
        d.robot.t_base_hand = stow_pose();
        d.robot.step(&mut d.world, 0.0);
        assert_eq!(grey_share(&mut d), 0.0);
        d.robot.t_base_hand = Pose::translation(0.75, 0.0, 0.35);
        d.robot.step(&mut d.world, 0.0);
        assert!(
            grey_share(&mut d) > 0.002,
            "the gripper in front of the body"
        );
    }
}
