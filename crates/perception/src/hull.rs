//! 2-D convex hull (Andrew's monotone chain) and the study's corner rule.
//! Own code: it is 30 lines on the hot path, and pulling a geometry crate for
//! it would cost more build time than it saves.

/// Convex hull, counter-clockwise, without collinear points.
pub fn convex_hull(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    convex_hull_with(points, &mut Vec::new(), &mut Vec::new())
}

/// [`convex_hull`] sorting the points in `p` and building the chain in
/// `hull` (both reused), returning a list of the hull's own length.
pub(crate) fn convex_hull_with(
    points: &[[f64; 2]],
    p: &mut Vec<[f64; 2]>,
    hull: &mut Vec<[f64; 2]>,
) -> Vec<[f64; 2]> {
    p.clear();
    p.extend(
        points
            .iter()
            .copied()
            .filter(|q| q[0].is_finite() && q[1].is_finite()),
    );
    // Keys equal in both coordinates (total order) are equal points, so an
    // unstable sort gives the same sequence, faster.
    p.sort_unstable_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p.clone();
    }
    let cross = |o: &[f64; 2], a: &[f64; 2], b: &[f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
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
    hull.to_vec()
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

    proptest! {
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
