//! The mission's observer that publishes everything on the documented topics.

use crate::convert::{
    calibration, colour, depth_mm, frame_transform, mono8, point_cloud, pose_msg,
};
use crate::{timestamp, RecordError, Sinks};
use foxglove::messages::{
    line_primitive, log, points_annotation, CameraCalibration, Color, CubePrimitive,
    FrameTransform, FrameTransforms, ImageAnnotations, LinePrimitive, Log, Point2, Point3,
    PointCloud, PointsAnnotation, PoseInFrame, PosesInFrame, RawImage, SceneEntity, SceneUpdate,
    SpherePrimitive, TextAnnotation, TextPrimitive, Vector3,
};
use foxglove::Channel;
use kitpick_geometry::Pose;
use kitpick_journal::Record;
use kitpick_mission::{LocalizationSeen, Observer, SiteMap};
use kitpick_robot::{CameraId, DepthFrame, GreyFrame};
use kitpick_safety::CheckResult;
use nalgebra::{Translation3, UnitQuaternion, Vector3 as V3};
use serde_json::json;
use std::collections::HashMap;
use std::sync::Arc;

/// A camera's name in topics and frames.
pub fn camera_name(c: CameraId) -> &'static str {
    match c {
        CameraId::FrontLeft => "front_left",
        CameraId::FrontRight => "front_right",
        CameraId::Left => "left",
        CameraId::Right => "right",
        CameraId::Back => "back",
        CameraId::Hand => "hand",
    }
}

/// Per camera, the channels of its image and calibration.
struct CameraChannels {
    image: Channel<RawImage>,
    calibration: Channel<CameraCalibration>,
}

/// Records (and/or serves) a mission run; attach with `Mission::observe_with`.
pub struct MissionRecorder {
    sinks: Sinks,
    tf: Channel<FrameTransforms>,
    cameras: HashMap<(CameraId, bool), Arc<CameraChannels>>,
    safety_annotations: HashMap<CameraId, Arc<Channel<ImageAnnotations>>>,
    hand_depth: Channel<PointCloud>,
    planes: Channel<PointCloud>,
    loc_scene: Channel<SceneUpdate>,
    grasp: Channel<PoseInFrame>,
    truth_grasp: Channel<PoseInFrame>,
    path: Channel<PosesInFrame>,
    plan: Channel<PosesInFrame>,
    site: Channel<SceneUpdate>,
    journal: Channel<Log>,
    /// The hand in the base frame at the last control tick (the hand cameras hang on it).
    t_base_hand: Pose,
    /// The base path since the last plan (odometry frame) and when it was last published.
    driven: Vec<Pose>,
    path_published: f64,
}

/// Seconds of robot time between publications of the driven path.
const PATH_PERIOD_S: f64 = 1.0;
/// The driven path keeps a pose every this many metres.
const PATH_SPACING_M: f64 = 0.02;

fn planar(o: [f64; 3], z: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(o[0], o[1], z),
        UnitQuaternion::from_axis_angle(&V3::z_axis(), o[2]),
    )
}

