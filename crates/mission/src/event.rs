//! The journal's records as typed events: what the mission writes and what
//! resume, `journal show`, the kit report and the evaluation read back —
//! one `kind` per variant, the step as [`Step`], failure reasons as
//! [`Reason`], so no reader matches on kind or payload strings.
//!
//! In the journal a record's `kind` column holds the variant's tag and its
//! payload the variant's fields, plus `robot_time_s` (the robot clock when
//! it was written) and `base_odom` (where the base stood then, odometry
//! frame: the report draws the route from it).

use crate::mission::{LineOutcome, MissionConfig, Reason};
use crate::order::Order;
use kitpick_journal::Record;
use kitpick_robot::CameraId;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// A step of the mission (what failed, or what a step record is about).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Step {
    /// Driving the base (any objective).
    Drive,
    /// Moving the arm (any objective).
    Arm,
    /// Waiting in a protective stop.
    Safety,
    /// The order itself (an unknown rack).
    Order,
    /// Objective 1: to the rack marker.
    NavigateRack,
    /// To the trolley marker.
    NavigateTrolley,
    /// Objective 2: the hand in front of the shelf-location marker.
    AlignLocation,
    /// Objective 3: the container from the hand depth frame.
    Localize,
    /// Objective 4: grasp, lift, retract.
    Pick,
    /// Objective 5: on the trolley slot, verified.
    Place,
}

impl Step {
    /// The step's name as journaled.
    pub fn code(self) -> &'static str {
        match self {
            Step::Drive => "drive",
            Step::Arm => "arm",
            Step::Safety => "safety",
            Step::Order => "order",
            Step::NavigateRack => "navigate_rack",
            Step::NavigateTrolley => "navigate_trolley",
            Step::AlignLocation => "align_location",
            Step::Localize => "localize",
            Step::Pick => "pick",
            Step::Place => "place",
        }
    }
}

impl std::fmt::Display for Step {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.code())
    }
}

/// A pose as the journal writes it.
pub use kitpick_geometry::PoseRecord;

/// The key the records are signed with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SigningKeyRecord {
    /// Always `ed25519`.
    pub algorithm: String,
    /// The public key, 64 hex digits.
    pub public_key: String,
    /// The first 16 hex digits of the public key's SHA-256.
    pub fingerprint: String,
}

/// A marker seen from the approach point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerSeen {
    /// Marker ID.
    pub marker_id: u32,
    /// Its centre in the odometry frame, metres.
    pub marker_position_odom: [f64; 3],
    /// IPPE ambiguity ratio (near 1: the two planar solutions fit alike).
    pub ambiguity: f64,
    /// The rack's location markers its frame was found from, when its own
    /// marker was not read (empty: from its own marker).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub via_location_markers: Vec<u32>,
    /// The front found from depth in its place, when the marker itself was
    /// not read (None: from the marker).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from_depth: Option<DepthFront>,
    /// The direction taken from the site map, not from the marker's pose
    /// (too ambiguous, or further off the map than a rack stands).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub normal_from_map: bool,
}

/// A front found from depth where a marker was not read (the trolley's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthFront {
    /// Its measured width, metres.
    pub width_m: f64,
    /// Depth points on it.
    pub points: usize,
    /// Their RMS distance from it, metres.
    pub rms_m: f64,
}

/// The base settled head-on in front of a marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerReached {
    /// Marker ID.
    pub marker_id: u32,
    /// Distance to the marker, metres.
    pub distance_m: f64,
    /// Lateral offset, metres.
    pub lateral_m: f64,
    /// Whether the marker was read at the stand-off (false: it was not, and
    /// the distances are to its estimate from farther out).
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub read_close_in: bool,
    /// The rack's location markers its frame was found from, when its own
    /// marker was not read (empty: from its own marker).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub via_location_markers: Vec<u32>,
    /// The front found from depth at the stand-off, when the marker was
    /// not read there (None: from the marker, or its estimate from farther out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from_depth: Option<DepthFront>,
}

