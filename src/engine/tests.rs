use super::*;
use crate::dsp::Method;
use crate::estimate::kalman;

fn sample(index: u64, rate: f64, accel_g: f64) -> Sample {
    Sample {
        index,
        time_s: (index + 1) as f64 / rate,
        volts: accel_g * 5.0,
        accel_g,
        saturated: false,
    }
}

fn engine(rate: f64) -> Engine {
    Engine::new(EngineConfig {
        rate_hz: rate,
        ..EngineConfig::default()
    })
}

/// Steps samples `from..to` of a constant input; returns the last estimate.
fn run(e: &mut Engine, rate: f64, from: u64, to: u64, accel_g: f64) -> Estimate {
    let mut last = Estimate::default();
    for k in from..to {
        last = e.step(&sample(k, rate, accel_g), 0);
    }
    last
}

/// Runs a ZUPT to completion from sample `k`; returns (estimate, next k).
fn zupt(e: &mut Engine, rate: f64, mut k: u64, accel_g: f64, id: u64) -> (Estimate, u64) {
    e.apply(EngineCommand::Zupt { id, samples: 0 });
    loop {
        let s = e.step(&sample(k, rate, accel_g), 0);
        k += 1;
        if matches!(s.event, Some(Event::ZuptDone { .. })) {
            return (s, k);
        }
        assert_eq!(s.velocity_in_s, 0.0, "velocity reads zero during the ZUPT");
        assert!(k < 1_000_000);
    }
}

#[test]
fn constant_bias_integrates_to_half_b_t_squared_and_compensation_removes_it() {
    // 1 mG of uncompensated bias integrates like any constant acceleration a: with the
    // trapezoid from zero history p_k = (a/2)·T²·(k² + k + ½) (derived in the dsp
    // tests for a = 2), here after k = 199 samples.
    let rate = 100.0;
    let mut e = engine(rate);
    let last = run(&mut e, rate, 0, 200, 0.001);
    let a = 0.001 * G_IN_S2;
    let t = 1.0 / rate;
    let want = a / 2.0 * t * t * (199.0f64 * 199.0 + 199.0 + 0.5);
    assert!(
        (last.position_in - want).abs() < 1e-12,
        "{} vs {want}",
        last.position_in
    );
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        compensation: Compensation {
            bias_g: 0.001,
            ..Compensation::default()
        },
        ..EngineConfig::default()
    });
    let last = run(&mut e, rate, 0, 200, 0.001);
    assert_eq!(last.position_in, 0.0);
    assert_eq!(last.state, MotionState::AtRest);
}

#[test]
fn zupt_after_a_constant_bias_returns_the_position_to_the_truth() {
    // A fresh engine at rest with 2 mG of bias it does not know, for 10 s at 100 Hz
    // (samples k = 0..999), then a ZUPT of 50 samples. The truth stays at 0.
    //
    // From a zero history the trapezoid gives v_k = a·(k + ½)·dt and
    // p_k = (a/2)·dt²·(k² + k + ½) = (a/2)·((k + ½)·dt)² + a·dt²/8. The interval starts
    // half a sample before sample 0, so at k = 999: T = 999.5·dt = 9.995 s, V = a·T,
    // and the exact drift of a constant bias ½·a·T² is removed, leaving the
    // trapezoid's own a·dt²/8 = 0.7728·1e-4/8 = 9.66 µin (the bound on what may stay).
    let rate = 100.0;
    let dt = 1.0 / rate;
    let a = 0.002 * G_IN_S2;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        zupt_samples: 50,
        ..EngineConfig::default()
    });
    let before = run(&mut e, rate, 0, 1000, 0.002);
    assert!(before.position_in > 38.0, "38.6 in of drift first");
    let (done, mut k) = zupt(&mut e, rate, 1000, 0.002, 7);
    let Some(Event::ZuptDone {
        id,
        bias_g,
        samples,
        velocity_error_in_s,
        elapsed_s,
        ..
    }) = done.event
    else {
        unreachable!()
    };
    assert_eq!((id, samples), (7, 50));
    assert!((bias_g - 0.002).abs() < 1e-15);
    assert!((elapsed_s - 9.995).abs() < 1e-9, "{elapsed_s}");
    assert!((velocity_error_in_s - a * 9.995).abs() < 1e-9);
    let residual_in = a * dt * dt / 8.0;
    assert!(
        (done.position_in - residual_in).abs() < 1e-9,
        "{} vs {residual_in}",
        done.position_in
    );
    assert_eq!(done.state, MotionState::AtRest);
    // Afterwards the bias is compensated: position stays put.
    for _ in 0..500 {
        let s = e.step(&sample(k, rate, 0.002), 0);
        k += 1;
        assert!((s.position_in - residual_in).abs() < 1e-9);
        assert_eq!(s.state, MotionState::AtRest);
    }
}

#[test]
fn listing_1989_zupt_model_applies_the_free_run_ramp_correction() {
    // The listing's free-run ZUPT, as this engine had it: correction =
    // SF·(b₁ − b₀)·G·T²/6 with T from the start (t = 0) to the end of the ZUPT.
    let rate = 100.0;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        zupt_samples: 50,
        zupt_model: ZuptModel::Listing1989,
        ..EngineConfig::default()
    });
    // 10 s at rest with 2 mG of bias unknown to the engine, then a ZUPT.
    let before = run(&mut e, rate, 0, 1000, 0.002).position_in;
    let (last, mut k) = zupt(&mut e, rate, 1000, 0.002, 7);
    let Some(Event::ZuptDone {
        id,
        bias_g,
        correction_in: corr,
        samples: n,
        elapsed_s,
        ..
    }) = last.event
    else {
        unreachable!()
    };
    assert_eq!((id, n), (7, 50));
    assert!((bias_g - 0.002).abs() < 1e-15, "{bias_g}");
    // T = time of the 50th ZUPT sample since the start (t = 10.5 s); correction =
    // (0.002 − 0)·386.4·T²/6.
    let big_t = 1050.0 / rate;
    assert!((elapsed_s - big_t).abs() < 1e-12);
    assert!((corr - 0.002 * G_IN_S2 * big_t * big_t / 6.0).abs() < 1e-9);
    assert!((last.position_in - (before - corr)).abs() < 1e-9);
    // The bias constant since the start leaves b·T²/3 of the drift (compensation
    // module): here 38.6 in − 14.2 in = 24.4 in where the truth is 0.
    assert!(last.position_in > 20.0);
    // Afterwards the bias is compensated: position stays put.
    let mut s = last;
    for _ in 0..100 {
        s = e.step(&sample(k, rate, 0.002), 0);
        k += 1;
    }
    assert!((s.position_in - (before - corr)).abs() < 1e-9);
    assert_eq!(s.time_since_zupt_s, 100.0 / rate);
}

