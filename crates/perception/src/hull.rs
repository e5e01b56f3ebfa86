//! 2-D convex hull (Andrew's monotone chain) and the study's corner rule.
//! Own code: it is 30 lines on the hot path, and pulling a geometry crate for
//! it would cost more build time than it saves.

/// Convex hull, counter-clockwise, without collinear points.
pub fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut out = Vec::new();
    convex_hull_with(points, &mut Vec::new(), &mut Vec::new(), &mut out);
    out
}

/// [`convex_hull`] sorting the points in `p` and building the chain in
/// `hull` (both reused), the hull put in `out`.
///
/// Points well inside the octagon of the extreme points (least and most
/// x, y, x + y and x − y) cannot be hull vertices and are left out before
/// the sort (Akl–Toussaint): a container front's hull is its rim, and the
/// sort of all its points was half of the container fit.
pub(crate) fn convex_hull_with(
    points: &[[f64; 2]],
    p: &mut Vec<[f64; 2]>,
    hull: &mut Vec<[f64; 2]>,
    out: &mut Vec<[f64; 2]>,
) {
    let finite = points
        .iter()
        .filter(|q| q[0].is_finite() && q[1].is_finite());
    p.clear();
    match octagon(finite.clone()) {
        Some(oct) => p.extend(finite.filter(|q| !oct.holds(q))),
        None => p.extend(finite),
    }
    monotone_chain(p, hull, out)
}

/// Andrew's monotone chain over `p` (sorted and deduplicated here), built
/// in `hull` and put in `out`.
fn monotone_chain(p: &mut Vec<[f64; 2]>, hull: &mut Vec<[f64; 2]>, out: &mut Vec<[f64; 2]>) {
    // Keys equal in both coordinates (total order) are equal points, so an
    // unstable sort gives the same sequence, faster.
    p.sort_unstable_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    out.clear();
    if p.len() < 3 {
        out.extend_from_slice(p);
        return;
    }
    hull.clear();
    for q in p.iter() {
        while hull.len() >= 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(*q);
    }
    // The upper hull must not pop into the lower one.
    let lower = hull.len() + 1;
    for q in p.iter().rev().skip(1) {
        while hull.len() >= lower && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(*q);
    }
    hull.pop();
    out.extend_from_slice(hull);
}

/// Twice the signed area of the triangle (o, a, b): positive for a left turn.
fn cross(o: &[f64; 2], a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// The convex polygon of a point set's extreme points in eight directions,
/// as the lines of its edges.
struct Octagon {
    /// Per edge (a → b, counter-clockwise): `(n, c)` with `n·q + c` =
    /// cross(a, b, q), positive inside; the first `len` of them.
    edges: [([f64; 2], f64); 8],
    len: usize,
    /// How far inside every edge a point must lie to be left out (in units
    /// of `cross`): far beyond rounding, so a point on or near the hull is
    /// always kept.
    margin: f64,
}

/// The octagon of `points`, None when it has fewer than three corners
/// (then nothing can be left out).
fn octagon<'a>(points: impl Iterator<Item = &'a [f64; 2]>) -> Option<Octagon> {
    // Directions at 45° steps, counter-clockwise from −y: the point
    // farthest along each, the first one found on ties.
    const DIRS: [[f64; 2]; 8] = [
        [0.0, -1.0],
        [1.0, -1.0],
        [1.0, 0.0],
        [1.0, 1.0],
        [0.0, 1.0],
        [-1.0, 1.0],
        [-1.0, 0.0],
        [-1.0, -1.0],
    ];
    let mut best = [([f64::NAN; 2], f64::NEG_INFINITY); 8];
    for q in points {
        for (b, d) in best.iter_mut().zip(DIRS) {
            let along = d[0] * q[0] + d[1] * q[1];
            if along > b.1 {
                *b = (*q, along);
            }
        }
    }
    if best[0].1 == f64::NEG_INFINITY {
        return None;
    }
    // The corners, runs of equal ones as one, and the last not equal to the first.
    let mut corners = [[0.0; 2]; 8];
    let mut n = 0;
    for &(q, _) in &best {
        if n == 0 || corners[n - 1] != q {
            corners[n] = q;
            n += 1;
        }
    }
    while n > 1 && corners[0] == corners[n - 1] {
        n -= 1;
    }
    if n < 3 {
        return None;
    }
    let span = (best[2].1 + best[6].1).max(best[0].1 + best[4].1);
    let mut edges = [([0.0; 2], 0.0); 8];
    for (k, e) in edges.iter_mut().enumerate().take(n) {
        let (a, b) = (corners[k], corners[(k + 1) % n]);
        let nrm = [a[1] - b[1], b[0] - a[0]];
        *e = (nrm, -(nrm[0] * a[0] + nrm[1] * a[1]));
    }
    Some(Octagon {
        edges,
        len: n,
        margin: 1e-9 * span * span,
    })
}

