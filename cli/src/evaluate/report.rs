//! The report: CSVs, figures and `report.md` from whatever cells the output folder holds
//! (each study rewrites it when it ends, so a partial evaluation still reports what it has).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use scr_core::control::CONTROL_PRESETS;

use super::ablation::AblationCell;
use super::cells::{Cells, Outcome};
use super::control::{ControlCell, LoopStats, Trace};
use super::figures::{self, Panel, Series};
use super::stress::{StressCell, TESTS};
use super::write;

/// The paper's numbers (Sec. V-B, V-C), for the side-by-side tables.
pub mod paper {
    /// Overall control image MSE: VON, Koopman + ABCD.
    pub const OVERALL: [(&str, f64); 2] = [("von", 9.80e-3), ("koopman_abcd", 1.03e-2)];
    /// Control image MSE excluding upswing.
    pub const EXCL_UPSWING: [(&str, f64); 6] = [
        ("koopman", 1.28e-2),
        ("koopman_abcd", 5.45e-3),
        ("mlp", 1.25e-2),
        ("mlp_abcd", 1.03e-2),
        ("oscillator", 9.60e-3),
        ("von", 6.55e-3),
    ];
    /// Ablation study: (who, pressure MAE kPa, multi-step MSE).
    pub const ABLATION: [(&str, f64, f64); 3] = [
        ("full VON", 15.44, 1.71e-3),
        ("mean of the seven ablations", 22.08, 4.92e-3),
        ("Koopman + ABCD", 13.79, 5.23e-4),
    ];
}

/// The plain/ABCD pairs of the paper's comparison.
const PAIRS: [(&str, &str); 3] = [("koopman", "koopman_abcd"), ("mlp", "mlp_abcd"), ("oscillator", "von")];

fn mean(v: &[f64]) -> Option<f64> {
    let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    (!f.is_empty()).then(|| f.iter().sum::<f64>() / f.len() as f64)
}

fn sci(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2e}"))
}

fn split_key(key: &str) -> (String, String) {
    let (a, b) = key.split_once("__").unwrap_or((key, ""));
    (a.to_owned(), b.to_owned())
}

/// The control table: per model, the mean image MSE per type, overall and excluding upswing.
pub struct ControlTable {
    /// Models in order.
    pub models: Vec<String>,
    /// Types present, in the paper's order.
    pub kinds: Vec<String>,
    /// `(model, kind)` -> image MSEs.
    pub mse: BTreeMap<(String, String), Vec<f64>>,
    /// `(model, kind)` -> baselines.
    pub baseline: BTreeMap<(String, String), Vec<f64>>,
}

impl ControlTable {
    fn new(cells: &[(String, Outcome<ControlCell>)]) -> Self {
        let mut t = Self {
            models: Vec::new(),
            kinds: Vec::new(),
            mse: BTreeMap::new(),
            baseline: BTreeMap::new(),
        };
        for (_, o) in cells {
            if let Some(c) = &o.value {
                if !t.models.contains(&c.model) {
                    t.models.push(c.model.clone());
                }
                if !t.kinds.contains(&c.kind) {
                    t.kinds.push(c.kind.clone());
                }
                t.mse
                    .entry((c.model.clone(), c.kind.clone()))
                    .or_default()
                    .push(c.image_mse);
                t.baseline
                    .entry((c.model.clone(), c.kind.clone()))
                    .or_default()
                    .push(c.baseline_mse);
            }
        }
        t.kinds
            .sort_by_key(|k| CONTROL_PRESETS.iter().position(|p| p == k).unwrap_or(99));
        t.models.sort_by_key(|m| {
            ["koopman", "koopman_abcd", "mlp", "mlp_abcd", "oscillator", "von"]
                .iter()
                .position(|p| p == m)
                .unwrap_or(99)
        });
        t
    }

    /// Mean over a model's trajectories of the given kinds (all trajectories weigh the same, as
    /// the paper averages over trajectories).
    pub fn over(&self, model: &str, keep: impl Fn(&str) -> bool) -> Option<f64> {
        let all: Vec<f64> = self
            .mse
            .iter()
            .filter(|((m, k), _)| m == model && keep(k))
            .flat_map(|(_, v)| v.iter().copied())
            .collect();
        mean(&all)
    }

