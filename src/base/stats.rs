//! The one distribution summary the reports and benchmarks use.

use serde::Serialize;

/// Distribution of a measured quantity: count, median, 90th percentile and mean of its finite
/// values (nearest-rank, `round((n − 1) q)`; NaN when there are none).
#[derive(Debug, Clone, Serialize)]
pub struct ErrorStats {
    /// Samples.
    pub n: usize,
    /// Median.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Mean.
    pub mean: f64,
}

/// The [`ErrorStats`] of `v` (non-finite values dropped).
pub fn stats(mut v: Vec<f64>) -> ErrorStats {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    let q = |p: f64| if v.is_empty() { f64::NAN } else { v[((v.len() - 1) as f64 * p).round() as usize] };
    ErrorStats { n: v.len(), median: q(0.5), p90: q(0.9), mean: v.iter().sum::<f64>() / v.len().max(1) as f64 }
}
