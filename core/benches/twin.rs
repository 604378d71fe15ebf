//! Real-time factor of the physics twin, with and without rendering the camera.
//!
//! `cargo bench -p scr-core --bench twin` prints simulated seconds per wall-clock second
//! (the requirement is at least 200x including rendering). Not a pass/fail test.

use std::hint::black_box;
use std::time::Instant;

use scr_core::twin::{Camera, CameraParams, FRAME_DT, Observation, Twin, TwinConfig};

fn drive(twin: &mut Twin, k: usize) {
    // A busy excitation: every input moving.
    let t = k as f64 * FRAME_DT;
    let p = std::array::from_fn(|c| 0.43 + 0.4 * (t * (1.0 + 0.37 * c as f64)).sin());
    twin.command(p).expect("finite command");
}

fn measure(label: &str, frames: usize, mut frame: impl FnMut(usize)) -> f64 {
    for k in 0..frames / 10 {
        frame(k); // warm-up
    }
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        for k in 0..frames {
            frame(k);
        }
        best = best.min(start.elapsed().as_secs_f64());
    }
    let rtf = frames as f64 * FRAME_DT / best;
    println!(
        "{label:<44} {:>8.1} us/frame   {rtf:>7.0}x real time",
        best / frames as f64 * 1e6
    );
    rtf
}

fn main() {
    let frames = 5000;
    println!(
        "twin real-time factor (best of 5 runs of {frames} frames = {} s simulated)",
        frames as f64 * FRAME_DT
    );
    let mut twin = Twin::new(TwinConfig::default(), 0).expect("default config");
    measure("physics + pressure loop (no rendering)", frames, |k| {
        drive(&mut twin, k);
        twin.advance();
        black_box(twin.measure());
    });
    let mut twin = Twin::new(TwinConfig::default(), 0).expect("default config");
    let mut obs = Observation::default();
    let rtf = measure("physics + 32x32 camera (4x4 supersampling)", frames, |k| {
        drive(&mut twin, k);
        twin.advance();
        twin.observe_into(&mut obs);
        black_box(&obs.image);
    });
    let mut twin = Twin::new(TwinConfig::default(), 0).expect("default config");
    let mut big = Camera::new(CameraParams {
        resolution: 256,
        supersampling: 2,
        ..CameraParams::default()
    })
    .expect("display camera");
    measure("physics + 256x256 display render", frames / 5, |k| {
        drive(&mut twin, k);
        twin.advance();
        black_box(twin.render_with(&mut big));
    });
    println!(
        "requirement: >= 200x real time including rendering -> {}",
        if rtf >= 200.0 { "met" } else { "NOT met" }
    );
}
