//! The kitting mission: the study's sequence of objectives per order line —
//! navigate to the rack by its marker, align to the shelf location, localize
//! the container, pick it, navigate to the trolley, place it in its slot —
//! each with its own success check, one retry from the last good point, a
//! reason code on the second failure, the safety layer running alongside
//! every motion, and a journal record for every step.
//!
//! Where things are:
//! - this file: the runner — [`Mission`], the order loop ([`Mission::run`]),
//!   `attempt` (one retry from the last good point), `reobserve` (what the
//!   robot shows after a restart) and `run_line`;
//! - `outcome`: reason codes, the errors that end a run, line and kit outcomes,
//!   and [`OrderProgress`] (how far an order got, from its journal);
//! - `config`: [`MissionConfig`] and [`BehaviourConfig`], every tolerance named;
//! - `journaling`: record and evidence writes, each checked (a failure stops the robot);
//! - `motion`: driving, the hand, the 0.25 s safety tick, looking for markers;
//! - one module per behaviour: `navigate_marker`, `align`, `localize`, `pick`,
//!   `place`, and `put_back` (a held container back to its shelf or the reject slot).
//! - what an attached [`Observer`] is shown (a recording, a live view) is
//!   called where it happens: records in `journaling`, ticks, plans, images,
//!   markers and safety checks in `motion`, localizations in `localize`.

mod align;
mod config;
mod journaling;
mod localize;
mod motion;
mod navigate_marker;
mod outcome;
mod pick;
mod place;
mod put_back;
#[cfg(test)]
mod tests;
mod trolley_depth;

pub use config::{BehaviourConfig, MissionConfig, OnFailure};
use localize::Expected;
use motion::{carry_pose, hand_at_grasp, level_hand, retracted, stow_pose, MarkerFix};
use outcome::fail;
pub use outcome::{
    Failure, KitOutcome, LineOutcome, LineProgress, MissionError, OrderProgress, Reason, StepError,
    StorageError,
};
use put_back::PickSite;

use crate::event::{
    Event, LocalizeRecord, LocateQuery, LocationSource, MarkerReached, MarkerSeen, OrderReceived,
    PickRecord, PlaceRecord, PoseRecord, SigningKeyRecord, Step, StepDetail, StepRecord,
};
use crate::observer::{LocalizationSeen, Observer};
use crate::order::{Order, OrderLine};
use crate::plan::Planner;
use crate::site::{SiteMap, SiteRack};
use kitpick_geometry::{orientation_error, pose_from_axes, translation_error, Pose, Vec3};
use kitpick_journal::{EvidenceRef, Journal, JournalError, NewRecord};
use kitpick_markers::{estimate_pose, DetectorConfig, Dictionary, MarkerDetector};
use kitpick_perception::{LocateConfig, Locator};
use kitpick_robot::{CameraId, Capture, DepthFrame, Frame, GreyFrame, Robot, ARM_COLLISION_FAULT};
use kitpick_safety::{SafetyMonitor, SceneContext};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};
use serde_json::json;

