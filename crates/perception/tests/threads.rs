//! `locate` gives the same result, bit for bit, on one rayon thread (the
//! sequential path) and on several (planes and grown fronts split in
//! parallel): what runs in parallel is split into independent pieces whose
//! results are put back in their order.

use kitpick_perception::{locate, Localization, LocateConfig};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};

/// Everything a result says, as bits.
fn fingerprint(l: &Localization) -> Vec<u64> {
    let mut f: Vec<u64> = Vec::new();
    for p in &l.planes {
        f.extend(p.normal.iter().map(|v| v.to_bits()));
        f.extend([p.d.to_bits(), p.inliers as u64, p.role as u64]);
        f.extend([p.width.to_bits(), p.height.to_bits()]);
    }
    f.extend(l.cell_surface.iter().map(|&c| c as u64));
    if let Some(c) = &l.container {
        let t = c.t_camera_grasp.to_homogeneous();
        f.extend(t.iter().map(|v| v.to_bits()));
        f.extend(c.corners.iter().flat_map(|p| p.iter().map(|v| v.to_bits())));
        f.push(c.confidence.to_bits());
    }
    f
}

#[test]
fn one_thread_and_several_give_the_same_localization() {
    let pool = |n| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .expect("thread pool")
    };
    let (one, four) = (pool(1), pool(4));
    let cfg = LocateConfig::default();
    let looks = [
        ShelfSceneConfig::default(),
        ShelfSceneConfig {
            vga: true,
            ..ShelfSceneConfig::default()
        },
        ShelfSceneConfig {
            strap_probability: 1.0,
            gap: (0.005, 0.012),
            ..ShelfSceneConfig::default()
        },
    ];
    let mut found = 0;
    for (k, look) in looks.iter().enumerate() {
        for seed in 1..=6 {
            let scene = ShelfScene::generate(seed, look);
            let cloud = scene.render().cloud;
            let up = scene.up_in_camera();
            let a = one.install(|| locate(&cloud, up, &cfg)).expect("locate");
            let b = four.install(|| locate(&cloud, up, &cfg)).expect("locate");
            assert!(
                a.planes.len() > 2,
                "look {k} seed {seed}: a scene with planes"
            );
            assert_eq!(fingerprint(&a), fingerprint(&b), "look {k} seed {seed}");
            found += a.container.is_some() as usize;
        }
    }
    assert!(found >= 16, "{found} of 18 scenes with a container");
}
