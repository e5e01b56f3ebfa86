//! Development aid: mean stage timings of `locate` over repeated runs.
use kitpick_perception::{locate, LocateConfig};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
fn main() {
    let vga = std::env::args().any(|a| a == "vga");
    let s = ShelfScene::generate(
        1,
        &ShelfSceneConfig {
            vga,
            ..Default::default()
        },
    );
    let f = s.render();
    let cfg = LocateConfig::default();
    let mut acc: Vec<(&str, f64)> = Vec::new();
    let n: usize = std::env::var("N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    for _ in 0..n {
        let l = locate(&f.cloud, s.up_in_camera(), &cfg).unwrap();
        if acc.is_empty() {
            acc = l.timing_ms.iter().map(|(k, _)| (*k, 0.0)).collect();
        }
        for (a, (_, v)) in acc.iter_mut().zip(&l.timing_ms) {
            a.1 += v / n as f64;
        }
    }
    for (k, v) in acc {
        print!("{k}={v:.2} ");
    }
    println!();
}
