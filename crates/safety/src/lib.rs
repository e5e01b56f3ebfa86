//! The safety layer: a person detector runs on every body camera; the
//! distance of each person is the person's own: of the depth points that are
//! the person (the detector's cluster, or for an image detector the largest
//! depth cluster in the centre of its box — never whatever else the box
//! holds, such as a trolley in front of someone far behind it); when anyone is
//! closer than the protective distance the robot stops at once, and it
//! resumes only after the area has been clear for a while. Fail-safe: a
//! missing or stale frame counts as a person at distance zero, and a person
//! coming closer whom the cameras lose sight of is held for a moment where
//! they would be by then ([`track`]).
//!
//! # Choosing the protective distance
//!
//! Following ISO 13855's `S = K·T + C`: a person walking at `K` = 1.6 m/s
//! towards the robot covers `K·T` while the robot notices (up to one check
//! period plus processing) and stops (its speed over its deceleration), and
//! `C` covers the measurement error. With the defaults — checks every
//! 0.25 s, which the mission's 0.1 s control ticks make 0.3 s while it
//! moves, the simulated Spot braking from 1 m/s at 1 m/s² in 1 s — `T` ≈
//! 1.35 s, so a person walking straight at a full-speed robot needs about
//! 2.2 m + C; the 2 m default (the study's) is right for the slower speeds
//! the mission drives near racks and the trolley (≤ 0.5 m/s there, `T` ≈
//! 0.85 s, 1.4 m + C). Raise `protective_distance` for faster driving or a
//! longer check period.

use kitpick_geometry::{Footprint, PinholeIntrinsics, Pose, Vec3};
use kitpick_robot::{CameraId, DepthFrame, GreyFrame};

/// A person found in one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Box in the depth image, pixels (u0, v0, u1, v1).
    pub bbox: [f64; 4],
    /// Detector confidence in [0, 1].
    pub score: f64,
    /// The person's own horizontal distance from the base, metres, when the
    /// detector knows which points are the person (else measured in the box).
    pub distance: Option<f64>,
}

/// A person detector. It sees one body camera's greyscale image (when
/// captured) and depth frame, and returns boxes in the depth image.
pub trait PersonDetector: Send {
    /// Name for the log.
    fn name(&self) -> &str;
    /// Finds people.
    fn detect(
        &mut self,
        grey: Option<&GreyFrame>,
        depth: &DepthFrame,
        ctx: &SceneContext,
    ) -> Vec<Detection>;
    /// Whether the detector needs the greyscale image (image detectors do; depth ones do not).
    fn needs_grey(&self) -> bool {
        false
    }
}

/// What the site map says about where static things are (racks, trolley,
/// obstacles, walls): floor rectangles in the odometry frame, and the robot's
/// current odometry pose (x, y, yaw).
#[derive(Debug, Clone, Default)]
pub struct SceneContext {
    /// Static rectangles, odometry frame.
    pub static_footprints: Vec<Footprint>,
    /// Base pose in the odometry frame.
    pub t_odom_base: [f64; 3],
    /// Boxes in the base frame (min, max corners) holding the robot's own
    /// load, e.g. the container it carries: not a person.
    pub own_load: Vec<([f64; 3], [f64; 3])>,
}

/// Whether (x, y) lies farther than `r` from the origin, as `hypot` says;
/// `hypot` only near the circle, where squaring could round the other way
/// (it is asked of every depth point, and `hypot` is slow).
#[inline]
fn beyond(x: f64, y: f64, r: f64) -> bool {
    let d2 = x * x + y * y;
    let (lo, hi) = (r * (1.0 - 1e-9), r * (1.0 + 1e-9));
    if d2 < lo * lo {
        false
    } else if d2 > hi * hi {
        true
    } else {
        x.hypot(y) > r
    }
}

