//! Tests of the page glue in a real browser (wasm-bindgen-test in headless Chromium): browser
//! storage keeps the library and never loses an unreadable one, images land on canvases pixel
//! for pixel, plots draw inside their frame. Run by `./test.sh` (`wasm-bindgen-test-runner`
//! with chromedriver).

use wasm_bindgen::JsCast;
use wasm_bindgen_test::*;

use crate::browser;
use crate::library::{EntryKind, Library, STORAGE_KEY};

wasm_bindgen_test_configure!(run_in_browser);

fn canvas(id: &str, w: u32, h: u32) -> web_sys::HtmlCanvasElement {
    let doc = web_sys::window().unwrap().document().unwrap();
    if let Some(old) = doc.get_element_by_id(id) {
        old.remove();
    }
    let c: web_sys::HtmlCanvasElement = doc.create_element("canvas").unwrap().dyn_into().unwrap();
    c.set_id(id);
    c.set_width(w);
    c.set_height(h);
    doc.body().unwrap().append_child(&c).unwrap();
    c
}

fn pixels(id: &str) -> Vec<u8> {
    let (ctx, w, h) = browser::context(id).unwrap();
    ctx.get_image_data(0.0, 0.0, w, h).unwrap().data().to_vec()
}

#[wasm_bindgen_test]
fn the_library_survives_in_browser_storage_and_an_unreadable_one_is_kept() {
    let storage = web_sys::window().unwrap().local_storage().unwrap().unwrap();
    storage.remove_item(STORAGE_KEY).unwrap();
    assert_eq!(browser::load_library().unwrap(), Library::new());
    let mut lib = Library::new();
    lib.add(
        "drawn",
        1.0,
        EntryKind::Drawing {
            shape: [1, 2, 2],
            image: vec![0.0, 0.5, 1.0, 0.25],
        },
    )
    .unwrap();
    browser::save_library(&lib).unwrap();
    assert_eq!(browser::load_library().unwrap(), lib);
    // Something else under our key: an error that says so, and the text stays untouched.
    storage.set_item(STORAGE_KEY, "{\"version\": 99}").unwrap();
    let e = browser::load_library().unwrap_err();
    assert!(e.contains("version 99") && e.contains("left untouched"), "{e}");
    assert_eq!(storage.get_item(STORAGE_KEY).unwrap().unwrap(), "{\"version\": 99}");
    storage.remove_item(STORAGE_KEY).unwrap();
}

#[wasm_bindgen_test]
fn images_are_drawn_nearest_neighbour_to_the_canvas_size() {
    canvas("t-img", 8, 8);
    // A 2x2 image: top-left black, top-right white, bottom row mid gray.
    browser::put_frame_u8("t-img", &[0, 255, 128, 128]);
    let px = pixels("t-img");
    let at = |x: usize, y: usize| px[(y * 8 + x) * 4];
    assert_eq!(at(0, 0), 0);
    assert_eq!(at(3, 3), 0);
    assert_eq!(at(4, 0), 255);
    assert_eq!(at(7, 3), 255);
    assert_eq!(at(1, 5), 128);
    assert_eq!(px[3], 255, "opaque");
}

#[wasm_bindgen_test]
fn plots_draw_their_lines_inside_the_axes_with_a_legend() {
    canvas("t-plot", 320, 160);
    let a = [0.0, 1.0, 0.5, 2.0];
    let b = [2.0, 1.5, 1.0, 0.0];
    browser::plot(
        "t-plot",
        &[
            browser::Line {
                values: &a,
                colour: "#ff0000",
                dashed: false,
                name: "p1",
            },
            browser::Line {
                values: &b,
                colour: "#00ff00",
                dashed: true,
                name: "",
            },
        ],
        Some(2.0),
        &browser::Axes {
            title: "test",
            y: "kPa",
            dt: 0.02,
            unnamed: "p",
            marks: &[],
        },
    );
    let px = pixels("t-plot");
    let is = |x: usize, y: usize, f: &dyn Fn(u8, u8, u8) -> bool| {
        let i = (y * 320 + x) * 4;
        f(px[i], px[i + 1], px[i + 2])
    };
    let all = |f: &dyn Fn(u8, u8, u8) -> bool| -> Vec<(usize, usize)> {
        (0..160)
            .flat_map(|y| (0..320).map(move |x| (x, y)))
            .filter(|&(x, y)| is(x, y, f))
            .collect()
    };
    let red = all(&|r, g, b| r > 200 && g < 60 && b < 60);
    let green = all(&|r, g, b| g > 200 && r < 60 && b < 60);
    assert!(red.len() > 60, "the solid line is drawn ({} red pixels)", red.len());
    assert!(
        green.len() > 30,
        "the dashed line is drawn ({} green pixels)",
        green.len()
    );
    // The axes take the left 46 px (y ticks) and the bottom 26 px (time ticks): the lines
    // stay right of and above them.
    assert!(green.iter().all(|&(x, y)| x > 40 && y < 140), "{green:?}");
    // Tick labels and the title are drawn in gray text.
    let text = all(&|r, g, b| r == g && g == b && r > 120 && r < 200);
    assert!(text.len() > 50, "labels drawn ({} gray pixels)", text.len());
}

