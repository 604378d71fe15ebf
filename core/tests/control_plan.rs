//! The control problem: cost gradient by finite differences, the optimiser reaching a
//! reachable target, presets, and every bad request.

use burn::prelude::*;
use scr_core::control::optimize::cost_and_gradient;
use scr_core::control::{ControlSettings, FlatDynamics, LatentTarget, PlanRequest, Rollout, make_plan};
use scr_core::model::{LatentModel, ModelConfig};

fn flat(preset: &str) -> (LatentModel, FlatDynamics<f32>) {
    let model = LatentModel::new(ModelConfig::preset(preset).unwrap(), 3, &Device::flex()).unwrap();
    let f = FlatDynamics::from_model(&model).unwrap();
    (model, f)
}

fn target(v: f32, vel: f32) -> LatentTarget {
    LatentTarget {
        z: (0..10).map(|i| v * (i as f32 * 0.7).sin()).collect(),
        z_dot: vec![vel; 10],
    }
}

#[test]
fn cost_gradient_matches_finite_differences() {
    let mut s = ControlSettings::preset("dynamic_normal").unwrap();
    s.horizon = 30;
    s.weights.terminal = 0.5;
    s.weights.waypoint = 0.3;
    s.weights.waypoint_velocity = 0.2;
    s.weights.path_velocity = 0.4;
    let targets = vec![target(0.0, 0.0), target(0.5, 1.0), target(-0.3, -2.0), target(0.0, 0.0)];
    let states: Vec<f32> = (0..30 * 20)
        .map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.8)
        .collect();
    let u: Vec<f32> = (0..30 * 4).map(|i| ((i * 13 % 17) as f32 / 17.0) * 0.9).collect();
    let (mut gs, mut gu) = (vec![0.0; states.len()], vec![0.0; u.len()]);
    let terms = cost_and_gradient(&s, &targets, 0.7, 0.02, &states, &u, 4, &mut gs, &mut gu);
    assert!(
        terms.path > 0.0
            && terms.waypoint > 0.0
            && terms.terminal > 0.0
            && terms.increment > 0.0
            && terms.increment_bound > 0.0
    );
    let total = |st: &[f32], uu: &[f32]| {
        let (mut a, mut b) = (vec![0.0; st.len()], vec![0.0; uu.len()]);
        cost_and_gradient(&s, &targets, 0.7, 0.02, st, uu, 4, &mut a, &mut b).total()
    };
    let h = 1e-3f32;
    for i in (0..states.len()).step_by(7) {
        let mut p = states.clone();
        p[i] += h;
        let cp = total(&p, &u);
        p[i] -= 2.0 * h;
        let cm = total(&p, &u);
        let fd = (cp - cm) / (2.0 * h as f64);
        assert!(
            (fd - gs[i] as f64).abs() <= 1e-3 * fd.abs().max(1e-3),
            "state {i}: {fd} vs {}",
            gs[i]
        );
    }
    for i in 0..u.len() {
        let mut p = u.clone();
        p[i] += h;
        let cp = total(&states, &p);
        p[i] -= 2.0 * h;
        let cm = total(&states, &p);
        let fd = (cp - cm) / (2.0 * h as f64);
        assert!(
            (fd - gu[i] as f64).abs() <= 2e-3 * fd.abs().max(1e-2),
            "u {i}: {fd} vs {}",
            gu[i]
        );
    }
}