/// The detector shipped with kitpick (no model needed): people are what the
/// depth shows standing upright where the site map has nothing — point
/// clusters on the floor plan between 1.2 and 2.2 m tall (or at least
/// 0.3 m where the frame does not show what is above them) and at most a
/// metre across, away from racks, trolley, obstacles and walls.
#[derive(Debug, Clone)]
pub struct DepthPersonDetector {
    /// Floor-plan cell size, metres.
    pub cell: f64,
    /// Lowest top of a person, metres.
    pub min_height: f64,
    /// Widest person cluster, metres.
    pub max_width: f64,
    /// Margin around static footprints, metres.
    pub static_margin: f64,
    /// Fewest points in a cluster.
    pub min_points: usize,
    /// Farthest range considered, metres.
    pub max_range: f64,
    /// Lowest top of a cluster the frame cuts off (the image's edge, not the
    /// object, ends it), metres: a close person's leg beside the image's
    /// edge shows only up to about knee height.
    pub min_cut_off_height: f64,
}

/// Stereo depth's scatter per square metre of range, metres: 3σ at 0.08 px
/// disparity noise (the error grows with the square of the range).
const STEREO_SCATTER: f64 = 0.02;

/// How far above a cluster's highest point the frame is asked whether it
/// could have shown more, metres (well above the depth noise at the ranges
/// where the frame cuts people off).
const CUT_OFF_PROBE: f64 = 0.15;

impl Default for DepthPersonDetector {
    fn default() -> Self {
        Self {
            cell: 0.1,
            min_height: 1.2,
            max_width: 1.1,
            static_margin: 0.12,
            min_points: 25,
            max_range: 6.0,
            min_cut_off_height: 0.3,
        }
    }
}

impl PersonDetector for DepthPersonDetector {
    fn name(&self) -> &str {
        "depth-clusters"
    }

