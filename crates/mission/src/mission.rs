//! The kitting mission: the study's sequence of objectives per order line —
//! navigate to the rack by its marker, align to the shelf location, localize
//! the container, pick it, navigate to the trolley, place it in its slot —
//! each with its own success check, one retry from the last good point, a
//! reason code on the second failure, the safety layer running alongside
//! every motion, and a journal record for every step.

use crate::event::{
    Event, LocalizeRecord, MarkerReached, MarkerSeen, OrderReceived, PickRecord, PlaceRecord,
    PoseRecord, SigningKeyRecord, Step, StepDetail, StepRecord,
};
use crate::order::{Order, OrderLine};
use crate::plan::Planner;
use crate::site::{SiteMap, SiteRack};
use kitpick_geometry::{orientation_error, pose_from_axes, translation_error, Pose, Vec3};
use kitpick_journal::{EvidenceRef, Journal, JournalError, NewRecord};
use kitpick_markers::{estimate_pose, DetectorConfig, Dictionary, MarkerDetector};
use kitpick_perception::{locate, LocateConfig};
use kitpick_robot::{CameraId, Capture, DepthFrame, Frame, GreyFrame, Robot};
use kitpick_safety::{SafetyMonitor, SceneContext};
use nalgebra::{Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use serde_json::json;

/// Why an objective failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// No path to the goal around the known obstacles.
    NoPath,
    /// The base did not reach its goal in time.
    NavigationTimeout,
    /// The base ran into something.
    Collision,
    /// The rack or trolley marker was not seen.
    MarkerNotFound,
    /// The shelf-location marker was not seen in the overview.
    LocationMarkerNotFound,
    /// The final pose in front of a marker was out of tolerance.
    AlignmentOutOfTolerance,
    /// A hand pose was out of reach.
    OutOfReach,
    /// The hand depth frame gave no container.
    LocalizationFailed,
    /// The container was found with too little confidence.
    LocalizationLowConfidence,
    /// The container found does not match the expected one (size, place).
    LocalizationImplausible,
    /// The gripper closed on nothing.
    GraspMissed,
    /// The gripper closed with too little force (the lip sits on the jaw tips).
    GraspWeak,
    /// The container slipped out while lifting or carrying.
    GraspSlipped,
    /// After placing, the slot did not show the container.
    PlaceNotVerified,
    /// The container was not in the gripper when it was to be placed.
    ContainerLost,
    /// A person stayed inside the protective distance too long.
    SafetyTimeout,
}

impl Reason {
    /// The reason code as written to the journal.
    pub fn code(self) -> String {
        serde_json::to_value(self)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default()
    }
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.code())
    }
}

/// A failed objective.
#[derive(Debug, Clone)]
pub struct Failure {
    /// Step that failed.
    pub step: Step,
    /// Reason code.
    pub reason: Reason,
    /// Details for people.
    pub detail: String,
}

/// A failure to keep the record: the journal or an evidence file could not
/// be written. The robot is stopped at once and the mission ends, because a
/// GMP run must never go on unrecorded.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// The journal refused a record or an evidence file.
    #[error(transparent)]
    Journal(#[from] JournalError),
    /// An evidence picture could not be encoded.
    #[error("cannot encode the {role} evidence picture: {source}")]
    Encode {
        /// What the picture shows.
        role: String,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

impl StorageError {
    /// The file that could not be written, when the failure concerns one.
    pub fn path(&self) -> Option<&std::path::Path> {
        match self {
            StorageError::Journal(e) => Some(e.path()),
            StorageError::Encode { .. } => None,
        }
    }
}

/// Why a behaviour stopped: its objective failed (retried, then given a
/// reason code), or the record could not be kept (everything stops).
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// The objective failed.
    #[error("{}: {} ({})", .0.step, .0.reason.code(), .0.detail)]
    Failed(Failure),
    /// The journal or an evidence file could not be written.
    #[error("storage failure, robot stopped: {0}")]
    Storage(#[from] StorageError),
    /// The operator interrupted the run (the robot is stopped, the interruption journaled).
    #[error("interrupted, robot stopped")]
    Interrupted,
}

impl StepError {
    /// Whether the whole run ends here (no retry, nothing more moves).
    fn halts(&self) -> bool {
        !matches!(self, StepError::Failed(_))
    }
}

impl From<Failure> for StepError {
    fn from(f: Failure) -> Self {
        StepError::Failed(f)
    }
}

/// Why a mission did not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// The site names a marker dictionary that does not exist.
    #[error("unknown marker dictionary {0:?}")]
    UnknownDictionary(String),
    /// The order cannot be done at this site (nothing moved).
    #[error("{}", .0.join("; "))]
    InvalidOrder(Vec<String>),
    /// The journal or an evidence file could not be written: the robot was
    /// stopped at once (a held container stays in the gripper) and the order
    /// can be continued with its journal once the storage works again.
    #[error("storage failure, robot stopped: {0}")]
    Storage(#[from] StorageError),
    /// The run was interrupted by its operator: the robot was stopped (a held
    /// container kept) and the interruption journaled; continue with the journal.
    #[error("interrupted: robot stopped, order can be resumed")]
    Interrupted,
}

fn fail<T>(step: Step, reason: Reason, detail: impl Into<String>) -> Result<T, StepError> {
    Err(StepError::Failed(Failure {
        step,
        reason,
        detail: detail.into(),
    }))
}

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
            settle_tolerance_m: 0.03,
            settle_tries: 3,
            align_settle_m: 0.004,
            align_tries: 3,
            localize_retry_back_m: 0.05,
            width_tolerance_m: 0.03,
            height_tolerance_m: 0.04,
            pregrasp_back_m: 0.12,
            min_grip_ratio: 0.8,
            lift_m: 0.04,
            retract_m: 0.3,
            trolley_reach_m: 0.66,
            place_min_points: 150,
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

/// The outcome of one order line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineOutcome {
    /// Line number, 1-based.
    pub line: u32,
    /// Container label.
    pub label: String,
    /// Placed and verified.
    pub ok: bool,
    /// Step that failed twice.
    pub failed_step: Option<Step>,
    /// Reason code of the failure.
    pub reason: Option<Reason>,
    /// Retries used.
    pub retries: u32,
    /// Protective stops during the line.
    pub safety_stops: u32,
    /// Localization error against simulator ground truth, millimetres.
    pub translation_error_mm: Option<f64>,
    /// Localization orientation error, degrees.
    pub orientation_error_deg: Option<f64>,
    /// Gripper force at the grasp, newtons.
    pub grasp_force: Option<f64>,
    /// Failures on the way (step, reason), also those that a retry fixed.
    pub failures: Vec<(Step, Reason)>,
    /// Simulated time the line took, seconds.
    pub duration_s: f64,
    /// Evidence files (names in the evidence folder).
    pub evidence: Vec<String>,
}

impl LineOutcome {
    /// A line not yet done.
    pub fn new(line: u32, label: &str) -> Self {
        Self {
            line,
            label: label.to_string(),
            ok: false,
            failed_step: None,
            reason: None,
            retries: 0,
            safety_stops: 0,
            translation_error_mm: None,
            orientation_error_deg: None,
            grasp_force: None,
            failures: vec![],
            duration_s: 0.0,
            evidence: vec![],
        }
    }
}

/// The outcome of an order.
#[derive(Debug, Clone, Serialize)]
pub struct KitOutcome {
    /// Order ID.
    pub order_id: String,
    /// Per line.
    pub lines: Vec<LineOutcome>,
    /// Every line placed.
    pub complete: bool,
    /// Protective stops in total.
    pub safety_stops: u32,
    /// Robot time at the end, seconds.
    pub end_time_s: f64,
}

/// How far a line got before a restart (from the journal).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineProgress {
    /// Nothing done that changes the world.
    NotStarted,
    /// The container was picked and is (or should be) in the gripper.
    Picked,
    /// The container was placed and verified.
    Placed,
    /// The line has its outcome.
    Done,
}

