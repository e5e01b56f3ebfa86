//! The simulator behind kitpick's robot interface: [`SimDriver`] owns the
//! world and the robot model, advances simulated time in `wait`, renders the
//! cameras on `capture`, and offers fault injection for tests (grasp slip,
//! a hidden marker, a corrupt depth frame, a stale camera, a person in the way).

use crate::robot::{CameraKind, SimRobot};
use crate::scene::{Object, ObjectKind};
use crate::world::{ContainerState, World};
use kitpick_geometry::{Pose, Vec3};
use kitpick_robot::{
    CameraId, Capture, DepthFrame, Frame, GreyFrame, GripperState, Robot, RobotError, RobotState,
    ARM_COLLISION_FAULT,
};

/// Simulation step inside `wait`, seconds.
pub const STEP: f64 = 0.05;

/// Faults to inject.
#[derive(Debug, Clone, Default)]
pub struct Faults {
    /// Marker IDs covered (a sticker, a passing trolley) for the first `n`
    /// hand-camera images that would show them.
    pub hidden_markers: Vec<(u32, u32)>,
    /// Hand depth frames to return empty (sensor glitch), counted down per capture.
    pub corrupt_hand_depth: u32,
    /// A camera whose frames stop updating from `.1` to `.2` seconds (stale).
    pub stale_camera: Option<(CameraId, f64, f64)>,
    /// Grasps to make slip (caught by the jaw tips: a weak grip that loses
    /// the container on the lift), counted down per grasp.
    pub slip_grasps: u32,
    /// Marker IDs covered for every camera from `.1` to `.2` seconds of
    /// simulated time (a pallet parked in front of it).
    pub covered_markers: Vec<(u32, f64, f64)>,
}

/// The simulated robot in its world.
pub struct SimDriver {
    /// The world (public: tests and the demo read its ground truth).
    pub world: World,
    /// The robot model.
    pub robot: SimRobot,
    /// Robot ID.
    pub robot_id: String,
    /// Injected faults.
    pub faults: Faults,
    /// Cover object and the hand images left before it goes.
    covers: Vec<(usize, u32)>,
    /// Cover object, its pose over the marker, and the time window it covers it.
    timed_covers: Vec<(usize, Pose, f64, f64)>,
    last_frames: std::collections::HashMap<(CameraId, bool), (f64, Frame)>,
    /// Frames rendered so far (for performance accounting).
    pub frames_rendered: u64,
    /// Ground truth at every stop command, in order: what the evaluation
    /// holds the safety layer's protective stops to.
    pub stop_log: Vec<StopTruth>,
    /// When set, the commanded motion with a person near the base is
    /// watched step by step (what the evaluation holds the safety layer's
    /// misses to).
    pub motion_watch: Option<crate::motion_truth::MotionWatch>,
}

/// How many of the protective stops at `stop_times` (robot times) were
/// needless: nobody within `protective_distance` of the base when the robot
/// was told to stop, by the ground truth in `log`. A stop time without a
/// log entry (another driver's stop) is not counted.
pub fn needless_stops(log: &[StopTruth], stop_times: &[f64], protective_distance: f64) -> u32 {
    stop_times
        .iter()
        .filter(|&&t| {
            log.iter()
                .find(|s| (s.time - t).abs() < 1e-9)
                .is_some_and(|s| s.nearest_person_m.is_none_or(|d| d >= protective_distance))
        })
        .count() as u32
}

/// The world when the robot was told to stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopTruth {
    /// Robot (simulation) time, seconds.
    pub time: f64,
    /// Horizontal distance from the base's origin to the nearest person
    /// present, metres (`None`: nobody in the warehouse).
    pub nearest_person_m: Option<f64>,
}

