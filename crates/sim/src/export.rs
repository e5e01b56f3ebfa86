//! Writing renders to disk (`kitpick sim render`): per view and camera the
//! greyscale PNG, the 16-bit depth PNG (millimetres along the optical axis),
//! the organized PCD cloud (camera optical frame), a 16-bit label PNG (scene
//! object index + 1, 0 = nothing), and JSON with intrinsics, camera poses and
//! the ground truth of every object.

use crate::robot::{CameraKind, CameraMount, SimRobot};
use crate::views::{standard_views, View};
use crate::world::{PoseRecord, World};
use kitpick_cloud::{write_depth_png, write_pcd_file, PcdEncoding};
use kitpick_geometry::{PinholeIntrinsics, Pose};
use serde_json::{json, Value};
use std::path::Path;

fn intrinsics_json(k: &PinholeIntrinsics) -> Value {
    json!({"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy})
}

fn labels_png(path: &Path, w: u32, h: u32, labels: &[u16]) -> Result<(), String> {
    let data: Vec<u16> = labels
        .iter()
        .map(|&l| if l == u16::MAX { 0 } else { l + 1 })
        .collect();
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, data)
        .ok_or("label buffer size")?
        .save(path)
        .map_err(|e| format!("{}: {e}", path.display()))
}

/// Ground truth of the whole world (poses in the world frame).
pub fn world_truth(world: &World) -> Value {
    let markers: Vec<Value> = world
        .markers
        .iter()
        .map(|m| json!({"id": m.id, "side_m": m.side, "role": m.role, "t_world_marker": PoseRecord::from(&m.t_world_marker), "object": m.object}))
        .collect();
    let containers: Vec<Value> = world
        .containers
        .iter()
        .enumerate()
        .map(|(i, c)| {
            json!({"label": c.label, "size_m": [c.size.x, c.size.y, c.size.z], "rack": world.racks[c.home.0].id,
                   "row": c.home.1, "column": c.home.2, "state": c.state, "object": c.object,
                   "t_world_container": PoseRecord::from(&world.t_world_container(i)),
                   "t_world_grasp": PoseRecord::from(&world.t_world_grasp(i))})
        })
        .collect();
    let racks: Vec<Value> = world
        .racks
        .iter()
        .map(|r| {
            json!({"id": r.id, "marker_id": world.markers[r.marker].id, "t_world_rack": PoseRecord::from(&r.t_world_rack),
                   "locations": r.locations.iter().map(|l| json!({"row": l.row, "column": l.column,
                        "marker_id": world.markers[l.marker].id, "board_height_m": l.board_height})).collect::<Vec<_>>()})
        })
        .collect();
    let t = &world.trolley;
    let objects: Vec<Value> = world.scene.objects.iter().map(|o| json!(o.kind)).collect();
    json!({
        "dictionary": world.dictionary.name,
        "seed": world.seed,
        "time_s": world.time,
        "markers": markers,
        "containers": containers,
        "racks": racks,
        "trolley": {"id": t.id, "marker_id": world.markers[t.marker].id, "t_world_trolley": PoseRecord::from(&t.t_world_trolley),
                    "slots": t.slots.iter().map(|s| json!({"row": s.row, "column": s.column, "t_world_slot": PoseRecord::from(&s.t_world_slot)})).collect::<Vec<_>>()},
        "people": world.people_positions(),
        "object_kinds": objects,
    })
}

/// Markers whose four corners project inside the image, with their pixel corners.
pub fn visible_markers(
    world: &World,
    k: &PinholeIntrinsics,
    t_world_camera: &Pose,
    labels: &[u16],
) -> Vec<Value> {
    let mut out = Vec::new();
    let t_camera_world = t_world_camera.inverse();
    for m in &world.markers {
        let h = m.side / 2.0;
        let mut corners = Vec::new();
        for (x, y) in [(-h, h), (h, h), (h, -h), (-h, -h)] {
            let p = t_camera_world * (m.t_world_marker * nalgebra::Point3::new(x, y, 0.0));
            match k.project(&p.coords) {
                Some((u, v))
                    if u >= 0.0
                        && v >= 0.0
                        && u <= k.width as f64 - 1.0
                        && v <= k.height as f64 - 1.0 =>
                {
                    corners.push([u, v])
                }
                _ => break,
            }
        }
        if corners.len() < 4 {
            continue;
        }
        // Facing the camera and not hidden: its pixels carry its label.
        let c = corners
            .iter()
            .fold([0.0, 0.0], |a, p| [a[0] + p[0] / 4.0, a[1] + p[1] / 4.0]);
        let i = (c[1].round() as usize) * k.width as usize + c[0].round() as usize;
        if labels.get(i).copied() != Some(m.object as u16) {
            continue;
        }
        let t_camera_marker = t_camera_world * m.t_world_marker;
        out.push(json!({"id": m.id, "role": m.role, "corners": corners, "t_camera_marker": PoseRecord::from(&t_camera_marker)}));
    }
    out
}

/// One camera's render at a view, as handed to a [`write_render_set_with`] callback.
pub enum Rendered<'a> {
    /// A greyscale camera's image.
    Grey(&'a crate::GreyFrame),
    /// A depth camera's frame.
    Depth(&'a crate::DepthFrame),
}

/// Called per view and camera with the mount, the camera's pose in the
/// world and what it rendered.
pub type OnRender<'a> = dyn FnMut(&View, &CameraMount, &Pose, Rendered<'_>) + 'a;

/// Renders every camera at `view` and writes them to `dir`, handing every
/// render to `on_render` as well; returns the view's JSON summary.
pub fn write_view(
    world: &World,
    robot: &mut SimRobot,
    view: &View,
    dir: &Path,
    on_render: &mut OnRender<'_>,
) -> Result<Value, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    robot.t_world_base = view.t_world_base;
    robot.t_base_hand = view.t_base_hand;
    let mut cams = Vec::new();
    let mounts = robot.cameras.clone();
    for cam in &mounts {
        let t_world_camera = robot.t_world_camera(cam);
        let k = cam.intrinsics;
        let mut entry = json!({"name": cam.name, "kind": cam.kind, "intrinsics": intrinsics_json(&k),
                               "t_world_camera": PoseRecord::from(&t_world_camera)});
        match cam.kind {
            CameraKind::Grey => {
                let f = robot.render_grey(world, cam.name).ok_or("grey camera")?;
                let p = dir.join(format!("{}.png", cam.name));
                f.image
                    .save(&p)
                    .map_err(|e| format!("{}: {e}", p.display()))?;
                labels_png(
                    &dir.join(format!("{}_labels.png", cam.name)),
                    k.width,
                    k.height,
                    &f.labels,
                )?;
                entry["image"] = json!(format!("{}.png", cam.name));
                entry["markers"] = json!(visible_markers(world, &k, &t_world_camera, &f.labels));
                on_render(view, cam, &t_world_camera, Rendered::Grey(&f));
            }
            CameraKind::StereoDepth | CameraKind::TofDepth => {
                let f = robot.render_depth(world, cam.name).ok_or("depth camera")?;
                let p = dir.join(format!("{}.png", cam.name));
                write_depth_png(&p, &f.to_depth_image()).map_err(|e| e.to_string())?;
                let p = dir.join(format!("{}.pcd", cam.name));
                write_pcd_file(&p, &f.cloud, PcdEncoding::Binary).map_err(|e| e.to_string())?;
                labels_png(
                    &dir.join(format!("{}_labels.png", cam.name)),
                    k.width,
                    k.height,
                    &f.labels,
                )?;
                entry["depth_image"] = json!(format!("{}.png", cam.name));
                entry["cloud"] = json!(format!("{}.pcd", cam.name));
                let up = t_world_camera.rotation.inverse() * kitpick_geometry::Vec3::z();
                entry["up_in_camera"] = json!([up.x, up.y, up.z]);
                if let (Some(c), true) = (view.target_container, cam.on_hand) {
                    let t_camera_grasp = t_world_camera.inverse() * world.t_world_grasp(c);
                    entry["target"] = json!({"label": world.containers[c].label, "t_camera_grasp": PoseRecord::from(&t_camera_grasp)});
                }
                on_render(view, cam, &t_world_camera, Rendered::Depth(&f));
            }
        }
        cams.push(entry);
    }
    let v = json!({"view": view.name, "t_world_base": PoseRecord::from(&view.t_world_base),
                   "t_base_hand": PoseRecord::from(&view.t_base_hand),
                   "target_container": view.target_container.map(|c| world.containers[c].label.clone()),
                   "cameras": cams});
    let p = dir.join("view.json");
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap_or_default())
        .map_err(|e| format!("{}: {e}", p.display()))?;
    Ok(v)
}

/// Writes all standard views of `world` under `out`, plus `out/world.json`.
pub fn write_render_set(world: &World, out: &Path) -> Result<Vec<String>, String> {
    write_render_set_with(world, out, &mut |_, _, _, _| {})
}

/// [`write_render_set`], handing every render to `on_render` as well.
pub fn write_render_set_with(
    world: &World,
    out: &Path,
    on_render: &mut OnRender<'_>,
) -> Result<Vec<String>, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let start = world.scenario.robot.start;
    let mut robot = SimRobot::new(start[0], start[1], start[2].to_radians(), world.seed);
    let mut names = Vec::new();
    for view in standard_views(world) {
        write_view(world, &mut robot, &view, &out.join(&view.name), on_render)?;
        names.push(view.name);
    }
    let p = out.join("world.json");
    std::fs::write(
        &p,
        serde_json::to_string_pretty(&world_truth(world)).unwrap_or_default(),
    )
    .map_err(|e| format!("{}: {e}", p.display()))?;
    Ok(names)
}
