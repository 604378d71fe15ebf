//! The closed-loop tracker (`control::mpc`): the observer's disturbance converges to a held
//! offset as its gain says; its velocity correction follows a push the model did not see (a
//! Koopman state, which has no velocity, takes that share in its position); on a robot that matches
//! the model it leaves the plan alone; its
//! amendments keep the rig's rate limit across the splice; on a robot that is not the model
//! (weaker actuation) it ends nearer the target than the open-loop plan, and among candidate
//! input gains it finds the robot's and follows the path closer; aimed at the targets
//! it reaches what the plan missed; told the measured pressures, a slow valve is no
//! disturbance; re-planned through the identity actuator it is the plain loop, through a slow
//! valve's model it follows the path better; among candidate speeds it finds a slower
//! robot's, takes another speed only where it predicts clearly better, held at rest on the
//! twin keeps the model's gain and speed and held elsewhere, with the loop open or closed, the
//! choice the motion made; bad settings, frames and pressures are refused by
//! name.

use burn::prelude::*;
use scr_core::control::mpc::{Tracker, TrackerConfig};
use scr_core::control::{
    ControlSettings, CostTerms, FlatDynamics, LatentTarget, PLAN_VERSION, Plan, PlanRequest, Rollout, make_plan,
};
use scr_core::model::params::tensor;
use scr_core::model::{LatentModel, ModelConfig};
use scr_core::twin::{Twin, TwinConfig};

fn model(preset: &str) -> (LatentModel, FlatDynamics<f32>) {
    let m = LatentModel::new(ModelConfig::preset(preset).unwrap(), 5, &Device::flex()).unwrap();
    let f = FlatDynamics::from_model(&m).unwrap();
    (m, f)
}

/// A plan of constant pressure `p` for `t` steps with the latent path the model predicts.
fn constant_plan(f: &FlatDynamics<f32>, start: &[f32], p: f32, t: usize) -> Plan {
    let mut r = Rollout::new(f.clone(), t, 4);
    let u: Vec<f32> = (0..t).flat_map(|k| [if k == 0 { 0.001 } else { p }; 4]).collect();
    let states = r.forward(start, &u).to_vec();
    Plan {
        version: PLAN_VERSION,
        model: "test".into(),
        preset: "setpoint_normal".into(),
        dt: 0.02,
        pressures: u.chunks(4).map(<[f32]>::to_vec).collect(),
        latent: states.chunks(2 * f.latent_dim).map(<[f32]>::to_vec).collect(),
        cost: vec![],
        terms: CostTerms::default(),
        evaluation: (2..=t).map(|j| (j, Some(0))).collect(),
        rate_limited_steps: 0,
        measured: None,
    }
}

fn z_of(plan: &Plan, k: usize, l: usize) -> Vec<f32> {
    plan.latent[k - 1][..l].to_vec()
}

#[test]
fn the_disturbance_converges_to_a_held_offset_at_its_gain() {
    let (_, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.3, 80);
    let config = TrackerConfig {
        state_gain: 0.0,
        velocity_gain: 0.0,
        disturbance_gain: 0.1,
        still_speed: f64::INFINITY,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, config).unwrap();
    let offset: Vec<f32> = (0..l).map(|i| 0.05 * (i as f32 - 4.0)).collect();
    for k in 1..=30 {
        let y: Vec<f32> = z_of(&plan, k, l).iter().zip(&offset).map(|(z, o)| z + o).collect();
        tr.observe(k, &y).unwrap();
    }
    // d_n = offset (1 - (1 - b)^n): the observer's model state follows the plan exactly.
    let expect = 1.0 - 0.9f32.powi(30);
    for (d, o) in tr.disturbance().iter().zip(&offset) {
        assert!((d - o * expect).abs() < 1e-4, "d {d}, expected {}", o * expect);
    }
}

