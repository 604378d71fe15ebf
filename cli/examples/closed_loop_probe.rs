//! Where the control score's error lies, per trajectory of one target set on the twin
//! in-process: the open-loop plan, the closed loop (the tracker's defaults, or the TOML file in
//! `$TRACKER`; `$ACTUATOR` plans and tracks through an `actuator.json`), and an oracle that
//! steps each target's recorded pressures (meaningful for sets of recorded frames,
//! `setpoint_normal`). Each as the paper's score, and "late half": the second half of each
//! target's run of scored frames (where a setpoint has settled, so the transient after a step
//! is left out). With `$PREDICTED` set, also the score the model predicts for its plan (its
//! decoded latent at the scored steps against the targets): where the run scores much worse,
//! the model is wrong about the motion, not the optimiser about the model.
//!
//! ```sh
//! cargo run --release -p scr-cli --example closed_loop_probe -- \
//!     static/models/von.scrmodel static/targets/setpoint_normal.json [static/twin/softer.toml]
//! ```
//!
//! With `$SPEEDS` (e.g. `0.85,0.9,0.95,1,1.05`), also which speed of the model best explains
//! the open-loop run: the model at each of those times its learned speed
//! ([`scr_core::control::FlatDynamics::time_scaled`]), run from the plan's start on the
//! pressures the twin measured, decoded at every step against the run's frames (image MSE);
//! first checked against the plan's own prediction (the model at speed 1 on the pressures it
//! planned with must give the plan's latent path). A best speed below 1 says the robot moved
//! slower under those pressures than the model thinks (docs/planning.md).
//!
//! The finding (docs/studies/closed_loop.md): on the default twin the oracle scores about what the
//! plan does (6.3e-3 against 6.9e-3, VON, setpoint_normal): most of the setpoint score is the
//! robot's own settling after each step, which no controller of the pressures removes.
use scr_cli::evaluate::{
    self, control,
    runner::{PlanRunner, TwinRunner},
};
use scr_core::evaluation::score::frame_mse;
use scr_core::library::EntryKind;
use scr_core::twin::TwinConfig;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model_path), Some(set_path)) = (
        args.get(1).map(std::path::PathBuf::from),
        args.get(2).map(std::path::PathBuf::from),
    ) else {
        anyhow::bail!("usage: closed_loop_probe MODEL.scrmodel TARGETS.json [TWIN.toml]");
    };
    let twin_cfg = match args.get(3) {
        Some(p) => TwinConfig::from_toml(&std::fs::read_to_string(p)?)?,
        None => TwinConfig::default(),
    };
    let models = evaluate::load_models(&[model_path])?;
    let sets = evaluate::load_sets(&[set_path])?;
    let m = &models[0];
    let model = m.model.as_ref().map_err(|e| anyhow::anyhow!("{e}"))?;
    let set = &sets[0];
    #[derive(clap::Parser)]
    struct W {
        #[command(flatten)]
        c: evaluate::Common,
    }
    let mut cargs = vec![
        "x".to_string(),
        "--models".into(),
        "x".into(),
        "--out".into(),
        "/tmp/probe".into(),
    ];
    if let Ok(a) = std::env::var("ACTUATOR") {
        cargs.push("--actuator".into());
        cargs.push(a);
    }
    let common = <W as clap::Parser>::parse_from(cargs).c;
    let rest = common.rest_image()?;
    let mut rig = TwinRunner::new(twin_cfg, 0);
    let (mut so, mut sor, mut n) = (0.0, 0.0, 0);
    let (mut sc, mut lo, mut lc, mut lor) = (0.0, 0.0, 0.0, 0.0);
    for traj in &set.library.trajectories {
        let job = control::Job {
            model,
            name: &m.name,
            set,
            traj,
            rest_image: &rest,
            speed: 1.0,
        };
        let targets = control::target_images(traj, set, model)?;
        let planned = control::plan_job(&job, &targets, &rig.limits(), &common, common.actuator(4)?)?;
        let plan = &planned.plan;
        let run = rig.run("p", &plan.pressures)?;
        if let Ok(list) = std::env::var("SPEEDS") {
            speed_fit(model, plan, &run, &rest, &list, &traj.name)?;
        }
        // What the model predicts the score to be: its decoded latent at each scored step.
        let predicted = {
            use burn::prelude::*;
            let l = model.config().latent_dim;
            let steps: Vec<usize> = plan.evaluation.iter().map(|&(j, _)| j).collect();
            let z: Vec<f32> = steps
                .iter()
                .flat_map(|&j| plan.latent[j.max(1) - 1][..l].to_vec())
                .collect();
            let img = model.decode(scr_core::model::params::tensor(z, [steps.len(), l], &Device::flex()));
            let px = img.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
            let side = px.len() / steps.len().max(1);
            let mse: f64 = plan
                .evaluation
                .iter()
                .enumerate()
                .map(|(i, &(_, k))| {
                    let t = k.map(|k| targets[k].image.as_slice()).unwrap_or(&rest);
                    px[i * side..(i + 1) * side]
                        .iter()
                        .zip(t)
                        .map(|(a, b)| ((a - b) as f64).powi(2))
                        .sum::<f64>()
                        / side as f64
                })
                .sum::<f64>()
                / plan.evaluation.len() as f64;
            mse
        };
        if std::env::var_os("PREDICTED").is_some() {
            println!(
                "  {}: the model predicts {predicted:.2e} (its decoded latent at the scored steps)",
                traj.name
            );
        }
        let tcfg = evaluate::tracker_config(
            std::env::var("TRACKER")
                .ok()
                .filter(|s| !s.is_empty())
                .as_deref()
                .map(std::path::Path::new),
        )?;
        let (crun, _) = control::execute(model, &planned, "c", &mut rig, Some(&tcfg))?;
        let cper: Vec<f64> = plan
            .evaluation
            .iter()
            .map(|&(j, k)| frame_mse(&crun.frames[j], k.map(|k| targets[k].image.as_slice()).unwrap_or(&rest)))
            .collect();
        let per: Vec<f64> = plan
            .evaluation
            .iter()
            .map(|&(j, k)| frame_mse(&run.frames[j], k.map(|k| targets[k].image.as_slice()).unwrap_or(&rest)))
            .collect();
        // oracle: each step commands the pressure of the target the next frame is scored on.
        let press: Vec<Vec<f32>> = traj
            .design
            .items
            .iter()
            .map(|it| match &set.library.get(it.entry).unwrap().kind {
                EntryKind::Observation { pressures, .. } => pressures.clone(),
                _ => vec![0.0; 4],
            })
            .collect();
        let t_len = plan.pressures.len();
        let mut who: Vec<Option<usize>> = vec![None; t_len + 1];
        for &(j, k) in &plan.evaluation {
            who[j] = k;
        }
        // fill: a step without a scored frame takes the next scored target (segments start before scoring)
        let mut oracle = vec![vec![0.0f32; 4]; t_len];
        let mut next: Option<usize> = None;
        for t in (0..t_len).rev() {
            if plan.evaluation.iter().any(|&(j, _)| j == t + 1) {
                next = who[t + 1];
            }
            oracle[t] = next.map(|k| press[k].clone()).unwrap_or(vec![0.0; 4]);
        }
        let orun = rig.run("o", &oracle)?;
        let oper: Vec<f64> = plan
            .evaluation
            .iter()
            .map(|&(j, k)| frame_mse(&orun.frames[j], k.map(|k| targets[k].image.as_slice()).unwrap_or(&rest)))
            .collect();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        // steady part: last half of each segment
        let ev = plan.evaluation.clone();
        let late = move |v: &[f64]| {
            // last half of each run of pairs scored against the same target
            let mut out = Vec::new();
            let mut i = 0;
            while i < ev.len() {
                let mut e = i;
                while e < ev.len() && ev[e].1 == ev[i].1 {
                    e += 1;
                }
                let h = i + (e - i) / 2;
                out.extend_from_slice(&v[h..e]);
                i = e;
            }
            out.iter().sum::<f64>() / out.len() as f64
        };
        println!(
            "{}: T {} scored {} | plan {:.2e} (late half {:.2e}) | closed {:.2e} (late {:.2e}) | oracle {:.2e} (late half {:.2e})",
            traj.name,
            t_len,
            per.len(),
            mean(&per),
            late(&per),
            mean(&cper),
            late(&cper),
            mean(&oper),
            late(&oper)
        );
        sc += mean(&cper);
        lo += late(&per);
        lc += late(&cper);
        lor += late(&oper);
        so += mean(&per);
        sor += mean(&oper);
        n += 1;
        if traj.name.ends_with("_1") {
            let s: Vec<String> = per.iter().step_by(10).map(|v| format!("{:.1}", v * 1e3)).collect();
            let o: Vec<String> = oper.iter().step_by(10).map(|v| format!("{:.1}", v * 1e3)).collect();
            println!(
                "  plan per-frame x1e3 every 10: {}\n  oracle: {}",
                s.join(" "),
                o.join(" ")
            );
        }
    }
    let n = n as f64;
    println!(
        "mean plan {:.3e} closed {:.3e} oracle {:.3e} | late: plan {:.3e} closed {:.3e} oracle {:.3e}",
        so / n,
        sc / n,
        sor / n,
        lo / n,
        lc / n,
        lor / n
    );
    Ok(())
}

