//! Interval estimates and summaries used by the evaluation tables.

/// Wilson score interval (95 %) of `k` successes in `n` trials; `[0, 1]`
/// when there are no trials. Chosen over the normal approximation because
/// success rates here sit near 1, where that one leaves [0, 1].
pub fn wilson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let c = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let h = z / (1.0 + z * z / n) * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    [(c - h).max(0.0), (c + h).min(1.0)]
}

/// Mean and 95th percentile (nearest rank) of `v`; NaN for an empty slice.
pub fn mean_p95(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let p95 = s[((s.len() as f64 * 0.95).ceil() as usize).clamp(1, s.len()) - 1];
    (s.iter().sum::<f64>() / s.len() as f64, p95)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn wilson_matches_a_textbook_value() {
        // 96.66 % of 30 (29/30): Wilson 95 % interval 0.833–0.994.
        let [lo, hi] = wilson(29, 30);
        assert!(
            (lo - 0.8333).abs() < 1e-3 && (hi - 0.9941).abs() < 1e-3,
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 0), [0.0, 1.0]);
        // 116 of 120 containers: 96.7 %, interval about 91.7–98.7 %.
        let [lo, hi] = wilson(116, 120);
        assert!(
            (lo - 0.9174).abs() < 1e-3 && (hi - 0.9869).abs() < 1e-3,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson(10, 10);
        assert!((hi - 1.0).abs() < 1e-12 && lo > 0.72 && lo < 0.73, "{lo}");
    }

    #[test]
    fn p95_is_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(mean_p95(&v), (50.5, 95.0));
        assert!(mean_p95(&[]).0.is_nan());
    }

    proptest! {
        #[test]
        fn wilson_contains_the_rate(n in 1usize..5000, f in 0.0f64..=1.0) {
            let k = ((n as f64) * f).floor() as usize;
            let [lo, hi] = wilson(k, n);
            let p = k as f64 / n as f64;
            prop_assert!(0.0 <= lo && lo <= p + 1e-12 && p <= hi + 1e-12 && hi <= 1.0);
        }
    }
}