#[test]
fn on_twin_frames_of_a_held_state_the_estimate_reaches_their_encoded_latent() {
    let (m, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    // The twin held at a pressure the plan does not command: the model is wrong about it.
    let mut twin = Twin::new(TwinConfig::default(), 1).unwrap();
    let encode = |twin: &mut Twin| -> Vec<f32> {
        let px: Vec<f32> = twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect();
        let (mu, _) = m.encode(tensor(px, [1, 1, 32, 32], &Device::flex())).unwrap();
        mu.into_data().try_to_vec::<f32>().unwrap()
    };
    for _ in 0..150 {
        twin.command([0.4, 0.0, 0.2, 0.0]).unwrap();
        twin.advance();
    }
    let plan = constant_plan(&f, &start, 0.1, 120);
    let config = TrackerConfig {
        disturbance_gain: 0.1,
        still_speed: f64::INFINITY,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, config).unwrap();
    let first = encode(&mut twin);
    let gap0: f32 = first
        .iter()
        .zip(tr.estimate())
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f32>()
        .sqrt();
    let mut seen = Vec::new();
    for k in 1..=100 {
        twin.command([0.4, 0.0, 0.2, 0.0]).unwrap();
        twin.advance();
        let y = encode(&mut twin);
        tr.observe(k, &y).unwrap();
        seen.push(y);
    }
    // The held state's encoded latent: the mean of the last frames (camera noise averages out).
    let held: Vec<f32> = (0..l)
        .map(|i| seen[80..].iter().map(|y| y[i]).sum::<f32>() / 20.0)
        .collect();
    let gap: f32 = held
        .iter()
        .zip(tr.estimate())
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f32>()
        .sqrt();
    assert!(gap0 > 1e-3, "the model starts away from the camera ({gap0})");
    assert!(
        gap < 0.05 * gap0 + 1e-3,
        "estimate {gap} from the held state's latent (started {gap0})"
    );
}

#[test]
fn the_disturbance_is_learned_only_where_the_plan_holds_still() {
    let (_, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.3, 80);
    // The planned latent speed (RMS, latent stds per second) at each step.
    let speed = |k: usize| (plan.latent[k - 1][l..].iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / l as f64).sqrt();
    let still = speed(1) * 0.5; // below the first steps' speed: no learning while it moves
    let config = TrackerConfig {
        state_gain: 0.0,
        velocity_gain: 0.0,
        disturbance_gain: 0.1,
        still_speed: still,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, config).unwrap();
    let (mut expect, mut learned_while_moving) = (0.0f64, false);
    for k in 1..=60 {
        let y: Vec<f32> = z_of(&plan, k, l).iter().map(|z| z + 0.2).collect();
        tr.observe(k, &y).unwrap();
        let w = (1.0 - speed(k) / still).clamp(0.0, 1.0);
        expect += 0.1 * w * (0.2 - expect);
        if w == 0.0 && k == 1 {
            learned_while_moving = tr.disturbance().iter().any(|d| *d != 0.0);
        }
    }
    assert!(
        !learned_while_moving,
        "nothing is learned at a speed beyond still_speed"
    );
    for d in tr.disturbance() {
        assert!((*d as f64 - expect).abs() < 1e-4, "d {d}, expected {expect}");
    }
}

/// The filtered error (estimate against the frame, mean over 60 frames) of an observer with
/// this velocity correction, on a robot that is the model but was pushed: it starts with a
/// latent velocity the observer does not know (a payload's swing, a bump).
fn pushed_robot_error(preset: &str, velocity_gain: f64) -> f64 {
    let (_, f) = model(preset);
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.2, 80);
    let config = TrackerConfig {
        velocity_gain,
        input_gains: vec![1.0],
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, None, config).unwrap();
    let mut pushed = start.clone();
    for (i, v) in pushed[l..].iter_mut().enumerate() {
        *v = 0.5 * (1.0 - 0.25 * i as f32);
    }
    let robot = Rollout::new(f, 80, 4)
        .forward(&pushed, &plan.pressures.concat())
        .to_vec();
    let mut err = 0.0;
    for k in 1..=60 {
        let y = &robot[(k - 1) * 2 * l..(k - 1) * 2 * l + l];
        tr.observe(k, y).unwrap();
        err += tr
            .estimate()
            .iter()
            .zip(y)
            .map(|(e, y)| ((e - y) as f64).powi(2))
            .sum::<f64>()
            .sqrt()
            / 60.0;
    }
    err
}

#[test]
fn the_velocity_correction_follows_a_push_the_model_did_not_see() {
    // Without it the observer learns the push only as a slow position correction and an
    // offset; reading the innovation as motion (velocity_gain) keeps the estimate on the frames.
    let (without, with) = (pushed_robot_error("von", 0.0), pushed_robot_error("von", 0.3));
    assert!(
        without > 1e-3,
        "the push moves the robot away from the model ({without})"
    );
    assert!(
        with < 0.5 * without,
        "filtered error {with} with the velocity correction, {without} without"
    );
    // A Koopman state's second half is no velocity by construction: the share goes into its
    // position, which follows the push then too.
    let (without, with) = (pushed_robot_error("koopman", 0.0), pushed_robot_error("koopman", 0.3));
    assert!(
        with < 0.8 * without,
        "Koopman: filtered error {with} with the share in the position, {without} without"
    );
}

#[test]
fn a_koopman_position_takes_the_velocity_corrections_share_of_a_frame() {
    // One frame off the model's prediction by `e` everywhere: the estimate `z + d` moves by
    // the position's and the disturbance's shares of it. The VON's velocity correction moves
    // its position only from the next step; a Koopman state, which has no velocity half, takes
    // that share in its position at once.
    let e = 0.1f32;
    for preset in ["koopman", "von"] {
        let (_, f) = model(preset);
        let l = f.latent_dim;
        let start = vec![0.0; 2 * l];
        let plan = constant_plan(&f, &start, 0.2, 20);
        let config = TrackerConfig {
            input_gains: vec![1.0],
            time_scales: vec![1.0],
            ..TrackerConfig::default()
        };
        let (state, velocity, disturbance) = (
            config.state_gain as f32,
            config.velocity_gain as f32,
            config.disturbance_gain as f32,
        );
        let taken = if preset == "koopman" {
            state + velocity + disturbance
        } else {
            state + disturbance
        };
        let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, config).unwrap();
        let y: Vec<f32> = z_of(&plan, 1, l).iter().map(|z| z + e).collect();
        tr.observe(1, &y).unwrap();
        for (got, z) in tr.estimate().iter().zip(z_of(&plan, 1, l)) {
            assert!(
                (got - (z + taken * e)).abs() < 1e-5,
                "{preset}: estimate {got}, expected {}",
                z + taken * e
            );
        }
    }
}