/// A localization (found, or why not).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LocalizeRecord {
    /// Why it was rejected (failed records only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<Reason>,
    /// The perception's own words on a failure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// Confidence of the container found.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f64>,
    /// Width of its front, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub width_m: Option<f64>,
    /// Height of its front, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
    /// Grasp pose in the base frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_base: Option<PoseRecord>,
    /// Grasp point's offset from the location centre, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lateral_offset_m: Option<f64>,
    /// Error against the simulator's ground truth, millimetres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation_error_mm: Option<f64>,
    /// Orientation error against ground truth, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation_error_deg: Option<f64>,
    /// What the localizer was asked, so that the record's cloud can be
    /// localized again as it was (`kitpick locate --replay`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub query: Option<Box<LocateQuery>>,
    /// The simulator's true grasp pose in the camera frame (simulation only),
    /// also on failed records: what a replay is measured against.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_camera_grasp: Option<Box<PoseRecord>>,
}

/// The inputs of a localization besides its cloud, all in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocateQuery {
    /// Gravity-up, unit vector.
    pub up: [f64; 3],
    /// Registered front width and height, metres.
    pub expect_size_m: [f64; 2],
    /// The location marker under the front, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expect_at_m: Option<[f64; 3]>,
}

/// A pick (done, recovered after a restart, or why not).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PickRecord {
    /// Why it failed (failed records only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<Reason>,
    /// Grip force, newtons.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force_n: Option<f64>,
    /// Jaw opening, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub opening_m: Option<f64>,
    /// Found done after a restart (its record had been lost to a storage failure).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub recovered: bool,
    /// How a recovered pick was recognised.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub how: Option<String>,
}

/// A place (verified, recovered after a restart, or why not).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PlaceRecord {
    /// Why it failed (failed records only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<Reason>,
    /// Trolley slot (row, column).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slot: Option<[usize; 2]>,
    /// Trolley marker ID.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trolley_marker_id: Option<u32>,
    /// The trolley's front in depth at the reach, which gave the trolley's
    /// direction (None: its marker's normal did).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trolley_front: Option<DepthFront>,
    /// Depth points on a container-high surface over the slot.
    pub points_in_slot: usize,
    /// Found done after a restart (its record had been lost to a storage failure).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub recovered: bool,
    /// How a recovered place was recognised.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub how: Option<String>,
}

fn yes() -> bool {
    true
}

fn is_true(v: &bool) -> bool {
    *v
}

/// Where a shelf location's position came from in the alignment.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocationSource {
    /// Its marker, settled in the hand camera (the study's alignment).
    #[default]
    Marker,
    /// Its marker in the overview only: not read again at the hand.
    Overview,
    /// Not read at all: the rack's measured frame and the layout.
    Layout,
}

impl LocationSource {
    /// Whether the marker confirmed the location at the hand.
    pub fn is_marker(&self) -> bool {
        *self == LocationSource::Marker
    }
}

/// What a step record is about, tagged `step` in the payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "step", rename_all = "snake_case")]
pub enum StepDetail {
    /// The rack marker seen from the approach point.
    NavigateRackMarkerSeen(MarkerSeen),
    /// In front of the rack marker.
    NavigateRack(MarkerReached),
    /// The trolley marker seen from the approach point.
    NavigateTrolleyMarkerSeen(MarkerSeen),
    /// In front of the trolley marker.
    NavigateTrolley(MarkerReached),
    /// The location marker in the overview.
    Overview {
        /// Location marker ID.
        location_marker_id: u32,
        /// Its centre in the odometry frame, metres.
        marker_position_odom: [f64; 3],
    },
    /// The hand camera settled in front of the location marker.
    AlignLocation {
        /// Location marker ID.
        location_marker_id: u32,
        /// Last correction, millimetres.
        correction_mm: f64,
        /// Where the location's position came from.
        #[serde(default, skip_serializing_if = "LocationSource::is_marker")]
        source: LocationSource,
    },
    /// Localization.
    Localize(LocalizeRecord),
    /// Pick.
    Pick(PickRecord),
    /// Place.
    Place(PlaceRecord),
}

/// A step record: what it is about and whether it succeeded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Succeeded.
    pub ok: bool,
    /// The step and its figures.
    #[serde(flatten)]
    pub detail: StepDetail,
}

/// The order as received, with what is needed to reproduce the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OrderReceived {
    /// The order.
    pub order: Order,
    /// Robot ID.
    pub robot: String,
    /// Person detector of the safety layer.
    pub safety_detector: String,
    /// Protective distance, metres.
    pub protective_distance_m: f64,
    /// The key the records are signed with (None: unsigned journal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing_key: Option<SigningKeyRecord>,
    /// Every setting of the mission, so the run can be reproduced (None in
    /// journals from before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mission_config: Option<MissionConfig>,
}

