//! Order statistics and process measurements shared by every benchmark and report.

/// Nearest-rank percentile: the smallest value with at least `p`% of the values at or below it
/// (rank `ceil(p/100 · n)`, at least 1). Always one of the inputs, so no interpolation artefacts.
///
/// `None` for no values, `p` outside [0, 100] (or NaN), or any NaN value (there is no order).
pub fn percentile(values: &[f64], p: f64) -> Option<f64> {
    if values.is_empty() || !(0.0..=100.0).contains(&p) || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let rank = ((p / 100.0) * n as f64).ceil() as usize;
    let rank = rank.clamp(1, n);
    Some(sorted[rank - 1])
}

/// Nearest-rank median (`percentile(values, 50)`): for an even count it is the lower middle
/// value, not the mean of the two middles.
pub fn median(values: &[f64]) -> Option<f64> {
    percentile(values, 50.0)
}

/// Median and 99th percentile (nearest rank) of `values`; zeros when there are none.
pub fn median_p99(values: &[f64]) -> (f64, f64) {
    (
        median(values).unwrap_or(0.0),
        percentile(values, 99.0).unwrap_or(0.0),
    )
}

/// Peak resident set size of this process in bytes (Linux `VmHWM`), if available.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Peak RSS as "12.3 MiB", or "n/a" where the platform does not report it.
pub fn peak_rss_text() -> String {
    peak_rss_bytes()
        .map(|b| format!("{:.1} MiB", b as f64 / 1048576.0))
        .unwrap_or_else(|| "n/a".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_nearest_rank() {
        let v = [15.0, 20.0, 35.0, 40.0, 50.0];
        assert_eq!(percentile(&v, 0.0), Some(15.0));
        assert_eq!(percentile(&v, 5.0), Some(15.0));
        assert_eq!(percentile(&v, 30.0), Some(20.0));
        assert_eq!(percentile(&v, 40.0), Some(20.0));
        assert_eq!(percentile(&v, 50.0), Some(35.0));
        assert_eq!(percentile(&v, 100.0), Some(50.0));
        // Order of the input does not matter.
        assert_eq!(median(&[50.0, 15.0, 40.0, 20.0, 35.0]), Some(35.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.0));
        assert_eq!(median(&[]), None);
        assert_eq!(percentile(&v, 101.0), None);
        assert_eq!(percentile(&v, -1.0), None);
        assert_eq!(percentile(&v, f64::NAN), None);
        assert_eq!(percentile(&[1.0, f64::NAN], 50.0), None);
        assert_eq!(median_p99(&[]), (0.0, 0.0));
        assert_eq!(median_p99(&[3.0, 1.0, 2.0]), (2.0, 3.0));
    }
}
