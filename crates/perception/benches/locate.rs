//! Speed of the whole `locate` pipeline (file already parsed), single
//! thread: a 224×171 hand-ToF cloud (target ≤ 5 ms) and a 640×480 cloud
//! (target ≤ 30 ms), on simulated shelf scenes.

use criterion::{criterion_group, criterion_main, Criterion};
use kitpick_perception::{locate, LocateConfig};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};

fn bench(c: &mut Criterion) {
    let cfg = LocateConfig::default();
    for (name, vga) in [("locate_224x171_tof", false), ("locate_640x480", true)] {
        let scene = ShelfScene::generate(
            1,
            &ShelfSceneConfig {
                vga,
                ..ShelfSceneConfig::default()
            },
        );
        let frame = scene.render();
        let up = scene.up_in_camera();
        c.bench_function(name, |b| {
            b.iter(|| locate(std::hint::black_box(&frame.cloud), up, &cfg).unwrap())
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