/// A journal event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Event {
    /// An order to run (first record of an order).
    OrderReceived(Box<OrderReceived>),
    /// The order continued after a restart.
    OrderResumed {
        /// The gripper held something at the restart.
        gripper_holding: bool,
    },
    /// A line begins.
    LineStarted {
        /// Expected container label.
        container: String,
        /// Rack ID.
        rack: String,
        /// Shelf row.
        row: usize,
        /// Shelf column.
        column: usize,
        /// Trolley slot (row, column).
        slot: [usize; 2],
    },
    /// A step done (or failed, with its figures).
    Step(StepRecord),
    /// An attempt of an objective failed.
    StepFailed {
        /// The step that failed.
        step: Step,
        /// Why.
        reason: Reason,
        /// Details for people.
        detail: String,
        /// Attempt number, 1-based.
        attempt: u32,
    },
    /// A protective stop.
    SafetyStop {
        /// Camera that saw the person (None: no single camera).
        camera: Option<CameraId>,
        /// Distance of the nearest person, metres.
        distance_m: Option<f64>,
        /// Why.
        reason: String,
        /// The protective distance, metres.
        protective_distance_m: f64,
    },
    /// Moving again after a protective stop.
    SafetyResume {
        /// How long the robot stood, seconds.
        stopped_for_s: f64,
    },
    /// A protective stop that lasted too long: the line is given up.
    SafetyTimeout {
        /// How long the robot stood, seconds.
        stopped_for_s: f64,
        /// Why it was still stopped.
        reason: String,
    },
    /// The operator interrupted the run: the robot was stopped where it stood.
    OrderInterrupted {
        /// The gripper held a container when it stopped (kept in it).
        gripper_holding: bool,
    },
    /// The robot could not be commanded any more (its link, lease or
    /// E-Stop was lost): the run stopped here.
    RobotFault {
        /// What the driver reported.
        detail: String,
    },
    /// A line failed with the container in the gripper: where it was put
    /// down (`reason`: `returned_to_shelf`, `placed_on_reject_slot` or
    /// `return_failed`); the gripper is never opened anywhere else.
    ContainerReturned {
        /// Where it went.
        reason: Reason,
        /// Details for people (what failed on the way).
        detail: String,
        /// Distance of the container found on its shelf location from where
        /// it was picked, metres (returned to the shelf).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        position_error_m: Option<f64>,
        /// Depth points on a container-high surface over the reject slot.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        points_in_slot: Option<usize>,
    },
    /// A line's outcome.
    LineOutcome(Box<LineOutcome>),
    /// The order's last record.
    OrderFinished {
        /// Lines run.
        lines_run: usize,
        /// Lines placed.
        lines_ok: usize,
        /// Protective stops in total.
        safety_stops: u32,
    },
    /// A correction of an earlier record (written by `Journal::correct`).
    Correction {
        /// The corrected record.
        corrects_seq: i64,
        /// Its hash.
        corrects_hash: String,
        /// Why.
        reason: String,
        /// The corrected values.
        corrected: Value,
    },
}

impl StepDetail {
    /// The step's name as journaled (`navigate_rack_marker_seen`, `pick`, …).
    pub fn name(&self) -> &'static str {
        match self {
            StepDetail::NavigateRackMarkerSeen(_) => "navigate_rack_marker_seen",
            StepDetail::NavigateRack(_) => "navigate_rack",
            StepDetail::NavigateTrolleyMarkerSeen(_) => "navigate_trolley_marker_seen",
            StepDetail::NavigateTrolley(_) => "navigate_trolley",
            StepDetail::Overview { .. } => "overview",
            StepDetail::AlignLocation { .. } => "align_location",
            StepDetail::Localize(_) => "localize",
            StepDetail::Pick(_) => "pick",
            StepDetail::Place(_) => "place",
        }
    }

    /// Why the step failed, when its record says.
    pub fn reason(&self) -> Option<Reason> {
        match self {
            StepDetail::Localize(r) => r.reason,
            StepDetail::Pick(r) => r.reason,
            StepDetail::Place(r) => r.reason,
            _ => None,
        }
    }
}

/// What a one-line listing of an event shows.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Headline {
    /// The step it is about.
    pub step: Option<&'static str>,
    /// Whether it succeeded (step records and line outcomes).
    pub ok: Option<bool>,
    /// Why it failed or stopped.
    pub reason: Option<String>,
}

