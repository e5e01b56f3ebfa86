//! The simulated Spot: kitpick's simulator driver ([`SimDriver`]) wrapped in
//! the state a Spot keeps around it — motor power, standing, E-Stop, lease,
//! robot commands with their feedback — and stepped on the served clock.
//!
//! Frames (Spot's names): `body` is the root of every frame tree we send,
//! `BODY_HEIGHT` above kitpick's floor-level `base` frame (same axes: x
//! forward, y left, z up; the simulated body neither pitches nor rolls, so
//! `flat_body` = `body`); `odom` is the simulator's drifting odometry frame;
//! `vision` equals `odom` (no visual odometry is simulated); `hand` is
//! kitpick's hand frame (tool centre point between the jaw tips, x out of the
//! gripper), [`WRIST_TO_HAND`] in front of the wrist `arm0.link_wr1`; each
//! camera has its optical frame (x right, y down, z forward).

use std::collections::HashMap;
use std::time::Instant;

use kitpick_geometry::{Pose, Vec3};
use kitpick_robot::{CameraId, Robot};
use kitpick_sim::SimDriver;
use kitpick_spot_api::api;
use kitpick_spot_api::spot::motor_power;

use crate::estop::EstopState;
use crate::lease::LeaseState;
use kitpick_spot_api::convert;

/// Height of Spot's `body` frame above kitpick's floor-level `base` frame, metres.
pub const BODY_HEIGHT: f64 = kitpick_spot_api::spot::NOMINAL_BODY_HEIGHT;
pub use kitpick_spot_api::spot::{CLAW_LEVER, CLAW_OPEN_ANGLE, WRIST_TO_HAND};
/// Time for the motors to power on, simulated seconds.
const POWER_ON_TIME: f64 = 1.0;
/// Time to stand up or sit down, simulated seconds.
const STAND_TIME: f64 = 1.0;
/// Time for the claw to close, simulated seconds (as the in-process driver).
const CLAW_CLOSE_TIME: f64 = 0.5;
/// Time for the claw to open, simulated seconds.
const CLAW_OPEN_TIME: f64 = 0.3;
/// Furthest a velocity command's `end_time` may lie ahead, seconds: a base
/// velocity is a short-lived command that must be renewed.
pub const MAX_VELOCITY_HORIZON: f64 = 10.0;
/// Largest simulation step, seconds (the simulator driver's own step).
const STEP: f64 = 0.05;

pub use kitpick_spot_api::spot::{REQUEST_OFF_MOTORS, REQUEST_ON_MOTORS};

/// The hand's ready pose (unstowed, in front of the body) in the base frame.
pub fn ready_pose() -> Pose {
    Pose::translation(0.75, 0.0, 0.75)
}

/// The hand's carry pose in the base frame.
pub fn carry_pose() -> Pose {
    Pose::translation(0.55, 0.0, 0.95)
}

/// Spot's image sources, the kitpick camera behind each and its sensor frame.
#[derive(Debug, Clone, Copy)]
pub struct Source {
    /// Spot's source name (`hand_depth`, `frontleft_fisheye_image`, …).
    pub name: &'static str,
    /// The kitpick camera.
    pub camera: CameraId,
    /// Depth (else greyscale).
    pub depth: bool,
    /// `frame_name_image_sensor`.
    pub frame: &'static str,
    /// The simulator's camera mount.
    pub mount: &'static str,
}

/// Every image source the simulated robot serves.
pub const SOURCES: [Source; 12] = {
    const fn s(
        name: &'static str,
        camera: CameraId,
        depth: bool,
        frame: &'static str,
        mount: &'static str,
    ) -> Source {
        Source {
            name,
            camera,
            depth,
            frame,
            mount,
        }
    }
    use CameraId::*;
    [
        s(
            "frontleft_fisheye_image",
            FrontLeft,
            false,
            "frontleft_fisheye",
            "frontleft_grey",
        ),
        s(
            "frontleft_depth",
            FrontLeft,
            true,
            "frontleft",
            "frontleft_depth",
        ),
        s(
            "frontright_fisheye_image",
            FrontRight,
            false,
            "frontright_fisheye",
            "frontright_grey",
        ),
        s(
            "frontright_depth",
            FrontRight,
            true,
            "frontright",
            "frontright_depth",
        ),
        s(
            "left_fisheye_image",
            Left,
            false,
            "left_fisheye",
            "left_grey",
        ),
        s("left_depth", Left, true, "left", "left_depth"),
        s(
            "right_fisheye_image",
            Right,
            false,
            "right_fisheye",
            "right_grey",
        ),
        s("right_depth", Right, true, "right", "right_depth"),
        s(
            "back_fisheye_image",
            Back,
            false,
            "back_fisheye",
            "back_grey",
        ),
        s("back_depth", Back, true, "back", "back_depth"),
        s(
            "hand_image",
            Hand,
            false,
            "hand_color_image_sensor",
            "hand_grey",
        ),
        s("hand_depth", Hand, true, "hand_depth_sensor", "hand_depth"),
    ]
};

