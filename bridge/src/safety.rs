//! Plan validation against the rig's limits: every violation is reported with its step and
//! channel, and nothing of a rejected plan ever reaches the valves.

use crate::protocol::{Limits, Violation, ViolationCode};

/// Checks a plan; an empty result means it may be streamed. `rest` is the pressure the rig
/// holds before the first step (the first step's change is measured from it).
pub fn validate_plan(
    pressures: &[Vec<f64>],
    dt: f64,
    limits: &Limits,
    rest: &[f64],
) -> Vec<Violation> {
    let mut out = Vec::new();
    let push = |out: &mut Vec<Violation>, step, channel, code, message: String| {
        out.push(Violation {
            step,
            channel,
            code,
            message,
        });
    };
    if (dt - limits.dt).abs() > 1e-9 || !dt.is_finite() {
        push(
            &mut out,
            None,
            None,
            ViolationCode::WrongDt,
            format!("dt = {dt} s, the rig streams at {} s", limits.dt),
        );
    }
    if pressures.is_empty() {
        push(
            &mut out,
            None,
            None,
            ViolationCode::Empty,
            "the plan has no steps".into(),
        );
    }
    if pressures.len() > limits.max_steps {
        push(
            &mut out,
            None,
            None,
            ViolationCode::TooLong,
            format!(
                "{} steps exceed the limit of {}",
                pressures.len(),
                limits.max_steps
            ),
        );
    }
    let channels = limits.max_pressure.len();
    let mut prev: Vec<f64> = rest.to_vec();
    for (t, row) in pressures.iter().enumerate() {
        if row.len() != channels {
            push(
                &mut out,
                Some(t),
                None,
                ViolationCode::WrongChannels,
                format!("{} values, the rig has {channels} channels", row.len()),
            );
            continue;
        }
        for (c, &p) in row.iter().enumerate() {
            if !p.is_finite() {
                push(
                    &mut out,
                    Some(t),
                    Some(c),
                    ViolationCode::NotFinite,
                    format!("{p} is not a number"),
                );
                continue;
            }
            if p < 0.0 {
                push(
                    &mut out,
                    Some(t),
                    Some(c),
                    ViolationCode::Negative,
                    format!("{p} bar < 0"),
                );
            }
            if p > limits.max_pressure[c] {
                push(
                    &mut out,
                    Some(t),
                    Some(c),
                    ViolationCode::AboveMax,
                    format!("{p} bar > {} bar", limits.max_pressure[c]),
                );
            }
            if let Some(&q) = prev.get(c)
                && q.is_finite()
                && (p - q).abs() > limits.max_step_change + 1e-12
            {
                push(
                    &mut out,
                    Some(t),
                    Some(c),
                    ViolationCode::StepTooLarge,
                    format!(
                        "change {:.4} bar from the previous step exceeds {} bar",
                        p - q,
                        limits.max_step_change
                    ),
                );
            }
        }
        prev = row.clone();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_pressure: vec![0.9; 4],
            max_step_change: 0.05,
            max_steps: 100,
            dt: 0.02,
        }
    }

    #[test]
    fn a_good_plan_passes() {
        let plan: Vec<Vec<f64>> = (0..50).map(|t| vec![0.01 * t as f64; 4]).collect();
        assert!(validate_plan(&plan, 0.02, &limits(), &[0.0; 4]).is_empty());
    }

    #[test]
    fn every_violation_is_listed_with_step_and_channel() {
        let mut plan: Vec<Vec<f64>> = vec![vec![0.0; 4]; 10];
        plan[2][1] = f64::NAN;
        plan[4][3] = -0.01;
        plan[6] = vec![0.0, 0.0, 0.0];
        plan[7][0] = 0.04;
        plan[8][0] = 0.95; // above max and a large step
        let v = validate_plan(&plan, 0.01, &limits(), &[0.0; 4]);
        let has = |step, channel, code| {
            v.iter()
                .any(|x| x.step == step && x.channel == channel && x.code == code)
        };
        assert!(has(None, None, ViolationCode::WrongDt));
        assert!(has(Some(2), Some(1), ViolationCode::NotFinite));
        assert!(has(Some(4), Some(3), ViolationCode::Negative));
        assert!(has(Some(6), None, ViolationCode::WrongChannels));
        assert!(has(Some(8), Some(0), ViolationCode::AboveMax));
        assert!(has(Some(8), Some(0), ViolationCode::StepTooLarge));
        assert!(!has(Some(7), Some(0), ViolationCode::StepTooLarge));
        let long = vec![vec![0.0; 4]; 101];
        assert!(
            validate_plan(&long, 0.02, &limits(), &[0.0; 4])
                .iter()
                .any(|x| x.code == ViolationCode::TooLong)
        );
        assert!(
            validate_plan(&[], 0.02, &limits(), &[0.0; 4])
                .iter()
                .any(|x| x.code == ViolationCode::Empty)
        );
        // The first step is measured from rest.
        let jump = vec![vec![0.5, 0.0, 0.0, 0.0]];
        assert!(
            validate_plan(&jump, 0.02, &limits(), &[0.0; 4])
                .iter()
                .any(|x| x.code == ViolationCode::StepTooLarge)
        );
    }
}
