//! Prints the safety checks of a robot standing still while the default
//! scenario's person walks by (development aid): `safety_trace X Y YAW_DEG`.
use kitpick_robot::Robot;
use kitpick_safety::{DepthPersonDetector, SafetyConfig, SafetyMonitor, SceneContext};
use kitpick_sim::{Scenario, SimDriver, World};
fn main() {
    let a: Vec<f64> = std::env::args()
        .skip(1)
        .filter_map(|s| s.parse().ok())
        .collect();
    let world = World::new(&Scenario::default_scenario(), 1);
    let fps = world.footprints.clone();
    let mut d = SimDriver::new(world, 1);
    d.robot.t_world_base = kitpick_geometry::Pose2::new(a[0], a[1], a[2].to_radians()).to_pose();
    d.robot.t_odom_base = d.robot.t_world_base;
    let mut m = SafetyMonitor::new(
        SafetyConfig::default(),
        Box::new(DepthPersonDetector::default()),
    );
    let mut ctx = SceneContext {
        static_footprints: fps,
        t_odom_base: d.odometry(),
        own_load: vec![],
    };
    d.wait(18.0);
    for _ in 0..120 {
        d.wait(0.25);
        ctx.t_odom_base = d.odometry();
        let r = m.check(&mut d, &ctx);
        let p = d.world.people_positions();
        println!(
            "t {:.2} person {:?} -> {:?} {:?} {} {}",
            d.now(),
            p,
            r.nearest.map(|v| (v * 100.0).round() / 100.0),
            r.camera,
            r.unsafe_now,
            r.reason
        );
    }
}