#[test]
fn reset_restarts_the_integrators_from_zero_and_starts_the_interval() {
    let rate = 100.0;
    let dt = 1.0 / rate;
    let mut e = engine(rate);
    // Moving: 10 mG for 0.5 s.
    run(&mut e, rate, 0, 50, 0.01);
    e.apply(EngineCommand::Reset {
        id: 9,
        position_in: 4.0,
    });
    // Histories from zero: v_0 = (a + 0)·dt/2, p_0 = 4 + (v_0 + 0)·dt/2 = 4 + a·dt²/4
    // (a continued history would give v_0 = a·dt).
    let a = 0.01 * G_IN_S2;
    let s = e.step(&sample(50, rate, 0.01), 0);
    assert_eq!(s.event, Some(Event::Reset { id: 9 }));
    assert!((s.velocity_in_s - a * dt / 2.0).abs() < 1e-15);
    assert!((s.position_in - (4.0 + a * dt * dt / 4.0)).abs() < 1e-15);

    // The interval starts at the reset: 2 mG unknown, 5 s, Reset to 1 in, 5 s, ZUPT.
    // As in the constant-bias test, from the reset T = 499.5·dt and V = a·T, and the
    // position comes back to 1 in + a·dt²/8.
    let a = 0.002 * G_IN_S2;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        zupt_samples: 50,
        ..EngineConfig::default()
    });
    run(&mut e, rate, 0, 500, 0.002);
    e.apply(EngineCommand::Reset {
        id: 1,
        position_in: 1.0,
    });
    run(&mut e, rate, 500, 1000, 0.002);
    let (done, _) = zupt(&mut e, rate, 1000, 0.002, 2);
    let Some(Event::ZuptDone {
        velocity_error_in_s,
        elapsed_s,
        ..
    }) = done.event
    else {
        unreachable!()
    };
    assert!((elapsed_s - 4.995).abs() < 1e-9, "{elapsed_s}");
    assert!((velocity_error_in_s - a * 4.995).abs() < 1e-9);
    assert!((done.position_in - (1.0 + a * dt * dt / 8.0)).abs() < 1e-9);
}

#[test]
fn bias_rate_time_bases() {
    // B1 = 1 mG/s, no input: the compensated acceleration is −B1·τ·G.
    // SinceReset: τ_k = (k + ½)·dt (the interval starts half a sample before k = 0).
    // Listing1989: τ_k = ⌊k/2⌋·dt (the listing's bias_time*dt*i, i = k/2).
    let rate = 100.0;
    let dt = 1.0 / rate;
    let b1 = 1e-3;
    let comp = Compensation {
        bias_rate_g_per_s: b1,
        ..Compensation::default()
    };
    let since = [0.5, 1.5, 2.5, 3.5, 4.5, 5.5];
    let listing = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0];
    for (bias_time, taus) in [
        (BiasTime::SinceReset, since),
        (BiasTime::Listing1989, listing),
    ] {
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            compensation: comp,
            bias_time,
            ..EngineConfig::default()
        });
        for (k, tau) in taus.iter().enumerate() {
            let s = e.step(&sample(k as u64, rate, 0.0), 0);
            let want = -b1 * tau * dt * G_IN_S2;
            assert!((s.accel_in_s2 - want).abs() < 1e-15, "{bias_time:?} k={k}");
        }
        // A reset starts τ again.
        e.apply(EngineCommand::Reset {
            id: 1,
            position_in: 0.0,
        });
        for (k, tau) in taus.iter().take(3).enumerate() {
            let s = e.step(&sample(6 + k as u64, rate, 0.0), 0);
            let want = -b1 * tau * dt * G_IN_S2;
            assert!(
                (s.accel_in_s2 - want).abs() < 1e-15,
                "{bias_time:?} after reset k={k}"
            );
        }
    }
}

/// Runs `n` samples of `accel_g`, losing those in `lost`; returns the estimates.
/// (index, estimate).
fn gappy(
    e: &mut Engine,
    rate: f64,
    n: u64,
    accel_g: f64,
    lost: std::ops::Range<u64>,
) -> Vec<Estimate> {
    (0..n)
        .filter(|k| !lost.contains(k))
        .map(|k| e.step(&sample(k, rate, accel_g), 0))
        .collect()
}

#[test]
fn a_short_gap_at_rest_is_bridged() {
    // 0.1 mG of residual (0.039 in/s², under the 0.145 in/s² rest threshold): at rest.
    // Lose 3 samples: the gap is bridged with the window mean, which for a constant
    // input is the input, so the estimate ends where the full run ends.
    let rate = 100.0;
    let full = gappy(&mut engine(rate), rate, 60, 1e-4, 0..0);
    let g = gappy(&mut engine(rate), rate, 60, 1e-4, 40..43);
    let last = g.last().unwrap();
    assert!((last.position_in - full.last().unwrap().position_in).abs() < 1e-12);
    assert!(
        g.iter()
            .all(|s| s.state == MotionState::AtRest && s.degraded_since_s.is_nan())
    );
    let after = g.iter().find(|s| s.sequence == 43).unwrap();
    assert_eq!(after.gap_samples, 3);
    assert_eq!(g.iter().filter(|s| s.gap_samples != 0).count(), 1);
}

