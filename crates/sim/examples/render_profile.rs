//! Renders one view's hand and body frames repeatedly (for profiling with perf).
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
    let t = std::time::Instant::now();
    for _ in 0..n {
        r.render_grey(&world, "hand_grey").unwrap();
    }
    let grey = t.elapsed().as_secs_f64() / n as f64;
    let t = std::time::Instant::now();
    for _ in 0..n {
        r.render_depth(&world, "hand_depth").unwrap();
    }
    let tof = t.elapsed().as_secs_f64() / n as f64;
    for name in ["hand_grey", "hand_depth", "frontleft_grey"] {
        let cam = r.camera(name).unwrap().clone();
        let fc =
            kitpick_sim::FrameCaster::new(&world.scene, &cam.intrinsics, &r.t_world_camera(&cam));
        println!(
            "{name}: {:.1} candidates per tile of {}",
            fc.mean_candidates(),
            world.scene.objects.len()
        );
    }
    let f = r.render_grey(&world, "hand_grey").unwrap();
    let w = 640;
    let edges = (1..f.labels.len() - w)
        .filter(|&i| f.labels[i] != f.labels[i - 1] || f.labels[i] != f.labels[i + w])
        .count();
    println!(
        "label-edge pixels {:.1} %",
        100.0 * edges as f64 / f.labels.len() as f64
    );
    {
        let cam = r.camera("hand_grey").unwrap().clone();
        let pose = r.t_world_camera(&cam);
        let t = std::time::Instant::now();
        let mut acc = 0.0;
        for _ in 0..n {
            let fc = kitpick_sim::FrameCaster::new(&world.scene, &cam.intrinsics, &pose);
            let mut hint = None;
            for v in 0..480 {
                for u in 0..640 {
                    let h = fc.cast_hinted(u, v, u as f64, v as f64, hint);
                    hint = h.map(|h| h.object);
                    acc += h.map_or(0.0, |h| h.t);
                }
            }
        }
        println!(
            "primary rays only: {:.2} ms ({acc:.0})",
            t.elapsed().as_secs_f64() * 1e3 / n as f64
        );
        let t = std::time::Instant::now();
        for _ in 0..n {
            let fc = kitpick_sim::FrameCaster::new(&world.scene, &cam.intrinsics, &pose);
            std::hint::black_box(fc.mean_candidates());
        }
        println!(
            "caster setup: {:.2} ms",
            t.elapsed().as_secs_f64() * 1e3 / n as f64
        );
    }
    println!("grey {:.2} ms, tof {:.2} ms", grey * 1e3, tof * 1e3);
}
