//! A vertical front of known width from depth points near where a map puts
//! it: how the robot finds the trolley when its marker cannot be read (a
//! sticker over a corner, a shadow edge across a worn marker). The front
//! panel, its top board's edge and the corner posts stand in one vertical
//! plane, in a height band clear of the floor, the bottom shelf and what
//! stands on top; seen from in front, that band is a line on the floor plan.
//!
//! Works on points in a gravity-aligned frame (z up, heights from the
//! floor), merged from several frames and cameras: a stereo camera's holes
//! fall elsewhere in each frame, so the merged points fill the front.
//! RANSAC of a floor-plan line within a turn of the prior's direction, a
//! least-squares refit, then the widest run of points along it gives the
//! front's ends; the middle of the ends is the middle of the front, which a
//! symmetric front has wherever its exact outline lies.

use kitpick_geometry::Vec3;
use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Where the map puts the front, and what it is.
#[derive(Debug, Clone, Copy)]
pub struct FrontPrior {
    /// A point on the front at its middle (z ignored).
    pub center: Vec3,
    /// Its horizontal normal, out of the front (towards the robot).
    pub normal: Vec3,
    /// Its width, metres.
    pub width: f64,
    /// The heights (lowest, highest) the front covers with nothing else in
    /// its plane, metres above the floor.
    pub band: (f64, f64),
    /// How far the front may stand from the prior, along and across it, metres.
    pub slack: f64,
    /// How far it may be turned from the prior, radians.
    pub max_turn: f64,
    /// Distance from the line that still counts as on the front, metres
    /// (the depth noise: a stereo camera's at the range looked from).
    pub tolerance: f64,
    /// How far the measured width may differ from `width`, metres.
    pub width_tolerance: f64,
}

/// A front found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrontFit {
    /// The middle of the front, on it (z from the prior).
    pub center: Vec3,
    /// Horizontal unit normal, out of the front.
    pub normal: Vec3,
    /// Width between its ends, metres.
    pub width: f64,
    /// Points on it.
    pub points: usize,
    /// RMS distance of those points from it, metres.
    pub rms: f64,
}

/// Why no front was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrontError {
    /// Too few points where the front should be.
    #[error("{found} depth points where the front should be (at least {needed} needed)")]
    TooFewPoints {
        /// Points in the search window.
        found: usize,
        /// Fewest the search needs.
        needed: usize,
    },
    /// No line through enough of them within the allowed turn.
    #[error("no vertical front within {max_turn_deg:.0}° of the expected direction")]
    NoFront {
        /// The allowed turn, degrees.
        max_turn_deg: f64,
    },
    /// A front, but not as wide as the expected one (partly hidden, or
    /// something else).
    #[error("a front {measured_mm:.0} mm wide where one {expected_mm:.0} mm wide was expected")]
    WrongWidth {
        /// Measured width, millimetres.
        measured_mm: f64,
        /// Expected width, millimetres.
        expected_mm: f64,
    },
}

/// Fewest points in the search window.
const MIN_POINTS: usize = 200;
/// Gap along the front that ends it (holes smaller than this are bridged), metres.
const MAX_GAP: f64 = 0.04;
/// RANSAC draws; with the front holding most of the window's points a
/// good pair comes within the first few dozen.
const DRAWS: usize = 200;