#[test]
fn the_optimiser_reaches_a_reachable_setpoint() {
    // (Randomly initialised oscillator networks barely respond to the input; their gradient
    // is covered by the adjoint tests.)
    for preset in ["koopman", "mlp"] {
        let (_, dynamics) = flat(preset);
        // A reachable target: where the model goes under a constant pressure from rest.
        let rest = LatentTarget {
            z: vec![0.0; 10],
            z_dot: vec![0.0; 10],
        };
        let u_star = [0.2f32, 0.6, 0.3, 0.5];
        let mut r = Rollout::new(dynamics.clone(), 100, 4);
        let u: Vec<f32> = (0..100).flat_map(|_| u_star).collect();
        let s0 = vec![0.0f32; 20];
        let states = r.forward(&s0, &u).to_vec();
        let goal = LatentTarget {
            z: states[99 * 20..99 * 20 + 10].to_vec(),
            z_dot: vec![0.0; 10],
        };
        let mut settings = ControlSettings::preset("setpoint_normal").unwrap();
        settings.optimiser.iterations = 300;
        let request = PlanRequest {
            settings,
            targets: vec![goal.clone()],
            rest: rest.clone(),
            rest_pressure: vec![0.001; 4],
            latent_std: 0.1,
            model: preset.into(),
            rig_max_pressure: 2.0,
            rig_max_step_change: None,
            actuator: None,
        };
        let plan = make_plan(&dynamics, &request, &mut |_, _| true).unwrap();
        assert_eq!(plan.pressures.len(), 200, "target segment + return to rest");
        assert_eq!(
            request.settings.plan_steps(1),
            200,
            "the length is known before optimising"
        );
        assert!(plan.pressures.iter().flatten().all(|p| (0.0..=0.9).contains(p)));
        assert_eq!(plan.pressures[0], vec![0.001; 4], "u0 is the initial static pressure");
        let first = plan.cost[0];
        let last_of_segment = plan.cost[299];
        // The transient from rest keeps a path cost; the optimiser must still improve on the
        // constant initial guess.
        assert!(last_of_segment < first, "{preset}: cost {first} -> {last_of_segment}");
        // The predicted end of the first segment is near the goal (relative to its distance from rest).
        let end = &plan.latent[99][..10];
        let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
        assert!(
            dist(end, &goal.z) < 0.1 * dist(&rest.z, &goal.z),
            "{preset}: ended {:?}, goal {:?}",
            end,
            goal.z
        );
        // Evaluation indices: every frame after the first of each segment.
        assert_eq!(plan.evaluation.len(), 2 * 99);
        assert_eq!(plan.evaluation[0], (2, Some(0)));
        assert_eq!(plan.evaluation.last(), Some(&(200, None)));
        // Same seed, same plan.
        assert_eq!(make_plan(&dynamics, &request, &mut |_, _| true).unwrap(), plan);
    }
}

#[test]
fn presets_carry_the_published_settings() {
    let s = ControlSettings::preset("long").unwrap();
    assert_eq!((s.horizon, s.waypoints, s.optimiser.iterations), (1000, 22, 200));
    assert_eq!(
        (s.weights.max_increment, s.weights.increment, s.weights.increment_bound),
        (0.04, 1e2, 1e3)
    );
    let s = ControlSettings::preset("upswing").unwrap();
    assert_eq!(
        (s.horizon, s.waypoints, s.optimiser.iterations, s.optimiser.lr_step),
        (150, 3, 500, 400)
    );
    assert_eq!(
        (s.weights.path, s.weights.waypoint, s.weights.increment_bound),
        (0.0, 1.0, 1e4)
    );
    assert_eq!(
        ControlSettings::preset("dynamic_fast").unwrap().weights.max_increment,
        0.03
    );
    assert_eq!(
        ControlSettings::preset("setpoint_extrapolated")
            .unwrap()
            .optimiser
            .u_max,
        0.9
    );
}

