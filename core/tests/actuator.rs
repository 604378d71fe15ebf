//! Identification of the pressure controller against known answers: a synthetic recording
//! made with known parameters (sensor noise included), the twin's own controller and a
//! slower variant of it (the twin's parameters are the independent truth; its dead time is
//! the one step between sending a setpoint and the next frame), and every bad input named.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use scr_core::actuator::excitation::excitation;
use scr_core::actuator::identify::{IdentifyOptions, identify};
use scr_core::actuator::{ActuatorError, ActuatorModel, ChannelModel};
use scr_core::twin::{Twin, TwinConfig};

const DT: f64 = 0.02;

fn plan(seconds: f64, seed: u64) -> Vec<Vec<f64>> {
    excitation(4, 0.9, 0.1, 0.001, seconds, DT, seed)
}

fn within(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol * want.abs(),
        "{what}: identified {got}, true {want}"
    );
}

/// Row-major commanded and measured pressures of the twin under `plan`, as recordings
/// hold them: frame `k` measured, then setpoint `k` sent (so the sampling itself is a dead
/// time of one step).
fn twin_run(config: TwinConfig, plan: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>) {
    let mut twin = Twin::new(config, 3).unwrap();
    let (mut u, mut y) = (Vec::new(), Vec::new());
    for row in plan {
        let cmd = [row[0], row[1], row[2], row[3]];
        y.extend(twin.measure());
        twin.command(cmd).unwrap();
        twin.advance();
        u.extend(cmd);
    }
    (u, y)
}

