//! Behaviour: the trolley found from depth when its marker is not read from
//! anywhere (a sticker over a corner, a shadow edge across a worn marker).
//! The front body cameras' depth, a few frames of each merged, gives the
//! trolley's front: a vertical plane as wide as the site's trolley, where
//! the map (or the last estimate) puts it. Its middle and normal stand in
//! for the marker's, which sits at the middle of that front.

use super::navigate_marker::Sighting;
use super::*;
use crate::event::DepthFront;
use kitpick_perception::{fit_vertical_front, FrontPrior};

/// Depth frames merged per front camera: a stereo matcher's holes on a
/// plain panel fall elsewhere in each frame.
const FRAMES: usize = 3;
/// How far the front may stand from where it is expected, metres (the map's
/// trolley and the odometry since the last marker read).
const SLACK: f64 = 0.3;
/// How far the measured width may differ from the site's, metres: a front
/// hidden in part (a person, a pallet) changes it by more.
const WIDTH_TOLERANCE: f64 = 0.04;

impl Mission<'_> {
    /// The trolley's marker frame (odometry) from depth, searched for around
    /// `expected`; None when the behaviour is off, the site gives no trolley
    /// size, or no front of that width is there.
    pub(super) fn trolley_from_depth(&mut self, expected: &MarkerFix) -> Option<Sighting> {
        if !self.cfg.behaviour.trolley_from_depth {
            return None;
        }
        let [width, _] = self.site.trolley.size?;
        let top = self.site.trolley.top_height;
        let t_odom_base = self.t_odom_base();
        let mut points = Vec::new();
        for cam in [CameraId::FrontLeft, CameraId::FrontRight] {
            for _ in 0..FRAMES {
                let Ok(Frame::Depth(d)) = self.robot.capture(cam, Capture::Depth) else {
                    continue;
                };
                let t_odom_camera = t_odom_base * d.t_base_camera;
                points.extend(d.cloud.points.iter().filter(|p| p[2].is_finite()).map(|p| {
                    (t_odom_camera * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                        .coords
                }));
            }
        }
        let base = t_odom_base.translation.vector;
        let range = (expected.pos - base).xy().norm();
        let prior = FrontPrior {
            center: expected.pos,
            normal: expected.normal,
            width,
            // Clear of the bottom shelf and of what stands on the top.
            band: (0.25, top - 0.08),
            slack: SLACK,
            max_turn: 15f64.to_radians(),
            // A stereo camera's depth error grows with the square of the range.
            tolerance: 0.015 + 0.01 * range * range,
            width_tolerance: WIDTH_TOLERANCE,
        };
        let fit = match fit_vertical_front(&points, &prior, 0x7201) {
            Ok(f) => f,
            Err(e) => {
                self.say(&format!(
                    "  → the trolley's front not found from depth: {e}"
                ));
                return None;
            }
        };
        let image = self.grey(CameraId::FrontLeft)?;
        let n = fit.normal;
        // The marker frame: x along the front, y up, z out of it.
        let t_odom_marker = pose_from_axes(Vec3::z().cross(&n), Vec3::z(), n, fit.center);
        Some(Sighting {
            t_odom_marker,
            ambiguity: 0.0,
            image,
            via: Vec::new(),
            from_depth: Some(DepthFront {
                width_m: fit.width,
                points: fit.points,
                rms_m: fit.rms,
            }),
        })
    }
}
