//! `scr eval-model`'s stability probe: the ten-minute rest hold and the return from slider
//! excursions (`scr_core::train::stability`), printed, tabulated and drawn.

use std::fmt::Write as _;
use std::path::Path;

use indicatif::ProgressBar;
use scr_core::model::LatentModel;
use scr_core::train::{Dataset, StabilityReport, StabilitySettings, stability_probe};

use crate::evaluate::figures::{Panel, Series, lines};
use crate::fsio;

/// Runs the probe for `minutes` from the first rest frame of `data`, prints the verdict,
/// writes the table and figure into `out` if given; returns whether the model passed.
pub fn run(model: &LatentModel, data: &Dataset, minutes: f64, out: Option<&Path>) -> anyhow::Result<bool> {
    let rest = rest_frame(data)?;
    let mut settings = StabilitySettings::for_inputs(model.config().actuation_dim);
    settings.steps = (minutes * 60.0 / model.config().dt).round().max(1.0) as usize;
    let spinner = ProgressBar::new_spinner().with_message(format!(
        "stability probe: {minutes} min at rest and after {} excursions",
        settings.excursions.len()
    ));
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let report = stability_probe(model, rest, &settings)?;
    spinner.finish_and_clear();
    print(&report, minutes);
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)?;
        fsio::write_atomic(&dir.join("stability.csv"), csv(&report).as_bytes())?;
        figure(dir, &report, minutes)?;
    }
    Ok(report.passed())
}

/// The recording's first rest frame (`trajectory_time == 0`): what the robot looks like at rest.
fn rest_frame(data: &Dataset) -> anyhow::Result<&[f32]> {
    if data.rest_frames == 0 {
        anyhow::bail!(
            "the recording has no rest frame (trajectory_time 0) to start the stability probe from; pass --hold-minutes 0"
        );
    }
    Ok(&data.frames[..data.frame_len])
}

fn kpa(p: &[f64]) -> String {
    p.iter()
        .map(|v| format!("{:.0}", v * 100.0))
        .collect::<Vec<_>>()
        .join("/")
}

fn print(r: &StabilityReport, minutes: f64) {
    let rest = r.rest();
    println!(
        "  stability, {minutes} min from the rest frame (distances in latent stds, std {:.4}):",
        r.latent_std
    );
    println!(
        "    at rest: at most {:.2}, at the end {:.2}",
        rest.max_stds, rest.final_stds
    );
    let worst = r.traces[1..]
        .iter()
        .max_by(|a, b| a.final_stds.total_cmp(&b.final_stds));
    if let Some(w) = worst {
        let peak = r.traces[1..].iter().map(|t| t.max_stds).fold(0.0, f64::max);
        println!(
            "    after {} excursions of {:.0} s: largest {:.1}, worst end {:.2} (after {} kPa)",
            r.traces.len() - 1,
            r.settings.excursion_steps as f64 * 0.02,
            peak,
            w.final_stds,
            kpa(w.excursion.as_deref().unwrap_or_default())
        );
    }
    match r.failures().as_slice() {
        [] => println!("    holds still: yes"),
        f => {
            println!("    holds still: NO");
            for line in f.iter().take(4) {
                println!("      {line}");
            }
            if f.len() > 4 {
                println!("      and {} more", f.len() - 4);
            }
        }
    }
}

/// One row per probe row: the excursion (kPa per channel), largest and final distance.
fn csv(r: &StabilityReport) -> String {
    let mut s = String::from("row,excursion_kpa,max_stds,final_stds\n");
    for (i, t) in r.traces.iter().enumerate() {
        let what = t.excursion.as_deref().map_or("rest".into(), kpa);
        let _ = writeln!(s, "{i},{what},{:e},{:e}", t.max_stds, t.final_stds);
    }
    s
}

/// Distance over time, log scale: the rest row and every excursion.
fn figure(dir: &Path, r: &StabilityReport, minutes: f64) -> anyhow::Result<()> {
    let every = r.settings.sample_every as f64 * 0.02;
    // The excursions first, the rest row last: drawn on top of them.
    let series = r
        .traces
        .iter()
        .enumerate()
        .skip(1)
        .chain(std::iter::once((0, &r.traces[0])))
        .map(|(i, t)| Series {
            label: if i == 0 {
                "rest".into()
            } else if i == 1 {
                "after an excursion".into()
            } else {
                String::new()
            },
            points: t
                .stds
                .iter()
                .enumerate()
                .map(|(k, v)| ((k + 1) as f64 * every, v.max(1e-4)))
                .collect(),
            colour: if i == 0 { 0 } else { 1 },
            dashed: i > 0,
        })
        .collect();
    let panel = Panel {
        title: format!(
            "{}: {minutes} min at rest, and after 5 s at each corner of the slider box or one channel's end",
            r.model
        ),
        x: "time (s)".into(),
        y: "distance from rest (latent stds)".into(),
        log_y: true,
        series,
    };
    lines(dir, "stability", &[panel])
}
