//! Marker detection speed (single thread, image already decoded) on seeded
//! synthetic 640×480 and 1280×720 frames. Lives in the simulator crate
//! because the frames come from its generator.

use criterion::{criterion_group, criterion_main, Criterion};
use kitpick_markers::{DetectorConfig, Dictionary, MarkerDetector};
use kitpick_sim::marker_images::{marker_image, MarkerImageConfig};

fn bench(c: &mut Criterion) {
    let dict = Dictionary::by_name("aruco_6x6_250").unwrap();
    let cfg = DetectorConfig::default();
    for (name, w, h) in [("detect_640x480", 640, 480), ("detect_1280x720", 1280, 720)] {
        let img = marker_image(
            11,
            &dict,
            &MarkerImageConfig {
                width: w,
                height: h,
                ..MarkerImageConfig::default()
            },
        );
        // Buffers kept between frames, as a robot's detection loop does.
        let mut det = MarkerDetector::default();
        c.bench_function(name, |b| {
            b.iter(|| det.detect(std::hint::black_box(&img.image), &dict, &cfg))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