/// The WebGPU path against the CPU path, in the browser: the same model, copied to WebGPU,
/// steps and decodes what the CPU backend computes (the live view's batch-1 frames with the
/// VON overlay, and a plan preview of more than one batch). Needs WebGPU in the test browser:
/// `app/webdriver.json` starts Chromium with SwiftShader's software adapter (TOOLCHAIN.md).
#[cfg(feature = "webgpu")]
#[wasm_bindgen_test]
async fn webgpu_computes_what_the_cpu_computes() {
    use burn::prelude::*;
    use scr_core::model::{LatentModel, ModelConfig};

    use crate::backend::{Backend, init_webgpu};
    use crate::live::LiveModel;
    use crate::planner::decode_preview;

    let gpu = init_webgpu()
        .await
        .expect("WebGPU in the test browser (SwiftShader flags)");
    assert!(!gpu.adapter.is_empty());
    let model = LatentModel::new(ModelConfig::preset("von").unwrap(), 3, &Device::flex()).unwrap();
    let rest: Vec<f32> = (0..1024).map(|i| if i % 32 == 16 { 0.9 } else { 0.05 }).collect();
    let mut cpu = LiveModel::new("von", model.clone(), &rest).unwrap();
    let mut web = LiveModel::new("von", model.clone(), &rest).unwrap();
    web.move_to(Backend::WebGpu, &gpu.device);
    for (k, p) in [[0.0, 0.5, 0.0, 0.5], [0.3, 0.0, 0.6, 0.1]].iter().enumerate() {
        cpu.advance(p, 5 + k).unwrap();
        web.advance(p, 5 + k).unwrap();
        cpu.sync().unwrap();
        assert!(web.sync().is_err(), "a WebGPU readback is not ready at once");
        web.advance(p, 0).unwrap();
        let frame = web.readout().read().await.unwrap();
        web.apply(frame);
        let diff = |a: &[f32], b: &[f32]| {
            assert_eq!(a.len(), b.len());
            a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        };
        assert!(
            diff(&cpu.latent, &web.latent) < 1e-4,
            "latents {:?} vs {:?}",
            cpu.latent,
            web.latent
        );
        assert!(
            diff(&cpu.image, &web.image) < 1e-3,
            "images differ by {}",
            diff(&cpu.image, &web.image)
        );
        let (a, b) = (cpu.overlay().unwrap(), web.overlay().unwrap());
        for (p, q) in a.centres.iter().zip(&b.centres).chain(a.forces.iter().zip(&b.forces)) {
            assert!(
                (p.0 - q.0).abs() < 1e-3 && (p.1 - q.1).abs() < 1e-3,
                "overlay {p:?} vs {q:?}"
            );
        }
    }
    // A 70-frame preview (two batches).
    let l = model.config().latent_dim;
    let path: Vec<Vec<f32>> = (0..70)
        .map(|k| (0..2 * l).map(|i| ((k * 7 + i * 3) % 11) as f32 / 5.0 - 1.0).collect())
        .collect();
    let on_cpu = decode_preview(&model, &path, &Device::flex()).await.unwrap();
    let on_gpu = decode_preview(&model.clone().to_device(&gpu.device), &path, &gpu.device)
        .await
        .unwrap();
    assert_eq!(on_cpu.len(), 70 * 1024);
    let worst = on_cpu.iter().zip(&on_gpu).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
    assert!(worst <= 1, "preview frames differ by {worst} grey levels");
}
