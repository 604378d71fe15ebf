//! Thin browser glue: canvases, storage, files, time. Everything that decides something lives
//! in the plain-Rust modules; these functions only move bytes to and from the page.

use wasm_bindgen::{Clamped, JsCast};

use crate::library::{Library, STORAGE_KEY};
use crate::live::{Overlay, to_canvas};
use crate::plot::Frame;

/// `performance.now()`, ms.
pub fn now_ms() -> f64 {
    web_sys::window().and_then(|w| w.performance()).map_or(0.0, |p| p.now())
}

/// Marks `scr-first-frame` in the page's performance timeline the first time a model's image
/// is drawn: the first-visit benchmark (`tests/benches/first_visit.rs`) reads when the page
/// became useful, in ms since navigation, from it.
pub fn mark_first_frame() {
    thread_local! { static MARKED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) }; }
    if MARKED.with(|m| m.replace(true)) {
        return;
    }
    if let Some(p) = web_sys::window().and_then(|w| w.performance())
        && let Ok(mark) = js_sys::Reflect::get(&p, &"mark".into())
        && let Some(mark) = mark.dyn_ref::<js_sys::Function>()
    {
        let _ = mark.call1(&p, &"scr-first-frame".into());
    }
}

/// Milliseconds since the epoch.
pub fn epoch_ms() -> f64 {
    js_sys::Date::now()
}

pub fn document() -> Option<web_sys::Document> {
    web_sys::window().and_then(|w| w.document())
}

thread_local! {
    // Made once: `context` runs twice per model and frame, and each call into the browser costs.
    static CONTEXT_OPTIONS: js_sys::Object = {
        let options = js_sys::Object::new();
        let _ = js_sys::Reflect::set(&options, &"willReadFrequently".into(), &true.into());
        options
    };
}

/// The 2-D context of canvas `id`, with its size.
pub fn context(id: &str) -> Option<(web_sys::CanvasRenderingContext2d, f64, f64)> {
    let canvas = document()?
        .get_element_by_id(id)?
        .dyn_into::<web_sys::HtmlCanvasElement>()
        .ok()?;
    // `willReadFrequently`: a CPU-side canvas; the images are replaced every frame and read
    // back by the tests, so nothing is gained from GPU rasterisation.
    let ctx = CONTEXT_OPTIONS
        .with(|options| canvas.get_context_with_context_options("2d", options))
        .ok()??
        .dyn_into::<web_sys::CanvasRenderingContext2d>()
        .ok()?;
    Some((ctx, canvas.width() as f64, canvas.height() as f64))
}

/// `side x side` RGBA pixels scaled to `w x h` (nearest neighbour).
pub fn upscale_nearest(rgba: &[u8], side: usize, w: usize, h: usize) -> Vec<u8> {
    let mut out = vec![0u8; w * h * 4];
    if side == 0 || rgba.len() < side * side * 4 {
        return out;
    }
    let cols: Vec<usize> = (0..w).map(|x| x * side / w).collect();
    for y in 0..h {
        let row = &rgba[(y * side / h) * side * 4..][..side * 4];
        let dst = &mut out[y * w * 4..][..w * 4];
        for (x, &c) in cols.iter().enumerate() {
            dst[x * 4..x * 4 + 4].copy_from_slice(&row[c * 4..c * 4 + 4]);
        }
    }
    out
}

/// Draws `side x side` RGBA pixels scaled to fill canvas `id` (nearest neighbour), scaled here
/// and put with one `putImageData` (three calls into the browser instead of eight with a
/// scratch canvas and `drawImage`; each call costs, see the WebGPU build in docs/app.md).
pub fn put_image(id: &str, rgba: &[u8], side: u32) {
    let Some((ctx, w, h)) = context(id) else {
        return;
    };
    let (w, h) = (w as usize, h as usize);
    let big = upscale_nearest(rgba, side as usize, w, h);
    if let Ok(img) = web_sys::ImageData::new_with_u8_clamped_array_and_sh(Clamped(&big), w as u32, h as u32) {
        let _ = ctx.put_image_data(&img, 0.0, 0.0);
    }
}

/// Draws a square gray or RGB uint8 frame (C-order, [`FrameShape::square_of_len`]) on canvas
/// `id`; pixels of no square frame are left undrawn.
///
/// [`FrameShape::square_of_len`]: scr_core::data::FrameShape::square_of_len
pub fn put_frame_u8(id: &str, px: &[u8]) {
    let Some(shape) = scr_core::data::FrameShape::square_of_len(px.len()) else {
        return;
    };
    put_image(id, &crate::live::frame_rgba_u8(px, shape.channels), shape.width as u32);
}