    fn markdown(&self) -> String {
        let mut s = String::from("| model |");
        for k in &self.kinds {
            let _ = write!(s, " {k} |");
        }
        s.push_str(" all | excluding upswing |\n|---|");
        s.push_str(&"---|".repeat(self.kinds.len() + 2));
        s.push('\n');
        for m in &self.models {
            let _ = write!(s, "| {m} |");
            for k in &self.kinds {
                let _ = write!(
                    s,
                    " {} |",
                    sci(self.mse.get(&(m.clone(), k.clone())).and_then(|v| mean(v)))
                );
            }
            let _ = writeln!(
                s,
                " {} | {} |",
                sci(self.over(m, |_| true)),
                sci(self.over(m, |k| k != "upswing"))
            );
        }
        let _ = write!(s, "| *rest baseline* |");
        for k in &self.kinds {
            let b: Vec<f64> = self
                .baseline
                .iter()
                .filter(|((_, kk), _)| kk == k)
                .flat_map(|(_, v)| v.iter().copied())
                .collect();
            let _ = write!(s, " {} |", sci(mean(&b)));
        }
        s.push_str(" | |\n");
        s
    }
}

fn control_csv(cells: &[(String, Outcome<ControlCell>)]) -> anyhow::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "model",
        "kind",
        "trajectory",
        "status",
        "image_mse",
        "baseline_mse",
        "frames",
        "tip_error_mm",
        "steps",
        "rate_limited_steps",
        "plan_s",
        "exec_s",
        "score_s",
        "reason",
    ])?;
    for (key, o) in cells {
        let f = |v: f64| format!("{v:.6e}");
        match (&o.value, &o.failed) {
            (Some(c), _) => w.write_record([
                c.model.clone(),
                c.kind.clone(),
                c.trajectory.clone(),
                "ok".into(),
                f(c.image_mse),
                f(c.baseline_mse),
                c.frames.to_string(),
                c.tip_error_mm.map(|v| format!("{v:.3}")).unwrap_or_default(),
                c.steps.to_string(),
                c.rate_limited_steps.to_string(),
                format!("{:.3}", c.plan_s),
                format!("{:.3}", c.exec_s),
                format!("{:.3}", c.score_s),
                String::new(),
            ])?,
            (None, reason) => {
                let (m, t) = split_key(key);
                w.write_record([
                    m,
                    String::new(),
                    t,
                    "failed".into(),
                    String::new(),
                    String::new(),
                    String::new(),
                    String::new(),
                    String::new(),
                    String::new(),
                    String::new(),
                    String::new(),
                    String::new(),
                    reason.clone().unwrap_or_default(),
                ])?;
            }
        }
    }
    Ok(String::from_utf8(w.into_inner()?)?)
}

fn failures<T>(cells: &[(String, Outcome<T>)]) -> String {
    let failed: Vec<String> = cells
        .iter()
        .filter(|(_, o)| o.value.is_none())
        .map(|(k, o)| format!("- `{k}`: {}", o.failed.clone().unwrap_or_default()))
        .collect();
    if failed.is_empty() {
        String::new()
    } else {
        format!(
            "\n**Failed cells** ({}; a rerun tries them again):\n\n{}\n",
            failed.len(),
            failed.join("\n")
        )
    }
}

fn control_section(out: &Path, study: &str, title: &str) -> anyhow::Result<Option<String>> {
    let cells: Vec<(String, Outcome<ControlCell>)> = Cells::new(out, study)?.all();
    if cells.is_empty() {
        return Ok(None);
    }
    write(out, &format!("{study}.csv"), &control_csv(&cells)?)?;
    let table = ControlTable::new(&cells);
    let mut s = format!(
        "## {title}\n\nImage MSE (pixels in [0, 1]) of the executed camera frames to the targets, mean over trajectories (`{study}.csv` has every trajectory). The rest baseline is what staying at rest would score at the same steps.\n\n"
    );
    s.push_str(&table.markdown());
    s.push_str(&failures(&cells));
    // Side by side with the paper.
    s.push_str("\nNext to the paper (real robot, Sec. V-B):\n\n| model | ours, all | paper, all | ours, excluding upswing | paper, excluding upswing |\n|---|---|---|---|---|\n");
    for m in &table.models {
        let p_all = paper::OVERALL.iter().find(|(n, _)| n == m).map(|x| x.1);
        let p_ex = paper::EXCL_UPSWING.iter().find(|(n, _)| n == m).map(|x| x.1);
        let _ = writeln!(
            s,
            "| {m} | {} | {} | {} | {} |",
            sci(table.over(m, |_| true)),
            sci(p_all),
            sci(table.over(m, |k| k != "upswing")),
            sci(p_ex)
        );
    }
    s.push_str(&claims(&table));
    s.push_str(&tip_table(&cells, &table.models));
    s.push_str(&timing(&cells));
    s.push_str(&fig5(out, study)?);
    Ok(Some(s))
}

