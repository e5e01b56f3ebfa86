//! Development aid: detections vs truth on synthetic marker images.
use kitpick_markers::{detect_markers, DetectorConfig, Dictionary};
use kitpick_sim::marker_images::{marker_image, MarkerImageConfig};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let dict = Dictionary::by_name(&a[1]).unwrap();
    let seeds: u64 = a[2].parse().unwrap();
    let seed0: u64 = std::env::var("SEED0")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for seed in seed0..seed0 + seeds {
        let env = |k: &str, d: f64| {
            std::env::var(k)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(d)
        };
        let cfg = MarkerImageConfig {
            side_px: (14.0, env("SIDE_MAX", 160.0)),
            blur: (0.0, env("BLUR", 1.2) as f32),
            noise: (0.0, env("NOISE", 5.0)),
            max_tilt: env("TILT", 65.0).to_radians(),
            markers: (4, 4),
            ..Default::default()
        };
        let img = marker_image(seed, &dict, &cfg);
        let det = detect_markers(&img.image, &dict, &DetectorConfig::default());
        for d in &det {
            let c = [
                d.corners.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                d.corners.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            ];
            let near = img
                .markers
                .iter()
                .map(|t| {
                    let tc = [
                        t.corners.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                        t.corners.iter().map(|p| p[1]).sum::<f64>() / 4.0,
                    ];
                    (((tc[0] - c[0]).powi(2) + (tc[1] - c[1]).powi(2)).sqrt(), t)
                })
                .min_by(|x, y| x.0.total_cmp(&y.0));
            match near {
                Some((dc, t)) if dc < 5.0 && t.id == d.id => {
                    let e = d
                        .corners
                        .iter()
                        .zip(&t.corners)
                        .map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt())
                        .fold(0.0, f64::max);
                    if e > 3.0 {
                        println!(
                            "seed {seed}: id {} corner err {e:.1} ours {:?} truth {:?}",
                            d.id, d.corners, t.corners
                        );
                    }
                }
                Some((dc, t)) => println!(
                    "seed {seed}: FP id {} (h {}) at {c:?}; nearest truth id {} at {dc:.1} px",
                    d.id, d.hamming, t.id
                ),
                None => println!("seed {seed}: FP id {} none", d.id),
            }
        }
        for t in &img.markers {
            if !det.iter().any(|d| d.id == t.id) {
                let side = ((t.corners[0][0] - t.corners[1][0]).powi(2)
                    + (t.corners[0][1] - t.corners[1][1]).powi(2))
                .sqrt();
                println!(
                    "seed {seed}: MISS id {} side {side:.0} at {:?}",
                    t.id, t.corners[0]
                );
            }
        }
        if seed < 3 {
            img.image.save(format!("/tmp/syn{seed}.png")).unwrap();
        }
    }
}