/// Draws the VON overlay (oscillator centres, optional force arrows) on canvas `id`.
pub fn draw_overlay(id: &str, overlay: &Overlay, side: usize, forces: bool) {
    let Some((ctx, w, _)) = context(id) else {
        return;
    };
    let scale = w / side as f64;
    ctx.set_line_width(2.0);
    for (k, &(y, x)) in overlay.centres.iter().enumerate() {
        let (cx, cy) = (to_canvas(x, side, scale), to_canvas(y, side, scale));
        ctx.set_stroke_style_str(crate::plot::COLOURS[k % 10]);
        ctx.begin_path();
        let _ = ctx.arc(cx, cy, 5.0, 0.0, std::f64::consts::TAU);
        ctx.stroke();
        if forces && let Some(&(fy, fx)) = overlay.forces.get(k) {
            let len = 0.25 * w;
            let (ex, ey) = (cx + fx as f64 * len, cy + fy as f64 * len);
            ctx.begin_path();
            ctx.move_to(cx, cy);
            ctx.line_to(ex, ey);
            let a = (ey - cy).atan2(ex - cx);
            for s in [-0.5f64, 0.5] {
                ctx.move_to(ex, ey);
                ctx.line_to(ex - 7.0 * (a + s).cos(), ey - 7.0 * (a + s).sin());
            }
            ctx.stroke();
        }
    }
}

/// One line of a plot.
pub struct Line<'a> {
    /// Values at `x = 0, 1, ...` (one per step of the axes' `dt`).
    pub values: &'a [f64],
    /// CSS colour, `#rrggbb`.
    pub colour: &'a str,
    /// Dashed (e.g. measured next to commanded).
    pub dashed: bool,
    /// Its legend entry (empty: none).
    pub name: &'a str,
}

/// What a plot's axes say.
pub struct Axes<'a> {
    /// Above the plot.
    pub title: &'a str,
    /// The y axis, with its unit (e.g. `kPa`).
    pub y: &'a str,
    /// Seconds per sample: the x axis is time in s.
    pub dt: f64,
    /// What the hover readout calls a line without a legend name, before its index (`z`
    /// for latents; see [`crate::plot::labels`]).
    pub unnamed: &'a str,
    /// Samples marked with a thin vertical line (when each target of a run is due).
    pub marks: &'a [f64],
}

/// A plot as last drawn, kept so that hovering can redraw it with a readout.
struct Drawn {
    lines: Vec<(Vec<f64>, String, bool, String)>,
    marker: Option<f64>,
    marks: Vec<f64>,
    title: String,
    y: String,
    dt: f64,
    unnamed: String,
    /// The hovered sample, if the pointer is over the data.
    hover: Option<usize>,
    /// The data area's x pixels (canvas pixels) and the last sample.
    area: (f64, f64, usize),
}

thread_local! {
    static PLOTS: std::cell::RefCell<std::collections::HashMap<String, Drawn>> = Default::default();
}

/// Clears canvas `id` and draws `lines` on axes with ticks and units (time in s along x), a
/// legend of the named lines and a vertical cursor at sample `marker`. Drawn by plotters
/// through its canvas backend (the CLI's figures use the same library). Hovering shows every
/// line's value at the pointer (drawn on the plot and left in the canvas's `data-readout`).
pub fn plot(id: &str, lines: &[Line], marker: Option<f64>, axes: &Axes) {
    let hover = PLOTS.with(|p| p.borrow().get(id).and_then(|d| d.hover));
    let mut d = Drawn {
        lines: lines
            .iter()
            .map(|l| (l.values.to_vec(), l.colour.to_owned(), l.dashed, l.name.to_owned()))
            .collect(),
        marker,
        marks: axes.marks.to_vec(),
        title: axes.title.to_owned(),
        y: axes.y.to_owned(),
        dt: axes.dt,
        unnamed: axes.unnamed.to_owned(),
        hover,
        area: (0.0, 0.0, 0),
    };
    render(id, &mut d);
    listen_for_hover(id);
    PLOTS.with(|p| p.borrow_mut().insert(id.to_owned(), d));
}