#[test]
fn known_parameters_are_recovered_from_a_noisy_synthetic_recording() {
    let truth = [
        ChannelModel {
            dead_time_steps: 2,
            time_constant: 0.12,
            rise_rate: 1.2,
            fall_rate: 0.8,
            max_pressure: None,
            offset: 0.002,
        },
        ChannelModel {
            dead_time_steps: 0,
            time_constant: 0.05,
            rise_rate: 2.0,
            fall_rate: 2.5,
            max_pressure: None,
            offset: -0.001,
        },
        ChannelModel {
            dead_time_steps: 1,
            time_constant: 0.2,
            rise_rate: 0.9,
            fall_rate: 1.4,
            max_pressure: None,
            offset: 0.0,
        },
        ChannelModel {
            dead_time_steps: 3,
            time_constant: 0.08,
            rise_rate: 1.5,
            fall_rate: 1.5,
            max_pressure: Some(0.5),
            offset: 0.001,
        },
    ];
    let plan = plan(90.0, 1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let noise = Normal::new(0.0, 0.003).unwrap();
    let n = plan.len();
    let (mut u, mut y) = (vec![0.0; 4 * n], vec![0.0; 4 * n]);
    for (c, m) in truth.iter().enumerate() {
        let col: Vec<f64> = plan.iter().map(|r| r[c]).collect();
        for (k, v) in m.simulate(&col, 0.0, DT).into_iter().enumerate() {
            u[4 * k + c] = col[k];
            y[4 * k + c] = v + noise.sample(&mut rng);
        }
    }
    let fit = identify(&u, &y, 4, DT, &IdentifyOptions::default()).unwrap();
    for (c, (got, want)) in fit.channels.iter().zip(&truth).enumerate() {
        assert_eq!(got.dead_time_steps, want.dead_time_steps, "p{}", c + 1);
        within(
            got.time_constant,
            want.time_constant,
            0.1,
            &format!("p{} time constant", c + 1),
        );
        within(got.rise_rate, want.rise_rate, 0.1, &format!("p{} rise rate", c + 1));
        within(got.fall_rate, want.fall_rate, 0.1, &format!("p{} fall rate", c + 1));
        assert!(
            (got.offset - want.offset).abs() < 1e-3,
            "p{} offset {}",
            c + 1,
            got.offset
        );
    }
    let sat = fit.channels[3].max_pressure.expect("p4 saturates in the recording");
    within(sat, 0.5, 0.05, "p4 saturation");
    assert!(fit.channels[0].max_pressure.is_none(), "p1 never saturates");
    // The free run reproduces the recording to about the sensor noise (0.3 kPa).
    for f in fit.fit.as_ref().unwrap() {
        assert!(f.rmse_free_kpa < 0.5 && f.rmse_one_step_kpa < 0.5, "{f:?}");
    }
}

/// A recording too smooth to reach the valve's rate limit says nothing of it: the fit says
/// "not reached" and keeps the rate at what the chamber was seen to do, never above the
/// true limit (it made one 1.6 times the twin's before).
#[test]
fn a_rate_the_recording_never_reached_is_not_made_up() {
    let mut config = TwinConfig::default();
    config.pressure.rate_limit = 0.9;
    // Two minutes of slow waves from rest, a period per channel: at most 0.14 bar/s.
    let plan: Vec<Vec<f64>> = (0..6000)
        .map(|k| {
            let t = k as f64 * DT;
            [13.0, 17.0, 19.0, 23.0]
                .iter()
                .map(|period| 0.001 + 0.29 * (1.0 - (2.0 * std::f64::consts::PI * t / period).cos()))
                .collect()
        })
        .collect();
    let (u, y) = twin_run(config, &plan);
    let fit = identify(&u, &y, 4, DT, &IdentifyOptions::default()).unwrap();
    for (c, (m, f)) in fit.channels.iter().zip(fit.fit.as_ref().unwrap()).enumerate() {
        assert!(!f.rise_rate_reached && !f.fall_rate_reached, "p{}: {f:?}", c + 1);
        for (what, rate) in [("rise", m.rise_rate), ("fall", m.fall_rate)] {
            assert!(
                rate <= 0.9 && rate > 0.05,
                "p{} {what} rate {rate} bar/s: the twin's limit is 0.9",
                c + 1
            );
        }
    }
    // The excitation reaches the limit: the rates are said to be seen.
    let (u, y) = twin_run(TwinConfig::default(), &self::plan(30.0, 2));
    let fit = identify(&u, &y, 4, DT, &IdentifyOptions::default()).unwrap();
    assert!(
        fit.fit
            .unwrap()
            .iter()
            .all(|f| f.rise_rate_reached && f.fall_rate_reached)
    );
}

#[test]
fn the_twins_controller_and_a_slower_variant_are_recovered() {
    for (tau, rate) in [(0.08, 1.5), (0.16, 0.75)] {
        let mut config = TwinConfig::default();
        config.pressure.time_constant = tau;
        config.pressure.rate_limit = rate;
        let (u, y) = twin_run(config, &plan(60.0, 2));
        let fit = identify(&u, &y, 4, DT, &IdentifyOptions::default()).unwrap();
        for (c, m) in fit.channels.iter().enumerate() {
            assert_eq!(m.dead_time_steps, 1, "p{}: the one-step sampling delay", c + 1);
            within(
                m.time_constant,
                tau,
                0.1,
                &format!("twin tau={tau} p{} time constant", c + 1),
            );
            within(
                m.rise_rate,
                rate,
                0.1,
                &format!("twin rate={rate} p{} rise rate", c + 1),
            );
            within(
                m.fall_rate,
                rate,
                0.1,
                &format!("twin rate={rate} p{} fall rate", c + 1),
            );
        }
    }
}

#[test]
fn recordings_that_cannot_be_identified_say_what_is_missing() {
    let err = |u: &[f64], y: &[f64]| {
        identify(u, y, 4, DT, &IdentifyOptions::default())
            .unwrap_err()
            .to_string()
    };
    let short = vec![0.1; 4 * 100];
    assert!(err(&short, &short).contains("too short"), "{}", err(&short, &short));
    let (mut u, y) = twin_run(TwinConfig::default(), &plan(10.0, 3));
    let mut flat = u.clone();
    for k in 0..flat.len() / 4 {
        flat[4 * k + 2] = 0.3;
    }
    let e = err(&flat, &y);
    assert!(e.contains("channel p3") && e.contains("nothing to identify"), "{e}");
    u[41] = f64::NAN;
    let e = err(&u, &y);
    assert!(e.contains("commanded pressure of frame 10, p2 is not a number"), "{e}");
    assert!(err(&u[..8], &y[..4]).contains("do not make frames"));
}

#[test]
fn actuator_files_name_every_bad_key() {
    let good = ActuatorModel::ideal(4, DT);
    let text = good.to_json();
    assert_eq!(ActuatorModel::from_json(&text, 4).unwrap(), good);
    let e = ActuatorModel::from_json(&text, 2).unwrap_err();
    assert!(e.to_string().contains("the rig has 2 pressure channels"), "{e}");
    let mut bad = good.clone();
    bad.channels[2].time_constant = -0.1;
    let e = ActuatorModel::from_json(&bad.to_json(), 4).unwrap_err();
    assert!(
        matches!(&e, ActuatorError::Parameter { key, .. } if key == "channels[2].time_constant"),
        "{e}"
    );
    let mut bad = good.clone();
    bad.channels[0].fall_rate = f64::INFINITY;
    // JSON has no infinity: serde writes null, which is not a number.
    assert!(ActuatorModel::from_json(&bad.to_json(), 4).is_err());
    let unknown = text.replacen("\"dt\"", "\"speed\": 1, \"dt\"", 1);
    let e = ActuatorModel::from_json(&unknown, 4).unwrap_err();
    assert!(e.to_string().contains("unknown field `speed`"), "{e}");
    assert!(
        ActuatorModel::from_json("[]", 4)
            .unwrap_err()
            .to_string()
            .contains("not an actuator file")
    );
}

#[test]
fn the_ideal_controller_passes_commands_through() {
    let m = ChannelModel::ideal();
    let u = [0.0, 0.3, 0.3, 0.1, 0.9];
    let y = m.simulate(&u, 0.0, DT);
    for (a, b) in y.iter().zip(&u) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
}