#[test]
fn bad_requests_name_the_field_and_never_give_nan() {
    let (_, dynamics) = flat("koopman");
    let rest = LatentTarget {
        z: vec![0.0; 10],
        z_dot: vec![0.0; 10],
    };
    let base = PlanRequest {
        settings: ControlSettings::preset("dynamic_normal").unwrap(),
        targets: vec![target(0.3, 0.0)],
        rest: rest.clone(),
        rest_pressure: vec![0.001; 4],
        latent_std: 0.5,
        model: "m".into(),
        rig_max_pressure: 2.0,
        rig_max_step_change: None,
        actuator: None,
    };
    let err = |edit: &dyn Fn(&mut PlanRequest)| {
        let mut r = base.clone();
        r.settings.optimiser.iterations = 2;
        edit(&mut r);
        make_plan(&dynamics, &r, &mut |_, _| true).unwrap_err().to_string()
    };
    assert!(err(&|r| r.targets[0].z.pop().map(|_| ()).unwrap_or(())).contains("targets[0]"));
    assert!(err(&|r| r.targets.clear()).contains("`targets`"));
    assert!(err(&|r| r.targets[0].z_dot[3] = f32::NAN).contains("non-finite"));
    assert!(err(&|r| r.settings.horizon = 2).contains("`waypoints`"));
    assert!(err(&|r| r.settings.weights.increment = -1.0).contains("weights.increment"));
    assert!(err(&|r| r.settings.weights.path = f64::NAN).contains("weights.path"));
    assert!(err(&|r| r.settings.optimiser.u_max = 2.5).contains("u_max"));
    assert!(err(&|r| r.latent_std = 0.0).contains("latent_std"));
    assert!(err(&|r| r.rest_pressure = vec![0.0; 3]).contains("rest_pressure"));
    // Cancellation.
    let mut r = base.clone();
    r.settings.optimiser.iterations = 20;
    let e = make_plan(&dynamics, &r, &mut |done, _| done < 5).unwrap_err();
    assert_eq!(e.to_string(), "cancelled");
}

#[test]
fn targets_from_observations_saved_states_and_drawings() {
    use scr_core::control::targets::{
        SavedState, target_from_drawing, target_from_observation, target_from_saved_state,
    };
    use scr_core::model::params::tensor;
    let device = Device::flex();
    let (model, _) = flat("von");
    let img: Vec<f32> = (0..1024).map(|i| ((i % 32) as f32 / 31.0) * 0.8).collect();
    let prev: Vec<f32> = img.iter().map(|v| v * 0.9).collect();
    let next: Vec<f32> = img.iter().map(|v| (v * 1.1).min(1.0)).collect();
    let t = target_from_observation(&model, &img, Some((&prev, &next)), &device).unwrap();
    // z is the encoder mean; z_dot the JVP along (next - prev) / (2 dt).
    let x = tensor(img.clone(), [1, 1, 32, 32], &device);
    let v: Vec<f32> = next.iter().zip(&prev).map(|(n, p)| (n - p) / 0.04).collect();
    let (mu, mu_dot) = model
        .encode_with_velocity(x, tensor(v, [1, 1, 32, 32], &device))
        .unwrap();
    let close = |a: &[f32], b: &[f32]| {
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5 * scale)
    };
    assert!(close(&t.z, &mu.into_data().try_to_vec::<f32>().unwrap()));
    assert!(close(&t.z_dot, &mu_dot.into_data().try_to_vec::<f32>().unwrap()));
    let state = SavedState {
        version: 1,
        model: "von".into(),
        shape: [1, 32, 32],
        image: img.clone(),
        prev: prev.clone(),
        next: next.clone(),
        z: vec![0.0; 10],
        z_dot: vec![0.0; 10],
        pressures: vec![0.1; 4],
    };
    assert_eq!(target_from_saved_state(&model, &state, &device).unwrap(), t);
    let drawn = target_from_drawing(&model, &img, &device).unwrap();
    assert_eq!(drawn.z, t.z);
    assert!(drawn.z_dot.iter().all(|v| *v == 0.0));
    assert!(
        target_from_drawing(&model, &vec![0.0; 1024], &device)
            .unwrap_err()
            .to_string()
            .contains("empty")
    );
    assert!(
        target_from_drawing(&model, &vec![0.5; 100], &device)
            .unwrap_err()
            .to_string()
            .contains("1x32x32")
    );
    let mut nan = img.clone();
    nan[5] = f32::NAN;
    assert!(
        target_from_observation(&model, &nan, None, &device)
            .unwrap_err()
            .to_string()
            .contains("non-finite")
    );
}

