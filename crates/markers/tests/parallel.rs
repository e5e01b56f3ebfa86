//! The detector gives the same markers, in the same order, in a rayon pool of
//! one thread (the sequential path) and of several (parallel windows and candidates).

use image::{GrayImage, Luma};
use kitpick_markers::{DetectorConfig, Dictionary, MarkerDetector};
use std::path::PathBuf;

#[test]
fn one_thread_and_four_threads_agree() {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let mut img = GrayImage::from_pixel(1280, 720, Luma([200]));
    // Six copies of one marker, at different sizes, on a lit grey background.
    let marker = image::open(data.join("aruco_6x6_250_23.png"))
        .unwrap()
        .to_luma8();
    for (k, size) in [60u32, 90, 120, 150, 200, 260].iter().enumerate() {
        let m =
            image::imageops::resize(&marker, *size, *size, image::imageops::FilterType::Triangle);
        let (x, y) = (20 + 205 * k as i64, 40 + 60 * (k as i64 % 3));
        image::imageops::overlay(&mut img, &m, x, y);
    }
    let dict = Dictionary::by_name("aruco_6x6_250").unwrap();
    let cfg = DetectorConfig::default();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut det = MarkerDetector::default();
            // Twice: the second call runs on the reused buffers.
            let first = det.detect(&img, &dict, &cfg);
            assert_eq!(first, det.detect(&img, &dict, &cfg));
            first
        })
    };
    let (one, four) = (run(1), run(4));
    assert_eq!(one.len(), 6, "{one:?}");
    assert!(one.iter().all(|m| m.id == 23));
    assert_eq!(one, four);
}