/// The `$SPEEDS` diagnostic (see the module docs): prints, for one trajectory, the image MSE
/// of the model's prediction of the run at each speed, and the best.
fn speed_fit(
    model: &scr_core::model::LatentModel,
    plan: &scr_core::control::Plan,
    run: &scr_cli::evaluate::runner::Run,
    rest: &[f32],
    list: &str,
    name: &str,
) -> anyhow::Result<()> {
    use burn::prelude::*;
    use scr_core::control::{FlatDynamics, rollout::Rollout};
    let speeds: Vec<f64> = list.split(',').filter_map(|s| s.trim().parse().ok()).collect();
    anyhow::ensure!(!speeds.is_empty(), "SPEEDS: no numbers in `{list}`");
    let device = Device::flex();
    let l = model.config().latent_dim;
    let (t_len, m) = (plan.pressures.len(), plan.pressures[0].len());
    let side = rest.len();
    // The plan starts at rest: the encoded rest image, zero velocity.
    let (mu, _) = model.encode(scr_core::model::params::tensor(rest.to_vec(), [1, 1, 32, 32], &device))?;
    let mut start = mu
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    start.resize(2 * l, 0.0);
    let flat = FlatDynamics::from_model(model)?;
    // What drove the model in planning: the predicted measured pressures, else the commands.
    let planned: Vec<f32> = plan.measured.as_ref().unwrap_or(&plan.pressures).concat();
    let check = Rollout::new(flat.clone(), t_len, m).forward(&start, &planned).to_vec();
    let gap = check
        .iter()
        .zip(plan.latent.concat())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    anyhow::ensure!(
        gap < 1e-3,
        "{name}: the model on its planned pressures is {gap} from the plan's latent path"
    );
    // The run's measured pressures, row k the one at frame k (what step k was driven by).
    let measured: Vec<f32> = run
        .measured
        .iter()
        .take(t_len)
        .flat_map(|r| r.iter().map(|&v| v as f32))
        .collect();
    anyhow::ensure!(
        measured.len() == t_len * m,
        "{name}: the run has {} measured rows, the plan {t_len} steps",
        run.measured.len()
    );
    let mut row = Vec::new();
    for &r in &speeds {
        let states = Rollout::new(flat.time_scaled(r), t_len, m)
            .forward(&start, &measured)
            .to_vec();
        let z: Vec<f32> = states.chunks(2 * l).flat_map(|s| s[..l].to_vec()).collect();
        let img = model.decode(scr_core::model::params::tensor(z, [t_len, l], &device));
        let px = img
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        // State j (after step j + 1) against frame j + 1.
        let mse = (0..t_len)
            .map(|j| {
                px[j * side..(j + 1) * side]
                    .iter()
                    .zip(&run.frames[j + 1])
                    .map(|(a, &b)| (*a as f64 - b as f64 / 255.0).powi(2))
                    .sum::<f64>()
                    / side as f64
            })
            .sum::<f64>()
            / t_len as f64;
        row.push((r, mse));
    }
    let best = row
        .iter()
        .copied()
        .fold((1.0, f64::MAX), |b, x| if x.1 < b.1 { x } else { b });
    let cells: Vec<String> = row.iter().map(|(r, e)| format!("{r}: {:.3e}", e)).collect();
    println!(
        "  {name}: the model on the run's measured pressures, image MSE by speed: {} | best {}",
        cells.join(", "),
        best.0
    );
    Ok(())
}