fn mount_names(c: CameraId) -> (&'static str, &'static str) {
    match c {
        CameraId::FrontLeft => ("frontleft_grey", "frontleft_depth"),
        CameraId::FrontRight => ("frontright_grey", "frontright_depth"),
        CameraId::Left => ("left_grey", "left_depth"),
        CameraId::Right => ("right_grey", "right_depth"),
        CameraId::Back => ("back_grey", "back_depth"),
        CameraId::Hand => ("hand_grey", "hand_depth"),
    }
}

impl SimDriver {
    /// The robot at the scenario's start pose in `world`; `seed` fixes its odometry noise.
    pub fn new(world: World, seed: u64) -> Self {
        let mut world = world;
        let s = world.scenario.robot.start;
        let mut robot = SimRobot::new(s[0], s[1], s[2].to_radians(), seed);
        // The gripper in the scene before the first frame (hard tier only).
        robot.sync_gripper(&mut world);
        let robot_id = world.scenario.robot.id.clone();
        Self {
            world,
            robot,
            robot_id,
            faults: Faults::default(),
            covers: Vec::new(),
            timed_covers: Vec::new(),
            last_frames: Default::default(),
            frames_rendered: 0,
            stop_log: Vec::new(),
            motion_watch: None,
        }
    }

    /// Covers the markers listed in `faults.hidden_markers` and
    /// `faults.covered_markers` (call after setting faults).
    pub fn apply_faults(&mut self) {
        for &(id, n) in &self.faults.hidden_markers.clone() {
            if let Some((i, _)) = self.add_cover(id) {
                self.covers.push((i, n));
            }
        }
        for &(id, from, to) in &self.faults.covered_markers.clone() {
            if let Some((i, pose)) = self.add_cover(id) {
                self.timed_covers.push((i, pose, from, to));
            }
        }
        self.place_timed_covers();
    }

    /// A grey plate over marker `id`: its object index and its pose over the marker.
    fn add_cover(&mut self, id: u32) -> Option<(usize, Pose)> {
        let m = self.world.markers.iter().find(|m| m.id == id)?;
        let pose = m.t_world_marker * Pose::translation(0.0, 0.0, 0.004);
        let mut cover = Object::cuboid(
            Vec3::zeros(),
            0.0,
            Vec3::new(m.side * 1.6, m.side * 1.6, 0.004),
            ObjectKind::Obstacle,
        )
        .with_albedo(0.5);
        cover.t_world_object = pose;
        Some((self.world.scene.add_dynamic(cover), pose))
    }

    /// Timed covers over their markers inside their window, out of the world outside it.
    fn place_timed_covers(&mut self) {
        let t = self.world.time;
        for &(i, pose, from, to) in &self.timed_covers {
            let pose = if t >= from && t < to {
                pose
            } else {
                Pose::translation(-100.0, -100.0, -100.0)
            };
            self.world.scene.set_pose(i, pose);
        }
    }

    /// Puts a container in the gripper (restoring a held container after a restart).
    pub fn restore_held(&mut self, label: &str) -> bool {
        let Some(c) = self.world.container_by_label(label) else {
            return false;
        };
        let g = self.world.t_world_grasp(c);
        let t_world_hand =
            g * kitpick_geometry::pose_from_axes(Vec3::z(), -Vec3::x(), -Vec3::y(), Vec3::zeros());
        self.robot.t_base_hand = self.robot.t_world_base.inverse() * t_world_hand;
        let r = self.robot.close_gripper(&mut self.world, 40.0);
        self.robot.t_base_hand = crate::robot::stow_pose();
        self.robot.step(&mut self.world, 0.0);
        r.holding
    }

    /// Moves a container onto a trolley slot (restoring a placement after a restart).
    pub fn restore_placed(&mut self, label: &str, slot_row: usize, slot_column: usize) -> bool {
        let Some(c) = self.world.container_by_label(label) else {
            return false;
        };
        let Some(slot) = self
            .world
            .trolley
            .slots
            .iter()
            .find(|s| s.row == slot_row && s.column == slot_column)
        else {
            return false;
        };
        let size = self.world.containers[c].size;
        let pose = slot.t_world_slot * Pose::translation(0.0, 0.0, size.z / 2.0);
        self.world.set_container_pose(c, pose);
        self.world.containers[c].state = ContainerState::Released;
        true
    }