#[test]
fn a_long_gap_at_rest_or_any_gap_moving_degrades_until_a_reset() {
    let rate = 100.0;
    // At rest, 4 lost (> 3): degraded from sample 44 (t = 0.45 s) on.
    let mut e = engine(rate);
    let g = gappy(&mut e, rate, 80, 1e-4, 40..44);
    for s in &g {
        if s.sequence < 44 {
            assert_eq!(s.state, MotionState::AtRest);
        } else {
            assert_eq!(s.state, MotionState::Degraded, "k = {}", s.sequence);
            assert_eq!(s.degraded_since_s, 45.0 / rate);
        }
    }
    // A Reset ends it.
    e.apply(EngineCommand::Reset {
        id: 3,
        position_in: 0.0,
    });
    let s = e.step(&sample(80, rate, 1e-4), 0);
    assert_eq!(s.state, MotionState::AtRest);
    assert!(s.degraded_since_s.is_nan());

    // Moving (10 mG = 3.9 in/s²), 4 lost (> the 3 bridged while moving): degraded
    // from the sample after the gap; the acceleration is held across it, so a
    // constant input still ends where the full run ends.
    let full = gappy(&mut engine(rate), rate, 20, 0.01, 0..0);
    let mut e = engine(rate);
    let g = gappy(&mut e, rate, 20, 0.01, 5..9);
    assert!((g.last().unwrap().position_in - full.last().unwrap().position_in).abs() < 1e-12);
    assert!(
        g.iter()
            .filter(|s| s.sequence >= 9)
            .all(|s| s.state == MotionState::Degraded && s.bridged_samples == 0)
    );
    assert!(
        g.iter()
            .filter(|s| s.sequence < 5)
            .all(|s| s.state == MotionState::Moving)
    );
    // SetPosition ends it.
    e.apply(EngineCommand::SetPosition {
        id: 4,
        position_in: 1.0,
    });
    assert_eq!(
        e.step(&sample(20, rate, 0.01), 0).state,
        MotionState::Moving
    );
}

/// Issue 19 item 5: a ZUPT fixes velocity and bias, not the position a gap lost —
/// it used to clear DEGRADED and report AT_REST at a position 7 in off. Only a
/// position fix ends it (Reset and SetPosition above; PositionFix here).
#[test]
fn a_zupt_does_not_end_a_degraded_estimate_a_position_fix_does() {
    let rate = 100.0;
    for estimator in [Estimator::Formula, Estimator::Kalman] {
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            estimator,
            ..EngineConfig::default()
        });
        gappy(&mut e, rate, 20, 0.01, 5..9);
        e.apply(EngineCommand::Zupt { id: 5, samples: 0 });
        let mut k = 20;
        let done = loop {
            let s = e.step(&sample(k, rate, 0.0), 0);
            k += 1;
            if matches!(s.event, Some(Event::ZuptDone { .. })) {
                break s;
            }
            assert_eq!(s.state, MotionState::Degraded, "during the ZUPT");
            assert!(k < 1_000);
        };
        assert_eq!(done.state, MotionState::Degraded, "{estimator:?}");
        assert!(!done.degraded_since_s.is_nan());
        let after = e.step(&sample(k, rate, 0.0), 0);
        assert_eq!(after.state, MotionState::Degraded, "{estimator:?}");
        assert!(after.velocity_in_s.abs() < 1e-6, "the ZUPT zeroed v");
        e.apply(EngineCommand::PositionFix {
            id: 6,
            position_in: 0.5,
            sigma_in: 1e-4,
            scale_gain: 0.0,
        });
        let fixed = e.step(&sample(k + 1, rate, 0.0), 0);
        assert_eq!(fixed.state, MotionState::AtRest, "{estimator:?}");
        assert!(fixed.degraded_since_s.is_nan());
    }
}

/// Issue 18 item 2: a short gap while moving is bridged by the line between its
/// neighbours. On a ramp of acceleration (which the line follows exactly and a
/// held value does not) the estimate ends where the full run ends; the state stays
/// Moving; the sample after says 2 bridged; and σ grows by exactly the bound's
/// unknown input carried forward: σ_a = √(ε(2)² + σ_n²) held over the gap's
/// T = 2·dt moves p by a·T²/2 + a·T·τ at τ after it, so the variance gains
/// σ_a²·(T²/2 + T·τ)² over the full run's (the same predictions otherwise).
#[test]
fn a_short_gap_while_moving_is_bridged_and_widens_sigma_by_its_bound() {
    let rate = 100.0;
    let dt = 1.0 / rate;
    let ramp = |k: u64| 0.01 + 0.002 * k as f64;
    let run = |lost: std::ops::Range<u64>| {
        let mut e = engine(rate);
        (0..20)
            .filter(|k| !lost.contains(k))
            .map(|k| e.step(&sample(k, rate, ramp(k)), 0))
            .collect::<Vec<_>>()
    };
    let full = run(0..0);
    let g = run(7..9);
    let (lf, lg) = (full.last().unwrap(), g.last().unwrap());
    assert!(
        (lg.position_in - lf.position_in).abs() < 1e-9 * lf.position_in.abs(),
        "{} against {}",
        lg.position_in,
        lf.position_in
    );
    assert!(g.iter().all(|s| s.state == MotionState::Moving));
    let after = g.iter().find(|s| s.sequence == 9).unwrap();
    assert_eq!((after.gap_samples, after.bridged_samples), (2, 2));
    assert_eq!(g.iter().map(|s| s.bridged_samples).sum::<u64>(), 2);
    let cfg = EngineConfig::default();
    // ε(2) = S·(3·dt)²/8, S from the filter and the table (estimate::bridge).
    let eps = cfg.bridge_curvature_in_s4 * (3.0 * dt).powi(2) / 8.0;
    let noise = ACCEL_NOISE_40HZ_IN_S2;
    let sa2 = eps * eps + noise * noise;
    let (big_t, tau) = (2.0 * dt, (19 - 8) as f64 * dt);
    let want = sa2 * (big_t * big_t / 2.0 + big_t * tau).powi(2);
    let got = lg.position_sigma_in.powi(2) - lf.position_sigma_in.powi(2);
    assert!(
        (got - want).abs() < 1e-6 * want,
        "variance gained {got}, want {want}"
    );
    // Held instead of interpolated, the ramp would be off by 0.002 G per sample.
    let held: f64 = (1..=2).map(|k| 0.002 * k as f64 * G_IN_S2 * dt).sum();
    assert!(held * 11.0 * dt > 100.0 * (lg.position_in - lf.position_in).abs());
}

#[test]
fn a_drifting_velocity_without_acceleration_stays_at_rest() {
    // 0.1 mG of residual for 60 s at 300 Hz: the velocity drifts to
    // 0.0386·60 = 2.3 in/s (the old detector, |v| < 0.05 in/s, turned MOVING after
    // 0.05/0.0386 = 1.3 s), but the window's mean is 0.039 < 0.145 in/s² and its std 0.
    let rate = 300.0;
    let mut e = engine(rate);
    let mut last = Estimate::default();
    for k in 0..18_000 {
        last = e.step(&sample(k, rate, 1e-4), 0);
        assert_eq!(last.state, MotionState::AtRest, "k = {k}");
    }
    assert!(last.velocity_in_s > 2.3);
}

