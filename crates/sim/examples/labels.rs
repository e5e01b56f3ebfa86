//! Writes the ground-truth label image of a shelf scene (development aid).
use kitpick_sim::{ObjectKind, ShelfScene, ShelfSceneConfig};
fn main() {
    let seed: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let out = std::env::args().nth(2).unwrap_or("labels.png".into());
    let s = ShelfScene::generate(seed, &ShelfSceneConfig::default());
    let f = s.render();
    let (w, h) = (f.intrinsics.width, f.intrinsics.height);
    let mut buf: Vec<u8> = Vec::new();
    for (i, &l) in f.labels.iter().enumerate() {
        let c = match s.scene.objects.get(l as usize) {
            _ if l as usize == s.target => [40, 200, 80],
            Some(o) => match o.kind {
                ObjectKind::ShelfBoard => [150, 150, 150],
                ObjectKind::ShelfFront => [60, 110, 230],
                ObjectKind::Container => [230, 150, 50],
                ObjectKind::Strap => [255, 0, 0],
                ObjectKind::Structure => [80, 60, 60],
                _ => [200, 200, 200],
            },
            None => [0, 0, 0],
        };
        let c = if f.cloud.points[i][2].is_nan() {
            [0, 0, 0]
        } else {
            c
        };
        buf.extend_from_slice(&c);
    }
    image::RgbImage::from_raw(w, h, buf)
        .unwrap()
        .save(out)
        .unwrap();
}