/// Finds the front near `prior` among `points` (gravity-aligned frame,
/// floor at z = 0). `seed` fixes the RANSAC draws.
pub fn fit_vertical_front(
    points: &[Vec3],
    prior: &FrontPrior,
    seed: u64,
) -> Result<FrontFit, FrontError> {
    let n0 = Vector2::new(prior.normal.x, prior.normal.y).normalize();
    let t0 = Vector2::new(-n0.y, n0.x);
    let c0 = Vector2::new(prior.center.x, prior.center.y);
    let half_reach = prior.width / 2.0 + prior.slack;
    let window: Vec<Vector2<f64>> = points
        .iter()
        .filter(|p| p.z >= prior.band.0 && p.z <= prior.band.1 && p.iter().all(|v| v.is_finite()))
        .map(|p| Vector2::new(p.x, p.y))
        .filter(|q| {
            let d = q - c0;
            d.dot(&t0).abs() <= half_reach && d.dot(&n0).abs() <= prior.slack
        })
        .collect();
    if window.len() < MIN_POINTS {
        return Err(FrontError::TooFewPoints {
            found: window.len(),
            needed: MIN_POINTS,
        });
    }
    let cos_turn = prior.max_turn.cos();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<(usize, Vector2<f64>, Vector2<f64>)> = None;
    for _ in 0..DRAWS {
        let a = window[rng.gen_range(0..window.len())];
        let b = window[rng.gen_range(0..window.len())];
        let d = b - a;
        // Too short a pair gives a poor direction.
        if d.norm() < 0.1 || (d.dot(&t0) / d.norm()).abs() < cos_turn {
            continue;
        }
        let t = d.normalize();
        let nrm = Vector2::new(-t.y, t.x);
        // Counted in blocks, given up once the points left cannot lift the
        // count above the best one's (only a higher count wins): most
        // draws are not the front, and the window holds tens of thousands
        // of points from several frames.
        let need = best.as_ref().map_or(0, |b| b.0 + 1);
        let mut count = 0;
        let mut left = window.len();
        for block in window.chunks(1024) {
            if count + left < need {
                break;
            }
            count += block
                .iter()
                .filter(|q| (*q - a).dot(&nrm).abs() <= prior.tolerance)
                .count();
            left -= block.len();
        }
        if left == 0 && best.as_ref().is_none_or(|b| count > b.0) {
            best = Some((count, a, nrm));
        }
    }
    let no_front = || FrontError::NoFront {
        max_turn_deg: prior.max_turn.to_degrees(),
    };
    let (_, mut origin, mut nrm) = best.ok_or_else(no_front)?;
    // Least squares on the inliers, twice (the second with the refit line's inliers).
    let mut on: Vec<Vector2<f64>> = Vec::new();
    for _ in 0..2 {
        on = window
            .iter()
            .copied()
            .filter(|q| (q - origin).dot(&nrm).abs() <= prior.tolerance)
            .collect();
        if on.len() < MIN_POINTS / 2 {
            return Err(no_front());
        }
        let mean = on.iter().sum::<Vector2<f64>>() / on.len() as f64;
        let cov = on
            .iter()
            .map(|q| (q - mean) * (q - mean).transpose())
            .sum::<Matrix2<f64>>();
        let eig = cov.symmetric_eigen();
        // The normal is the direction of least spread.
        let k = if eig.eigenvalues[0] <= eig.eigenvalues[1] {
            0
        } else {
            1
        };
        let e = eig.eigenvectors.column(k).into_owned();
        nrm = if e.dot(&n0) >= 0.0 { e } else { -e };
        origin = mean;
    }
    let tangent = Vector2::new(-nrm.y, nrm.x);
    if tangent.dot(&t0).abs() < cos_turn {
        return Err(no_front());
    }
    // The front's extent: the run along it with the most points, holes
    // up to MAX_GAP bridged; a few points trimmed at each end against
    // strays.
    let mut s: Vec<f64> = on.iter().map(|q| (q - c0).dot(&tangent)).collect();
    // Equal values under `total_cmp` are the same bits: an unstable sort
    // gives the same list, faster.
    s.sort_unstable_by(f64::total_cmp);
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut start = 0;
    for i in 1..=s.len() {
        if i == s.len() || s[i] - s[i - 1] > MAX_GAP {
            runs.push((start, i));
            start = i;
        }
    }
    let (a, b) = runs
        .into_iter()
        .max_by_key(|(a, b)| b - a)
        .expect("at least one run");
    let run = &s[a..b];
    let trim = (run.len() / 500).max(2).min(run.len() / 4);
    let (lo, hi) = (run[trim], run[run.len() - 1 - trim]);
    let width = hi - lo;
    if (width - prior.width).abs() > prior.width_tolerance {
        return Err(FrontError::WrongWidth {
            measured_mm: width * 1000.0,
            expected_mm: prior.width * 1000.0,
        });
    }
    // The middle of the ends, on the fitted line.
    let mid_s = (lo + hi) / 2.0;
    let foot = c0 + tangent * mid_s;
    let center2 = foot - nrm * (foot - origin).dot(&nrm);
    let rms = (on
        .iter()
        .map(|q| (q - origin).dot(&nrm).powi(2))
        .sum::<f64>()
        / on.len() as f64)
        .sqrt();
    Ok(FrontFit {
        center: Vec3::new(center2.x, center2.y, prior.center.z),
        normal: Vec3::new(nrm.x, nrm.y, 0.0),
        width,
        points: on.len(),
        rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    /// A 0.9 m front at (cx, cy) turned by `yaw` (normal along -y turned),
    /// sampled on a 5 mm grid from 0.2 to 0.5 m high with `sigma` of depth
    /// noise and the points of `hole` dropped; a post 0.4 m behind it and a
    /// floor patch in front.
    fn scene(cx: f64, cy: f64, yaw: f64, sigma: f64, hole: impl Fn(f64, f64) -> bool) -> Vec<Vec3> {
        let (c, s) = (yaw.cos(), yaw.sin());
        let t = Vec3::new(c, s, 0.0);
        let n = Vec3::new(s, -c, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, sigma.max(1e-12)).unwrap();
        let mut out = Vec::new();
        for i in 0..=180 {
            for j in 0..=60 {
                let (x, z) = (-0.45 + i as f64 * 0.005, 0.2 + j as f64 * 0.005);
                if hole(x, z) {
                    continue;
                }
                let e = noise.sample(&mut rng);
                out.push(Vec3::new(cx, cy, 0.0) + t * x + n * e + Vec3::new(0.0, 0.0, z));
            }
        }
        for j in 0..60 {
            out.push(
                Vec3::new(cx, cy, 0.0) - n * 0.4 + Vec3::new(0.0, 0.0, 0.2 + j as f64 * 0.005),
            );
        }
        for i in 0..50 {
            out.push(Vec3::new(cx, cy, 0.0) + n * 0.3 + t * (i as f64 * 0.01 - 0.25));
        }
        out
    }

    fn prior() -> FrontPrior {
        FrontPrior {
            center: Vec3::new(1.0, 2.0, 0.35),
            normal: Vec3::new(0.0, -1.0, 0.0),
            width: 0.9,
            band: (0.22, 0.48),
            slack: 0.3,
            max_turn: 15f64.to_radians(),
            tolerance: 0.03,
            width_tolerance: 0.05,
        }
    }

    #[test]
    fn finds_a_shifted_turned_noisy_front_with_holes() {
        let yaw = 4f64.to_radians();
        let pts = scene(1.07, 2.12, yaw, 0.008, |x, z| {
            // Blobs of holes as a stereo matcher leaves on plain surfaces.
            ((x * 23.0).sin() * (z * 31.0).cos()) > 0.6
        });
        let f = fit_vertical_front(&pts, &prior(), 1).unwrap();
        assert!((f.center.x - 1.07).abs() < 0.005, "{f:?}");
        assert!((f.center.y - 2.12).abs() < 0.005, "{f:?}");
        let turned = (f.normal.x.atan2(-f.normal.y) - yaw).abs();
        assert!(turned < 0.5f64.to_radians(), "{turned}");
        assert!((f.width - 0.9).abs() < 0.01, "{}", f.width);
        assert_eq!(f.center.z, 0.35);
    }

    #[test]
    fn half_a_front_is_not_taken_for_a_front() {
        // A person stands before its left half.
        let pts = scene(1.0, 2.0, 0.0, 0.004, |x, _| x < 0.0);
        assert!(matches!(
            fit_vertical_front(&pts, &prior(), 1),
            Err(FrontError::WrongWidth { .. })
        ));
    }

    #[test]
    fn nothing_there_and_a_wall_turned_away_are_refused() {
        assert!(matches!(
            fit_vertical_front(&[], &prior(), 1),
            Err(FrontError::TooFewPoints { found: 0, .. })
        ));
        // Turned by 40°: not the front the map has there.
        let pts = scene(1.0, 2.0, 40f64.to_radians(), 0.004, |_, _| false);
        assert!(fit_vertical_front(&pts, &prior(), 1).is_err());
    }

    #[test]
    fn the_same_seed_gives_the_same_front() {
        let pts = scene(0.95, 2.05, -0.03, 0.01, |_, _| false);
        assert_eq!(
            fit_vertical_front(&pts, &prior(), 9),
            fit_vertical_front(&pts, &prior(), 9)
        );
    }
}