#[test]
fn a_step_reads_moving_at_once_and_a_coast_stays_moving() {
    let rate = 300.0;
    let n = EngineConfig::default().rest_window();
    assert_eq!(n, 30, "0.1 s at 300 Hz");
    // A 30 in/s² step after 1 s at rest: on its first sample the window holds 29
    // zeros and 30, mean 1 in/s² > 0.145: Moving at once.
    let step_g = 30.0 / G_IN_S2;
    let mut e = engine(rate);
    run(&mut e, rate, 0, 300, 0.0);
    let s = e.step(&sample(300, rate, step_g), 0);
    assert_eq!(s.state, MotionState::Moving);

    // The standard move's shape: 96.5 in/s² for 31 samples (≈0.10 s), a 76-sample
    // coast (≈0.25 s at ≈10 in/s: the acceleration is quiet), −96.5 in/s² for 31.
    // Moving from the first sample of the move until the window holds no more of it,
    // i.e. for the 138 samples plus n − 1, at rest again on the n-th quiet sample
    // (the trapezoid brings the velocity back to dt·Σa = 0).
    let a_g = 96.5 / G_IN_S2;
    let profile = |k: u64| match k {
        0..300 => 0.0,
        300..331 => a_g,
        331..407 => 0.0,
        407..438 => -a_g,
        _ => 0.0,
    };
    let mut e = engine(rate);
    for k in 0..700u64 {
        let s = e.step(&sample(k, rate, profile(k)), 0);
        let moving = (300..438 + n as u64 - 1).contains(&k);
        let want = if moving {
            MotionState::Moving
        } else {
            MotionState::AtRest
        };
        assert_eq!(s.state, want, "k = {k}, v = {}", s.velocity_in_s);
    }
}

#[test]
fn noise_at_rest_reads_at_rest() {
    // White noise of σ = 75 µG (0.029 in/s²) per sample, 100 000 samples at 300 Hz.
    // The window (30 samples) leaves rest only if |mean| > 5σ, a 5·√30 = 27σ event of
    // the mean, or std > 5σ, i.e. χ²₂₉ > 725; neither has a probability above 1e-30,
    // so AtRest on ≥ 99.9 % holds with room (any miss would be a detector defect).
    let rate = 300.0;
    let mut g = crate::sensor::Gaussian::new(20240611);
    let mut e = engine(rate);
    let n = 100_000;
    let at_rest = (0..n)
        .filter(|&k| e.step(&sample(k, rate, 75e-6 * g.next()), 0).state == MotionState::AtRest)
        .count();
    assert!(at_rest as f64 >= 0.999 * n as f64, "{at_rest} of {n}");
    // The detector is not blind to noise: at 10σ (750 µG) the std threshold is half
    // the σ, and a window's std stays under it only if χ²₂₉ < 30/4 = 7.5
    // (P ≈ 3e-5), so the state is Moving on ≥ 99.9 % of samples.
    let mut e = engine(rate);
    let moving = (0..n)
        .filter(|&k| e.step(&sample(k, rate, 750e-6 * g.next()), 0).state == MotionState::Moving)
        .count();
    assert!(moving as f64 >= 0.999 * n as f64, "{moving} of {n}");
}

#[test]
fn set_position_and_method_keep_the_state() {
    let mut e = Engine::new(EngineConfig::default());
    e.apply(EngineCommand::SetPosition {
        id: 3,
        position_in: 2.5,
    });
    let s = e.step(&sample(0, 300.0, 0.0), 0);
    assert_eq!(s.position_in, 2.5);
    assert_eq!(s.event, Some(Event::PositionSet { id: 3 }));
    e.apply(EngineCommand::SetMethod(Method::Simpson13));
    let s = e.step(&sample(1, 300.0, 0.0), 0);
    assert_eq!(s.position_in, 2.5);
}

fn kalman_engine(rate: f64) -> Engine {
    Engine::new(EngineConfig {
        rate_hz: rate,
        zupt_samples: 50,
        estimator: Estimator::Kalman,
        ..EngineConfig::default()
    })
}

#[test]
fn every_sample_carries_sigma_and_a_gap_grows_it_as_received_samples_would() {
    // The covariance does not depend on the values, and lost samples are
    // propagated over: after a bridged 3-sample gap σ equals a gapless run's at
    // the same index, and exceeds the σ just before the gap (the bias prior alone
    // grows σ_p as b·t²/2).
    let rate = 100.0;
    let full = gappy(&mut engine(rate), rate, 80, 1e-4, 0..0);
    let g = gappy(&mut engine(rate), rate, 80, 1e-4, 40..43);
    assert!(full.iter().all(|s| s.position_sigma_in > 0.0));
    let after = g.iter().find(|s| s.sequence == 43).unwrap();
    assert_eq!(after.state, MotionState::AtRest, "the gap was bridged");
    let before = g.iter().find(|s| s.sequence == 39).unwrap();
    let same = full.iter().find(|s| s.sequence == 43).unwrap();
    assert_eq!(after.position_sigma_in, same.position_sigma_in);
    assert!(after.position_sigma_in > before.position_sigma_in);
    // A gap that degrades (4 samples, past the 3 bridged) adds an unseen
    // acceleration of σ_a = 1 G over T = 4·dt: one step later (Φ's position row
    // [1, dt] on the added block) the position variance has grown by
    // σ_a²·T²·(T/2 + dt)², here (386.09·0.04·0.03)² = 0.4633² in².
    let d = gappy(&mut engine(rate), rate, 80, 1e-4, 40..44);
    let after = d.iter().find(|s| s.sequence == 44).unwrap();
    assert_eq!(after.state, MotionState::Degraded);
    let same = full.iter().find(|s| s.sequence == 44).unwrap();
    let (dt, big_t) = (1.0 / rate, 4.0 / rate);
    let added = G_IN_S2 * big_t * (big_t / 2.0 + dt);
    let want = (same.position_sigma_in.powi(2) + added * added).sqrt();
    assert!(
        (after.position_sigma_in / want - 1.0).abs() < 1e-9,
        "σ {} after a degrading gap, want {want}",
        after.position_sigma_in
    );
    // σ_p at t = 0.45 s from the 2062 µG bias prior: 2062e-6·386.4·0.45²/2 = 0.0807 in
    // (the white floor adds √(q_a·t³/3) ≈ 2.5e-4 in in quadrature, the scale factor
    // nothing at rest).
    let t = 45.0 / rate;
    let want = 2061.55e-6 * G_IN_S2 * t * t / 2.0;
    assert!(
        (same.position_sigma_in / want - 1.0).abs() < 1e-3,
        "{}",
        same.position_sigma_in
    );
}

