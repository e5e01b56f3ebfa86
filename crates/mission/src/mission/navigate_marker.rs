//! Behaviour: navigate to a rack or trolley marker — an angled approach,
//! the estimate refined on the way in, settled head-on at the stand-off.

use super::*;

impl Mission<'_> {
    /// Navigates to `standoff` metres head-on in front of a marker whose
    /// rough pose the site map gives: angled approach, refined estimates.
    pub(super) fn navigate_to_marker(
        &mut self,
        step: Step,
        id: u32,
        side: f64,
        prior: MarkerFix,
        standoff: f64,
    ) -> Result<MarkerFix, StepError> {
        let front = [CameraId::FrontLeft, CameraId::FrontRight];
        let b = self.cfg.behaviour.clone();
        // Approach point out from the marker, off its axis (on the side we come from).
        let o = self.odom();
        let side_sign = {
            let to_robot = Vec3::new(o[0], o[1], 0.0) - Vec3::new(prior.pos.x, prior.pos.y, 0.0);
            if prior.right().dot(&to_robot) >= 0.0 {
                -1.0
            } else {
                1.0
            }
        };
        let rot = |a: f64| UnitQuaternion::from_axis_angle(&Vec3::z_axis(), a);
        let dir = rot(side_sign * b.approach_angle_deg.to_radians()) * prior.normal;
        let a = prior.pos + dir * b.approach_distance_m;
        self.go_to([a.x, a.y, (-dir.y).atan2(-dir.x)])?;
        let mut seen = self.observe(&front, id, side, Some(prior.normal));
        // Not seen: look around a little.
        for turn in [b.look_around_rad, -b.look_around_rad] {
            if seen.is_some() {
                break;
            }
            let o = self.odom();
            self.drive_to([o[0], o[1], o[2] + turn], 0.05, 0.0)?;
            seen = self.observe(&front, id, side, Some(prior.normal));
        }
        let Some((t, amb, img)) = seen else {
            return fail(
                step,
                Reason::MarkerNotFound,
                format!("marker {id} not seen from the approach point"),
            );
        };
        let mut fix = Self::fix_from(&t);
        if amb > b.ambiguity_limit {
            fix.normal = prior.normal;
        }
        let ev = self.evidence_png(&img.image, &format!("{step}_marker_approach"))?;
        let seen = MarkerSeen {
            marker_id: id,
            marker_position_odom: [fix.pos.x, fix.pos.y, fix.pos.z],
            ambiguity: amb,
        };
        let detail = if step == Step::NavigateTrolley {
            StepDetail::NavigateTrolleyMarkerSeen(seen)
        } else {
            StepDetail::NavigateRackMarkerSeen(seen)
        };
        self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
        // Refine on the way in: halfway at 15°, then head-on.
        let mid_dir = rot(side_sign * b.refine_angle_deg.to_radians()) * fix.normal;
        let mid = fix.pos + mid_dir * (standoff + b.refine_extra_m);
        self.drive_to([mid.x, mid.y, (-mid_dir.y).atan2(-mid_dir.x)], 0.03, 0.5)?;
        if let Some((t, amb, _)) = self.observe(&front, id, side, Some(fix.normal)) {
            let f2 = Self::fix_from(&t);
            fix.pos = f2.pos;
            if amb < b.ambiguity_limit {
                fix.normal = f2.normal;
            }
        }
        for _ in 0..b.settle_tries {
            let g = fix.pos + fix.normal * standoff;
            self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.4)?;
            let Some((t, _, img)) = self.observe(&front, id, side, Some(fix.normal)) else {
                return fail(
                    step,
                    Reason::MarkerNotFound,
                    format!("marker {id} lost close in"),
                );
            };
            // Check in the base frame: straight ahead at the stand-off.
            let m_base = self.t_odom_base().inverse() * t;
            let p = m_base.translation.vector;
            let dist = p.x.hypot(p.y);
            let lateral = p.y;
            fix.pos = t.translation.vector;
            if (dist - standoff).abs() < b.settle_tolerance_m
                && lateral.abs() < b.settle_tolerance_m
            {
                let ev = self.evidence_png(&img.image, &format!("{step}_marker_final"))?;
                let reached = MarkerReached {
                    marker_id: id,
                    distance_m: dist,
                    lateral_m: lateral,
                };
                let detail = if step == Step::NavigateTrolley {
                    StepDetail::NavigateTrolley(reached)
                } else {
                    StepDetail::NavigateRack(reached)
                };
                self.record(Event::Step(StepRecord { ok: true, detail }), ev)?;
                return Ok(fix);
            }
        }
        fail(
            step,
            Reason::AlignmentOutOfTolerance,
            format!("could not settle {standoff} m in front of marker {id}"),
        )
    }

    pub(super) fn rack_prior(&self, rack: &SiteRack) -> MarkerFix {
        // The rack marker sits at the middle of the rack front, low.
        let [x, y, yaw] = rack.pose;
        let n = Vec3::new(yaw.sin(), -yaw.cos(), 0.0);
        MarkerFix {
            pos: Vec3::new(x, y, 0.2),
            normal: n,
        }
    }

    /// Objective 1: stow the hand and navigate to the rack's marker.
    pub(super) fn reach_rack(&mut self, rack: &SiteRack) -> Result<MarkerFix, StepError> {
        self.move_hand(stow_pose())?;
        let prior = self.rack_prior(rack);
        self.navigate_to_marker(
            Step::NavigateRack,
            rack.marker_id,
            rack.marker_size,
            prior,
            self.cfg.standoff,
        )
    }

    /// Navigates to the trolley marker, then closer for the reach,
    /// re-measuring the trolley frame there.
    pub(super) fn approach_trolley(&mut self) -> Result<MarkerFix, StepError> {
        let t = &self.site.trolley;
        let (marker_id, marker_size) = (t.marker_id, t.marker_size);
        let prior = {
            let [x, y, yaw] = t.pose;
            MarkerFix {
                pos: Vec3::new(x, y, 0.35),
                normal: Vec3::new(yaw.sin(), -yaw.cos(), 0.0),
            }
        };
        let fix = self.navigate_to_marker(
            Step::NavigateTrolley,
            marker_id,
            marker_size,
            prior,
            self.cfg.standoff,
        )?;
        let g = fix.pos + fix.normal * self.cfg.behaviour.trolley_reach_m;
        self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.3)?;
        Ok(
            match self.observe(
                &[CameraId::FrontLeft, CameraId::FrontRight],
                marker_id,
                marker_size,
                Some(fix.normal),
            ) {
                Some((tm, amb, _)) => {
                    let mut f = Self::fix_from(&tm);
                    if amb > self.cfg.behaviour.ambiguity_limit {
                        f.normal = fix.normal;
                    }
                    f
                }
                None => fix,
            },
        )
    }
}
