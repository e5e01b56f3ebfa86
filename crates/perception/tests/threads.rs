//! `locate` gives the same result, bit for bit, on one rayon thread (the
//! sequential path) and on several (planes and grown fronts split in
//! parallel): what runs in parallel is split into independent pieces whose
//! results are put back in their order. And a [`Locator`] that has seen
//! other clouds before gives the same result as a fresh `locate`.

use kitpick_cloud::PointCloud;
use kitpick_perception::{locate, Localization, LocateConfig, Locator};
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

/// The cloud's points in another order, as an unorganized cloud.
fn unorganized(cloud: &PointCloud) -> PointCloud {
    let mut points = cloud.points.clone();
    points.reverse();
    PointCloud::unorganized(points)
}

#[test]
fn a_reused_locator_gives_what_a_fresh_locate_gives() {
    // Clouds of changing sizes and kinds, each more than once, with and
    // without a registered size: nothing a buffer kept from one cloud may
    // leak into the next.
    let mut clouds = Vec::new();
    for (seed, vga) in [(1, false), (2, true), (3, false), (4, true)] {
        let look = ShelfSceneConfig {
            vga,
            ..ShelfSceneConfig::default()
        };
        let scene = ShelfScene::generate(seed, &look);
        let cloud = scene.render().cloud;
        clouds.push((unorganized(&cloud), scene.up_in_camera()));
        clouds.push((cloud, scene.up_in_camera()));
    }
    let plain = LocateConfig::default();
    let mut hinted = LocateConfig::default();
    hinted.container.expect = Some(kitpick_perception::FrontHint {
        size: [0.17, 0.12],
        at: None,
    });
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("thread pool");
        let mut locator = Locator::new();
        for round in 0..2 {
            for (k, (cloud, up)) in clouds.iter().enumerate() {
                for cfg in [&plain, &hinted] {
                    let fresh = pool.install(|| locate(cloud, *up, cfg)).expect("locate");
                    let reused = pool
                        .install(|| locator.locate(cloud, *up, cfg).map(fingerprint))
                        .expect("locate");
                    // (Not assert_eq: the fingerprints are long.)
                    assert!(
                        fingerprint(&fresh) == reused,
                        "{threads} threads, round {round}, cloud {k}: the reused locator differs"
                    );
                }
            }
        }
    }
}
