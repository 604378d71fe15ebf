//! Fetching files served next to the page (the shipped models).

use wasm_bindgen::JsCast;
use wasm_bindgen_futures::JsFuture;

/// What a fetch that got no answer at all says (the callers add what to do about it).
pub const NETWORK_FAILED: &str = "the network request failed";

/// The bytes at `url`, or a message naming it: its HTTP status, or [`NETWORK_FAILED`] with
/// the browser's words (its whole error goes to the console).
pub async fn bytes(url: &str) -> Result<Vec<u8>, String> {
    let window = web_sys::window().ok_or("no window")?;
    let resp = JsFuture::from(window.fetch_with_str(url))
        .await
        .map_err(|e| format!("{url}: {NETWORK_FAILED} ({})", crate::browser::js_error(&e)))?;
    let resp: web_sys::Response = resp.dyn_into().map_err(|_| format!("{url}: not a response"))?;
    if !resp.ok() {
        return Err(format!("{url}: HTTP {}", resp.status()));
    }
    let read = |e: wasm_bindgen::JsValue| format!("{url} broke off while loading: {}", crate::browser::js_error(&e));
    let buf = JsFuture::from(resp.array_buffer().map_err(read)?).await.map_err(read)?;
    Ok(js_sys::Uint8Array::new(&buf).to_vec())
}
