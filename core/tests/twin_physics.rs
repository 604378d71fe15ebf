//! The physics twin against independent expectations: the required free-response bands,
//! analytic beam solutions, energy, the pressure loop's first-order-plus-slew response, and
//! the renderer's geometry.

use scr_core::twin::{
    Camera, CameraParams, FRAME_DT, PressureController, PressureParams, Rod, RodParams, Twin, TwinConfig,
};

fn quiet_config() -> TwinConfig {
    TwinConfig {
        camera: CameraParams {
            noise: 0.0,
            ..CameraParams::default()
        },
        pressure: PressureParams {
            sensor_noise: 0.0,
            ..PressureParams::default()
        },
        ..TwinConfig::default()
    }
}

/// Tip x over time after releasing the rod from a small first-mode-like deflection.
fn free_decay(params: RodParams, seconds: f64) -> Vec<f64> {
    let mut rod = Rod::new(params).unwrap();
    let n = rod.links();
    let phi: Vec<f64> = (0..n).map(|j| 0.04 * (j as f64 + 1.0) / n as f64).collect();
    rod.set_state(&phi, &vec![0.0; n]).unwrap();
    let h = 0.002;
    let steps = (seconds / h) as usize;
    let mut xs = Vec::with_capacity(steps);
    for _ in 0..steps {
        rod.step(h);
        xs.push(rod.tip()[0]);
    }
    xs
}

#[test]
fn free_decay_frequency_and_damping_are_in_the_real_robots_band() {
    let h = 0.002;
    let xs = free_decay(RodParams::default(), 6.0);
    // Upward zero crossings, linearly interpolated.
    let crossings: Vec<f64> = (1..xs.len())
        .filter(|&i| xs[i - 1] < 0.0 && xs[i] >= 0.0)
        .map(|i| (i as f64 - xs[i] / (xs[i] - xs[i - 1])) * h)
        .collect();
    assert!(crossings.len() >= 5, "rod does not swing: {crossings:?}");
    let period = (crossings[crossings.len() - 1] - crossings[1]) / (crossings.len() - 2) as f64;
    let f = 1.0 / period;
    assert!(
        (1.2..=1.8).contains(&f),
        "first bending mode {f:.3} Hz outside 1.2-1.8 Hz"
    );
    // Logarithmic decrement over successive positive peaks (skip the first, where higher
    // modes still ring).
    let peaks: Vec<f64> = (1..xs.len() - 1)
        .filter(|&i| xs[i] > xs[i - 1] && xs[i] >= xs[i + 1] && xs[i] > 0.0)
        .map(|i| xs[i])
        .collect();
    assert!(peaks.len() >= 4);
    let k = peaks.len() - 1;
    let delta = (peaks[1] / peaks[k]).ln() / (k - 1) as f64;
    let zeta = delta / (4.0 * std::f64::consts::PI.powi(2) + delta * delta).sqrt();
    assert!((0.03..=0.2).contains(&zeta), "damping ratio {zeta:.4} outside 0.03-0.2");
    // "Settles within a few seconds": after 5 s the amplitude is below 5 % of the start.
    let late = xs[(5.0 / h) as usize..].iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(late < 0.05 * xs[0].abs().max(peaks[0]), "still swinging: {late}");
}

fn settle(rod: &mut Rod, seconds: f64) {
    for _ in 0..(seconds / 0.002) as usize {
        rod.step(0.002);
    }
}

#[test]
fn small_tip_force_matches_the_cantilever_solution() {
    // Without gravity, a small lateral tip force F deflects a cantilever by F L^3 / (3 EI).
    let params = RodParams {
        gravity: 0.0,
        ..RodParams::default()
    };
    let (ei, l) = (params.bending_stiffness, params.total_length());
    let mut rod = Rod::new(params).unwrap();
    let f = 1.0e-3;
    rod.set_tip_force([f, 0.0]);
    settle(&mut rod, 40.0);
    let expected = f * l.powi(3) / (3.0 * ei);
    let got = rod.tip()[0];
    let err = (got - expected).abs() / expected;
    assert!(
        err < 0.05,
        "tip deflection {got:.6e} m vs analytic {expected:.6e} m ({:.2} %)",
        err * 100.0
    );
    // Small deflection: the static solution, not a drifting state.
    assert!(rod.angular_velocities().iter().all(|w| w.abs() < 1e-9));
}

