//! Facts about Spot and its arm that both sides of the API need: frame
//! names and the geometry behind the claw gripper's commands.

/// Distance from the wrist (`arm0.link_wr1`) to the `hand` frame along its
/// x axis, metres: Spot's default `wrist_tform_tool`.
pub const WRIST_TO_HAND: f64 = 0.19557;
/// Claw joint angle of a fully open gripper, radians (closed = 0), as the
/// SDK's `claw_gripper_open_fraction_command` uses it.
pub const CLAW_OPEN_ANGLE: f64 = -std::f64::consts::FRAC_PI_2;
/// Lever from the claw joint to where the jaws meet a container's lip,
/// metres: turns a grip force (N) into the claw's `maximum_torque` (N·m).
pub const CLAW_LEVER: f64 = 0.1;
/// Jaw opening of the fully open claw, metres (as the simulated claw; a
/// `gripper_open_percentage` of 100).
pub const CLAW_MAX_OPENING: f64 = 0.09;
/// Nominal height of the `body` frame above the ground when standing,
/// metres, used where the robot reports no ground frame.
pub const NOMINAL_BODY_HEIGHT: f64 = 0.5;
/// `PowerCommandRequest.request` to cut motor power (the generated enum
/// keeps only the deprecated alias `REQUEST_OFF` of this value).
pub const REQUEST_OFF_MOTORS: i32 = 1;
/// `PowerCommandRequest.request` to power the motors on.
pub const REQUEST_ON_MOTORS: i32 = 2;
/// `PowerState.motor_power_state` values (aliased in the generated enum).
pub mod motor_power {
    /// Off.
    pub const OFF: i32 = 1;
    /// On.
    pub const ON: i32 = 2;
    /// Powering on.
    pub const POWERING_ON: i32 = 3;
    /// Powering off.
    pub const POWERING_OFF: i32 = 4;
    /// Error.
    pub const ERROR: i32 = 5;
}