fn p3(v: &V3<f64>) -> Point3 {
    Point3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

impl MissionRecorder {
    /// A recorder publishing into `sinks`.
    pub fn new(sinks: Sinks) -> Self {
        Self {
            tf: sinks.channel("/tf"),
            hand_depth: sinks.channel("/camera/hand/depth"),
            planes: sinks.channel("/localization/planes"),
            loc_scene: sinks.channel("/localization/scene"),
            grasp: sinks.channel("/localization/grasp"),
            truth_grasp: sinks.channel("/truth/grasp"),
            path: sinks.channel("/base/path"),
            plan: sinks.channel("/base/plan"),
            site: sinks.channel("/site"),
            journal: sinks.channel("/journal"),
            cameras: HashMap::new(),
            safety_annotations: HashMap::new(),
            sinks,
            t_base_hand: Pose::identity(),
            driven: Vec::new(),
            path_published: f64::NEG_INFINITY,
        }
        .advertise_cameras()
    }

    /// Advertises the hand camera's topics at once, so a live viewer can
    /// subscribe before its first picture comes.
    fn advertise_cameras(mut self) -> Self {
        self.camera(CameraId::Hand, false);
        self
    }

    /// The live view's port, when serving.
    pub fn live_port(&self) -> Option<u16> {
        self.sinks.live_port()
    }

    /// Finishes the recording and stops the live view.
    pub fn close(self) -> Result<(), RecordError> {
        self.sinks.close()
    }

    /// The image channels of a camera (`depth`: the safety depth image).
    fn camera(&mut self, cam: CameraId, depth: bool) -> Arc<CameraChannels> {
        let sinks = &self.sinks;
        let ch = self.cameras.entry((cam, depth)).or_insert_with(|| {
            let root = if depth {
                format!("/safety/{}", camera_name(cam))
            } else {
                format!("/camera/{}", camera_name(cam))
            };
            let image = if depth { "depth" } else { "image" };
            Arc::new(CameraChannels {
                image: sinks.channel(&format!("{root}/{image}")),
                calibration: sinks.channel(&format!("{root}/calibration")),
            })
        });
        Arc::clone(ch)
    }

    /// The transform placing a camera's optical frame, from its pose in the
    /// base frame: hand cameras hang on the hand, body cameras on the base.
    fn camera_tf(
        &self,
        cam: CameraId,
        frame_id: &str,
        t_base_camera: &Pose,
        stamp: f64,
    ) -> FrameTransform {
        if cam == CameraId::Hand {
            let t_hand_camera = self.t_base_hand.inverse() * t_base_camera;
            frame_transform("hand", frame_id, &t_hand_camera, stamp)
        } else {
            frame_transform("base", frame_id, t_base_camera, stamp)
        }
    }

    fn publish_path(&mut self, stamp: f64) {
        let msg = PosesInFrame {
            timestamp: Some(timestamp(stamp)),
            frame_id: "odom".into(),
            poses: self.driven.iter().map(pose_msg).collect(),
        };
        self.sinks.log(&self.path, &msg, stamp);
        self.path_published = stamp;
    }

    fn grasp_entity(id: &str, t_base_grasp: &Pose, stamp: f64, alpha: f64) -> SceneEntity {
        // The grasp frame's axes: x red, y green, z blue, 10 cm long.
        let o = Point3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        };
        let axis = |x, y, z| Point3 { x, y, z };
        SceneEntity {
            timestamp: Some(timestamp(stamp)),
            frame_id: "base".into(),
            id: id.into(),
            lines: vec![LinePrimitive {
                r#type: line_primitive::Type::LineList as i32,
                pose: Some(pose_msg(t_base_grasp)),
                thickness: 0.006,
                points: vec![
                    o,
                    axis(0.1, 0.0, 0.0),
                    o,
                    axis(0.0, 0.1, 0.0),
                    o,
                    axis(0.0, 0.0, 0.1),
                ],
                colors: vec![
                    rgba(1.0, 0.0, 0.0, alpha),
                    rgba(1.0, 0.0, 0.0, alpha),
                    rgba(0.0, 1.0, 0.0, alpha),
                    rgba(0.0, 1.0, 0.0, alpha),
                    rgba(0.0, 0.0, 1.0, alpha),
                    rgba(0.0, 0.0, 1.0, alpha),
                ],
                ..Default::default()
            }],
            ..Default::default()
        }
    }
}

