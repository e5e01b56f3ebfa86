//! Development aid: edge samples of the located front in a simulated scene.
use kitpick_perception::{locate, LocateConfig};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
fn main() {
    let seed: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let side: usize = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let s = ShelfScene::generate(seed, &ShelfSceneConfig::default());
    let f = s.render();
    let loc = locate(&f.cloud, s.up_in_camera(), &LocateConfig::default()).unwrap();
    let c = loc.container.unwrap();
    let mut v = c.front2d.edge_samples[side].clone();
    v.sort_by(|a, b| a[1].total_cmp(&b[1]));
    for p in &v {
        println!("{:.4} {:.4}", p[0], p[1]);
    }
    println!("bbox {:?} corners {:?}", c.front2d.bbox, c.front2d.corners);
}
