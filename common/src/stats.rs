//! Order statistics of measured samples (timings, latencies, counts): the one
//! percentile definition every summary and report uses.
//!
//! # Definition (nearest rank)
//! The p-th percentile (0 ≤ p ≤ 100) of n ≥ 1 samples sorted ascending,
//! v₁ ≤ … ≤ vₙ, is v_r with the 1-based rank r = max(1, ⌈p·n/100⌉): the smallest
//! sample such that at least p % of the samples are ≤ it. So every percentile is
//! one of the samples, p = 0 is the minimum and p = 100 the maximum. (p·n is
//! computed in f64, exact for integer p and any realistic n.)
//!
//! # Empty input, bad p, NaN
//! * No samples, or p outside [0, 100] (or NaN): `None`, never a made-up number.
//! * NaN is not a sample: [`sort_samples`], [`sorted`] and [`Percentiles::of`] drop
//!   NaNs before ranking (a record with a missing value parses as NaN). ±∞ are
//!   ordinary samples and rank at the ends.
//!
//! Only reports and summaries use these numbers; no control decision depends on them.

use serde::Serialize;

/// The 1-based nearest rank of the p-th percentile among `n` samples; `None` if
/// `n = 0` or p is outside [0, 100].
pub fn rank(n: usize, p: f64) -> Option<usize> {
    if n == 0 || !(0.0..=100.0).contains(&p) {
        return None;
    }
    let r = (p * n as f64 / 100.0).ceil() as usize;
    Some(r.clamp(1, n))
}

/// The p-th percentile (nearest rank, see the module docs) of `sorted`, which must be
/// sorted ascending; `None` if it is empty or p is outside [0, 100].
pub fn percentile<T: Copy>(sorted: &[T], p: f64) -> Option<T> {
    rank(sorted.len(), p).map(|r| sorted[r - 1])
}

/// Drops the NaNs of `v` and sorts the rest ascending (by [`f64::total_cmp`]), ready
/// for [`percentile`].
pub fn sort_samples(v: &mut Vec<f64>) {
    v.retain(|x| !x.is_nan());
    v.sort_by(f64::total_cmp);
}

/// A sorted copy of the non-NaN samples of `v` (see [`sort_samples`]).
pub fn sorted(v: &[f64]) -> Vec<f64> {
    let mut s = v.to_vec();
    sort_samples(&mut s);
    s
}

/// The usual summary of a sample set: count, p50 / p90 / p99 and maximum.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Percentiles {
    /// Number of samples (NaNs excluded).
    pub n: usize,
    /// Median (p50, nearest rank: the lower median for even n).
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

impl Percentiles {
    /// The percentiles of the non-NaN samples of `v`; `None` if there are none.
    pub fn of(v: &[f64]) -> Option<Self> {
        Self::of_sorted(&sorted(v))
    }

