//! Behaviour: put back — a line that failed with the container in the
//! gripper returns it to the shelf location it was picked from (verified
//! from the hand depth camera) or, when that fails, to the trolley's reject
//! slot (verified like a place). The gripper is opened nowhere else.

use super::*;

/// Where a container was picked: what is needed to put it back.
#[derive(Debug, Clone, Copy)]
pub(super) struct PickSite {
    /// The rack marker as measured before the pick (odometry frame).
    pub(super) rack_fix: MarkerFix,
    /// The base pose at the pick (odometry frame).
    pub(super) t_odom_base: Pose,
    /// The grasp pose of the pick (odometry frame).
    pub(super) t_odom_grasp: Pose,
    /// Height of the board the container stood on, metres.
    pub(super) board: f64,
}

/// The frame a marker fix spans: origin at the marker, x to the right seen
/// from the front, y into the rack or trolley, z up.
fn fix_frame(fix: &MarkerFix) -> Pose {
    // On the floor: a rack found from its location markers has its origin at
    // their height, not the rack marker's, and the floor is level.
    let on_floor = Vec3::new(fix.pos.x, fix.pos.y, 0.0);
    pose_from_axes(fix.right(), -fix.normal, Vec3::z(), on_floor)
}

/// Where the held container went.
pub(super) struct Returned {
    /// `returned_to_shelf`, `placed_on_reject_slot` or `return_failed`.
    pub(super) reason: Reason,
}

