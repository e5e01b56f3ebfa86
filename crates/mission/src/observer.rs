//! What the mission shows an observer as it works — a recording, a live
//! view: the robot's pose, every image and depth frame it used, the markers
//! it found, its plans, each localization, each safety check and every
//! journal record.
//!
//! The mission calls an observer only when one is attached
//! ([`crate::Mission::observe_with`]) and hands it borrowed data, so a run
//! without one spends nothing on it. Every method has an empty default: an
//! observer implements what it shows.

use crate::site::SiteMap;
use kitpick_geometry::Pose;
use kitpick_journal::Record;
use kitpick_perception::Localization;
use kitpick_robot::{CameraId, DepthFrame, GreyFrame};
use kitpick_safety::CheckResult;

/// One localization as the mission saw it (accepted or not).
#[derive(Debug, Clone, Copy)]
pub struct LocalizationSeen<'a> {
    /// Robot clock, seconds (the time the journal gives its record).
    pub stamp: f64,
    /// Order line.
    pub line: Option<u32>,
    /// The depth frame it ran on.
    pub frame: &'a DepthFrame,
    /// What the perception found.
    pub result: &'a Localization,
    /// The grasp pose in the base frame, when a container front was found.
    pub t_base_grasp: Option<Pose>,
    /// Simulation: the true grasp pose in the base frame.
    pub truth_t_base_grasp: Option<Pose>,
    /// Whether the mission accepted it (confidence, size and place checked).
    pub accepted: bool,
}

/// Receives what the mission does; see the module docs.
#[allow(unused_variables)]
pub trait Observer {
    /// The site map (racks, trolley, slots), once at the start of a run.
    fn site(&mut self, stamp: f64, site: &SiteMap) {}
    /// The robot at a control tick: base in the odometry frame, hand in the base frame.
    fn robot_state(&mut self, stamp: f64, t_odom_base: &Pose, t_base_hand: &Pose) {}
    /// A greyscale image the mission captured (to find markers).
    fn grey(&mut self, camera: CameraId, frame: &GreyFrame) {}
    /// A full depth frame the mission captured (to localize a container).
    fn depth(&mut self, camera: CameraId, frame: &DepthFrame) {}
    /// A marker found, its pose in the odometry frame.
    fn marker(&mut self, stamp: f64, id: u32, t_odom_marker: &Pose) {}
    /// A planned base path in the odometry frame (x, y way points), from the base's position.
    fn plan(&mut self, stamp: f64, path: &[[f64; 2]]) {}
    /// A localization, with its result.
    fn localization(&mut self, seen: &LocalizationSeen<'_>) {}
    /// A safety check, with the depth frame of the camera that saw the
    /// nearest person (when it had one).
    fn safety(&mut self, stamp: f64, check: &CheckResult, frame: Option<&DepthFrame>) {}
    /// A journal record as written (with its sequence number and hash).
    fn record(&mut self, stamp: f64, record: &Record) {}
}