#[test]
fn small_tip_moment_matches_the_cantilever_solution() {
    // Equal small bending pressure on both segments = a uniform moment M along the rod;
    // the tip deflects by M L^2 / (2 EI) (small deflection, linear material).
    let params = RodParams {
        gravity: 0.0,
        ..RodParams::default()
    };
    let (ei, l0, ext) = (
        params.bending_stiffness,
        params.total_length(),
        params.extension_per_bar,
    );
    let dp = 0.01;
    let m = params.moment_per_bar * dp;
    let mut rod = Rod::new(params).unwrap();
    rod.set_pressures([0.0, dp, 0.0, dp]);
    settle(&mut rod, 40.0);
    let l = l0 * (1.0 + ext * dp / 3.0);
    let expected = m * l * l / (2.0 * ei);
    let got = rod.tip()[0];
    let err = (got - expected).abs() / expected;
    assert!(
        err < 0.05,
        "tip deflection {got:.6e} vs {expected:.6e} ({:.2} %)",
        err * 100.0
    );
}

#[test]
fn large_uniform_moment_bends_into_the_stiffening_arc() {
    // A uniform moment bends the rod into a circular arc of curvature kappa solving
    // EI (kappa + alpha kappa^3) = M: the exact solution of the continuum model, nonlinear in
    // both material and geometry.
    let params = RodParams {
        gravity: 0.0,
        ..RodParams::default()
    };
    let (ei, alpha, l0, ext) = (
        params.bending_stiffness,
        params.stiffening,
        params.total_length(),
        params.extension_per_bar,
    );
    let dp = 0.5;
    let m = params.moment_per_bar * dp;
    let mut rod = Rod::new(params).unwrap();
    rod.set_pressures([0.0, dp, 0.0, dp]);
    settle(&mut rod, 40.0);
    let mut kappa = m / ei;
    for _ in 0..50 {
        let g = ei * (kappa + alpha * kappa.powi(3)) - m;
        kappa -= g / (ei * (1.0 + 3.0 * alpha * kappa * kappa));
    }
    let l = l0 * (1.0 + ext * dp / 3.0);
    let expected = [(1.0 - (kappa * l).cos()) / kappa, (kappa * l).sin() / kappa];
    let got = rod.tip();
    let dist = ((got[0] - expected[0]).powi(2) + (got[1] - expected[1]).powi(2)).sqrt();
    assert!(dist < 0.01 * l, "tip {got:?} vs arc {expected:?}");
    // The stiffening matters here: the linear law would bend much further.
    let linear = m / ei;
    assert!(kappa < 0.8 * linear);
}

#[test]
fn pressure_to_shape_map_is_clearly_nonlinear_and_extension_follows_mean_pressure() {
    let tip_at = |p: [f64; 4]| {
        let mut twin = Twin::new(quiet_config(), 0).unwrap();
        twin.command(p).unwrap();
        for _ in 0..400 {
            twin.advance();
        }
        twin.rod().tip()
    };
    let half = tip_at([0.0, 0.43, 0.0, 0.43])[0];
    let full = tip_at([0.0, 0.86, 0.0, 0.86])[0];
    assert!(half > 0.01 && full > half);
    assert!(
        full < 1.7 * half,
        "doubling the bending pressure gives {full} vs {half}: too linear"
    );
    // Equal pressure in all chambers: no bend, extension by extension_per_bar * p.
    let p = RodParams::default();
    let tip = tip_at([0.86; 4]);
    let expected = p.total_length() * (1.0 + p.extension_per_bar * 0.86);
    assert!(
        tip[0].abs() < 1e-9 && (tip[1] - expected).abs() < 1e-9,
        "{tip:?} vs {expected}"
    );
    // p_B - p_A sets the direction: the pair of A chambers bends the other way.
    assert!(tip_at([0.86, 0.0, 0.86, 0.0])[0] < -0.01);
}

/// dE/dt along the exact ODE flow, by a central difference of the energy.
fn energy_rate(rod: &mut Rod) -> f64 {
    let (phi, omega) = (rod.angles().to_vec(), rod.angular_velocities().to_vec());
    let acc = rod.acceleration();
    let d = 1e-7;
    let shifted = |sign: f64| -> (Vec<f64>, Vec<f64>) {
        (
            phi.iter().zip(&omega).map(|(p, w)| p + sign * d * w).collect(),
            omega.iter().zip(&acc).map(|(w, a)| w + sign * d * a).collect(),
        )
    };
    let (p1, w1) = shifted(1.0);
    let (p0, w0) = shifted(-1.0);
    rod.set_state(&p1, &w1).unwrap();
    let e1 = rod.energy();
    rod.set_state(&p0, &w0).unwrap();
    let e0 = rod.energy();
    rod.set_state(&phi, &omega).unwrap();
    (e1 - e0) / (2.0 * d)
}

