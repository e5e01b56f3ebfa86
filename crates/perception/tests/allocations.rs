//! What a `locate` call allocates, and what a [`Locator`] saves: counted by
//! a global allocator that wraps the system one (this test binary only).

use kitpick_perception::{locate, LocateConfig, Locator};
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

#[test]
fn a_locator_does_not_allocate_its_per_cell_buffers_again() {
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
        let cloud = scene.render().cloud;
        let (up, cfg) = (scene.up_in_camera(), LocateConfig::default());
        let once = counted(|| pool.install(|| drop(locate(&cloud, up, &cfg).expect("locate"))));
        let mut locator = Locator::new();
        let mut again = (0, 0);
        for _ in 0..3 {
            again = counted(|| {
                pool.install(|| {
                    locator.locate(&cloud, up, &cfg).expect("locate");
                })
            });
        }
        let cells = cloud.points.len();
        println!(
            "{}: locate {} allocations, {:.2} MB; a Locator's third call {} allocations, {:.2} MB ({:.0} bytes per cell)",
            if vga { "640×480" } else { "224×171" },
            once.0,
            once.1 as f64 / 1e6,
            again.0,
            again.1 as f64 / 1e6,
            again.1 as f64 / cells as f64
        );
        // What is left is the scene's own: each surface's cells, the
        // splits' parts and the container fit's edge samples and hull.
        assert!(again.0 < once.0, "{again:?} against {once:?}");
        assert!(2 * again.1 < once.1, "{again:?} against {once:?}");
    }
}
