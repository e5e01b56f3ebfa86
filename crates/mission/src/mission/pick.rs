//! Behaviour: pick — linear approach, grasp by the top lip (grip force
//! checked), lift (holding checked), retract to the carry pose. An arm
//! collision on the way backs out to the last pose reached (a held
//! container is set down where it stood) and fails the pick.

use super::*;

impl Mission<'_> {
    /// Picks the container at `t_base_grasp` (base frame at the time of localization; the base has not moved since).
    pub(super) fn pick(&mut self, t_base_grasp: &Pose) -> Result<f64, StepError> {
        // Poses reached so far, the last one last: the way back out.
        let mut reached = vec![self.robot.hand_pose()];
        let e = match self.pick_moves(t_base_grasp, &mut reached) {
            Err(e) if e.is_arm_collision() => e,
            r => return r.map_err(|e| e.in_step(Step::Pick)),
        };
        self.back_out_of_pick(t_base_grasp, &reached)
            .map_err(|e| e.in_step(Step::Pick))?;
        let detail = StepDetail::Pick(PickRecord {
            reason: Some(Reason::Collision),
            ..Default::default()
        });
        self.record(Event::Step(StepRecord { ok: false, detail }), vec![])?;
        Err(e.in_step(Step::Pick))
    }

    /// After an arm collision in the pick: back along the blocked segment
    /// to the last pose reached; holding the container, retrace the lift
    /// to the grasp, set it down and back off to the pregrasp, so the retry
    /// finds the shelf as the localization saw it.
    fn back_out_of_pick(&mut self, t_base_grasp: &Pose, reached: &[Pose]) -> Result<(), StepError> {
        let grasp = hand_at_grasp(t_base_grasp);
        let holding = self.robot.gripper().holding;
        // Holding, the collision came after the grasp: the poses from there on.
        let from = if holding {
            reached
                .iter()
                .rposition(|p| translation_error(p, &grasp) < 1e-6)
                .unwrap_or(0)
        } else {
            reached.len().saturating_sub(1)
        };
        for p in reached[from..].iter().rev() {
            self.move_hand(*p)?;
        }
        if holding {
            self.robot.open_gripper();
            let back = self.cfg.behaviour.pregrasp_back_m;
            self.move_hand(grasp * Pose::translation(-back, 0.0, 0.0))?;
        }
        Ok(())
    }

    /// The pick's motions; each pose reached is pushed onto `reached`.
    fn pick_moves(
        &mut self,
        t_base_grasp: &Pose,
        reached: &mut Vec<Pose>,
    ) -> Result<f64, StepError> {
        let grasp = hand_at_grasp(t_base_grasp);
        let back = |d: f64| grasp * Pose::translation(-d, 0.0, 0.0);
        let b = &self.cfg.behaviour;
        let (pregrasp, lift, retract) = (b.pregrasp_back_m, b.lift_m, b.retract_m);
        let min_force = b.min_grip_ratio * self.cfg.grasp_force;
        self.robot.open_gripper();
        self.move_hand(back(pregrasp))?;
        reached.push(back(pregrasp));
        self.move_hand(grasp)?;
        reached.push(grasp);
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
        reached.push(lifted);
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
        // Out far enough that the container's back has left the shelf
        // (its depth, the front up to 7 cm behind the shelf edge, 3 cm spare)
        // before the hand turns down towards the carry pose.
        let out = self.carrying.map_or(retract, |s| retract.max(s[1] + 0.1));
        let retracted = retracted(&lifted, out);
        self.move_hand(retracted)?;
        reached.push(retracted);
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
}