impl Octagon {
    /// Whether `q` lies well inside every edge.
    #[inline]
    fn holds(&self, q: &[f64; 2]) -> bool {
        self.edges[..self.len]
            .iter()
            .all(|(n, c)| n[0] * q[0] + n[1] * q[1] + c > self.margin)
    }
}

/// For each box corner, the hull vertex nearest to it (the study's corner estimate).
pub fn nearest_hull_corners(hull: &[[f64; 2]], box_corners: [[f64; 2]; 4]) -> [[f64; 2]; 4] {
    box_corners.map(|c| {
        hull.iter()
            .copied()
            .min_by(|a, b| {
                let da = (a[0] - c[0]).powi(2) + (a[1] - c[1]).powi(2);
                let db = (b[0] - c[0]).powi(2) + (b[1] - c[1]).powi(2);
                da.total_cmp(&db)
            })
            .unwrap_or(c)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn square_hull() {
        let pts = [
            [0.0, 0.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [0.5, 0.0],
        ];
        let h = convex_hull(&pts);
        assert_eq!(h.len(), 4);
        let c = nearest_hull_corners(&h, [[-0.1, 1.1], [1.1, 1.1], [1.1, -0.1], [-0.1, -0.1]]);
        assert_eq!(c, [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]);
    }

    /// The hull of every finite point, by the chain alone.
    fn full_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
        let mut p: Vec<[f64; 2]> = points
            .iter()
            .copied()
            .filter(|q| q[0].is_finite() && q[1].is_finite())
            .collect();
        let mut out = Vec::new();
        monotone_chain(&mut p, &mut Vec::new(), &mut out);
        out
    }

    /// A front-like point set: a turned rectangle of `cols` × `rows` points
    /// a pixel apart, each moved by up to `jitter` (in pixels), some missing.
    fn front(cols: usize, rows: usize, turn: f64, jitter: f64, seed: u64) -> Vec<[f64; 2]> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (s, c) = turn.sin_cos();
        let pitch = 0.002;
        (0..cols * rows)
            .filter_map(|i| {
                if rng.gen_bool(0.05) {
                    return None;
                }
                let (u, v) = ((i % cols) as f64, (i / cols) as f64);
                let (u, v) = (
                    u + jitter * rng.gen_range(-1.0..1.0),
                    v + jitter * rng.gen_range(-1.0..1.0),
                );
                Some([
                    0.3 + pitch * (c * u - s * v),
                    -0.1 + pitch * (s * u + c * v),
                ])
            })
            .collect()
    }

    proptest! {
        /// Leaving out the points inside the octagon changes nothing, bit
        /// for bit: on scattered points, on fronts (exact grids with many
        /// collinear rim points, and jittered ones, turned), with repeats
        /// and non-finite points.
        #[test]
        fn the_octagon_leaves_the_hull_as_it_is(
            scattered in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 0..200),
            cols in 1usize..90,
            rows in 1usize..60,
            turn in -0.3f64..0.3,
            jitter in prop_oneof![Just(0.0), 0.0f64..0.6],
            seed in any::<u64>(),
        ) {
            let mut sets: Vec<Vec<[f64; 2]>> = vec![
                scattered.iter().map(|&(a, b)| [a, b]).collect(),
                front(cols, rows, turn, jitter, seed),
                front(cols, rows, 0.0, 0.0, seed),
            ];
            let mut with_repeats = sets[1].clone();
            with_repeats.extend_from_within(..with_repeats.len() / 3);
            with_repeats.push([f64::NAN, 0.0]);
            with_repeats.push([0.0, f64::INFINITY]);
            sets.push(with_repeats);
            for pts in &sets {
                let want = full_hull(pts);
                let got = convex_hull(pts);
                prop_assert_eq!(
                    got.iter().map(|q| q.map(f64::to_bits)).collect::<Vec<_>>(),
                    want.iter().map(|q| q.map(f64::to_bits)).collect::<Vec<_>>()
                );
            }
        }

        #[test]
        fn every_point_is_inside_the_hull(pts in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0), 3..60)) {
            let pts: Vec<[f64; 2]> = pts.into_iter().map(|(a, b)| [a, b]).collect();
            let h = convex_hull(&pts);
            if h.len() >= 3 {
                for p in &pts {
                    for k in 0..h.len() {
                        let (a, b) = (h[k], h[(k + 1) % h.len()]);
                        let cr = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
                        prop_assert!(cr >= -1e-9);
                    }
                }
            }
        }
    }
}