impl Event {
    /// The step, success and reason a listing shows for the event.
    pub fn headline(&self) -> Headline {
        match self {
            Event::Step(r) => Headline {
                step: Some(r.detail.name()),
                ok: Some(r.ok),
                reason: r.detail.reason().map(Reason::code),
            },
            Event::StepFailed { step, reason, .. } => Headline {
                step: Some(step.code()),
                ok: None,
                reason: Some(reason.code()),
            },
            Event::SafetyStop { reason, .. } | Event::SafetyTimeout { reason, .. } => Headline {
                reason: Some(reason.clone()),
                ..Headline::default()
            },
            Event::ContainerReturned { reason, .. } => Headline {
                step: None,
                ok: Some(*reason != Reason::ReturnFailed),
                reason: Some(reason.code()),
            },
            Event::LineOutcome(o) => Headline {
                step: None,
                ok: Some(o.ok),
                reason: o.reason.map(Reason::code),
            },
            Event::Correction { reason, .. } => Headline {
                reason: Some(reason.clone()),
                ..Headline::default()
            },
            _ => Headline::default(),
        }
    }
}

/// An event read back, with the robot time it was written at.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedEvent {
    /// The event.
    pub event: Event,
    /// Robot clock when it was written, seconds (None for records without it).
    pub robot_time_s: Option<f64>,
    /// The base's odometry pose (x, y metres, yaw radians) when it was
    /// written (None for records from before it was recorded).
    pub base_odom: Option<[f64; 3]>,
}

/// A record whose kind and payload are not an [`Event`].
#[derive(Debug, thiserror::Error)]
#[error("record {seq} ({kind}) is not a kitpick event: {source}")]
pub struct EventError {
    /// The record.
    pub seq: i64,
    /// Its kind.
    pub kind: String,
    /// What did not fit.
    #[source]
    pub source: serde_json::Error,
}

impl Event {
    /// The record kind and payload the event is written as.
    pub fn to_kind_and_payload(&self) -> (String, Value) {
        // A derived Serialize of plain data into a Value does not fail.
        let mut v = serde_json::to_value(self).unwrap_or(Value::Null);
        let kind = match v.as_object_mut().and_then(|m| m.remove("kind")) {
            Some(Value::String(k)) => k,
            _ => String::new(),
        };
        (kind, v)
    }

    /// Reads a record as an event.
    pub fn from_record(r: &Record) -> Result<TimedEvent, EventError> {
        let mut payload = r.payload.clone();
        let robot_time_s = payload
            .as_object_mut()
            .and_then(|m| m.remove("robot_time_s"))
            .and_then(|t| t.as_f64());
        let base_odom = payload
            .as_object_mut()
            .and_then(|m| m.remove("base_odom"))
            .and_then(|b| serde_json::from_value(b).ok());
        if let Some(m) = payload.as_object_mut() {
            m.insert("kind".into(), Value::String(r.kind.clone()));
        }
        serde_json::from_value(payload)
            .map(|event| TimedEvent {
                event,
                robot_time_s,
                base_odom,
            })
            .map_err(|source| EventError {
                seq: r.seq,
                kind: r.kind.clone(),
                source,
            })
    }
}