#[test]
fn formula_sigma_shrinks_at_a_zupt_and_a_reset_zeroes_it() {
    let rate = 100.0;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        zupt_samples: 50,
        ..EngineConfig::default()
    });
    let before = run(&mut e, rate, 0, 300, 0.002);
    let (done, k) = zupt(&mut e, rate, 300, 0.002, 1);
    // Bit for bit the formula: the bias is the window's mean.
    assert!(
        matches!(done.event, Some(Event::ZuptDone { bias_g, .. }) if (bias_g - 0.002).abs() < 1e-15)
    );
    // The ZV fixes tell the filter where the drift came from: σ_p drops from the
    // prior's 0.23 in to the white floor's few mil.
    assert!(before.position_sigma_in > 0.2);
    assert!(done.position_sigma_in < 0.01, "{}", done.position_sigma_in);
    e.apply(EngineCommand::Reset {
        id: 2,
        position_in: 1.0,
    });
    let s = e.step(&sample(k, rate, 0.002), 0);
    // One sample after a reset: σ_p² = q_a·dt³/3 plus the (now small) bias and
    // velocity terms; far under a mil.
    assert!(s.position_sigma_in < 1e-4, "{}", s.position_sigma_in);
}

#[test]
fn kalman_without_bias_integrates_as_the_formula_trapezoid() {
    // Both estimators integrate the compensated acceleration with the trapezoid
    // (the filter holds its first sample, which is 0 here like the formula's zero
    // history): no bias, no commands, the same positions.
    let rate = 100.0;
    let mut f = engine(rate);
    let mut k = kalman_engine(rate);
    for i in 0..200u64 {
        let a = if (10..60).contains(&i) { 0.01 } else { 0.0 };
        let x = f.step(&sample(i, rate, a), 0);
        let y = k.step(&sample(i, rate, a), 0);
        assert!((x.position_in - y.position_in).abs() < 1e-12, "k = {i}");
        assert!((x.velocity_in_s - y.velocity_in_s).abs() < 1e-12);
        assert_eq!(
            x.position_sigma_in, y.position_sigma_in,
            "no fixes: one covariance"
        );
    }
}

#[test]
fn kalman_zupt_learns_the_bias_and_returns_the_position() {
    // 2 mG unknown, 3 s at rest, a 50-sample ZUPT. The first ZV fix sees
    // V = a·T and moves p by cov(p, v)/var(v)·V ≈ V·T/2 (the bias prior dominates:
    // the formula's constant-bias correction); the window pins b̂ = b to the prior's
    // shrink (σ_post/σ_prior)² ≈ (4 µG/2062 µG)² ≈ 4e-6 of b.
    let rate = 100.0;
    let mut e = kalman_engine(rate);
    let before = run(&mut e, rate, 0, 300, 0.002);
    assert!(before.position_in > 3.0);
    e.apply(EngineCommand::Zupt { id: 1, samples: 0 });
    let mut k = 300;
    let done = loop {
        let s = e.step(&sample(k, rate, 0.002), 0);
        k += 1;
        if s.event.is_some() {
            break s;
        }
        assert_eq!(s.state, MotionState::ZuptInProgress);
    };
    let Some(Event::ZuptDone { bias_g, .. }) = done.event else {
        unreachable!()
    };
    // The window measures b + g; the split follows the priors, so the Gauss–Markov
    // state keeps σ_g²/(σ_b² + σ_g²) = 20²/(2061.55² + 20²) = 9.41e-5 of it (0.19
    // µG) and the compensation takes the constant rest.
    let g_g = e.kalman().state()[kalman::GM] / G_IN_S2;
    assert!((bias_g + g_g - 0.002).abs() < 2e-8, "{bias_g} + {g_g}");
    // (Within 5 %: g decays over the 3 s the velocity integrates, e^{−3/60} = 0.95.)
    assert!((g_g / 0.002 / 9.41e-5 - 1.0).abs() < 0.05, "{g_g}");
    assert!(done.position_in.abs() < 1e-3, "{}", done.position_in);
    assert!(done.velocity_in_s.abs() < 1e-5);
    assert_eq!(done.compensation.bias_g, bias_g);
    // Afterwards at rest the position stays put, but for the Gauss–Markov share
    // the model lets decay (ĝ·G·t³/(6τ) = 1.83e-7·386.4·27/360 = 5.3e-6 in over
    // 3 s, the input's bias being in truth constant) and the velocity left at the
    // ZUPT's end (< 1e-5 in/s, asserted above: < 3e-5 in over 3 s).
    let after = run(&mut e, rate, k, k + 300, 0.002);
    assert!(
        (after.position_in - done.position_in).abs() < 3.6e-5,
        "{} vs {}",
        after.position_in,
        done.position_in
    );
}

#[test]
fn kalman_position_fix_pins_the_position() {
    let rate = 100.0;
    let mut e = kalman_engine(rate);
    run(&mut e, rate, 0, 100, 0.0);
    e.apply(EngineCommand::PositionFix {
        id: 5,
        position_in: 0.02,
        sigma_in: 1e-4,
        scale_gain: 0.0,
    });
    // R ≪ σ_p² (0.039 in from the bias prior after 1 s): p = z·σ_p²/(σ_p² + R) ≈ z,
    // σ² = R·σ_p²/(σ_p² + R) ≈ R.
    let kf = e.kalman();
    assert!(
        (kf.position_in() - 0.02).abs() < 1e-7,
        "{}",
        kf.position_in()
    );
    assert!((kf.position_sigma_in() / 1e-4 - 1.0).abs() < 1e-4);
    let s = e.step(&sample(100, rate, 0.0), 0);
    assert_eq!(s.event, Some(Event::PositionSet { id: 5 }));
}

#[test]
fn commands_between_two_samples_are_all_answered() {
    let mut e = engine(300.0);
    e.apply(EngineCommand::SetPosition {
        id: 1,
        position_in: 1.0,
    });
    e.apply(EngineCommand::Reset {
        id: 2,
        position_in: 2.0,
    });
    let a = e.step(&sample(0, 300.0, 0.0), 0);
    let b = e.step(&sample(1, 300.0, 0.0), 0);
    assert_eq!(a.event.map(|e| e.id()), Some(1));
    assert_eq!(b.event.map(|e| e.id()), Some(2));
    assert_eq!(b.position_in, 2.0);
}

