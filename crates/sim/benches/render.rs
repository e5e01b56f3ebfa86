//! Render speed on one core: the hand ToF frame (target ≤ 2 ms), a 640 × 480
//! greyscale frame (target ≤ 15 ms; also rendered exact only around the
//! markers, as the mission asks for it), a body stereo frame (≤ 5 ms) and the
//! safety layer's decimated one, and the same
//! frames in a warehouse of 20 racks × 30 locations (cost must grow gently).

use criterion::{criterion_group, criterion_main, Criterion};
use kitpick_sim::scenario::large_warehouse_toml;
use kitpick_sim::views::standard_views;
use kitpick_sim::{Scenario, SimRobot, World};

fn setup(world: &World, view: usize) -> SimRobot {
    let v = &standard_views(world)[view];
    let mut r = SimRobot::new(0.0, 0.0, 0.0, 1);
    r.t_world_base = v.t_world_base;
    r.t_base_hand = v.t_base_hand;
    r
}

fn bench(c: &mut Criterion) {
    let small = World::new(&Scenario::default_scenario(), 1);
    let large = World::new(
        &Scenario::parse(&large_warehouse_toml(20, 3, 10)).unwrap(),
        1,
    );
    for (name, world) in [("default", &small), ("20x30", &large)] {
        // View 2: hand aligned in front of rack 1, row 1, column 2.
        let mut robot = setup(world, 2);
        c.bench_function(&format!("{name}/hand_tof_224x171"), |b| {
            b.iter(|| robot.render_depth(world, "hand_depth").unwrap())
        });
        c.bench_function(&format!("{name}/hand_grey_640x480"), |b| {
            b.iter(|| robot.render_grey(world, "hand_grey").unwrap())
        });
        // The same frame exact only around the markers (what the mission
        // asks for when it keeps no evidence).
        c.bench_function(&format!("{name}/hand_grey_640x480_for_markers"), |b| {
            b.iter(|| {
                robot
                    .render_grey_for_markers(world, "hand_grey", &[])
                    .unwrap()
            })
        });
        let mut robot = setup(world, 0);
        c.bench_function(&format!("{name}/overview_hand_grey_640x480"), |b| {
            b.iter(|| robot.render_grey(world, "hand_grey").unwrap())
        });
        c.bench_function(
            &format!("{name}/overview_hand_grey_640x480_for_markers"),
            |b| {
                b.iter(|| {
                    robot
                        .render_grey_for_markers(world, "hand_grey", &[])
                        .unwrap()
                })
            },
        );
        c.bench_function(&format!("{name}/frontleft_grey_640x480"), |b| {
            b.iter(|| robot.render_grey(world, "frontleft_grey").unwrap())
        });
        c.bench_function(&format!("{name}/frontleft_grey_640x480_for_markers"), |b| {
            b.iter(|| {
                robot
                    .render_grey_for_markers(world, "frontleft_grey", &[])
                    .unwrap()
            })
        });
        c.bench_function(&format!("{name}/frontleft_stereo_424x240"), |b| {
            b.iter(|| robot.render_depth(world, "frontleft_depth").unwrap())
        });
        // What the safety layer asks for five times per check: 1/4 per axis.
        c.bench_function(&format!("{name}/frontleft_stereo_decimated_106x60"), |b| {
            b.iter(|| {
                robot
                    .render_depth_decimated(world, "frontleft_depth", 4)
                    .unwrap()
            })
        });
        // Most of the safety layer's frames come from a moving base (64 % on
        // a nominal kit), so the cast cannot be reused: the base steps 5 cm
        // to and fro between frames.
        let t_a = robot.t_world_base;
        let t_b = kitpick_geometry::Pose::translation(0.05, 0.0, 0.0) * t_a;
        let mut flip = false;
        // The full body stereo frame from a moving base: the cast made anew
        // (the bench above, at one pose, reuses it and measures the noise).
        c.bench_function(&format!("{name}/frontleft_stereo_424x240_moving"), |b| {
            b.iter(|| {
                flip = !flip;
                robot.t_world_base = if flip { t_b } else { t_a };
                robot.render_depth(world, "frontleft_depth").unwrap()
            })
        });
        c.bench_function(
            &format!("{name}/frontleft_stereo_decimated_106x60_moving"),
            |b| {
                b.iter(|| {
                    flip = !flip;
                    robot.t_world_base = if flip { t_b } else { t_a };
                    robot
                        .render_depth_decimated(world, "frontleft_depth", 4)
                        .unwrap()
                })
            },
        );
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
