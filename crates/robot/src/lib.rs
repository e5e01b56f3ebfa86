//! The robot interface of kitpick: everything the kitting mission needs
//! from a mobile manipulator, and nothing else. The built-in warehouse
//! simulator implements it (`kitpick_sim::SimDriver`); a driver for a real
//! robot implements the same trait and the mission runs unchanged.
//!
//! # Mapping to Boston Dynamics Spot
//!
//! | kitpick | Spot SDK (gRPC) | spot_ros2 |
//! |---|---|---|
//! | [`Robot::command_base_velocity`] | `RobotCommandBuilder.synchro_velocity_command` (body frame, `end_time` a few hundred ms ahead) | `/cmd_vel` |
//! | [`Robot::odometry`] | `RobotStateClient.get_robot_state()` → `kinematic_state.transforms_snapshot`, frame `odom` → `body` | `/odometry` |
//! | [`Robot::command_hand`] | `ArmCartesianCommand` (`root_frame_name = "body"`, `pose_trajectory_in_task` with one point, `max_linear_velocity`) | `/arm_pose_commands` action |
//! | [`Robot::hand_pose`] | `transforms_snapshot`, `body` → `hand` | `/tf` (`body` → `hand`) |
//! | [`Robot::close_gripper`] / [`Robot::open_gripper`] | `ClawGripperCommand` (`trajectory` to 0 / 1, `maximum_torque`) | `/close_gripper`, `/open_gripper` services |
//! | [`GripperState::holding`] | `manipulator_state.is_gripper_holding_item` | `/status/manipulator_state` |
//! | [`GripperState::force`] | `manipulator_state.estimated_end_effector_force_in_hand` (magnitude) | same |
//! | [`Robot::capture`] | `ImageClient.get_image_from_sources`: `frontleft_fisheye_image`, `frontleft_depth`, …, `hand_image`, `hand_depth` (with `pinhole` intrinsics and `transforms_snapshot`) | `/camera/*/image`, `/depth/*/image` |
//! | [`Robot::stop`] | `RobotCommandBuilder.stop_command()` (and `ArmStopCommand`) | `/stop` service |
//! | [`Robot::wait`] | sleep (the real clock runs by itself) | — |
//!
//! Frames: `odom` is the odometry frame (fixed in the world, drifting
//! relative to it); `base` is on the floor below the body centre, x forward,
//! y left, z up; `hand` is the tool centre point between the jaw tips, x out
//! of the gripper, y left, z up. Camera optical frames: x right, y down, z forward.

use image::GrayImage;
use kitpick_cloud::PointCloud;
use kitpick_geometry::{PinholeIntrinsics, Pose};

/// The hand folded over the body (base frame): where the arm rests while
/// the base drives, on the simulator and on a Spot alike.
pub fn stow_pose() -> Pose {
    Pose::translation(0.0, 0.0, 0.8)
}

/// Cameras the mission uses, by role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraId {
    /// Body camera, front left.
    FrontLeft,
    /// Body camera, front right.
    FrontRight,
    /// Body camera, left side.
    Left,
    /// Body camera, right side.
    Right,
    /// Body camera, rear.
    Back,
    /// The hand camera (greyscale image and time-of-flight depth).
    Hand,
}

impl CameraId {
    /// The five body cameras.
    pub const BODY: [CameraId; 5] = [
        CameraId::FrontLeft,
        CameraId::FrontRight,
        CameraId::Left,
        CameraId::Right,
        CameraId::Back,
    ];

    /// Spot's image source name of the greyscale image.
    pub fn spot_image_source(self) -> &'static str {
        match self {
            CameraId::FrontLeft => "frontleft_fisheye_image",
            CameraId::FrontRight => "frontright_fisheye_image",
            CameraId::Left => "left_fisheye_image",
            CameraId::Right => "right_fisheye_image",
            CameraId::Back => "back_fisheye_image",
            CameraId::Hand => "hand_image",
        }
    }

    /// Spot's image source name of the depth image.
    pub fn spot_depth_source(self) -> &'static str {
        match self {
            CameraId::FrontLeft => "frontleft_depth",
            CameraId::FrontRight => "frontright_depth",
            CameraId::Left => "left_depth",
            CameraId::Right => "right_depth",
            CameraId::Back => "back_depth",
            CameraId::Hand => "hand_depth",
        }
    }
}

/// What to capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Capture {
    /// The greyscale image.
    Grey,
    /// The greyscale image, to find fiducial markers in and nothing else:
    /// a simulator may render only the markers' surroundings exactly (what
    /// a detector reads) and the rest coarsely; a real camera gives its
    /// whole image, as for [`Capture::Grey`].
    GreyForMarkers,
    /// The depth image as an organized cloud.
    Depth,
    /// Depth decimated by this factor per axis (for monitoring at a lower
    /// cost; a real driver may capture full depth and decimate).
    DepthDecimated(u32),
}

/// An image with everything needed to use it geometrically.
#[derive(Debug, Clone)]
pub struct GreyFrame {
    /// The image.
    pub image: GrayImage,
    /// Intrinsics (pinhole, distortion removed).
    pub intrinsics: PinholeIntrinsics,
    /// Camera optical frame in the base frame at capture time.
    pub t_base_camera: Pose,
    /// Capture time, seconds on the robot clock.
    pub stamp: f64,
}

