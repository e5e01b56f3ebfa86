//! Development aid: RANSAC planes of a simulated scene against ground-truth labels.
use kitpick_perception::{grid::Grid, ransac, regions};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
fn main() {
    let seed: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let s = ShelfScene::generate(seed, &ShelfSceneConfig::default());
    let f = s.render();
    let g = Grid::from_cloud(&f.cloud, 1 << 20).unwrap();
    println!("k fitted {:?} true {:?}", g.k, f.intrinsics);
    let cfg = ransac::RansacConfig::default();
    let planes = ransac::find_planes(&g, &cfg, Some(s.up_in_camera()));
    let labels = regions::label_cells(&g, &planes, &cfg.threshold, 0.045);
    for (k, p) in planes.iter().enumerate() {
        let mut hist = std::collections::BTreeMap::new();
        for (i, &l) in labels.iter().enumerate() {
            if l == k as u8 {
                *hist.entry(f.labels[i]).or_insert(0) += 1;
            }
        }
        println!(
            "plane {k}: n=({:.3},{:.3},{:.3}) d={:.3} sample_inl={} objects {:?}",
            p.plane.normal.x, p.plane.normal.y, p.plane.normal.z, p.plane.d, p.sample_inliers, hist
        );
    }
    println!("target object {}", s.target);
}
