//! A person close to the robot is stopped for wherever they stand in a body
//! camera's view, including where the frame shows only a leg (beside the
//! image's edges a camera pitched down sees a close person's legs only up to
//! knee height, and the detector must not take that for something low), and
//! while they cross a gap between two cameras' views.

use kitpick_geometry::Pose2;
use kitpick_robot::Robot;
use kitpick_safety::{DepthPersonDetector, SafetyConfig, SafetyMonitor, SceneContext};
use kitpick_sim::{Scenario, SimDriver, World};

/// The robot in the default warehouse's main aisle, clear of racks and
/// trolley for more than 1.5 m around, heading `yaw` (radians).
fn robot_in_aisle(yaw: f64) -> SimDriver {
    let world = World::new(&Scenario::default_scenario(), 1);
    let mut d = SimDriver::new(world, 1);
    d.robot.t_world_base = Pose2::new(5.0, 1.6, yaw).to_pose();
    d.robot.t_odom_base = d.robot.t_world_base;
    d
}

/// What the mission tells the safety layer: the site map's footprints and
/// the base's odometry pose.
fn context(d: &SimDriver) -> SceneContext {
    SceneContext {
        static_footprints: d.world.footprints.clone(),
        t_odom_base: d.odometry(),
        own_load: vec![],
    }
}

#[test]
fn a_person_half_a_metre_to_a_metre_from_any_body_camera_is_a_person() {
    let mut missed = Vec::new();
    let mut cases = 0;
    for yaw in [0.0, 0.6f64] {
        // Where the cameras sit, once (the same robot for every case).
        let probe = robot_in_aisle(yaw);
        let cams: Vec<(&str, f64, f64, f64)> = probe
            .robot
            .cameras
            .iter()
            .filter(|c| c.name.ends_with("_depth") && !c.on_hand)
            .map(|c| {
                let t = probe.robot.t_world_camera(c);
                // The optical axis's heading on the floor.
                let z = t.rotation * kitpick_geometry::Vec3::z();
                (c.name, t.translation.x, t.translation.y, z.y.atan2(z.x))
            })
            .collect();
        for &(name, cx, cy, heading) in &cams {
            for range in [0.5, 0.75, 1.0] {
                // Across the 86° view and past its edges, where only part of
                // the person shows.
                for step in -8..=8 {
                    let off_deg = 7.5 * step as f64;
                    let a = heading + off_deg.to_radians();
                    let (px, py) = (cx + range * a.cos(), cy + range * a.sin());
                    let mut d = robot_in_aisle(yaw);
                    d.world.add_standing_person(px, py, 0.0, 1e9);
                    let base = d.robot.t_world_base.translation;
                    let truth = d.world.nearest_person_distance(base.x, base.y).unwrap();
                    // Standing in the robot: not a case.
                    if truth < 0.3 {
                        continue;
                    }
                    let ctx = context(&d);
                    let mut m = SafetyMonitor::new(
                        SafetyConfig::default(),
                        Box::new(DepthPersonDetector::default()),
                    );
                    let r = m.check(&mut d, &ctx);
                    // The most of the person any body camera's check frame shows
                    // above the floor band the detector leaves out (a frame of
                    // the same view; only the noise differs).
                    let shown = cams
                        .iter()
                        .map(|&(cam, ..)| person_points(&mut d, cam))
                        .max()
                        .unwrap_or(0);
                    // Clearly in view: twice the detector's fewest points.
                    if shown < 50 {
                        continue;
                    }
                    cases += 1;
                    // Seen, and no nearer than the person is, nor much farther.
                    let ok = r.unsafe_now
                        && r.nearest
                            .is_some_and(|n| n > truth - 0.1 && n < truth + 0.35);
                    if !ok {
                        missed.push(format!(
                            "{name} yaw {yaw} range {range} at {off_deg}°: truth {truth:.2} m, \
                             check {:?} ({})",
                            r.nearest, r.reason
                        ));
                    }
                }
            }
        }
    }
    assert!(cases > 400, "{cases} cases");
    assert!(
        missed.is_empty(),
        "{} of {cases} missed:\n{}",
        missed.len(),
        missed.join("\n")
    );
}

/// Points of a person, 0.3–2.3 m above the floor, in the frame that body
/// camera `name` gives the safety check (decimated as the check asks).
fn person_points(d: &mut SimDriver, name: &str) -> usize {
    let decimate = SafetyConfig::default().decimate;
    let f = d
        .robot
        .render_depth_decimated(&d.world, name, decimate)
        .unwrap();
    let mount = d.robot.camera(name).unwrap().clone();
    let t_world_camera = d.robot.t_world_camera(&mount);
    f.labels
        .iter()
        .zip(&f.cloud.points)
        .filter(|(l, q)| {
            let person = d
                .world
                .scene
                .objects
                .get(**l as usize)
                .is_some_and(|o| o.kind == kitpick_sim::ObjectKind::Person);
            let z =
                (t_world_camera * nalgebra::Point3::new(q[0] as f64, q[1] as f64, q[2] as f64)).z;
            person && q[2].is_finite() && (0.3..=2.3).contains(&z)
        })
        .count()
}

/// The safety checks, every 0.3 s for 6 s, of a robot standing in the aisle
/// facing the racks while a person walks from its right, 2.2 m away, round
/// its rear right corner (1.2 m at the nearest) to behind it: whether each
/// check stopped the robot, with the person's distance then.
fn checks_of_a_walk_round_the_rear_corner(hold_s: f64) -> Vec<(f64, f64, bool, String)> {
    let text = kitpick_sim::DEFAULT_SCENARIO
        .replace(
            "path = [[7.5, 0.9], [0.6, 0.9]]",
            "path = [[6.7, 2.0], [4.6, 0.1]]",
        )
        .replace("start_s = 20.0", "start_s = 0.0");
    let world = World::new(&Scenario::parse(&text).unwrap(), 1);
    let mut d = SimDriver::new(world, 1);
    d.robot.t_world_base = Pose2::new(4.5, 1.6, std::f64::consts::FRAC_PI_2).to_pose();
    d.robot.t_odom_base = d.robot.t_world_base;
    let mut m = SafetyMonitor::new(
        SafetyConfig {
            lost_person_hold_s: hold_s,
            ..SafetyConfig::default()
        },
        Box::new(DepthPersonDetector::default()),
    );
    let mut out = Vec::new();
    for _ in 0..20 {
        d.wait(0.3);
        let ctx = context(&d);
        let r = m.check(&mut d, &ctx);
        let truth = d
            .world
            .nearest_person_distance(4.5, 1.6)
            .unwrap_or(f64::INFINITY);
        out.push((d.now(), truth, r.unsafe_now, r.reason));
    }
    out
}

#[test]
fn a_person_lost_in_the_gap_at_the_rear_corner_is_held() {
    // Checks that let the robot go with the person clearly inside the 2 m.
    let missed = |hold: f64| -> Vec<String> {
        checks_of_a_walk_round_the_rear_corner(hold)
            .into_iter()
            .filter(|(_, truth, stop, _)| *truth < 1.8 && !stop)
            .map(|(t, truth, _, why)| format!("t {t:.2}: person at {truth:.2} m, {why}"))
            .collect()
    };
    // Without the hold the walk crosses a gap between the right and the
    // back camera (what the hold is for) ...
    assert!(!missed(0.0).is_empty());
    // ... with it, every check stops the robot.
    let m = missed(SafetyConfig::default().lost_person_hold_s);
    assert!(m.is_empty(), "{m:?}");
}
