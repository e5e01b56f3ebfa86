//! Development aid: detections and time per window set on one image.
//! Usage: tune IMAGE DICT "7,19,45" "5,15" …
use kitpick_markers::{detect_markers, DetectorConfig, Dictionary};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let img = image::open(&a[1]).unwrap().to_luma8();
    let dict = Dictionary::by_name(&a[2]).unwrap();
    for set in &a[3..] {
        let windows: Vec<u32> = set.split(',').map(|s| s.parse().unwrap()).collect();
        let cfg = DetectorConfig {
            windows,
            ..Default::default()
        };
        let t = std::time::Instant::now();
        let m = detect_markers(&img, &dict, &cfg);
        println!(
            "{set}: {} markers {:.1} ms",
            m.len(),
            t.elapsed().as_secs_f64() * 1e3
        );
    }
}
