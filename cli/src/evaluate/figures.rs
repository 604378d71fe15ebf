//! The report's figures (plotters): line plots and scatter plots as PNG and SVG, image grids as
//! PNG (an SVG of pixels would be one rectangle per pixel).

use std::path::Path;

use plotters::prelude::*;

use crate::{fsio, plot};

/// One line of a plot.
pub struct Series {
    /// Legend label (empty: no legend entry).
    pub label: String,
    /// `(x, y)` in data units, in drawing order.
    pub points: Vec<(f64, f64)>,
    /// Colour index (Palette99).
    pub colour: usize,
    /// Dashed (measured, encoded) rather than solid (commanded, predicted).
    pub dashed: bool,
}

/// One panel of a line figure.
pub struct Panel {
    /// Caption drawn above the plot.
    pub title: String,
    /// X axis label.
    pub x: String,
    /// Y axis label.
    pub y: String,
    /// Log-scale y.
    pub log_y: bool,
    /// One line per series, each with its legend label.
    pub series: Vec<Series>,
}

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("plot: {e}")
}

fn draw_panel<DB: DrawingBackend>(area: &DrawingArea<DB, plotters::coord::Shift>, p: &Panel) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let pts = || {
        p.series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!p.log_y || *y > 0.0))
    };
    let (x0, x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (x, _)| {
        (a.min(*x), b.max(*x))
    });
    let (y0, y1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), (_, y)| {
        (a.min(*y), b.max(*y))
    });
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0, x1)
    } else {
        (0.0, 1.0)
    };
    let (y0, y1) = if y0.is_finite() && y1 > y0 {
        (y0, y1)
    } else if y0.is_finite() {
        (y0 - 1e-3 - y0.abs() * 0.1, y0 + 1e-3 + y0.abs() * 0.1)
    } else {
        (0.0, 1.0)
    };
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&p.title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(64);
    macro_rules! body {
        ($chart:expr) => {{
            let mut chart = $chart;
            let log = p.log_y;
            chart
                .configure_mesh()
                .x_desc(p.x.as_str())
                .y_desc(p.y.as_str())
                .y_label_formatter(&|v| if log { format!("{v:.0e}") } else { format!("{v:.3}") })
                .draw()
                .map_err(err)?;
            let mut labelled = false;
            for s in &p.series {
                let colour = Palette99::pick(s.colour).to_rgba();
                let points: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .copied()
                    .filter(|(x, y)| x.is_finite() && y.is_finite() && (!p.log_y || *y > 0.0))
                    .collect();
                let anno = if s.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(points, 6, 4, colour.stroke_width(2)))
                        .map_err(err)?
                } else {
                    chart
                        .draw_series(LineSeries::new(points, colour.stroke_width(2)))
                        .map_err(err)?
                };
                if !s.label.is_empty() {
                    labelled = true;
                    anno.label(s.label.clone())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
                }
            }
            if labelled {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(err)?;
            }
        }};
    }
    if p.log_y {
        body!(
            builder
                .build_cartesian_2d(x0..x1, (y0 * 0.8..y1 * 1.25).log_scale())
                .map_err(err)?
        );
    } else {
        let pad = (y1 - y0) * 0.05;
        body!(
            builder
                .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
                .map_err(err)?
        );
    }
    Ok(())
}

fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    panels: &[Panel],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (a, p) in areas.iter().zip(panels) {
        draw_panel(a, p)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// Draws into a PNG at `path` atomically (plotters writes the file when presenting: a
/// temporary file next to it, then a rename).
fn png(
    path: &Path,
    size: (u32, u32),
    f: impl FnOnce(DrawingArea<BitMapBackend, plotters::coord::Shift>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let tmp = tempfile::Builder::new()
        .prefix(".scr-")
        .suffix(".png")
        .tempfile_in(dir)?;
    f(BitMapBackend::new(tmp.path(), size).into_drawing_area())?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644))?;
    }
    tmp.persist(path)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {}", path.display(), e.error))?;
    Ok(())
}

/// Writes stacked panels as `stem.png` and `stem.svg` (atomically).
pub fn lines(dir: &Path, stem: &str, panels: &[Panel]) -> anyhow::Result<()> {
    plot::register_font();
    let size = (1000u32, 320 * panels.len().max(1) as u32);
    let mut svg = String::new();
    draw_panels(SVGBackend::with_string(&mut svg, size).into_drawing_area(), panels)?;
    fsio::write_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    png(&dir.join(format!("{stem}.png")), size, |a| draw_panels(a, panels))
}