    fn detect(
        &mut self,
        _grey: Option<&GreyFrame>,
        depth: &DepthFrame,
        ctx: &SceneContext,
    ) -> Vec<Detection> {
        let [ox, oy, oyaw] = ctx.t_odom_base;
        let (cs, sn) = (oyaw.cos(), oyaw.sin());
        let w = depth.cloud.width;
        // The static footprints a point looked at can lie in (within range,
        // grown by the widest margin), with their headings' cosines and sines,
        // once per frame instead of once per point; in the map's order, so
        // the answer is the same.
        let (z_top, range) = (2.3, self.max_range * (1.0 + 1e-6));
        let widest = self.static_margin + STEREO_SCATTER * (range * range + z_top * z_top);
        let near: Vec<(&Footprint, f64, f64)> = ctx
            .static_footprints
            .iter()
            .filter(|f| {
                let reach = (f.half[0] + widest).hypot(f.half[1] + widest);
                (f.center[0] - ox).hypot(f.center[1] - oy) <= range + reach + 0.01
            })
            .map(|f| (f, f.yaw.cos(), f.yaw.sin()))
            .collect();
        // The footprint that held the last static point is asked first: the
        // frame's points come row by row, so the next one is most often on
        // the same rack or wall (asking them all in the map's order was a
        // third of the detector). Any footprint holding the point gives the
        // same answer.
        let last = std::cell::Cell::new(0usize);
        let is_static = |x: f64, y: f64, margin: f64| {
            let holds = |k: usize| {
                let (f, c, s) = near[k];
                f.contains_turned(x, y, margin, c, s)
            };
            let l = last.get();
            if l < near.len() && holds(l) {
                return true;
            }
            match (0..near.len()).find(|&k| k != l && holds(k)) {
                Some(k) => {
                    last.set(k);
                    true
                }
                None => false,
            }
        };
        // Points above the floor, not explained by the map, binned on the floor plan.
        let mut cells: std::collections::HashMap<(i32, i32), FloorCell> = Default::default();
        for (i, p) in depth.cloud.points.iter().enumerate() {
            if !p[2].is_finite() {
                continue;
            }
            let pb =
                depth.t_base_camera * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if pb.z < 0.15 || pb.z > z_top || beyond(pb.x, pb.y, self.max_range) {
                continue;
            }
            let q = [pb.x, pb.y, pb.z];
            if ctx
                .own_load
                .iter()
                .any(|(lo, hi)| (0..3).all(|k| q[k] >= lo[k] && q[k] <= hi[k]))
            {
                continue;
            }
            let (x, y) = (ox + cs * pb.x - sn * pb.y, oy + sn * pb.x + cs * pb.y);
            // Widen the margin around mapped structure by the depth's scatter.
            let r2 = pb.coords.norm_squared();
            if is_static(x, y, self.static_margin + STEREO_SCATTER * r2) {
                continue;
            }
            let key = (
                (pb.x / self.cell).floor() as i32,
                (pb.y / self.cell).floor() as i32,
            );
            let e = cells.entry(key).or_insert(FloorCell {
                top: f64::NEG_INFINITY,
                top_index: i,
                points: Vec::new(),
            });
            if pb.z > e.top {
                (e.top, e.top_index) = (pb.z, i);
            }
            e.points.push(i);
        }
        // Sparse cells are scatter, not surfaces.
        cells.retain(|_, c| c.points.len() >= 3);
        // Connected cells (8-neighbourhood) form clusters.
        let mut seen = std::collections::HashSet::new();
        let mut out = Vec::new();
        let keys: Vec<(i32, i32)> = {
            let mut k: Vec<_> = cells.keys().copied().collect();
            k.sort();
            k
        };
        for start in keys {
            if !seen.insert(start) {
                continue;
            }
            let mut stack = vec![start];
            let mut members = Vec::new();
            while let Some(c) = stack.pop() {
                members.push(c);
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        let n = (c.0 + dx, c.1 + dy);
                        if cells.contains_key(&n) && seen.insert(n) {
                            stack.push(n);
                        }
                    }
                }
            }
            let count: usize = members.iter().map(|c| cells[c].points.len()).sum();
            let (top, top_index) = members
                .iter()
                .map(|c| (cells[c].top, cells[c].top_index))
                .fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
            let (x0, x1) = members
                .iter()
                .fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.0), a.1.max(c.0)));
            let (y0, y1) = members
                .iter()
                .fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.1), a.1.max(c.1)));
            let extent = ((x1 - x0 + 1).max(y1 - y0 + 1)) as f64 * self.cell;
            if count < self.min_points || extent > self.max_width {
                continue;
            }
            let (mut u0, mut v0, mut u1, mut v1) = (
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            );
            for c in &members {
                for &i in &cells[c].points {
                    let (u, v) = ((i % w) as f64, (i / w) as f64);
                    u0 = u0.min(u);
                    v0 = v0.min(v);
                    u1 = u1.max(u);
                    v1 = v1.max(v);
                }
            }
            // Close up, a person is cut off by the top of the image: then
            // reaching up out of the frame counts as tall enough. Beside the
            // image's edges a camera pitched down sees even less of a close
            // person (vertical lines lean outwards going up), and stereo
            // loses plain clothes in blobs; so a cluster also counts when the
            // frame does not show the place just above its highest point
            // empty. (An unmapped object 0.3–1.2 m tall with nothing
            // measurable above it then counts too: the conservative side.)
            let cut_off = (v0 <= 1.0 && top >= 0.5)
                || (top >= self.min_cut_off_height && !shows_above(depth, top_index));
            if top < self.min_height && !cut_off {
                continue;
            }
            let score =
                (top / 1.7).min(1.0) * (count as f64 / (self.min_points as f64 * 4.0)).min(1.0);
            let mut ranges: Vec<f64> = members
                .iter()
                .flat_map(|c| cells[c].points.iter())
                .filter_map(|&i| horizontal_range(depth, i))
                .collect();
            out.push(Detection {
                bbox: [u0, v0, u1, v1],
                score,
                distance: near_end(&mut ranges),
            });
        }
        out
    }
}

/// The points of a depth frame that fall in one floor-plan cell.
struct FloorCell {
    /// The highest point's height above the floor, metres.
    top: f64,
    /// The highest point's index in the frame.
    top_index: usize,
    /// The points' indices in the frame.
    points: Vec<usize>,
}

/// Whether `depth`'s frame shows the place [`CUT_OFF_PROBE`] straight above
/// its point `i` to be empty: the place is in the image (a pixel inside its
/// border) and that pixel measured a depth at or beyond it. If the place is
/// out of the frame, hidden behind something nearer, or its pixel has no
/// depth (stereo finds none on plain cloth), whatever point `i` is the top
/// of may go on up unseen.
fn shows_above(depth: &DepthFrame, i: usize) -> bool {
    let p = depth.cloud.points[i];
    let pb = depth.t_base_camera * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let above = depth.t_base_camera.inverse() * (pb + Vec3::z() * CUT_OFF_PROBE);
    let (w, h) = (depth.cloud.width, depth.cloud.height);
    let Some((u, v)) = depth.intrinsics.project(&above.coords) else {
        return false;
    };
    if u < 1.0 || v < 1.0 || u > w as f64 - 2.0 || v > h as f64 - 2.0 {
        return false;
    }
    let seen = depth.cloud.points[v.round() as usize * w + u.round() as usize][2] as f64;
    // Behind the place by at least the depth's scatter (and 5 cm), or beyond it.
    seen.is_finite() && seen >= above.z - (0.05 + STEREO_SCATTER * above.z * above.z)
}