/// Tip errors of the setpoint-normal trajectories: their targets are recorded frames whose
/// true tip the recording knows (the others are model decodes, with no true tip).
fn tip_table(cells: &[(String, Outcome<ControlCell>)], models: &[String]) -> String {
    let mut s = String::from(
        "\nTip-position error on `setpoint_normal` (targets recorded on the twin with their true tip; every scored frame, transients included), mm:\n\n| model | mean tip error (mm) |\n|---|---|\n",
    );
    let mut any = false;
    for m in models {
        let v: Vec<f64> = cells
            .iter()
            .filter_map(|(_, o)| o.value.as_ref())
            .filter(|c| &c.model == m && c.kind == "setpoint_normal")
            .filter_map(|c| c.tip_error_mm)
            .collect();
        if let Some(t) = mean(&v) {
            any = true;
            let _ = writeln!(s, "| {m} | {t:.1} |");
        }
    }
    if any { s } else { String::new() }
}

fn claims(t: &ControlTable) -> String {
    let mut s = String::from("\nThe paper's claims on this rig:\n\n");
    for (plain, abcd) in PAIRS {
        if let (Some(a), Some(b)) = (t.over(plain, |k| k != "upswing"), t.over(abcd, |k| k != "upswing")) {
            let _ = writeln!(
                s,
                "- {abcd} below {plain} (excluding upswing): **{}** ({b:.2e} vs {a:.2e})",
                if b < a { "holds" } else { "does not hold" }
            );
        }
    }
    let mut overall: Vec<(String, f64)> = t
        .models
        .iter()
        .filter_map(|m| Some((m.clone(), t.over(m, |_| true)?)))
        .collect();
    overall.sort_by(|a, b| a.1.total_cmp(&b.1));
    if overall.len() >= 2 {
        let best: Vec<&str> = overall[..2].iter().map(|x| x.0.as_str()).collect();
        let holds = best.contains(&"von") && best.contains(&"koopman_abcd");
        let _ = writeln!(
            s,
            "- the VON and Koopman + ABCD have the two lowest overall MSEs: **{}** (lowest: {})",
            if holds { "holds" } else { "does not hold" },
            overall
                .iter()
                .take(3)
                .map(|(m, v)| format!("{m} {v:.2e}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if t.kinds.iter().any(|k| k == "upswing") && t.kinds.len() > 1 {
        let per_kind: Vec<(String, f64)> = t
            .kinds
            .iter()
            .filter_map(|k| {
                let v: Vec<f64> = t
                    .mse
                    .iter()
                    .filter(|((_, kk), _)| kk == k)
                    .flat_map(|(_, v)| v.iter().copied())
                    .collect();
                Some((k.clone(), mean(&v)?))
            })
            .collect();
        let worst = per_kind
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|x| x.0.clone())
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "- upswing is the hardest type: **{}** (highest mean over models: {worst})",
            if worst == "upswing" { "holds" } else { "does not hold" }
        );
    }
    s
}

fn timing(cells: &[(String, Outcome<ControlCell>)]) -> String {
    let mut per: BTreeMap<String, (f64, f64, f64, usize)> = BTreeMap::new();
    for c in cells.iter().filter_map(|(_, o)| o.value.as_ref()) {
        let e = per.entry(c.model.clone()).or_default();
        e.0 += c.plan_s;
        e.1 += c.exec_s;
        e.2 += c.score_s;
        e.3 += 1;
    }
    let mut s = String::from(
        "\nWall time per stage (s, summed over a model's trajectories; cells cached by an earlier run keep their first timing):\n\n| model | trajectories | planning | execution | scoring |\n|---|---|---|---|---|\n",
    );
    let mut tot = (0.0, 0.0, 0.0);
    for (m, (p, e, sc, n)) in &per {
        let _ = writeln!(s, "| {m} | {n} | {p:.1} | {e:.1} | {sc:.1} |");
        tot = (tot.0 + p, tot.1 + e, tot.2 + sc);
    }
    let _ = writeln!(s, "| all | | {:.1} | {:.1} | {:.1} |", tot.0, tot.1, tot.2);
    s
}

fn fig5(out: &Path, study: &str) -> anyhow::Result<String> {
    let mut traces: Vec<(String, Outcome<Trace>)> = Cells::new(out, &format!("{study}_traces"))?.all();
    traces.sort_by_key(|(k, _)| CONTROL_PRESETS.iter().position(|p| p == k).unwrap_or(99));
    let mut s = String::new();
    for (_, o) in traces {
        let Some(t) = o.value else { continue };
        let stem = format!("{study}_{}", t.kind);
        trace_figures(out, &stem, &t)?;
        let _ = writeln!(
            s,
            "\n### {} ({}, {})\n\n![frames]({stem}_frames.png)\n\n![signals]({stem}_signals.png) ([SVG]({stem}_signals.svg))",
            t.kind, t.model, t.trajectory
        );
    }
    Ok(s)
}

/// The Fig. 5 figures of one run: `{stem}_frames.png` (targets over executed frames) and
/// `{stem}_signals.png/.svg` (latents predicted against encoded, pressures commanded against
/// measured).
pub fn trace_figures(out: &Path, stem: &str, t: &Trace) -> anyhow::Result<()> {
    let executed: Vec<Vec<f32>> = t
        .executed
        .iter()
        .map(|f| f.iter().map(|&v| v as f32 / 255.0).collect())
        .collect();
    figures::image_rows(
        out,
        &format!("{stem}_frames"),
        &format!(
            "{} on {}: targets (top) and executed frames (bottom)",
            t.model, t.trajectory
        ),
        &[
            ("target".into(), t.targets.iter().map(|x| x.1.clone()).collect()),
            ("executed".into(), executed),
        ],
        t.side,
    )?;
    let time = |i: usize| (i + 1) as f64 * t.dt;
    let dims = t.predicted.first().map_or(0, Vec::len).min(4);
    let mut lat = Vec::new();
    for d in 0..dims {
        lat.push(Series {
            label: format!("z{d}"),
            points: t
                .predicted
                .iter()
                .enumerate()
                .map(|(i, z)| (time(i), z[d] as f64))
                .collect(),
            colour: d,
            dashed: false,
        });
        lat.push(Series {
            label: String::new(),
            points: t
                .encoded
                .iter()
                .enumerate()
                .map(|(i, z)| (time(i), z[d] as f64))
                .collect(),
            colour: d,
            dashed: true,
        });
    }
    let mut pres = Vec::new();
    for c in 0..t.commanded.first().map_or(0, Vec::len) {
        pres.push(Series {
            label: format!("p{}", c + 1),
            points: t
                .commanded
                .iter()
                .enumerate()
                .map(|(i, p)| (time(i), p[c] * 100.0))
                .collect(),
            colour: c,
            dashed: false,
        });
        pres.push(Series {
            label: String::new(),
            points: t
                .measured
                .iter()
                .enumerate()
                .map(|(i, p)| (time(i), p[c] * 100.0))
                .collect(),
            colour: c,
            dashed: true,
        });
    }
    figures::lines(
        out,
        &format!("{stem}_signals"),
        &[
            Panel {
                title: format!(
                    "{}: latents, predicted (solid) and encoded from the executed frames (dashed)",
                    t.model
                ),
                x: "time (s)".into(),
                y: "latent".into(),
                log_y: false,
                series: lat,
            },
            Panel {
                title: "pressures, commanded (solid) and measured (dashed)".into(),
                x: "time (s)".into(),
                y: "kPa".into(),
                log_y: false,
                series: pres,
            },
        ],
    )?;
    Ok(())
}

fn ablation_section(out: &Path) -> anyhow::Result<Option<String>> {
    let cells: Vec<(String, Outcome<AblationCell>)> = Cells::new(out, "ablation")?.all();
    if cells.is_empty() {
        return Ok(None);
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "model",
        "group",
        "status",
        "pressure_mae_kpa",
        "setpoints",
        "multi_step_mse",
        "multi_step_mse_1s",
        "windows",
        "wall_s",
        "reason",
    ])?;
    let mut s = String::from(
        "## Ablation (Fig. 4b)\n\nPressure MAE of planned setpoints (from rest, `setpoint_normal`, the pressure held at the end against the recorded one) over the static states of the step recording, against the multi-step image MSE over 0.5 s from validation windows (`ablation.csv`).\n\n| model | group | pressure MAE (kPa) | multi-step MSE 0.5 s | 1 s |\n|---|---|---|---|---|\n",
    );
    let mut points = Vec::new();
    let mut abl = (Vec::new(), Vec::new());
    for (key, o) in &cells {
        match &o.value {
            Some(c) => {
                w.write_record([
                    c.model.clone(),
                    c.group.clone(),
                    "ok".into(),
                    format!("{:.3}", c.pressure_mae_kpa),
                    c.setpoints.to_string(),
                    format!("{:.6e}", c.multi_step_mse),
                    format!("{:.6e}", c.multi_step_mse_1s),
                    c.windows.to_string(),
                    format!("{:.1}", c.wall_s),
                    String::new(),
                ])?;
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.2} | {:.2e} | {:.2e} |",
                    c.model, c.group, c.pressure_mae_kpa, c.multi_step_mse, c.multi_step_mse_1s
                );
                points.push((
                    c.model.clone(),
                    c.pressure_mae_kpa,
                    c.multi_step_mse,
                    if c.group == "ablation" { 1 } else { 0 },
                ));
                if c.group == "ablation" {
                    abl.0.push(c.pressure_mae_kpa);
                    abl.1.push(c.multi_step_mse);
                }
            }
            None => w.write_record([
                key.clone(),
                String::new(),
                "failed".into(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                o.failed.clone().unwrap_or_default(),
            ])?,
        }
    }
    write(out, "ablation.csv", &String::from_utf8(w.into_inner()?)?)?;
    s.push_str(&failures(&cells));
    let von = cells
        .iter()
        .filter_map(|(_, o)| o.value.as_ref())
        .find(|c| c.model == "von");
    let kabcd = cells
        .iter()
        .filter_map(|(_, o)| o.value.as_ref())
        .find(|c| c.model == "koopman_abcd");
    s.push_str("\nNext to the paper:\n\n| | ours: MAE (kPa) | ours: MSE | paper: MAE (kPa) | paper: MSE |\n|---|---|---|---|---|\n");
    let ours = [
        von.map(|c| (c.pressure_mae_kpa, c.multi_step_mse)),
        mean(&abl.0).zip(mean(&abl.1)),
        kabcd.map(|c| (c.pressure_mae_kpa, c.multi_step_mse)),
    ];
    for ((who, pm, ps), o) in paper::ABLATION.iter().zip(ours) {
        let _ = writeln!(
            s,
            "| {who} | {} | {} | {pm:.2} | {ps:.2e} |",
            o.map_or("-".into(), |o| format!("{:.2}", o.0)),
            sci(o.map(|o| o.1))
        );
    }
    if abl.0.is_empty() {
        s.push_str(
            "\nNo ablation VONs were evaluated (train them with `./train_models.sh --ablations`; `--ablations DIR`).\n",
        );
    } else if let (Some(v), Some(am), Some(ams)) = (von, mean(&abl.0), mean(&abl.1)) {
        let holds = v.pressure_mae_kpa < am && v.multi_step_mse < ams;
        let _ = writeln!(
            s,
            "\n- the full VON lies lower-left of the ablation mean ({} ablations): **{}**",
            abl.0.len(),
            if holds { "holds" } else { "does not hold" }
        );
    }
    figures::scatter(
        out,
        "ablation",
        "pressure MAE of planned setpoints vs multi-step MSE (red: the six models, green: ablation VONs)",
        "pressure MAE (kPa)",
        "multi-step image MSE, 0.5 s",
        &points,
    )?;
    s.push_str("\n![ablation](ablation.png) ([SVG](ablation.svg))\n");
    Ok(Some(s))
}

