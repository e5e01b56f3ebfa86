//! Development aid: synthetic recall / false positives / time per window set.
use kitpick_markers::{detect_markers, DetectorConfig, Dictionary};
use kitpick_sim::marker_images::{marker_image, MarkerImageConfig};
fn main() {
    let sets: Vec<Vec<u32>> = std::env::args()
        .skip(1)
        .map(|a| a.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let dicts = [
        "aruco_4x4_50",
        "aruco_5x5_100",
        "aruco_6x6_250",
        "aruco_7x7_1000",
        "aruco_original",
        "apriltag_36h11",
    ];
    for ws in sets {
        let cfg = DetectorConfig {
            windows: ws.clone(),
            ..Default::default()
        };
        let (mut truth, mut found, mut fp, mut t) = (0, 0, 0, 0.0);
        for name in dicts {
            let d = Dictionary::by_name(name).unwrap();
            for seed in 0..25 {
                let img = marker_image(seed, &d, &MarkerImageConfig::default());
                let t0 = std::time::Instant::now();
                let det = detect_markers(&img.image, &d, &cfg);
                t += t0.elapsed().as_secs_f64() * 1e3;
                truth += img.markers.len();
                let mut used = vec![false; det.len()];
                for m in &img.markers {
                    if let Some(i) = det.iter().enumerate().position(|(i, x)| {
                        !used[i]
                            && x.id == m.id
                            && x.corners.iter().zip(&m.corners).all(|(a, b)| {
                                (a[0] - b[0]).abs() < 3.0 && (a[1] - b[1]).abs() < 3.0
                            })
                    }) {
                        used[i] = true;
                        found += 1;
                    }
                }
                fp += used.iter().filter(|u| !**u).count();
            }
        }
        println!(
            "{ws:?}: recall {:.1} % fp {fp} mean {:.2} ms",
            100.0 * found as f64 / truth as f64,
            t / 150.0
        );
    }
}