#[test]
fn a_pause_of_the_sample_clock_widens_the_next_window_by_the_bias_drift_over_it() {
    // Only the Gauss–Markov bias uncertain (σ 20 µG, τ 60 s), zero velocity read
    // to 1e-6 in/s: a 1 s ZUPT learns g to ≈2e-7 in/s², far below σ. A pause of
    // Δ = 1.2 s then gives g back σ²(1 − e^{−2Δ/τ}) of variance (Kalman::pause),
    // and nothing to position or velocity. With no measurement in a window after
    // the Reset, the window's position variance is linear in the covariance it
    // starts from, so the pause adds exactly that variance times the square of
    // ∂p(T)/∂g₀ = −(τT − τ²(1 − e^{−T/τ})) (g₀e^{−t/τ} integrated twice;
    // 4.425 in per in/s² at T = 3 s) — up to the cross terms the ZUPT leaves
    // (relative 1e-3 here). Without the command the two windows are identical.
    let rate = 300.0;
    let prm = KalmanParams {
        accel_noise_ug_rt_hz: 0.0,
        initial_bias_ug: 0.0,
        initial_bias_rate_ug_per_s: 0.0,
        scale_factor_sigma_ppm: 0.0,
        zero_velocity_sigma_in_s: 1e-6,
        ..KalmanParams::default()
    };
    let window = |pause_s: Option<f64>| {
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 300,
            estimator: Estimator::Kalman,
            kalman: prm,
            ..EngineConfig::default()
        });
        let (_, k) = zupt(&mut e, rate, 0, 0.0, 1);
        let before = e.kalman().position_sigma_in();
        if let Some(d) = pause_s {
            e.apply(EngineCommand::SampleClockPaused { elapsed_s: d });
        }
        assert_eq!(e.kalman().position_sigma_in(), before, "no sample, no σ_p");
        e.apply(EngineCommand::Reset {
            id: 2,
            position_in: 0.0,
        });
        run(&mut e, rate, k, k + 900, 0.0).position_sigma_in
    };
    let (plain, paused) = (window(None), window(Some(1.2)));
    let (sigma, tau, t, d) = (prm.gm_sigma_in_s2(), prm.bias_correlation_s, 3.0, 1.2);
    let m = tau * t - tau * tau * (1.0 - f64::exp(-t / tau));
    assert!((m - 4.425).abs() < 1e-3, "{m}");
    let added = sigma * sigma * (1.0 - f64::exp(-2.0 * d / tau)) * m * m;
    let got = paused * paused - plain * plain;
    assert!((got / added - 1.0).abs() < 1e-3, "{got} vs {added}");
    assert_eq!(plain, window(Some(0.0)));
}

#[test]
fn the_filter_log_replays_to_the_engines_kalman_estimates_bit_for_bit() {
    // Under Kalman, with the log on through ZUPTs, a Reset, SetCompensation, a
    // PositionFix, SetPosition, a gap and a rate change: the forward pass
    // replayed from the log (nothing added) gives, at every sample, the position
    // and σ the engine reported. The log starts from the filter as it was.
    use crate::estimate::smoother::{Extra, smooth_log};
    // (And a converter recalibration: a bias step, 2.5 µG as the AD1170's, and
    // the SCAL's 1.2 s pause of the sample clock.)
    let rate = 300.0;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        zupt_samples: 50,
        estimator: Estimator::Kalman,
        kalman: KalmanParams {
            das_recalibration_ug: 2.5,
            ..KalmanParams::default()
        },
        ..EngineConfig::default()
    });
    let _ = run(&mut e, rate, 0, 50, 0.001);
    e.record_filter(true);
    let mut seen = Vec::new();
    let mut k = 50;
    let mut push = |x: Estimate| seen.push((x.sequence, x.position_in, x.position_sigma_in));
    e.apply(EngineCommand::ConvertersRecalibrated);
    e.apply(EngineCommand::SampleClockPaused { elapsed_s: 1.2 });
    e.apply(EngineCommand::Zupt { id: 1, samples: 40 });
    for _ in 0..60 {
        push(e.step(&sample(k, rate, 0.001), 0));
        k += 1;
    }
    e.apply(EngineCommand::Reset {
        id: 2,
        position_in: 0.0,
    });
    e.apply(EngineCommand::SetCompensation(Compensation {
        scale_factor: 1.0003,
        bias_g: 0.0011,
        bias_rate_g_per_s: 0.0,
    }));
    for i in 0..200 {
        let g = if (20..50).contains(&i) {
            0.2
        } else if (50..80).contains(&i) {
            -0.2
        } else {
            0.001
        };
        push(e.step(&sample(k, rate, g), 0));
        k += 1;
    }
    e.apply(EngineCommand::PositionFix {
        id: 3,
        position_in: 1.2,
        sigma_in: 1e-4,
        scale_gain: 0.0,
    });
    k += 2; // a gap of two samples
    for _ in 0..30 {
        push(e.step(&sample(k, rate, 0.001), 0));
        k += 1;
    }
    e.apply(EngineCommand::SetPosition {
        id: 4,
        position_in: 0.5,
    });
    e.set_rate(200.0);
    for _ in 0..30 {
        push(e.step(&sample(k, 200.0, 0.001), 0));
        k += 1;
    }
    let log = e.take_filter_log();
    let s = smooth_log(&log, &Extra::default()).unwrap();
    assert_eq!(s.len(), seen.len());
    for (i, &(seq, p, sigma)) in seen.iter().enumerate() {
        assert_eq!(s.sequence(i), seq);
        assert_eq!(s.filtered(i).0[kalman::P], p, "sample {seq}");
        assert_eq!(s.filtered_position_sigma_in(i), sigma, "sample {seq}");
    }
    // Off, it logs nothing.
    e.record_filter(false);
    let _ = e.step(&sample(k, 200.0, 0.0), 0);
    assert!(e.take_filter_log().is_empty());
}