#[test]
fn waypoint_times_place_each_target_where_the_user_put_it() {
    let (_, dynamics) = flat("koopman");
    let rest = LatentTarget {
        z: vec![0.0; 10],
        z_dot: vec![0.0; 10],
    };
    let mut settings = ControlSettings::preset("dynamic_normal").unwrap();
    settings.optimiser.iterations = 3;
    let request = |settings: ControlSettings| PlanRequest {
        settings,
        targets: vec![target(0.3, 0.0), target(-0.2, 0.0)],
        rest: rest.clone(),
        rest_pressure: vec![0.001; 4],
        latent_std: 0.5,
        model: "m".into(),
        rig_max_pressure: 2.0,
        rig_max_step_change: None,
        actuator: None,
    };
    let even = make_plan(&dynamics, &request(settings.clone()), &mut |_, _| true).unwrap();
    // Evenly spaced by default: round(j * 199 / 3) for rest, two targets, rest (state j + 1).
    let at: Vec<usize> = even.evaluation.iter().map(|e| e.0).collect();
    assert_eq!(at, vec![67, 134, 200], "the initial waypoint is not scored");
    // The same times given explicitly reproduce the plan exactly.
    let mut same = settings.clone();
    same.waypoint_steps = Some(vec![0, 66, 133, 199]);
    assert_eq!(make_plan(&dynamics, &request(same), &mut |_, _| true).unwrap(), even);
    // Other times move the targets (and change the optimised pressures).
    let mut early = settings.clone();
    early.waypoint_steps = Some(vec![0, 20, 40, 199]);
    let p = make_plan(&dynamics, &request(early), &mut |_, _| true).unwrap();
    assert_eq!(p.evaluation, vec![(21, Some(0)), (41, Some(1)), (200, None)]);
    assert_ne!(p.pressures, even.pressures);
    // Bad times name the field.
    for bad in [vec![0, 40, 20, 199], vec![1, 20, 40, 199], vec![0, 20, 40, 150]] {
        let mut s = settings.clone();
        s.waypoint_steps = Some(bad.clone());
        let e = make_plan(&dynamics, &request(s), &mut |_, _| true).unwrap_err();
        assert!(e.to_string().contains("waypoint_steps"), "{bad:?}: {e}");
    }
    let mut s = settings.clone();
    s.waypoint_steps = Some(vec![0, 50, 199]);
    let e = make_plan(&dynamics, &request(s), &mut |_, _| true).unwrap_err();
    assert!(e.to_string().contains("3 times for 4 waypoints"), "{e}");
}

#[test]
fn plans_are_projected_onto_the_rigs_rate_limit_and_re_predicted() {
    use scr_core::control::plan::rate_limit;
    // The projection itself: changes clipped in order from the fixed first row.
    let mut p = vec![0.0f32, 0.5, 0.5, 0.0, 0.2, 0.8];
    assert_eq!(rate_limit(&mut p, 2, 0.1), 2);
    let want = [0.0, 0.5, 0.1, 0.4, 0.2, 0.5];
    assert!(p.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{p:?}");
    // Exact in f64, as the bridge checks: no clipped change exceeds 0.1 by rounding.
    let mut q: Vec<f32> = (0..400).map(|i| if i % 2 == 0 { 0.0 } else { 0.9 }).collect();
    for (i, v) in q.iter_mut().enumerate() {
        *v += (i as f32 * 0.37).sin() * 0.05 + 0.05;
    }
    rate_limit(&mut q, 1, 0.1);
    assert!(q.windows(2).all(|w| (w[1] as f64 - w[0] as f64).abs() <= 0.1));
    let (_, dynamics) = flat("koopman");
    let rest = LatentTarget {
        z: vec![0.0; 10],
        z_dot: vec![0.0; 10],
    };
    let mut settings = ControlSettings::preset("dynamic_fast").unwrap();
    settings.optimiser.iterations = 30;
    let mut request = PlanRequest {
        settings,
        targets: vec![target(2.0, 0.0)],
        rest: rest.clone(),
        rest_pressure: vec![0.001; 4],
        latent_std: 0.05,
        model: "m".into(),
        rig_max_pressure: 2.0,
        rig_max_step_change: None,
        actuator: None,
    };
    let free = make_plan(&dynamics, &request, &mut |_, _| true).unwrap();
    let du = |p: &scr_core::control::Plan| {
        p.pressures
            .windows(2)
            .flat_map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| (b - a).abs()))
            .fold(0.0f32, f32::max)
    };
    let limit = 0.5 * du(&free);
    assert!(limit > 0.0);
    request.rig_max_step_change = Some(limit as f64);
    let limited = make_plan(&dynamics, &request, &mut |_, _| true).unwrap();
    assert!(du(&limited) <= limit, "{} > {limit}", du(&limited));
    assert!(limited.rate_limited_steps > 0);
    assert_eq!(free.rate_limited_steps, 0);
    // The predicted path is the rollout of the clipped pressures.
    let mut r = Rollout::new(dynamics.clone(), 150, 4);
    let u: Vec<f32> = limited.pressures.iter().flatten().copied().collect();
    let states = r.forward(&[0.0; 20], &u).to_vec();
    let predicted: Vec<f32> = limited.latent.iter().flatten().copied().collect();
    assert_eq!(states, predicted);
    request.rig_max_step_change = Some(0.0);
    assert!(
        make_plan(&dynamics, &request, &mut |_, _| true)
            .unwrap_err()
            .to_string()
            .contains("rig_max_step_change")
    );
}