#[test]
fn on_a_robot_that_is_the_model_the_plan_is_left_alone() {
    let (_, f) = model("koopman");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.3, 120);
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, Some(0.1), TrackerConfig::default()).unwrap();
    let mut amended = 0;
    for k in 1..100 {
        tr.observe(k, &z_of(&plan, k, l)).unwrap();
        if tr.due(k) && tr.replan().unwrap().is_some() {
            amended += 1;
        }
    }
    assert!(amended >= 15, "{amended} re-plans");
    assert!(
        tr.disturbance().iter().all(|d| d.abs() < 1e-5),
        "no innovation, no disturbance"
    );
    let worst = tr
        .commands()
        .chunks(4)
        .zip(&plan.pressures)
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0.0f32, f32::max);
    assert!(
        worst < 0.02,
        "the commands moved by up to {worst} bar on a perfect model"
    );
}

#[test]
fn amendments_keep_the_rate_limit_across_the_splice() {
    let (_, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.3, 100);
    let limit = 0.01;
    let config = TrackerConfig {
        disturbance_gain: 1.0,
        state_gain: 0.0,
        learning_rate: 0.5,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, Some(limit), config).unwrap();
    // A large held offset asks for large changes; the splice must still respect the limit.
    for k in 1..=10 {
        let y: Vec<f32> = z_of(&plan, k, l).iter().map(|z| z + 0.5).collect();
        tr.observe(k, &y).unwrap();
    }
    let a = tr.replan().unwrap().expect("an amendment");
    assert_eq!(a.from_step, 10 + TrackerConfig::default().lead);
    assert_eq!(
        a.pressures.len(),
        100 - a.from_step,
        "the new tail runs to the plan's end"
    );
    let before = &plan.pressures[a.from_step - 1];
    let mut prev = before.clone();
    let mut moved = 0.0f32;
    for row in &a.pressures {
        for (x, p) in row.iter().zip(&prev) {
            assert!(
                ((x - p).abs() as f64) <= limit + 1e-6,
                "a change of {} bar",
                (x - p).abs()
            );
        }
        moved = moved.max(row.iter().zip(before).map(|(x, b)| (x - b).abs()).fold(0.0, f32::max));
        prev = row.clone();
    }
    assert!(moved > 0.02, "the amendment does change the commands ({moved} bar)");
}

/// Steps `robot` (the model's dynamics with its inputs scaled by 0.7: a weaker actuator)
/// under the tracker's commands for 6 s, closed loop or not; the latent error to the target
/// at the end of its hold (the closed loop's goal: it at least halves it).
fn run_on_weaker_robot(closed: bool) -> f64 {
    run_on_weaker_robot_with(closed, vec![1.0]).0
}

/// [`run_on_weaker_robot`] with candidate input gains; also the latent error to the plan's
/// path, mean over the run (its transient included), and the gain the tracker chose.
fn run_on_weaker_robot_with(closed: bool, input_gains: Vec<f64>) -> (f64, f64, f64) {
    let (err, path, choices) = run_on_robot(closed, (0.7, 1.0), input_gains, vec![1.0], (0.0, 0.0));
    (err, path, choices.last().map_or(1.0, |c| c.0))
}

/// A Koopman plan to a held target, run on a robot that is the model with `robot = (gain,
/// speed)` (its input gain about the rest pressure, and the model at `speed` times its
/// speed), open or closed loop with the candidate gains and speeds, its frames off by
/// `camera = (offset, noise)` (a lasting offset and uniform noise, latent units): the latent error
/// at the end to the target, the mean error to the
/// plan's path, and the gain and speed the tracker chose after each frame. The loop re-plans
/// through an ideal controller model (the speeds are observed only through one), the same
/// re-plans as without one (`through_the_identity_actuator_the_re_plans_are_the_plain_ones`).
fn run_on_robot(
    closed: bool,
    robot: (f32, f64),
    input_gains: Vec<f64>,
    time_scales: Vec<f64>,
    camera: (f32, f32),
) -> (f64, f64, Vec<(f64, f64)>) {
    run_on_robot_with(
        closed,
        robot,
        TrackerConfig {
            input_gains,
            time_scales,
            ..TrackerConfig::default()
        },
        camera,
    )
}

