//! The small formatters the report and the paired rounds share (a leaf:
//! it imports neither): a histogram's quantile in µs and a target's verdict.

use hdrhistogram::Histogram;

/// The `q` quantile of a histogram of ns, in µs (NaN when empty).
pub(crate) fn us(h: &Histogram<u64>, q: f64) -> f64 {
    if h.is_empty() {
        return f64::NAN;
    }
    h.value_at_quantile(q) as f64 / 1e3
}

/// The verdict word of a target.
pub(crate) fn pass(b: bool) -> &'static str {
    if b {
        "met"
    } else {
        "NOT met"
    }
}