/// The registered size of the line's container (a typical one when the
/// site map has none; orders are validated against it first).
fn expected_size(site: &SiteMap, line: &OrderLine) -> [f64; 3] {
    site.container_at(&line.rack, line.row, line.column)
        .map(|c| c.size)
        .unwrap_or([0.25, 0.3, 0.2])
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
    footprints: Vec<kitpick_geometry::Footprint>,
    dict: Dictionary,
    detector: MarkerDetector,
    planner: Planner,
    locate_cfg: LocateConfig,
    /// The localizer's buffers, kept from one hand depth frame to the next.
    locator: Locator,
    last_check: f64,
    safety_stops: u32,
    /// Robot times of the protective stops, seconds.
    stop_times: Vec<f64>,
    /// Time spent in protective stops (not counted against step time-outs).
    stopped_time: f64,
    order_id: String,
    line: Option<u32>,
    t_hand_camera: Option<Pose>,
    /// Tangents of the hand depth camera's half fields of view (x, y), from its first frame.
    hand_half_fov_tan: Option<(f64, f64)>,
    /// The last image a marker was looked for in (kept only with evidence
    /// on): the evidence of a marker that was not found.
    last_marker_view: Option<GreyFrame>,
    /// The trolley's marker could not be read for an earlier line: the next
    /// line looks at it before it picks, so that no container is picked that
    /// cannot be placed.
    trolley_unread: bool,
    /// The last navigation to the trolley found it from depth (its marker
    /// not read from anywhere).
    trolley_by_depth: bool,
    /// The trolley's front as depth found it at the last reach (None: not
    /// found; the trolley's direction was then its marker's).
    trolley_front: Option<crate::event::DepthFront>,
    /// The trolley slots this order has filled, with their containers' sizes.
    placed: Vec<([usize; 2], [f64; 3])>,
    /// Size of the container in the gripper, if any.
    carrying: Option<[f64; 3]>,
    progress: Option<ProgressFn<'a>>,
    interrupt: Option<&'a std::sync::atomic::AtomicBool>,
    line_evidence: Vec<String>,
    observer: Option<&'a mut dyn Observer>,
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
        let footprints = site.footprints.clone();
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
            locator: Locator::new(),
            last_check: f64::NEG_INFINITY,
            safety_stops: 0,
            stop_times: Vec::new(),
            stopped_time: 0.0,
            order_id: String::new(),
            line: None,
            t_hand_camera: None,
            hand_half_fov_tan: None,
            last_marker_view: None,
            trolley_unread: false,
            trolley_by_depth: false,
            trolley_front: None,
            placed: Vec::new(),
            carrying: None,
            progress: None,
            interrupt: None,
            line_evidence: Vec::new(),
            observer: None,
        })
    }

    /// Stops the run at the next control tick once `flag` is set (by a
    /// signal handler): the robot stops, an `order_interrupted` record is
    /// written and [`Mission::run`] returns [`MissionError::Interrupted`].
    pub fn on_interrupt(&mut self, flag: &'a std::sync::atomic::AtomicBool) {
        self.interrupt = Some(flag);
    }

    /// Shows `observer` what the mission does as it works (a recording, a
    /// live view); without one nothing is spent on it.
    pub fn observe_with(&mut self, observer: &'a mut dyn Observer) {
        self.observer = Some(observer);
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

    /// Runs `f` up to `attempts` times, giving it the attempt index (0 =
    /// first); failures are journaled and collected.
    /// A storage failure ends the attempts at once (nothing more may move).
    fn attempt<T>(
        &mut self,
        out: &mut LineOutcome,
        mut f: impl FnMut(&mut Self, u32) -> Result<T, StepError>,
    ) -> Result<T, StepError> {
        let mut last = None;
        for k in 0..self.cfg.attempts {
            let r = f(self, k);
            let e = match r {
                Ok(v) => return Ok(v),
                Err(e @ (StepError::Storage(_) | StepError::Interrupted | StepError::Robot(_))) => {
                    return Err(e)
                }
                Err(StepError::Failed(e)) => e,
            };
            // A failure because the robot stopped listening is no failure of the line.
            if let Err(h) = self.robot.health() {
                return Err(self.robot_fault(h)?);
            }
            self.say(&format!(
                "  ✗ {} failed: {} ({})",
                e.step,
                e.reason.code(),
                e.detail
            ));
            // A marker not found: the image it was looked for in shows why.
            let evidence = match (e.reason, self.last_marker_view.take()) {
                (Reason::MarkerNotFound | Reason::LocationMarkerNotFound, Some(g)) => {
                    self.evidence_png(&g.image, "marker_not_found_view")?
                }
                _ => vec![],
            };
            self.record(
                Event::StepFailed {
                    step: e.step,
                    reason: e.reason,
                    detail: e.detail.clone(),
                    attempt: k + 1,
                },
                evidence,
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
                self.attempt(out, |m, _| m.move_hand(carry_pose()))?;
                Ok(LineProgress::Picked)
            }
            LineProgress::Picked if !g.holding => {
                self.attempt(out, |m, _| m.recover_place(line.slot, size))?;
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
        let mut picked_at: Option<PickSite> = None;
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
                if self.trolley_unread {
                    self.attempt(&mut out, |m, _| {
                        m.say("  → the trolley's marker was not read for an earlier line: look at it before the pick");
                        m.approach_trolley().map(|_| ())
                    })?;
                    self.trolley_unread = false;
                }
                let rack_fix = self.attempt(&mut out, |m, _| {
                    m.say("  → navigate to rack");
                    m.reach_rack(rack)
                })?;
                let (force, te, re) = self.attempt(&mut out, |m, k| {
                    m.say("  → align to the shelf location, localize and pick");
                    let (g, te, re) = m.align_and_localize(rack, &rack_fix, line, size, k)?;
                    // The base stands still from the localization to the grasp.
                    let t_odom_base = m.t_odom_base();
                    let f = m.pick(&g)?;
                    picked_at = Some(PickSite {
                        rack_fix,
                        t_odom_base,
                        t_odom_grasp: t_odom_base * g,
                        board: rack.board_heights[line.row - 1],
                    });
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
                self.attempt(&mut out, |m, _| {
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
            Err(StepError::Robot(e)) => return Err(MissionError::Robot(e)),
            Err(StepError::Failed(e)) => {
                out.failed_step = Some(e.step);
                out.reason = Some(e.reason);
                self.trolley_unread |=
                    e.step == Step::NavigateTrolley && e.reason == Reason::MarkerNotFound;
                // Never drive on with a container hanging in the gripper,
                // and never open it anywhere but where the container belongs.
                if self.robot.gripper().holding {
                    match self.put_back(rack, picked_at, size) {
                        Ok(r) => out.returned = Some(r.reason),
                        Err(StepError::Storage(e)) => return Err(MissionError::Storage(e)),
                        Err(StepError::Interrupted) => return Err(MissionError::Interrupted),
                        Err(StepError::Robot(e)) => return Err(MissionError::Robot(e)),
                        Err(StepError::Failed(_)) => out.returned = Some(Reason::ReturnFailed),
                    }
                }
                if self.robot.gripper().holding {
                    // Kept in the carry pose: the order stops (see `run`).
                } else if let Err(e) = self.move_hand(stow_pose()) {
                    match e {
                        StepError::Storage(e) => return Err(MissionError::Storage(e)),
                        StepError::Interrupted => return Err(MissionError::Interrupted),
                        StepError::Robot(e) => return Err(MissionError::Robot(e)),
                        StepError::Failed(_) => {}
                    }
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
        let rack_fix = self.attempt(&mut out, |m, _| m.reach_rack(rack))?;
        let (_, te, re) = self.attempt(&mut out, |m, k| {
            m.align_and_localize(rack, &rack_fix, line, size, k)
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
        if let Some(o) = self.observer.as_deref_mut() {
            let now = self.robot.now();
            o.site(now, self.site);
            let b = self.robot.odometry();
            o.robot_state(
                now,
                &motion::planar(b[0], b[1], b[2]),
                &self.robot.hand_pose(),
            );
        }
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
        let mut lines: Vec<LineOutcome> = Vec::new();
        for (i, l) in order.lines.iter().enumerate() {
            let n = i as u32 + 1;
            // What stands on the trolley (also from before a restart): a
            // place keeps clear of it.
            self.placed = lines
                .iter()
                .filter(|o| o.ok)
                .filter_map(|o| order.lines.get(o.line as usize - 1))
                .map(|l| (l.slot, expected_size(self.site, l)))
                .collect();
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
            if failed && self.robot.gripper().holding {
                // A container that could be put down nowhere it belongs stays in the gripper: no next line.
                self.say("order stopped: the gripper holds a container it could not put back");
                break;
            }
        }
        let complete = lines.iter().all(|l| l.ok) && lines.len() == order.lines.len();
        let kit = KitOutcome {
            order_id: order.order_id.clone(),
            complete,
            safety_stops: self.safety_stops,
            stop_times_s: self.stop_times.clone(),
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
