//! Plan validation against the rig's limits: every violation is reported with its step and
//! channel, and nothing of a rejected plan ever reaches the valves.

use crate::protocol::{Limits, Violation, ViolationCode};

/// Most violations reported for one plan: checking stops there, so a hostile 4 MB plan
/// costs one pass that ends early, not a list of a million messages (it was 1.2 s of CPU
/// and 400 MB per message).
pub const MAX_VIOLATIONS: usize = 100;

/// Checks a plan: an empty result means it may be streamed. The one plan check of the
/// bridge (upload and execute both use its result). `rest` is the pressure the rig holds
/// before the first step (the first step's change is measured from it). At most
/// [`MAX_VIOLATIONS`] are returned, in step order.
pub fn check_plan(pressures: &[Vec<f64>], dt: f64, limits: &Limits, rest: &[f64]) -> Vec<Violation> {
    let mut out = Vec::new();
    let whole = |code, message: String| Violation {
        step: None,
        channel: None,
        code,
        message,
    };
    if (dt - limits.dt).abs() > 1e-9 || !dt.is_finite() {
        out.push(whole(
            ViolationCode::WrongDt,
            format!("dt = {dt} s, the rig streams at {} s", limits.dt),
        ));
    }
    if pressures.is_empty() {
        out.push(whole(ViolationCode::Empty, "the plan has no steps".into()));
    }
    if pressures.len() > limits.max_steps {
        // Not checked step by step: it cannot run whatever its values are.
        out.push(whole(
            ViolationCode::TooLong,
            format!("{} steps exceed the limit of {}", pressures.len(), limits.max_steps),
        ));
        return out;
    }
    let mut prev: &[f64] = rest;
    for (t, row) in pressures.iter().enumerate() {
        if out.len() >= MAX_VIOLATIONS {
            out.truncate(MAX_VIOLATIONS);
            break;
        }
        check_row(t, row, prev, limits, &mut out);
        if row.len() == limits.max_pressure.len() {
            prev = row;
        }
    }
    out.truncate(MAX_VIOLATIONS);
    out
}

