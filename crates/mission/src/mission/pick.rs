//! Behaviour: pick — linear approach, grasp by the top lip (grip force
//! checked), lift (holding checked), retract to the carry pose.

use super::*;

impl Mission<'_> {
    /// Picks the container at `t_base_grasp` (base frame at the time of localization; the base has not moved since).
    pub(super) fn pick(&mut self, t_base_grasp: &Pose) -> Result<f64, StepError> {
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
}