/// [`run_on_robot`] with the tracker's other settings from `tracker` (its candidates
/// included).
fn run_on_robot_with(
    closed: bool,
    robot: (f32, f64),
    tracker: TrackerConfig,
    camera: (f32, f32),
) -> (f64, f64, Vec<(f64, f64)>) {
    let (_, f) = model("koopman");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let target = LatentTarget {
        z: z_of(&constant_plan(&f, &start, 0.4, 150), 150, l),
        z_dot: vec![0.0; l],
    };
    let mut settings = ControlSettings::preset("setpoint_normal").unwrap();
    settings.horizon = 300;
    settings.optimiser.iterations = 200;
    let request = PlanRequest {
        settings,
        targets: vec![target.clone()],
        rest: LatentTarget {
            z: vec![0.0; l],
            z_dot: vec![0.0; l],
        },
        rest_pressure: vec![0.001; 4],
        latent_std: 1.0,
        model: "test".into(),
        rig_max_pressure: 0.9,
        rig_max_step_change: Some(0.1),
        actuator: None,
    };
    let plan = make_plan(&f, &request, &mut |_, _| true).unwrap();
    // The mechanism alone: no noise here, so a light increment weight (the default's heavier
    // one smooths a real camera's noise and converges more slowly).
    let config = TrackerConfig {
        disturbance_gain: 0.05,
        still_speed: f64::INFINITY,
        increment_weight: 1.0,
        ..tracker
    };
    let mut tr = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, Some(0.1), config).unwrap();
    tr.through_actuator(scr_core::actuator::ActuatorModel::ideal(4, 0.02))
        .unwrap();
    let mut robot_model = Rollout::new(f.time_scaled(robot.1), 1, 4);
    let mut s = start.clone();
    // The robot's gain about the plan's first (rest) pressure, as the candidates pivot.
    let p0 = plan.pressures[0][0];
    let mut path = 0.0;
    let mut choices = vec![];
    let mut rng = 12345u64;
    for k in 0..300 {
        let u: Vec<f32> = tr.commands()[k * 4..(k + 1) * 4]
            .iter()
            .map(|p| p0 + robot.0 * (p - p0))
            .collect();
        s = robot_model.forward(&s, &u).to_vec();
        path += s[..l]
            .iter()
            .zip(&plan.latent[k][..l])
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            .sqrt()
            / 300.0;
        if closed {
            let y: Vec<f32> = s[..l]
                .iter()
                .map(|v| {
                    rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    v + camera.0 + camera.1 * (((rng >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0)
                })
                .collect();
            tr.observe(k + 1, &y).unwrap();
            if tr.due(k + 1) {
                tr.replan().unwrap();
            }
            choices.push((tr.input_gain(), tr.time_scale()));
        }
    }
    let err = s[..l]
        .iter()
        .zip(&target.z)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum::<f64>()
        .sqrt();
    (err, path, choices)
}

#[test]
fn on_a_weaker_robot_the_closed_loop_ends_nearer_the_target() {
    let open = run_on_weaker_robot(false);
    let closed = run_on_weaker_robot(true);
    assert!(closed < 0.5 * open, "closed loop {closed} against open loop {open}");
}

#[test]
fn among_candidate_input_gains_the_tracker_finds_the_robots_and_follows_the_path_closer() {
    // The robot has 0.7 of the model's gain; the observers of 0.5, 1.0 and 1.4 mispredict
    // every motion, the one of 0.7 does not. Where the gain matters is the motion: the
    // disturbance alone (gain 1) reaches the held target too, by integrating the miss, but
    // lags the path on the way.
    let (_, alone, _) = run_on_weaker_robot_with(true, vec![1.0]);
    let (_, adaptive, chosen) = run_on_weaker_robot_with(true, vec![0.5, 0.7, 1.0, 1.4]);
    assert_eq!(chosen, 0.7f32 as f64, "the chosen gain");
    assert!(
        adaptive < 0.8 * alone,
        "path error with the robot's gain {adaptive} against the model's {alone}"
    );
    let (_, open, _) = run_on_weaker_robot_with(false, vec![1.0]);
    assert!(
        adaptive < 0.5 * open,
        "path error closed loop {adaptive} against open loop {open}"
    );
    // A single candidate is a fixed gain: the robot's own from the start does as well.
    let (_, fixed, chosen) = run_on_weaker_robot_with(true, vec![0.7]);
    assert_eq!(chosen, 0.7f32 as f64);
    assert!(
        fixed < 0.8 * alone,
        "path error with the robot's gain {fixed} against the model's {alone}"
    );
}

#[test]
fn among_candidate_speeds_the_tracker_finds_the_slower_robots_and_follows_the_path_closer() {
    // The robot is the model at 0.6 of its speed (a payload swings slower): its gain is the
    // model's, so only a candidate speed predicts its motion.
    let slow = (1.0, 0.6);
    let (_, alone, _) = run_on_robot(true, slow, vec![1.0], vec![1.0], (0.0, 0.0));
    let (_, adaptive, chosen) = run_on_robot(true, slow, vec![1.0], vec![0.6, 0.8, 1.0, 1.25], (0.0, 0.0));
    assert_eq!(chosen.last(), Some(&(1.0, 0.6)), "the chosen gain and speed");
    assert!(
        adaptive < 0.8 * alone,
        "path error with the robot's speed {adaptive} against the model's {alone}"
    );
    // With the gains as well (every pair one observer), the same speed and the model's gain.
    let (_, both, chosen) = run_on_robot(true, slow, vec![0.8, 1.0, 1.25], vec![0.6, 0.8, 1.0, 1.25], (0.0, 0.0));
    assert_eq!(chosen.last(), Some(&(1.0, 0.6)), "the chosen gain and speed among both");
    assert!(both < 0.8 * alone, "path error {both} against the model's own {alone}");
}

#[test]
fn a_candidate_speed_is_taken_only_where_it_predicts_clearly_better_than_the_models_own() {
    // The robot is the model at 0.8 of its speed: of the candidates 0.7 and 1.0 the slower
    // predicts it better (its squared error about a quarter). With no prior it is taken;
    // with a prior for the model's own speed stronger than that ratio it is not.
    let speeds = |speed_margin: f64| TrackerConfig {
        input_gains: vec![1.0],
        time_scales: vec![0.7, 1.0],
        speed_margin,
        ..TrackerConfig::default()
    };
    let (_, _, chosen) = run_on_robot_with(true, (1.0, 0.8), speeds(0.0), (0.0, 0.0));
    assert_eq!(chosen.last(), Some(&(1.0, 0.7)), "without a prior, the nearer speed");
    let (_, _, chosen) = run_on_robot_with(true, (1.0, 0.8), speeds(10.0), (0.0, 0.0));
    let other = chosen.iter().position(|c| *c != (1.0, 1.0));
    assert_eq!(
        other,
        None,
        "with a prior of 10, switched after frame {:?}",
        other.map(|k| k + 1)
    );
}

#[test]
fn without_a_controller_model_the_speeds_are_not_observed() {
    let (_, f) = model("koopman");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.4, 100);
    let config = TrackerConfig {
        time_scales: vec![0.6, 1.0],
        ..TrackerConfig::default()
    };
    let mut plain = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, None, config.clone()).unwrap();
    let mut through = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, None, config).unwrap();
    through
        .through_actuator(scr_core::actuator::ActuatorModel::ideal(4, 0.02))
        .unwrap();
    // The robot is the model at 0.6 of its speed.
    let mut robot = Rollout::new(f.time_scaled(0.6), 1, 4);
    let mut s = start;
    for k in 0..100 {
        s = robot.forward(&s, &plan.pressures[k]).to_vec();
        plain.observe(k + 1, &s[..l]).unwrap();
        through.observe(k + 1, &s[..l]).unwrap();
        assert_eq!(
            plain.time_scale(),
            1.0,
            "the plain loop took speed {} at frame {}",
            plain.time_scale(),
            k + 1
        );
    }
    assert_eq!(
        through.time_scale(),
        0.6,
        "through the controller model, the robot's speed"
    );
}