    fn render(&mut self, camera: CameraId, what: Capture) -> Result<Frame, RobotError> {
        let (grey_name, depth_name) = mount_names(camera);
        let now = self.world.time;
        if !self.timed_covers.is_empty() {
            self.place_timed_covers();
        }
        self.frames_rendered += 1;
        match what {
            Capture::Grey | Capture::GreyForMarkers => {
                let mount = self
                    .robot
                    .camera(grey_name)
                    .ok_or_else(|| RobotError::Camera(format!("no camera {grey_name}")))?
                    .clone();
                let f = if what == Capture::GreyForMarkers {
                    // The covers' pixels are counted below: exact around them too.
                    let covers: Vec<usize> = (self.covers.iter().map(|c| c.0))
                        .chain(self.timed_covers.iter().map(|c| c.0))
                        .collect();
                    self.robot
                        .render_grey_for_markers(&self.world, grey_name, &covers)
                } else {
                    self.robot.render_grey(&self.world, grey_name)
                }
                .ok_or_else(|| RobotError::Camera(grey_name.into()))?;
                if camera == CameraId::Hand {
                    // A cover counts the hand images that would have shown its marker.
                    for (cover, left) in self.covers.iter_mut() {
                        if *left > 0 && f.labels.contains(&(*cover as u16)) {
                            *left -= 1;
                            if *left == 0 {
                                self.world
                                    .scene
                                    .set_pose(*cover, Pose::translation(-100.0, -100.0, -100.0));
                            }
                        }
                    }
                }
                Ok(Frame::Grey(GreyFrame {
                    image: f.image,
                    intrinsics: f.intrinsics,
                    t_base_camera: self.t_base_mount(&mount),
                    stamp: now,
                }))
            }
            Capture::Depth | Capture::DepthDecimated(_) => {
                let dec = if let Capture::DepthDecimated(d) = what {
                    d.max(1)
                } else {
                    1
                };
                let mount = self
                    .robot
                    .camera(depth_name)
                    .ok_or_else(|| RobotError::Camera(format!("no camera {depth_name}")))?
                    .clone();
                let mut f = self
                    .robot
                    .render_depth_decimated(&self.world, depth_name, dec)
                    .ok_or_else(|| RobotError::Camera(depth_name.into()))?;
                if camera == CameraId::Hand
                    && mount.kind == CameraKind::TofDepth
                    && dec == 1
                    && self.faults.corrupt_hand_depth > 0
                {
                    self.faults.corrupt_hand_depth -= 1;
                    f.cloud.points.iter_mut().for_each(|p| *p = [f32::NAN; 3]);
                }
                Ok(Frame::Depth(DepthFrame {
                    cloud: f.cloud,
                    intrinsics: f.intrinsics,
                    t_base_camera: self.t_base_mount(&mount),
                    stamp: now,
                }))
            }
        }
    }

    fn t_base_mount(&self, m: &crate::robot::CameraMount) -> Pose {
        if m.on_hand {
            self.robot.t_base_hand * m.t_parent_camera
        } else {
            m.t_parent_camera
        }
    }
}

impl Robot for SimDriver {
    fn id(&self) -> String {
        self.robot_id.clone()
    }

    fn now(&self) -> f64 {
        self.world.time
    }

    fn wait(&mut self, dt: f64) {
        let mut left = dt.max(0.0);
        while left > 1e-12 {
            let h = left.min(STEP);
            let (start, commanded) = (self.world.time, self.robot.commanded());
            self.robot.step(&mut self.world, h);
            if let Some(w) = self.motion_watch.as_mut() {
                let t = self.robot.t_world_base.translation.vector;
                let nearest = self.world.nearest_person_distance(t.x, t.y);
                w.step(start, self.world.time, commanded, nearest);
            }
            left -= h;
        }
    }