/// What an order's journal records say about it, for resuming it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OrderProgress {
    lines: std::collections::HashMap<u32, LineProgress>,
    outcomes: std::collections::HashMap<u32, LineOutcome>,
    finished: bool,
}

impl OrderProgress {
    /// Reads the order's records (records that are not mission events are skipped).
    pub fn from_records(records: &[kitpick_journal::Record]) -> Self {
        let mut p = Self::default();
        for (r, e) in crate::event::events(records) {
            if let Event::OrderFinished { .. } = e.event {
                p.finished = true;
            }
            let Some(l) = r.line else { continue };
            let state = p.lines.entry(l).or_insert(LineProgress::NotStarted);
            match e.event {
                Event::LineOutcome(o) => {
                    *state = LineProgress::Done;
                    p.outcomes.insert(l, *o);
                }
                Event::Step(StepRecord {
                    ok: true,
                    detail: StepDetail::Pick(_),
                }) if *state == LineProgress::NotStarted => *state = LineProgress::Picked,
                Event::Step(StepRecord {
                    ok: true,
                    detail: StepDetail::Place(_),
                }) if *state != LineProgress::Done => *state = LineProgress::Placed,
                _ => {}
            }
        }
        p
    }

    /// How far line `n` (1-based) got.
    pub fn line(&self, n: u32) -> LineProgress {
        self.lines
            .get(&n)
            .copied()
            .unwrap_or(LineProgress::NotStarted)
    }

    /// Line `n`'s outcome, when it has one.
    pub fn outcome(&self, n: u32) -> Option<&LineOutcome> {
        self.outcomes.get(&n)
    }

    /// The order has its `order_finished` record.
    pub fn finished(&self) -> bool {
        self.finished
    }
}

/// The registered size of the line's container (a typical one when the
/// site map has none; orders are validated against it first).
fn expected_size(site: &SiteMap, line: &OrderLine) -> [f64; 3] {
    site.container_at(&line.rack, line.row, line.column)
        .map(|c| c.size)
        .unwrap_or([0.25, 0.3, 0.2])
}

/// A marker measurement in the odometry frame.
#[derive(Debug, Clone, Copy)]
struct MarkerFix {
    /// Marker centre.
    pos: Vec3,
    /// Horizontal unit normal out of the marker (towards the robot).
    normal: Vec3,
}

impl MarkerFix {
    /// The x axis of the rack/trolley frame (to the right seen from the front).
    fn right(&self) -> Vec3 {
        (-self.normal).cross(&Vec3::z())
    }
}

fn planar(x: f64, y: f64, yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&Vec3::z_axis(), yaw),
    )
}

fn wrap(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    }
    if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// Hand axes of a grasp: hand x along the grasp z (into the container),
/// hand z up (grasp −y).
fn hand_at_grasp(t_base_grasp: &Pose) -> Pose {
    t_base_grasp * pose_from_axes(Vec3::z(), -Vec3::x(), -Vec3::y(), Vec3::zeros())
}

/// Level hand pose at `p` (base frame) facing the horizontal direction `fwd` (base frame).
fn level_hand(p: Vec3, fwd: Vec3) -> Pose {
    let x = Vec3::new(fwd.x, fwd.y, 0.0).normalize();
    let y = Vec3::z().cross(&x);
    pose_from_axes(x, y, Vec3::z(), p)
}

/// A callback that receives one line per step.
type ProgressFn<'a> = Box<dyn FnMut(&str) + 'a>;

/// The mission over one robot.
pub struct Mission<'a> {
    robot: &'a mut dyn Robot,
    site: &'a SiteMap,
    /// Settings.
    pub cfg: MissionConfig,
    journal: Option<&'a mut Journal>,
    safety: SafetyMonitor,
    footprints: Vec<([f64; 2], f64, [f64; 2])>,
    dict: Dictionary,
    detector: MarkerDetector,
    planner: Planner,
    locate_cfg: LocateConfig,
    last_check: f64,
    safety_stops: u32,
    /// Time spent in protective stops (not counted against step time-outs).
    stopped_time: f64,
    /// Attempt of the objective running now (0 = first).
    attempt_no: u32,
    order_id: String,
    line: Option<u32>,
    t_hand_camera: Option<Pose>,
    /// Size of the container in the gripper, if any.
    carrying: Option<[f64; 3]>,
    progress: Option<ProgressFn<'a>>,
    interrupt: Option<&'a std::sync::atomic::AtomicBool>,
    line_evidence: Vec<String>,
}

impl<'a> Mission<'a> {
    /// A mission for `robot` at `site`, journaling into `journal` when given.
    pub fn new(
        robot: &'a mut dyn Robot,
        site: &'a SiteMap,
        cfg: MissionConfig,
        journal: Option<&'a mut Journal>,
        safety: SafetyMonitor,
    ) -> Result<Self, MissionError> {
        let dict = Dictionary::by_name(&site.dictionary)
            .ok_or_else(|| MissionError::UnknownDictionary(site.dictionary.clone()))?;
        let planner = Planner::new(
            site.floor,
            &site.footprints,
            cfg.behaviour.planner_clearance_m,
        );
        let footprints = site
            .footprints
            .iter()
            .map(|f| (f.center, f.yaw, f.half))
            .collect();
        Ok(Self {
            robot,
            site,
            cfg,
            journal,
            safety,
            footprints,
            dict,
            detector: MarkerDetector::default(),
            planner,
            locate_cfg: LocateConfig::default(),
            last_check: f64::NEG_INFINITY,
            safety_stops: 0,
            stopped_time: 0.0,
            attempt_no: 0,
            order_id: String::new(),
            line: None,
            t_hand_camera: None,
            carrying: None,
            progress: None,
            interrupt: None,
            line_evidence: Vec::new(),
        })
    }

    /// Stops the run at the next control tick once `flag` is set (by a
    /// signal handler): the robot stops, an `order_interrupted` record is
    /// written and [`Mission::run`] returns [`MissionError::Interrupted`].
    pub fn on_interrupt(&mut self, flag: &'a std::sync::atomic::AtomicBool) {
        self.interrupt = Some(flag);
    }

    /// Calls `f` with a one-line description of every step as it happens.
    pub fn on_progress(&mut self, f: impl FnMut(&str) + 'a) {
        self.progress = Some(Box::new(f));
    }

    fn say(&mut self, msg: &str) {
        if let Some(p) = self.progress.as_mut() {
            p(msg);
        }
    }

    /// Appends a record; when that fails, the robot is stopped at once (the
    /// hand held still, a held container kept) before the error is returned.
    fn record(&mut self, event: Event, evidence: Vec<EvidenceRef>) -> Result<(), StorageError> {
        let (order, line) = (self.order_id.clone(), self.line);
        if let Some(j) = self.journal.as_deref_mut() {
            let (kind, mut payload) = event.to_kind_and_payload();
            payload["robot_time_s"] = json!(self.robot.now());
            let r = j.append(NewRecord {
                order_id: Some(order),
                line,
                kind,
                payload,
                evidence,
            });
            if let Err(e) = r {
                self.robot.stop();
                return Err(e.into());
            }
        }
        Ok(())
    }

    /// Whether evidence is being kept (callers skip encoding otherwise).
    fn keeps_evidence(&self) -> bool {
        self.cfg.evidence && self.journal.is_some()
    }

    /// Stores evidence bytes, remembering the file for the line's report.
    /// Like [`Mission::record`], a failure stops the robot at once.
    fn evidence(
        &mut self,
        bytes: &[u8],
        ext: &str,
        role: &str,
    ) -> Result<Vec<EvidenceRef>, StorageError> {
        let keep = self.cfg.evidence;
        let Some(j) = self.journal.as_deref_mut().filter(|_| keep) else {
            return Ok(vec![]);
        };
        match j.store_evidence(bytes, ext, role) {
            Ok(e) => {
                self.line_evidence.push(e.file.clone());
                Ok(vec![e])
            }
            Err(e) => {
                self.robot.stop();
                Err(e.into())
            }
        }
    }

