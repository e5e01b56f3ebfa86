//! What a `locate` call allocates, and what a [`Locator`] saves: counted by
//! a global allocator that wraps the system one (this test binary only).

use kitpick_cloud::PointCloud;
use kitpick_perception::{locate, FrontHint, LocateConfig, Locator};
use kitpick_sim::{ShelfScene, ShelfSceneConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

struct Counting;
static CALLS: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);

/// Counts one allocation of `size` bytes.
fn note(size: usize) {
    CALLS.fetch_add(1, Relaxed);
    BYTES.fetch_add(size, Relaxed);
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note(l.size());
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        note(new);
        unsafe { System.realloc(p, l, new) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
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

#[test]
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