/// Looks up an image source by Spot's name.
pub fn source(name: &str) -> Option<&'static Source> {
    SOURCES.iter().find(|s| s.name == name)
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Power {
    Off,
    PoweringOn {
        done: f64,
    },
    On,
    /// Sitting down before the motors go off (safe power off).
    PoweringOff {
        done: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stand {
    Sitting,
    StandingUp { done: f64 },
    Standing,
    SittingDown { done: f64 },
}

#[derive(Debug, Clone)]
enum Mobility {
    Stand,
    Sit,
    Velocity {
        request: api::se2_velocity_command::Request,
        /// Velocity (vx, vy, wz) and whether it is given in `odom` (else `body`).
        velocity: [f64; 3],
        in_odom: bool,
        end: f64,
    },
    Stop,
}

#[derive(Debug, Clone)]
enum Arm {
    Named { goal: Pose },
    Cartesian { goal: Pose, stalled: bool },
    Stop,
}

#[derive(Debug, Clone)]
struct Gripper {
    /// Open fraction asked for (0 closed, 1 open).
    fraction: f64,
    /// Grip force, newtons.
    force: f64,
    /// When the claw gets there, simulated seconds.
    due: f64,
    applied: bool,
}

#[derive(Debug, Clone)]
enum FullBody {
    Stop,
    SafePowerOff,
}

#[derive(Debug, Clone)]
struct Part<T> {
    kind: T,
    overridden: bool,
}

impl<T> Part<T> {
    fn new(kind: T) -> Self {
        Self {
            kind,
            overridden: false,
        }
    }
}

#[derive(Debug, Clone, Default)]
struct Command {
    mobility: Option<Part<Mobility>>,
    arm: Option<Part<Arm>>,
    gripper: Option<Part<Gripper>>,
    full_body: Option<Part<FullBody>>,
}

/// Why the robot refused a command (`RobotCommandResponse.status` and its message).
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// The status.
    pub status: api::robot_command_response::Status,
    /// The message.
    pub message: String,
}

fn refuse(status: api::robot_command_response::Status, message: impl Into<String>) -> Refusal {
    Refusal {
        status,
        message: message.into(),
    }
}

/// The simulated Spot.
pub struct SpotModel {
    /// The simulator behind the robot interface.
    pub driver: SimDriver,
    /// Robot clock (UNIX seconds) at simulated time 0.
    pub epoch: f64,
    /// E-Stop.
    pub estop: EstopState,
    /// Lease.
    pub lease: LeaseState,
    power: Power,
    stand: Stand,
    /// Why the motors were last cut, if an E-Stop did it.
    power_error: String,
    commands: HashMap<u32, Command>,
    next_command: u32,
    power_commands: HashMap<u32, bool>,
    next_power_command: u32,
    mobility: Option<u32>,
    arm: Option<u32>,
    gripper: Option<u32>,
    full_body: Option<u32>,
    lease_stale_stopped: bool,
}

fn motion_pose(p: &Pose) -> [f64; 3] {
    let t = p.translation.vector;
    let x = p.rotation * Vec3::x();
    [t.x, t.y, x.y.atan2(x.x)]
}

impl SpotModel {
    /// The robot sitting with its motors off at the scenario's start.
    pub fn new(
        driver: SimDriver,
        epoch: f64,
        seed: u64,
        lease_stale_after: std::time::Duration,
    ) -> Self {
        Self {
            driver,
            epoch,
            estop: EstopState::new(seed),
            lease: LeaseState::new(
                format!("kitpick-sim-{seed}-{}", epoch as u64),
                lease_stale_after,
            ),
            power: Power::Off,
            stand: Stand::Sitting,
            power_error: String::new(),
            commands: HashMap::new(),
            next_command: 1,
            power_commands: HashMap::new(),
            next_power_command: 1,
            mobility: None,
            arm: None,
            gripper: None,
            full_body: None,
            lease_stale_stopped: false,
        }
    }

    /// Simulated time, seconds.
    pub fn sim_time(&self) -> f64 {
        self.driver.now()
    }

    /// Robot clock, UNIX seconds.
    pub fn robot_time(&self) -> f64 {
        self.epoch + self.sim_time()
    }

    /// Whether the motors are on.
    pub fn motors_on(&self) -> bool {
        self.power == Power::On
    }

    fn t_base_body() -> Pose {
        Pose::translation(0.0, 0.0, BODY_HEIGHT)
    }

    /// `T_base_frame` of a frame commands may name, `None` for an unknown frame.
    fn t_base_frame(&self, frame: &str) -> Option<Pose> {
        match frame {
            "body" | "flat_body" => Some(Self::t_base_body()),
            "odom" | "vision" => Some(self.driver.robot.t_odom_base.inverse()),
            "hand" => Some(self.driver.robot.t_base_hand),
            _ => None,
        }
    }

    /// The frame tree at this instant, rooted at `body`.
    pub fn frame_edges(&self) -> Vec<(String, String, Pose)> {
        let r = &self.driver.robot;
        let t_body_base = Self::t_base_body().inverse();
        let t_odom_body = r.t_odom_base * Self::t_base_body();
        let t_body_odom = t_odom_body.inverse();
        let t_body_hand = t_body_base * r.t_base_hand;
        let mut edges = vec![
            ("body".to_string(), String::new(), Pose::identity()),
            ("flat_body".into(), "body".into(), Pose::identity()),
            ("odom".into(), "body".into(), t_body_odom),
            ("vision".into(), "body".into(), t_body_odom),
            ("hand".into(), "body".into(), t_body_hand),
            (
                "arm0.link_wr1".into(),
                "body".into(),
                t_body_hand * Pose::translation(-WRIST_TO_HAND, 0.0, 0.0),
            ),
        ];
        for s in &SOURCES {
            let Some(m) = r.camera(s.mount) else { continue };
            if m.on_hand {
                edges.push((s.frame.into(), "hand".into(), m.t_parent_camera));
            } else {
                edges.push((
                    s.frame.into(),
                    "body".into(),
                    t_body_base * m.t_parent_camera,
                ));
            }
        }
        edges
    }

    /// The frame tree snapshot at this instant.
    pub fn snapshot(&self) -> api::FrameTreeSnapshot {
        convert::frame_tree(&self.frame_edges())
    }

    // ---- stepping -------------------------------------------------------

    /// Advances the simulation to `target` simulated seconds, applying the
    /// E-Stop, the lease, timed transitions and command end times on the way.
    pub fn advance_to(&mut self, target: f64, wall: Instant) {
        self.enforce_estop(wall);
        self.enforce_lease(wall);
        let mut guard = 0;
        while self.sim_time() < target - 1e-9 && guard < 100_000 {
            guard += 1;
            let t = self.sim_time();
            let next = (t + STEP)
                .min(target)
                .min(self.next_event().unwrap_or(f64::INFINITY));
            let next = if next <= t + 1e-9 {
                (t + 1e-6).min(target)
            } else {
                next
            };
            self.apply_base_velocity();
            self.driver.wait(next - t);
            self.transitions();
        }
        self.apply_base_velocity();
    }

    fn next_event(&self) -> Option<f64> {
        let t = self.sim_time();
        let mut events = Vec::new();
        if let Power::PoweringOn { done } | Power::PoweringOff { done } = self.power {
            events.push(done);
        }
        if let Stand::StandingUp { done } | Stand::SittingDown { done } = self.stand {
            events.push(done);
        }
        if let Some(Mobility::Velocity { end, .. }) = self.active_mobility() {
            events.push(*end);
        }
        if let Some(g) = self.active_gripper() {
            if !g.applied {
                events.push(g.due);
            }
        }
        events
            .into_iter()
            .filter(|e| *e > t + 1e-9)
            .reduce(f64::min)
    }

    fn transitions(&mut self) {
        let t = self.sim_time() + 1e-9;
        match self.power {
            Power::PoweringOn { done } if t >= done => self.power = Power::On,
            Power::PoweringOff { done } if t >= done => self.cut_power(""),
            _ => {}
        }
        match self.stand {
            Stand::StandingUp { done } if t >= done => self.stand = Stand::Standing,
            Stand::SittingDown { done } if t >= done => self.stand = Stand::Sitting,
            _ => {}
        }
        let due_gripper = self
            .gripper
            .and_then(|id| self.commands.get(&id))
            .and_then(|c| c.gripper.as_ref())
            .filter(|g| !g.overridden && !g.kind.applied && t >= g.kind.due)
            .map(|g| (g.kind.fraction, g.kind.force));
        if let Some((fraction, force)) = due_gripper {
            let d = &mut self.driver;
            if fraction <= 0.01 {
                d.robot.close_gripper(&mut d.world, force);
            } else {
                d.robot.open_gripper(&mut d.world);
                d.robot.opening = d.robot.config.max_opening * fraction.min(1.0);
            }
            if let Some(g) = self
                .gripper
                .and_then(|id| self.commands.get_mut(&id))
                .and_then(|c| c.gripper.as_mut())
            {
                g.kind.applied = true;
            }
        }
    }

    /// Sets the simulated base's velocity from the active mobility command.
    fn apply_base_velocity(&mut self) {
        let t = self.sim_time();
        let mut v = [0.0; 3];
        if self.power == Power::On && self.stand == Stand::Standing {
            if let Some(Mobility::Velocity {
                velocity,
                in_odom,
                end,
                ..
            }) = self.active_mobility()
            {
                if t < *end - 1e-9 {
                    v = *velocity;
                    if *in_odom {
                        let yaw = motion_pose(&self.driver.robot.t_odom_base)[2];
                        let (s, c) = yaw.sin_cos();
                        v = [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]];
                    }
                }
            }
        }
        self.driver.robot.command_velocity(v[0], v[1], v[2]);
    }

    fn enforce_estop(&mut self, wall: Instant) {
        if matches!(self.power, Power::Off) {
            return;
        }
        let (level, why) = self.estop.level(wall);
        if level != api::EstopStopLevel::EstopLevelNone as i32 {
            self.cut_power(&why);
        }
    }

    fn enforce_lease(&mut self, wall: Instant) {
        if self.lease.is_stale(wall) {
            if !self.lease_stale_stopped {
                // The lease holder went quiet: stop moving, as a robot that lost its operator.
                self.stop_all();
                self.lease_stale_stopped = true;
            }
        } else {
            self.lease_stale_stopped = false;
        }
    }

    fn cut_power(&mut self, why: &str) {
        self.power = Power::Off;
        self.stand = Stand::Sitting;
        self.power_error = why.to_string();
        self.stop_all();
    }

    /// Ends every active command and stops base and arm.
    fn stop_all(&mut self) {
        for id in [self.mobility, self.arm, self.full_body]
            .into_iter()
            .flatten()
        {
            if let Some(c) = self.commands.get_mut(&id) {
                if let Some(p) = c.mobility.as_mut() {
                    p.overridden = true;
                }
                if let Some(p) = c.arm.as_mut() {
                    p.overridden = true;
                }
            }
        }
        self.mobility = None;
        self.arm = None;
        self.driver.robot.stop();
    }

    fn active_mobility(&self) -> Option<&Mobility> {
        let c = self.commands.get(&self.mobility?)?;
        c.mobility
            .as_ref()
            .filter(|p| !p.overridden)
            .map(|p| &p.kind)
    }

    fn active_gripper(&self) -> Option<&Gripper> {
        let c = self.commands.get(&self.gripper?)?;
        c.gripper
            .as_ref()
            .filter(|p| !p.overridden)
            .map(|p| &p.kind)
    }

    // ---- power ----------------------------------------------------------

    /// `PowerCommand` (lease already checked): returns status and command id.
    pub fn power_command(&mut self, request: i32, wall: Instant) -> (api::PowerCommandStatus, u32) {
        use api::PowerCommandStatus as S;
        let id = self.next_power_command;
        self.next_power_command += 1;
        match request {
            REQUEST_ON_MOTORS => {
                let (level, why) = self.estop.level(wall);
                if level != api::EstopStopLevel::EstopLevelNone as i32 {
                    self.power_error = why;
                    return (S::StatusEstopped, id);
                }
                self.power_commands.insert(id, true);
                match self.power {
                    Power::On => (S::StatusSuccess, id),
                    Power::PoweringOn { .. } => (S::StatusInProgress, id),
                    Power::Off | Power::PoweringOff { .. } => {
                        self.power = Power::PoweringOn {
                            done: self.sim_time() + POWER_ON_TIME,
                        };
                        self.power_error.clear();
                        (S::StatusInProgress, id)
                    }
                }
            }
            REQUEST_OFF_MOTORS => {
                self.power_commands.insert(id, false);
                self.cut_power("");
                (S::StatusSuccess, id)
            }
            _ => (S::StatusInternalError, id),
        }
    }

    /// `PowerCommandFeedback`.
    pub fn power_feedback(&self, id: u32, wall: Instant) -> api::PowerCommandStatus {
        use api::PowerCommandStatus as S;
        match self.power_commands.get(&id) {
            None => S::StatusUnknown,
            Some(false) if self.power == Power::Off => S::StatusSuccess,
            Some(false) => S::StatusOverridden,
            Some(true) => match self.power {
                Power::On => S::StatusSuccess,
                Power::PoweringOn { .. } => S::StatusInProgress,
                _ if self.estop.level(wall).0 != api::EstopStopLevel::EstopLevelNone as i32 => {
                    S::StatusEstopped
                }
                _ => S::StatusOverridden,
            },
        }
    }

    // ---- robot commands -------------------------------------------------

    /// `RobotCommand` (lease already checked). `has_timesync` says whether the
    /// request's `clock_identifier` came from our time sync; `received` is the
    /// robot clock (UNIX seconds) when the request arrived, against which a
    /// velocity command's `end_time` is judged: a robot judges a command when
    /// it arrives, and the time this server's request waited for the model
    /// (behind a rendered image, say) is not the network's.
    pub fn robot_command(
        &mut self,
        command: Option<&api::RobotCommand>,
        has_timesync: bool,
        received: f64,
    ) -> Result<u32, Refusal> {
        use api::robot_command_response::Status as S;
        let command = command
            .and_then(|c| c.command.as_ref())
            .ok_or_else(|| refuse(S::InvalidRequest, "the request has no command"))?;
        let mut cmd = Command::default();
        match command {
            api::robot_command::Command::FullBodyCommand(fb) => {
                use api::full_body_command::request::Command as F;
                match fb.command.as_ref() {
                    Some(F::StopRequest(_)) | Some(F::FreezeRequest(_)) => {
                        cmd.full_body = Some(Part::new(FullBody::Stop))
                    }
                    Some(F::SafePowerOffRequest(_)) => {
                        cmd.full_body = Some(Part::new(FullBody::SafePowerOff))
                    }
                    Some(_) => {
                        return Err(refuse(
                            S::Unsupported,
                            "this full-body command is not simulated (stop, freeze and safe power off are)",
                        ))
                    }
                    None => return Err(refuse(S::InvalidRequest, "full_body_command has no command")),
                }
            }
            api::robot_command::Command::SynchronizedCommand(sync) => {
                if let Some(m) = &sync.mobility_command {
                    cmd.mobility =
                        Some(Part::new(self.mobility_part(m, has_timesync, received)?));
                }
                if let Some(a) = &sync.arm_command {
                    cmd.arm = Some(Part::new(self.arm_part(a)?));
                }
                if let Some(g) = &sync.gripper_command {
                    cmd.gripper = Some(Part::new(self.gripper_part(g)?));
                }
                if cmd.mobility.is_none() && cmd.arm.is_none() && cmd.gripper.is_none() {
                    return Err(refuse(S::InvalidRequest, "synchronized_command is empty"));
                }
            }
        }
        let needs_power =
            !matches!(
                cmd.full_body.as_ref().map(|p| &p.kind),
                Some(FullBody::Stop) | Some(FullBody::SafePowerOff)
            ) && !matches!(cmd.mobility.as_ref().map(|p| &p.kind), Some(Mobility::Stop));
        if needs_power && self.power != Power::On {
            return Err(refuse(
                S::NotPoweredOn,
                "the robot's motors are not powered on",
            ));
        }
        Ok(self.start(cmd))
    }

    fn mobility_part(
        &self,
        m: &api::mobility_command::Request,
        has_timesync: bool,
        received: f64,
    ) -> Result<Mobility, Refusal> {
        use api::mobility_command::request::Command as M;
        use api::robot_command_response::Status as S;
        match m.command.as_ref() {
            Some(M::StandRequest(_)) => Ok(Mobility::Stand),
            Some(M::SitRequest(_)) => Ok(Mobility::Sit),
            Some(M::StopRequest(_)) => Ok(Mobility::Stop),
            Some(M::Se2VelocityRequest(v)) => {
                if !has_timesync {
                    return Err(refuse(
                        S::NoTimesync,
                        "a velocity command needs the clock_identifier of a time sync with this robot",
                    ));
                }
                let end = v
                    .end_time
                    .as_ref()
                    .and_then(convert::seconds)
                    .ok_or_else(|| refuse(S::InvalidRequest, "se2_velocity_request has no end_time"))?
                    - self.epoch;
                let now = received - self.epoch;
                if end <= now {
                    return Err(refuse(S::Expired, "the velocity command's end_time has passed"));
                }
                if end > now + MAX_VELOCITY_HORIZON {
                    return Err(refuse(
                        S::TooDistant,
                        format!("end_time is more than {MAX_VELOCITY_HORIZON} s ahead"),
                    ));
                }
                let in_odom = match v.se2_frame_name.as_str() {
                    "body" | "flat_body" | "" => false,
                    "odom" | "vision" => true,
                    other => return Err(refuse(S::UnknownFrame, format!("unknown frame '{other}'"))),
                };
                let vel = v.velocity.unwrap_or_default();
                let lin = vel.linear.unwrap_or_default();
                let velocity = [lin.x, lin.y, vel.angular];
                if !velocity.iter().all(|x| x.is_finite()) {
                    return Err(refuse(S::InvalidRequest, "velocity has a non-finite value"));
                }
                let c = &self.driver.robot.config;
                let velocity = [
                    velocity[0].clamp(-c.max_speed, c.max_speed),
                    velocity[1].clamp(-c.max_speed, c.max_speed),
                    velocity[2].clamp(-c.max_yaw_rate, c.max_yaw_rate),
                ];
                Ok(Mobility::Velocity {
                    request: v.clone(),
                    velocity,
                    in_odom,
                    end,
                })
            }
            Some(_) => Err(refuse(
                S::Unsupported,
                "this mobility command is not simulated (stand, sit, stop and se2_velocity_request are)",
            )),
            None => Err(refuse(S::InvalidRequest, "mobility_command has no command")),
        }
    }

    fn arm_part(&self, a: &api::arm_command::Request) -> Result<Arm, Refusal> {
        use api::arm_command::request::Command as A;
        use api::named_arm_positions_command::Positions;
        use api::robot_command_response::Status as S;
        match a.command.as_ref() {
            Some(A::NamedArmPositionCommand(n)) => {
                let goal = match Positions::try_from(n.position) {
                    Ok(Positions::Ready) => ready_pose(),
                    Ok(Positions::Stow) => kitpick_sim::robot::stow_pose(),
                    Ok(Positions::Carry) => carry_pose(),
                    _ => return Err(refuse(S::InvalidRequest, "unknown named arm position")),
                };
                Ok(Arm::Named { goal })
            }
            Some(A::ArmCartesianCommand(c)) => {
                let t_base_root = self.t_base_frame(&c.root_frame_name).ok_or_else(|| {
                    refuse(
                        S::UnknownFrame,
                        format!("unknown frame '{}'", c.root_frame_name),
                    )
                })?;
                let bad = |e: convert::PoseError| refuse(S::InvalidRequest, e.to_string());
                let t_root_task = c
                    .root_tform_task
                    .as_ref()
                    .map(convert::pose)
                    .transpose()
                    .map_err(bad)?
                    .unwrap_or_else(Pose::identity);
                let point = c
                    .pose_trajectory_in_task
                    .as_ref()
                    .and_then(|t| t.points.last())
                    .ok_or_else(|| {
                        refuse(S::InvalidRequest, "pose_trajectory_in_task has no points")
                    })?;
                let t_task_tool = convert::pose(point.pose.as_ref().ok_or_else(|| {
                    refuse(S::InvalidRequest, "the trajectory point has no pose")
                })?)
                .map_err(bad)?;
                let t_wrist_hand = Pose::translation(WRIST_TO_HAND, 0.0, 0.0);
                let t_wrist_tool = c
                    .wrist_tform_tool
                    .as_ref()
                    .map(convert::pose)
                    .transpose()
                    .map_err(bad)?
                    .unwrap_or(t_wrist_hand);
                let goal =
                    t_base_root * t_root_task * t_task_tool * t_wrist_tool.inverse() * t_wrist_hand;
                let stalled = self.driver.robot.check_reach(&goal).is_err();
                Ok(Arm::Cartesian { goal, stalled })
            }
            Some(A::ArmStopCommand(_)) => Ok(Arm::Stop),
            Some(_) => Err(refuse(
                S::Unsupported,
                "this arm command is not simulated (named positions, Cartesian and stop are)",
            )),
            None => Err(refuse(S::InvalidRequest, "arm_command has no command")),
        }
    }

    fn gripper_part(&self, g: &api::gripper_command::Request) -> Result<Gripper, Refusal> {
        use api::gripper_command::request::Command as G;
        use api::robot_command_response::Status as S;
        let Some(G::ClawGripperCommand(c)) = g.command.as_ref() else {
            return Err(refuse(S::InvalidRequest, "gripper_command has no command"));
        };
        let angle = c
            .trajectory
            .as_ref()
            .and_then(|t| t.points.last())
            .map(|p| p.point)
            .ok_or_else(|| {
                refuse(
                    S::InvalidRequest,
                    "claw_gripper_command has no trajectory point",
                )
            })?;
        if !angle.is_finite() {
            return Err(refuse(S::InvalidRequest, "claw angle is not finite"));
        }
        let max_force = self.driver.robot.config.max_force;
        let force = match c.maximum_torque {
            Some(t) if t.is_finite() && t > 0.0 => (t / CLAW_LEVER).min(max_force),
            Some(_) => return Err(refuse(S::InvalidRequest, "maximum_torque must be positive")),
            None => max_force,
        };
        let fraction = (angle / CLAW_OPEN_ANGLE).clamp(0.0, 1.0);
        let due = self.sim_time()
            + if fraction <= 0.01 {
                CLAW_CLOSE_TIME
            } else {
                CLAW_OPEN_TIME
            };
        Ok(Gripper {
            fraction,
            force,
            due,
            applied: false,
        })
    }

    /// Starts a validated command: each part overrides the active one of its kind.
    fn start(&mut self, cmd: Command) -> u32 {
        let id = self.next_command;
        self.next_command += 1;
        let mut mark = |slot: &mut Option<u32>, which: fn(&mut Command)| {
            if let Some(old) = slot.replace(id) {
                if let Some(c) = self.commands.get_mut(&old) {
                    which(c);
                }
            }
        };
        if cmd.mobility.is_some() || cmd.full_body.is_some() {
            mark(&mut self.mobility, |c| {
                if let Some(p) = c.mobility.as_mut() {
                    p.overridden = true
                }
            });
        }
        if cmd.arm.is_some() || cmd.full_body.is_some() {
            mark(&mut self.arm, |c| {
                if let Some(p) = c.arm.as_mut() {
                    p.overridden = true
                }
            });
        }
        if cmd.gripper.is_some() {
            mark(&mut self.gripper, |c| {
                if let Some(p) = c.gripper.as_mut() {
                    p.overridden = true
                }
            });
        }
        if cmd.full_body.is_some() {
            mark(&mut self.full_body, |c| {
                if let Some(p) = c.full_body.as_mut() {
                    p.overridden = true
                }
            });
        }
        let now = self.sim_time();
        if let Some(fb) = &cmd.full_body {
            self.driver.robot.stop();
            self.mobility = None;
            self.arm = None;
            if let FullBody::SafePowerOff = fb.kind {
                if self.power != Power::Off {
                    self.stand = Stand::SittingDown {
                        done: now + STAND_TIME,
                    };
                    self.power = Power::PoweringOff {
                        done: now + STAND_TIME,
                    };
                }
            }
        }
        if let Some(m) = &cmd.mobility {
            match m.kind {
                Mobility::Stand | Mobility::Velocity { .. } => {
                    // A walking command stands the robot up first, as Spot does.
                    if matches!(self.stand, Stand::Sitting | Stand::SittingDown { .. }) {
                        self.stand = Stand::StandingUp {
                            done: now + STAND_TIME,
                        };
                    }
                }
                Mobility::Sit => {
                    if matches!(self.stand, Stand::Standing | Stand::StandingUp { .. }) {
                        self.stand = Stand::SittingDown {
                            done: now + STAND_TIME,
                        };
                    }
                }
                Mobility::Stop => {}
            }
        }
        if let Some(a) = &cmd.arm {
            match &a.kind {
                Arm::Named { goal, .. } => {
                    let _ = self.driver.robot.command_hand(*goal);
                }
                Arm::Cartesian { goal, stalled } => {
                    if *stalled {
                        self.driver.robot.stop_hand();
                    } else {
                        let _ = self.driver.robot.command_hand(*goal);
                    }
                }
                Arm::Stop => self.driver.robot.stop_hand(),
            }
        }
        self.commands.insert(id, cmd);
        // Old commands' feedback stays answerable for a while, not for ever.
        if self.commands.len() > 4096 {
            let keep = [self.mobility, self.arm, self.gripper, self.full_body];
            let mut ids: Vec<u32> = self.commands.keys().copied().collect();
            ids.sort_unstable();
            for old in ids.into_iter().take(2048) {
                if !keep.contains(&Some(old)) {
                    self.commands.remove(&old);
                }
            }
        }
        self.apply_base_velocity();
        id
    }

    /// `RobotCommandFeedback` for a command id, `None` for an unknown id.
    pub fn feedback(&self, id: u32) -> Option<api::RobotCommandFeedback> {
        use api::robot_command_feedback_status::Status as St;
        let c = self.commands.get(&id)?;
        let now = self.sim_time();
        let r = &self.driver.robot;
        if let Some(fb) = &c.full_body {
            use api::full_body_command::feedback::Feedback as F;
            let feedback = match fb.kind {
                FullBody::Stop => F::StopFeedback(Default::default()),
                FullBody::SafePowerOff => {
                    use api::safe_power_off_command::feedback::Status;
                    F::SafePowerOffFeedback(api::safe_power_off_command::Feedback {
                        status: if self.power == Power::Off {
                            Status::PoweredOff
                        } else {
                            Status::InProgress
                        } as i32,
                    })
                }
            };
            let status = if fb.overridden {
                St::CommandOverridden
            } else {
                St::Processing
            };
            return Some(api::RobotCommandFeedback {
                command: Some(api::robot_command_feedback::Command::FullBodyFeedback(
                    api::full_body_command::Feedback {
                        feedback: Some(feedback),
                        status: status as i32,
                    },
                )),
            });
        }
        let mut sync = api::synchronized_command::Feedback::default();
        if let Some(m) = &c.mobility {
            use api::mobility_command::feedback::Feedback as F;
            let (feedback, mut status) = match &m.kind {
                Mobility::Stand => {
                    use api::stand_command::feedback::{StandingState, Status};
                    let standing = self.stand == Stand::Standing;
                    (
                        F::StandFeedback(api::stand_command::Feedback {
                            status: if standing {
                                Status::IsStanding
                            } else {
                                Status::InProgress
                            } as i32,
                            standing_state: StandingState::StandingControlled as i32,
                        }),
                        St::Processing,
                    )
                }
                Mobility::Sit => {
                    use api::sit_command::feedback::Status;
                    (
                        F::SitFeedback(api::sit_command::Feedback {
                            status: if self.stand == Stand::Sitting {
                                Status::IsSitting
                            } else {
                                Status::InProgress
                            } as i32,
                        }),
                        St::Processing,
                    )
                }
                Mobility::Velocity { request, end, .. } => (
                    F::Se2VelocityFeedback(api::se2_velocity_command::Feedback {
                        request_information: Some(request.clone()),
                    }),
                    if now >= *end - 1e-9 {
                        St::CommandTimedOut
                    } else {
                        St::Processing
                    },
                ),
                Mobility::Stop => (F::StopFeedback(Default::default()), St::Processing),
            };
            if m.overridden {
                status = St::CommandOverridden;
            }
            sync.mobility_command_feedback = Some(api::mobility_command::Feedback {
                feedback: Some(feedback),
                status: status as i32,
            });
        }
        if let Some(a) = &c.arm {
            use api::arm_command::feedback::Feedback as F;
            let settled = r.hand_settled();
            let feedback = match &a.kind {
                Arm::Named { goal, .. } => {
                    use api::named_arm_positions_command::feedback::Status;
                    let at = settled && distance(&r.t_base_hand, goal).0 < 1e-3;
                    F::NamedArmPositionFeedback(api::named_arm_positions_command::Feedback {
                        status: if at {
                            Status::Complete
                        } else {
                            Status::InProgress
                        } as i32,
                    })
                }
                Arm::Cartesian { goal, stalled } => {
                    use api::arm_cartesian_command::feedback::Status;
                    let (d_pos, d_rot) = distance(&r.t_base_hand, goal);
                    let status = if *stalled {
                        Status::TrajectoryStalled
                    } else if a.overridden && !(settled && d_pos < 1e-3) {
                        Status::TrajectoryCancelled
                    } else if settled && d_pos < 1e-3 {
                        Status::TrajectoryComplete
                    } else {
                        Status::InProgress
                    };
                    F::ArmCartesianFeedback(api::arm_cartesian_command::Feedback {
                        status: status as i32,
                        measured_pos_tracking_error: 0.0,
                        measured_rot_tracking_error: 0.0,
                        measured_pos_distance_to_goal: d_pos,
                        measured_rot_distance_to_goal: d_rot,
                    })
                }
                Arm::Stop => F::ArmStopFeedback(Default::default()),
            };
            sync.arm_command_feedback = Some(api::arm_command::Feedback {
                feedback: Some(feedback),
                status: if a.overridden {
                    St::CommandOverridden
                } else {
                    St::Processing
                } as i32,
            });
        }
        if let Some(g) = &c.gripper {
            use api::claw_gripper_command::feedback::Status;
            let status = if !g.kind.applied {
                Status::InProgress
            } else if r.grip().holding && g.kind.fraction <= 0.01 {
                Status::ApplyingForce
            } else {
                Status::AtGoal
            };
            sync.gripper_command_feedback = Some(api::gripper_command::Feedback {
                command: Some(
                    api::gripper_command::feedback::Command::ClawGripperFeedback(
                        api::claw_gripper_command::Feedback {
                            status: status as i32,
                        },
                    ),
                ),
                status: if g.overridden {
                    St::CommandOverridden
                } else {
                    St::Processing
                } as i32,
            });
        }
        Some(api::RobotCommandFeedback {
            command: Some(api::robot_command_feedback::Command::SynchronizedFeedback(
                sync,
            )),
        })
    }

    // ---- state ----------------------------------------------------------

    /// `RobotState` at this instant.
    #[allow(deprecated)] // estimated_end_effector_force_in_hand: still what clients read
    pub fn robot_state(&self, wall: Instant) -> api::RobotState {
        let now = convert::timestamp(self.robot_time());
        let r = &self.driver.robot;
        let motor = match self.power {
            Power::Off => motor_power::OFF,
            Power::On => motor_power::ON,
            Power::PoweringOn { .. } => motor_power::POWERING_ON,
            Power::PoweringOff { .. } => motor_power::POWERING_OFF,
        };
        let (level, why) = self.estop.level(wall);
        let estopped = level != api::EstopStopLevel::EstopLevelNone as i32;
        let [vx, vy, wz] = r.velocity();
        let yaw = motion_pose(&r.t_odom_base)[2];
        let (s, c) = yaw.sin_cos();
        let velocity_in_odom = api::Se3Velocity {
            linear: Some(api::Vec3 {
                x: c * vx - s * vy,
                y: s * vx + c * vy,
                z: 0.0,
            }),
            angular: Some(api::Vec3 {
                x: 0.0,
                y: 0.0,
                z: wz,
            }),
        };
        let grip = r.grip();
        let max_opening = r.config.max_opening.max(1e-9);
        let stowed =
            r.hand_settled() && distance(&r.t_base_hand, &kitpick_sim::robot::stow_pose()).0 < 1e-3;
        let mut faults = Vec::new();
        if let Some(what) = &r.collided {
            faults.push(api::SystemFault {
                name: "base_collision".into(),
                onset_timestamp: Some(now),
                error_message: format!("the base stopped against {what}"),
                severity: api::system_fault::Severity::Warn as i32,
                ..Default::default()
            });
        }
        api::RobotState {
            power_state: Some(api::PowerState {
                timestamp: Some(now),
                motor_power_state: motor,
                motor_power_error_message: self.power_error.clone(),
                shore_power_state: 2,
                robot_power_state: api::power_state::RobotPowerState::On as i32,
                payload_ports_power_state: api::power_state::PayloadPortsPowerState::On as i32,
                wifi_radio_power_state: api::power_state::WifiRadioPowerState::On as i32,
                locomotion_charge_percentage: Some(100.0),
                locomotion_estimated_runtime: Some(convert::duration(5400.0)),
            }),
            estop_states: vec![api::EStopState {
                timestamp: Some(now),
                name: "software_estop".into(),
                r#type: api::e_stop_state::Type::Software as i32,
                state: if estopped {
                    api::e_stop_state::State::Estopped
                } else {
                    api::e_stop_state::State::NotEstopped
                } as i32,
                state_description: why,
            }],
            kinematic_state: Some(api::KinematicState {
                acquisition_timestamp: Some(now),
                transforms_snapshot: Some(self.snapshot()),
                velocity_of_body_in_odom: Some(velocity_in_odom),
                // No visual odometry is simulated: `vision` moves with `odom`.
                velocity_of_body_in_vision: Some(velocity_in_odom),
                ..Default::default()
            }),
            manipulator_state: Some(api::ManipulatorState {
                gripper_open_percentage: (grip.opening / max_opening * 100.0).clamp(0.0, 100.0),
                is_gripper_holding_item: grip.holding,
                // The jaws squeeze along the hand's y axis.
                estimated_end_effector_force_in_hand: Some(api::Vec3 {
                    x: 0.0,
                    y: grip.force,
                    z: 0.0,
                }),
                estimated_end_effector_wrench_in_end_effector: Some(api::Wrench {
                    force: Some(api::Vec3 {
                        x: 0.0,
                        y: grip.force,
                        z: 0.0,
                    }),
                    torque: Some(api::Vec3::default()),
                }),
                stow_state: if stowed {
                    api::manipulator_state::StowState::StowstateStowed
                } else {
                    api::manipulator_state::StowState::StowstateDeployed
                } as i32,
                carry_state: api::manipulator_state::CarryState::CarriableAndStowable as i32,
                ..Default::default()
            }),
            system_fault_state: Some(api::SystemFaultState {
                faults,
                ..Default::default()
            }),
            behavior_fault_state: Some(api::BehaviorFaultState::default()),
            ..Default::default()
        }
    }
}