/// Redraws plot `id` with the readout at canvas pixel `px` (None: the pointer left).
fn hover(id: &str, px: Option<f64>) {
    PLOTS.with(|p| {
        if let Some(d) = p.borrow_mut().get_mut(id) {
            let (x0, x1, last) = d.area;
            let k = px.and_then(|px| crate::plot::sample_at(px, x0, x1, last));
            if k != d.hover {
                d.hover = k;
                render(id, d);
            }
        }
    });
}

/// Mouse listeners on canvas `id`, once per element (a redrawn plot keeps its element).
fn listen_for_hover(id: &str) {
    let Some(canvas) = element::<web_sys::HtmlCanvasElement>(id) else {
        return;
    };
    if canvas.get_attribute("data-hover").is_some() {
        return;
    }
    let _ = canvas.set_attribute("data-hover", "on");
    let (name, c) = (id.to_owned(), canvas.clone());
    let moved = wasm_bindgen::closure::Closure::<dyn FnMut(web_sys::MouseEvent)>::new(move |e: web_sys::MouseEvent| {
        // Event offsets are CSS pixels; the plot is drawn in canvas pixels.
        let scale = c.width() as f64 / (c.client_width().max(1) as f64);
        hover(&name, Some(e.offset_x() as f64 * scale));
    });
    let name = id.to_owned();
    let left = wasm_bindgen::closure::Closure::<dyn FnMut(web_sys::MouseEvent)>::new(move |_| hover(&name, None));
    let _ = canvas.add_event_listener_with_callback("mousemove", moved.as_ref().unchecked_ref());
    let _ = canvas.add_event_listener_with_callback("mouseleave", left.as_ref().unchecked_ref());
    // The canvas lives as long as the page: so do its listeners.
    moved.forget();
    left.forget();
}

fn element<T: JsCast>(id: &str) -> Option<T> {
    web_sys::window()?
        .document()?
        .get_element_by_id(id)?
        .dyn_into::<T>()
        .ok()
}

fn render(id: &str, d: &mut Drawn) {
    use plotters::prelude::*;
    let Some(backend) = plotters_canvas::CanvasBackend::new(id) else {
        return;
    };
    let root = backend.into_drawing_area();
    let (w, _) = root.dim_in_pixel();
    let series: Vec<&[f64]> = d.lines.iter().map(|l| l.0.as_slice()).collect();
    let f = Frame::fit(&series);
    let colour = |css: &str| {
        let (r, g, b) = crate::plot::rgb(css);
        RGBColor(r, g, b)
    };
    let text = colour("#999999");
    let dt = d.dt;
    let mut area = d.area;
    let mut readout = None;
    let mut draw = || -> Result<(), Box<dyn std::error::Error + '_>> {
        root.fill(&colour("#161616"))?;
        let x_end = f.x.1.max(1.0) * dt;
        let mut chart = ChartBuilder::on(&root)
            .caption(&d.title, ("sans-serif", 12).into_font().color(&text))
            .margin(4)
            .x_label_area_size(26)
            .y_label_area_size(46)
            .build_cartesian_2d(0.0..x_end, f.y.0..f.y.1)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(&d.y)
            .x_labels(8)
            .y_labels(5)
            .label_style(("sans-serif", 10).into_font().color(&text))
            .axis_desc_style(("sans-serif", 10).into_font().color(&text))
            .axis_style(colour("#555555"))
            .bold_line_style(colour("#2a2a2a"))
            .light_line_style(TRANSPARENT)
            .draw()?;
        let px = (w as usize).max(2);
        for (values, css, dashed, name) in &d.lines {
            let finite: Vec<(usize, f64)> = values
                .iter()
                .copied()
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .collect();
            let ys: Vec<f64> = finite.iter().map(|p| p.1).collect();
            let pts: Vec<(f64, f64)> = crate::plot::decimate(&ys, 2 * px)
                .into_iter()
                .map(|(k, v)| (finite[k as usize].0 as f64 * dt, v))
                .collect();
            let style = ShapeStyle::from(colour(css)).stroke_width(1);
            let drawn = if *dashed {
                chart.draw_series(DashedLineSeries::new(pts, 4, 3, style))?
            } else {
                chart.draw_series(LineSeries::new(pts, style))?
            };
            if !name.is_empty() {
                drawn
                    .label(name.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], style));
            }
        }
        for &m in &d.marks {
            let x = m * dt;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(x, f.y.0), (x, f.y.1)],
                colour("#3a6b3a"),
            )))?;
        }
        if let Some(m) = d.marker {
            let x = m * dt;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(x, f.y.0), (x, f.y.1)],
                colour("#dddddd"),
            )))?;
        }
        let (xs, _) = chart.plotting_area().get_pixel_range();
        area = (xs.start as f64, xs.end as f64, f.x.1.max(1.0) as usize);
        if let Some(k) = d.hover {
            let x = k as f64 * dt;
            chart.draw_series(DashedLineSeries::new(
                vec![(x, f.y.0), (x, f.y.1)],
                3,
                3,
                colour("#bbbbbb").into(),
            ))?;
            let legend: Vec<(&str, &str, bool)> = d.lines.iter().map(|l| (l.3.as_str(), l.1.as_str(), l.2)).collect();
            let labels = crate::plot::labels(&legend, &d.unnamed);
            let named: Vec<(&str, &[f64])> = labels
                .iter()
                .zip(&d.lines)
                .map(|(n, l)| (n.as_str(), l.0.as_slice()))
                .collect();
            let line = crate::plot::readout(&named, k, dt);
            root.draw(&Text::new(
                line.clone(),
                (xs.start + 4, 16),
                ("sans-serif", 11).into_font().color(&colour("#eeeeee")),
            ))?;
            readout = Some(line);
        }
        if d.lines.iter().any(|l| !l.3.is_empty()) {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(colour("#161616").mix(0.8))
                .border_style(colour("#444444"))
                .label_font(("sans-serif", 10).into_font().color(&text))
                .draw()?;
        }
        root.present()?;
        Ok(())
    };
    // A plot that cannot be drawn (a canvas of no size) leaves the canvas as it is.
    let _ = draw();
    d.area = area;
    if let Some(c) = element::<web_sys::Element>(id) {
        let _ = match readout {
            Some(r) => c.set_attribute("data-readout", &r),
            None => c.remove_attribute("data-readout"),
        };
    }
}