/// Horizontal distance from the base of point `i` of `depth`, metres (None
/// for a point without depth).
fn horizontal_range(depth: &DepthFrame, i: usize) -> Option<f64> {
    let p = depth.cloud.points[i];
    if !p[2].is_finite() {
        return None;
    }
    let pb = depth.t_base_camera * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    Some(pb.x.hypot(pb.y))
}

/// Where a set of ranges of one body begins: its 5th percentile (the
/// nearest part of the person, robust to a stray pixel), or None when empty.
fn near_end(ranges: &mut [f64]) -> Option<f64> {
    if ranges.is_empty() {
        return None;
    }
    ranges.sort_by(f64::total_cmp);
    Some(ranges[ranges.len() / 20])
}

/// Gap in range, metres, that separates two bodies seen in one box (a person
/// is at most about 0.5 m deep; a trolley or shelf in front stands apart).
const BODY_GAP: f64 = 0.3;

/// Distance of the person in a detection box (for detectors that give only
/// a box): the points of the central 60 % of the box, split into bodies
/// where their ranges jump by more than [`BODY_GAP`]; the person is the body
/// with the most points (it fills the centre of its own box) and its
/// distance is where that body begins. None when the box holds no depth.
pub fn distance_in_box(depth: &DepthFrame, bbox: &[f64; 4]) -> Option<f64> {
    let (w, h) = (depth.cloud.width, depth.cloud.height);
    let [u0, v0, u1, v1] = *bbox;
    let (cu, cv, hu, hv) = (
        (u0 + u1) / 2.0,
        (v0 + v1) / 2.0,
        (u1 - u0) * 0.3,
        (v1 - v0) * 0.3,
    );
    let (a, b) = (
        ((cu - hu).floor().max(0.0)) as usize,
        ((cu + hu).ceil() as usize).min(w.saturating_sub(1)),
    );
    let (c, d) = (
        ((cv - hv).floor().max(0.0)) as usize,
        ((cv + hv).ceil() as usize).min(h.saturating_sub(1)),
    );
    let mut ds: Vec<f64> = (c..=d)
        .flat_map(|v| (a..=b).map(move |u| v * w + u))
        .filter_map(|i| horizontal_range(depth, i))
        .collect();
    if ds.is_empty() {
        return None;
    }
    ds.sort_by(f64::total_cmp);
    // Runs of ranges without a gap: the bodies in the box, nearest first.
    let mut best = (0, 0);
    let mut start = 0;
    for i in 1..=ds.len() {
        if i == ds.len() || ds[i] - ds[i - 1] > BODY_GAP {
            if i - start > best.1 - best.0 {
                best = (start, i);
            }
            start = i;
        }
    }
    near_end(&mut ds[best.0..best.1])
}

/// Maps a box from a greyscale image to the depth image of the same camera
/// pose (different intrinsics), for image detectors.
pub fn grey_box_to_depth(
    bbox: &[f64; 4],
    grey: &PinholeIntrinsics,
    t_base_grey: &Pose,
    depth: &PinholeIntrinsics,
    t_base_depth: &Pose,
) -> Option<[f64; 4]> {
    let r = t_base_depth.rotation.inverse() * t_base_grey.rotation;
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for (u, v) in [
        (bbox[0], bbox[1]),
        (bbox[2], bbox[1]),
        (bbox[0], bbox[3]),
        (bbox[2], bbox[3]),
    ] {
        let ray: Vec3 = r * grey.ray(u, v);
        let (du, dv) = depth.project(&ray)?;
        b = [b[0].min(du), b[1].min(dv), b[2].max(du), b[3].max(dv)];
    }
    Some(b)
}

