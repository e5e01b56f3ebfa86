//! What `--record` costs per thing the mission shows it: a hand camera
//! image (640×480), a full hand depth frame (224×171) and a control tick's
//! transforms, written into an MCAP file (zstd chunks; zstd compresses on
//! its own worker threads). The default kit shows it 60 images, 6 depth
//! frames and about 3 300 ticks (counted in its recording), so the kit's
//! recording cost on the mission's thread is these times those counts.

use criterion::{criterion_group, criterion_main, Criterion};
use kitpick_geometry::{PinholeIntrinsics, Pose};
use kitpick_mission::Observer;
use kitpick_record::{MissionRecorder, Sinks};
use kitpick_robot::{CameraId, DepthFrame, GreyFrame};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("kitpick-record-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rec = MissionRecorder::new(Sinks::open(Some(&dir.join("b.mcap")), None).unwrap());
    let k = |w, h| PinholeIntrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        width: w,
        height: h,
    };
    // Textured like a camera image, so zstd has realistic work.
    let grey = GreyFrame {
        image: image::GrayImage::from_fn(640, 480, |x, y| {
            image::Luma([((x * 7 + y * 13) ^ (x * y)) as u8])
        }),
        intrinsics: k(640, 480),
        t_base_camera: Pose::translation(0.6, 0.0, 0.5),
        stamp: 1.0,
    };
    let pts = (0..224 * 171)
        .map(|i| {
            let (u, v) = ((i % 224) as f32, (i / 224) as f32);
            [
                u * 0.002 - 0.2,
                v * 0.002 - 0.17,
                0.4 + 0.0001 * ((i * 7919) % 97) as f32,
            ]
        })
        .collect();
    let depth = DepthFrame {
        cloud: kitpick_cloud::PointCloud::organized(pts, 224, 171).unwrap(),
        intrinsics: k(224, 171),
        t_base_camera: Pose::translation(0.6, 0.0, 0.5),
        stamp: 1.0,
    };
    let (base, hand) = (
        Pose::translation(1.0, 2.0, 0.0),
        Pose::translation(0.5, 0.0, 0.6),
    );
    let mut g = c.benchmark_group("record");
    g.bench_function("hand image 640x480", |b| {
        b.iter(|| rec.grey(CameraId::Hand, black_box(&grey)))
    });
    g.bench_function("hand depth frame 224x171", |b| {
        b.iter(|| rec.depth(CameraId::Hand, black_box(&depth)))
    });
    g.bench_function("control tick transforms", |b| {
        b.iter(|| rec.robot_state(1.0, black_box(&base), black_box(&hand)))
    });
    g.finish();
    rec.close().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
