//! What a `locate` call allocates, and what a [`Locator`] saves: counted by
//! a global allocator that wraps the system one (this test binary only).

mod shelf;

use kitpick_cloud::PointCloud;
use kitpick_geometry::Vec3;
use kitpick_perception::{locate, FrontHint, LocateConfig, Locator};
use kitpick_sim::{DepthCamera, ShelfScene, ShelfSceneConfig, TofSurface};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicIsize, AtomicUsize, Ordering::Relaxed};

struct Counting;
static CALLS: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);
/// Bytes allocated and not yet freed.
static LIVE: AtomicIsize = AtomicIsize::new(0);

/// Counts one allocation of `size` bytes.
fn note(size: usize) {
    CALLS.fetch_add(1, Relaxed);
    BYTES.fetch_add(size, Relaxed);
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(l.size());
        LIVE.fetch_add(l.size() as isize, Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note(l.size());
        LIVE.fetch_add(l.size() as isize, Relaxed);
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        note(new);
        LIVE.fetch_add(new as isize - l.size() as isize, Relaxed);
        unsafe { System.realloc(p, l, new) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as isize, Relaxed);
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// (allocations, bytes) that `f` makes.
fn counted(f: impl FnOnce()) -> (usize, usize) {
    let (c, b) = (CALLS.load(Relaxed), BYTES.load(Relaxed));
    f();
    (CALLS.load(Relaxed) - c, BYTES.load(Relaxed) - b)
}

/// The cloud's points in another order, as an unorganized cloud.
fn unorganized(cloud: &PointCloud) -> PointCloud {
    let mut points = cloud.points.clone();
    points.reverse();
    PointCloud::unorganized(points)
}

// One test: the counters are the whole process's, and a second test (or
// the harness reporting it) would count into them.
#[test]
fn what_a_locator_allocates_and_holds() {
    a_locator_does_not_allocate_in_the_steady_state();
    a_locator_holds_no_more_after_many_calls();
}

fn a_locator_does_not_allocate_in_the_steady_state() {
    // One thread: rayon's own job allocations stay out of the count, and
    // the count is the same on every run.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    for vga in [false, true] {
        let look = ShelfSceneConfig {
            vga,
            ..ShelfSceneConfig::default()
        };
        let scene = ShelfScene::generate(3, &look);
        let organized = scene.render().cloud;
        let up = scene.up_in_camera();
        let plain = LocateConfig::default();
        // The mission's call: the registered size says which front it is.
        let mut hinted = LocateConfig::default();
        hinted.container.expect = Some(FrontHint {
            size: [scene.target_size.0, scene.target_size.1],
            at: None,
        });
        let shuffled = unorganized(&organized);
        let cases = [
            ("organized", &organized, &plain),
            ("organized, registered size", &organized, &hinted),
            ("unorganized", &shuffled, &plain),
        ];
        for (what, cloud, cfg) in cases {
            let once = counted(|| pool.install(|| drop(locate(cloud, up, cfg).expect("locate"))));
            let mut locator = Locator::new();
            let mut found = false;
            let mut again = (0, 0);
            for _ in 0..4 {
                again = counted(|| {
                    pool.install(|| {
                        found = locator
                            .locate(cloud, up, cfg)
                            .expect("locate")
                            .container
                            .is_some();
                    })
                });
            }
            println!(
                "{} {what}: locate {} allocations, {:.2} MB; a Locator's fourth call {} allocations, {} bytes",
                if vga { "640×480" } else { "224×171" },
                once.0,
                once.1 as f64 / 1e6,
                again.0,
                again.1,
            );
            // A front found (the whole pipeline ran), and nothing allocated
            // for it: every list is one the Locator kept from before.
            assert!(found, "{what}: no container");
            assert!(once.0 > 100, "{what}: the count counts ({once:?})");
            assert_eq!(again, (0, 0), "{what}");
        }
    }
}

fn a_locator_holds_no_more_after_many_calls() {
    // A dark, glossy front seen level with its top, with its registered
    // size and its marker: no surface holds the front, and every call
    // finds it above the marker (made anew and added to the surfaces, its
    // lists handed to the Locator's). What the Locator holds must not grow
    // from call to call.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let (w, h) = (0.24, 0.2);
    let mut scene = shelf::shelf(h + 0.08);
    let tof = TofSurface {
        multipath_bias: 0.015,
        wrap: false,
    };
    for (x, width) in [(0.0, w), (w / 2.0 + 0.112, 0.2), (-w / 2.0 - 0.112, 0.2)] {
        scene.add(
            shelf::container(x, width, 0.28, h)
                .with_albedo(0.08)
                .with_tof(tof),
        );
    }
    scene.build_index();
    let (t_world_camera, _) = shelf::camera_facing(0.35, h + 0.07, h);
    let camera = DepthCamera::hand_tof(t_world_camera);
    let cloud = camera.render(&scene, 1).cloud;
    let up = t_world_camera.rotation.inverse() * Vec3::z();
    let mut cfg = LocateConfig::default();
    // The location marker on the shelf front's face, under the front.
    let marker = t_world_camera.inverse() * nalgebra::Point3::new(0.0, -0.012, -0.01);
    let hint = FrontHint {
        size: [w, h],
        at: Some(marker.coords),
    };
    cfg.container.expect = Some(hint);
    let plain = locate(&cloud, up, &LocateConfig::default()).expect("locate");
    let width = |l: &kitpick_perception::Localization| l.container.as_ref().map(|c| c.width);
    let mut locator = Locator::new();
    // Room made before: the list of figures must not count as held.
    let mut held = Vec::with_capacity(60);
    let mut completed = None;
    for _ in 0..60 {
        pool.install(|| {
            let l = locator.locate(&cloud, up, &cfg).expect("locate");
            completed = width(l);
        });
        held.push(LIVE.load(Relaxed));
    }
    let (after_20, after_60) = (held[19], held[59]);
    println!(
        "width {:?} → {completed:?} with the size; held after 20 calls {after_20} bytes, after 60 {after_60}",
        width(&plain)
    );
    // The alternatives ran and one was taken (the case is still the one meant).
    assert!(
        completed.is_some_and(|c| (c - w).abs() < 0.015),
        "{completed:?}"
    );
    assert!(
        width(&plain).is_none_or(|p| (p - w).abs() > 0.03),
        "{:?}",
        width(&plain)
    );
    assert!(after_60 <= after_20, "{after_20} → {after_60} bytes held");
}
