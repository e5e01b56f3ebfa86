//! Behaviour: place on the trolley slot, verified from the hand depth camera;
//! and the slot looked at after a restart, for a place whose record was lost.

use super::*;

/// Height of the grasp point above a held container's top, metres.
pub(super) const GRASP_ABOVE_TOP: f64 = 0.015;

impl Mission<'_> {
    /// The centre of a slot's floor on the trolley top (odometry frame).
    pub(super) fn slot_point(&self, fix: &MarkerFix, slot: [usize; 2]) -> Vec3 {
        let t = &self.site.trolley;
        let k = (slot[0] - 1) * t.columns + (slot[1] - 1);
        self.trolley_point(fix, t.slots[k])
    }

    /// How far (metres, trolley-frame y: + into the trolley) a container of
    /// `size` goes off its slot's centre to stand `GAP` clear of the
    /// containers already in the slots in front of and behind it: slots
    /// little longer than the containers are deep leave no room for the
    /// placing error of both. Between two, the middle of the room between
    /// them; never more than 3 cm (beyond that the slot is too short).
    pub(super) fn slot_shift(&self, slot: [usize; 2], size: [f64; 3]) -> f64 {
        const GAP: f64 = 0.015;
        let t = &self.site.trolley;
        let y = |row: usize| t.slots[(row - 1) * t.columns + (slot[1] - 1)][1];
        let neighbour = |row: usize| {
            self.placed
                .iter()
                .find(|(s, _)| s[0] == row && s[1] == slot[1])
                .map(|(_, d)| (y(row), d[1]))
        };
        let (y0, half) = (y(slot[0]), size[1] / 2.0);
        // Room to the neighbour behind (+y) and in front (−y): < 0 is overlap.
        let behind = (slot[0] < t.rows)
            .then(|| neighbour(slot[0] + 1))
            .flatten()
            .map(|(yn, d)| yn - d / 2.0 - (y0 + half) - GAP);
        let in_front = (slot[0] > 1)
            .then(|| neighbour(slot[0] - 1))
            .flatten()
            .map(|(yn, d)| (y0 - half) - (yn + d / 2.0) - GAP);
        let shift = match (in_front, behind) {
            (Some(f), Some(b)) => (b - f) / 2.0,
            (None, Some(b)) => b.min(0.0),
            (Some(f), None) => -f.min(0.0),
            (None, None) => 0.0,
        };
        shift.clamp(-0.03, 0.03)
    }

    /// A point on the trolley top (odometry frame) from its trolley-frame
    /// coordinates (x to the right, y from the front into the trolley).
    pub(super) fn trolley_point(&self, fix: &MarkerFix, [sx, sy]: [f64; 2]) -> Vec3 {
        let into = -fix.normal;
        let origin = Vec3::new(fix.pos.x, fix.pos.y, 0.0);
        origin + fix.right() * sx + into * sy + Vec3::new(0.0, 0.0, self.site.trolley.top_height)
    }

    /// Looks at the slot from above with the hand depth camera: the number of
    /// depth points on a container-high surface over the slot, and the frame.
    pub(super) fn look_at_slot(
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
    pub(super) fn place(&mut self, slot: [usize; 2], size: [f64; 3]) -> Result<(), StepError> {
        let fix = self.approach_trolley()?;
        if !self.robot.gripper().holding {
            return fail(
                Step::Place,
                Reason::ContainerLost,
                "nothing in the gripper at the trolley",
            );
        }
        let p_slot = self.slot_point(&fix, slot) - fix.normal * self.slot_shift(slot, size);
        let (inside, ev) = self.put_down_on_trolley(&fix, p_slot, size)?;
        if inside < self.cfg.behaviour.place_min_points {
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
            trolley_front: self.trolley_front,
            points_in_slot: inside,
            ..Default::default()
        });
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        Ok(())
    }

    /// Puts the held container down on the trolley top at `p_slot` (the
    /// centre of its floor, odometry frame), opens the gripper there, and
    /// looks from above: the depth points on a container-high surface over
    /// the spot, with the verification frame as evidence. The hand ends stowed.
    /// An arm collision on the way backs out to the last pose reached (and,
    /// still holding, to the pose it started from, for the retry) and fails
    /// the place.
    pub(super) fn put_down_on_trolley(
        &mut self,
        fix: &MarkerFix,
        p_slot: Vec3,
        size: [f64; 3],
    ) -> Result<(usize, Vec<EvidenceRef>), StepError> {
        let start = self.robot.hand_pose();
        let mut reached = vec![start];
        let e = match self.put_down_moves(fix, p_slot, size, &mut reached) {
            Err(e) if e.is_arm_collision() => e,
            r => return r,
        };
        // Back the way it came, at the height it came in at (a lower carry
        // pose would sweep the held container through what stands on the trolley).
        let back_out = |m: &mut Self| -> Result<(), StepError> {
            if let Some(p) = reached.last() {
                m.move_hand(*p)?;
            }
            if m.robot.gripper().holding {
                m.move_hand(start)?;
            }
            Ok(())
        };
        back_out(self).map_err(|e| e.in_step(Step::Place))?;
        Err(e.in_step(Step::Place))
    }

    /// The put-down's motions; each pose reached is pushed onto `reached`.
    fn put_down_moves(
        &mut self,
        fix: &MarkerFix,
        p_slot: Vec3,
        size: [f64; 3],
        reached: &mut Vec<Pose>,
    ) -> Result<(usize, Vec<EvidenceRef>), StepError> {
        let into = -fix.normal;
        let lip = p_slot - into * (size[1] / 2.0) + Vec3::new(0.0, 0.0, size[2] + GRASP_ABOVE_TOP);
        let t_base_odom = self.t_odom_base().inverse();
        let to_base = |p: Vec3| (t_base_odom * nalgebra::Point3::from(p)).coords;
        let fwd_base = t_base_odom.rotation * into;
        // In front of the slot's column, 5 cm before the trolley's front,
        // first: from there the container goes straight in along its column
        // and never sweeps over a neighbouring column's container. Held by
        // its near lip, it reaches its depth past the grasp over the front
        // row on the way, so it goes in as high as it came (see
        // `over_trolley_pose`): above whatever may stand there.
        let above = Vec3::new(lip.x, lip.y, self.trolley_clearance(size));
        let entry = above - into * (into.dot(&(above - fix.pos)) + 0.05);
        for hand in [
            level_hand(to_base(entry), fwd_base),
            level_hand(to_base(above), fwd_base),
            level_hand(to_base(lip), fwd_base),
        ] {
            self.move_hand(hand)?;
            reached.push(hand);
        }
        self.robot.open_gripper();
        let away = level_hand(
            to_base(lip - into * 0.15 + Vec3::new(0.0, 0.0, 0.1)),
            fwd_base,
        );
        self.move_hand(away)?;
        reached.push(away);
        // Verify from above: the slot must show a container-high surface.
        let (inside, cloud) = self.look_at_slot(fix, p_slot, size)?;
        reached.push(self.robot.hand_pose());
        let ev = self.evidence_pcd(&cloud, "place_verification_depth")?;
        self.move_hand(stow_pose())?;
        Ok((inside, ev))
    }

    /// After a restart with the line picked but the gripper empty, the place
    /// may have happened without its record: looks at the slot and, when the
    /// container stands there, journals the place as recovered.
    pub(super) fn recover_place(
        &mut self,
        slot: [usize; 2],
        size: [f64; 3],
    ) -> Result<(), StepError> {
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
}
