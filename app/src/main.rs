//! The browser app (Leptos, client-side rendering). For now it shows the physics twin's camera
//! frame at rest, computed in wasm by `scr-core`.

use leptos::prelude::*;
use scr_core::twin::{Twin, TwinConfig};

#[component]
fn App() -> impl IntoView {
    let mut twin = Twin::new(TwinConfig::default(), 0).expect("default twin config is valid");
    let obs = twin.observe();
    let bright = obs.image.iter().filter(|&&v| v > 128).count();
    view! {
        <main>
            <h1>"SCR latent control"</h1>
            <p>{format!("Twin camera at rest: {bright} bright pixels of {}", obs.image.len())}</p>
        </main>
    }
}

fn main() {
    leptos::mount::mount_to_body(App);
}
