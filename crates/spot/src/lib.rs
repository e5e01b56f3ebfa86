//! kitpick's driver for a Boston Dynamics Spot with arm: [`SpotRobot`]
//! implements [`kitpick_robot::Robot`] over Spot's gRPC API, so the kitting
//! mission runs unchanged on a robot (or on `kitpick sim serve --spot`).
//!
//! # Start-up
//! [`SpotRobot::connect`] runs, in the order Spot needs, each step failing
//! with a [`StartError`] that names it: authenticate, directory, time sync
//! (kept running), E-Stop endpoint registered and checked in (or an external
//! E-Stop client's state checked), lease acquired (or taken) and retained,
//! power on, stand, arm unstow. Background tasks keep the E-Stop check-ins,
//! the lease, the token and the time sync alive; whatever goes wrong in them
//! becomes the robot's fault, which the mission sees at its next tick.
//!
//! # Frames and units
//! kitpick's `base` is on the floor below Spot's `body`, axes as `flat_body`
//! (x forward, y left, z up, gravity-aligned): `T_flat_body_base` is a
//! translation by the body height down (from the `gpe` ground frame when the
//! robot sends one, else [`kitpick_spot_api::spot::NOMINAL_BODY_HEIGHT`]).
//! kitpick's `hand` is Spot's `hand` (tool centre between the jaw tips, x out
//! of the gripper). Odometry is `odom` → `body` projected to the floor (x, y,
//! yaw). Camera poses come from each image's own `transforms_snapshot` at its
//! acquisition time. The mission's clock is the robot clock (seconds since
//! the driver connected); command end times are robot times.
//!
//! | kitpick | Spot |
//! |---|---|
//! | base velocity | `se2_velocity_request` in `body`, `end_time` 0.6 s ahead (the base stops by itself when the mission stops commanding) |
//! | hand move | `arm_cartesian_command` in `flat_body` with `max_pos_tracking_error`; out of reach = the arm stalls |
//! | gripper close / open | `claw_gripper_command` to 0 / fully open, `maximum_torque` = force × [`kitpick_spot_api::spot::CLAW_LEVER`] |
//! | holding, force | `is_gripper_holding_item`, ‖`estimated_end_effector_force_in_hand`‖ |
//! | captures | `GetImage`: greyscale RAW U8, depth RAW U16 with `depth_scale`; decimated depth with `resize_ratio` |
//! | stop | mobility stop + arm stop |

pub mod clock;
mod link;
pub mod url;

pub use link::{EstopMode, SpotConfig, SpotRobot, StartError, Step};
pub use url::SpotUrl;