#[test]
fn evaluation_mse_scores_observed_frames_against_their_targets() {
    use scr_core::control::{Plan, evaluation_mse};
    let plan = Plan {
        version: 1,
        model: "m".into(),
        preset: "setpoint_normal".into(),
        dt: 0.02,
        pressures: vec![vec![0.0; 4]; 3],
        latent: vec![vec![0.0; 2]; 3],
        cost: vec![],
        terms: Default::default(),
        evaluation: vec![(1, Some(0)), (2, Some(0)), (3, None)],
        rate_limited_steps: 0,
        measured: None,
    };
    let targets = vec![vec![0.5f32; 4]];
    let rest = vec![0.0f32; 4];
    let frames: Vec<Vec<u8>> = vec![vec![0; 4], vec![255; 4], vec![0; 4], vec![51; 4]];
    // Pairs: frame 1 (1.0 vs 0.5) 0.25, frame 2 (0 vs 0.5) 0.25, frame 3 (0.2 vs 0) 0.04.
    let all = evaluation_mse(&plan, &targets, &rest, |j| frames.get(j).map(Vec::as_slice)).unwrap();
    assert!((all.unwrap() - 0.54 / 3.0).abs() < 1e-12, "{all:?}");
    // Unobserved frames are skipped; none observed gives None.
    let two = evaluation_mse(&plan, &targets, &rest, |j| {
        frames.get(j).filter(|_| j < 3).map(Vec::as_slice)
    })
    .unwrap();
    assert!((two.unwrap() - 0.25).abs() < 1e-12);
    assert_eq!(evaluation_mse(&plan, &targets, &rest, |_| None).unwrap(), None);
    // Misfits are errors naming what is wrong.
    let e = evaluation_mse(&plan, &[], &rest, |j| frames.get(j).map(Vec::as_slice)).unwrap_err();
    assert!(e.to_string().contains("target 0, only 0 given"), "{e}");
    let small = [0u8; 3];
    let e = evaluation_mse(&plan, &targets, &rest, |_| Some(&small[..])).unwrap_err();
    assert!(e.to_string().contains("3 pixels, the target 4"), "{e}");
}

