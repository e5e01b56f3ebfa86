//! Behaviour: navigate to a rack or trolley marker — an angled approach,
//! the estimate refined on the way in, settled head-on at the stand-off.
//! A marker the approach point does not show is looked for again head-on
//! from closer; a rack whose own marker is not read is found from its
//! location markers at their layout positions, a trolley whose marker is
//! read nowhere from its front in depth (`trolley_depth`).

use super::*;
use crate::event::DepthFront;
use kitpick_geometry::layout::location_x;

/// What the base navigates to, as the cameras find it.
#[derive(Clone, Copy)]
pub(super) enum Target<'s> {
    /// One marker (the trolley's).
    Marker {
        /// Marker ID.
        id: u32,
        /// Side, metres.
        side: f64,
    },
    /// A rack: its own marker, or its location markers.
    Rack(&'s SiteRack),
}

impl Target<'_> {
    fn id(&self) -> u32 {
        match self {
            Target::Marker { id, .. } => *id,
            Target::Rack(r) => r.marker_id,
        }
    }
}

/// A target found in an image (or, the trolley, in depth).
pub(super) struct Sighting {
    /// The target's marker frame in the odometry frame (z out of its front).
    pub(super) t_odom_marker: Pose,
    /// How little its normal is to be trusted (IPPE ambiguity ratio; for
    /// location markers of one column only, infinite).
    pub(super) ambiguity: f64,
    /// The image it was found in.
    pub(super) image: GreyFrame,
    /// The location markers it was found from (empty: from its own marker).
    pub(super) via: Vec<u32>,
    /// The front it was found from in depth (None: from a marker).
    pub(super) from_depth: Option<DepthFront>,
}

/// Whether a marker pose's normal `n` (IPPE ambiguity ratio `amb`) is
/// trusted over the `reference` direction (the site map's, or the last
/// fix's): unambiguous, and no further from it than a rack stands from its
/// mapped direction.
fn normal_trusted(b: &BehaviourConfig, amb: f64, n: &Vec3, reference: &Vec3) -> bool {
    amb <= b.ambiguity_limit && n.angle(reference) <= b.max_normal_deviation_rad
}

/// The rack's marker frame from location markers read in one image: their
/// positions against their layout positions along the rack. Two columns or
/// more give the rack's direction (a 5 cm marker's own normal is worth
/// little, and the shelf front it sits on may be bent); one column takes
/// the prior's. None when nothing fits the layout.
fn rack_from_locations(
    rack: &SiteRack,
    seen: &[(f64, Vec3)],
    prior_normal: Option<Vec3>,
) -> Option<(Pose, f64)> {
    let n = seen.len() as f64;
    if seen.is_empty() {
        return None;
    }
    let x_mean = seen.iter().map(|s| s.0).sum::<f64>() / n;
    let p_mean = seen.iter().map(|s| s.1).sum::<Vec3>() / n;
    let sxx: f64 = seen.iter().map(|s| (s.0 - x_mean).powi(2)).sum();
    let (right, ambiguity) = if sxx > (rack.location_width / 2.0).powi(2) {
        let slope = seen
            .iter()
            .map(|s| (s.1 - p_mean) * (s.0 - x_mean))
            .sum::<Vec3>()
            / sxx;
        let slope = Vec3::new(slope.x, slope.y, 0.0);
        // Positions one metre of layout apart must lie about a metre apart:
        // otherwise a marker was misread or the layout is wrong.
        if (slope.norm() - 1.0).abs() > 0.1 {
            return None;
        }
        (slope.normalize(), 0.0)
    } else {
        let n = prior_normal?;
        (Vec3::new(-n.y, n.x, 0.0), f64::INFINITY)
    };
    let normal = Vec3::new(right.y, -right.x, 0.0);
    let origin = p_mean - right * x_mean;
    let up = normal.cross(&right);
    Some((pose_from_axes(right, up, normal, origin), ambiguity))
}

