//! Identification of the pressure controller from commanded against measured pressures:
//! per channel, the dead time by search over `0..=max_dead_time` steps and, for each, the
//! time constant, rise and fall rates and sensor offset by Nelder-Mead on the free-run
//! error (the model driven by the commands alone, which is how a plan uses it); the
//! saturation from settled frames that stay below their command.

use super::{ACTUATOR_VERSION, ActuatorError, ActuatorModel, ChannelFit, ChannelModel};

/// Fewest frames a recording must have (5 s at 50 Hz).
pub const MIN_FRAMES: usize = 250;
/// Frames a command must have stayed constant for its frame to count as settled.
const SETTLED: usize = 25;

/// Settings of the fit.
#[derive(Clone, Debug)]
pub struct IdentifyOptions {
    /// Longest dead time tried, in steps (default: 5).
    pub max_dead_time: usize,
    /// Frames used for fitting (the first ones; the error is reported on all) (default: 15_000).
    pub max_fit_frames: usize,
    /// A channel whose commands never moved is given the parameters of the channel whose
    /// commands moved most (the chambers of one robot share one valve design), its sensor
    /// offset 0, where otherwise it is refused: for fits from the runs of plans
    /// ([`super::learned`]), which need not move every chamber (default: `false`).
    pub lend_to_still_channels: bool,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            max_dead_time: 5,
            max_fit_frames: 15_000,
            lend_to_still_channels: false,
        }
    }
}

/// Less than this range of commands (bar, 2 kPa) is nothing to identify.
const MIN_RANGE: f64 = 0.02;

/// One channel's data: per run, its commands and measured pressures.
type Runs = Vec<(Vec<f64>, Vec<f64>)>;

/// Identifies every channel from row-major `(N, channels)` commanded and measured pressures
/// (bar; frame `k` holds the command that preceded measurement `k`).
pub fn identify(
    commanded: &[f64],
    measured: &[f64],
    channels: usize,
    dt: f64,
    options: &IdentifyOptions,
) -> Result<ActuatorModel, ActuatorError> {
    identify_runs(&[(commanded, measured)], channels, dt, options)
}

/// [`identify`] from several runs (each row-major `(N_i, channels)` commanded and measured
/// pressures, in the same convention), fitted together: each run's free run starts from its
/// own first measured pressure, so the jump from one run's end to the next one's rest is no
/// error of the model. At least [`MIN_FRAMES`] frames in all.
pub fn identify_runs(
    runs: &[(&[f64], &[f64])],
    channels: usize,
    dt: f64,
    options: &IdentifyOptions,
) -> Result<ActuatorModel, ActuatorError> {
    for (i, (u, y)) in runs.iter().enumerate() {
        check_inputs(u, y, channels).map_err(|e| match (e, runs.len()) {
            (ActuatorError::Recording(why), n) if n > 1 => ActuatorError::Recording(format!("run {}: {why}", i + 1)),
            (e, _) => e,
        })?;
    }
    let frames: usize = runs.iter().map(|(u, _)| u.len() / channels.max(1)).sum();
    if frames < MIN_FRAMES {
        return Err(ActuatorError::Recording(format!(
            "{frames} frames ({:.1} s) are too short: at least {MIN_FRAMES} (5 s) are needed",
            frames as f64 * dt
        )));
    }
    let column = |v: &[f64], c: usize| v.iter().skip(c).step_by(channels).copied().collect::<Vec<f64>>();
    let data: Vec<Runs> = (0..channels)
        .map(|c| runs.iter().map(|(u, y)| (column(u, c), column(y, c))).collect())
        .collect();
    let range = |runs: &Runs| {
        let all = || runs.iter().flat_map(|(u, _)| u.iter().copied());
        all().fold(f64::NEG_INFINITY, f64::max) - all().fold(f64::INFINITY, f64::min)
    };
    let ranges: Vec<f64> = data.iter().map(range).collect();
    let widest = (0..channels).max_by(|&a, &b| ranges[a].total_cmp(&ranges[b]));
    // Refused before any fit is made (the fits take seconds on a long recording).
    let lend = options.lend_to_still_channels && widest.is_some_and(|w| ranges[w] >= MIN_RANGE);
    if let Some(c) = (0..channels).find(|&c| ranges[c] < MIN_RANGE && !lend) {
        return Err(ActuatorError::Recording(format!(
            "channel p{}: the commanded pressure stays within {:.1} kPa: nothing to identify (excite it, e.g. `scr identify-actuator --twin` or the excitation plan)",
            c + 1,
            ranges[c] * 100.0
        )));
    }
    let mut models: Vec<Option<ChannelModel>> = (0..channels)
        .map(|c| (ranges[c] >= MIN_RANGE).then(|| fit_channel(&data[c], dt, options)))
        .collect();
    // Per channel: whether its rise and fall rates were seen limiting (a lent one's were not).
    let reached: Vec<[bool; 2]> = models
        .iter_mut()
        .zip(&data)
        .map(|(m, runs)| m.as_mut().map_or([false; 2], |m| bound_unseen_rates(m, runs, dt)))
        .collect();
    let donor = widest.and_then(|w| models[w].clone());
    let models: Vec<ChannelModel> = models
        .into_iter()
        .map(|m| m.or_else(|| donor.clone().map(|d| ChannelModel { offset: 0.0, ..d })))
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| ActuatorError::Recording("no channel's commands moved".into()))?;
    let fits = models
        .iter()
        .zip(&data)
        .zip(&reached)
        .map(|((m, runs), &[rise, fall])| ChannelFit {
            rise_rate_reached: rise,
            fall_rate_reached: fall,
            ..report(m, runs, dt)
        })
        .collect();
    Ok(ActuatorModel {
        version: ACTUATOR_VERSION,
        dt,
        channels: models,
        fit: Some(fits),
        source: String::new(),
    })
}

