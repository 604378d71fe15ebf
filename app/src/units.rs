//! Units and ranges of the live view: models, files and the wire protocol use bar, the page
//! shows kPa; sliders reach beyond the training range (as the authors' simulator, -1 to 2 bar)
//! and extrapolation is flagged, never clamped.

/// The UI shows kPa; models, files and the wire carry bar.
pub const KPA_PER_BAR: f64 = 100.0;
/// Slider range, kPa (the authors' live simulator: -1 to 2 bar).
pub const SLIDER_KPA: (f64, f64) = (-100.0, 200.0);

/// bar to kPa.
pub fn kpa(bar: f64) -> f64 {
    bar * KPA_PER_BAR
}

/// kPa to bar.
pub fn bar(kpa: f64) -> f64 {
    kpa / KPA_PER_BAR
}

/// The channels whose pressure (bar) lies outside the training range `[min, max]` (bar).
pub fn extrapolated(pressures: &[f64], range: &[[f64; 2]]) -> Vec<usize> {
    pressures
        .iter()
        .zip(range)
        .enumerate()
        .filter(|(_, (p, [lo, hi]))| **p < *lo - 1e-9 || **p > *hi + 1e-9)
        .map(|(i, _)| i)
        .collect()
}

/// The union of several models' training ranges per channel.
pub fn union_range(ranges: &[Vec<[f64; 2]>], channels: usize) -> Vec<[f64; 2]> {
    (0..channels)
        .map(|c| {
            ranges
                .iter()
                .filter_map(|r| r.get(c))
                .fold([f64::INFINITY, f64::NEG_INFINITY], |[a, b], [lo, hi]| {
                    [a.min(*lo), b.max(*hi)]
                })
        })
        .map(|[a, b]| if a.is_finite() { [a, b] } else { [0.0, 0.0] })
        .collect()
}

/// Where a bar value sits on the slider, in percent of its length (for marking ranges).
pub fn slider_percent(bar_value: f64) -> f64 {
    let (lo, hi) = SLIDER_KPA;
    ((kpa(bar_value) - lo) / (hi - lo) * 100.0).clamp(0.0, 100.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_ranges_and_extrapolation() {
        assert_eq!(kpa(0.86), 86.0);
        assert_eq!(bar(150.0), 1.5);
        let range = vec![[0.0, 0.86]; 4];
        assert_eq!(extrapolated(&[0.5, 0.9, -0.1, 0.86], &range), vec![1, 2]);
        let u = union_range(&[vec![[0.1, 0.5]; 2], vec![[0.0, 0.4], [0.2, 0.9]]], 2);
        assert_eq!(u, vec![[0.0, 0.5], [0.1, 0.9]]);
        assert_eq!(union_range(&[], 1), vec![[0.0, 0.0]]);
        assert_eq!(slider_percent(-1.0), 0.0);
        assert!((slider_percent(0.5) - 50.0).abs() < 1e-9);
        assert_eq!(slider_percent(3.0), 100.0);
    }
}