fn storage() -> Result<web_sys::Storage, String> {
    web_sys::window()
        .and_then(|w| w.local_storage().ok().flatten())
        .ok_or_else(|| "this browser offers no local storage; saved states last until the page closes".into())
}

/// The library kept in browser storage (empty on first use).
pub fn load_library() -> Result<Library, String> {
    match storage()?.get_item(STORAGE_KEY) {
        Ok(Some(text)) => Library::from_json(&text)
            .map_err(|e| format!("the saved library in browser storage cannot be read ({e}); it was left untouched")),
        _ => Ok(Library::new()),
    }
}

/// Writes the library to browser storage.
pub fn save_library(lib: &Library) -> Result<(), String> {
    storage()?.set_item(STORAGE_KEY, &lib.to_json()).map_err(|e| {
        format!(
            "browser storage refused the library (full?): {}; export it to a file",
            js_error(&e)
        )
    })
}

/// A JSON value kept in browser storage under `key` (small settings: recent bridges, the
/// models to load); `None` where absent or unreadable.
pub fn load_setting<T: serde::de::DeserializeOwned>(key: &str) -> Option<T> {
    storage()
        .ok()?
        .get_item(key)
        .ok()
        .flatten()
        .and_then(|t| serde_json::from_str(&t).ok())
}

/// Keeps a small setting in browser storage (best effort: a full or absent storage only
/// means it is not remembered).
pub fn save_setting<T: serde::Serialize>(key: &str, value: &T) {
    if let (Ok(s), Ok(text)) = (storage(), serde_json::to_string(value)) {
        let _ = s.set_item(key, &text);
    }
}

/// Offers `bytes` as a download named `name`.
pub fn download(name: &str, bytes: &[u8], mime: &str) -> Result<(), String> {
    let arr = js_sys::Uint8Array::from(bytes);
    let parts = js_sys::Array::of1(&arr);
    let opts = web_sys::BlobPropertyBag::new();
    opts.set_type(mime);
    let blob = web_sys::Blob::new_with_u8_array_sequence_and_options(&parts, &opts).map_err(|e| js_error(&e))?;
    let url = web_sys::Url::create_object_url_with_blob(&blob).map_err(|e| js_error(&e))?;
    let a = document()
        .and_then(|d| d.create_element("a").ok())
        .and_then(|e| e.dyn_into::<web_sys::HtmlAnchorElement>().ok())
        .ok_or("no document")?;
    a.set_href(&url);
    a.set_download(name);
    a.click();
    let _ = web_sys::Url::revoke_object_url(&url);
    Ok(())
}