/// Safety settings.
#[derive(Debug, Clone)]
pub struct SafetyConfig {
    /// Stop when a person is closer than this, metres.
    pub protective_distance: f64,
    /// Resume after the area has been clear this long, seconds.
    pub clear_time: f64,
    /// A frame older than this counts as missing, seconds.
    pub max_frame_age: f64,
    /// Time between checks, seconds.
    pub check_period: f64,
    /// Depth decimation per axis for the checks.
    pub decimate: u32,
    /// How long a person coming closer whom the cameras lose sight of is
    /// held where they would be by now, seconds (0: not at all; see
    /// [`track`]).
    pub lost_person_hold_s: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            protective_distance: 2.0,
            clear_time: 2.0,
            max_frame_age: 0.5,
            check_period: 0.25,
            decimate: 4,
            lost_person_hold_s: 1.0,
        }
    }
}

/// Result of one check.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckResult {
    /// Nearest person, metres (0 for a missing or stale frame), if any.
    pub nearest: Option<f64>,
    /// Camera that saw it.
    pub camera: Option<CameraId>,
    /// Why (person, stale frame, missing frame).
    pub reason: String,
    /// Whether the robot must stop.
    pub unsafe_now: bool,
    /// The nearest person's box in that camera's depth image, pixels (u0, v0, u1, v1).
    pub bbox: Option<[f64; 4]>,
}

/// Runs the detector over all body cameras and decides.
pub struct SafetyMonitor {
    /// Settings.
    pub config: SafetyConfig,
    detector: Box<dyn PersonDetector>,
    /// The depth frames of the last check, kept (moved, not copied) so an
    /// observer can show what the check saw.
    last_frames: Vec<(CameraId, DepthFrame)>,
    hold: track::LostPersonHold,
}

impl SafetyMonitor {
    /// A monitor with the given detector.
    pub fn new(config: SafetyConfig, detector: Box<dyn PersonDetector>) -> Self {
        Self {
            hold: track::LostPersonHold::default(),
            config,
            detector,
            last_frames: Vec::new(),
        }
    }

    /// The depth frame of `camera` the last check used, if it got one.
    pub fn last_frame(&self, camera: CameraId) -> Option<&DepthFrame> {
        self.last_frames
            .iter()
            .find(|(c, _)| *c == camera)
            .map(|(_, f)| f)
    }

    /// The detector's name.
    pub fn detector_name(&self) -> &str {
        self.detector.name()
    }

    /// One check of every body camera.
    pub fn check(
        &mut self,
        robot: &mut dyn kitpick_robot::Robot,
        ctx: &SceneContext,
    ) -> CheckResult {
        let now = robot.now();
        self.last_frames.clear();
        let mut nearest: Option<(f64, CameraId, String, Option<[f64; 4]>)> = None;
        // The nearest person seen (frame faults aside), for the hold.
        let mut nearest_person: Option<(f64, CameraId)> = None;
        let mut consider = |d: f64, cam: CameraId, why: String, bbox: Option<[f64; 4]>| {
            if nearest.as_ref().is_none_or(|n| d < n.0) {
                nearest = Some((d, cam, why, bbox));
            }
        };
        for cam in CameraId::BODY {
            let depth = match robot.capture(
                cam,
                kitpick_robot::Capture::DepthDecimated(self.config.decimate),
            ) {
                Ok(kitpick_robot::Frame::Depth(d)) => d,
                Ok(_) | Err(_) => {
                    consider(
                        0.0,
                        cam,
                        format!("no frame from {}", cam.spot_depth_source()),
                        None,
                    );
                    continue;
                }
            };
            if now - depth.stamp > self.config.max_frame_age {
                consider(
                    0.0,
                    cam,
                    format!(
                        "stale frame from {} ({:.1} s old)",
                        cam.spot_depth_source(),
                        now - depth.stamp
                    ),
                    None,
                );
                continue;
            }
            let grey = if self.detector.needs_grey() {
                match robot.capture(cam, kitpick_robot::Capture::Grey) {
                    Ok(kitpick_robot::Frame::Grey(g))
                        if now - g.stamp <= self.config.max_frame_age =>
                    {
                        Some(g)
                    }
                    _ => {
                        consider(
                            0.0,
                            cam,
                            format!("no fresh frame from {}", cam.spot_image_source()),
                            None,
                        );
                        continue;
                    }
                }
            } else {
                None
            };
            for det in self.detector.detect(grey.as_ref(), &depth, ctx) {
                if let Some(d) = det.distance.or_else(|| distance_in_box(&depth, &det.bbox)) {
                    if nearest_person.is_none_or(|n| d < n.0) {
                        nearest_person = Some((d, cam));
                    }
                    consider(
                        d,
                        cam,
                        format!("person at {d:.2} m ({})", self.detector.name()),
                        Some(det.bbox),
                    );
                }
            }
            self.last_frames.push((cam, depth));
        }
        if let Some(h) = self
            .hold
            .update(now, nearest_person, self.config.lost_person_hold_s)
        {
            consider(
                h.distance,
                h.camera,
                format!(
                    "person lost from view at {:.2} m, coming {:.1} m/s closer: held at {:.2} m",
                    h.last_seen, h.closing, h.distance
                ),
                None,
            );
        }
        match nearest {
            Some((d, cam, why, bbox)) => CheckResult {
                nearest: Some(d),
                camera: Some(cam),
                unsafe_now: d < self.config.protective_distance,
                reason: why,
                bbox,
            },
            None => CheckResult {
                nearest: None,
                camera: None,
                reason: "clear".into(),
                unsafe_now: false,
                bbox: None,
            },
        }
    }
}

