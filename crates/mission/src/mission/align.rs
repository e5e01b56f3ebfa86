//! Behaviour: shelf alignment — the overview from the rack stop, the base in
//! front of the location marker, the hand camera in front of it, refined.

use super::*;

impl Mission<'_> {
    /// Shelf alignment: overview, base in front of the location, hand at
    /// the marker, refined. A marker not read in the overview is looked for
    /// at the hand where the layout puts it; one not read at all leaves the
    /// location where the overview or the layout put it (when allowed: the
    /// record says so, and the localizer still measures the container).
    pub(super) fn align_location(
        &mut self,
        rack: &SiteRack,
        rack_fix: &MarkerFix,
        row: usize,
        column: usize,
    ) -> Result<MarkerFix, StepError> {
        let id = rack.location_marker(row, column);
        let side = rack.location_marker_size;
        let x_loc = kitpick_geometry::layout::location_x(rack.columns, rack.location_width, column);
        let board = rack.board_heights[row - 1];
        let expected = rack_fix.pos + rack_fix.right() * x_loc;
        let expected = Vec3::new(expected.x, expected.y, board - 0.03);
        let from_layout = self.cfg.behaviour.location_from_layout;
        // Overview from the rack stop: the hand camera raised in front of the body, turned to the location.
        let base_pos = self.t_odom_base().translation.vector;
        let cam = base_pos + (-rack_fix.normal) * 0.5 + Vec3::new(0.0, 0.0, board + 0.08);
        let look = expected - cam;
        let hand = self.hand_for_camera(cam, look)?;
        self.move_hand(hand)?;
        let mut fix = MarkerFix {
            pos: expected,
            normal: rack_fix.normal,
        };
        let mut source = LocationSource::Layout;
        match self.observe(&[CameraId::Hand], id, side, Some(rack_fix.normal)) {
            Some((t, _, img)) => {
                let ev = self.evidence_png(&img.image, "overview")?;
                fix.pos = t.translation.vector;
                source = LocationSource::Overview;
                let detail = StepDetail::Overview {
                    location_marker_id: id,
                    marker_position_odom: [fix.pos.x, fix.pos.y, fix.pos.z],
                };
                self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
            }
            None if !from_layout => {
                return fail(
                    Step::AlignLocation,
                    Reason::LocationMarkerNotFound,
                    format!("location marker {id} not in the overview"),
                )
            }
            None => {}
        }
        // Base in front of the location marker.
        let g = fix.pos + fix.normal * self.cfg.standoff;
        self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.3)?;
        // Hand camera 0.3 m in front of the marker, at its height; refine twice.
        let mut seen_at_hand = false;
        for k in 0..self.cfg.behaviour.align_tries {
            let cam = fix.pos + fix.normal * self.cfg.hand_standoff;
            let hand = self.hand_for_camera(cam, -fix.normal)?;
            self.move_hand(hand)?;
            let Some((t, _, img)) = self.observe(&[CameraId::Hand], id, side, Some(fix.normal))
            else {
                if seen_at_hand || !from_layout {
                    return fail(
                        Step::AlignLocation,
                        Reason::LocationMarkerNotFound,
                        format!("location marker {id} lost at the hand"),
                    );
                }
                break;
            };
            let err = (t.translation.vector - fix.pos).norm();
            fix.pos = t.translation.vector;
            // Seen first at the hand: this view is the first measurement.
            if !seen_at_hand && source == LocationSource::Layout {
                seen_at_hand = true;
                continue;
            }
            seen_at_hand = true;
            if err < self.cfg.behaviour.align_settle_m && k > 0 {
                let ev = self.evidence_png(&img.image, "location_marker")?;
                let detail = StepDetail::AlignLocation {
                    location_marker_id: id,
                    correction_mm: err * 1e3,
                    source: LocationSource::Marker,
                };
                self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
                return Ok(fix);
            }
        }
        if seen_at_hand {
            return fail(
                Step::AlignLocation,
                Reason::AlignmentOutOfTolerance,
                format!("hand did not settle in front of marker {id}"),
            );
        }
        // Not read at the hand: the location stays where the overview or the
        // layout put it. The hand view it was looked for in is the evidence.
        let ev = match self.last_marker_view.take() {
            Some(g) => self.evidence_png(&g.image, "location_marker_unread")?,
            None => Vec::new(),
        };
        let detail = StepDetail::AlignLocation {
            location_marker_id: id,
            correction_mm: 0.0,
            source,
        };
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        Ok(fix)
    }

    /// Objectives 2 and 3 from the rack stop (the last good point): back to
    /// the stop, shelf alignment, localization; the grasp pose in the base
    /// frame with the errors against ground truth.
    pub(super) fn align_and_localize(
        &mut self,
        rack: &SiteRack,
        rack_fix: &MarkerFix,
        line: &OrderLine,
        size: [f64; 3],
        attempt: u32,
    ) -> Result<(Pose, f64, f64), StepError> {
        let g = rack_fix.pos + rack_fix.normal * self.cfg.standoff;
        self.drive_to([g.x, g.y, Self::facing(rack_fix)], 0.01, 0.3)?;
        let loc_fix = self.align_location(rack, rack_fix, line.row, line.column)?;
        let board = rack.board_heights[line.row - 1];
        let expected = Expected {
            label: &line.container,
            size,
            rack,
        };
        self.localize(&loc_fix, board, &expected, attempt)
    }
}
