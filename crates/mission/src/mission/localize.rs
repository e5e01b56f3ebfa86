//! Behaviour: localize the container from the hand depth frame, checked for
//! confidence, registered size and place.

use super::*;

/// How far a container's front is taken to stand behind its location marker, metres.
const FRONT_BEHIND_MARKER: f64 = 0.04;

/// What the site map says should be found at the location.
#[derive(Clone, Copy)]
pub(super) struct Expected<'s> {
    /// The container's label.
    pub(super) label: &'s str,
    /// Its registered size (width, depth, height), metres.
    pub(super) size: [f64; 3],
    /// The rack it stands in.
    pub(super) rack: &'s SiteRack,
}

impl Mission<'_> {
    /// Shows the observer a localization (with the true grasp pose in simulation).
    fn show_localization(
        &mut self,
        frame: &DepthFrame,
        result: &kitpick_perception::Localization,
        t_base_grasp: Option<Pose>,
        label: &str,
        accepted: bool,
    ) {
        if self.observer.is_none() {
            return;
        }
        let seen = LocalizationSeen {
            stamp: self.robot.now(),
            line: self.line,
            frame,
            result,
            t_base_grasp,
            truth_t_base_grasp: self.robot.ground_truth_grasp(label),
            accepted,
        };
        if let Some(o) = self.observer.as_deref_mut() {
            o.localization(&seen);
        }
    }

    /// How far in front of the location marker the hand camera looks from:
    /// the configured standoff, or farther when the registered front would
    /// not fit in the view with its top lip (the grasp) and both side edges
    /// (with room for the container standing 2 cm off centre) — a
    /// tall or wide container seen from too close is cut off and cannot be
    /// measured. The front is taken to stand 4 cm behind the marker.
    fn view_standoff(&mut self, size: [f64; 3], lift: f64) -> Result<f64, StepError> {
        const MARGIN: f64 = 0.02;
        self.hand_camera()?;
        let Some((tx, ty)) = self.hand_half_fov_tan else {
            return Ok(self.cfg.hand_standoff);
        };
        const OFF_CENTRE: f64 = 0.02;
        let need_x = (size[0] / 2.0 + OFF_CENTRE + MARGIN) / tx;
        let need_y = (size[2] - lift + MARGIN) / ty;
        Ok(self
            .cfg
            .hand_standoff
            .max(need_x.max(need_y) - FRONT_BEHIND_MARKER))
    }

    /// Localizes the container from the hand depth frame at the localization viewpoint.
    pub(super) fn localize(
        &mut self,
        loc_fix: &MarkerFix,
        board: f64,
        expected: &Expected,
        attempt: u32,
    ) -> Result<(Pose, f64, f64), StepError> {
        // The locator is lent to the step, whose result is read beside
        // `self` (journal, evidence, observers), and put back after it.
        let mut locator = std::mem::take(&mut self.locator);
        let r = self.localize_with(&mut locator, loc_fix, board, expected, attempt);
        self.locator = locator;
        r
    }

    /// [`Self::localize`] with the locator's buffers.
    fn localize_with(
        &mut self,
        locator: &mut Locator,
        loc_fix: &MarkerFix,
        board: f64,
        expected: &Expected,
        attempt: u32,
    ) -> Result<(Pose, f64, f64), StepError> {
        let Expected { label, size, rack } = *expected;
        // Camera at the expected container's mid-height (so the shelf front
        // stays in view below it); a retry (attempt > 0) looks from a little
        // farther back and from above the front's top.
        let retry = attempt > 0;
        let back = if retry {
            self.cfg.behaviour.localize_retry_back_m
        } else {
            0.0
        };
        let lift = (size[2] / 2.0 + 0.02).clamp(0.08, self.cfg.localize_lift + 0.02)
            - if retry { 0.01 } else { 0.0 };
        let standoff = self.view_standoff(size, lift)?;
        let cam = loc_fix.pos + loc_fix.normal * (standoff + back);
        let above = self.cfg.behaviour.localize_retry_above_m;
        let (cam, look) = if retry && above > 0.0 {
            // Down at the front's middle from above its top edge: a glossy
            // front's specular highlight, where a ToF camera saturates, is
            // where the front faces the camera (at the camera's height), so
            // from up here it falls above the front, not across it.
            let c = Vec3::new(cam.x, cam.y, board + size[2] + above);
            let front = loc_fix.pos - loc_fix.normal * FRONT_BEHIND_MARKER;
            let target = Vec3::new(front.x, front.y, board + size[2] / 2.0);
            (c, (target - c).normalize())
        } else {
            (Vec3::new(cam.x, cam.y, board + lift), -loc_fix.normal)
        };
        let hand = self.hand_for_camera(cam, look)?;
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
        if let Some(o) = self.observer.as_deref_mut() {
            o.depth(CameraId::Hand, &d);
        }
        let up = d.t_base_camera.rotation.inverse() * Vec3::z();
        // The registered size and the location marker tell the localizer
        // which candidate front is the container (a neighbour, a fragment
        // of a dark front or two fronts merged look otherwise alike).
        let t_odom_camera = self.t_odom_base() * d.t_base_camera;
        let mut cfg = self.locate_cfg.clone();
        let at = t_odom_camera
            .inverse_transform_point(&loc_fix.pos.into())
            .coords;
        cfg.container.expect = Some(kitpick_perception::FrontHint {
            size: [size[0], size[2]],
            at: Some(at),
        });
        // Every record of this localization carries its inputs and, in
        // simulation, the truth, so that it can be replayed and measured.
        let truth = self.robot.ground_truth_grasp(label);
        let base = LocalizeRecord {
            query: Some(Box::new(LocateQuery {
                up: [up.x, up.y, up.z],
                expect_size_m: [size[0], size[2]],
                expect_at_m: Some([at.x, at.y, at.z]),
            })),
            truth_camera_grasp: truth
                .map(|t| Box::new(PoseRecord::from(&(d.t_base_camera.inverse() * t)))),
            ..Default::default()
        };
        let loc = match locator.locate(&d.cloud, up, &cfg) {
            Ok(l) => l,
            Err(e) => return fail(Step::Localize, Reason::LocalizationFailed, e.to_string()),
        };
        let mut ev = self.evidence_pcd(&d.cloud, "hand_depth")?;
        if self.keeps_evidence() {
            ev.extend(self.evidence_png(
                &kitpick_perception::debug::render(loc),
                "localization_debug",
            )?);
        }
        let Some(c) = loc.container.as_ref() else {
            self.show_localization(&d, loc, None, label, false);
            let detail = StepDetail::Localize(LocalizeRecord {
                reason: Some(Reason::LocalizationFailed),
                detail: loc.reason.clone(),
                ..base.clone()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(
                Step::Localize,
                Reason::LocalizationFailed,
                loc.reason.clone().unwrap_or_default(),
            );
        };
        let t_base_grasp = d.t_base_camera * c.t_camera_grasp;
        // Plausibility: size as registered, grasp point in front of this location.
        let g_odom = self.t_odom_base() * t_base_grasp;
        let lateral = (g_odom.translation.vector - loc_fix.pos).dot(&loc_fix.right());
        let (te, re) = match truth {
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
            grasp_base: Some(PoseRecord::from(&t_base_grasp)),
            lateral_offset_m: Some(lateral),
            translation_error_mm: te.map(|v| v * 1e3),
            orientation_error_deg: re.map(f64::to_degrees),
            ..base.clone()
        };
        let low_confidence = c.confidence < self.cfg.min_confidence;
        let implausible = (c.width - size[0]).abs() > self.cfg.behaviour.width_tolerance_m
            || (c.height - size[2]).abs() > self.cfg.behaviour.height_tolerance_m
            || lateral.abs() > rack.location_width / 2.0;
        let accepted = !low_confidence && !implausible;
        self.show_localization(&d, loc, Some(t_base_grasp), label, accepted);
        if low_confidence {
            let detail = StepDetail::Localize(LocalizeRecord {
                reason: Some(Reason::LocalizationLowConfidence),
                confidence: Some(c.confidence),
                ..base.clone()
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(
                Step::Localize,
                Reason::LocalizationLowConfidence,
                format!("confidence {:.2}", c.confidence),
            );
        }
        if implausible {
            let detail = StepDetail::Localize(LocalizeRecord {
                reason: Some(Reason::LocalizationImplausible),
                width_m: Some(c.width),
                height_m: Some(c.height),
                lateral_offset_m: Some(lateral),
                ..base
            });
            self.record(Event::Step(StepRecord { ok: false, detail }), ev)?;
            return fail(Step::Localize, Reason::LocalizationImplausible, format!("{:.0} × {:.0} mm front {:.0} mm off the location centre; {label} is {:.0} × {:.0} mm", c.width * 1e3, c.height * 1e3, lateral * 1e3, size[0] * 1e3, size[2] * 1e3));
        }
        let detail = StepDetail::Localize(found);
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        Ok((t_base_grasp, te.unwrap_or(f64::NAN), re.unwrap_or(f64::NAN)))
    }
}