fn check_inputs(commanded: &[f64], measured: &[f64], channels: usize) -> Result<(), ActuatorError> {
    if channels == 0 || commanded.len() != measured.len() || !commanded.len().is_multiple_of(channels) {
        return Err(ActuatorError::Recording(format!(
            "{} commanded and {} measured values do not make frames of {channels} channels",
            commanded.len(),
            measured.len()
        )));
    }
    if let Some(i) = commanded.iter().chain(measured).position(|v| !v.is_finite()) {
        let which = if i < commanded.len() { "commanded" } else { "measured" };
        let i = i % commanded.len();
        return Err(ActuatorError::Recording(format!(
            "the {which} pressure of frame {}, p{} is not a number",
            i / channels,
            i % channels + 1
        )));
    }
    Ok(())
}

/// Frames whose command has been constant for [`SETTLED`] frames.
fn settled(u: &[f64]) -> Vec<usize> {
    let mut run = 0;
    (0..u.len())
        .filter(|&k| {
            run = if k > 0 && (u[k] - u[k - 1]).abs() < 1e-9 {
                run + 1
            } else {
                0
            };
            run >= SETTLED
        })
        .collect()
}

fn quantile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Starting values from the data: offset from settled frames, rates from the fastest
/// measured changes, saturation from settled frames far below their command.
/// Each run is read on its own: the jump from one run's end to the next one's start is no
/// rate of the valve (three such jumps among 600 frames made the starting rate 20 bar/s,
/// from which the search did not come back).
fn initial(runs: &Runs, dt: f64) -> (ChannelModel, Option<f64>) {
    // Settled frames as (command, measured) pairs, and the measured changes, within runs.
    let calm: Vec<(f64, f64)> = runs
        .iter()
        .flat_map(|(u, y)| settled(u).into_iter().map(|k| (u[k], y[k])))
        .collect();
    let offset = quantile(calm.iter().map(|(u, y)| y - u).collect(), 0.5);
    let offset = if offset.is_finite() && offset.abs() < 0.1 {
        offset
    } else {
        0.0
    };
    let changes = || runs.iter().flat_map(|(_, y)| y.windows(2).map(|w| (w[1] - w[0]) / dt));
    let rises: Vec<f64> = changes().filter(|&r| r > 0.0).collect();
    let falls: Vec<f64> = changes().map(|r| -r).filter(|&r| r > 0.0).collect();
    let rate = |v: Vec<f64>| {
        let r = quantile(v, 0.995);
        if r.is_finite() && r > 0.05 { r } else { 1.0 }
    };
    // Saturated: settled frames at least 0.05 bar below their command, all at one level.
    let low: Vec<f64> = calm
        .iter()
        .filter(|(u, y)| u - (y - offset) > 0.05)
        .map(|(_, y)| y - offset)
        .collect();
    let saturation = (low.len() >= 20).then(|| quantile(low.clone(), 0.5)).filter(|&m| {
        let spread = quantile(low.iter().map(|v| (v - m).abs()).collect(), 0.9);
        spread < 0.02 && m > 0.05
    });
    let model = ChannelModel {
        dead_time_steps: 0,
        time_constant: 0.1,
        rise_rate: rate(rises),
        fall_rate: rate(falls),
        max_pressure: saturation,
        offset,
    };
    (model, saturation)
}