fn random_state(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    // A deterministic pseudo-random smooth shape and velocity.
    let f = |k: usize, a: f64| a * ((seed as f64 + 1.0) * 0.77 * k as f64 + seed as f64).sin();
    let phi = (0..n).map(|j| (0..=j).map(|k| f(k, 0.08)).sum()).collect();
    let omega = (0..n).map(|j| f(j + 7, 1.5)).collect();
    (phi, omega)
}

#[test]
fn the_model_is_conservative_and_the_dampers_dissipate_exactly() {
    // Independent of the integrator: along the exact flow, dE/dt = 0 without damping and
    // dE/dt = -(2 a E_kin + sum_k c_k theta_dot_k^2) with damping.
    for (seed, pressure) in [(1u64, [0.0; 4]), (2, [0.2, 0.6, 0.5, 0.1]), (3, [2.0, 0.0, 0.3, 1.7])] {
        let undamped = RodParams {
            air_damping: 0.0,
            material_damping: 0.0,
            ..RodParams::default()
        };
        let mut rod = Rod::new(undamped).unwrap();
        rod.set_pressures(pressure);
        rod.set_tip_force([0.01, -0.02]);
        let (phi, omega) = random_state(rod.links(), seed);
        rod.set_state(&phi, &omega).unwrap();
        // Scale: the power of the largest single force term.
        let acc = rod.acceleration();
        let scale: f64 = omega.iter().zip(&acc).map(|(w, a)| (w * a).abs()).sum::<f64>() * 1e-3 + 1e-6;
        let rate = energy_rate(&mut rod);
        assert!(
            rate.abs() < 1e-4 * scale,
            "undamped dE/dt = {rate:e} (scale {scale:e}) at {pressure:?}"
        );

        let params = RodParams::default();
        let mut rod = Rod::new(params.clone()).unwrap();
        rod.set_pressures(pressure);
        rod.set_state(&phi, &omega).unwrap();
        let e = rod.energy();
        rod.set_state(&phi, &vec![0.0; phi.len()]).unwrap();
        let kinetic = e - rod.energy();
        rod.set_state(&phi, &omega).unwrap();
        let lens = rod.link_lengths().to_vec();
        let mut joint = 0.0;
        for k in 0..phi.len() {
            let lambda = if k == 0 {
                lens[0] / 2.0
            } else {
                (lens[k - 1] + lens[k]) / 2.0
            };
            let c = params.material_damping * params.bending_stiffness / lambda;
            let td = if k == 0 { omega[0] } else { omega[k] - omega[k - 1] };
            joint += c * td * td;
        }
        let expected = -(2.0 * params.air_damping * kinetic + joint);
        let rate = energy_rate(&mut rod);
        assert!(
            (rate - expected).abs() < 1e-4 * expected.abs(),
            "damped dE/dt = {rate:e}, expected {expected:e}"
        );
    }
}

#[test]
fn energy_does_not_grow_without_input() {
    // The integrator at the twin's 2 ms step never adds energy, at rest pressure and under a
    // constant pressure (constant inputs do no net work).
    for (seed, pressure) in [(4u64, [0.0; 4]), (5, [0.2, 0.6, 0.5, 0.1])] {
        let undamped = RodParams {
            air_damping: 0.0,
            material_damping: 0.0,
            ..RodParams::default()
        };
        let mut rod = Rod::new(undamped).unwrap();
        rod.set_pressures(pressure);
        let (phi, omega) = random_state(rod.links(), seed);
        rod.set_state(&phi, &omega).unwrap();
        let e0 = rod.energy();
        let mut rest = Rod::new(RodParams::default()).unwrap();
        rest.set_pressures(pressure);
        settle(&mut rest, 30.0);
        let e_min = rest.energy();
        assert!(e0 > e_min);
        let mut previous = e0;
        for _ in 0..5000 {
            rod.step(0.002);
            let e = rod.energy();
            assert!(rod.angles().iter().all(|a| a.is_finite()));
            assert!(
                e <= previous + 1e-9 * (e0 - e_min),
                "energy grew from {previous} to {e}"
            );
            previous = e;
        }
        assert!(previous >= e_min - 1e-9, "fell below the static minimum");
        // With the real damping the excess energy is nearly gone after 10 s.
        let mut damped = Rod::new(RodParams::default()).unwrap();
        damped.set_pressures(pressure);
        damped.set_state(&phi, &omega).unwrap();
        settle(&mut damped, 10.0);
        assert!(damped.energy() - e_min < 0.02 * (e0 - e_min));
    }
}