/// The violations of step `t` (`prev` is the step before, or rest).
fn check_row(t: usize, row: &[f64], prev: &[f64], limits: &Limits, out: &mut Vec<Violation>) {
    let channels = limits.max_pressure.len();
    let mut push = |channel, code, message: String| {
        out.push(Violation {
            step: Some(t),
            channel,
            code,
            message,
        })
    };
    if row.len() != channels {
        push(
            None,
            ViolationCode::WrongChannels,
            format!("{} values, the rig has {channels} channels", row.len()),
        );
        return;
    }
    for (c, &p) in row.iter().enumerate() {
        if !p.is_finite() {
            push(Some(c), ViolationCode::NotFinite, format!("{p} is not a number"));
            continue;
        }
        if p < 0.0 {
            push(Some(c), ViolationCode::Negative, format!("{p} bar < 0"));
        }
        if p > limits.max_pressure[c] {
            push(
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
}

/// Fewest steps of a ramp to rest (4 x 20 ms: a plan stopped at low pressure is at rest and
/// vented within 100 ms).
pub const MIN_RAMP_STEPS: usize = 4;

/// The setpoints from `last` down to `rest` after a stop: linear, at least
/// [`MIN_RAMP_STEPS`] steps, and as many more as it takes that no step changes a channel by
/// more than `max_step_change`, the limit every plan must respect (a fixed 4-step ramp from
/// 0.6 bar changed 0.15 bar per step). The last setpoint is `rest`.
pub fn ramp_to_rest(last: &[f64], rest: &[f64], max_step_change: f64) -> Vec<Vec<f64>> {
    let span = last.iter().zip(rest).map(|(l, r)| (l - r).abs()).fold(0.0f64, f64::max);
    let steps = if max_step_change > 0.0 && span.is_finite() {
        // A hair under the limit, so rounding never lands a step just above it.
        MIN_RAMP_STEPS.max((span / (max_step_change * (1.0 - 1e-9))).ceil() as usize)
    } else {
        MIN_RAMP_STEPS
    };
    (1..=steps)
        .map(|k| {
            let a = k as f64 / steps as f64;
            // Exactly rest at the end, not rest plus rounding.
            last.iter()
                .zip(rest)
                .map(|(l, r)| if k == steps { *r } else { l + a * (r - l) })
                .collect()
        })
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Limits of the unit tests: 0.9 bar, 0.05 bar per step, 100 steps.
    pub(crate) fn limits() -> Limits {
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
        assert!(check_plan(&plan, 0.02, &limits(), &[0.0; 4]).is_empty());
    }

    #[test]
    fn every_violation_is_listed_with_step_and_channel() {
        let mut plan: Vec<Vec<f64>> = vec![vec![0.0; 4]; 10];
        plan[2][1] = f64::NAN;
        plan[4][3] = -0.01;
        plan[6] = vec![0.0, 0.0, 0.0];
        plan[7][0] = 0.04;
        plan[8][0] = 0.95; // above max and a large step
        let v = check_plan(&plan, 0.01, &limits(), &[0.0; 4]);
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
            check_plan(&long, 0.02, &limits(), &[0.0; 4])
                .iter()
                .any(|x| x.code == ViolationCode::TooLong)
        );
        assert!(
            check_plan(&[], 0.02, &limits(), &[0.0; 4])
                .iter()
                .any(|x| x.code == ViolationCode::Empty)
        );
        // The first step is measured from rest.
        let jump = vec![vec![0.5, 0.0, 0.0, 0.0]];
        assert!(
            check_plan(&jump, 0.02, &limits(), &[0.0; 4])
                .iter()
                .any(|x| x.code == ViolationCode::StepTooLarge)
        );
    }

    #[test]
    fn a_huge_bad_plan_is_checked_only_up_to_the_cap() {
        let mut l = limits();
        l.max_steps = 1_000_000;
        // Every value of every step is wrong: four violations per step, 800k in all.
        let plan = vec![vec![-1.0; 4]; 200_000];
        let v = check_plan(&plan, 0.02, &l, &[0.0; 4]);
        assert_eq!(v.len(), MAX_VIOLATIONS);
        assert_eq!(v[0].step, Some(0));
        assert!(v.iter().all(|x| x.step.unwrap() < 60), "the first steps only");
        // A plan over the step limit is refused as a whole, without a step-wise pass.
        let long = vec![vec![-1.0; 4]; 101];
        let v = check_plan(&long, 0.02, &limits(), &[0.0; 4]);
        assert_eq!(
            v.iter().map(|x| x.code).collect::<Vec<_>>(),
            vec![ViolationCode::TooLong]
        );
    }

    #[test]
    fn the_ramp_to_rest_keeps_the_rate_limit() {
        let rest = [0.001; 4];
        // From 0.6 bar with 0.1 bar per step: 6 steps, not 4 of 0.15.
        let r = ramp_to_rest(&[0.6, 0.3, 0.001, 0.0], &rest, 0.1);
        assert_eq!(r.len(), 6);
        let mut prev = vec![0.6, 0.3, 0.001, 0.0];
        for sp in &r {
            for (a, b) in sp.iter().zip(&prev) {
                assert!((a - b).abs() <= 0.1 + 1e-12, "{prev:?} -> {sp:?}");
            }
            prev = sp.clone();
        }
        assert_eq!(r.last().unwrap(), &rest.to_vec());
        // A low stop still takes the short ramp.
        assert_eq!(ramp_to_rest(&[0.1; 4], &rest, 0.1).len(), MIN_RAMP_STEPS);
        // The whole range at a tight limit.
        let r = ramp_to_rest(&[0.9; 4], &rest, 0.05);
        assert_eq!(r.len(), 18);
        assert!(
            check_plan(
                &r,
                0.02,
                &Limits {
                    max_step_change: 0.05,
                    ..limits()
                },
                &[0.9; 4]
            )
            .is_empty()
        );
    }
}
