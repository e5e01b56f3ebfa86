//! Renders one camera of the aligned hand view repeatedly (for profiling
//! with perf): `render_profile N [hand_grey|hand_depth|frontleft_grey|frontleft_depth]`.
use kitpick_sim::views::standard_views;
use kitpick_sim::{Scenario, SimRobot, World};
fn main() {
    let world = World::new(&Scenario::default_scenario(), 1);
    let v = &standard_views(&world)[2];
    let mut r = SimRobot::new(0.0, 0.0, 0.0, 1);
    r.t_world_base = v.t_world_base;
    r.t_base_hand = v.t_base_hand;
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let cam = std::env::args().nth(2).unwrap_or("hand_grey".into());
    let mount = r.camera(&cam).expect("camera name").clone();
    let fc =
        kitpick_sim::FrameCaster::new(&world.scene, &mount.intrinsics, &r.t_world_camera(&mount));
    println!(
        "{cam}: {:.1} candidates per tile of {} objects, {:.0} % single-face tiles",
        fc.mean_candidates(),
        world.scene.objects.len(),
        100.0 * fc.face_tile_fraction()
    );
    let t = std::time::Instant::now();
    for _ in 0..n {
        if cam.ends_with("grey") {
            r.render_grey(&world, &cam).unwrap();
        } else {
            r.render_depth(&world, &cam).unwrap();
        }
    }
    println!(
        "{cam}: {:.2} ms per frame",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}
