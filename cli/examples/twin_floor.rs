//! How low a set's score can go on the twin at all: each trajectory's open-loop plan is
//! improved by searching on the twin itself (the cross-entropy method over a perturbation of
//! the commands at knots every 0.1 s, linear between them, within the rig's limits), scored
//! exactly as `scr evaluate control` scores. The result is an upper bound of the best any
//! open-loop command sequence gets on that twin: if it is not half the plan's score, no
//! controller that sends commands (closed loop included, whose run is such a sequence) can
//! halve the score either. Search, not a model: it needs thousands of runs of the robot, so it
//! is a measuring tool for the twin, never a controller for a real rig.
//!
//! ```sh
//! cargo run --release -p scr-cli --example twin_floor -- \
//!     static/models/von.scrmodel static/targets/dynamic_fast.json [TWIN.toml] [ITERATIONS]
//! ```
//! (`$ACTUATOR=actuator.json` starts from the plan made through that controller model.)
use rand::Rng;
use scr_cli::evaluate::{
    self, control,
    runner::{PlanRunner, TwinRunner},
};
use scr_core::evaluation::score::frame_mse;
use scr_core::twin::TwinConfig;

/// Knot spacing of the search's perturbation, steps (0.1 s: slower than the controller's
/// lag, so the search is not over noise the valves would filter anyway).
const KNOT: usize = 5;
/// Samples per iteration and how many of the best are kept.
const POPULATION: usize = 32;
const ELITE: usize = 6;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model_path), Some(set_path)) = (args.get(1), args.get(2)) else {
        anyhow::bail!("usage: twin_floor MODEL.scrmodel TARGETS.json [TWIN.toml] [ITERATIONS]");
    };
    let twin_cfg = match args.get(3).filter(|s| !s.is_empty()) {
        Some(p) => TwinConfig::from_toml(&std::fs::read_to_string(p)?)?,
        None => TwinConfig::default(),
    };
    let iterations: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(30);
    let models = evaluate::load_models(&[model_path.into()])?;
    let sets = evaluate::load_sets(&[set_path.into()])?;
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
        "/tmp/floor".into(),
    ];
    if let Ok(a) = std::env::var("ACTUATOR") {
        cargs.push("--actuator".into());
        cargs.push(a);
    }
    let common = <W as clap::Parser>::parse_from(cargs).c;
    let rest = common.rest_image()?;
    let rig = TwinRunner::new(twin_cfg.clone(), 0);
    let limits = rig.limits();
    let (mut sum_plan, mut sum_best) = (0.0, 0.0);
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
        let planned = control::plan_job(&job, &targets, &limits, &common, common.actuator(4)?)?;
        let plan = &planned.plan;
        let refs: Vec<(usize, &[f32])> = plan
            .evaluation
            .iter()
            .map(|&(j, k)| (j, k.map(|k| targets[k].image.as_slice()).unwrap_or(&rest)))
            .collect();
        // The score of one command sequence on a fresh twin, as the evaluation scores a run.
        let score = |p: &[Vec<f32>]| -> f64 {
            let run = TwinRunner::new(twin_cfg.clone(), 0)
                .run("f", p)
                .expect("a run within the limits");
            refs.iter().map(|&(j, t)| frame_mse(&run.frames[j], t)).sum::<f64>() / refs.len() as f64
        };
        // Start from the better of the plan and the closed loop's run (the tracker's defaults,
        // through `$ACTUATOR` when set): what the loop sent is a command sequence too, and
        // replayed open loop on the same seeded twin it is the same run.
        let plan_score = score(&plan.pressures);
        let tcfg = scr_core::control::mpc::TrackerConfig::default();
        let (crun, _) = control::execute(
            model,
            &planned,
            "c",
            &mut TwinRunner::new(twin_cfg.clone(), 0),
            Some(&tcfg),
        )?;
        let sent: Vec<Vec<f32>> = crun.commanded[1..=plan.pressures.len()]
            .iter()
            .map(|r| r.iter().map(|&v| v as f32).collect())
            .collect();
        let closed_score = score(&sent);
        let base = if closed_score < plan_score {
            sent
        } else {
            plan.pressures.clone()
        };
        let t_len = base.len();
        let knots = t_len / KNOT + 2;
        // Commands = plan + the perturbation interpolated between knots, clamped to the
        // pressure range and projected onto the step-change limit (as the bridge demands).
        let apply = |d: &[f64]| -> Vec<Vec<f32>> {
            let mut out = base.clone();
            for (t, row) in out.iter_mut().enumerate() {
                let (i, f) = (t / KNOT, (t % KNOT) as f64 / KNOT as f64);
                for (c, v) in row.iter_mut().enumerate() {
                    let dv = d[i * 4 + c] * (1.0 - f) + d[(i + 1) * 4 + c] * f;
                    *v = (*v as f64 + dv).clamp(0.0, limits.max_pressure[c]) as f32;
                }
            }
            let lim = limits.max_step_change as f32 * 0.999;
            let mut prev = vec![0.0f32; 4];
            for row in out.iter_mut() {
                for c in 0..4 {
                    row[c] = row[c].clamp(prev[c] - lim, prev[c] + lim);
                }
                prev = row.clone();
            }
            out
        };
        let dim = knots * 4;
        let (mut mean, mut sd) = (vec![0.0f64; dim], vec![0.08f64; dim]);
        let (mut best, mut best_d) = (plan_score.min(closed_score), vec![0.0; dim]);
        let mut rng = scr_core::evaluation::schedule::rng(7);
        // A standard normal draw (Box-Muller; the CLI does not link rand_distr).
        let mut normal = move || {
            let (a, b): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        for _ in 0..iterations {
            let pop: Vec<Vec<f64>> = (0..POPULATION)
                .map(|i| {
                    if i == 0 {
                        return mean.clone();
                    }
                    (0..dim).map(|q| mean[q] + sd[q] * normal()).collect()
                })
                .collect();
            // Two threads: this machine's two cores (each run is independent).
            let half = POPULATION / 2;
            let scores: Vec<f64> = std::thread::scope(|s| {
                let h: Vec<_> = pop
                    .chunks(half)
                    .map(|chunk| s.spawn(|| chunk.iter().map(|d| score(&apply(d))).collect::<Vec<_>>()))
                    .collect();
                h.into_iter()
                    .flat_map(|h| h.join().expect("a scoring thread"))
                    .collect()
            });
            let mut order: Vec<usize> = (0..POPULATION).collect();
            order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
            if scores[order[0]] < best {
                best = scores[order[0]];
                best_d = pop[order[0]].clone();
            }
            for q in 0..dim {
                let e: Vec<f64> = order[..ELITE].iter().map(|&i| pop[i][q]).collect();
                let mu = e.iter().sum::<f64>() / ELITE as f64;
                let var = e.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / ELITE as f64;
                mean[q] = mu;
                sd[q] = 0.6 * sd[q] + 0.4 * var.sqrt();
            }
        }
        let _ = best_d;
        println!(
            "{}: plan {:.2e} | closed loop {:.2e} | best on the twin {:.2e} ({:.2}x the plan)",
            traj.name,
            plan_score,
            closed_score,
            best,
            best / plan_score
        );
        // `$FLOOR_CSV`: one row per trajectory, appended (model, kind, trajectory, plan, best, closed loop).
        if let Ok(path) = std::env::var("FLOOR_CSV") {
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
            writeln!(
                f,
                "{},{},{},{:.6e},{:.6e},{:.6e}",
                m.name, set.name, traj.name, plan_score, best, closed_score
            )?;
        }
        sum_plan += plan_score;
        sum_best += best;
    }
    let n = set.library.trajectories.len() as f64;
    println!(
        "mean plan {:.3e} | best on the twin {:.3e} ({:.2}x)",
        sum_plan / n,
        sum_best / n,
        sum_best / sum_plan
    );
    Ok(())
}
