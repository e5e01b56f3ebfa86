//! What the mission reports: why an objective failed ([`Reason`]), the
//! errors that end a run, the outcome of each line and of the order, and how
//! far an order got according to its journal (for resuming it).

use super::*;

/// Why an objective failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// No path to the goal around the known obstacles.
    NoPath,
    /// The base did not reach its goal in time.
    NavigationTimeout,
    /// The base, or the arm's gripper or the container it holds, ran into something.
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
    /// A line that failed with the container in the gripper put it back on
    /// its shelf location, verified from the hand depth camera.
    ReturnedToShelf,
    /// Putting it back failed: it was put on the trolley's reject slot, verified.
    PlacedOnRejectSlot,
    /// Neither worked: the container was not put down elsewhere (the gripper
    /// still holds it, or it stands unverified on its own location).
    ReturnFailed,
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
    /// The robot cannot be commanded any more (its link, lease or E-Stop is
    /// lost); the fault is journaled.
    #[error("robot fault: {0}")]
    Robot(String),
}

impl StepError {
    /// Whether this is an arm collision as `tick` reports it (step not yet known).
    pub(super) fn is_arm_collision(&self) -> bool {
        matches!(self, StepError::Failed(f) if f.step == Step::Arm && f.reason == Reason::Collision)
    }

    /// An arm collision attributed to the behaviour `step` it happened in;
    /// any other error as it is.
    pub(super) fn in_step(self, step: Step) -> Self {
        match self {
            StepError::Failed(f) if f.step == Step::Arm && f.reason == Reason::Collision => {
                StepError::Failed(Failure { step, ..f })
            }
            e => e,
        }
    }

    /// Whether the whole run ends here (no retry, nothing more moves).
    pub(super) fn halts(&self) -> bool {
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
    /// The robot could not be commanded any more (a lost link, lease or
    /// E-Stop): the run stopped and journaled why; continue with the journal
    /// (`--resume`) once the robot is back.
    #[error("robot fault, run stopped: {0}; continue with --resume once the robot is back")]
    Robot(String),
}

pub(super) fn fail<T>(
    step: Step,
    reason: Reason,
    detail: impl Into<String>,
) -> Result<T, StepError> {
    Err(StepError::Failed(Failure {
        step,
        reason,
        detail: detail.into(),
    }))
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
    /// Where a container held when the line failed was put down
    /// (`returned_to_shelf`, `placed_on_reject_slot` or `return_failed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub returned: Option<Reason>,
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
            returned: None,
        }
    }
}

/// The outcome of an order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KitOutcome {
    /// Order ID.
    pub order_id: String,
    /// Per line.
    pub lines: Vec<LineOutcome>,
    /// Every line placed.
    pub complete: bool,
    /// Protective stops in total.
    pub safety_stops: u32,
    /// Robot time of each protective stop, seconds (to hold them to ground truth).
    #[serde(default)]
    pub stop_times_s: Vec<f64>,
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
                // Put back down (its shelf or the reject slot): nothing of the line is held any more.
                Event::ContainerReturned {
                    reason: Reason::ReturnedToShelf | Reason::PlacedOnRejectSlot,
                    ..
                } if *state != LineProgress::Done => *state = LineProgress::NotStarted,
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