    /// An image (greyscale or colour) as PNG evidence.
    fn evidence_png<P, C>(
        &mut self,
        img: &image::ImageBuffer<P, C>,
        role: &str,
    ) -> Result<Vec<EvidenceRef>, StorageError>
    where
        P: image::PixelWithColorType,
        [P::Subpixel]: image::EncodableLayout,
        C: std::ops::Deref<Target = [P::Subpixel]>,
    {
        if !self.keeps_evidence() {
            return Ok(vec![]);
        }
        let mut buf = std::io::Cursor::new(Vec::new());
        if let Err(source) = img.write_to(&mut buf, image::ImageFormat::Png) {
            self.robot.stop();
            return Err(StorageError::Encode {
                role: role.to_string(),
                source,
            });
        }
        self.evidence(buf.get_ref(), "png", role)
    }

    /// A depth frame as PCD evidence.
    fn evidence_pcd(
        &mut self,
        cloud: &kitpick_cloud::PointCloud,
        role: &str,
    ) -> Result<Vec<EvidenceRef>, StorageError> {
        if !self.keeps_evidence() {
            return Ok(vec![]);
        }
        let pcd = kitpick_cloud::write_pcd(cloud, kitpick_cloud::PcdEncoding::BinaryCompressed);
        self.evidence(&pcd, "pcd", role)
    }

    fn ctx(&self) -> SceneContext {
        // The container in the gripper hangs in front of the body cameras:
        // tell the detector where it is (hand frame: it extends forward and down).
        let mut own_load = Vec::new();
        if let (true, Some(size)) = (self.robot.gripper().holding, self.carrying) {
            let h = self.robot.hand_pose();
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for &x in &[-0.08, size[1] + 0.08] {
                for &y in &[-(size[0] / 2.0 + 0.08), size[0] / 2.0 + 0.08] {
                    for &z in &[-(size[2] + 0.08), 0.08] {
                        let p = h * nalgebra::Point3::new(x, y, z);
                        for k in 0..3 {
                            lo[k] = lo[k].min(p[k]);
                            hi[k] = hi[k].max(p[k]);
                        }
                    }
                }
            }
            own_load.push((lo, hi));
        }
        SceneContext {
            static_footprints: self.footprints.clone(),
            t_odom_base: self.robot.odometry(),
            own_load,
        }
    }