#[test]
fn planning_through_the_actuator_model() {
    use scr_core::actuator::drive::drive;
    use scr_core::actuator::{ActuatorModel, ChannelModel};
    let (_, dynamics) = flat("koopman");
    let rest = LatentTarget {
        z: vec![0.0; 10],
        z_dot: vec![0.0; 10],
    };
    let mut settings = ControlSettings::preset("dynamic_fast").unwrap();
    settings.optimiser.iterations = 200;
    // Scored at the waypoint (position and velocity) and the end, not along the path (whose
    // error no plan can remove: the path tracks the next waypoint from the first step on).
    settings.weights.path = 0.0;
    settings.weights.path_velocity = 0.0;
    settings.weights.waypoint = 1.0;
    settings.weights.waypoint_velocity = 0.5;
    let horizon = settings.horizon;
    // A reachable waypoint: where constant pressures take the model from rest, at the
    // waypoint's own step (position and velocity).
    let mid = settings.steps_of_waypoints(3)[1];
    let mut r = Rollout::new(dynamics.clone(), horizon, 4);
    let u_star: Vec<f32> = (0..horizon)
        .flat_map(|k| if k == 0 { [0.001; 4] } else { [0.2, 0.6, 0.3, 0.5] })
        .collect();
    let path = r.forward(&[0.0; 20], &u_star).to_vec();
    let goal = LatentTarget {
        z: path[mid * 20..mid * 20 + 10].to_vec(),
        z_dot: path[mid * 20 + 10..mid * 20 + 20].to_vec(),
    };
    let request = PlanRequest {
        settings: settings.clone(),
        targets: vec![goal.clone()],
        rest: rest.clone(),
        rest_pressure: vec![0.001; 4],
        latent_std: 0.1,
        model: "m".into(),
        rig_max_pressure: 2.0,
        rig_max_step_change: None,
        actuator: None,
    };
    let unaware = make_plan(&dynamics, &request, &mut |_, _| true).unwrap();
    assert!(unaware.measured.is_none());
    assert_eq!(
        unaware.pressures.len(),
        settings.plan_steps(1),
        "a dynamic plan is one horizon"
    );
    // Through the ideal controller (measured = commanded at once): the same plan.
    let ideal = make_plan(
        &dynamics,
        &PlanRequest {
            actuator: Some(ActuatorModel::ideal(4, 0.02)),
            ..request.clone()
        },
        &mut |_, _| true,
    )
    .unwrap();
    for (a, b) in ideal.pressures.iter().flatten().zip(unaware.pressures.iter().flatten()) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
    // Through a slow controller: a lag of 0.25 s after a dead time of 40 ms.
    let slow = ChannelModel {
        dead_time_steps: 2,
        time_constant: 0.25,
        rise_rate: 5.0,
        fall_rate: 5.0,
        max_pressure: None,
        offset: 0.0,
    };
    let mut actuator = ActuatorModel::ideal(4, 0.02);
    actuator.channels = vec![slow; 4];
    let aware = make_plan(
        &dynamics,
        &PlanRequest {
            actuator: Some(actuator.clone()),
            ..request.clone()
        },
        &mut |_, _| true,
    )
    .unwrap();
    // The plan carries the predicted measured pressures, and its latent path is theirs.
    let measured = aware.measured.clone().expect("the measured pressures");
    assert_eq!(measured.len(), aware.pressures.len());
    let commands: Vec<f32> = aware.pressures.iter().flatten().copied().collect();
    let exact = drive(&actuator, &commands, &[0.001; 4], false).measured;
    assert_eq!(measured.iter().flatten().copied().collect::<Vec<f32>>(), exact);
    let states = r.forward(&[0.0; 20], &exact).to_vec();
    assert_eq!(states, aware.latent.iter().flatten().copied().collect::<Vec<f32>>());
    // Judged through the slow controller (the truth here), the aware plan reaches the
    // waypoint better: the squared latent error there, in units of the latent std.
    let mut miss = |plan: &scr_core::control::Plan| {
        let c: Vec<f32> = plan.pressures.iter().flatten().copied().collect();
        let p = drive(&actuator, &c, &[0.001; 4], false).measured;
        let states = r.forward(&[0.0; 20], &p).to_vec();
        let s = &states[mid * 20..mid * 20 + 20];
        let (z, v) = (&s[..10], &s[10..]);
        z.iter()
            .zip(&goal.z)
            .chain(v.iter().zip(&goal.z_dot))
            .map(|(a, b)| ((a - b) / 0.1).powi(2) as f64)
            .sum::<f64>()
    };
    let (a, u) = (miss(&aware), miss(&unaware));
    // (A random Koopman model responds slowly, so the margin is modest here: 5.1 against
    // 6.1 when this was written; the evaluation on trained models is the real measure.)
    assert!(
        a < 0.95 * u,
        "waypoint error through the controller: aware {a}, unaware {u}"
    );
    // An actuator file of another channel count is refused by name.
    let mut three = actuator.clone();
    three.channels.pop();
    let e = make_plan(
        &dynamics,
        &PlanRequest {
            actuator: Some(three),
            ..request
        },
        &mut |_, _| true,
    )
    .unwrap_err();
    assert!(e.to_string().contains("actuator"), "{e}");
}