/// The moving bridge's widening is a step of the filter's log (an unknown input
/// over the gap), so the smoother's replay reports what the engine did, bit for
/// bit, across it.
#[test]
fn a_gap_bridged_while_moving_is_in_the_filter_log_and_replays() {
    use crate::estimate::smoother::{Extra, smooth_log};
    let rate = 300.0;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        estimator: Estimator::Kalman,
        ..EngineConfig::default()
    });
    e.record_filter(true);
    let mut seen = Vec::new();
    for k in (0..60).filter(|k| !(30..32).contains(k)) {
        let s = e.step(&sample(k, rate, 0.01 + 0.001 * k as f64), 0);
        seen.push((
            s.sequence,
            s.position_in,
            s.position_sigma_in,
            s.bridged_samples,
        ));
    }
    assert!(seen.iter().any(|x| x.3 == 2), "bridged while moving");
    let log = e.take_filter_log();
    assert_eq!(
        log.iter()
            .filter(|op| matches!(op, FilterOp::UnknownInput { .. }))
            .count(),
        1
    );
    let s = smooth_log(&log, &Extra::default()).unwrap();
    for (i, &(seq, p, sigma, _)) in seen.iter().enumerate() {
        assert_eq!(s.sequence(i), seq);
        assert_eq!(s.filtered(i).0[kalman::P], p, "sample {seq}");
        assert_eq!(s.filtered_position_sigma_in(i), sigma, "sample {seq}");
    }
}

#[test]
fn a_rate_change_keeps_the_time_base_and_the_sequence_going() {
    // A reconfigured DAS counts from index 0, time 0 again: the engine's samples
    // follow the last one by one new period, and no gap is seen.
    let mut e = engine(300.0);
    let mut last = None;
    for k in 0..90 {
        last = Some(e.step(&sample(k, 300.0, 0.0), 0));
    }
    let last = last.unwrap();
    e.set_rate(250.0);
    let a = e.step(&sample(0, 250.0, 0.0), 0);
    let b = e.step(&sample(1, 250.0, 0.0), 0);
    assert_eq!((a.sequence, b.sequence), (90, 91));
    assert_eq!((a.gap_samples, b.gap_samples), (0, 0));
    assert!((a.sample_time_s - (last.sample_time_s + 1.0 / 250.0)).abs() < 1e-12);
    assert!((b.sample_time_s - a.sample_time_s - 1.0 / 250.0).abs() < 1e-12);
}

#[test]
fn a_restarted_sample_clock_continues_the_sequence_and_time() {
    // The AD1170 pair restarted (CalibrateAdc, a SCAL) counts from index 0, time
    // 1/rate again; its clock stood still, so the next sample is the last + 1,
    // one period later, with no gap. A DAS that went on counting is unchanged.
    let mut e = engine(300.0);
    for k in 0..90 {
        e.step(&sample(k, 300.0, 0.0), 0);
    }
    e.sample_clock_restarted();
    let a = e.step(&sample(0, 300.0, 0.0), 0);
    assert_eq!((a.sequence, a.gap_samples), (90, 0));
    assert!((a.sample_time_s - 91.0 / 300.0).abs() < 1e-12);
    e.sample_clock_restarted();
    let b = e.step(&sample(1, 300.0, 0.0), 0);
    assert_eq!((b.sequence, b.gap_samples), (91, 0));
    assert!((b.sample_time_s - 92.0 / 300.0).abs() < 1e-12);
}

fn zv_engine(rate: f64, auto_zupt: bool) -> Engine {
    Engine::new(EngineConfig {
        rate_hz: rate,
        estimator: Estimator::Kalman,
        zv_window_samples: Some(30),
        auto_zupt,
        ..EngineConfig::default()
    })
}

#[test]
fn detected_rest_auto_zupt_holds_a_long_rest_where_free_integration_drifts() {
    // 60 s at rest with a 20 µG residual the engine does not know (it reads rest
    // to the detector: Σa²/σ² = 30·(20/75)² = 2.1 against χ²₃₀'s 0.999 quantile,
    // 59.7; and to the rest latch: 7.7e-3 in/s² under its 0.145). Free, the
    // filter's trapezoid of a constant a with its first sample held (v_k =
    // a·dt·(k + 1)) gives p_k = (a/2)·dt²·(k + 1)² = 13.9 in at k = 17 999. With auto-ZUPT a zero-velocity fix every
    // ⌈300/27⌉ = 12 samples: noise-free, v = 0 at every fix makes b̂ the input
    // itself (to 1 %), and the velocity at a fix is at most what one fix interval
    // of the unlearnt residual and the fix's σ allow, b·0.04 s + 2.2e-4 in/s =
    // 5.3e-4 in/s, so 60 s drift at most 0.032 in.
    let rate = 300.0;
    let g = 20e-6;
    let a = g * G_IN_S2;
    let dt = 1.0 / rate;
    let mut free = zv_engine(rate, false);
    let last = run(&mut free, rate, 0, 18_000, g);
    let want = a / 2.0 * dt * dt * 18_000f64.powi(2);
    assert!(
        (last.position_in / want - 1.0).abs() < 1e-9,
        "{}",
        last.position_in
    );
    assert!(last.zv_at_rest, "the detector reads the rest");
    let mut held = zv_engine(rate, true);
    let last = run(&mut held, rate, 0, 18_000, g);
    assert!(last.position_in.abs() < 0.032, "{}", last.position_in);
    // (The fixes are now one per round(300/27) = 11 samples, each of the mean
    // velocity over them, which the bound above covers a fortiori.)
    let x = held.kalman().state();
    let b_hat = x[kalman::B] + x[kalman::GM];
    assert!((b_hat / a - 1.0).abs() < 0.01, "b̂ = {b_hat}, b = {a}");
}

#[test]
fn neither_a_zupt_nor_set_position_teaches_the_kalman_scale_factor() {
    // The daemon's start-up: no compensation yet (a 2300 µG bias the engine does
    // not know, 0.89 in/s²), a move (the homing), rest, a ZUPT, SetPosition to
    // the encoder. The scale-factor error is observable only through a true
    // acceleration over a known distance; at rest its sensitivity, the true
    // velocity, is 0, so neither step carries any information about it and its
    // estimate must stay at its prior mean, 0, exactly. (Learnt from them, the
    // raw input's bias taken for acceleration and the drift during the ZUPT put
    // it at −0.06 and −0.10 in the live daemon: every later move read short.)
    let rate = 300.0;
    let mut e = Engine::new(EngineConfig {
        rate_hz: rate,
        estimator: Estimator::Kalman,
        ..EngineConfig::default()
    });
    let bias = 2300e-6;
    let mut k = 0;
    for i in 0..400u64 {
        let g = bias
            + if (100..130).contains(&i) {
                0.25
            } else if (130..160).contains(&i) {
                -0.25
            } else {
                0.0
            };
        e.step(&sample(k, rate, g), 0);
        k += 1;
    }
    let s_of = |e: &Engine| e.kalman().state()[kalman::S];
    assert_eq!(s_of(&e), 0.0, "no fix yet");
    e.apply(EngineCommand::Zupt { id: 1, samples: 0 });
    loop {
        let s = e.step(&sample(k, rate, bias), 0);
        k += 1;
        if matches!(s.event, Some(Event::ZuptDone { .. })) {
            break;
        }
        assert!(k < 10_000);
    }
    assert_eq!(s_of(&e), 0.0, "after the ZUPT");
    e.apply(EngineCommand::SetPosition {
        id: 2,
        position_in: 0.0,
    });
    e.step(&sample(k, rate, bias), 0);
    assert_eq!(s_of(&e), 0.0, "after SetPosition");
    e.apply(EngineCommand::Reset {
        id: 3,
        position_in: 0.0,
    });
    assert_eq!(s_of(&e), 0.0, "after a reset at rest");
}