impl Observer for MissionRecorder {
    fn site(&mut self, stamp: f64, site: &SiteMap) {
        let mut tfs = Vec::new();
        for r in &site.racks {
            tfs.push(frame_transform(
                "odom",
                &format!("rack_{}", r.id),
                &planar(r.pose, 0.0),
                stamp,
            ));
        }
        let t = &site.trolley;
        let trolley = format!("trolley_{}", t.id);
        tfs.push(frame_transform(
            "odom",
            &trolley,
            &planar(t.pose, 0.0),
            stamp,
        ));
        for (i, s) in t.slots.iter().enumerate() {
            let p = Pose::translation(s[0], s[1], t.top_height);
            tfs.push(frame_transform(
                &trolley,
                &format!("{trolley}_slot_{}", i + 1),
                &p,
                stamp,
            ));
        }
        self.sinks.tf(&self.tf, tfs, stamp);
        // Every footprint of the site map as a box, the slots as discs.
        let mut entities: Vec<SceneEntity> = site
            .footprints
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let h = 1.0;
                SceneEntity {
                    timestamp: Some(timestamp(stamp)),
                    frame_id: "odom".into(),
                    id: format!("footprint_{i}"),
                    cubes: vec![CubePrimitive {
                        pose: Some(pose_msg(&planar(
                            [f.center[0], f.center[1], f.yaw],
                            h / 2.0,
                        ))),
                        size: Some(Vector3 {
                            x: 2.0 * f.half[0],
                            y: 2.0 * f.half[1],
                            z: h,
                        }),
                        color: Some(rgba(0.6, 0.6, 0.7, 0.25)),
                    }],
                    texts: vec![TextPrimitive {
                        pose: Some(pose_msg(&Pose::translation(
                            f.center[0],
                            f.center[1],
                            h + 0.1,
                        ))),
                        billboard: true,
                        font_size: 14.0,
                        scale_invariant: true,
                        color: Some(rgba(1.0, 1.0, 1.0, 1.0)),
                        text: f.what.clone(),
                    }],
                    ..Default::default()
                }
            })
            .collect();
        entities.push(SceneEntity {
            timestamp: Some(timestamp(stamp)),
            frame_id: trolley.clone(),
            id: "slots".into(),
            spheres: t
                .slots
                .iter()
                .map(|s| SpherePrimitive {
                    pose: Some(pose_msg(&Pose::translation(s[0], s[1], t.top_height))),
                    size: Some(Vector3 {
                        x: 0.08,
                        y: 0.08,
                        z: 0.01,
                    }),
                    color: Some(rgba(0.2, 0.8, 1.0, 0.8)),
                })
                .collect(),
            ..Default::default()
        });
        self.sinks.log(
            &self.site,
            &SceneUpdate {
                deletions: vec![],
                entities,
            },
            stamp,
        );
    }

    fn robot_state(&mut self, stamp: f64, t_odom_base: &Pose, t_base_hand: &Pose) {
        self.t_base_hand = *t_base_hand;
        let tfs = vec![
            frame_transform("odom", "base", t_odom_base, stamp),
            frame_transform("base", "hand", t_base_hand, stamp),
        ];
        self.sinks.tf(&self.tf, tfs, stamp);
        let moved = self.driven.last().is_none_or(|p| {
            (p.translation.vector - t_odom_base.translation.vector).norm() > PATH_SPACING_M
        });
        if moved {
            self.driven.push(*t_odom_base);
        }
        if stamp - self.path_published >= PATH_PERIOD_S {
            self.publish_path(stamp);
        }
    }

    fn grey(&mut self, camera: CameraId, frame: &GreyFrame) {
        let frame_id = format!("{}_camera", camera_name(camera));
        let tf = self.camera_tf(camera, &frame_id, &frame.t_base_camera, frame.stamp);
        self.sinks.tf(&self.tf, vec![tf], frame.stamp);
        let ch = self.camera(camera, false);
        let (image, cal) = (&ch.image, &ch.calibration);
        // The picture is copied only when someone receives it.
        if image.has_sinks() {
            let msg = mono8(&frame.image, &frame_id, frame.stamp);
            self.sinks.log(image, &msg, frame.stamp);
        }
        let msg = calibration(&frame.intrinsics, &frame_id, frame.stamp);
        self.sinks.log(cal, &msg, frame.stamp);
    }

    fn depth(&mut self, camera: CameraId, frame: &DepthFrame) {
        let frame_id = format!("{}_depth", camera_name(camera));
        let tf = self.camera_tf(camera, &frame_id, &frame.t_base_camera, frame.stamp);
        self.sinks.tf(&self.tf, vec![tf], frame.stamp);
        // Only the hand's depth is used for localization; body depth goes to the safety topics.
        let ch = &self.hand_depth;
        if ch.has_sinks() {
            let msg = point_cloud(
                frame.cloud.points.iter().map(|p| (*p, None)),
                false,
                &frame_id,
                frame.stamp,
            );
            self.sinks.log(ch, &msg, frame.stamp);
        }
    }

    fn marker(&mut self, stamp: f64, id: u32, t_odom_marker: &Pose) {
        let tf = frame_transform("odom", &format!("marker_{id}"), t_odom_marker, stamp);
        self.sinks.tf(&self.tf, vec![tf], stamp);
    }

    fn plan(&mut self, stamp: f64, path: &[[f64; 2]]) {
        let msg = PosesInFrame {
            timestamp: Some(timestamp(stamp)),
            frame_id: "odom".into(),
            poses: path
                .iter()
                .map(|w| pose_msg(&Pose::translation(w[0], w[1], 0.0)))
                .collect(),
        };
        // The leg driven so far ends here; the path starts anew with this plan
        // (one whole-run path, republished every second, would grow quadratically).
        self.publish_path(stamp);
        self.driven.drain(..self.driven.len().saturating_sub(1));
        self.sinks.log(&self.plan, &msg, stamp);
    }

    fn localization(&mut self, seen: &LocalizationSeen<'_>) {
        let stamp = seen.stamp;
        let loc = seen.result;
        let depth_frame = "hand_depth";
        // The segmented surfaces, coloured by role (unsegmented points dim grey).
        let planes = &self.planes;
        if planes.has_sinks() {
            let pts = loc
                .grid_points
                .iter()
                .zip(&loc.cell_surface)
                .map(|(p, &s)| {
                    let c = match loc.planes.get(s as usize) {
                        Some(pl) => {
                            let c = kitpick_perception::debug::role_colour(pl.role).0;
                            [
                                c[0] as f32 / 255.0,
                                c[1] as f32 / 255.0,
                                c[2] as f32 / 255.0,
                                1.0,
                            ]
                        }
                        None => [0.4, 0.4, 0.4, 0.5],
                    };
                    (*p, Some(c))
                });
            let msg = point_cloud(pts, true, depth_frame, stamp);
            self.sinks.log(planes, &msg, stamp);
        }
        // Each surface's role at its centroid.
        let mut sums = vec![(V3::zeros(), 0usize); loc.planes.len()];
        for (p, &s) in loc.grid_points.iter().zip(&loc.cell_surface) {
            if let Some(acc) = sums.get_mut(s as usize) {
                if p.iter().all(|v| v.is_finite()) {
                    acc.0 += V3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                    acc.1 += 1;
                }
            }
        }
        let texts = loc
            .planes
            .iter()
            .zip(&sums)
            .filter(|(_, (_, n))| *n > 0)
            .map(|(pl, (sum, n))| TextPrimitive {
                pose: Some(pose_msg(&Pose::from_parts(
                    Translation3::from(sum / *n as f64),
                    UnitQuaternion::identity(),
                ))),
                billboard: true,
                font_size: 12.0,
                scale_invariant: true,
                color: Some(colour({
                    let c = kitpick_perception::debug::role_colour(pl.role).0;
                    [
                        c[0] as f32 / 255.0,
                        c[1] as f32 / 255.0,
                        c[2] as f32 / 255.0,
                        1.0,
                    ]
                })),
                text: format!(
                    "{:?} {:.0}×{:.0} mm",
                    pl.role,
                    pl.width * 1e3,
                    pl.height * 1e3
                ),
            })
            .collect();
        let mut entities = vec![SceneEntity {
            timestamp: Some(timestamp(stamp)),
            frame_id: depth_frame.into(),
            id: "planes".into(),
            texts,
            ..Default::default()
        }];
        let (ok_colour, alpha) = if seen.accepted {
            (rgba(0.1, 1.0, 0.3, 1.0), 1.0)
        } else {
            (rgba(1.0, 0.2, 0.2, 1.0), 0.5)
        };
        let mut deletions = vec![];
        if let Some(c) = &loc.container {
            entities.push(SceneEntity {
                timestamp: Some(timestamp(stamp)),
                frame_id: depth_frame.into(),
                id: "container_front".into(),
                lines: vec![LinePrimitive {
                    r#type: line_primitive::Type::LineLoop as i32,
                    pose: Some(pose_msg(&Pose::identity())),
                    thickness: 0.004,
                    points: c.corners.iter().map(p3).collect(),
                    color: Some(ok_colour),
                    ..Default::default()
                }],
                spheres: c
                    .corners
                    .iter()
                    .map(|k| SpherePrimitive {
                        pose: Some(pose_msg(&Pose::translation(k.x, k.y, k.z))),
                        size: Some(Vector3 {
                            x: 0.015,
                            y: 0.015,
                            z: 0.015,
                        }),
                        color: Some(ok_colour),
                    })
                    .collect(),
                ..Default::default()
            });
        } else {
            // Nothing found this time: the last front and grasp are no longer current.
            for id in ["container_front", "grasp"] {
                deletions.push(foxglove::messages::SceneEntityDeletion {
                    timestamp: Some(timestamp(stamp)),
                    r#type: foxglove::messages::scene_entity_deletion::Type::MatchingId as i32,
                    id: id.into(),
                });
            }
        }
        if let Some(g) = &seen.t_base_grasp {
            entities.push(Self::grasp_entity("grasp", g, stamp, alpha));
            let msg = PoseInFrame {
                timestamp: Some(timestamp(stamp)),
                frame_id: "base".into(),
                pose: Some(pose_msg(g)),
            };
            self.sinks.log(&self.grasp, &msg, stamp);
        }
        if let Some(t) = &seen.truth_t_base_grasp {
            entities.push(Self::grasp_entity("truth_grasp", t, stamp, 0.35));
            let msg = PoseInFrame {
                timestamp: Some(timestamp(stamp)),
                frame_id: "base".into(),
                pose: Some(pose_msg(t)),
            };
            self.sinks.log(&self.truth_grasp, &msg, stamp);
        }
        self.sinks.log(
            &self.loc_scene,
            &SceneUpdate {
                deletions,
                entities,
            },
            stamp,
        );
        if let (Some(g), Some(t)) = (&seen.t_base_grasp, &seen.truth_t_base_grasp) {
            let v = json!({
                "line": seen.line,
                "accepted": seen.accepted,
                "translation_error_mm": kitpick_geometry::translation_error(t, g) * 1e3,
                "orientation_error_deg": kitpick_geometry::orientation_error(t, g).to_degrees(),
            });
            self.sinks.log_json(
                "/localization/error",
                "kitpick.LocalizationError",
                &v,
                stamp,
            );
        }
    }

    fn safety(&mut self, stamp: f64, check: &CheckResult, frame: Option<&DepthFrame>) {
        let v = json!({
            "nearest_m": check.nearest,
            "camera": check.camera.map(camera_name),
            "unsafe": check.unsafe_now,
            "reason": check.reason,
        });
        self.sinks
            .log_json("/safety/distance", "kitpick.SafetyCheck", &v, stamp);
        let (Some(cam), Some(b), Some(f)) = (check.camera, check.bbox, frame) else {
            return;
        };
        // The depth image the person was found in, with the box and distance on it.
        let frame_id = format!("{}_depth", camera_name(cam));
        let tf = self.camera_tf(cam, &frame_id, &f.t_base_camera, f.stamp);
        self.sinks.tf(&self.tf, vec![tf], stamp);
        let ch = self.camera(cam, true);
        let (image, cal) = (&ch.image, &ch.calibration);
        if image.has_sinks() {
            let msg = depth_mm(&f.cloud, &frame_id, f.stamp);
            self.sinks.log(image, &msg, stamp);
        }
        let msg = calibration(&f.intrinsics, &frame_id, f.stamp);
        self.sinks.log(cal, &msg, stamp);
        let red = if check.unsafe_now {
            rgba(1.0, 0.1, 0.1, 1.0)
        } else {
            rgba(1.0, 0.8, 0.1, 1.0)
        };
        let corner = |x, y| Point2 { x, y };
        let msg = ImageAnnotations {
            timestamp: Some(timestamp(f.stamp)),
            points: vec![PointsAnnotation {
                timestamp: Some(timestamp(f.stamp)),
                r#type: points_annotation::Type::LineLoop as i32,
                points: vec![
                    corner(b[0], b[1]),
                    corner(b[2], b[1]),
                    corner(b[2], b[3]),
                    corner(b[0], b[3]),
                ],
                outline_color: Some(red),
                thickness: 2.0,
                ..Default::default()
            }],
            texts: vec![TextAnnotation {
                timestamp: Some(timestamp(f.stamp)),
                position: Some(corner(b[0], b[1] - 2.0)),
                text: format!("person {:.2} m", check.nearest.unwrap_or(f64::NAN)),
                font_size: 10.0,
                text_color: Some(red),
                background_color: Some(rgba(0.0, 0.0, 0.0, 0.6)),
                ..Default::default()
            }],
            ..Default::default()
        };
        let sinks = &self.sinks;
        let ann = self.safety_annotations.entry(cam).or_insert_with(|| {
            Arc::new(sinks.channel(&format!("/safety/{}/person", camera_name(cam))))
        });
        self.sinks.log(ann, &msg, stamp);
    }

    fn record(&mut self, stamp: f64, r: &Record) {
        let warn = ["failed", "safety", "fault", "interrupted", "timeout"]
            .iter()
            .any(|w| r.kind.contains(w));
        let msg = Log {
            timestamp: Some(timestamp(stamp)),
            level: if warn {
                log::Level::Warning
            } else {
                log::Level::Info
            } as i32,
            message: format!(
                "#{} {} line {} hash {} {}",
                r.seq,
                r.kind,
                r.line.map_or("-".to_string(), |l| l.to_string()),
                r.hash,
                r.payload
            ),
            name: "journal".into(),
            file: r.order_id.clone().unwrap_or_default(),
            line: r.seq as u32,
        };
        self.sinks.log(&self.journal, &msg, stamp);
    }
}
