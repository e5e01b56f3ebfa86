//! The warehouse simulator end to end: renders go through kitpick's own
//! perception (container localization, marker detection) and come out within
//! the targets against the simulator's ground truth; renders are
//! deterministic per seed; people show up in the cameras.

use kitpick_geometry::{orientation_error, translation_error, Vec3};
use kitpick_markers::{detect_markers, DetectorConfig};
use kitpick_perception::{locate, LocateConfig};
use kitpick_sim::export::visible_markers;
use kitpick_sim::views::standard_views;
use kitpick_sim::{ObjectKind, Scenario, SimRobot, World};

fn robot_at(view: &kitpick_sim::views::View) -> SimRobot {
    let mut r = SimRobot::new(0.0, 0.0, 0.0, 7);
    r.t_world_base = view.t_world_base;
    r.t_base_hand = view.t_base_hand;
    r
}

#[test]
fn aligned_hand_depth_frames_localize_within_the_targets() {
    let scenario = Scenario::default_scenario();
    let (mut te, mut re, mut n) = (Vec::new(), Vec::new(), 0);
    for seed in 1..=8 {
        let world = World::new(&scenario, seed);
        for view in standard_views(&world) {
            let Some(c) = view.target_container else {
                continue;
            };
            let mut robot = robot_at(&view);
            let frame = robot.render_depth(&world, "hand_depth").unwrap();
            let cam = robot.camera("hand_depth").unwrap().clone();
            let t_world_camera = robot.t_world_camera(&cam);
            let up = t_world_camera.rotation.inverse() * Vec3::z();
            let loc = locate(&frame.cloud, up, &LocateConfig::default()).unwrap();
            let est = loc.container.unwrap_or_else(|| {
                panic!("seed {seed} {}: no container ({:?})", view.name, loc.reason)
            });
            let truth = t_world_camera.inverse() * world.t_world_grasp(c);
            te.push(translation_error(&truth, &est.t_camera_grasp));
            re.push(orientation_error(&truth, &est.t_camera_grasp));
            n += 1;
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    println!(
        "{n} aligned views: translation mean {:.2} mm max {:.2} mm, orientation mean {:.3}° max {:.3}°",
        mean(&te) * 1e3,
        max(&te) * 1e3,
        mean(&re).to_degrees(),
        max(&re).to_degrees()
    );
    assert_eq!(n, 48);
    assert!(mean(&te) < 0.003 && max(&te) < 0.010, "translation");
    assert!(
        mean(&re) < 0.5f64.to_radians() && max(&re) < 3f64.to_radians(),
        "orientation"
    );
}

#[test]
fn rendered_markers_decode_to_their_ids_with_subpixel_corners() {
    let scenario = Scenario::default_scenario();
    let mut errs = Vec::new();
    let (mut expected, mut found) = (0, 0);
    for seed in [1, 2, 3] {
        let world = World::new(&scenario, seed);
        for view in standard_views(&world) {
            let mut robot = robot_at(&view);
            for cam_name in ["hand_grey", "frontleft_grey", "frontright_grey"] {
                let f = robot.render_grey(&world, cam_name).unwrap();
                let cam = robot.camera(cam_name).unwrap().clone();
                let truth = visible_markers(
                    &world,
                    &f.intrinsics,
                    &robot.t_world_camera(&cam),
                    &f.labels,
                );
                let det = detect_markers(&f.image, &world.dictionary, &DetectorConfig::default());
                for m in &det {
                    // No false or wrong IDs: every detection is a marker in view.
                    let t = truth.iter().find(|t| t["id"] == m.id).unwrap_or_else(|| {
                        panic!(
                            "seed {seed} {} {cam_name}: id {} is not in view",
                            view.name, m.id
                        )
                    });
                    for (p, q) in m.corners.iter().zip(t["corners"].as_array().unwrap()) {
                        let q = [q[0].as_f64().unwrap(), q[1].as_f64().unwrap()];
                        errs.push((p[0] - q[0]).hypot(p[1] - q[1]));
                    }
                }
                // Markers of at least 20 px a side must be found.
                for t in &truth {
                    let c: Vec<[f64; 2]> = t["corners"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|q| [q[0].as_f64().unwrap(), q[1].as_f64().unwrap()])
                        .collect();
                    let side = (0..4)
                        .map(|i| (c[i][0] - c[(i + 1) % 4][0]).hypot(c[i][1] - c[(i + 1) % 4][1]))
                        .fold(f64::INFINITY, f64::min);
                    if side >= 20.0 {
                        expected += 1;
                        found += det.iter().any(|m| t["id"] == m.id) as usize;
                    }
                }
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    let median = errs[errs.len() / 2];
    let p95 = errs[errs.len() * 95 / 100];
    println!("markers ≥ 20 px found {found}/{expected}; corner error median {median:.3} px, p95 {p95:.3} px, max {:.3} px", errs.last().unwrap());
    assert!(found as f64 >= 0.98 * expected as f64, "{found}/{expected}");
    assert!(median < 0.4 && p95 < 1.0, "median {median} p95 {p95}");
}

#[test]
fn renders_are_deterministic_per_seed() {
    let scenario = Scenario::default_scenario();
    let render = |seed: u64| {
        let world = World::new(&scenario, seed);
        let view = &standard_views(&world)[3];
        let mut robot = robot_at(view);
        let g = robot.render_grey(&world, "frontleft_grey").unwrap();
        let d = robot.render_depth(&world, "hand_depth").unwrap();
        let s = robot.render_depth(&world, "frontleft_depth").unwrap();
        (
            g.image.into_raw(),
            d.to_depth_image().data,
            s.to_depth_image().data,
        )
    };
    assert_eq!(render(5), render(5));
    let (a, b) = (render(5), render(6));
    assert_ne!(a.0, b.0);
    assert_ne!(a.1, b.1);
}

#[test]
fn a_person_walking_by_is_seen_by_the_body_cameras_at_the_right_distance() {
    let world_scenario = Scenario::default_scenario();
    let mut world = World::new(&world_scenario, 1);
    // The default person walks along y = 0.9 from x = 7.5, starting at 20 s.
    world.set_time(20.0 + 1.5 / 1.2);
    let p = world.people_positions()[0];
    assert!((p[0] - 6.0).abs() < 1e-9);
    // Robot 2 m west of them, facing east: they are in front.
    let mut robot = SimRobot::new(4.0, 0.9, 0.0, 1);
    robot.t_base_hand = kitpick_sim::robot::stow_pose();
    let mut seen = 0;
    for cam in ["frontleft", "frontright"] {
        let g = robot.render_grey(&world, &format!("{cam}_grey")).unwrap();
        let person_px = g
            .labels
            .iter()
            .filter(|&&l| {
                world
                    .scene
                    .objects
                    .get(l as usize)
                    .is_some_and(|o| o.kind == ObjectKind::Person)
            })
            .count();
        let d = robot.render_depth(&world, &format!("{cam}_depth")).unwrap();
        let mount = robot.camera(&format!("{cam}_depth")).unwrap().clone();
        let t_wc = robot.t_world_camera(&mount);
        let mut dists: Vec<f64> = d
            .labels
            .iter()
            .zip(&d.cloud.points)
            .filter(|(l, q)| {
                world
                    .scene
                    .objects
                    .get(**l as usize)
                    .is_some_and(|o| o.kind == ObjectKind::Person)
                    && q[2].is_finite()
            })
            .map(|(_, q)| {
                let w = t_wc * nalgebra::Point3::new(q[0] as f64, q[1] as f64, q[2] as f64);
                (w.x - robot.t_world_base.translation.x)
                    .hypot(w.y - robot.t_world_base.translation.y)
            })
            .collect();
        if person_px > 2000 && !dists.is_empty() {
            seen += 1;
            dists.sort_by(f64::total_cmp);
            let median = dists[dists.len() / 2];
            // The person's front is ~1.8–2 m from the base centre.
            assert!(
                (1.7..2.1).contains(&median),
                "{cam}: person at {median:.2} m"
            );
        }
    }
    assert!(seen >= 1, "no front camera saw the person");
}