    fn command_base_velocity(&mut self, vx: f64, vy: f64, wz: f64) {
        self.robot.command_velocity(vx, vy, wz);
    }

    fn odometry(&self) -> [f64; 3] {
        kitpick_geometry::Pose2::from_pose(&self.robot.t_odom_base).to_array()
    }

    fn command_hand(
        &mut self,
        t_base_hand: Pose,
        _max_tracking_error: f64,
    ) -> Result<(), RobotError> {
        // The simulated arm follows its straight line exactly, so the
        // tracking limit never trips; reach is checked.
        self.robot
            .command_hand(t_base_hand)
            .map_err(|e| RobotError::OutOfReach(e.to_string()))
    }

    fn hand_pose(&self) -> Pose {
        self.robot.t_base_hand
    }

    fn arm_moving(&self) -> bool {
        !self.robot.hand_settled()
    }

    fn close_gripper(&mut self, force: f64) -> GripperState {
        // Closing takes about half a second.
        self.wait(0.5);
        if self.faults.slip_grasps > 0 {
            self.faults.slip_grasps -= 1;
            self.robot.inject_slip = true;
        }
        let r = self.robot.close_gripper(&mut self.world, force);
        GripperState {
            holding: r.holding,
            force: r.force,
            opening: r.opening,
        }
    }

    fn open_gripper(&mut self) {
        self.robot.open_gripper(&mut self.world);
        self.wait(0.3);
    }

    fn gripper(&self) -> GripperState {
        let r = self.robot.grip();
        GripperState {
            holding: r.holding,
            force: r.force,
            opening: r.opening,
        }
    }

    fn capture(&mut self, camera: CameraId, what: Capture) -> Result<Frame, RobotError> {
        let stale_camera = self
            .faults
            .stale_camera
            .is_some_and(|(c, _, _)| c == camera);
        // A frame kept to be handed out stale may go to any consumer: whole.
        let what = match what {
            Capture::GreyForMarkers if stale_camera => Capture::Grey,
            w => w,
        };
        let key = (
            camera,
            matches!(what, Capture::Grey | Capture::GreyForMarkers),
        );
        if let Some((cam, from, to)) = self.faults.stale_camera {
            let t = self.world.time;
            if cam == camera && t >= from && t < to {
                // The driver keeps handing out the last frame it got.
                if let Some((_, f)) = self.last_frames.get(&key) {
                    return Ok(f.clone());
                }
                return Err(RobotError::Camera(format!(
                    "{} gives no frames",
                    camera.spot_image_source()
                )));
            }
        }
        let f = self.render(camera, what)?;
        if stale_camera {
            self.last_frames.insert(key, (self.world.time, f.clone()));
        }
        Ok(f)
    }

    fn stop(&mut self) {
        let t = self.robot.t_world_base.translation.vector;
        self.stop_log.push(StopTruth {
            time: self.world.time,
            nearest_person_m: self.world.nearest_person_distance(t.x, t.y),
        });
        if let Some(w) = self.motion_watch.as_mut() {
            w.stopped();
        }
        self.robot.stop();
    }

    fn state(&self) -> RobotState {
        RobotState {
            time: self.world.time,
            t_odom_base: self.odometry(),
            velocity: self.robot.velocity(),
            arm_moving: self.arm_moving(),
            gripper: self.gripper(),
            fault: self.robot.collided.clone().or_else(|| {
                self.robot
                    .arm_collided
                    .as_ref()
                    .map(|what| format!("{ARM_COLLISION_FAULT}{what}"))
            }),
        }
    }

    fn ground_truth_grasp(&self, label: &str) -> Option<Pose> {
        let c = self.world.container_by_label(label)?;
        Some(self.robot.t_world_base.inverse() * self.world.t_world_grasp(c))
    }
}