/// Position (m) and rotation (rad) distance between two poses.
fn distance(a: &Pose, b: &Pose) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use kitpick_sim::{Scenario, World};
    use std::time::Duration;

    fn velocity_command(end_time: f64) -> api::mobility_command::Request {
        api::mobility_command::Request {
            command: Some(api::mobility_command::request::Command::Se2VelocityRequest(
                api::se2_velocity_command::Request {
                    end_time: Some(convert::timestamp(end_time)),
                    se2_frame_name: "body".into(),
                    ..Default::default()
                },
            )),
            ..Default::default()
        }
    }

    /// A velocity command is judged on the robot clock when it arrived, not
    /// after the request waited for the model: one that arrived in time is
    /// taken even when the model's clock has passed its end since.
    #[test]
    fn a_velocity_command_is_judged_when_it_arrived() {
        let epoch = 1.0e9;
        let world = World::new(&Scenario::default_scenario(), 1);
        let mut m = SpotModel::new(SimDriver::new(world, 1), epoch, 1, Duration::from_secs(5));
        m.advance_to(2.0, Instant::now());
        let now = m.robot_time();
        let late = velocity_command(now - 0.1);
        assert!(m.mobility_part(&late, true, now - 0.3).is_ok());
        let refused = m.mobility_part(&late, true, now).unwrap_err();
        assert_eq!(refused.status, api::robot_command_response::Status::Expired);
    }
}
