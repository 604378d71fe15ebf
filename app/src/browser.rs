//! Thin browser glue: canvases, storage, files, time. Everything that decides something lives
//! in the plain-Rust modules; these functions only move bytes to and from the page.

use std::cell::RefCell;

use wasm_bindgen::{Clamped, JsCast, JsValue};

use crate::library::{Library, STORAGE_KEY};
use crate::live::{Overlay, to_canvas};
use crate::plot::Frame;

/// `performance.now()`, ms.
pub fn now_ms() -> f64 {
    web_sys::window()
        .and_then(|w| w.performance())
        .map_or(0.0, |p| p.now())
}

/// Milliseconds since the epoch.
pub fn epoch_ms() -> f64 {
    js_sys::Date::now()
}

fn document() -> Option<web_sys::Document> {
    web_sys::window().and_then(|w| w.document())
}

/// The 2-D context of canvas `id`, with its size.
pub fn context(id: &str) -> Option<(web_sys::CanvasRenderingContext2d, f64, f64)> {
    let canvas = document()?
        .get_element_by_id(id)?
        .dyn_into::<web_sys::HtmlCanvasElement>()
        .ok()?;
    let ctx = canvas
        .get_context("2d")
        .ok()??
        .dyn_into::<web_sys::CanvasRenderingContext2d>()
        .ok()?;
    Some((ctx, canvas.width() as f64, canvas.height() as f64))
}

thread_local! {
    static SCRATCH: RefCell<Option<web_sys::HtmlCanvasElement>> = const { RefCell::new(None) };
}

/// Draws `side x side` RGBA pixels scaled to fill canvas `id` (nearest neighbour).
pub fn put_image(id: &str, rgba: &[u8], side: u32) {
    let Some((ctx, w, h)) = context(id) else {
        return;
    };
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.is_none() {
            *s = document()
                .and_then(|d| d.create_element("canvas").ok())
                .and_then(|e| e.dyn_into::<web_sys::HtmlCanvasElement>().ok());
        }
        let Some(scratch) = s.as_ref() else {
            return;
        };
        scratch.set_width(side);
        scratch.set_height(side);
        let Some(sctx) = scratch
            .get_context("2d")
            .ok()
            .flatten()
            .and_then(|c| c.dyn_into::<web_sys::CanvasRenderingContext2d>().ok())
        else {
            return;
        };
        if let Ok(img) = web_sys::ImageData::new_with_u8_clamped_array_and_sh(Clamped(rgba), side, side) {
            let _ = sctx.put_image_data(&img, 0.0, 0.0);
            ctx.set_image_smoothing_enabled(false);
            let _ = ctx.draw_image_with_html_canvas_element_and_dw_and_dh(scratch, 0.0, 0.0, w, h);
        }
    });
}

/// Draws grayscale uint8 pixels on canvas `id`.
pub fn put_gray_u8(id: &str, px: &[u8], side: u32) {
    let rgba: Vec<u8> = px.iter().flat_map(|&g| [g, g, g, 255]).collect();
    put_image(id, &rgba, side);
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
    /// Values at `x = 0, 1, ...`.
    pub values: &'a [f64],
    /// CSS colour.
    pub colour: &'a str,
    /// Dashed (e.g. measured next to commanded).
    pub dashed: bool,
}

/// Clears canvas `id` and draws `lines` fitted to it, with a vertical marker at `marker`.
pub fn plot(id: &str, lines: &[Line], marker: Option<f64>, label: &str) {
    let Some((ctx, w, h)) = context(id) else {
        return;
    };
    ctx.clear_rect(0.0, 0.0, w, h);
    let series: Vec<&[f64]> = lines.iter().map(|l| l.values).collect();
    let f = Frame::fit((w, h), 14.0, &series);
    ctx.set_stroke_style_str("#444");
    ctx.set_line_width(1.0);
    ctx.stroke_rect(f.margin, f.margin, w - 2.0 * f.margin, h - 2.0 * f.margin);
    ctx.set_fill_style_str("#999");
    ctx.set_font("11px system-ui");
    let _ = ctx.fill_text(&format!("{label}  [{:.3}, {:.3}]", f.y.0, f.y.1), f.margin + 2.0, 11.0);
    for l in lines {
        let pts = f.polyline(l.values);
        ctx.set_stroke_style_str(l.colour);
        ctx.set_line_width(1.5);
        let dash = js_sys::Array::new();
        if l.dashed {
            dash.push(&JsValue::from(4.0));
            dash.push(&JsValue::from(3.0));
        }
        let _ = ctx.set_line_dash(&dash);
        ctx.begin_path();
        for (i, (x, y)) in pts.iter().enumerate() {
            if i == 0 {
                ctx.move_to(*x, *y);
            } else {
                ctx.line_to(*x, *y);
            }
        }
        ctx.stroke();
    }
    let _ = ctx.set_line_dash(&js_sys::Array::new());
    if let Some(m) = marker {
        let (x, _) = f.point(m, 0.0);
        ctx.set_stroke_style_str("#ddd");
        ctx.begin_path();
        ctx.move_to(x, f.margin);
        ctx.line_to(x, h - f.margin);
        ctx.stroke();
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
    storage()?
        .set_item(STORAGE_KEY, &lib.to_json())
        .map_err(|e| format!("browser storage refused the library (full?): {e:?}; export it to a file"))
}

/// Offers `bytes` as a download named `name`.
pub fn download(name: &str, bytes: &[u8], mime: &str) -> Result<(), String> {
    let arr = js_sys::Uint8Array::from(bytes);
    let parts = js_sys::Array::of1(&arr);
    let opts = web_sys::BlobPropertyBag::new();
    opts.set_type(mime);
    let blob = web_sys::Blob::new_with_u8_array_sequence_and_options(&parts, &opts)
        .map_err(|e| format!("{e:?}"))?;
    let url = web_sys::Url::create_object_url_with_blob(&blob).map_err(|e| format!("{e:?}"))?;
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

/// The bytes of the first file chosen in a file input.
pub async fn read_file(input: &web_sys::HtmlInputElement) -> Result<(String, Vec<u8>), String> {
    let file = input
        .files()
        .and_then(|f| f.get(0))
        .ok_or("no file chosen")?;
    let buf = wasm_bindgen_futures::JsFuture::from(file.array_buffer())
        .await
        .map_err(|e| format!("{}: {e:?}", file.name()))?;
    Ok((file.name(), js_sys::Uint8Array::new(&buf).to_vec()))
}

/// The page's `location.search` and origin.
pub fn location() -> (String, String) {
    let loc = web_sys::window().map(|w| w.location());
    let search = loc.as_ref().and_then(|l| l.search().ok()).unwrap_or_default();
    let origin = loc.as_ref().and_then(|l| l.origin().ok()).unwrap_or_default();
    (search, origin)
}

/// Waits `ms` milliseconds (a `setTimeout` promise) without blocking the page.
pub async fn sleep_ms(ms: i32) {
    let promise = js_sys::Promise::new(&mut |resolve, _| {
        if let Some(w) = web_sys::window() {
            let _ = w.set_timeout_with_callback_and_timeout_and_arguments_0(&resolve, ms);
        }
    });
    let _ = wasm_bindgen_futures::JsFuture::from(promise).await;
}