/// Mean squared free-run error of `m` over the runs, each from its first measured pressure.
fn cost(m: &ChannelModel, runs: &[(&[f64], &[f64])], dt: f64) -> f64 {
    let (mut sum, mut n) = (0.0, 0);
    for (u, y) in runs {
        if y.is_empty() {
            continue;
        }
        let sim = m.simulate(u, y[0] - m.offset, dt);
        sum += sim.iter().zip(y.iter()).map(|(s, t)| (s - t) * (s - t)).sum::<f64>();
        n += y.len();
    }
    sum / n.max(1) as f64
}

fn with(base: &ChannelModel, d: usize, x: &[f64]) -> ChannelModel {
    ChannelModel {
        dead_time_steps: d,
        time_constant: x[0].exp(),
        rise_rate: x[1].exp(),
        fall_rate: x[2].exp(),
        offset: x[3],
        ..base.clone()
    }
}

/// The runs cut to their first `max` frames in all.
fn first_frames(runs: &Runs, max: usize) -> Vec<(&[f64], &[f64])> {
    let mut left = max;
    let mut out = Vec::new();
    for (u, y) in runs {
        let n = y.len().min(left);
        if n == 0 {
            break;
        }
        out.push((&u[..n], &y[..n]));
        left -= n;
    }
    out
}

fn fit_channel(runs: &Runs, dt: f64, options: &IdentifyOptions) -> ChannelModel {
    let fit = first_frames(runs, options.max_fit_frames);
    let (start, _) = initial(runs, dt);
    let x0 = [
        start.time_constant.ln(),
        start.rise_rate.ln(),
        start.fall_rate.ln(),
        start.offset,
    ];
    let steps = [0.5, 0.4, 0.4, 0.002];
    let mut best: Option<(f64, ChannelModel)> = None;
    for d in 0..=options.max_dead_time {
        let f = |x: &[f64]| cost(&with(&start, d, x), &fit, dt);
        let (x, v) = nelder_mead(&f, &x0, &steps, 300);
        // A restart from the optimum escapes a collapsed simplex.
        let (x, v) = nelder_mead(&f, &x, &steps.map(|s| s * 0.3), 200).min_by_value((x, v));
        if best.as_ref().is_none_or(|(b, _)| v < *b) {
            best = Some((v, with(&start, d, &x)));
        }
    }
    best.map(|(_, m)| m).unwrap_or(start)
}

trait MinByValue {
    fn min_by_value(self, other: Self) -> Self;
}

impl MinByValue for (Vec<f64>, f64) {
    fn min_by_value(self, other: Self) -> Self {
        if self.1 <= other.1 { self } else { other }
    }
}

/// Whether each of `m`'s rate limits (rise, fall) limits its free run anywhere in the data:
/// one that does not was never seen, the error is the same for any value above what the
/// chamber did, and the fit's value is arbitrary (it gave a valve venting 1.6 times faster
/// than the twin's). Such a rate is lowered to the fastest change of the model's own free
/// run in that direction: what the valve was seen to do, a lower bound of its limit.
fn bound_unseen_rates(m: &mut ChannelModel, runs: &Runs, dt: f64) -> [bool; 2] {
    let all: Vec<(&[f64], &[f64])> = runs.iter().map(|(u, y)| (u.as_slice(), y.as_slice())).collect();
    let base = cost(m, &all, dt);
    let binds = |loosen: fn(&mut ChannelModel)| {
        let mut loose = m.clone();
        loosen(&mut loose);
        cost(&loose, &all, dt) > base * (1.0 + 1e-6) + 1e-15
    };
    let reached = [binds(|l| l.rise_rate *= 10.0), binds(|l| l.fall_rate *= 10.0)];
    // The fastest rise and fall of the free run, bar/s.
    let (mut rise, mut fall) = (0.0f64, 0.0f64);
    for (u, y) in &all {
        if let Some(&y0) = y.first() {
            let sim = m.simulate(u, y0 - m.offset, dt);
            for w in sim.windows(2) {
                let r = (w[1] - w[0]) / dt;
                rise = rise.max(r);
                fall = fall.max(-r);
            }
        }
    }
    if !reached[0] && rise > 0.0 {
        m.rise_rate = m.rise_rate.min(rise);
    }
    if !reached[1] && fall > 0.0 {
        m.fall_rate = m.fall_rate.min(fall);
    }
    reached
}

