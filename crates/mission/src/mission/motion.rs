//! The motion context: the base and the hand moved with the safety layer
//! ticking alongside (protective stops, time-outs that do not count stopped
//! time), and the cameras looked through for markers.

use super::*;

/// A marker measurement in the odometry frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct MarkerFix {
    /// Marker centre.
    pub(super) pos: Vec3,
    /// Horizontal unit normal out of the marker (towards the robot).
    pub(super) normal: Vec3,
}

impl MarkerFix {
    /// The x axis of the rack/trolley frame (to the right seen from the front).
    pub(super) fn right(&self) -> Vec3 {
        (-self.normal).cross(&Vec3::z())
    }
}

pub(super) fn planar(x: f64, y: f64, yaw: f64) -> Pose {
    kitpick_geometry::Pose2::new(x, y, yaw).to_pose()
}

pub(super) fn wrap(a: f64) -> f64 {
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
pub(super) fn hand_at_grasp(t_base_grasp: &Pose) -> Pose {
    t_base_grasp * pose_from_axes(Vec3::z(), -Vec3::x(), -Vec3::y(), Vec3::zeros())
}

/// `hand` moved `d` metres straight back out of the shelf, horizontally
/// (along its approach direction projected on the floor): a grasp frame
/// measured with a little pitch must not drag the container down onto the
/// shelf front on the way out.
pub(super) fn retracted(hand: &Pose, d: f64) -> Pose {
    let x = hand.rotation * Vec3::x();
    let back = Vec3::new(x.x, x.y, 0.0).try_normalize(1e-9).unwrap_or(x) * d;
    Pose::from_parts(
        nalgebra::Translation3::from(hand.translation.vector - back),
        hand.rotation,
    )
}

/// Level hand pose at `p` (base frame) facing the horizontal direction `fwd` (base frame).
pub(super) fn level_hand(p: Vec3, fwd: Vec3) -> Pose {
    let x = Vec3::new(fwd.x, fwd.y, 0.0).normalize();
    let y = Vec3::z().cross(&x);
    pose_from_axes(x, y, Vec3::z(), p)
}

/// The hand level in front of the body, holding a container for the drive (base frame).
pub(super) fn carry_pose() -> Pose {
    level_hand(Vec3::new(0.5, 0.0, 0.85), Vec3::x())
}

pub(super) use kitpick_robot::stow_pose;

impl Mission<'_> {
    pub(super) fn ctx(&self) -> SceneContext {
        // The container in the gripper hangs in front of the body cameras:
        // tell the detector where it is (hand frame: it extends forward and down).
        let h = self.robot.hand_pose();
        // Base-frame box around a hand-frame box.
        let around = |x: [f64; 2], y: [f64; 2], z: [f64; 2]| {
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for &x in &x {
                for &y in &y {
                    for &z in &z {
                        let p = h * nalgebra::Point3::new(x, y, z);
                        for k in 0..3 {
                            lo[k] = lo[k].min(p[k]);
                            hi[k] = hi[k].max(p[k]);
                        }
                    }
                }
            }
            (lo, hi)
        };
        // The gripper and wrist themselves (the body cameras see them when
        // the arm reaches out): 35 cm behind the grasp point to 5 cm past it.
        let mut own_load = vec![around([-0.35, 0.05], [-0.08, 0.08], [-0.08, 0.08])];
        if let (true, Some(size)) = (self.robot.gripper().holding, self.carrying) {
            own_load.push(around(
                [-0.08, size[1] + 0.08],
                [-(size[0] / 2.0 + 0.08), size[0] / 2.0 + 0.08],
                [-(size[2] + 0.08), 0.08],
            ));
        }
        SceneContext {
            static_footprints: self.footprints.clone(),
            t_odom_base: self.robot.odometry(),
            own_load,
        }
    }

    /// Lets time pass for one control tick and runs the safety check when due.
    /// Returns `Ok(true)` when a protective stop happened (the caller re-commands).
    /// A robot that cannot be commanded: stop what still listens, journal
    /// why, and end the run (the error to return).
    pub(super) fn robot_fault(
        &mut self,
        e: kitpick_robot::RobotError,
    ) -> Result<StepError, StepError> {
        self.robot.stop();
        let detail = e.to_string();
        self.say(&format!("  ⛔ robot fault: {detail}"));
        self.record(
            Event::RobotFault {
                detail: detail.clone(),
            },
            vec![],
        )?;
        Ok(StepError::Robot(detail))
    }

    pub(super) fn tick(&mut self, dt: f64) -> Result<bool, StepError> {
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
        if let Err(e) = self.robot.health() {
            return Err(self.robot_fault(e)?);
        }
        if let Some(o) = self.observer.as_deref_mut() {
            let o_base = self.robot.odometry();
            let hand = self.robot.hand_pose();
            o.robot_state(
                self.robot.now(),
                &planar(o_base[0], o_base[1], o_base[2]),
                &hand,
            );
        }
        if let Some(f) = self.robot.state().fault {
            // The arm's collisions fail the arm motion (the behaviour it was
            // in names its step, `StepError::in_step`); the rest the base's.
            return match f.strip_prefix(ARM_COLLISION_FAULT) {
                Some(what) => fail(Step::Arm, Reason::Collision, what),
                None => fail(Step::Drive, Reason::Collision, f),
            };
        }
        let now = self.robot.now();
        if now - self.last_check < self.safety.config.check_period - 1e-9 {
            return Ok(false);
        }
        self.last_check = now;
        let ctx = self.ctx();
        let r = self.safety.check(self.robot, &ctx);
        self.show_safety(now, &r);
        if !r.unsafe_now {
            return Ok(false);
        }
        // Protective stop: at once, then wait until clear for the clear time.
        self.robot.stop();
        self.safety_stops += 1;
        self.stop_times.push(now);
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
            // A robot that stopped listening cannot be waited clear.
            if let Err(e) = self.robot.health() {
                return Err(self.robot_fault(e)?);
            }
            let t = self.robot.now();
            let ctx = self.ctx();
            let r2 = self.safety.check(self.robot, &ctx);
            self.show_safety(t, &r2);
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

    /// Shows the observer a safety check with the frame that saw the nearest person.
    fn show_safety(&mut self, stamp: f64, r: &kitpick_safety::CheckResult) {
        if let Some(o) = self.observer.as_deref_mut() {
            let frame = r.camera.and_then(|c| self.safety.last_frame(c));
            o.safety(stamp, r, frame);
        }
    }

    pub(super) fn odom(&self) -> [f64; 3] {
        self.robot.odometry()
    }

    pub(super) fn t_odom_base(&self) -> Pose {
        let o = self.odom();
        planar(o[0], o[1], o[2])
    }

    /// Drives the base to (x, y, yaw) in the odometry frame.
    pub(super) fn drive_to(
        &mut self,
        goal: [f64; 3],
        tol: f64,
        max_speed: f64,
    ) -> Result<(), StepError> {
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
    pub(super) fn go_to(&mut self, goal: [f64; 3]) -> Result<(), StepError> {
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
        if let Some(obs) = self.observer.as_deref_mut() {
            obs.plan(self.robot.now(), &path);
        }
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
    pub(super) fn move_hand(&mut self, target: Pose) -> Result<(), StepError> {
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

    pub(super) fn hand_camera(&mut self) -> Result<Pose, StepError> {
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
                let k = d.intrinsics;
                if k.fx > 0.0 && k.fy > 0.0 {
                    self.hand_half_fov_tan = Some((
                        (k.width as f64 / 2.0) / k.fx,
                        (k.height as f64 / 2.0) / k.fy,
                    ));
                }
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
    pub(super) fn hand_for_camera(
        &mut self,
        p_odom: Vec3,
        fwd_odom: Vec3,
    ) -> Result<Pose, StepError> {
        let t_hand_camera = self.hand_camera()?;
        let t_base_odom = self.t_odom_base().inverse();
        let p = t_base_odom * nalgebra::Point3::from(p_odom);
        let f = (t_base_odom.rotation * fwd_odom).normalize();
        let right = f.cross(&Vec3::z()).normalize();
        let down = f.cross(&right);
        let t_base_camera = pose_from_axes(right, down, f, p.coords);
        Ok(t_base_camera * t_hand_camera.inverse())
    }

    pub(super) fn grey(&mut self, cam: CameraId) -> Option<GreyFrame> {
        // Every image taken here is for finding markers; unless it is also
        // kept as evidence or recorded, nothing else looks at it.
        let what = if self.keeps_evidence() || self.observer.is_some() {
            Capture::Grey
        } else {
            Capture::GreyForMarkers
        };
        match self.robot.capture(cam, what) {
            Ok(Frame::Grey(g)) => {
                if let Some(o) = self.observer.as_deref_mut() {
                    o.grey(cam, &g);
                }
                Some(g)
            }
            _ => None,
        }
    }

    /// Looks for marker `id` of side `side` in the cameras; its pose in the
    /// odometry frame (with the ambiguity ratio) and the image.
    pub(super) fn observe(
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
            if self.keeps_evidence() {
                self.last_marker_view = Some(g.clone());
            }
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
            let t_odom_marker = t_odom_camera * sol;
            if let Some(o) = self.observer.as_deref_mut() {
                o.marker(g.stamp, id, &t_odom_marker);
            }
            return Some((t_odom_marker, p.ambiguity, g));
        }
        None
    }

    pub(super) fn fix_from(t_odom_marker: &Pose) -> MarkerFix {
        let n = t_odom_marker.rotation * Vec3::z();
        MarkerFix {
            pos: t_odom_marker.translation.vector,
            normal: Vec3::new(n.x, n.y, 0.0).normalize(),
        }
    }

    /// Goal yaw facing the marker from a point in front of it.
    pub(super) fn facing(fix: &MarkerFix) -> f64 {
        (-fix.normal.y).atan2(-fix.normal.x)
    }
}