    /// The percentiles of samples already sorted ascending without NaNs; `None` if empty.
    pub fn of_sorted(sorted: &[f64]) -> Option<Self> {
        Some(Percentiles {
            n: sorted.len(),
            p50: percentile(sorted, 50.0)?,
            p90: percentile(sorted, 90.0)?,
            p99: percentile(sorted, 99.0)?,
            max: percentile(sorted, 100.0)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_by_hand() {
        // n = 10: p50 → ⌈5⌉ = 5, p90 → 9, p99 → ⌈9.9⌉ = 10, p0 → 1, p100 → 10.
        assert_eq!(rank(10, 50.0), Some(5));
        assert_eq!(rank(10, 90.0), Some(9));
        assert_eq!(rank(10, 99.0), Some(10));
        assert_eq!(rank(10, 0.0), Some(1));
        assert_eq!(rank(10, 100.0), Some(10));
        // n = 100: p99 → 99 exactly (no rounding up to 100), p99.9 → ⌈99.9⌉ = 100.
        assert_eq!(rank(100, 99.0), Some(99));
        assert_eq!(rank(100, 99.9), Some(100));
        // n = 1000: p99.9 → 999.
        assert_eq!(rank(1000, 99.9), Some(999));
        // n = 3: p50 → ⌈1.5⌉ = 2 (the median), p34 → ⌈1.02⌉ = 2, p33 → ⌈0.99⌉ = 1.
        assert_eq!(rank(3, 50.0), Some(2));
        assert_eq!(rank(3, 34.0), Some(2));
        assert_eq!(rank(3, 33.0), Some(1));
    }

    #[test]
    fn out_of_range_p_and_empty_input_are_none() {
        assert_eq!(rank(0, 50.0), None);
        assert_eq!(rank(5, -0.1), None);
        assert_eq!(rank(5, 100.1), None);
        assert_eq!(rank(5, f64::NAN), None);
        assert_eq!(percentile::<f64>(&[], 50.0), None);
        assert_eq!(percentile(&[1u64, 2], 101.0), None);
        assert_eq!(Percentiles::of(&[]), None);
        assert_eq!(Percentiles::of(&[f64::NAN, f64::NAN]), None);
    }

    #[test]
    fn one_sample_is_every_percentile() {
        for p in [0.0, 1.0, 50.0, 99.9, 100.0] {
            assert_eq!(percentile(&[7.5], p), Some(7.5));
        }
        let s = Percentiles::of(&[7.5]).unwrap();
        assert_eq!((s.n, s.p50, s.p90, s.p99, s.max), (1, 7.5, 7.5, 7.5, 7.5));
    }

    #[test]
    fn hundred_samples_unsorted() {
        // 100, 99, …, 1: sorted 1..=100, so the p-th percentile is p itself.
        let v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let s = Percentiles::of(&v).unwrap();
        assert_eq!(
            (s.n, s.p50, s.p90, s.p99, s.max),
            (100, 50.0, 90.0, 99.0, 100.0)
        );
        let sv = sorted(&v);
        assert_eq!(percentile(&sv, 0.0), Some(1.0));
        assert_eq!(percentile(&sv, 0.5), Some(1.0));
        assert_eq!(percentile(&sv, 1.0), Some(1.0));
        assert_eq!(percentile(&sv, 1.5), Some(2.0));
    }

    #[test]
    fn ties() {
        // [1, 2, 2, 2, 9]: p20 → rank 1 = 1; p21 … p80 → ranks 2–4 = 2; p81 → rank 5 = 9.
        let v = [2.0, 9.0, 2.0, 1.0, 2.0];
        let s = sorted(&v);
        assert_eq!(s, [1.0, 2.0, 2.0, 2.0, 9.0]);
        assert_eq!(percentile(&s, 20.0), Some(1.0));
        assert_eq!(percentile(&s, 21.0), Some(2.0));
        assert_eq!(percentile(&s, 80.0), Some(2.0));
        assert_eq!(percentile(&s, 81.0), Some(9.0));
        let p = Percentiles::of(&v).unwrap();
        assert_eq!((p.p50, p.p90, p.p99, p.max), (2.0, 9.0, 9.0, 9.0));
        // All equal.
        let p = Percentiles::of(&[3.0; 4]).unwrap();
        assert_eq!((p.n, p.p50, p.max), (4, 3.0, 3.0));
    }

    #[test]
    fn even_count_median_is_the_lower_one() {
        let p = Percentiles::of(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((p.p50, p.p90, p.max), (2.0, 4.0, 4.0));
    }

    #[test]
    fn nan_is_dropped_and_infinities_rank_at_the_ends() {
        let v = [
            f64::NAN,
            3.0,
            f64::INFINITY,
            -f64::NAN,
            1.0,
            f64::NEG_INFINITY,
        ];
        let s = sorted(&v);
        assert_eq!(s, [f64::NEG_INFINITY, 1.0, 3.0, f64::INFINITY]);
        let p = Percentiles::of(&v).unwrap();
        assert_eq!((p.n, p.p50, p.max), (4, 1.0, f64::INFINITY));
        assert_eq!(percentile(&s, 0.0), Some(f64::NEG_INFINITY));
    }

    #[test]
    fn integer_samples() {
        let v = [5u32, 1, 4, 2, 3];
        let mut s = v.to_vec();
        s.sort_unstable();
        assert_eq!(percentile(&s, 50.0), Some(3));
        assert_eq!(percentile(&s, 90.0), Some(5));
        assert_eq!(percentile(&s, 0.0), Some(1));
    }

    #[test]
    fn serialises_with_its_field_names() {
        let p = Percentiles::of(&[1.0, 2.0]).unwrap();
        let j = serde_json::to_value(p).unwrap();
        assert_eq!(j["n"], 2);
        assert_eq!(j["p50"], 1.0);
        assert_eq!(j["p90"], 2.0);
        assert_eq!(j["p99"], 2.0);
        assert_eq!(j["max"], 2.0);
    }
}
