//! The mission's settings: every tolerance, distance, timeout and threshold
//! named, with its unit and why, defaulted to the values the simulator's
//! evaluation was measured with.

use super::*;

/// What to do after a line failed twice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnFailure {
    /// Go on with the next line (the kit is marked incomplete).
    Continue,
    /// Stop the order.
    Stop,
}

/// Mission settings (written into each order's `order_received` record, so
/// a run can be reproduced; loadable from TOML, every field defaulted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MissionConfig {
    /// Control and safety tick, seconds.
    pub tick: f64,
    /// Attempts per objective (the study: one retry).
    pub attempts: u32,
    /// After a line failed.
    pub on_failure: OnFailure,
    /// Base stand-off in front of rack and trolley markers, metres.
    pub standoff: f64,
    /// Hand camera distance in front of the location marker, metres.
    pub hand_standoff: f64,
    /// Hand camera height above the board for localization, metres.
    pub localize_lift: f64,
    /// Gripper force, newtons.
    pub grasp_force: f64,
    /// Lowest accepted localization confidence.
    pub min_confidence: f64,
    /// Base speed far from goals, m/s.
    pub cruise_speed: f64,
    /// Longest protective stop before the line is given up, seconds.
    pub max_stop: f64,
    /// Store evidence images and frames in the journal.
    pub evidence: bool,
    /// The behaviours' tolerances, distances, timeouts and thresholds.
    pub behaviour: BehaviourConfig,
}

/// The tolerances, distances, timeouts and thresholds of the behaviours,
/// each with its unit and why it has its value (the defaults are the
/// values the simulator's evaluation was measured with).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BehaviourConfig {
    /// Longest drive to one goal, seconds of motion (protective stops not
    /// counted): a base that has not arrived by then is stuck.
    pub navigation_timeout_s: f64,
    /// Longest hand motion to one target, seconds (stops not counted).
    pub arm_timeout_s: f64,
    /// Clearance of the base's centre from known obstacles in the planner,
    /// metres: half the base's diagonal plus a margin.
    pub planner_clearance_m: f64,
    /// Approach point's distance out from a rack or trolley marker, metres:
    /// far enough that the whole marker is in the front cameras' view.
    pub approach_distance_m: f64,
    /// Approach point's angle off the marker's axis, degrees: seen at an
    /// angle, the marker's pose has no planar ambiguity.
    pub approach_angle_deg: f64,
    /// Angle of the refinement stop on the way in, degrees.
    pub refine_angle_deg: f64,
    /// Refinement stop's distance beyond the stand-off, metres.
    pub refine_extra_m: f64,
    /// How far the base turns each way to look for a marker not seen from
    /// the approach point, radians.
    pub look_around_rad: f64,
    /// Ambiguity ratio (IPPE) above which a marker pose's normal is not
    /// trusted (the prior's is used).
    pub ambiguity_limit: f64,
    /// A rack or trolley marker's normal further than this from the site
    /// map's direction is not trusted either (the map's is used), radians: a
    /// single view at an angle can pick IPPE's wrong solution with a low
    /// ambiguity ratio, and a bent shelf front tilts its marker; racks stand
    /// as mapped to within a few degrees.
    pub max_normal_deviation_rad: f64,
    /// Distance head-on in front of a marker's expected place from which it
    /// is looked for again when the approach point did not show it, metres:
    /// closer and square on, a worn or shadowed marker has more pixels per
    /// bit and no shear.
    pub closer_look_m: f64,
    /// Find a rack from its location markers (at their layout positions)
    /// when its own marker is not read: one covered marker would otherwise
    /// lose every line at the rack.
    pub rack_from_location_markers: bool,
    /// Take a shelf location from the rack's measured frame and the layout
    /// when its marker is not read (worn, covered): the localizer still
    /// measures the container itself, and the alignment record says the
    /// marker did not confirm the location.
    pub location_from_layout: bool,
    /// Find the trolley from the front body cameras' depth when its marker
    /// is not read from anywhere (a sticker over a corner, a shadow edge
    /// across a worn marker): its front, as wide as the site's `size`, in
    /// the plane the map puts it. The navigation records say so.
    pub trolley_from_depth: bool,
    /// Accepted distance and lateral error in front of a marker, metres.
    pub settle_tolerance_m: f64,
    /// Drive-and-measure rounds to settle in front of a marker.
    pub settle_tries: u32,
    /// Accepted change of the location marker's position between two hand
    /// views for the alignment to count as settled, metres.
    pub align_settle_m: f64,
    /// Hand-view rounds to settle in front of the location marker.
    pub align_tries: u32,
    /// How much farther back the hand camera looks on a localization retry, metres.
    pub localize_retry_back_m: f64,
    /// How far above the registered front's top edge the hand camera looks
    /// down at its middle on a localization retry, metres (0: level, as the
    /// first look). A glossy front's specular highlight, where a ToF camera
    /// saturates, lies where the front faces the camera; from above the top
    /// edge it falls off the front.
    pub localize_retry_above_m: f64,
    /// Accepted difference of the found container's width from the registered one, metres.
    pub width_tolerance_m: f64,
    /// Accepted difference of its height, metres (the lip makes it vary more).
    pub height_tolerance_m: f64,
    /// Pre-grasp pose's distance back from the grasp along the approach, metres.
    pub pregrasp_back_m: f64,
    /// Lowest grip force accepted, as a share of the commanded force: less
    /// means the lip sits on the jaw tips.
    pub min_grip_ratio: f64,
    /// Lift after the grasp, metres: clears the lip of the shelf.
    pub lift_m: f64,
    /// Retraction out of the shelf after the lift, metres.
    pub retract_m: f64,
    /// Base's distance in front of the trolley marker for the place, metres
    /// (closer than the stand-off: the far slots must be in reach).
    pub trolley_reach_m: f64,
    /// Depth points on a container-high surface over the slot that verify a place.
    pub place_min_points: usize,
    /// Height above its grasp pose at which a container put back on its
    /// shelf is released, metres: the board is found from the rack marker
    /// again (not the location marker the held container hides), so the
    /// release allows for that marker's error instead of pressing the
    /// container into the board.
    pub release_above_m: f64,
    /// Accepted distance of a container put back from where it was picked,
    /// as the hand depth camera finds it, metres: within it, it stands on its location.
    pub return_tolerance_m: f64,
}