impl Mission<'_> {
    /// Puts the held container back where it came from or on the reject
    /// slot, and journals where it went (a `container_returned` record).
    /// Without `site` (picked before a restart) only the reject slot is tried.
    pub(super) fn put_back(
        &mut self,
        rack: &SiteRack,
        site: Option<PickSite>,
        size: [f64; 3],
    ) -> Result<Returned, StepError> {
        self.say("  → the line failed holding its container: put it back on its shelf location");
        let shelf = match site {
            Some(p) => self.return_to_shelf(rack, &p, size),
            None => fail(
                Step::Pick,
                Reason::ReturnFailed,
                "picked before a restart: the pick pose is not known",
            ),
        };
        let shelf_failure = match shelf {
            Ok((error, ev)) => {
                self.record(
                    Event::ContainerReturned {
                        reason: Reason::ReturnedToShelf,
                        detail: format!(
                            "back on rack {} location, found {:.0} mm from where it was picked",
                            rack.id,
                            error * 1e3
                        ),
                        position_error_m: Some(error),
                        points_in_slot: None,
                    },
                    ev,
                )?;
                return Ok(Returned {
                    reason: Reason::ReturnedToShelf,
                });
            }
            Err(e) if e.halts() => return Err(e),
            Err(e) => e.to_string(),
        };
        self.say(&format!("  ✗ not put back on the shelf: {shelf_failure}"));
        if !self.robot.gripper().holding {
            // Released on its own location but not found there: it is not picked up again blind.
            return self.return_failed(format!(
                "released on its shelf location but not verified there ({shelf_failure})"
            ));
        }
        self.say("  → to the trolley's reject slot");
        match self.place_on_reject_slot(size) {
            Ok((points, ev)) => {
                self.record(
                    Event::ContainerReturned {
                        reason: Reason::PlacedOnRejectSlot,
                        detail: format!("not put back on its shelf ({shelf_failure})"),
                        position_error_m: None,
                        points_in_slot: Some(points),
                    },
                    ev,
                )?;
                Ok(Returned {
                    reason: Reason::PlacedOnRejectSlot,
                })
            }
            Err(e) if e.halts() => Err(e),
            Err(e) => {
                // Still held: carried level, never dropped where it does not belong.
                if self.robot.gripper().holding {
                    match self.move_hand(carry_pose()) {
                        Err(e) if e.halts() => return Err(e),
                        _ => {}
                    }
                }
                self.return_failed(format!("shelf: {shelf_failure}; reject slot: {e}"))
            }
        }
    }

    fn return_failed(&mut self, detail: String) -> Result<Returned, StepError> {
        self.say(&format!("  ✗ return failed: {detail}"));
        self.record(
            Event::ContainerReturned {
                reason: Reason::ReturnFailed,
                detail,
                position_error_m: None,
                points_in_slot: None,
            },
            vec![],
        )?;
        Ok(Returned {
            reason: Reason::ReturnFailed,
        })
    }

    /// Back to the rack (its marker measured again, which corrects the
    /// odometry's drift since the pick), the base and hand to the pick poses
    /// relative to it, down, released, and the location looked at with the
    /// hand depth camera: the container found within the tolerance of where
    /// it was picked. Returns that distance, metres, and the evidence.
    pub(super) fn return_to_shelf(
        &mut self,
        rack: &SiteRack,
        p: &PickSite,
        size: [f64; 3],
    ) -> Result<(f64, Vec<EvidenceRef>), StepError> {
        let fix = self.reach_rack(rack)?;
        if !self.robot.gripper().holding {
            return fail(
                Step::Pick,
                Reason::ContainerLost,
                "the container fell out of the gripper on the way back",
            );
        }
        // The pick's poses moved with the rack marker's new measurement.
        let then_to_now = fix_frame(&fix) * fix_frame(&p.rack_fix).inverse();
        let base = then_to_now * p.t_odom_base;
        self.drive_to(
            kitpick_geometry::Pose2::from_pose(&base).to_array(),
            0.01,
            0.3,
        )?;
        let t_odom_grasp = then_to_now * p.t_odom_grasp;
        let t_base_grasp = self.t_odom_base().inverse() * t_odom_grasp;
        let b = &self.cfg.behaviour;
        let (pregrasp, lift, retract, above) =
            (b.pregrasp_back_m, b.lift_m, b.retract_m, b.release_above_m);
        let grasp = hand_at_grasp(&t_base_grasp);
        let lifted = Pose::translation(0.0, 0.0, lift) * grasp;
        let release = Pose::translation(0.0, 0.0, above) * grasp;
        // The pick's way out, backwards.
        self.move_hand(retracted(&lifted, retract))?;
        self.move_hand(lifted)?;
        self.move_hand(release)?;
        self.robot.open_gripper();
        self.move_hand(release * Pose::translation(-pregrasp, 0.0, 0.0))?;
        // Looked at from the front like the localization (a place's check
        // from above does not fit under the board above the location).
        let g = t_odom_grasp.translation.vector;
        let front = g - fix.normal * (g - fix.pos).dot(&fix.normal);
        let lift = (size[2] / 2.0 + 0.02).clamp(0.08, self.cfg.localize_lift + 0.02);
        let cam = front + fix.normal * self.cfg.hand_standoff;
        let cam = Vec3::new(cam.x, cam.y, p.board + lift);
        let hand = self.hand_for_camera(cam, -fix.normal)?;
        self.move_hand(hand)?;
        let d = match self.robot.capture(CameraId::Hand, Capture::Depth) {
            Ok(Frame::Depth(d)) => d,
            _ => {
                return fail(
                    Step::Localize,
                    Reason::LocalizationFailed,
                    "no hand depth frame to verify the return",
                )
            }
        };
        let ev = self.evidence_pcd(&d.cloud, "return_verification_depth")?;
        let up = d.t_base_camera.rotation.inverse() * Vec3::z();
        let found = self
            .locator
            .locate(&d.cloud, up, &self.locate_cfg)
            .ok()
            .and_then(|l| l.container.clone())
            .filter(|c| c.confidence >= self.cfg.min_confidence);
        self.move_hand(stow_pose())?;
        let Some(c) = found else {
            return fail(
                Step::Localize,
                Reason::LocalizationFailed,
                "no container found on its location after the release",
            );
        };
        let t_odom_found = self.t_odom_base() * d.t_base_camera * c.t_camera_grasp;
        let error = (t_odom_found.translation.vector - g).norm();
        if error > self.cfg.behaviour.return_tolerance_m {
            return fail(
                Step::Localize,
                Reason::LocalizationImplausible,
                format!(
                    "the container found is {:.0} mm from where it was picked",
                    error * 1e3
                ),
            );
        }
        Ok((error, ev))
    }

    /// To the trolley and onto its reject slot, verified from above like a place.
    fn place_on_reject_slot(
        &mut self,
        size: [f64; 3],
    ) -> Result<(usize, Vec<EvidenceRef>), StepError> {
        let Some(spot) = self.site.trolley.reject_slot else {
            return fail(
                Step::Place,
                Reason::ReturnFailed,
                "the site declares no reject slot on the trolley",
            );
        };
        let fix = self.approach_trolley()?;
        if !self.robot.gripper().holding {
            return fail(
                Step::Place,
                Reason::ContainerLost,
                "nothing in the gripper at the trolley",
            );
        }
        let p = self.trolley_point(&fix, spot);
        let (inside, ev) = self.put_down_on_trolley(&fix, p, size)?;
        if inside < self.cfg.behaviour.place_min_points {
            return fail(
                Step::Place,
                Reason::PlaceNotVerified,
                format!("{inside} depth points on the reject slot"),
            );
        }
        Ok((inside, ev))
    }
}
