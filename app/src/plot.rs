//! Line plots on a canvas (latents, pressures): the data range, decimation and colours are
//! plain Rust and tested here; `browser.rs` draws them with plotters.

/// The data range a plot shows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// Data x range (sample indices).
    pub x: (f64, f64),
    /// Data y range.
    pub y: (f64, f64),
}

impl Frame {
    /// A frame whose y range covers every finite value of `series` (padded 5 %, never empty)
    /// and x range `0..n - 1` for the longest series.
    pub fn fit(series: &[&[f64]]) -> Self {
        let n = series.iter().map(|s| s.len()).max().unwrap_or(0);
        let (mut lo, mut hi) = series
            .iter()
            .flat_map(|s| s.iter())
            .filter(|v| v.is_finite())
            .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        if lo > hi {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            lo -= 0.5;
            hi += 0.5;
        }
        let pad = 0.05 * (hi - lo);
        Self {
            x: (0.0, (n.max(2) - 1) as f64),
            y: (lo - pad, hi + pad),
        }
    }
}

/// At most about `max` points of a series for drawing: each bucket of consecutive values
/// keeps its minimum and maximum (in order), so spikes survive. Returns `(x, y)` pairs.
pub fn decimate(series: &[f64], max: usize) -> Vec<(f64, f64)> {
    let n = series.len();
    if n <= max.max(2) {
        return series.iter().enumerate().map(|(i, &v)| (i as f64, v)).collect();
    }
    let buckets = (max / 2).max(1);
    let size = n.div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets);
    for start in (0..n).step_by(size) {
        let end = (start + size).min(n);
        let (mut lo, mut hi) = (start, start);
        for i in start..end {
            if series[i] < series[lo] {
                lo = i;
            }
            if series[i] > series[hi] {
                hi = i;
            }
        }
        for i in if lo <= hi { [lo, hi] } else { [hi, lo] } {
            if out.last().is_none_or(|&(x, _)| x != i as f64) {
                out.push((i as f64, series[i]));
            }
        }
    }
    out
}

/// The `(r, g, b)` of a `#rrggbb` colour (black for anything else).
pub fn rgb(css: &str) -> (u8, u8, u8) {
    let hex = css.strip_prefix('#').filter(|h| h.len() == 6 && h.is_ascii());
    let part = |i: usize| hex.and_then(|h| u8::from_str_radix(&h[i..i + 2], 16).ok()).unwrap_or(0);
    (part(0), part(2), part(4))
}

/// Distinct colours for up to 10 lines (matplotlib's tab10, as the authors' plots).
pub const COLOURS: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
];

/// The sample under pixel `px` of a plot whose data area spans pixels `x0..x1` for samples
/// `0..=last` (None outside it).
pub fn sample_at(px: f64, x0: f64, x1: f64, last: usize) -> Option<usize> {
    if x1.is_nan() || x0.is_nan() || x1 <= x0 || px < x0 || px > x1 {
        return None;
    }
    Some((((px - x0) / (x1 - x0)) * last as f64).round() as usize)
}

/// What the hover readout calls each line `(legend name, colour, dashed)`: its legend name;
/// a dashed line without one is the measured twin of the solid line of its colour (the
/// page's convention: `p1 measured`); any other is `unnamed` and its index (`z3`).
pub fn labels(lines: &[(&str, &str, bool)], unnamed: &str) -> Vec<String> {
    lines
        .iter()
        .enumerate()
        .map(|(i, (name, colour, dashed))| {
            if !name.is_empty() {
                return name.to_string();
            }
            let twin = lines.iter().find(|(n, c, d)| !n.is_empty() && !d && c == colour);
            match twin {
                Some((n, _, _)) if *dashed => format!("{n} measured"),
                _ => format!("{unnamed}{i}"),
            }
        })
        .collect()
}