#[test]
fn on_a_robot_that_is_the_model_the_candidates_keep_its_gain_and_speed() {
    // No evidence against the model's gain and speed, only a lasting offset (the disturbance
    // takes it up) and noise: over the first frames, before the disturbance has learned the
    // offset, a candidate whose response happens to move toward it must not take over, nor
    // any later.
    let (_, _, chosen) = run_on_robot(
        true,
        (1.0, 1.0),
        TrackerConfig::default().input_gains,
        vec![0.7, 0.85, 1.0, 1.15],
        (0.05, 0.01),
    );
    let other = chosen.iter().position(|c| *c != (1.0, 1.0));
    assert_eq!(
        other,
        None,
        "switched after frame {:?} to {:?}",
        other.map(|k| k + 1),
        other.map(|k| chosen[k])
    );
}

/// The shipped VON tracking a plan of `t` steps whose commands `schedule(k)` gives (4 channels,
/// bar) on the twin, through an ideal controller model (every candidate observed), told the
/// twin's measured pressures and its encoded frames: the gain and speed the tracker chose
/// after each frame.
fn tracked_on_the_twin(t: usize, schedule: impl Fn(usize) -> [f32; 4]) -> Vec<(f64, f64)> {
    tracked_on_the_twin_with("von", t, schedule, false, TrackerConfig::default()).0
}

/// [`tracked_on_the_twin`] with the shipped `model` and the tracker's `config`; with `replans`
/// the loop closed as `scr track` closes it: the twin is sent the tracker's commands and every
/// due re-plan is made and spliced in. Also returns the commands sent.
fn tracked_on_the_twin_with(
    model: &str,
    t: usize,
    schedule: impl Fn(usize) -> [f32; 4],
    replans: bool,
    config: TrackerConfig,
) -> (Vec<(f64, f64)>, Vec<[f32; 4]>) {
    let path = format!("{}/../static/models/{model}.scrmodel", env!("CARGO_MANIFEST_DIR"));
    let m = scr_core::model::file::load_model(&std::fs::read(path).unwrap(), &Device::flex()).unwrap();
    let f = FlatDynamics::<f32>::from_model(&m).unwrap();
    let l = f.latent_dim;
    let mut twin = Twin::new(TwinConfig::default(), 3).unwrap();
    let encode = |twin: &mut Twin| -> (Vec<f32>, Vec<f32>) {
        let o = twin.observe();
        let px: Vec<f32> = o.image.iter().map(|&v| v as f32 / 255.0).collect();
        let (mu, _) = m.encode(tensor(px, [1, 1, 32, 32], &Device::flex())).unwrap();
        (
            mu.into_data().try_to_vec::<f32>().unwrap(),
            o.measured.map(|p| p as f32).to_vec(),
        )
    };
    let (z0, mut p) = encode(&mut twin);
    let start: Vec<f32> = z0.iter().copied().chain(std::iter::repeat_n(0.0, l)).collect();
    let u: Vec<f32> = (0..t).flat_map(&schedule).collect();
    let states = Rollout::new(f.clone(), t, 4).forward(&start, &u).to_vec();
    let plan = Plan {
        pressures: u.chunks(4).map(<[f32]>::to_vec).collect(),
        latent: states.chunks(2 * l).map(<[f32]>::to_vec).collect(),
        ..constant_plan(&f, &start, 0.0, t)
    };
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, Some(0.1), config).unwrap();
    tr.through_actuator(scr_core::actuator::ActuatorModel::ideal(4, 0.02))
        .unwrap();
    let (mut chosen, mut sent) = (vec![], vec![]);
    for k in 0..t {
        // The pressure measured at frame k drives the model's step from k.
        tr.measured(k, &p).unwrap();
        let command: [f32; 4] = if replans {
            tr.commands()[k * 4..(k + 1) * 4].try_into().unwrap()
        } else {
            schedule(k)
        };
        twin.command(command.map(f64::from)).unwrap();
        sent.push(command);
        twin.advance();
        let (y, next) = encode(&mut twin);
        tr.observe(k + 1, &y).unwrap();
        if replans && tr.due(k + 1) {
            tr.replan().unwrap();
        }
        p = next;
        chosen.push((tr.input_gain(), tr.time_scale()));
    }
    (chosen, sent)
}