#[cfg(feature = "onnx")]
pub mod onnx;
pub mod track;

#[cfg(test)]
mod tests {
    use super::*;
    use kitpick_cloud::PointCloud;

    #[test]
    fn beyond_agrees_with_hypot_at_and_around_the_circle() {
        for i in 0..20_000 {
            let a = i as f64 * 0.000_317;
            let r = 4.0 + (i % 7) as f64 * 0.37;
            // From well inside to well outside, and within ulps of the circle.
            for f in [0.5, 1.0 - 1e-12, 1.0, 1.0 + 1e-15, 1.0 + 1e-12, 1.5] {
                let (x, y) = (r * f * a.cos(), r * f * a.sin());
                assert_eq!(beyond(x, y, r), x.hypot(y) > r, "({x}, {y}) r {r}");
            }
        }
    }
    use kitpick_geometry::pose_from_axes;

    /// A body camera at 0.5 m height looking along base x (optical z), 80 × 60
    /// pixels, seeing a depth `z(u, v)` per pixel (NaN: none).
    fn frame(z: impl Fn(usize, usize) -> f64) -> DepthFrame {
        let k = PinholeIntrinsics::from_fov(80, 60, 1.2, 0.9);
        let mut points = Vec::new();
        for v in 0..60 {
            for u in 0..80 {
                let p = k.ray(u as f64, v as f64) * z(u, v);
                points.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        DepthFrame {
            cloud: PointCloud {
                points,
                width: 80,
                height: 60,
            },
            intrinsics: k,
            t_base_camera: pose_from_axes(
                -Vec3::y(),
                -Vec3::z(),
                Vec3::x(),
                Vec3::new(0.0, 0.0, 0.5),
            ),
            stamp: 0.0,
        }
    }

    #[test]
    fn a_person_behind_a_trolley_is_as_far_as_the_person() {
        // Two fifths of the box centre are the trolley's side at 1.2 m, the rest a
        // person at 4 m: the old 30th percentile of the box said 1.2 m.
        let depth = frame(|u, v| {
            if !(30..50).contains(&u) {
                f64::NAN
            } else if v >= 38 {
                1.2
            } else {
                4.0 + 0.002 * (u as f64 - 40.0).abs()
            }
        });
        let d = distance_in_box(&depth, &[30.0, 10.0, 49.0, 59.0]).unwrap();
        assert!((d - 4.0).abs() < 0.05, "{d}");
        // The person alone in the box: the nearest of the person.
        let depth = frame(|u, _| if (30..50).contains(&u) { 2.5 } else { f64::NAN });
        let d = distance_in_box(&depth, &[30.0, 10.0, 49.0, 59.0]).unwrap();
        assert!((d - 2.5).abs() < 0.05, "{d}");
        assert_eq!(
            distance_in_box(&frame(|_, _| f64::NAN), &[0.0, 0.0, 79.0, 59.0]),
            None
        );
    }

    /// A person 3 m ahead, 0.5 m wide, seen up to 1.6 m (the top of the
    /// view), and nothing else.
    fn person_3m_ahead() -> DepthFrame {
        frame(|u, v| {
            let k = PinholeIntrinsics::from_fov(80, 60, 1.2, 0.9);
            let r = k.ray(u as f64, v as f64);
            let (x, y) = (r.x * 3.0, -r.y * 3.0 + 0.5);
            if x.abs() < 0.25 && (0.0..1.7).contains(&y) {
                3.0
            } else {
                f64::NAN
            }
        })
    }

    #[test]
    fn the_depth_detector_measures_its_own_cluster() {
        // A 1.6 m tall person 3 m ahead (the camera at 0.5 m sees from 0.5 m
        // below to 1.1 m above itself at 3 m within its 0.9 rad field), and
        // nothing else.
        let depth = person_3m_ahead();
        let dets = DepthPersonDetector::default().detect(None, &depth, &SceneContext::default());
        assert_eq!(dets.len(), 1, "{dets:?}");
        let d = dets[0].distance.unwrap();
        assert!((d - 3.0).abs() < 0.05, "{d}");
    }

    /// A box 0.4 m wide and 0.45 m tall 1.5 m ahead, not on the map, and
    /// behind it a mapped wall at 3 m (`wall`) or nothing measurable.
    fn low_box_ahead(wall: bool) -> (DepthFrame, SceneContext) {
        let depth = frame(|u, v| {
            let k = PinholeIntrinsics::from_fov(80, 60, 1.2, 0.9);
            let r = k.ray(u as f64, v as f64);
            let (y, z) = (r.x * 1.5, 0.5 - r.y * 1.5);
            if y.abs() < 0.2 && (0.0..0.45).contains(&z) {
                1.5
            } else if wall {
                3.0
            } else {
                f64::NAN
            }
        });
        let ctx = SceneContext {
            static_footprints: vec![Footprint {
                center: [3.1, 0.0],
                yaw: 0.0,
                half: [0.1, 5.0],
                what: "wall".into(),
            }],
            ..SceneContext::default()
        };
        (depth, ctx)
    }

    #[test]
    fn a_low_object_is_a_person_only_where_the_frame_hides_what_is_above_it() {
        let mut det = DepthPersonDetector::default();
        // The wall shows through the place above the box: the box ends there.
        let (depth, ctx) = low_box_ahead(true);
        assert!(det.detect(None, &depth, &ctx).is_empty());
        // Nothing measurable above it: it may be the lower part of someone
        // (the conservative side), at the box's distance.
        let (depth, ctx) = low_box_ahead(false);
        let dets = det.detect(None, &depth, &ctx);
        assert_eq!(dets.len(), 1, "{dets:?}");
        assert!((dets[0].distance.unwrap() - 1.5).abs() < 0.05, "{dets:?}");
        // Lower than the cut-off floor, it is never a person.
        det.min_cut_off_height = 0.5;
        assert!(det.detect(None, &depth, &ctx).is_empty());
    }

    #[test]
    fn a_footprint_centred_out_of_range_still_explains_its_points() {
        // The person of the test above, 3 m ahead, inside a long mapped
        // footprint whose centre lies 11.45 m from the base (beyond the 6 m
        // range): its points are structure, not a person. The base stands
        // turned in the odometry frame.
        let depth = person_3m_ahead();
        let (ox, oy, yaw) = (10.0, -5.0, 0.7f64);
        let at = |bx: f64, half_x: f64| SceneContext {
            static_footprints: vec![Footprint {
                center: [ox + yaw.cos() * bx, oy + yaw.sin() * bx],
                yaw,
                half: [half_x, 1.0],
                what: "wall".into(),
            }],
            t_odom_base: [ox, oy, yaw],
            own_load: Vec::new(),
        };
        let mut det = DepthPersonDetector::default();
        assert!(det.detect(None, &depth, &at(11.45, 8.55)).is_empty());
        // Moved 0.6 m away (its near end then 0.3 m beyond the person's back
        // even with the margin), it explains nothing.
        assert_eq!(det.detect(None, &depth, &at(12.05, 8.55)).len(), 1);
    }
}