#[test]
fn two_bar_everywhere_is_stable_and_in_frame() {
    let cam = Camera::new(CameraParams::default()).unwrap();
    let margin = cam.tube_radius_px();
    let mut corners = Vec::new();
    for bits in 0..16u32 {
        corners.push(std::array::from_fn::<f64, 4, _>(|i| {
            if bits >> i & 1 == 1 { 2.0 } else { 0.0 }
        }));
    }
    let check = |twin: &Twin, what: &str| {
        for p in twin.rod().backbone() {
            assert!(p[0].is_finite() && p[1].is_finite(), "{what}: non-finite state");
            assert!(cam.contains(p, margin), "{what}: backbone point {p:?} leaves the frame");
        }
    };
    for p in &corners {
        let mut twin = Twin::new(quiet_config(), 0).unwrap();
        twin.command(*p).unwrap();
        for _ in 0..500 {
            twin.advance();
            check(&twin, &format!("static {p:?}"));
        }
    }
    // The hardest dynamic case: full-range square waves between opposite bends near the
    // first resonance.
    for f in [0.8, 1.6, 2.4] {
        let mut twin = Twin::new(quiet_config(), 0).unwrap();
        for k in 0..1000 {
            let s = (std::f64::consts::TAU * f * k as f64 * FRAME_DT).sin();
            let (a, b) = if s > 0.0 { (0.0, 2.0) } else { (2.0, 0.0) };
            twin.command([a, b, a, b]).unwrap();
            twin.advance();
            check(&twin, &format!("square wave {f} Hz"));
        }
    }
}

#[test]
fn pressure_loop_shows_time_constant_rate_limit_and_saturation() {
    let params = PressureParams {
        sensor_noise: 0.0,
        sensor_offset: 0.0,
        ..PressureParams::default()
    };
    let (tau, rate) = (params.time_constant, params.rate_limit);
    let h = 0.001;
    // Small step: pure first-order lag (the slope 0.05 / 0.08 = 0.6 bar/s is under the limit).
    let mut pc = PressureController::new(params.clone()).unwrap();
    pc.command([0.05, 0.0, 0.0, 0.0]).unwrap();
    let mut t63 = None;
    for i in 1..=1000 {
        pc.step(h);
        if t63.is_none() && pc.chamber()[0] >= 0.05 * (1.0 - (-1.0f64).exp()) {
            t63 = Some(i as f64 * h);
        }
    }
    let t63 = t63.unwrap();
    assert!(
        (t63 - tau).abs() <= 0.02 * tau + h,
        "63 % rise after {t63} s, tau = {tau}"
    );
    // Large step: slew-limited ramp at the rate limit, then the lag.
    let mut pc = PressureController::new(params.clone()).unwrap();
    pc.command([1.0, 0.0, 0.0, 0.0]).unwrap();
    let mut trace = Vec::new();
    for _ in 0..2000 {
        pc.step(h);
        trace.push(pc.chamber()[0]);
    }
    let slope = (trace[399] - trace[99]) / (300.0 * h);
    assert!(
        (slope - rate).abs() < 0.01 * rate,
        "ramp slope {slope} bar/s, limit {rate}"
    );
    assert!((trace[1999] - 1.0).abs() < 1e-3);
    // Saturation: 3 bar commanded never exceeds the valve maximum; negative vents to 0.
    let mut pc = PressureController::new(params.clone()).unwrap();
    pc.command([3.0, -1.0, 0.0, 0.0]).unwrap();
    for _ in 0..5000 {
        pc.step(h);
    }
    assert!((pc.chamber()[0] - params.max_pressure).abs() < 1e-9);
    assert_eq!(pc.chamber()[1], 0.0);
    assert_eq!(pc.commanded()[0], 3.0, "the command as sent is exposed");
}

#[test]
fn twin_exposes_commanded_and_noisy_measured_pressures() {
    let mut twin = Twin::new(TwinConfig::default(), 11).unwrap();
    twin.command([0.5, 0.0, 0.0, 0.0]).unwrap();
    let mut residuals = Vec::new();
    for _ in 0..200 {
        twin.advance();
        let obs = twin.observe();
        assert_eq!(obs.commanded, [0.5, 0.0, 0.0, 0.0]);
        residuals.push(obs.measured[3] - 0.001);
    }
    let sd = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
    assert!(
        (0.002..0.004).contains(&sd),
        "sensor noise sd {sd} bar, expected about 0.003"
    );
    assert!(
        twin.command([0.0, f64::INFINITY, 0.0, 0.0])
            .unwrap_err()
            .to_string()
            .contains("p2")
    );
}