#[test]
fn held_at_rest_the_candidates_keep_the_models_gain_and_speed() {
    // At rest nothing tells the gains or the speeds apart: the pressures sit at the pivot but
    // for the sensor's noise and offset, the frames move by the camera's noise only. A
    // candidate must not win on that noise (a low gain damps the sensor noise it is fed), or
    // the first motion after the rest would be re-planned on it.
    let chosen = tracked_on_the_twin(200, |_| [scr_core::control::REST_PRESSURE; 4]);
    let other = chosen.iter().position(|c| *c != (1.0, 1.0));
    assert_eq!(
        other,
        None,
        "switched after frame {:?} to {:?}",
        other.map(|k| k + 1),
        other.map(|k| chosen[k])
    );
}

#[test]
fn held_away_from_rest_the_choice_made_in_the_motion_stays() {
    // A 1 s cosine ramp of two chambers to 0.3 and 0.15 bar, then a 29 s hold. Once each
    // candidate's disturbance has taken up its offset (three of its time constants, 100
    // frames at the default gain 0.03), the hold tells the candidates apart by the sensor
    // noise they damp only. Scored on it, the choice wandered from 1.0 to 1.12, 1.25, 0.9,
    // 1.4 and 0.8 over the hold (measured before `excitation` looked at the commands' motion
    // rather than their distance from rest).
    let (ramp, t) = (50, 1500);
    let chosen = tracked_on_the_twin(t, |k| {
        let s = 0.5 - 0.5 * (std::f32::consts::PI * (k.min(ramp) as f32) / ramp as f32).cos();
        let r = scr_core::control::REST_PRESSURE;
        [r + s * (0.3 - r), r, r + s * (0.15 - r), r]
    });
    let scored = ramp + 100;
    let settled = chosen[scored];
    let other = chosen[scored..].iter().position(|c| *c != settled);
    assert_eq!(
        other,
        None,
        "chose {settled:?} by frame {}, then {:?} after frame {:?}",
        scored + 1,
        other.map(|k| chosen[scored + k]),
        other.map(|k| scored + 1 + k)
    );
}

#[test]
fn held_away_from_rest_with_the_loop_closed_the_choice_made_in_the_motion_stays() {
    // As above, with the re-plans the loop makes: in the hold they correct the camera's noise
    // and so move the commands, zigzagging by a few tenths of a kPa a step. Those corrections
    // answer noise; they do not tell the candidates apart. Summed over the 10-step window they
    // came to 1.4-1.7 kPa (six models, five twin seeds), near the default gate of 2 kPa, and
    // with a gate of 1 kPa, which a lab may set, the VON's choice moved from 1.12 to 1.0 at
    // frame 195 and Koopman + ABCD's from 1.0 to 0.7 at frame 628; their range is 0.5-0.7 kPa.
    for model in ["von", "koopman_abcd"] {
        let (ramp, t) = (50, 1500);
        let config = TrackerConfig {
            excitation: 0.01,
            ..TrackerConfig::default()
        };
        let (chosen, sent) = tracked_on_the_twin_with(
            model,
            t,
            |k| {
                let s = 0.5 - 0.5 * (std::f32::consts::PI * (k.min(ramp) as f32) / ramp as f32).cos();
                let r = scr_core::control::REST_PRESSURE;
                [r + s * (0.3 - r), r, r + s * (0.15 - r), r]
            },
            true,
            config.clone(),
        );
        // The ramp's last steps are in the prediction window for 10 more frames.
        let scored = ramp + config.score_horizon + 100;
        let settled = chosen[scored];
        let other = chosen[scored..].iter().position(|c| *c != settled);
        let step = sent[scored..]
            .windows(2)
            .map(|w| (0..4).map(|c| (w[1][c] - w[0][c]).abs()).fold(0.0, f32::max))
            .fold(0.0, f32::max);
        assert!(
            step > 1e-3,
            "{model}: the re-plans did not move the commands in the hold (largest step {step} bar): nothing tested"
        );
        assert_eq!(
            other,
            None,
            "{model}: chose {settled:?} by frame {}, then {:?} after frame {:?}",
            scored + 1,
            other.map(|k| chosen[scored + k]),
            other.map(|k| scored + 1 + k)
        );
    }
}

