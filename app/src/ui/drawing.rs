//! The drawing canvas: paint the robot's shape (brush, eraser, clear, start from a saved
//! state), save it as a target.

use leptos::prelude::*;

use super::Shared;
use crate::browser;
use crate::drawing::{Drawing, Tool};
use crate::library::EntryKind;

fn redraw(sh: &Shared) {
    let d = sh.targets.drawing.read_value();
    let px: Vec<u8> = d.pixels.iter().map(|v| (v * 255.0).round() as u8).collect();
    browser::put_frame_u8("draw-canvas", &px);
}

/// Loads library entry `id`'s image into the drawing.
pub fn start_from(sh: &Shared, id: u64) -> Result<(), ()> {
    let Some(e) = sh.targets.library.with_untracked(|l| l.get(id).cloned()) else {
        return Err(());
    };
    let bg = sh.targets.drawing.read_value().background;
    match Drawing::from_image(e.image(), e.shape()[1], bg) {
        Ok(d) => {
            *sh.targets.drawing.write_value() = d;
            redraw(sh);
            sh.say(false, format!("drawing from `{}`", e.label));
            Ok(())
        }
        Err(err) => {
            sh.say(true, err);
            Err(())
        }
    }
}

/// "save drawing": the canvas as a static target in the library (an empty one is refused).
fn save_drawing(sh: Shared) {
    let d = sh.targets.drawing.read_value().clone();
    if d.is_empty() {
        sh.say(true, "the drawing is empty: paint the robot's shape first");
        return;
    }
    let label = sh.targets.library.with_untracked(|l| l.fresh_label("drawing"));
    sh.edit_library(|lib| {
        lib.add(
            &label,
            browser::epoch_ms(),
            EntryKind::Drawing {
                shape: [1, d.side, d.side],
                image: d.pixels.clone(),
            },
        )
        .map(|_| format!("saved `{label}` (use it as a target in Planning)"))
    });
}

/// The drawing panel: canvas, brush and eraser, "save drawing".
pub fn section(sh: Shared) -> impl IntoView {
    let tool = RwSignal::new(Tool::Brush);
    let radius = RwSignal::new(1.5f64);
    let intensity = RwSignal::new(0.85f64);
    let painting = RwSignal::new(false);
    {
        Effect::new(move |_| redraw(&sh));
    }
    let paint = {
        move |x: f64, y: f64| {
            {
                let mut d = sh.targets.drawing.write_value();
                let (gx, gy) = d.to_grid(x, y, 256.0, 256.0);
                d.paint(
                    gx,
                    gy,
                    radius.get_untracked() as f32,
                    tool.get_untracked(),
                    intensity.get_untracked() as f32,
                );
            }
            redraw(&sh);
        }
    };
    let down = {
        move |ev: leptos::ev::PointerEvent| {
            painting.set(true);
            paint(ev.offset_x() as f64, ev.offset_y() as f64);
        }
    };
    let moved = move |ev: leptos::ev::PointerEvent| {
        if painting.get_untracked() {
            paint(ev.offset_x() as f64, ev.offset_y() as f64);
        }
    };
    let up = {
        move |_| {
            painting.set(false);
            sh.targets.drawing.write_value().end_stroke();
        }
    };
    let leave = up;
    let clear = {
        move |_| {
            sh.targets.drawing.write_value().clear();
            redraw(&sh);
        }
    };
    let save = move |_| save_drawing(sh);
    let library = sh.targets.library;
    let sh_from = sh;
    view! {
        <section class="panel" id="drawing">
            <h2>"Draw a target"</h2>
            <p class="help" id="help-drawing">"Paint the pose you want the robot in, as the camera sees it, and save it as a target."</p>
            <div class="draw">
                <canvas id="draw-canvas" width="256" height="256"
                    on:pointerdown=down on:pointermove=moved on:pointerup=up on:pointerleave=leave></canvas>
                <div class="tools">
                    <label><input type="radio" name="tool" checked on:change=move |_| tool.set(Tool::Brush) />" brush"</label>
                    <label><input type="radio" name="tool" id="eraser" on:change=move |_| tool.set(Tool::Eraser) />" eraser"</label>
                    <label>"size "<input type="range" min="0.5" max="4" step="0.5" prop:value=move || radius.get()
                        on:input=move |ev| radius.set(event_target_value(&ev).parse().unwrap_or(1.5)) /></label>
                    <label>"brightness "<input type="range" min="0.3" max="1" step="0.05" prop:value=move || intensity.get()
                        on:input=move |ev| intensity.set(event_target_value(&ev).parse().unwrap_or(0.85)) /></label>
                    <button id="draw-clear" on:click=clear>"clear"</button>
                    <label>"start from "
                        <select on:change=move |ev| {
                            if let Ok(id) = event_target_value(&ev).parse::<u64>() {
                                let _ = start_from(&sh_from, id);
                            }
                        }>
                            <option value="">"—"</option>
                            {move || library.get().entries.into_iter().map(|e| view! { <option value=e.id.to_string()>{e.label.clone()}</option> }).collect_view()}
                        </select>
                    </label>
                    <button id="draw-save" on:click=save>"save drawing"</button>
                    <p class="legend">"Paint the robot bright on the dark background, base at the top, as the camera sees it."</p>
                </div>
            </div>
        </section>
    }
}
