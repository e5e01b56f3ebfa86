//! Development aid: time detection on a generated frame.
use kitpick_markers::{detect_markers, DetectorConfig, Dictionary};
use kitpick_sim::marker_images::{marker_image, MarkerImageConfig};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let (w, h): (u32, u32) = (a[1].parse().unwrap(), a[2].parse().unwrap());
    let dict = Dictionary::by_name("aruco_6x6_250").unwrap();
    let img = marker_image(
        11,
        &dict,
        &MarkerImageConfig {
            width: w,
            height: h,
            ..MarkerImageConfig::default()
        },
    );
    for _ in 0..std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2)
    {
        let t = std::time::Instant::now();
        let m = detect_markers(&img.image, &dict, &DetectorConfig::default());
        if std::env::var("N").is_err() {
            eprintln!("total {:?} found {}", t.elapsed(), m.len());
        }
    }
}