    /// Lets time pass for one control tick and runs the safety check when due.
    /// Returns `Ok(true)` when a protective stop happened (the caller re-commands).
    fn tick(&mut self, dt: f64) -> Result<bool, StepError> {
        if self
            .interrupt
            .is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst))
        {
            self.robot.stop();
            let gripper_holding = self.robot.gripper().holding;
            self.record(Event::OrderInterrupted { gripper_holding }, vec![])?;
            return Err(StepError::Interrupted);
        }
        self.robot.wait(dt);
        if let Some(f) = self.robot.state().fault {
            return fail(Step::Drive, Reason::Collision, f);
        }
        let now = self.robot.now();
        if now - self.last_check < self.safety.config.check_period - 1e-9 {
            return Ok(false);
        }
        self.last_check = now;
        let ctx = self.ctx();
        let r = self.safety.check(self.robot, &ctx);
        if !r.unsafe_now {
            return Ok(false);
        }
        // Protective stop: at once, then wait until clear for the clear time.
        self.robot.stop();
        self.safety_stops += 1;
        let stopped_at = now;
        self.say(&format!("  ⛔ safety stop: {}", r.reason));
        self.record(
            Event::SafetyStop {
                camera: r.camera,
                distance_m: r.nearest,
                reason: r.reason.clone(),
                protective_distance_m: self.safety.config.protective_distance,
            },
            vec![],
        )?;
        let mut clear_since: Option<f64> = None;
        loop {
            self.robot.wait(self.safety.config.check_period);
            let t = self.robot.now();
            let ctx = self.ctx();
            let r2 = self.safety.check(self.robot, &ctx);
            if r2.unsafe_now {
                clear_since = None;
            } else if t - *clear_since.get_or_insert(t) >= self.safety.config.clear_time {
                break;
            }
            if t - stopped_at > self.cfg.max_stop {
                self.record(
                    Event::SafetyTimeout {
                        stopped_for_s: t - stopped_at,
                        reason: r2.reason.clone(),
                    },
                    vec![],
                )?;
                return fail(
                    Step::Safety,
                    Reason::SafetyTimeout,
                    format!("stopped {:.0} s: {}", t - stopped_at, r2.reason),
                );
            }
        }
        self.last_check = self.robot.now();
        let stopped_for = self.robot.now() - stopped_at;
        self.stopped_time += stopped_for;
        self.say(&format!("  ▶ resumed after {stopped_for:.1} s"));
        self.record(
            Event::SafetyResume {
                stopped_for_s: stopped_for,
            },
            vec![],
        )?;
        Ok(true)
    }

    fn odom(&self) -> [f64; 3] {
        self.robot.odometry()
    }

    fn t_odom_base(&self) -> Pose {
        let o = self.odom();
        planar(o[0], o[1], o[2])
    }

    /// Drives the base to (x, y, yaw) in the odometry frame.
    fn drive_to(&mut self, goal: [f64; 3], tol: f64, max_speed: f64) -> Result<(), StepError> {
        let t0 = self.robot.now() - self.stopped_time;
        loop {
            let o = self.odom();
            let (dx, dy) = (goal[0] - o[0], goal[1] - o[1]);
            let (c, s) = (o[2].cos(), o[2].sin());
            let (ex, ey) = (c * dx + s * dy, -s * dx + c * dy);
            let eyaw = wrap(goal[2] - o[2]);
            let dist = ex.hypot(ey);
            if dist < tol && eyaw.abs() < 0.01 {
                self.robot.command_base_velocity(0.0, 0.0, 0.0);
                // Let the base come to rest.
                for _ in 0..10 {
                    let v = self.robot.state().velocity;
                    if v.iter().all(|x| x.abs() < 1e-3) {
                        break;
                    }
                    self.tick(self.cfg.tick)?;
                }
                return Ok(());
            }
            // Slow down near the goal (the base brakes at 1 m/s²).
            let speed = (0.9 * dist + 0.03).min(max_speed);
            let k = if dist > 1e-9 { speed / dist } else { 0.0 };
            let wz = (2.0 * eyaw).clamp(-0.8, 0.8);
            self.robot.command_base_velocity(ex * k, ey * k, wz);
            self.tick(self.cfg.tick)?;
            let timeout = self.cfg.behaviour.navigation_timeout_s;
            if self.robot.now() - self.stopped_time - t0 > timeout {
                self.robot.command_base_velocity(0.0, 0.0, 0.0);
                return fail(
                    Step::Drive,
                    Reason::NavigationTimeout,
                    format!("{dist:.2} m short of the goal after {timeout} s"),
                );
            }
        }
    }

    /// Follows a planned path to `goal`, heading along the path, arriving with the goal yaw.
    fn go_to(&mut self, goal: [f64; 3]) -> Result<(), StepError> {
        let o = self.odom();
        let path = self
            .planner
            .plan([o[0], o[1]], [goal[0], goal[1]])
            .ok_or(Failure {
                step: Step::Drive,
                reason: Reason::NoPath,
                detail: format!("no path to ({:.2}, {:.2})", goal[0], goal[1]),
            })
            .map_err(StepError::Failed)?;
        for w in path.iter().skip(1).take(path.len().saturating_sub(2)) {
            let o = self.odom();
            let heading = (w[1] - o[1]).atan2(w[0] - o[0]);
            self.drive_to([o[0], o[1], heading], 0.05, 0.0)?;
            self.drive_to([w[0], w[1], heading], 0.12, self.cfg.cruise_speed)?;
        }
        let o = self.odom();
        if (goal[0] - o[0]).hypot(goal[1] - o[1]) > 0.3 {
            let heading = (goal[1] - o[1]).atan2(goal[0] - o[0]);
            self.drive_to([o[0], o[1], heading], 0.05, 0.0)?;
        }
        self.drive_to(goal, 0.02, self.cfg.cruise_speed)
    }

    /// Moves the hand along a straight line (re-commanding after a protective stop).
    fn move_hand(&mut self, target: Pose) -> Result<(), StepError> {
        self.robot.command_hand(target, 0.02).map_err(|e| {
            StepError::Failed(Failure {
                step: Step::Arm,
                reason: Reason::OutOfReach,
                detail: e.to_string(),
            })
        })?;
        let t0 = self.robot.now() - self.stopped_time;
        loop {
            let here = self.robot.hand_pose();
            let reached = translation_error(&here, &target) < 1e-3
                && orientation_error(&here, &target) < 0.01;
            if !self.robot.arm_moving() && reached {
                return Ok(());
            }
            if self.tick(self.cfg.tick)? || (!self.robot.arm_moving() && !reached) {
                self.robot.command_hand(target, 0.02).map_err(|e| {
                    StepError::Failed(Failure {
                        step: Step::Arm,
                        reason: Reason::OutOfReach,
                        detail: e.to_string(),
                    })
                })?;
            }
            let timeout = self.cfg.behaviour.arm_timeout_s;
            if self.robot.now() - self.stopped_time - t0 > timeout {
                return fail(
                    Step::Arm,
                    Reason::OutOfReach,
                    format!("hand did not reach its target in {timeout} s"),
                );
            }
        }
    }

    fn hand_camera(&mut self) -> Result<Pose, StepError> {
        if let Some(t) = self.t_hand_camera {
            return Ok(t);
        }
        // A small frame is enough: only its pose is needed.
        match self
            .robot
            .capture(CameraId::Hand, Capture::DepthDecimated(8))
        {
            Ok(Frame::Depth(d)) => {
                let t = self.robot.hand_pose().inverse() * d.t_base_camera;
                self.t_hand_camera = Some(t);
                Ok(t)
            }
            _ => fail(
                Step::Arm,
                Reason::LocalizationFailed,
                "hand camera gives no frames",
            ),
        }
    }

    /// Hand pose (base frame) putting the hand camera at `p_odom` looking along `fwd_odom` (pitched by its z).
    fn hand_for_camera(&mut self, p_odom: Vec3, fwd_odom: Vec3) -> Result<Pose, StepError> {
        let t_hand_camera = self.hand_camera()?;
        let t_base_odom = self.t_odom_base().inverse();
        let p = t_base_odom * nalgebra::Point3::from(p_odom);
        let f = (t_base_odom.rotation * fwd_odom).normalize();
        let right = f.cross(&Vec3::z()).normalize();
        let down = f.cross(&right);
        let t_base_camera = pose_from_axes(right, down, f, p.coords);
        Ok(t_base_camera * t_hand_camera.inverse())
    }

    fn grey(&mut self, cam: CameraId) -> Option<GreyFrame> {
        match self.robot.capture(cam, Capture::Grey) {
            Ok(Frame::Grey(g)) => Some(g),
            _ => None,
        }
    }

    /// Looks for marker `id` of side `side` in the cameras; its pose in the
    /// odometry frame (with the ambiguity ratio) and the image.
    fn observe(
        &mut self,
        cams: &[CameraId],
        id: u32,
        side: f64,
        prior_normal: Option<Vec3>,
    ) -> Option<(Pose, f64, GreyFrame)> {
        for &cam in cams {
            let Some(g) = self.grey(cam) else { continue };
            let found = self
                .detector
                .detect(&g.image, &self.dict, &DetectorConfig::default());
            let Some(m) = found.iter().find(|m| m.id == id) else {
                continue;
            };
            let Some(p) = estimate_pose(&m.corners, side, &g.intrinsics, None) else {
                continue;
            };
            let t_odom_camera = self.t_odom_base() * g.t_base_camera;
            // Seen nearly head-on from afar the two planar solutions explain the
            // corners equally well: take the one that agrees with what we know.
            let mut sol = p.best.t_camera_marker;
            if let Some(n) = prior_normal {
                if p.ambiguity > self.cfg.behaviour.ambiguity_limit {
                    let na = (t_odom_camera * p.best.t_camera_marker).rotation * Vec3::z();
                    let nb = (t_odom_camera * p.alternative.t_camera_marker).rotation * Vec3::z();
                    if nb.dot(&n) > na.dot(&n) {
                        sol = p.alternative.t_camera_marker;
                    }
                }
            }
            return Some((t_odom_camera * sol, p.ambiguity, g));
        }
        None
    }

    /// The location marker in the hand camera, or the alignment failure.
    fn observe_location(
        &mut self,
        id: u32,
        side: f64,
        normal: Vec3,
        missing: &str,
    ) -> Result<(Pose, GreyFrame), StepError> {
        match self.observe(&[CameraId::Hand], id, side, Some(normal)) {
            Some((t, _, img)) => Ok((t, img)),
            None => fail(
                Step::AlignLocation,
                Reason::LocationMarkerNotFound,
                format!("location marker {id} {missing}"),
            ),
        }
    }

    fn fix_from(t_odom_marker: &Pose) -> MarkerFix {
        let n = t_odom_marker.rotation * Vec3::z();
        MarkerFix {
            pos: t_odom_marker.translation.vector,
            normal: Vec3::new(n.x, n.y, 0.0).normalize(),
        }
    }

    /// Goal yaw facing the marker from a point in front of it.
    fn facing(fix: &MarkerFix) -> f64 {
        (-fix.normal.y).atan2(-fix.normal.x)
    }

    /// Navigates to `standoff` metres head-on in front of a marker whose
    /// rough pose the site map gives: angled approach, refined estimates.
    fn navigate_to_marker(
        &mut self,
        step: Step,
        id: u32,
        side: f64,
        prior: MarkerFix,
        standoff: f64,
    ) -> Result<MarkerFix, StepError> {
        let front = [CameraId::FrontLeft, CameraId::FrontRight];
        let b = self.cfg.behaviour.clone();
        // Approach point out from the marker, off its axis (on the side we come from).
        let o = self.odom();
        let side_sign = {
            let to_robot = Vec3::new(o[0], o[1], 0.0) - Vec3::new(prior.pos.x, prior.pos.y, 0.0);
            if prior.right().dot(&to_robot) >= 0.0 {
                -1.0
            } else {
                1.0
            }
        };
        let rot = |a: f64| UnitQuaternion::from_axis_angle(&Vec3::z_axis(), a);
        let dir = rot(side_sign * b.approach_angle_deg.to_radians()) * prior.normal;
        let a = prior.pos + dir * b.approach_distance_m;
        self.go_to([a.x, a.y, (-dir.y).atan2(-dir.x)])?;
        let mut seen = self.observe(&front, id, side, Some(prior.normal));
        // Not seen: look around a little.
        for turn in [b.look_around_rad, -b.look_around_rad] {
            if seen.is_some() {
                break;
            }
            let o = self.odom();
            self.drive_to([o[0], o[1], o[2] + turn], 0.05, 0.0)?;
            seen = self.observe(&front, id, side, Some(prior.normal));
        }
        let Some((t, amb, img)) = seen else {
            return fail(
                step,
                Reason::MarkerNotFound,
                format!("marker {id} not seen from the approach point"),
            );
        };
        let mut fix = Self::fix_from(&t);
        if amb > b.ambiguity_limit {
            fix.normal = prior.normal;
        }
        let ev = self.evidence_png(&img.image, &format!("{step}_marker_approach"))?;
        let seen = MarkerSeen {
            marker_id: id,
            marker_position_odom: [fix.pos.x, fix.pos.y, fix.pos.z],
            ambiguity: amb,
        };
        let detail = if step == Step::NavigateTrolley {
            StepDetail::NavigateTrolleyMarkerSeen(seen)
        } else {
            StepDetail::NavigateRackMarkerSeen(seen)
        };
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        // Refine on the way in: halfway at 15°, then head-on.
        let mid_dir = rot(side_sign * b.refine_angle_deg.to_radians()) * fix.normal;
        let mid = fix.pos + mid_dir * (standoff + b.refine_extra_m);
        self.drive_to([mid.x, mid.y, (-mid_dir.y).atan2(-mid_dir.x)], 0.03, 0.5)?;
        if let Some((t, amb, _)) = self.observe(&front, id, side, Some(fix.normal)) {
            let f2 = Self::fix_from(&t);
            fix.pos = f2.pos;
            if amb < b.ambiguity_limit {
                fix.normal = f2.normal;
            }
        }
        for _ in 0..b.settle_tries {
            let g = fix.pos + fix.normal * standoff;
            self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.4)?;
            let Some((t, _, img)) = self.observe(&front, id, side, Some(fix.normal)) else {
                return fail(
                    step,
                    Reason::MarkerNotFound,
                    format!("marker {id} lost close in"),
                );
            };
            // Check in the base frame: straight ahead at the stand-off.
            let m_base = self.t_odom_base().inverse() * t;
            let p = m_base.translation.vector;
            let dist = p.x.hypot(p.y);
            let lateral = p.y;
            fix.pos = t.translation.vector;
            if (dist - standoff).abs() < b.settle_tolerance_m
                && lateral.abs() < b.settle_tolerance_m
            {
                let ev = self.evidence_png(&img.image, &format!("{step}_marker_final"))?;
                let reached = MarkerReached {
                    marker_id: id,
                    distance_m: dist,
                    lateral_m: lateral,
                };
                let detail = if step == Step::NavigateTrolley {
                    StepDetail::NavigateTrolley(reached)
                } else {
                    StepDetail::NavigateRack(reached)
                };
                self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
                return Ok(fix);
            }
        }
        fail(
            step,
            Reason::AlignmentOutOfTolerance,
            format!("could not settle {standoff} m in front of marker {id}"),
        )
    }

    fn rack_prior(&self, rack: &SiteRack) -> MarkerFix {
        // The rack marker sits at the middle of the rack front, low.
        let [x, y, yaw] = rack.pose;
        let n = Vec3::new(yaw.sin(), -yaw.cos(), 0.0);
        MarkerFix {
            pos: Vec3::new(x, y, 0.2),
            normal: n,
        }
    }

    /// Shelf alignment: overview, base in front of the location, hand at the marker, refined.
    fn align_location(
        &mut self,
        rack: &SiteRack,
        rack_fix: &MarkerFix,
        row: usize,
        column: usize,
    ) -> Result<MarkerFix, StepError> {
        let id = rack.location_marker(row, column);
        let inner = rack.columns as f64 * rack.location_width;
        let x_loc = -inner / 2.0 + (column as f64 - 0.5) * rack.location_width;
        let board = rack.board_heights[row - 1];
        let expected = rack_fix.pos + rack_fix.right() * x_loc;
        let expected = Vec3::new(expected.x, expected.y, board - 0.03);
        // Overview from the rack stop: the hand camera raised in front of the body, turned to the location.
        let base_pos = self.t_odom_base().translation.vector;
        let cam = base_pos + (-rack_fix.normal) * 0.5 + Vec3::new(0.0, 0.0, board + 0.08);
        let look = expected - cam;
        let hand = self.hand_for_camera(cam, look)?;
        self.move_hand(hand)?;
        let (t, img) = self.observe_location(
            id,
            rack.location_marker_size,
            rack_fix.normal,
            "not in the overview",
        )?;
        let ev = self.evidence_png(&img.image, "overview")?;
        let mut fix = MarkerFix {
            pos: t.translation.vector,
            normal: rack_fix.normal,
        };
        let detail = StepDetail::Overview {
            location_marker_id: id,
            marker_position_odom: [fix.pos.x, fix.pos.y, fix.pos.z],
        };
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        // Base in front of the location marker.
        let g = fix.pos + fix.normal * self.cfg.standoff;
        self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.3)?;
        // Hand camera 0.3 m in front of the marker, at its height; refine twice.
        for k in 0..self.cfg.behaviour.align_tries {
            let cam = fix.pos + fix.normal * self.cfg.hand_standoff;
            let hand = self.hand_for_camera(cam, -fix.normal)?;
            self.move_hand(hand)?;
            let (t, img) = self.observe_location(
                id,
                rack.location_marker_size,
                fix.normal,
                "lost at the hand",
            )?;
            let err = (t.translation.vector - fix.pos).norm();
            fix.pos = t.translation.vector;
            if err < self.cfg.behaviour.align_settle_m && k > 0 {
                let ev = self.evidence_png(&img.image, "location_marker")?;
                let detail = StepDetail::AlignLocation {
                    location_marker_id: id,
                    correction_mm: err * 1e3,
                };
                self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
                return Ok(fix);
            }
        }
        fail(
            Step::AlignLocation,
            Reason::AlignmentOutOfTolerance,
            format!("hand did not settle in front of marker {id}"),
        )
    }

    /// Localizes the container from the hand depth frame at the localization viewpoint.
    fn localize(
        &mut self,
        loc_fix: &MarkerFix,
        board: f64,
        label: &str,
        size: [f64; 3],
        rack: &SiteRack,
    ) -> Result<(Pose, f64, f64), StepError> {
        // Camera at the expected container's mid-height (so the shelf front
        // stays in view below it); a retry looks from a little farther back.
        let retry = self.attempt_no > 0;
        let back = if retry {
            self.cfg.behaviour.localize_retry_back_m
        } else {
            0.0
        };
        let lift = (size[2] / 2.0 + 0.02).clamp(0.08, self.cfg.localize_lift + 0.02)
            - if retry { 0.01 } else { 0.0 };
        let cam = loc_fix.pos + loc_fix.normal * (self.cfg.hand_standoff + back);
        let cam = Vec3::new(cam.x, cam.y, board + lift);
        let hand = self.hand_for_camera(cam, -loc_fix.normal)?;
        self.move_hand(hand)?;
        let d: DepthFrame = match self.robot.capture(CameraId::Hand, Capture::Depth) {
            Ok(Frame::Depth(d)) => d,
            _ => {
                return fail(
                    Step::Localize,
                    Reason::LocalizationFailed,
                    "no hand depth frame",
                )
            }
        };
        let up = d.t_base_camera.rotation.inverse() * Vec3::z();
        let loc = match locate(&d.cloud, up, &self.locate_cfg) {
            Ok(l) => l,
            Err(e) => return fail(Step::Localize, Reason::LocalizationFailed, e.to_string()),
        };
        let mut ev = self.evidence_pcd(&d.cloud, "hand_depth")?;
        if self.keeps_evidence() {
            ev.extend(self.evidence_png(
                &kitpick_perception::debug::render(&loc),
                "localization_debug",
            )?);
        }
        let Some(c) = loc.container else {
            let detail = StepDetail::Localize(LocalizeRecord {
                reason: Some(Reason::LocalizationFailed),
                detail: loc.reason.clone(),
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(
                Step::Localize,
                Reason::LocalizationFailed,
                loc.reason.unwrap_or_default(),
            );
        };
        let t_base_grasp = d.t_base_camera * c.t_camera_grasp;
        // Plausibility: size as registered, grasp point in front of this location.
        let g_odom = self.t_odom_base() * t_base_grasp;
        let lateral = (g_odom.translation.vector - loc_fix.pos).dot(&loc_fix.right());
        let (te, re) = match self.robot.ground_truth_grasp(label) {
            Some(truth) => (
                Some(translation_error(&truth, &t_base_grasp)),
                Some(orientation_error(&truth, &t_base_grasp)),
            ),
            None => (None, None),
        };
        let found = LocalizeRecord {
            confidence: Some(c.confidence),
            width_m: Some(c.width),
            height_m: Some(c.height),
            grasp_base: Some(pose_record(&t_base_grasp)),
            lateral_offset_m: Some(lateral),
            translation_error_mm: te.map(|v| v * 1e3),
            orientation_error_deg: re.map(f64::to_degrees),
            ..Default::default()
        };
        if c.confidence < self.cfg.min_confidence {
            let detail = StepDetail::Localize(LocalizeRecord {
                reason: Some(Reason::LocalizationLowConfidence),
                confidence: Some(c.confidence),
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(
                Step::Localize,
                Reason::LocalizationLowConfidence,
                format!("confidence {:.2}", c.confidence),
            );
        }
        if (c.width - size[0]).abs() > self.cfg.behaviour.width_tolerance_m
            || (c.height - size[2]).abs() > self.cfg.behaviour.height_tolerance_m
            || lateral.abs() > rack.location_width / 2.0
        {
            let detail = StepDetail::Localize(LocalizeRecord {
                reason: Some(Reason::LocalizationImplausible),
                width_m: Some(c.width),
                height_m: Some(c.height),
                lateral_offset_m: Some(lateral),
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(Step::Localize, Reason::LocalizationImplausible, format!("{:.0} × {:.0} mm front {:.0} mm off the location centre; {label} is {:.0} × {:.0} mm", c.width * 1e3, c.height * 1e3, lateral * 1e3, size[0] * 1e3, size[2] * 1e3));
        }
        let detail = StepDetail::Localize(found);
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        Ok((t_base_grasp, te.unwrap_or(f64::NAN), re.unwrap_or(f64::NAN)))
    }

    /// Picks the container at `t_base_grasp` (base frame at the time of localization; the base has not moved since).
    fn pick(&mut self, t_base_grasp: &Pose) -> Result<f64, StepError> {
        let grasp = hand_at_grasp(t_base_grasp);
        let back = |d: f64| grasp * Pose::translation(-d, 0.0, 0.0);
        let b = &self.cfg.behaviour;
        let (pregrasp, lift, retract) = (b.pregrasp_back_m, b.lift_m, b.retract_m);
        let min_force = b.min_grip_ratio * self.cfg.grasp_force;
        self.robot.open_gripper();
        self.move_hand(back(pregrasp))?;
        self.move_hand(grasp)?;
        let g = self.robot.close_gripper(self.cfg.grasp_force);
        if !g.holding {
            self.robot.open_gripper();
            self.move_hand(back(pregrasp))?;
            let detail = StepDetail::Pick(PickRecord {
                reason: Some(Reason::GraspMissed),
                force_n: Some(g.force),
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), vec![])?;
            return fail(
                Step::Pick,
                Reason::GraspMissed,
                "the jaws closed on nothing",
            );
        }
        if g.force < min_force {
            self.robot.open_gripper();
            self.move_hand(back(pregrasp))?;
            let detail = StepDetail::Pick(PickRecord {
                reason: Some(Reason::GraspWeak),
                force_n: Some(g.force),
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), vec![])?;
            return fail(
                Step::Pick,
                Reason::GraspWeak,
                format!(
                    "grip force {:.0} N of {:.0} N",
                    g.force, self.cfg.grasp_force
                ),
            );
        }
        let lifted = Pose::translation(0.0, 0.0, lift) * grasp;
        self.move_hand(lifted)?;
        if !self.robot.gripper().holding {
            self.robot.open_gripper();
            self.move_hand(Pose::translation(0.0, 0.0, lift) * back(pregrasp))?;
            let detail = StepDetail::Pick(PickRecord {
                reason: Some(Reason::GraspSlipped),
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), vec![])?;
            return fail(
                Step::Pick,
                Reason::GraspSlipped,
                "the container slipped out on the lift",
            );
        }
        self.move_hand(lifted * Pose::translation(-retract, 0.0, 0.0))?;
        self.move_hand(carry_pose())?;
        if !self.robot.gripper().holding {
            return fail(
                Step::Pick,
                Reason::GraspSlipped,
                "the container slipped out while retracting",
            );
        }
        let detail = StepDetail::Pick(PickRecord {
            force_n: Some(g.force),
            opening_m: Some(g.opening),
            ..Default::default()
        });
        self.record(Event::Step(StepRecord { ok: true, detail }), vec![])?;
        Ok(g.force)
    }

    /// Navigates to the trolley marker, then closer for the reach,
    /// re-measuring the trolley frame there.
    fn approach_trolley(&mut self) -> Result<MarkerFix, StepError> {
        let t = &self.site.trolley;
        let (marker_id, marker_size) = (t.marker_id, t.marker_size);
        let prior = {
            let [x, y, yaw] = t.pose;
            MarkerFix {
                pos: Vec3::new(x, y, 0.35),
                normal: Vec3::new(yaw.sin(), -yaw.cos(), 0.0),
            }
        };
        let fix = self.navigate_to_marker(
            Step::NavigateTrolley,
            marker_id,
            marker_size,
            prior,
            self.cfg.standoff,
        )?;
        let g = fix.pos + fix.normal * self.cfg.behaviour.trolley_reach_m;
        self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.3)?;
        Ok(
            match self.observe(
                &[CameraId::FrontLeft, CameraId::FrontRight],
                marker_id,
                marker_size,
                Some(fix.normal),
            ) {
                Some((tm, amb, _)) => {
                    let mut f = Self::fix_from(&tm);
                    if amb > self.cfg.behaviour.ambiguity_limit {
                        f.normal = fix.normal;
                    }
                    f
                }
                None => fix,
            },
        )
    }

    /// The centre of a slot's floor on the trolley top (odometry frame).
    fn slot_point(&self, fix: &MarkerFix, slot: [usize; 2]) -> Vec3 {
        let t = &self.site.trolley;
        let into = -fix.normal;
        let origin = Vec3::new(fix.pos.x, fix.pos.y, 0.0);
        let k = (slot[0] - 1) * t.columns + (slot[1] - 1);
        let [sx, sy] = t.slots[k];
        origin + fix.right() * sx + into * sy + Vec3::new(0.0, 0.0, t.top_height)
    }

    /// Looks at the slot from above with the hand depth camera: the number of
    /// depth points on a container-high surface over the slot, and the frame.
    fn look_at_slot(
        &mut self,
        fix: &MarkerFix,
        p_slot: Vec3,
        size: [f64; 3],
    ) -> Result<(usize, kitpick_cloud::PointCloud), StepError> {
        let into = -fix.normal;
        let cam = p_slot - into * 0.35 + Vec3::new(0.0, 0.0, size[2] + 0.35);
        let target = p_slot + Vec3::new(0.0, 0.0, size[2] / 2.0);
        let hand = self.hand_for_camera(cam, target - cam)?;
        self.move_hand(hand)?;
        let d = match self.robot.capture(CameraId::Hand, Capture::Depth) {
            Ok(Frame::Depth(d)) => d,
            _ => {
                return fail(
                    Step::Place,
                    Reason::PlaceNotVerified,
                    "no hand depth frame to verify",
                )
            }
        };
        let t_odom_camera = self.t_odom_base() * d.t_base_camera;
        let mut inside = 0usize;
        for p in &d.cloud.points {
            if !p[2].is_finite() {
                continue;
            }
            let q = t_odom_camera * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            let rel = q.coords - p_slot;
            let (x, y, z) = (rel.dot(&fix.right()), rel.dot(&into), rel.z);
            if x.abs() < size[0] / 2.0 + 0.01
                && y.abs() < size[1] / 2.0 + 0.01
                && z > 0.5 * size[2]
                && z < size[2] + 0.03
            {
                inside += 1;
            }
        }
        Ok((inside, d.cloud))
    }

    /// Places the held container on the trolley slot, verified from the hand depth camera.
    fn place(&mut self, slot: [usize; 2], size: [f64; 3]) -> Result<(), StepError> {
        let fix = self.approach_trolley()?;
        if !self.robot.gripper().holding {
            return fail(
                Step::Place,
                Reason::ContainerLost,
                "nothing in the gripper at the trolley",
            );
        }
        let into = -fix.normal;
        let p_slot = self.slot_point(&fix, slot);
        let lip = p_slot - into * (size[1] / 2.0) + Vec3::new(0.0, 0.0, size[2] + 0.015);
        let t_base_odom = self.t_odom_base().inverse();
        let to_base = |p: Vec3| (t_base_odom * nalgebra::Point3::from(p)).coords;
        let fwd_base = t_base_odom.rotation * into;
        self.move_hand(level_hand(
            to_base(lip + Vec3::new(0.0, 0.0, 0.08)),
            fwd_base,
        ))?;
        self.move_hand(level_hand(to_base(lip), fwd_base))?;
        self.robot.open_gripper();
        self.move_hand(level_hand(
            to_base(lip - into * 0.15 + Vec3::new(0.0, 0.0, 0.1)),
            fwd_base,
        ))?;
        // Verify from above: the slot must show a container-high surface.
        let (inside, cloud) = self.look_at_slot(&fix, p_slot, size)?;
        let ok = inside >= self.cfg.behaviour.place_min_points;
        let ev = self.evidence_pcd(&cloud, "place_verification_depth")?;
        self.move_hand(stow_pose())?;
        if !ok {
            let detail = StepDetail::Place(PlaceRecord {
                reason: Some(Reason::PlaceNotVerified),
                points_in_slot: inside,
                ..Default::default()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(
                Step::Place,
                Reason::PlaceNotVerified,
                format!("{inside} depth points on the slot"),
            );
        }
        let marker_id = self.site.trolley.marker_id;
        let detail = StepDetail::Place(PlaceRecord {
            slot: Some(slot),
            trolley_marker_id: Some(marker_id),
            points_in_slot: inside,
            ..Default::default()
        });
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        Ok(())
    }

    /// After a restart with the line picked but the gripper empty, the place
    /// may have happened without its record: looks at the slot and, when the
    /// container stands there, journals the place as recovered.
    fn recover_place(&mut self, slot: [usize; 2], size: [f64; 3]) -> Result<(), StepError> {
        self.say("  → gripper empty after the restart: look at the trolley slot");
        let fix = self.approach_trolley()?;
        let p_slot = self.slot_point(&fix, slot);
        let (inside, cloud) = self.look_at_slot(&fix, p_slot, size)?;
        let ev = self.evidence_pcd(&cloud, "place_verification_depth")?;
        self.move_hand(stow_pose())?;
        if inside < self.cfg.behaviour.place_min_points {
            return fail(Step::Place,
                Reason::ContainerLost,
                format!("neither in the gripper nor on its slot after the restart ({inside} depth points on the slot)"),
            );
        }
        let marker_id = self.site.trolley.marker_id;
        let detail = StepDetail::Place(PlaceRecord {
            slot: Some(slot),
            trolley_marker_id: Some(marker_id),
            points_in_slot: inside,
            recovered: true,
            how: Some("found on its slot by the hand depth camera after a restart".into()),
            ..Default::default()
        });
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        Ok(())
    }

    /// Objective 1: stow the hand and navigate to the rack's marker.
    fn reach_rack(&mut self, rack: &SiteRack) -> Result<MarkerFix, StepError> {
        self.move_hand(stow_pose())?;
        let prior = self.rack_prior(rack);
        self.navigate_to_marker(
            Step::NavigateRack,
            rack.marker_id,
            rack.marker_size,
            prior,
            self.cfg.standoff,
        )
    }

    /// Objectives 2 and 3 from the rack stop (the last good point): back to
    /// the stop, shelf alignment, localization; the grasp pose in the base
    /// frame with the errors against ground truth.
    fn align_and_localize(
        &mut self,
        rack: &SiteRack,
        rack_fix: &MarkerFix,
        line: &OrderLine,
        size: [f64; 3],
    ) -> Result<(Pose, f64, f64), StepError> {
        let g = rack_fix.pos + rack_fix.normal * self.cfg.standoff;
        self.drive_to([g.x, g.y, Self::facing(rack_fix)], 0.01, 0.3)?;
        let loc_fix = self.align_location(rack, rack_fix, line.row, line.column)?;
        let board = rack.board_heights[line.row - 1];
        self.localize(&loc_fix, board, &line.container, size, rack)
    }

    /// Runs `f` up to `attempts` times; failures are journaled and collected.
    /// A storage failure ends the attempts at once (nothing more may move).
    fn attempt<T>(
        &mut self,
        out: &mut LineOutcome,
        mut f: impl FnMut(&mut Self) -> Result<T, StepError>,
    ) -> Result<T, StepError> {
        let mut last = None;
        for k in 0..self.cfg.attempts {
            self.attempt_no = k;
            let r = f(self);
            self.attempt_no = 0;
            let e = match r {
                Ok(v) => return Ok(v),
                Err(e @ (StepError::Storage(_) | StepError::Interrupted)) => return Err(e),
                Err(StepError::Failed(e)) => e,
            };
            self.say(&format!(
                "  ✗ {} failed: {} ({})",
                e.step,
                e.reason.code(),
                e.detail
            ));
            self.record(
                Event::StepFailed {
                    step: e.step,
                    reason: e.reason,
                    detail: e.detail.clone(),
                    attempt: k + 1,
                },
                vec![],
            )?;
            out.failures.push((e.step, e.reason));
            if k + 1 < self.cfg.attempts {
                out.retries += 1;
                // Back to a known state before the retry: hand stowed unless holding.
                if !self.robot.gripper().holding {
                    match self.move_hand(stow_pose()) {
                        Err(e) if e.halts() => return Err(e),
                        _ => {}
                    }
                }
            }
            let timed_out = e.reason == Reason::SafetyTimeout;
            last = Some(e);
            if timed_out {
                break;
            }
        }
        Err(StepError::Failed(last.expect("at least one attempt")))
    }

    /// After a restart, what the robot itself shows about the line, for the
    /// records a storage failure may have kept from the journal: a container
    /// in the gripper of a line not yet picked was picked (its `pick` record
    /// was lost); an empty gripper on a picked line may mean the container
    /// is already on its slot (its `place` record was lost), so the slot is
    /// looked at. Either is journaled as recovered.
    fn reobserve(
        &mut self,
        line: &OrderLine,
        progress: LineProgress,
        size: [f64; 3],
        out: &mut LineOutcome,
    ) -> Result<LineProgress, StepError> {
        let g = self.robot.gripper();
        match progress {
            LineProgress::NotStarted if g.holding => {
                self.say("  → container in the gripper after the restart: picked before");
                let detail = StepDetail::Pick(PickRecord {
                    force_n: Some(g.force),
                    opening_m: Some(g.opening),
                    recovered: true,
                    how: Some("held in the gripper after a restart (gripper holding)".into()),
                    ..Default::default()
                });
                self.record(Event::Step(StepRecord { ok: true, detail }), vec![])?;
                out.grasp_force = Some(g.force);
                // The hand may have stopped anywhere between grasp and carry: into the carry pose first.
                self.attempt(out, |m| m.move_hand(carry_pose()))?;
                Ok(LineProgress::Picked)
            }
            LineProgress::Picked if !g.holding => {
                self.attempt(out, |m| m.recover_place(line.slot, size))?;
                Ok(LineProgress::Placed)
            }
            p => Ok(p),
        }
    }

    fn run_line(
        &mut self,
        n: u32,
        line: &OrderLine,
        progress: LineProgress,
        resuming: bool,
    ) -> Result<LineOutcome, MissionError> {
        let t0 = self.robot.now();
        let stops0 = self.safety_stops;
        self.line = Some(n);
        self.line_evidence.clear();
        let mut out = LineOutcome::new(n, &line.container);
        let site = self.site;
        let rack = site.rack(&line.rack).expect("order validated");
        let size = expected_size(site, line);
        self.carrying = Some(size);
        let result: Result<(), StepError> = (|| {
            let progress = if resuming {
                self.reobserve(line, progress, size, &mut out)?
            } else {
                progress
            };
            if progress == LineProgress::NotStarted {
                self.say(&format!(
                    "line {n}: {} from rack {} row {} column {} → slot {:?}",
                    line.container, line.rack, line.row, line.column, line.slot
                ));
                self.record(
                    Event::LineStarted {
                        container: line.container.clone(),
                        rack: line.rack.clone(),
                        row: line.row,
                        column: line.column,
                        slot: line.slot,
                    },
                    vec![],
                )?;
                let rack_fix = self.attempt(&mut out, |m| {
                    m.say("  → navigate to rack");
                    m.reach_rack(rack)
                })?;
                let (force, te, re) = self.attempt(&mut out, |m| {
                    m.say("  → align to the shelf location, localize and pick");
                    let (g, te, re) = m.align_and_localize(rack, &rack_fix, line, size)?;
                    let f = m.pick(&g)?;
                    Ok((f, te, re))
                })?;
                out.grasp_force = Some(force);
                out.translation_error_mm = te.is_finite().then_some(te * 1e3);
                out.orientation_error_deg = re.is_finite().then_some(re.to_degrees());
            }
            if progress != LineProgress::Placed {
                if !self.robot.gripper().holding {
                    return fail(
                        Step::Place,
                        Reason::ContainerLost,
                        "the container is not in the gripper (restart after the pick)",
                    );
                }
                self.attempt(&mut out, |m| {
                    m.say("  → navigate to the trolley and place");
                    if !m.robot.gripper().holding {
                        return fail(
                            Step::Place,
                            Reason::ContainerLost,
                            "the container fell out of the gripper",
                        );
                    }
                    m.place(line.slot, size)
                })?;
            }
            Ok(())
        })();
        match result {
            Ok(()) => out.ok = true,
            // Stopped where it stands, a held container kept: nothing more is done unrecorded.
            Err(StepError::Storage(e)) => return Err(MissionError::Storage(e)),
            Err(StepError::Interrupted) => return Err(MissionError::Interrupted),
            Err(StepError::Failed(e)) => {
                out.failed_step = Some(e.step);
                out.reason = Some(e.reason);
                // Never drive on with a container hanging in the gripper.
                if self.robot.gripper().holding {
                    self.robot.open_gripper();
                }
                match self.move_hand(stow_pose()) {
                    Err(StepError::Storage(e)) => return Err(MissionError::Storage(e)),
                    Err(StepError::Interrupted) => return Err(MissionError::Interrupted),
                    Err(StepError::Failed(_)) | Ok(()) => {}
                }
            }
        }
        out.safety_stops = self.safety_stops - stops0;
        out.duration_s = self.robot.now() - t0;
        out.evidence = self.line_evidence.clone();
        self.say(&format!(
            "line {n}: {} {}",
            if out.ok { "✓ placed" } else { "✗ failed" },
            out.reason.map(Reason::code).unwrap_or_default()
        ));
        self.record(Event::LineOutcome(Box::new(out.clone())), vec![])?;
        self.line = None;
        Ok(out)
    }

    /// The study's Table I protocol for one approach: navigate to the rack,
    /// align to the line's location and localize its container (no pick);
    /// returns the localization's translation and orientation errors against
    /// the robot's ground truth (simulation), metres and radians, with the
    /// retries used.
    pub fn localize_line(
        &mut self,
        order_id: &str,
        n: u32,
        line: &OrderLine,
    ) -> Result<(f64, f64, u32), StepError> {
        self.order_id = order_id.to_string();
        self.line = Some(n);
        let site = self.site;
        let rack = site.rack(&line.rack).ok_or(StepError::Failed(Failure {
            step: Step::Order,
            reason: Reason::MarkerNotFound,
            detail: format!("unknown rack {}", line.rack),
        }))?;
        let size = expected_size(site, line);
        let mut out = LineOutcome::new(n, &line.container);
        let rack_fix = self.attempt(&mut out, |m| m.reach_rack(rack))?;
        let (_, te, re) = self.attempt(&mut out, |m| {
            m.align_and_localize(rack, &rack_fix, line, size)
        })?;
        self.line = None;
        Ok((te, re, out.retries))
    }

    /// Runs the order (validated first). With `progress` from a journal, lines
    /// already done are skipped and a picked or placed line continues, after
    /// re-observing the gripper (and the slot) for records a storage failure
    /// kept from the journal.
    ///
    /// A record or evidence file that cannot be written stops the robot at
    /// once and ends the run with [`MissionError::Storage`].
    pub fn run(
        &mut self,
        order: &Order,
        journal_records: Option<&[kitpick_journal::Record]>,
    ) -> Result<KitOutcome, MissionError> {
        let resume = journal_records.map(OrderProgress::from_records);
        let resume = resume.as_ref();
        order
            .validate(self.site)
            .map_err(MissionError::InvalidOrder)?;
        self.order_id = order.order_id.clone();
        if resume.is_none() {
            // The key the records are signed with, so a reader knows which public key to ask the robot's owner for.
            let signing_key = self
                .journal
                .as_deref()
                .and_then(Journal::public_key)
                .map(|k| SigningKeyRecord {
                    algorithm: "ed25519".into(),
                    public_key: k.hex(),
                    fingerprint: k.fingerprint(),
                });
            let received = OrderReceived {
                order: order.clone(),
                robot: self.robot.id(),
                safety_detector: self.safety.detector_name().to_string(),
                protective_distance_m: self.safety.config.protective_distance,
                signing_key,
                mission_config: Some(self.cfg.clone()),
            };
            self.record(Event::OrderReceived(Box::new(received)), vec![])?;
        } else {
            let gripper_holding = self.robot.gripper().holding;
            self.record(Event::OrderResumed { gripper_holding }, vec![])?;
        }
        let mut lines = Vec::new();
        for (i, l) in order.lines.iter().enumerate() {
            let n = i as u32 + 1;
            let p = resume.map_or(LineProgress::NotStarted, |m| m.line(n));
            if p == LineProgress::Done {
                // Done before the restart: its outcome is in the journal.
                if let Some(o) = resume.and_then(|m| m.outcome(n)) {
                    lines.push(o.clone());
                }
                continue;
            }
            let out = self.run_line(n, l, p, resume.is_some())?;
            let failed = !out.ok;
            lines.push(out);
            if failed && self.cfg.on_failure == OnFailure::Stop {
                break;
            }
        }
        let complete = lines.iter().all(|l| l.ok) && lines.len() == order.lines.len();
        let kit = KitOutcome {
            order_id: order.order_id.clone(),
            complete,
            safety_stops: self.safety_stops,
            end_time_s: self.robot.now(),
            lines,
        };
        self.record(
            Event::OrderFinished {
                lines_run: kit.lines.len(),
                lines_ok: kit.lines.iter().filter(|l| l.ok).count(),
                safety_stops: kit.safety_stops,
            },
            vec![],
        )?;
        Ok(kit)
    }
}

/// The hand level in front of the body, holding a container for the drive (base frame).
fn carry_pose() -> Pose {
    level_hand(Vec3::new(0.5, 0.0, 0.85), Vec3::x())
}

/// The hand folded over the body (base frame).
fn stow_pose() -> Pose {
    Pose::translation(0.0, 0.0, 0.8)
}

/// A pose as the journal writes it.
fn pose_record(p: &Pose) -> PoseRecord {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    PoseRecord {
        position: [t.x, t.y, t.z],
        orientation_xyzw: [q.x, q.y, q.z, q.w],
    }
}
