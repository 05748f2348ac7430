//! The one percentile rule of the crate: run timing in summary.json, the campaign's distributions,
//! the timing pictures and the benchmarks all use [`percentile`].

/// The `p`-th percentile (`p` in 0–100) of `sorted` (ascending), by the nearest-rank rule: the
/// smallest sample with at least `p` % of the sample at or below it, `sorted[⌈p/100 · n⌉ − 1]`; the
/// first sample for `p` = 0 (or below), the last for `p` = 100 (or above). There is no
/// interpolation: the result is always one of the samples, so a percentile of whole microseconds
/// is a whole number of microseconds and a median of an odd count is its middle sample. `None` for
/// an empty sample.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    let n = sorted.len();
    if n == 0 {
        return None;
    }
    let k = ((p / 100.0) * n as f64).ceil() as usize;
    Some(sorted[k.clamp(1, n) - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_sample_has_no_percentile() {
        assert_eq!(percentile(&[], 0.0), None);
        assert_eq!(percentile(&[], 50.0), None);
        assert_eq!(percentile(&[], 100.0), None);
    }

    #[test]
    fn one_sample_is_every_percentile() {
        for p in [0.0, 1.0, 50.0, 99.9, 100.0] {
            assert_eq!(percentile(&[7.5], p), Some(7.5), "p = {p}");
        }
    }

    #[test]
    fn p0_is_the_least_and_p100_the_greatest() {
        let v = [-3.0, 1.0, 2.0, 2.0, 9.0];
        assert_eq!(percentile(&v, 0.0), Some(-3.0));
        assert_eq!(percentile(&v, 100.0), Some(9.0));
        // out of range: clamped to the ends
        assert_eq!(percentile(&v, -5.0), Some(-3.0));
        assert_eq!(percentile(&v, 150.0), Some(9.0));
    }

    #[test]
    fn the_rank_is_rounded_up_not_interpolated() {
        let v = [10.0, 20.0, 30.0, 40.0];
        // rank ⌈p/100 · 4⌉: 25 % is the first sample exactly, anything above it the second
        assert_eq!(percentile(&v, 25.0), Some(10.0));
        assert_eq!(percentile(&v, 25.1), Some(20.0));
        // an even count's median is the lower middle sample, not the mean of the two
        assert_eq!(percentile(&v, 50.0), Some(20.0));
        assert_eq!(percentile(&v, 75.0), Some(30.0));
        assert_eq!(percentile(&v, 75.1), Some(40.0));
        // an odd count's median is the middle sample
        assert_eq!(percentile(&[1.0, 2.0, 3.0], 50.0), Some(2.0));
        let h: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&h, 1.0), Some(1.0));
        assert_eq!(percentile(&h, 95.0), Some(95.0));
        assert_eq!(percentile(&h, 99.0), Some(99.0));
        assert_eq!(percentile(&h, 99.9), Some(100.0));
    }

    #[test]
    fn percentiles_are_samples_and_grow_with_p() {
        // a fixed pseudo-random sample of 1 000 values with repeats
        let mut x = 12345u64;
        let mut v: Vec<f64> = (0..1000)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((x >> 33) % 500) as f64 / 8.0
            })
            .collect();
        v.sort_by(f64::total_cmp);
        let mut last = f64::NEG_INFINITY;
        for i in 0..=1000 {
            let p = i as f64 / 10.0;
            let q = percentile(&v, p).unwrap();
            assert!(v.contains(&q), "p = {p}: {q} is not a sample");
            assert!(q >= last, "p = {p}: {q} < {last}");
            // at least p % of the sample is at or below it, and less than p % strictly below it
            let at_or_below = v.iter().filter(|x| **x <= q).count() as f64;
            let below = v.iter().filter(|x| **x < q).count() as f64;
            assert!(at_or_below >= p / 100.0 * 1000.0, "p = {p}");
            assert!(below < (p / 100.0 * 1000.0).max(1.0), "p = {p}");
            last = q;
        }
    }
}
