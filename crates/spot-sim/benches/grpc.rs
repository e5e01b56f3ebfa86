//! Round trips to the served Spot over TLS on loopback: `GetRobotState`
//! (target ≤ 1 ms median) and `GetImage` of the hand depth (≤ 5 ms) and a
//! body greyscale image (≤ 20 ms), rendering included.

mod common;

use criterion::{criterion_group, criterion_main, Criterion};

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let served = rt.block_on(common::serve());
    let mut state = rt.block_on(served.state_client());
    let mut image = rt.block_on(served.image_client());
    let mut g = c.benchmark_group("spot_grpc");
    g.bench_function("get_robot_state", |b| {
        b.iter(|| {
            rt.block_on(
                state.get_robot_state(kitpick_spot_api::api::RobotStateRequest {
                    header: common::header(),
                }),
            )
            .unwrap()
        })
    });
    for source in [
        "hand_depth",
        "frontleft_depth",
        "frontleft_fisheye_image",
        "hand_image",
    ] {
        g.bench_function(format!("get_image_{source}"), |b| {
            b.iter(|| {
                let r = rt
                    .block_on(image.get_image(common::image_request(source)))
                    .unwrap()
                    .into_inner();
                assert_eq!(r.image_responses[0].status, 1);
                r
            })
        });
    }
    // The simulator's rendering alone, for the serving overhead.
    for (name, camera, what) in [
        (
            "hand_depth",
            kitpick_robot::CameraId::Hand,
            kitpick_robot::Capture::Depth,
        ),
        (
            "frontleft_fisheye_image",
            kitpick_robot::CameraId::FrontLeft,
            kitpick_robot::Capture::Grey,
        ),
    ] {
        g.bench_function(format!("render_only_{name}"), |b| {
            b.iter(|| {
                use kitpick_robot::Robot;
                served
                    .running
                    .shared
                    .model()
                    .driver
                    .capture(camera, what)
                    .unwrap()
            })
        });
    }
    g.finish();
    rt.block_on(served.running.shutdown()).unwrap();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