#[test]
fn bad_settings_and_frames_are_refused_by_name() {
    let (_, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.3, 20);
    for (config, field) in [
        (
            TrackerConfig {
                every: 0,
                ..TrackerConfig::default()
            },
            "tracker.every",
        ),
        (
            TrackerConfig {
                lead: 0,
                ..TrackerConfig::default()
            },
            "tracker.lead",
        ),
        (
            TrackerConfig {
                state_gain: 1.5,
                ..TrackerConfig::default()
            },
            "tracker.state_gain",
        ),
        (
            TrackerConfig {
                increment_weight: f64::NAN,
                ..TrackerConfig::default()
            },
            "tracker.increment_weight",
        ),
        (
            TrackerConfig {
                input_gains: vec![],
                ..TrackerConfig::default()
            },
            "tracker.input_gains",
        ),
        (
            TrackerConfig {
                input_gains: vec![1.0, -0.5],
                ..TrackerConfig::default()
            },
            "tracker.input_gains",
        ),
        (
            TrackerConfig {
                time_scales: vec![],
                ..TrackerConfig::default()
            },
            "tracker.time_scales",
        ),
        (
            TrackerConfig {
                time_scales: vec![1.0, f64::NAN],
                ..TrackerConfig::default()
            },
            "tracker.time_scales",
        ),
        (
            TrackerConfig {
                time_scales: vec![0.1],
                ..TrackerConfig::default()
            },
            "tracker.time_scales",
        ),
        (
            TrackerConfig {
                score_horizon: 0,
                ..TrackerConfig::default()
            },
            "tracker.score_horizon",
        ),
        (
            TrackerConfig {
                speed_margin: -0.1,
                ..TrackerConfig::default()
            },
            "tracker.speed_margin",
        ),
        (
            TrackerConfig {
                excitation: f64::NAN,
                ..TrackerConfig::default()
            },
            "tracker.excitation",
        ),
        (
            TrackerConfig {
                speed_margin: f64::INFINITY,
                ..TrackerConfig::default()
            },
            "tracker.speed_margin",
        ),
        (
            TrackerConfig {
                gain_memory: 0.0,
                ..TrackerConfig::default()
            },
            "tracker.gain_memory",
        ),
    ] {
        let e = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, None, config).unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
    }
    let e = Tracker::new(f.clone(), &plan, &start[..3], 1.0, 0.9, None, TrackerConfig::default()).unwrap_err();
    assert!(e.to_string().contains("start"), "{e}");
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, TrackerConfig::default()).unwrap();
    assert!(
        tr.observe(1, &[0.0; 3])
            .unwrap_err()
            .to_string()
            .contains("frame latent")
    );
    assert!(tr.observe(1, &vec![f32::NAN; l]).is_err());
    tr.observe(5, &vec![0.0; l]).unwrap();
    assert!(
        tr.observe(2, &vec![0.0; l]).unwrap_err().to_string().contains("step"),
        "frames come in order"
    );
    assert!(tr.observe(21, &vec![0.0; l]).is_err(), "past the plan's end");
}

/// Runs a constant-pressure plan (0.2 bar) on a robot that is the model, closed loop with
/// perfect frames, scored on every frame against the state that 0.4 bar holds; `aim` as
/// [`TrackerConfig::aim`]. The latent error to that target over the last second.
fn run_plan_that_misses(aim: f64) -> f64 {
    let (_, f) = model("koopman");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let target = LatentTarget {
        z: z_of(&constant_plan(&f, &start, 0.4, 150), 150, l),
        z_dot: vec![0.0; l],
    };
    let plan = constant_plan(&f, &start, 0.2, 300);
    let rest = LatentTarget {
        z: vec![0.0; l],
        z_dot: vec![0.0; l],
    };
    let config = TrackerConfig {
        aim,
        increment_weight: 1.0,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, Some(0.1), config).unwrap();
    tr.aim_at(&plan.evaluation, std::slice::from_ref(&target), &rest)
        .unwrap();
    let mut robot = Rollout::new(f, 1, 4);
    let mut s = start.clone();
    let mut err = 0.0;
    for k in 0..300 {
        let u = tr.commands()[k * 4..(k + 1) * 4].to_vec();
        s = robot.forward(&s, &u).to_vec();
        tr.observe(k + 1, &s[..l]).unwrap();
        if tr.due(k + 1) {
            tr.replan().unwrap();
        }
        if k >= 250 {
            err += s[..l]
                .iter()
                .zip(&target.z)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                .sqrt()
                / 50.0;
        }
    }
    err
}

#[test]
fn aimed_at_the_targets_the_loop_reaches_what_the_plan_missed() {
    // The plan's own path (0.2 bar) ends away from the target (0.4 bar's state): following it,
    // the loop keeps the miss; aimed at the target, it reaches it.
    let follow = run_plan_that_misses(0.0);
    let aimed = run_plan_that_misses(1.0);
    assert!(follow > 1e-2, "the plan misses the target ({follow})");
    assert!(
        aimed < 0.2 * follow,
        "aimed {aimed} against following the plan {follow}"
    );
}

#[test]
fn aiming_at_targets_the_plan_does_not_score_is_refused() {
    let (_, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.3, 20);
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, TrackerConfig::default()).unwrap();
    let rest = LatentTarget {
        z: vec![0.0; l],
        z_dot: vec![0.0; l],
    };
    // The plan scores target 0: none given, or one of the wrong size.
    assert!(
        tr.aim_at(&plan.evaluation, &[], &rest)
            .unwrap_err()
            .to_string()
            .contains("targets")
    );
    let short = LatentTarget {
        z: vec![0.0; 3],
        z_dot: vec![0.0; 3],
    };
    assert!(
        tr.aim_at(&plan.evaluation, &[short], &rest)
            .unwrap_err()
            .to_string()
            .contains("targets")
    );
    let e = Tracker::new(
        FlatDynamics::from_model(&model("von").0).unwrap(),
        &plan,
        &start,
        1.0,
        0.9,
        None,
        TrackerConfig {
            aim: 1.5,
            ..TrackerConfig::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("tracker.aim"), "{e}");
}

/// The disturbance the tracker learns on a robot that is the model but gets each command
/// 4 steps late (a slow valve), with the observer told the measured pressures or not.
fn disturbance_under_a_lagging_valve(told: bool) -> f32 {
    let (_, f) = model("von");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.4, 60);
    // The disturbance alone: the velocity correction would take up the lag as motion.
    let config = TrackerConfig {
        velocity_gain: 0.0,
        disturbance_gain: 0.1,
        still_speed: f64::INFINITY,
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, None, config).unwrap();
    let mut robot = Rollout::new(f, 1, 4);
    let mut s = start.clone();
    let valve = |k: usize| plan.pressures[k.saturating_sub(4)].clone();
    for k in 0..40 {
        // The pressure at frame k drives the step from k (as the model was trained).
        if told {
            tr.measured(k, &valve(k)).unwrap();
        }
        s = robot.forward(&s, &valve(k)).to_vec();
        tr.observe(k + 1, &s[..l]).unwrap();
    }
    tr.disturbance().iter().map(|d| d * d).sum::<f32>().sqrt()
}