fn stress_section(out: &Path) -> anyhow::Result<Option<String>> {
    let cells: Vec<(String, Outcome<StressCell>)> = Cells::new(out, "stress")?.all();
    if cells.is_empty() {
        return Ok(None);
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(["test", "model", "reference", "step", "mse"])?;
    let mut s = String::from(
        "## Stress tests (Fig. 6)\n\nImage MSE of the decoded prediction over time (`stress.csv`); (a) `hold`: the static states held at their pressure, to the initial observation; (b) `ramp`: a 2 s cosine ramp to the extrapolated setpoints' pressures, then held, to the designed target and to the twin's own frames; (c) `release`: cosine excitation inside the range for 4 s, then rest, to the rest observation and the twin's frames.\n\n| test | reference | model | MSE at the end | mean over time | diverged |\n|---|---|---|---|---|---|\n",
    );
    for test in TESTS {
        let of: Vec<&StressCell> = cells
            .iter()
            .filter_map(|(_, o)| o.value.as_ref())
            .filter(|c| c.test == test)
            .collect();
        if of.is_empty() {
            continue;
        }
        let mut panels = Vec::new();
        for (r, reference) in of[0].references.iter().enumerate() {
            let mut series = Vec::new();
            for (i, c) in of.iter().enumerate() {
                let Some(m) = c.mse.get(r) else { continue };
                for (step, v) in c.steps.iter().zip(m) {
                    w.write_record([
                        test.to_owned(),
                        c.model.clone(),
                        reference.clone(),
                        step.to_string(),
                        format!("{v:.6e}"),
                    ])?;
                }
                let _ = writeln!(
                    s,
                    "| {test} | {reference} | {} | {} | {} | {} |",
                    c.model,
                    sci(m.last().copied()),
                    sci(mean(m)),
                    if c.diverged { "yes" } else { "" }
                );
                series.push(Series {
                    label: c.model.clone(),
                    points: c.steps.iter().zip(m).map(|(st, v)| (*st as f64 * 0.02, *v)).collect(),
                    colour: i,
                    dashed: false,
                });
            }
            panels.push(Panel {
                title: format!("{test}: image MSE to the {reference}"),
                x: "time (s)".into(),
                y: "MSE (log)".into(),
                log_y: true,
                series,
            });
        }
        figures::lines(out, &format!("stress_{test}"), &panels)?;
        let mut rows = vec![("expected".to_string(), vec![of[0].expected_image.clone()])];
        rows.push((
            "final decoded".into(),
            of.iter().map(|c| c.final_image.clone()).collect(),
        ));
        let side = (of[0].expected_image.len() as f64).sqrt() as usize;
        figures::image_rows(
            out,
            &format!("stress_{test}_frames"),
            &format!(
                "{test}: expected, then each model's final decoded frame ({})",
                of.iter().map(|c| c.model.as_str()).collect::<Vec<_>>().join(", ")
            ),
            &rows,
            side.max(1),
        )?;
        let _ = writeln!(
            s,
            "\n![{test}](stress_{test}.png) ([SVG](stress_{test}.svg))\n\n![{test} frames](stress_{test}_frames.png)\n"
        );
    }
    write(out, "stress.csv", &String::from_utf8(w.into_inner()?)?)?;
    s.push_str(&failures(&cells));
    Ok(Some(s))
}

/// Writes every CSV, figure and `report.md` from the cells in `out`.
/// Closed against open loop, where both ran in this folder: per model and type the mean image
/// MSE of each and their ratio, and how the re-plans went.
fn closed_vs_open(out: &Path, open: &str, closed: &str) -> anyhow::Result<Option<String>> {
    let c: Vec<(String, Outcome<ControlCell>)> = Cells::new(out, closed)?.all();
    let o: Vec<(String, Outcome<ControlCell>)> = Cells::new(out, open)?.all();
    if c.is_empty() || o.is_empty() {
        return Ok(None);
    }
    let (tc, to) = (ControlTable::new(&c), ControlTable::new(&o));
    let mut s = format!(
        "## Closed against open loop (`{closed}` against `{open}`)\n\nMean image MSE per type, open loop / closed loop (ratio closed / open; below 1 the loop helped). Only trajectories both ran are compared.\n\n| model | type | open loop | closed loop | closed / open |\n|---|---|---|---|---|\n"
    );
    for m in &tc.models {
        let mut all = (Vec::new(), Vec::new());
        for k in &tc.kinds {
            let key = (m.clone(), k.clone());
            if let (Some(a), Some(b)) = (
                to.mse.get(&key).and_then(|v| mean(v)),
                tc.mse.get(&key).and_then(|v| mean(v)),
            ) {
                let _ = writeln!(s, "| {m} | {k} | {} | {} | {:.2} |", sci(Some(a)), sci(Some(b)), b / a);
                all.0.extend(to.mse[&key].iter().copied());
                all.1.extend(tc.mse[&key].iter().copied());
            }
        }
        if let (Some(a), Some(b)) = (mean(&all.0), mean(&all.1)) {
            let _ = writeln!(
                s,
                "| {m} | **all** | {} | {} | **{:.2}** |",
                sci(Some(a)),
                sci(Some(b)),
                b / a
            );
        }
    }
    let stats: Vec<&LoopStats> = c
        .iter()
        .filter_map(|(_, o)| o.value.as_ref()?.closed_loop.as_ref())
        .collect();
    let replans: usize = stats.iter().map(|l| l.replans).sum();
    let late: usize = stats.iter().map(|l| l.amends.late).sum();
    let refused: usize = stats.iter().map(|l| l.amends.refused).sum();
    let worst = stats.iter().map(|l| l.replan_ms.1).fold(0.0, f64::max);
    let mean_ms = stats.iter().map(|l| l.replan_ms.0 * l.replans as f64).sum::<f64>() / replans.max(1) as f64;
    let _ = writeln!(
        s,
        "\n{replans} re-plans over {} runs; amendments late: {late}, refused: {refused}; re-plan time (encode, estimate, optimise) mean {mean_ms:.2} ms, largest {worst:.2} ms against the 20 ms step.",
        stats.len()
    );
    let learned: Vec<_> = stats.iter().filter_map(|l| l.learned_controller.as_ref()).collect();
    if !learned.is_empty() {
        let n = learned.len() as f64;
        let _ = writeln!(
            s,
            "\n{} of {} runs planned and re-planned through the pressure controller the loop learned from the runs before them{}: time constant {:.0} ms, dead time {:.1} steps, means over those runs and the channels.",
            learned.len(),
            stats.len(),
            if learned.len() < stats.len() {
                " (the others without a controller model)"
            } else {
                " and its warm-up excitation"
            },
            learned.iter().map(|l| l.time_constant).sum::<f64>() / n * 1e3,
            learned.iter().map(|l| l.dead_time).sum::<f64>() / n,
        );
    }
    Ok(Some(s))
}

/// What the in-process studies in `out` ran on, as their pinned settings say: the twin, or a
/// rig made from a model (said as what it is).
fn lab_of(out: &Path) -> String {
    let settings: String = ["control", "control_closed"]
        .iter()
        .filter_map(|study| std::fs::read_to_string(out.join("cells").join(study).join("SETTINGS")).ok())
        .collect();
    match settings.split("; model rig ").nth(1) {
        Some(path) => format!(
            "the rig made from `{}` ({})",
            path.split(';').next().unwrap_or(path).trim(),
            scr_core::model_rig::LABEL
        ),
        None => "the twin".into(),
    }
}

/// Writes `report.md` from every study's cells in `out`.
pub fn write_all(out: &Path) -> anyhow::Result<()> {
    let mut md = String::from(
        "# Evaluation report\n\nThe control paper's evaluation (Sec. V) run by `scr evaluate` on the models and target sets named below; every number here comes from the cells in `cells/` (rerun the command to resume or refresh).\n\n",
    );
    let lab = lab_of(out);
    let sections = [
        control_section(
            out,
            "control",
            &format!("Open-loop control on {lab}, in-process (Fig. 4a, Fig. 5)"),
        )?,
        control_section(out, "control_bridge", "Open-loop control through scr-bridge (Fig. 4a)")?,
        control_section(
            out,
            "control_closed",
            &format!("Closed-loop control on {lab}, in-process (re-planning from the camera)"),
        )?,
        control_section(
            out,
            "control_bridge_closed",
            "Closed-loop control through scr-bridge (re-planning from the camera, amendments)",
        )?,
        closed_vs_open(out, "control", "control_closed")?,
        closed_vs_open(out, "control_bridge", "control_bridge_closed")?,
        ablation_section(out)?,
        stress_section(out)?,
    ];
    for s in sections.into_iter().flatten().chain(further_studies(out)) {
        md.push_str(&s);
        md.push('\n');
    }
    write(out, "report.md", &md)
}

/// What a study on a rig made from a model must say of its numbers.
const MODEL_RIG_BIAS: &str = "The plant there is itself a learned model: its latent dynamics behind the twin's pressure loop, its decoder as the camera. Data recorded from it is what that one model can express (its decoder's frames: no lighting change, occlusion or blur; its modes of motion), so a model of the plant's own family may fit it more easily than another, and a ranking there says how the models learn that plant, not the real robot (docs/model-rig.md).";

/// The studies kept in folders of `out` that have a report of their own (a second lab, a
/// fine-tuned set): each one's first section title and first table, linked.
fn further_studies(out: &Path) -> Option<String> {
    let mut dirs: Vec<_> = std::fs::read_dir(out)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("report.md").is_file())
        .collect();
    dirs.sort();
    let mut s = String::new();
    for dir in dirs {
        let Ok(text) = std::fs::read_to_string(dir.join("report.md")) else {
            continue;
        };
        let name = dir.file_name()?.to_string_lossy().into_owned();
        let mut lines = text.lines().skip_while(|l| !l.starts_with("## "));
        let Some(title) = lines.next() else { continue };
        let table: Vec<&str> = lines
            .skip_while(|l| !l.starts_with('|'))
            .take_while(|l| l.starts_with('|'))
            .collect();
        let _ = writeln!(
            s,
            "### [{name}]({name}/report.md): {}\n",
            title.trim_start_matches("## ")
        );
        if !table.is_empty() {
            let _ = writeln!(s, "{}\n", table.join("\n"));
        }
        // Its verdicts on the paper's claims, where it has them.
        let claims: Vec<&str> = text
            .lines()
            .skip_while(|l| !l.starts_with("The paper's claims"))
            .skip(1)
            .skip_while(|l| l.is_empty())
            .take_while(|l| l.starts_with("- "))
            .collect();
        if !claims.is_empty() {
            let _ = writeln!(s, "The paper's claims there:\n\n{}\n", claims.join("\n"));
        }
        if title.contains(scr_core::model_rig::LABEL) {
            let _ = writeln!(s, "{MODEL_RIG_BIAS}\n");
        }
    }
    (!s.is_empty()).then(|| format!("## Further studies\n\nEach with its own report in its folder (the command that made it is in docs/studies/).\n\n{s}"))
}