/// Draws canvas `from` scaled onto canvas `to` (pixels kept sharp): the large view.
pub fn copy_canvas(from: &str, to: &str) {
    let canvas = |id: &str| {
        document()
            .and_then(|d| d.get_element_by_id(id))
            .and_then(|e| e.dyn_into::<web_sys::HtmlCanvasElement>().ok())
    };
    let (Some(src), Some(dst)) = (canvas(from), canvas(to)) else {
        return;
    };
    let Some(ctx) = dst
        .get_context("2d")
        .ok()
        .flatten()
        .and_then(|c| c.dyn_into::<web_sys::CanvasRenderingContext2d>().ok())
    else {
        return;
    };
    ctx.set_image_smoothing_enabled(false);
    let _ =
        ctx.draw_image_with_html_canvas_element_and_dw_and_dh(&src, 0.0, 0.0, dst.width() as f64, dst.height() as f64);
}

/// Saves canvas `id` as a PNG file `name` (what the page shows, at its pixel size).
pub fn download_canvas(id: &str, name: &str) -> Result<(), String> {
    let canvas = document()
        .and_then(|d| d.get_element_by_id(id))
        .and_then(|e| e.dyn_into::<web_sys::HtmlCanvasElement>().ok())
        .ok_or_else(|| format!("no canvas `{id}` on the page"))?;
    let url = canvas.to_data_url().map_err(|e| js_error(&e))?;
    let a = document()
        .and_then(|d| d.create_element("a").ok())
        .and_then(|e| e.dyn_into::<web_sys::HtmlAnchorElement>().ok())
        .ok_or("no document")?;
    a.set_href(&url);
    a.set_download(name);
    a.click();
    Ok(())
}

/// The bytes of the first file chosen in a file input.
pub async fn read_file(input: &web_sys::HtmlInputElement) -> Result<(String, Vec<u8>), String> {
    let file = input.files().and_then(|f| f.get(0)).ok_or("no file chosen")?;
    let buf = wasm_bindgen_futures::JsFuture::from(file.array_buffer())
        .await
        .map_err(|e| format!("{} cannot be read: {}", file.name(), js_error(&e)))?;
    Ok((file.name(), js_sys::Uint8Array::new(&buf).to_vec()))
}

/// The page's `location.search` and origin.
pub fn location() -> (String, String) {
    let loc = web_sys::window().map(|w| w.location());
    let search = loc.as_ref().and_then(|l| l.search().ok()).unwrap_or_default();
    let origin = loc.as_ref().and_then(|l| l.origin().ok()).unwrap_or_default();
    (search, origin)
}

/// A browser failure as words for the page: the error's message only (a `TypeError: Failed
/// to fetch`, say), never its stack; the whole value goes to the console for whoever
/// debugs it.
pub fn js_error(e: &wasm_bindgen::JsValue) -> String {
    leptos::logging::error!("{e:?}");
    if let Some(err) = e.dyn_ref::<js_sys::Error>() {
        return String::from(err.message());
    }
    e.as_string().unwrap_or_else(|| "the browser gave no reason".into())
}

/// Sets the page address's `key` parameter to `value` without reloading (the address bar, a
/// bookmark and a reload then carry it; `crate::address::with_param`).
pub fn set_address_param(key: &str, value: &str) {
    let Some(w) = web_sys::window() else { return };
    let Some(href) = w
        .location()
        .href()
        .ok()
        .and_then(|h| crate::address::with_param(&h, key, value))
    else {
        return;
    };
    if let Ok(history) = w.history() {
        let _ = history.replace_state_with_url(&wasm_bindgen::JsValue::NULL, "", Some(&href));
    }
}

#[cfg(test)]
mod tests {
    use super::upscale_nearest;

    #[test]
    fn nearest_neighbour_upscaling_repeats_each_pixel() {
        // 2x2: red, green / blue, white -> 4x4 blocks of 2x2.
        let px = [255, 0, 0, 255, 0, 255, 0, 255, 0, 0, 255, 255, 255, 255, 255, 255];
        let big = upscale_nearest(&px, 2, 4, 4);
        let at = |x: usize, y: usize| &big[(y * 4 + x) * 4..(y * 4 + x) * 4 + 4];
        assert_eq!(at(1, 1), &[255, 0, 0, 255]);
        assert_eq!(at(2, 0), &[0, 255, 0, 255]);
        assert_eq!(at(0, 3), &[0, 0, 255, 255]);
        assert_eq!(at(3, 2), &[255, 255, 255, 255]);
        // Too few pixels: a blank image, no panic.
        assert_eq!(upscale_nearest(&px[..4], 2, 4, 4), vec![0; 64]);
    }
}
