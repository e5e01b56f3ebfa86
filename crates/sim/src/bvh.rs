//! A bounding-volume hierarchy over world-aligned boxes.
//!
//! Written here rather than taken from a crate: the simulator's primitives
//! are oriented f64 solids with their own intersection code, and besides the
//! usual nearest-hit traversal the renderer needs a frustum query (which
//! objects can a 16 × 16-pixel tile see), which general BVH crates do not
//! offer. Median split on the longest centroid axis, two objects per leaf.

use kitpick_geometry::Vec3;

/// A world-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Lower corner.
    pub min: Vec3,
    /// Upper corner.
    pub max: Vec3,
}

impl Aabb {
    pub(crate) fn empty() -> Self {
        Self {
            min: Vec3::repeat(f64::INFINITY),
            max: Vec3::repeat(f64::NEG_INFINITY),
        }
    }

    fn grow(&mut self, o: &Aabb) {
        self.min = self.min.inf(&o.min);
        self.max = self.max.sup(&o.max);
    }

    /// Entry distance of the ray (with precomputed reciprocal direction), if it meets the box before `t_max`.
    #[inline]
    pub(crate) fn hit(&self, o: &Vec3, inv_d: &Vec3, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for a in 0..3 {
            let ta = (self.min[a] - o[a]) * inv_d[a];
            let tb = (self.max[a] - o[a]) * inv_d[a];
            let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
            // NaN (0 · ∞ on a slab face) must not reject: a comparison with
            // NaN is false, so it leaves t0 and t1 as they are, as f64::max
            // and min would, without their NaN handling (this test is a
            // quarter of a safety frame's cast).
            if lo > t0 {
                t0 = lo;
            }
            if hi < t1 {
                t1 = hi;
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Node {
    pub bounds: Aabb,
    /// Leaf: first index into `items` and count; inner: left child (right = left + 1) and 0.
    first: u32,
    count: u32,
}

/// The hierarchy.
#[derive(Debug, Clone, Default)]
pub struct Bvh {
    pub(crate) nodes: Vec<Node>,
    items: Vec<usize>,
}

impl Bvh {
    /// Builds over (object index, bounds) pairs.
    pub fn build(mut items: Vec<(usize, Aabb)>) -> Self {
        let mut bvh = Bvh::default();
        if items.is_empty() {
            return bvh;
        }
        bvh.nodes.push(Node {
            bounds: Aabb::empty(),
            first: 0,
            count: 0,
        });
        let n = items.len();
        bvh.split(0, &mut items, 0, n);
        bvh.items = items.iter().map(|(i, _)| *i).collect();
        bvh
    }

    fn split(&mut self, node: usize, items: &mut [(usize, Aabb)], lo: usize, hi: usize) {
        let mut b = Aabb::empty();
        let mut cb = Aabb::empty();
        for (_, a) in &items[lo..hi] {
            b.grow(a);
            let c = (a.min + a.max) / 2.0;
            cb.grow(&Aabb { min: c, max: c });
        }
        self.nodes[node].bounds = b;
        if hi - lo <= 2 {
            self.nodes[node].first = lo as u32;
            self.nodes[node].count = (hi - lo) as u32;
            return;
        }
        let ext = cb.max - cb.min;
        let axis = if ext.x >= ext.y && ext.x >= ext.z {
            0
        } else if ext.y >= ext.z {
            1
        } else {
            2
        };
        let mid = (lo + hi) / 2;
        items[lo..hi].select_nth_unstable_by(mid - lo, |a, b| {
            let ca = a.1.min[axis] + a.1.max[axis];
            let cb = b.1.min[axis] + b.1.max[axis];
            ca.total_cmp(&cb)
        });
        let left = self.nodes.len();
        for _ in 0..2 {
            self.nodes.push(Node {
                bounds: Aabb::empty(),
                first: 0,
                count: 0,
            });
        }
        self.nodes[node].first = left as u32;
        self.nodes[node].count = 0;
        self.split(left, items, lo, mid);
        self.split(left + 1, items, mid, hi);
    }

    /// Visits the leaves' objects along a ray, nearer boxes first; `visit`
    /// tests object `i` and returns the current nearest hit distance, which
    /// prunes farther boxes.
    pub(crate) fn traverse(&self, o: &Vec3, d: &Vec3, mut visit: impl FnMut(usize, f64) -> f64) {
        if self.nodes.is_empty() {
            return;
        }
        let inv_d = Vec3::new(1.0 / d.x, 1.0 / d.y, 1.0 / d.z);
        let mut t_best = f64::INFINITY;
        let mut stack: [u32; 64] = [0; 64];
        let mut sp = 0usize;
        if self.nodes[0].bounds.hit(o, &inv_d, t_best).is_none() {
            return;
        }
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let n = &self.nodes[stack[sp] as usize];
            if n.count > 0 {
                for k in n.first..n.first + n.count {
                    t_best = visit(self.items[k as usize], t_best);
                }
                continue;
            }
            let (l, r) = (n.first as usize, n.first as usize + 1);
            let tl = self.nodes[l].bounds.hit(o, &inv_d, t_best);
            let tr = self.nodes[r].bounds.hit(o, &inv_d, t_best);
            // Push the farther child first so the nearer one is visited first.
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    let (near, far) = if a <= b { (l, r) } else { (r, l) };
                    stack[sp] = far as u32;
                    stack[sp + 1] = near as u32;
                    sp += 2;
                }
                (Some(_), None) => {
                    stack[sp] = l as u32;
                    sp += 1;
                }
                (None, Some(_)) => {
                    stack[sp] = r as u32;
                    sp += 1;
                }
                (None, None) => {}
            }
        }
    }

    /// Calls `found` for every object in a leaf whose box passes `keep` on the way down.
    pub(crate) fn collect(&self, keep: &impl Fn(&Aabb) -> bool, mut found: impl FnMut(usize)) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let n = &self.nodes[i];
            if !keep(&n.bounds) {
                continue;
            }
            if n.count > 0 {
                for k in n.first..n.first + n.count {
                    found(self.items[k as usize]);
                }
            } else {
                stack.push(n.first as usize);
                stack.push(n.first as usize + 1);
            }
        }
    }
}
