//! Behaviour: shelf alignment — the overview from the rack stop, the base in
//! front of the location marker, the hand camera in front of it, refined.

use super::*;

impl Mission<'_> {
    /// Shelf alignment: overview, base in front of the location, hand at the marker, refined.
    pub(super) fn align_location(
        &mut self,
        rack: &SiteRack,
        rack_fix: &MarkerFix,
        row: usize,
        column: usize,
    ) -> Result<MarkerFix, StepError> {
        let id = rack.location_marker(row, column);
        let x_loc = kitpick_geometry::layout::location_x(rack.columns, rack.location_width, column);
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