/// An image grid: one labelled row of `side x side` grayscale images per entry, as a PNG.
pub fn image_rows(
    dir: &Path,
    stem: &str,
    title: &str,
    rows: &[(String, Vec<Vec<f32>>)],
    side: usize,
) -> anyhow::Result<()> {
    plot::register_font();
    let scale = 3u32;
    let cell = side as u32 * scale + 6;
    let cols = rows.iter().map(|r| r.1.len()).max().unwrap_or(1).max(1) as u32;
    let label_w = 170u32;
    let (w, h) = (label_w + cols * cell + 10, 40 + rows.len() as u32 * (cell + 8));
    png(&dir.join(format!("{stem}.png")), (w, h), |root| {
        root.fill(&WHITE).map_err(err)?;
        root.draw(&Text::new(title.to_owned(), (10, 10), ("sans-serif", 18)))
            .map_err(err)?;
        for (r, (label, images)) in rows.iter().enumerate() {
            let y = 40 + r as i32 * (cell as i32 + 8);
            root.draw(&Text::new(
                label.clone(),
                (6, y + cell as i32 / 2 - 8),
                ("sans-serif", 14),
            ))
            .map_err(err)?;
            for (c, img) in images.iter().enumerate() {
                let x0 = label_w as i32 + c as i32 * cell as i32;
                // Gray or RGB planes (C-order): three planes of `side^2` are colour.
                let n = side * side;
                let rgb = img.len() == 3 * n;
                let at = |i: usize| (img.get(i).copied().unwrap_or(0.0).clamp(0.0, 1.0) * 255.0).round() as u8;
                for i in 0..n.min(img.len()) {
                    let colour = if rgb {
                        RGBColor(at(i), at(n + i), at(2 * n + i))
                    } else {
                        RGBColor(at(i), at(i), at(i))
                    };
                    let (px, py) = (
                        x0 + (i % side) as i32 * scale as i32,
                        y + (i / side) as i32 * scale as i32,
                    );
                    root.draw(&Rectangle::new(
                        [(px, py), (px + scale as i32, py + scale as i32)],
                        colour.filled(),
                    ))
                    .map_err(err)?;
                }
            }
        }
        root.present().map_err(err)?;
        Ok(())
    })
}

/// A labelled scatter plot (`(label, x, y, colour)`), log-scale y, as PNG and SVG.
pub fn scatter(
    dir: &Path,
    stem: &str,
    title: &str,
    x: &str,
    y: &str,
    points: &[(String, f64, f64, usize)],
) -> anyhow::Result<()> {
    plot::register_font();
    let size = (900u32, 600u32);
    let mut svg = String::new();
    scatter_on(
        SVGBackend::with_string(&mut svg, size).into_drawing_area(),
        title,
        x,
        y,
        points,
    )?;
    fsio::write_atomic(&dir.join(format!("{stem}.svg")), svg.as_bytes())?;
    png(&dir.join(format!("{stem}.png")), size, |a| {
        scatter_on(a, title, x, y, points)
    })
}

fn scatter_on<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    xl: &str,
    yl: &str,
    points: &[(String, f64, f64, usize)],
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let ok: Vec<&(String, f64, f64, usize)> = points
        .iter()
        .filter(|p| p.1.is_finite() && p.2.is_finite() && p.2 > 0.0)
        .collect();
    let (x0, x1) = ok
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (y0, y1) = ok
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.2), b.max(p.2)));
    let (x0, x1) = if x0.is_finite() {
        (x0 * 0.8 - 0.5, x1 * 1.2 + 0.5)
    } else {
        (0.0, 1.0)
    };
    let (y0, y1) = if y0.is_finite() {
        (y0 * 0.7, y1 * 1.4)
    } else {
        (1e-4, 1e-1)
    };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(xl)
        .y_desc(yl)
        .y_label_formatter(&|v| format!("{v:.1e}"))
        .draw()
        .map_err(err)?;
    for p in ok {
        let colour = Palette99::pick(p.3).to_rgba();
        chart
            .draw_series(std::iter::once(Circle::new((p.1, p.2), 6, colour.filled())))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(Text::new(
                p.0.clone(),
                (p.1, p.2 * 1.08),
                ("sans-serif", 13),
            )))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
