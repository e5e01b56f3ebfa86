//! Point-to-point path planning on the floor: A* on a 10 cm grid around the
//! site's footprints inflated by the robot's radius, then line-of-sight
//! shortcutting so the base drives straight segments.

use crate::site::Footprint;

/// A planner over the site's static footprints.
pub struct Planner {
    cell: f64,
    nx: usize,
    ny: usize,
    blocked: Vec<bool>,
}

impl Planner {
    /// Grid over the floor with cells closer than `radius` to a footprint blocked.
    pub fn new(floor: [f64; 2], footprints: &[Footprint], radius: f64) -> Self {
        let cell = 0.1;
        let nx = (floor[0] / cell).ceil() as usize + 1;
        let ny = (floor[1] / cell).ceil() as usize + 1;
        let mut blocked = vec![false; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (i as f64 * cell, j as f64 * cell);
                blocked[j * nx + i] = footprints.iter().any(|f| f.distance(x, y) < radius);
            }
        }
        Self {
            cell,
            nx,
            ny,
            blocked,
        }
    }

    fn idx(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let (i, j) = ((x / self.cell).round(), (y / self.cell).round());
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then_some((i as usize, j as usize))
    }

    fn free(&self, i: usize, j: usize) -> bool {
        !self.blocked[j * self.nx + i]
    }

    fn line_free(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let n = (((b[0] - a[0]).hypot(b[1] - a[1])) / (self.cell / 2.0)).ceil() as usize + 1;
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            self.idx(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
                .is_some_and(|(i, j)| self.free(i, j))
        })
    }

    /// Way points from `a` to `b` (both included), or `None` when no path exists.
    /// A start or goal inside an inflated footprint is allowed (the robot
    /// stands close to racks): the search starts from the nearest free cell.
    pub fn plan(&self, a: [f64; 2], b: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        if self.line_free(a, b) {
            return Some(vec![a, b]);
        }
        let nearest_free = |p: [f64; 2]| -> Option<(usize, usize)> {
            let (i0, j0) = self.idx(p[0], p[1])?;
            (0..15i64).find_map(|r| {
                let mut best: Option<((usize, usize), i64)> = None;
                for dj in -r..=r {
                    for di in -r..=r {
                        let (i, j) = (i0 as i64 + di, j0 as i64 + dj);
                        if i < 0 || j < 0 || i as usize >= self.nx || j as usize >= self.ny {
                            continue;
                        }
                        if self.free(i as usize, j as usize)
                            && best.is_none_or(|b| di * di + dj * dj < b.1)
                        {
                            best = Some(((i as usize, j as usize), di * di + dj * dj));
                        }
                    }
                }
                best.map(|b| b.0)
            })
        };
        let s = nearest_free(a)?;
        let g = nearest_free(b)?;
        let n = self.nx * self.ny;
        let mut cost = vec![f64::INFINITY; n];
        let mut from = vec![usize::MAX; n];
        let mut open = std::collections::BinaryHeap::new();
        let key = |i: usize, j: usize| j * self.nx + i;
        let hdist =
            |i: usize, j: usize| ((i as f64 - g.0 as f64).hypot(j as f64 - g.1 as f64)) * self.cell;
        cost[key(s.0, s.1)] = 0.0;
        // Max-heap on negated f-score, as ordered integers (micrometres).
        open.push((-(hdist(s.0, s.1) * 1e6) as i64, s.0, s.1));
        while let Some((_, i, j)) = open.pop() {
            if (i, j) == g {
                break;
            }
            let c = cost[key(i, j)];
            for (di, dj) in [
                (-1i64, 0i64),
                (1, 0),
                (0, -1),
                (0, 1),
                (-1, -1),
                (-1, 1),
                (1, -1),
                (1, 1),
            ] {
                let (ni, nj) = (i as i64 + di, j as i64 + dj);
                if ni < 0 || nj < 0 || ni as usize >= self.nx || nj as usize >= self.ny {
                    continue;
                }
                let (ni, nj) = (ni as usize, nj as usize);
                if !self.free(ni, nj) {
                    continue;
                }
                let nc = c + ((di * di + dj * dj) as f64).sqrt() * self.cell;
                if nc < cost[key(ni, nj)] {
                    cost[key(ni, nj)] = nc;
                    from[key(ni, nj)] = key(i, j);
                    open.push((-((nc + hdist(ni, nj)) * 1e6) as i64, ni, nj));
                }
            }
        }
        if from[key(g.0, g.1)] == usize::MAX && s != g {
            return None;
        }
        let mut cells = vec![key(g.0, g.1)];
        while *cells.last().expect("non-empty") != key(s.0, s.1) {
            let prev = from[*cells.last().expect("non-empty")];
            if prev == usize::MAX {
                return None;
            }
            cells.push(prev);
        }
        cells.reverse();
        let mut pts: Vec<[f64; 2]> = vec![a];
        pts.extend(cells.iter().map(|k| {
            [
                (k % self.nx) as f64 * self.cell,
                (k / self.nx) as f64 * self.cell,
            ]
        }));
        pts.push(b);
        // Shortcut: from each kept point, jump to the farthest visible one.
        let mut out = vec![pts[0]];
        let mut k = 0;
        while k + 1 < pts.len() {
            let mut next = k + 1;
            for m in (k + 1..pts.len()).rev() {
                if self.line_free(pts[k], pts[m]) || m == k + 1 {
                    next = m;
                    break;
                }
            }
            out.push(pts[next]);
            k = next;
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_around_a_box() {
        let f = vec![Footprint {
            center: [5.0, 5.0],
            yaw: 0.0,
            half: [1.0, 3.0],
            what: "rack".into(),
        }];
        let p = Planner::new([10.0, 10.0], &f, 0.5);
        let path = p.plan([2.0, 5.0], [8.0, 5.0]).unwrap();
        assert!(path.len() >= 3, "{path:?}");
        for w in path.windows(2) {
            assert!(p.line_free(w[0], w[1]) || w[0] == path[0] || w[1] == *path.last().unwrap());
        }
        let straight = p.plan([2.0, 1.0], [8.0, 1.0]).unwrap();
        assert_eq!(straight.len(), 2);
    }
}