impl Mission<'_> {
    /// Looks for the target in the cameras. A rack whose own marker is not
    /// in view is found from its location markers, when allowed.
    pub(super) fn observe_target(
        &mut self,
        cams: &[CameraId],
        target: Target,
        prior_normal: Option<Vec3>,
    ) -> Option<Sighting> {
        let (id, side) = match target {
            Target::Marker { id, side } => (id, side),
            Target::Rack(r) => (r.marker_id, r.marker_size),
        };
        if let Some((t, amb, img)) = self.observe(cams, id, side, prior_normal) {
            return Some(Sighting {
                t_odom_marker: t,
                ambiguity: amb,
                image: img,
                via: Vec::new(),
                from_depth: None,
            });
        }
        let Target::Rack(rack) = target else {
            return None;
        };
        if !self.cfg.behaviour.rack_from_location_markers {
            return None;
        }
        let first = rack.first_location_marker_id;
        let count = (rack.rows() * rack.columns) as u32;
        let mut best: Option<Sighting> = None;
        for &cam in cams {
            let Some(g) = self.grey(cam) else { continue };
            let found = self
                .detector
                .detect(&g.image, &self.dict, &DetectorConfig::default());
            let t_odom_camera = self.t_odom_base() * g.t_base_camera;
            let mut seen = Vec::new();
            let mut ids = Vec::new();
            for m in found
                .iter()
                .filter(|m| m.id >= first && m.id < first + count)
            {
                let column = (m.id - first) as usize % rack.columns + 1;
                let Some(p) =
                    estimate_pose(&m.corners, rack.location_marker_size, &g.intrinsics, None)
                else {
                    continue;
                };
                let t = t_odom_camera * p.best.t_camera_marker;
                if let Some(o) = self.observer.as_deref_mut() {
                    o.marker(g.stamp, m.id, &t);
                }
                let x = location_x(rack.columns, rack.location_width, column);
                seen.push((x, t.translation.vector));
                ids.push(m.id);
            }
            if ids.len() <= best.as_ref().map_or(0, |b| b.via.len()) {
                continue;
            }
            if let Some((t, amb)) = rack_from_locations(rack, &seen, prior_normal) {
                best = Some(Sighting {
                    t_odom_marker: t,
                    ambiguity: amb,
                    image: g,
                    via: ids,
                    from_depth: None,
                });
            }
        }
        best
    }

    /// The target again, from a marker or (`by_depth`: its marker was not
    /// read from anywhere) from depth around `fix`.
    fn look_again(
        &mut self,
        cams: &[CameraId],
        target: Target,
        fix: &MarkerFix,
        by_depth: bool,
    ) -> Option<Sighting> {
        let seen = self.observe_target(cams, target, Some(fix.normal));
        if seen.is_none() && by_depth {
            return self.trolley_from_depth(fix);
        }
        seen
    }

    /// Navigates to `standoff` metres head-on in front of a target whose
    /// rough pose the site map gives: angled approach, refined estimates.
    pub(super) fn navigate_to_marker(
        &mut self,
        step: Step,
        target: Target,
        prior: MarkerFix,
        standoff: f64,
    ) -> Result<MarkerFix, StepError> {
        let front = [CameraId::FrontLeft, CameraId::FrontRight];
        let b = self.cfg.behaviour.clone();
        let id = target.id();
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
        let mut seen = self.observe_target(&front, target, Some(prior.normal));
        // Not seen: look around a little.
        for turn in [b.look_around_rad, -b.look_around_rad] {
            if seen.is_some() {
                break;
            }
            let o = self.odom();
            self.drive_to([o[0], o[1], o[2] + turn], 0.05, 0.0)?;
            seen = self.observe_target(&front, target, Some(prior.normal));
        }
        // Still not seen: closer, head-on in front of where the map has it.
        if seen.is_none() {
            let g = prior.pos + prior.normal * b.closer_look_m;
            self.go_to([g.x, g.y, Self::facing(&prior)])?;
            seen = self.observe_target(&front, target, Some(prior.normal));
        }
        // Not read from anywhere: the trolley's front in depth, from here on.
        let by_depth = seen.is_none() && step == Step::NavigateTrolley;
        if step == Step::NavigateTrolley {
            self.trolley_by_depth = by_depth;
        }
        if by_depth {
            seen = self.trolley_from_depth(&prior);
        }
        let Some(first) = seen else {
            return fail(
                step,
                Reason::MarkerNotFound,
                format!("marker {id} not seen from the approach point nor from closer"),
            );
        };
        let mut fix = Self::fix_from(&first.t_odom_marker);
        let trusted = |amb: f64, n: &Vec3| normal_trusted(&b, amb, n, &prior.normal);
        let normal_from_map = !trusted(first.ambiguity, &fix.normal);
        if normal_from_map {
            fix.normal = prior.normal;
        }
        let ev = self.evidence_png(&first.image.image, &format!("{step}_marker_approach"))?;
        let seen = MarkerSeen {
            marker_id: id,
            marker_position_odom: [fix.pos.x, fix.pos.y, fix.pos.z],
            ambiguity: first.ambiguity,
            via_location_markers: first.via,
            from_depth: first.from_depth,
            normal_from_map,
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
        if let Some(s) = self.look_again(&front, target, &fix, by_depth) {
            let f2 = Self::fix_from(&s.t_odom_marker);
            fix.pos = f2.pos;
            if trusted(s.ambiguity, &f2.normal) {
                fix.normal = f2.normal;
            }
        }
        for _ in 0..b.settle_tries {
            let g = fix.pos + fix.normal * standoff;
            self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.4)?;
            // Not read close in (a corner covered, a shadow edge across it, where
            // from farther out it still read): settle on the estimate from farther out.
            let s = self.look_again(&front, target, &fix, by_depth);
            if let Some(s) = &s {
                fix.pos = s.t_odom_marker.translation.vector;
                // A front in depth is measured best from closest.
                if s.from_depth.is_some() {
                    fix.normal = Self::fix_from(&s.t_odom_marker).normal;
                }
            }
            // Check in the base frame: straight ahead at the stand-off.
            let p = self.t_odom_base().inverse() * nalgebra::Point3::from(fix.pos);
            let dist = p.x.hypot(p.y);
            let lateral = p.y;
            if (dist - standoff).abs() < b.settle_tolerance_m
                && lateral.abs() < b.settle_tolerance_m
            {
                let image = match s.as_ref() {
                    Some(s) => Some(&s.image),
                    None => self.last_marker_view.as_ref(),
                };
                let ev = match image.map(|g| g.image.clone()) {
                    Some(img) => self.evidence_png(&img, &format!("{step}_marker_final"))?,
                    None => Vec::new(),
                };
                let from_depth = s.as_ref().and_then(|s| s.from_depth);
                let reached = MarkerReached {
                    marker_id: id,
                    distance_m: dist,
                    lateral_m: lateral,
                    read_close_in: s.is_some() && from_depth.is_none(),
                    via_location_markers: s.map(|s| s.via).unwrap_or_default(),
                    from_depth,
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

    /// Height above the floor (metres) of the grasp point at which a held
    /// container of `size` clears the tallest container the site registers
    /// standing on the trolley, with 3 cm to spare (at least 8 cm above the
    /// top); the grasp point is 1.5 cm above the container's top.
    pub(super) fn trolley_clearance(&self, size: [f64; 3]) -> f64 {
        let tallest = self
            .site
            .containers
            .iter()
            .map(|c| c.size[2])
            .fold(size[2], f64::max);
        self.site.trolley.top_height
            + (tallest + 0.03).max(0.08)
            + size[2]
            + super::place::GRASP_ABOVE_TOP
    }

    /// The carry pose, raised to `z` metres above the floor if lower.
    pub(super) fn over_trolley_pose(&self, z: f64) -> Pose {
        let c = carry_pose().translation.vector;
        level_hand(Vec3::new(c.x, c.y, c.z.max(z)), Vec3::x())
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
            Target::Rack(rack),
            prior,
            self.cfg.standoff,
        )
    }

    /// Navigates to the trolley marker, then closer for the reach,
    /// re-measuring the trolley frame there: its place from the marker (or,
    /// when that is read nowhere, from depth), its direction from its front
    /// in depth when that is found.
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
            Target::Marker {
                id: marker_id,
                side: marker_size,
            },
            prior,
            self.cfg.standoff,
        )?;
        let g = fix.pos + fix.normal * self.cfg.behaviour.trolley_reach_m;
        // Closer in than the stand-off, a held container reaches over the
        // trolley's front row: it is carried above what may stand there.
        if let Some(size) = self.carrying.filter(|_| self.robot.gripper().holding) {
            let hand = self.over_trolley_pose(self.trolley_clearance(size));
            self.move_hand(hand)?;
        }
        self.drive_to([g.x, g.y, Self::facing(&fix)], 0.01, 0.3)?;
        let read = self.observe(
            &[CameraId::FrontLeft, CameraId::FrontRight],
            marker_id,
            marker_size,
            Some(fix.normal),
        );
        let mut f = match read {
            Some((tm, amb, _)) => {
                let mut f = Self::fix_from(&tm);
                if !normal_trusted(&self.cfg.behaviour, amb, &f.normal, &fix.normal) {
                    f.normal = fix.normal;
                }
                f
            }
            None => fix,
        };
        // The trolley's direction from its front in depth: a 15 cm marker's
        // normal is good to about a degree, which on a slot 45 cm in is a
        // centimetre; the front's plane, 90 cm wide, to a few hundredths.
        // Its place stays the marker's, unless the marker was not read on
        // the way in and here neither (then it is the front's middle).
        // Not read here but on the way in, from 2 m or more, its place
        // along the normal is poor (a marker's range comes from its size
        // in the image: at 2.2 m a 15 cm one is 18 px wide in a body camera,
        // so half a pixel is 6 cm; hard kit 7007 put its
        // containers 2.5–7 cm short of their slots): there the front's plane
        // gives that, the marker the rest (the front's middle is off to the
        // side where an end of it is hidden).
        let front = self.trolley_from_depth(&f);
        self.trolley_front = front.as_ref().and_then(|s| s.from_depth);
        if let Some(s) = front {
            let d = Self::fix_from(&s.t_odom_marker);
            f.normal = d.normal;
            if read.is_none() {
                f.pos = if self.trolley_by_depth {
                    d.pos
                } else {
                    f.pos + d.normal * (d.pos - f.pos).dot(&d.normal)
                };
            }
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_marker_normal_is_trusted_only_unambiguous_and_near_the_map() {
        let b = BehaviourConfig::default();
        let map = Vec3::new(0.0, -1.0, 0.0);
        let turned = |deg: f64| {
            let r = deg.to_radians();
            Vec3::new(r.sin(), -r.cos(), 0.0)
        };
        assert!(normal_trusted(&b, 0.3, &turned(0.4), &map));
        assert!(normal_trusted(&b, 0.3, &turned(-9.0), &map));
        // IPPE's other solution, 63° off at an ambiguity of 0.48 (hard kit 1270).
        assert!(!normal_trusted(&b, 0.48, &turned(63.0), &map));
        assert!(!normal_trusted(&b, 0.6, &turned(0.4), &map));
    }
}