impl Default for BehaviourConfig {
    fn default() -> Self {
        Self {
            navigation_timeout_s: 90.0,
            arm_timeout_s: 30.0,
            planner_clearance_m: 0.62,
            approach_distance_m: 2.2,
            approach_angle_deg: 30.0,
            refine_angle_deg: 15.0,
            refine_extra_m: 0.6,
            look_around_rad: 0.35,
            ambiguity_limit: 0.5,
            max_normal_deviation_rad: 10f64.to_radians(),
            closer_look_m: 1.4,
            rack_from_location_markers: true,
            location_from_layout: true,
            trolley_from_depth: true,
            settle_tolerance_m: 0.03,
            settle_tries: 3,
            align_settle_m: 0.004,
            align_tries: 3,
            localize_retry_back_m: 0.05,
            localize_retry_above_m: 0.07,
            width_tolerance_m: 0.03,
            height_tolerance_m: 0.04,
            pregrasp_back_m: 0.12,
            min_grip_ratio: 0.8,
            lift_m: 0.04,
            retract_m: 0.3,
            trolley_reach_m: 0.66,
            place_min_points: 150,
            release_above_m: 0.01,
            return_tolerance_m: 0.05,
        }
    }
}

impl Default for MissionConfig {
    fn default() -> Self {
        Self {
            tick: 0.1,
            attempts: 2,
            on_failure: OnFailure::Continue,
            standoff: 1.0,
            hand_standoff: 0.3,
            localize_lift: 0.12,
            grasp_force: 40.0,
            min_confidence: 0.5,
            cruise_speed: 0.8,
            max_stop: 300.0,
            evidence: true,
            behaviour: BehaviourConfig::default(),
        }
    }
}
