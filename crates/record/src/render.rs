//! `kitpick sim render --record`: the standard views of a simulated world
//! with their ground truth, on the same schemas as a mission's recording.
//!
//! Topics: `/tf` (`world` → `base` per view → `hand`; each camera on the base
//! or the hand; `world` → every marker, rack, container, its grasp frame, the
//! trolley and its slots, all true), `/render/<camera>/image` and
//! `/render/<camera>/calibration` for greyscale cameras,
//! `/render/<camera>/depth` (`PointCloud`) for depth cameras, `/truth/scene`
//! (the containers as boxes) and `/truth/grasp` (the view's target
//! container's grasp pose, in `world`). View *k* is stamped `time + k` s.

use crate::convert::{calibration, frame_transform, mono8, point_cloud, pose_msg};
use crate::{timestamp, RecordError, Sinks};
use foxglove::messages::{
    CameraCalibration, Color, CubePrimitive, FrameTransforms, PointCloud, PoseInFrame, RawImage,
    SceneEntity, SceneUpdate, Vector3,
};
use foxglove::Channel;
use kitpick_geometry::Pose;
use kitpick_sim::export::Rendered;
use kitpick_sim::views::View;
use kitpick_sim::{CameraMount, World};
use std::collections::HashMap;

/// Records rendered views; feed it from `write_render_set_with`.
pub struct RenderRecorder {
    sinks: Sinks,
    tf: Channel<FrameTransforms>,
    images: HashMap<&'static str, (Channel<RawImage>, Channel<CameraCalibration>)>,
    clouds: HashMap<&'static str, Channel<PointCloud>>,
    grasp: Channel<PoseInFrame>,
    t0: f64,
    views: Vec<String>,
}

impl RenderRecorder {
    /// A recorder of `world`'s renders; publishes the world's ground truth at once.
    pub fn new(sinks: Sinks, world: &World) -> Self {
        let mut r = Self {
            tf: sinks.channel("/tf"),
            grasp: sinks.channel("/truth/grasp"),
            images: HashMap::new(),
            clouds: HashMap::new(),
            sinks,
            t0: world.time,
            views: Vec::new(),
        };
        r.truth(world);
        r
    }

    fn truth(&mut self, world: &World) {
        let t = self.t0;
        let mut tfs = Vec::new();
        for m in &world.markers {
            tfs.push(frame_transform(
                "world",
                &format!("marker_{}", m.id),
                &m.t_world_marker,
                t,
            ));
        }
        for r in &world.racks {
            tfs.push(frame_transform(
                "world",
                &format!("rack_{}", r.id),
                &r.t_world_rack,
                t,
            ));
        }
        let trolley = format!("trolley_{}", world.trolley.id);
        tfs.push(frame_transform(
            "world",
            &trolley,
            &world.trolley.t_world_trolley,
            t,
        ));
        for s in &world.trolley.slots {
            let name = format!("{trolley}_slot_{}_{}", s.row, s.column);
            tfs.push(frame_transform("world", &name, &s.t_world_slot, t));
        }
        let mut boxes = Vec::new();
        for (i, c) in world.containers.iter().enumerate() {
            let frame = format!("container_{}", c.label);
            tfs.push(frame_transform(
                "world",
                &frame,
                &world.t_world_container(i),
                t,
            ));
            tfs.push(frame_transform(
                "world",
                &format!("grasp_{}", c.label),
                &world.t_world_grasp(i),
                t,
            ));
            boxes.push(SceneEntity {
                timestamp: Some(timestamp(t)),
                frame_id: frame,
                id: c.label.clone(),
                cubes: vec![CubePrimitive {
                    pose: Some(pose_msg(&Pose::identity())),
                    size: Some(Vector3 {
                        x: c.size.x,
                        y: c.size.y,
                        z: c.size.z,
                    }),
                    color: Some(Color {
                        r: 0.9,
                        g: 0.6,
                        b: 0.1,
                        a: 0.5,
                    }),
                }],
                ..Default::default()
            });
        }
        self.sinks.tf(&self.tf, tfs, t);
        let scene: Channel<SceneUpdate> = self.sinks.channel("/truth/scene");
        self.sinks.log(
            &scene,
            &SceneUpdate {
                deletions: vec![],
                entities: boxes,
            },
            t,
        );
    }

    /// One camera's render at a view.
    pub fn on_render(
        &mut self,
        world: &World,
        view: &View,
        cam: &CameraMount,
        rendered: Rendered<'_>,
    ) {
        let k = match self.views.iter().position(|v| *v == view.name) {
            Some(k) => k,
            None => {
                self.views.push(view.name.clone());
                let k = self.views.len() - 1;
                self.new_view(world, view, k as f64);
                k
            }
        };
        let t = self.t0 + k as f64;
        let parent = if cam.on_hand { "hand" } else { "base" };
        self.sinks.tf(
            &self.tf,
            vec![frame_transform(parent, cam.name, &cam.t_parent_camera, t)],
            t,
        );
        let sinks = &self.sinks;
        match rendered {
            Rendered::Grey(f) => {
                let (img, cal) = self.images.entry(cam.name).or_insert_with(|| {
                    (
                        sinks.channel(&format!("/render/{}/image", cam.name)),
                        sinks.channel(&format!("/render/{}/calibration", cam.name)),
                    )
                });
                sinks.log(img, &mono8(&f.image, cam.name, t), t);
                sinks.log(cal, &calibration(&f.intrinsics, cam.name, t), t);
            }
            Rendered::Depth(f) => {
                let ch = self
                    .clouds
                    .entry(cam.name)
                    .or_insert_with(|| sinks.channel(&format!("/render/{}/depth", cam.name)));
                let msg = point_cloud(
                    f.cloud.points.iter().map(|p| (*p, None)),
                    false,
                    cam.name,
                    t,
                );
                sinks.log(ch, &msg, t);
            }
        }
    }

    /// The robot's pose at a new view, and its target's true grasp pose.
    fn new_view(&mut self, world: &World, view: &View, k: f64) {
        let t = self.t0 + k;
        let tfs = vec![
            frame_transform("world", "base", &view.t_world_base, t),
            frame_transform("base", "hand", &view.t_base_hand, t),
        ];
        self.sinks.tf(&self.tf, tfs, t);
        if let Some(c) = view.target_container {
            let msg = PoseInFrame {
                timestamp: Some(timestamp(t)),
                frame_id: "world".into(),
                pose: Some(pose_msg(&world.t_world_grasp(c))),
            };
            self.sinks.log(&self.grasp, &msg, t);
        }
    }

    /// Finishes the recording.
    pub fn close(self) -> Result<(), RecordError> {
        self.sinks.close()
    }
}