/// Free-run and one-step errors of `m` on all the data.
fn report(m: &ChannelModel, runs: &Runs, dt: f64) -> ChannelFit {
    let all: Vec<(&[f64], &[f64])> = runs.iter().map(|(u, y)| (u.as_slice(), y.as_slice())).collect();
    let free = cost(m, &all, dt).sqrt();
    let d = m.dead_time_steps;
    let (mut one, mut n) = (0.0, 0);
    for (u, y) in runs {
        for k in 1..y.len() {
            let p = m.step(y[k - 1] - m.offset, u[k.saturating_sub(d)], dt) + m.offset;
            one += (p - y[k]) * (p - y[k]);
            n += 1;
        }
    }
    let frames = runs.iter().map(|(_, y)| y.len()).sum();
    ChannelFit {
        rmse_free_kpa: free * 100.0,
        rmse_one_step_kpa: (one / n.max(1) as f64).sqrt() * 100.0,
        frames,
        rise_rate_reached: true,
        fall_rate_reached: true,
    }
}

/// Minimises `f` from `x0` with initial simplex steps `step`, for at most `iters`
/// iterations; returns the best point and value. Hand-written (the standard
/// Nelder-Mead-Lagarias rules): four parameters per fit, and scr-core keeps its dependencies
/// to what the browser build needs.
pub fn nelder_mead(f: &dyn Fn(&[f64]) -> f64, x0: &[f64], step: &[f64], iters: usize) -> (Vec<f64>, f64) {
    let n = x0.len();
    let mut pts: Vec<(Vec<f64>, f64)> = (0..=n)
        .map(|i| {
            let mut x = x0.to_vec();
            if i > 0 {
                x[i - 1] += step[i - 1];
            }
            let v = f(&x);
            (x, v)
        })
        .collect();
    let at = |c: &[f64], w: &[f64], t: f64| c.iter().zip(w).map(|(a, b)| a + t * (b - a)).collect::<Vec<f64>>();
    for _ in 0..iters {
        pts.sort_by(|a, b| a.1.total_cmp(&b.1));
        if (pts[n].1 - pts[0].1).abs() <= 1e-14 * (1.0 + pts[0].1.abs()) {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| pts[..n].iter().map(|p| p.0[j]).sum::<f64>() / n as f64)
            .collect();
        let worst = pts[n].clone();
        let r = at(&centroid, &worst.0, -1.0);
        let fr = f(&r);
        if fr < pts[0].1 {
            let e = at(&centroid, &worst.0, -2.0);
            let fe = f(&e);
            pts[n] = if fe < fr { (e, fe) } else { (r, fr) };
        } else if fr < pts[n - 1].1 {
            pts[n] = (r, fr);
        } else {
            let (c, fc) = if fr < worst.1 {
                let c = at(&centroid, &worst.0, -0.5);
                let fc = f(&c);
                (c, fc)
            } else {
                let c = at(&centroid, &worst.0, 0.5);
                let fc = f(&c);
                (c, fc)
            };
            if fc < worst.1.min(fr) {
                pts[n] = (c, fc);
            } else {
                let best = pts[0].0.clone();
                for p in pts.iter_mut().skip(1) {
                    p.0 = at(&best, &p.0, 0.5);
                    p.1 = f(&p.0);
                }
            }
        }
    }
    pts.sort_by(|a, b| a.1.total_cmp(&b.1));
    pts.swap_remove(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nelder_mead_finds_the_minimum_of_rosenbrock() {
        let f = |x: &[f64]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let (x, v) = nelder_mead(&f, &[-1.2, 1.0], &[0.5, 0.5], 2000);
        assert!(
            v < 1e-8 && (x[0] - 1.0).abs() < 1e-3 && (x[1] - 1.0).abs() < 1e-3,
            "{x:?} {v}"
        );
    }
}