/// A depth frame as an organized cloud in the camera optical frame.
#[derive(Debug, Clone)]
pub struct DepthFrame {
    /// Points (NaN where there is no depth).
    pub cloud: PointCloud,
    /// Intrinsics.
    pub intrinsics: PinholeIntrinsics,
    /// Camera optical frame in the base frame at capture time.
    pub t_base_camera: Pose,
    /// Capture time, seconds on the robot clock.
    pub stamp: f64,
}

/// A captured frame.
#[derive(Debug, Clone)]
pub enum Frame {
    /// Greyscale.
    Grey(GreyFrame),
    /// Depth.
    Depth(DepthFrame),
}

/// Gripper feedback.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GripperState {
    /// Something is between the jaws.
    pub holding: bool,
    /// Force the jaws press with, newtons.
    pub force: f64,
    /// Jaw opening, metres.
    pub opening: f64,
}

/// Robot state summary.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RobotState {
    /// Robot clock, seconds.
    pub time: f64,
    /// Base pose in the odometry frame.
    pub t_odom_base: [f64; 3],
    /// Base velocity (vx, vy, wz) in the base frame.
    pub velocity: [f64; 3],
    /// The arm is still moving to its last target.
    pub arm_moving: bool,
    /// Gripper feedback.
    pub gripper: GripperState,
    /// Set when the base stopped against an obstacle, or, starting with
    /// [`ARM_COLLISION_FAULT`], when the arm (its gripper or the load it
    /// holds) stopped against something.
    pub fault: Option<String>,
}

/// How [`RobotState::fault`] starts when the arm, not the base, ran into
/// something; the rest says what hit what ("gripper hit container C-1002").
pub const ARM_COLLISION_FAULT: &str = "arm collision: ";

/// Why a robot call failed.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotError {
    /// A hand pose outside the arm's reach.
    OutOfReach(String),
    /// The arm left its path by more than the allowed tracking error.
    Tracking(String),
    /// A camera gave no frame (or only an old one).
    Camera(String),
    /// The base hit something.
    Collision(String),
    /// Anything else the driver reports.
    Driver(String),
}

impl std::fmt::Display for RobotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RobotError::OutOfReach(s) => write!(f, "out of reach: {s}"),
            RobotError::Tracking(s) => write!(f, "tracking error: {s}"),
            RobotError::Camera(s) => write!(f, "camera: {s}"),
            RobotError::Collision(s) => write!(f, "collision: {s}"),
            RobotError::Driver(s) => write!(f, "driver: {s}"),
        }
    }
}

impl std::error::Error for RobotError {}

/// Everything the kitting mission needs from a robot.
///
/// Commands return at once; the robot executes them while time passes
/// ([`Robot::wait`]). The mission polls state between waits.
pub trait Robot {
    /// Robot ID for the journal.
    fn id(&self) -> String;
    /// Current robot clock, seconds.
    fn now(&self) -> f64;
    /// Lets `dt` seconds pass (the simulator steps its world; a real driver sleeps).
    fn wait(&mut self, dt: f64);
    /// Base velocity command in the base frame (m/s, m/s, rad/s), held until the next command.
    fn command_base_velocity(&mut self, vx: f64, vy: f64, wz: f64);
    /// Odometry: base pose in the odometry frame as (x, y, yaw).
    fn odometry(&self) -> [f64; 3];
    /// Moves the hand along a straight line to `t_base_hand`; fails at once
    /// when the pose is out of reach.
    fn command_hand(
        &mut self,
        t_base_hand: Pose,
        max_tracking_error: f64,
    ) -> Result<(), RobotError>;
    /// Current hand pose in the base frame.
    fn hand_pose(&self) -> Pose;
    /// Whether the hand is still moving to its last target.
    fn arm_moving(&self) -> bool;
    /// Closes the gripper with at most `force` newtons; returns the feedback once closed.
    fn close_gripper(&mut self, force: f64) -> GripperState;
    /// Opens the gripper fully (releasing what it holds).
    fn open_gripper(&mut self);
    /// Current gripper feedback.
    fn gripper(&self) -> GripperState;
    /// Captures a frame from a camera.
    fn capture(&mut self, camera: CameraId, what: Capture) -> Result<Frame, RobotError>;
    /// Stops base and arm at once (protective stop).
    fn stop(&mut self);
    /// State summary.
    fn state(&self) -> RobotState;
    /// Whether the robot can still be commanded: `Err` once its link, its
    /// lease or its E-Stop is lost (a real robot's driver reports it within
    /// a second), which ends the run (it continues with the journal later).
    /// The simulator is always reachable.
    fn health(&self) -> Result<(), RobotError> {
        Ok(())
    }
    /// Simulation only: the true grasp pose of a container (by label) in the
    /// base frame, for measuring localization errors. Real robots return `None`.
    fn ground_truth_grasp(&self, _label: &str) -> Option<Pose> {
        None
    }
}