#[cfg(test)]
mod further_studies_tests {
    #[test]
    fn sub_reports_are_linked_with_their_first_table() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("second_lab")).unwrap();
        std::fs::create_dir_all(dir.path().join("cells")).unwrap();
        std::fs::write(
            dir.path().join("second_lab/report.md"),
            "# Evaluation report\n\nIntro.\n\n## Open-loop control on a model rig\n\nText.\n\n| model | all |\n|---|---|\n| koopman | 1e-3 |\n\nMore.\n\n| other | table |\n",
        )
        .unwrap();
        let s = super::further_studies(dir.path()).unwrap();
        assert!(s.starts_with("## Further studies"), "{s}");
        assert!(
            s.contains("### [second_lab](second_lab/report.md): Open-loop control on a model rig"),
            "{s}"
        );
        assert!(
            s.contains("| koopman | 1e-3 |") && !s.contains("| other | table |"),
            "{s}"
        );
        assert!(
            !s.contains("itself a learned model"),
            "a twin study says nothing of a model rig: {s}"
        );
        std::fs::write(
            dir.path().join("second_lab/report.md"),
            format!("# R\n\n## Open-loop control on the rig made from `m` ({}), in-process\n\n| a |\n\nThe paper's claims on this rig:\n\n- one: **holds**\n- two: **does not hold**\n\nWall time\n", scr_core::model_rig::LABEL),
        )
        .unwrap();
        let s = super::further_studies(dir.path()).unwrap();
        assert!(
            s.contains("- one: **holds**\n- two: **does not hold**") && !s.contains("Wall time"),
            "{s}"
        );
        assert!(s.contains("is itself a learned model"), "{s}");
        assert!(super::further_studies(&dir.path().join("cells")).is_none());
    }
}