/// The events of records, with their records; records that are not events
/// (written by other tools) are left out.
pub fn events(records: &[Record]) -> impl Iterator<Item = (&Record, TimedEvent)> {
    records
        .iter()
        .filter_map(|r| Event::from_record(r).ok().map(|e| (r, e)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn record(kind: &str, payload: Value) -> Record {
        Record {
            seq: 7,
            ts_utc: String::new(),
            robot_id: "spot-01".into(),
            order_id: Some("K1".into()),
            line: Some(1),
            kind: kind.into(),
            payload,
            evidence: vec![],
            prev_hash: String::new(),
            hash: String::new(),
            signature: None,
        }
    }

    #[test]
    fn events_are_written_as_the_journal_records_them_and_read_back() {
        let pick = Event::Step(StepRecord {
            ok: true,
            detail: StepDetail::Pick(PickRecord {
                force_n: Some(40.0),
                opening_m: Some(0.02),
                ..Default::default()
            }),
        });
        let (kind, payload) = pick.to_kind_and_payload();
        assert_eq!(kind, "step");
        assert_eq!(
            payload,
            json!({"step": "pick", "ok": true, "force_n": 40.0, "opening_m": 0.02})
        );
        let mut p = payload.clone();
        p["robot_time_s"] = json!(12.5);
        let back = Event::from_record(&record(&kind, p)).unwrap();
        assert_eq!((back.event, back.robot_time_s), (pick, Some(12.5)));
        let failed = Event::StepFailed {
            step: Step::AlignLocation,
            reason: Reason::LocationMarkerNotFound,
            detail: "location marker 3 not in the overview".into(),
            attempt: 1,
        };
        let (kind, payload) = failed.to_kind_and_payload();
        assert_eq!(
            (kind.as_str(), &payload["step"], &payload["reason"]),
            (
                "step_failed",
                &json!("align_location"),
                &json!("location_marker_not_found")
            )
        );
        let h = Event::from_record(&record(&kind, payload))
            .unwrap()
            .event
            .headline();
        assert_eq!(
            h,
            Headline {
                step: Some("align_location"),
                ok: None,
                reason: Some("location_marker_not_found".into())
            }
        );
    }

    #[test]
    fn the_marker_fallbacks_are_recorded_and_older_records_read_as_marker_readings() {
        // Written before the fallbacks: read as the marker's own reading.
        let old = Event::from_record(&record(
            "step",
            json!({"step": "align_location", "ok": true,
                   "location_marker_id": 3, "correction_mm": 0.4}),
        ))
        .unwrap()
        .event;
        let Event::Step(StepRecord {
            detail: StepDetail::AlignLocation { source, .. },
            ..
        }) = old
        else {
            panic!("{old:?}")
        };
        assert_eq!(source, LocationSource::Marker);
        let old = Event::from_record(&record(
            "step",
            json!({"step": "navigate_trolley", "ok": true,
                   "marker_id": 10, "distance_m": 1.0, "lateral_m": 0.0}),
        ))
        .unwrap()
        .event;
        let Event::Step(StepRecord {
            detail: StepDetail::NavigateTrolley(m),
            ..
        }) = old
        else {
            panic!("{old:?}")
        };
        assert!(m.read_close_in && m.via_location_markers.is_empty());
        // A fallback says so in the payload; the marker's own reading adds nothing.
        let step = |detail| Event::Step(StepRecord { ok: true, detail });
        let (_, p) = step(StepDetail::AlignLocation {
            location_marker_id: 3,
            correction_mm: 0.0,
            source: LocationSource::Layout,
        })
        .to_kind_and_payload();
        assert_eq!(p["source"], json!("layout"));
        let reached = |read_close_in, via: Vec<u32>| MarkerReached {
            marker_id: 1,
            distance_m: 1.0,
            lateral_m: 0.0,
            read_close_in,
            via_location_markers: via,
            from_depth: None,
        };
        let (_, p) =
            step(StepDetail::NavigateRack(reached(false, vec![4, 5]))).to_kind_and_payload();
        assert_eq!(
            (&p["read_close_in"], &p["via_location_markers"]),
            (&json!(false), &json!([4, 5]))
        );
        let (_, p) = step(StepDetail::NavigateRack(reached(true, vec![]))).to_kind_and_payload();
        assert!(
            p.get("read_close_in").is_none()
                && p.get("via_location_markers").is_none()
                && p.get("from_depth").is_none(),
            "{p}"
        );
        let depth = DepthFront {
            width_m: 0.89,
            points: 5000,
            rms_m: 0.006,
        };
        let (_, p) = step(StepDetail::NavigateTrolley(MarkerReached {
            from_depth: Some(depth),
            ..reached(false, vec![])
        }))
        .to_kind_and_payload();
        assert_eq!(p["from_depth"]["points"], json!(5000));
        let back = Event::from_record(&record("step", p.clone())).unwrap();
        assert!(
            matches!(back.event, Event::Step(StepRecord { detail: StepDetail::NavigateTrolley(m), .. }) if m.from_depth == Some(depth)),
            "{p}"
        );
    }

    #[test]
    fn a_record_that_is_not_an_event_is_an_error_naming_it() {
        let e =
            Event::from_record(&record("step", json!({"step": "dance", "ok": true}))).unwrap_err();
        assert_eq!(e.seq, 7);
        assert!(e.to_string().contains("record 7 (step)"), "{e}");
        assert!(Event::from_record(&record("no_such_kind", json!({}))).is_err());
    }
}