/// The hover readout of labelled lines at sample `k` (`dt` s per sample): `t = 1.24 s: p1
/// 40.0, p2 12.5`; a line too short (or not finite) there shows `-`.
pub fn readout(lines: &[(&str, &[f64])], k: usize, dt: f64) -> String {
    let values: Vec<String> = lines
        .iter()
        .map(|(name, v)| match v.get(k) {
            Some(x) if x.is_finite() => format!("{name} {}", significant(*x)),
            _ => format!("{name} -"),
        })
        .collect();
    format!("t = {:.2} s: {}", k as f64 * dt, values.join(", "))
}

/// Three significant digits, no exponent in the usual range.
fn significant(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{x:.2e}")
    } else if a >= 100.0 {
        format!("{x:.0}")
    } else if a >= 10.0 {
        format!("{x:.1}")
    } else if a >= 1.0 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes_in_order_and_short_series_whole() {
        let short = [3.0, 1.0, 2.0];
        assert_eq!(decimate(&short, 10), vec![(0.0, 3.0), (1.0, 1.0), (2.0, 2.0)]);
        // 30000 steps with one spike at 12345: about 400 points, the spike kept.
        let mut long: Vec<f64> = (0..30000).map(|i| (i as f64 * 0.01).sin()).collect();
        long[12345] = 5.0;
        let d = decimate(&long, 400);
        assert!(d.len() <= 402, "{}", d.len());
        assert!(d.contains(&(12345.0, 5.0)));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0), "x increases");
        let min = d.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        assert!((min + 1.0).abs() < 1e-3, "the troughs survive: {min}");
    }

    #[test]
    fn css_colours_become_rgb() {
        assert_eq!(rgb("#1f77b4"), (0x1f, 0x77, 0xb4));
        assert_eq!(rgb(COLOURS[3]), (0xd6, 0x27, 0x28));
        assert_eq!(rgb("red"), (0, 0, 0));
        assert_eq!(rgb("#12345"), (0, 0, 0));
    }

    #[test]
    fn fits_the_data() {
        let a = [0.0, 1.0, 2.0];
        let b = [-2.0, 4.0];
        let f = Frame::fit(&[&a, &b]);
        assert_eq!(f.x, (0.0, 2.0));
        assert!((f.y.0 - -2.3).abs() < 1e-12 && (f.y.1 - 4.3).abs() < 1e-12);
        // Non-finite values are left out of the range.
        let g = Frame::fit(&[&[1.0, f64::NAN, 2.0, f64::INFINITY]]);
        assert!((g.y.0 - 0.95).abs() < 1e-12 && (g.y.1 - 2.05).abs() < 1e-12, "{g:?}");
        // Constant and empty data still give a usable range.
        let c = Frame::fit(&[&[3.0, 3.0]]);
        assert!(c.y.0 < 3.0 && c.y.1 > 3.0);
        let e = Frame::fit(&[]);
        assert!(e.y.1 > e.y.0 && e.x.1 > e.x.0);
    }

    #[test]
    fn the_hover_readout_names_every_line_at_the_hovered_sample() {
        assert_eq!(super::sample_at(50.0, 0.0, 100.0, 10), Some(5));
        assert_eq!(super::sample_at(-1.0, 0.0, 100.0, 10), None);
        assert_eq!(super::sample_at(100.0, 0.0, 100.0, 10), Some(10));
        let (a, b) = ([1.0, 40.04, 2.0], [0.5, f64::NAN]);
        let text = super::readout(&[("p1", &a), ("z1", &b)], 1, 0.02);
        assert_eq!(text, "t = 0.02 s: p1 40.0, z1 -");
        let names = super::labels(
            &[("p1", "#1f77b4", false), ("", "#1f77b4", true), ("", "#ff7f0e", false)],
            "z",
        );
        assert_eq!(names, ["p1", "p1 measured", "z2"]);
        assert_eq!(super::readout(&[("p1", &a)], 2, 0.02), "t = 0.04 s: p1 2.00");
        assert_eq!(super::readout(&[("z", &[123456.0])], 0, 0.02), "t = 0.00 s: z 1.23e5");
    }
}