/// Distance from point `q` to polyline `pts` (pixels).
fn dist_to_polyline(q: [f64; 2], pts: &[[f64; 2]]) -> f64 {
    pts.windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let e = [b[0] - a[0], b[1] - a[1]];
            let l2 = e[0] * e[0] + e[1] * e[1];
            let t = (((q[0] - a[0]) * e[0] + (q[1] - a[1]) * e[1]) / l2).clamp(0.0, 1.0);
            ((q[0] - a[0] - t * e[0]).powi(2) + (q[1] - a[1] - t * e[1]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn renderer_puts_robot_pixels_where_the_backbone_is() {
    for resolution in [32usize, 96] {
        for p in [
            [0.0; 4],
            [0.0, 0.8, 0.0, 0.0],
            [0.7, 0.0, 0.0, 0.9],
            [0.0, 2.0, 2.0, 0.0],
        ] {
            let mut twin = Twin::new(quiet_config(), 0).unwrap();
            twin.command(p).unwrap();
            for _ in 0..300 {
                twin.advance();
            }
            let mut cam = Camera::new(CameraParams {
                resolution,
                noise: 0.0,
                ..CameraParams::default()
            })
            .unwrap();
            let img = twin.render_with(&mut cam);
            let backbone = twin.rod().backbone();
            let px: Vec<[f64; 2]> = backbone.iter().map(|&q| cam.project(q)).collect();
            let ring = twin.rod().junction_arc_length();
            let r = resolution;
            let scale = r as f64 / 32.0;
            // On the backbone (away from the ring and the bar): bright.
            let mut arc = 0.0;
            for (i, q) in backbone.iter().enumerate().skip(1) {
                let prev = backbone[i - 1];
                arc += ((q[0] - prev[0]).powi(2) + (q[1] - prev[1]).powi(2)).sqrt();
                if (arc - ring).abs() < 0.012 || q[1] < 0.01 || i == backbone.len() - 1 {
                    continue;
                }
                let [c, rr] = px[i];
                let v = img[rr as usize * r + c as usize];
                assert!(
                    v > 0.5,
                    "res {r} p {p:?}: backbone point {i} at pixel ({c:.1}, {rr:.1}) is {v}"
                );
            }
            // Far from the backbone (and outside the bar and the corner object): dark.
            for row in (3.0 * scale) as usize..(24.0 * scale) as usize {
                for col in 0..r {
                    let q = [col as f64 + 0.5, row as f64 + 0.5];
                    if dist_to_polyline(q, &px) > 2.5 * scale {
                        let v = img[row * r + col];
                        assert!(
                            v < 0.2,
                            "res {r} p {p:?}: pixel ({col}, {row}) is {v} far from the robot"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn camera_scene_looks_like_the_real_camera() {
    let mut twin = Twin::new(TwinConfig::default(), 5).unwrap();
    let obs = twin.observe();
    let img: Vec<f64> = obs.image.iter().map(|&v| v as f64 / 255.0).collect();
    let r = 32;
    // A bright mounting bar across the whole top.
    let bar_row = (0..4).max_by(|&a, &b| {
        let m = |row: usize| img[row * r..(row + 1) * r].iter().sum::<f64>();
        m(a).total_cmp(&m(b))
    });
    let bar_row = bar_row.unwrap();
    assert!(
        img[bar_row * r..(bar_row + 1) * r].iter().all(|&v| v > 0.4),
        "no mounting bar"
    );
    // Dark background: the median pixel is dark.
    let mut sorted = img.clone();
    sorted.sort_by(f64::total_cmp);
    assert!(sorted[sorted.len() / 2] < 0.15);
    // A static bright object in the lower-right corner, none in the lower-left.
    let corner = |c0: usize| {
        (27..32)
            .flat_map(|row| (c0..c0 + 5).map(move |col| (row, col)))
            .map(|(row, col)| img[row * r + col])
            .fold(0.0f64, f64::max)
    };
    assert!(corner(27) > 0.4 && corner(0) < 0.25);
    // Mild sensor noise: two frames of the still robot differ, but only slightly.
    twin.advance();
    let next = twin.observe().image;
    let diffs: Vec<i32> = obs
        .image
        .iter()
        .zip(&next)
        .map(|(&a, &b)| a as i32 - b as i32)
        .collect();
    assert!(diffs.iter().any(|&d| d != 0));
    assert!(diffs.iter().all(|&d| d.abs() <= 10));
}

#[test]
fn same_seed_same_run() {
    let run = |seed| {
        let mut twin = Twin::new(TwinConfig::default(), seed).unwrap();
        twin.command([0.1, 0.5, 0.3, 0.2]).unwrap();
        let mut out = Vec::new();
        for _ in 0..50 {
            twin.advance();
            out.push(twin.observe());
        }
        out
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}