#[test]
fn a_constant_deceleration_is_not_a_quiet_signal() {
    // Noise-free at 300 Hz. A table braking at the standard move's 96.5 in/s²
    // (0.2497 G) for a whole rest window has no spread at all, which alone read
    // quiet, so a ZUPT could start there. Its mean is 40 × the bound (3σ of the
    // 2062 µG bias prior: 6186 µG, 2.39 in/s²); a bias of 2000 µG at rest is
    // inside it and still quiet.
    let rate = 300.0;
    let mut e = engine(rate);
    let braking = run(&mut e, rate, 0, 90, -96.5 / G_IN_S2);
    assert!(!braking.signal_quiet, "{braking:?}");
    let mut e = engine(rate);
    let biased = run(&mut e, rate, 0, 90, 2000e-6);
    assert!(biased.signal_quiet, "{biased:?}");
}

#[test]
fn auto_zupt_at_rest_is_not_walked_off_by_the_27_hz_line() {
    // At rest, the sensor's 27 Hz line alone (98 µG peak, SPEC §2) and nothing
    // else, at 297 Hz so that a fix window of round(297/27) = 11 samples is
    // exactly one period. The line is no motion: integrated, it swings the
    // velocity by A/ω = 98e-6·386.4/(2π·27) = 2.2e-4 in/s and the position by
    // A/ω² = 1.3e-6 in, and drifts nothing. A fix of zero velocity at an instant
    // takes the line's phase there for a velocity error; fixes 11 samples apart
    // sample it at a fixed phase, so each leaves v off by −v_line(φ) and the
    // position walks at that rate: up to 2.2e-4 in/s, 0.013 in in 60 s. A fix
    // of the mean over the period sees the line's mean, 0 (to the trapezoid's
    // O((ω·dt)²) = 0.3 % of A/ω), so the position stays within a few A/ω² —
    // 1e-5 in is 8 of them — and the filter learns no bias from the line.
    let rate = 297.0;
    let omega = 2.0 * std::f64::consts::PI * ZV_FIX_LINE_HZ;
    let peak_g = ZV_FIX_LINE_PEAK_UG * 1e-6;
    for phase in [0.0, 0.7, 1.9] {
        let mut e = zv_engine(rate, true);
        let mut last = Estimate::default();
        // From 1 s on (the first fixes have taken out the velocity the line's
        // start left: v = A/ω·cos φ on average, no motion either).
        let (mut worst, mut p1): (f64, Option<f64>) = (0.0, None);
        for k in 0..17_820u64 {
            let t = (k + 1) as f64 / rate;
            let g = peak_g * (omega * t + phase).sin();
            last = e.step(&sample(k, rate, g), 0);
            if k >= 297 {
                let p1 = *p1.get_or_insert(last.position_in);
                worst = worst.max((last.position_in - p1).abs());
            }
        }
        assert!(last.zv_at_rest && last.state == MotionState::AtRest);
        assert!(
            worst < 1e-5,
            "phase {phase}: position walked {worst:.2e} in at rest"
        );
        let x = e.kalman().state();
        let b_hat_ug = (x[kalman::B] + x[kalman::GM]) / G_IN_S2 * 1e6;
        assert!(b_hat_ug.abs() < 1.0, "phase {phase}: b̂ = {b_hat_ug:.2} µG");
    }
}

#[test]
fn the_zv_detector_reads_the_move_and_auto_zupt_stays_out_of_the_coast() {
    // Noise-free at 300 Hz: 1 s still, the standard move's shape (±96.5 in/s² for
    // 31 samples, a 76-sample coast), 1 s still. W = 30. Expected by counting
    // windows: the first 29 samples read moving (the window is not yet full); a
    // sample with acceleration in its window reads moving (one sample adds
    // (96.5/0.029)² ≈ 1.1e7 to the statistic); so the coast reads rest from its
    // 30th sample after the first pulse, 47 samples (k = 60..106 of the move), and
    // the rest after the move from its 30th sample (29 rest samples read moving).
    let rate = 300.0;
    let mut e = zv_engine(rate, true);
    let still = 300u64;
    let accel = |k: u64| -> f64 {
        match k {
            0..31 => 96.5,
            31..107 => 0.0,
            107..138 => -96.5,
            _ => 0.0,
        }
    };
    let (mut false_rest, mut missed, mut agree) = (0, 0, 0);
    let (mut v, mut p, mut a_prev) = (0.0, 0.0, 0.0);
    let mut last = Estimate::default();
    for k in 0..(still + 138 + still) {
        let a = if k >= still { accel(k - still) } else { 0.0 };
        last = e.step(&sample(k, rate, a / G_IN_S2), 0);
        // The truth: moving while the velocity is not zero (the trapezoid here).
        let v1 = v + (a_prev + a) / 2.0 / rate;
        p += (v + v1) / 2.0 / rate;
        v = v1;
        a_prev = a;
        let moving = v.abs() > 1e-9 || a != 0.0;
        match (last.zv_at_rest, moving) {
            (true, true) => false_rest += 1,
            (false, false) => missed += 1,
            _ => agree += 1,
        }
    }
    assert_eq!(false_rest, 47, "the coast after its window clears");
    assert_eq!(missed, 29 + 29, "each rest's first window");
    assert_eq!(agree, 2 * still + 138 - 47 - 58);
    // The latch kept the fixes out of the coast: the distance is the trapezoid's.
    assert!(p > 3.0);
    assert!(
        (last.position_in - p).abs() < 1e-6,
        "{} vs {p}",
        last.position_in
    );
}