#[test]
fn told_the_measured_pressures_the_observer_sees_a_slow_valve_as_no_disturbance() {
    let told = disturbance_under_a_lagging_valve(true);
    let blind = disturbance_under_a_lagging_valve(false);
    assert!(
        blind > 1e-4,
        "driven by the commands, the valve's lag shows as a disturbance ({blind})"
    );
    assert!(
        told < 1e-3 * blind,
        "driven by the measured pressures, the model state is the robot's ({told}; blind {blind})"
    );
}

#[test]
fn bad_measured_pressures_are_refused_by_name() {
    let (_, f) = model("von");
    let start = vec![0.0; 2 * f.latent_dim];
    let plan = constant_plan(&f, &start, 0.3, 20);
    let mut tr = Tracker::new(f, &plan, &start, 1.0, 0.9, None, TrackerConfig::default()).unwrap();
    assert!(
        tr.measured(0, &[0.1; 3])
            .unwrap_err()
            .to_string()
            .contains("measured pressure")
    );
    assert!(
        tr.measured(0, &[f32::NAN; 4])
            .unwrap_err()
            .to_string()
            .contains("measured pressure")
    );
    tr.measured(0, &[0.1; 4]).unwrap();
}

/// A slow valve: 2 steps of dead time, a 0.1 s lag.
fn slow_valve() -> scr_core::actuator::ActuatorModel {
    let mut a = scr_core::actuator::ActuatorModel::ideal(4, 0.02);
    for c in &mut a.channels {
        *c = scr_core::actuator::ChannelModel {
            dead_time_steps: 2,
            time_constant: 0.1,
            rise_rate: 5.0,
            fall_rate: 5.0,
            max_pressure: None,
            offset: 0.0,
        };
    }
    a
}

/// Tracks a step plan's latent path on a robot that is the model behind `valve`, told the
/// measured pressures, re-planning through `through` (or treating commands as pressures);
/// the RMS latent error to the plan's path over the run, and the amendments.
fn track_behind_a_valve(
    valve: &scr_core::actuator::ActuatorModel,
    through: Option<scr_core::actuator::ActuatorModel>,
) -> (f64, Vec<Vec<f32>>) {
    let (_, f) = model("koopman");
    let l = f.latent_dim;
    let start = vec![0.0; 2 * l];
    let plan = constant_plan(&f, &start, 0.4, 120);
    // One speed: the speeds are observed only through a controller model, so with them the
    // two loops would differ by more than the actuator's pass.
    let config = TrackerConfig {
        disturbance_gain: 0.0,
        increment_weight: 0.1,
        time_scales: vec![1.0],
        ..TrackerConfig::default()
    };
    let mut tr = Tracker::new(f.clone(), &plan, &start, 1.0, 0.9, None, config).unwrap();
    if let Some(a) = through {
        tr.through_actuator(a).unwrap();
    }
    let mut robot = Rollout::new(f, 1, 4);
    let (mut s, mut chamber) = (start.clone(), [0.001f64; 4]);
    let (mut err, mut amendments) = (0.0, Vec::new());
    for k in 0..100 {
        let p: Vec<f32> = chamber.iter().map(|&c| c as f32).collect();
        tr.measured(k, &p).unwrap();
        s = robot.forward(&s, &p).to_vec();
        // The valve: the chamber after this step follows the command sent `dead` steps ago.
        for (c, ch) in valve.channels.iter().enumerate() {
            let u = tr.commands()[(k + 1).saturating_sub(ch.dead_time_steps) * 4 + c] as f64;
            chamber[c] = ch.step(chamber[c], u, 0.02);
        }
        tr.observe(k + 1, &s[..l]).unwrap();
        if tr.due(k + 1)
            && let Some(a) = tr.replan().unwrap()
        {
            amendments.push(a.pressures.concat());
        }
        // Scored once the first re-plans act (step 5 + lead 3 + dead time 2).
        if k >= 15 {
            err += z_of(&plan, k + 1, l)
                .iter()
                .zip(&s[..l])
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                / 85.0;
        }
    }
    (err.sqrt(), amendments)
}

#[test]
fn through_the_identity_actuator_the_re_plans_are_the_plain_ones() {
    let ideal = scr_core::actuator::ActuatorModel::ideal(4, 0.02);
    let (_, plain) = track_behind_a_valve(&ideal, None);
    let (_, through) = track_behind_a_valve(&ideal, Some(ideal.clone()));
    assert!(!plain.is_empty());
    let worst = plain
        .iter()
        .flatten()
        .zip(through.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "amendments differ by up to {worst} bar");
}

#[test]
fn through_the_valve_model_the_loop_follows_the_path_a_slow_valve_delays() {
    let valve = slow_valve();
    let (blind, _) = track_behind_a_valve(&valve, None);
    let (aware, _) = track_behind_a_valve(&valve, Some(valve.clone()));
    assert!(
        aware < 0.95 * blind,
        "through the valve model {aware:.4e}, treating commands as pressures {blind:.4e}"
    );
}
