use super::*;
use crate::estimate::kalman::{B, KalmanParams};
use crate::estimate::log::LoggedKalman;
use crate::units::G_IN_S2;

const DT: f64 = 1.0 / 300.0;

/// The standard move's shape at 300 Hz (the Kalman tests' own): ±96.5 in/s² for 31
/// samples with a 76-sample coast between.
fn move_accel(k: usize) -> f64 {
    match k {
        0..31 => 96.5,
        31..107 => 0.0,
        107..138 => -96.5,
        _ => 0.0,
    }
}

/// Near the noise-free limit of the defaults: white floor and bias walk 1e-12 of
/// theirs in variance, zero-velocity σ 1 µin/s, no scale-factor state; the bias prior
/// (2 mG) kept, so the bias is unknown. (Closer to the limit the first zero-velocity
/// fix after a free second, P_vv/R ≈ 0.6/R, runs out of f64's 16 digits.)
fn noise_free() -> KalmanParams {
    KalmanParams {
        accel_noise_ug_rt_hz: 4.321e-6,
        bias_instability_ug: 2e-5,
        zero_velocity_sigma_in_s: 1e-6,
        scale_factor_sigma_ppm: 0.0,
        ..KalmanParams::default()
    }
}

#[test]
fn a_constant_bias_over_a_zv_bracketed_move_is_recovered_along_the_whole_move() {
    // The case, noise-free limit. A constant 1 mG bias unknown to the filter;
    // the move starts from the known rest (p = v = 0 with zero variance: the frame a
    // Reset gives) and ends in a 0.5 s zero-velocity window. The causal filter
    // integrates the bias through the move (b·t²/2 ≈ 0.1 in by its end) and learns it
    // only in the closing window; the smoother carries the window back, so the
    // position along the whole move is the bias-free trapezoid of the true
    // acceleration (computed here independently), to 1 µin at every sample.
    let b = 1e-3 * G_IN_S2;
    let mut fw = ForwardPass::new(Kalman::new(noise_free(), DT));
    // The filter holds its first input: so does the truth's trapezoid.
    let (mut v, mut p, mut a_prev) = (0.0, 0.0, 0.0);
    let mut truth = Vec::new();
    // One sample at rest first, so the held first input is the bias alone and the
    // true velocity comes back to exactly 0 after the move.
    for k in 0..450 {
        let a = if k == 0 { 0.0 } else { move_accel(k - 1) };
        fw.predict(a + b);
        if k >= 300 {
            fw.zero_velocity();
        }
        fw.end_sample(k as u64);
        let v1 = v + DT * (a_prev + a) / 2.0;
        p += DT * (v + v1) / 2.0;
        v = v1;
        a_prev = a;
        truth.push(p);
    }
    assert!(p > 3.0, "a 3.58-in-ish move: {p}");
    let s = fw.smooth();
    let mut worst_filtered = 0.0f64;
    for (i, &want) in truth.iter().enumerate() {
        let got = s.position_in(i);
        assert!((got - want).abs() < 1e-6, "sample {i}: {got} vs {want}");
        worst_filtered = worst_filtered.max((s.filtered(i).0[P] - want).abs());
        assert!(
            (s.smoothed(i).0[B] / b - 1.0).abs() < 1e-6,
            "sample {i}: b̂ {}",
            s.smoothed(i).0[B]
        );
    }
    // The causal filter was off by the bias's ½·b·t² along the move (1 s: 0.19 in).
    assert!(worst_filtered > 0.05, "{worst_filtered}");
}

/// A realistic pass (the defaults): 200 ZV samples, the move, rest, 200 ZV samples,
/// a position fix, a new frame, more rest.
fn realistic() -> ForwardPass {
    let mut fw = ForwardPass::new(Kalman::new(KalmanParams::default(), DT));
    let mut seq = 0u64;
    let mut sample = |fw: &mut ForwardPass, a: f64, zv: bool| {
        fw.predict(a);
        if zv {
            fw.zero_velocity();
        }
        fw.end_sample(seq);
        seq += 1;
    };
    for _ in 0..200 {
        sample(&mut fw, 0.01, true);
    }
    for k in 0..600 {
        sample(&mut fw, move_accel(k) + 0.01, false);
    }
    for _ in 0..200 {
        sample(&mut fw, 0.01, true);
    }
    fw.position(3.58, 1e-4);
    fw.assign(P, 0.0);
    for _ in 0..300 {
        sample(&mut fw, 0.01, false);
    }
    fw
}

#[test]
fn smoothed_covariance_never_exceeds_the_filtered() {
    // P_k|N = P_k|k − C·(P_{k+1|k} − P_{k+1|N})·Cᵀ and P_{k+1|N} ≤ P_{k+1|k}: every
    // diagonal entry of the smoothed covariance is at most the filtered one, at every
    // sample. The ZV window after the move must have reduced mid-move σ materially.
    let s = realistic().smooth();
    for i in 0..s.len() {
        let (pf, ps) = (s.filtered(i).1, s.smoothed(i).1);
        for j in 0..N {
            assert!(
                ps[(j, j)] <= pf[(j, j)] * (1.0 + 1e-9) + 1e-30,
                "sample {i} state {j}: {} > {}",
                ps[(j, j)],
                pf[(j, j)]
            );
        }
    }
    let mid = 500;
    assert!(s.position_sigma_in(mid) < 0.5 * s.filtered_position_sigma_in(mid));
}

#[test]
fn with_no_measurements_after_a_point_smoothed_equals_filtered() {
    // After the last measurement x_{k+1|k+1} = x_{k+1|k} and P likewise, so the
    // backward pass adds C·0 at every step from the end back to it: equal, exactly.
    let s = realistic().smooth();
    let last_measured = 1000; // samples 1000.. follow the fix and the new frame
    for i in last_measured..s.len() {
        assert_eq!(s.smoothed(i), s.filtered(i), "sample {i}");
    }
    // Before it they differ.
    assert_ne!(s.smoothed(500).0, s.filtered(500).0);
}

#[test]
fn a_random_walk_between_two_fixes_has_the_bridge_variance() {
    // White acceleration only (two-sided q_a): the velocity is a random walk. Fixed to
    // zero at t = 0 (a wide prior, then a ZV fix) and at t = T, it is a Brownian
    // bridge: Var v(t) = q_a·t·(T − t)/T, q_a·T/4 at the midpoint. The position
    // p(t) = ∫₀ᵗ v is the integrated bridge: Var p(t) = q_a·(t³/3 − t⁴/(4T))
    // (∫∫ min(s, u) = t³/3, less (∫₀ᵗ s ds)²/T). The discretisation is exact at
    // the samples, and R = (1e-9 in/s)² is 1e-12 of q_a·T.
    let prm = KalmanParams {
        bias_instability_ug: 0.0,
        initial_bias_ug: 0.0,
        initial_bias_rate_ug_per_s: 0.0,
        scale_factor_sigma_ppm: 0.0,
        zero_velocity_sigma_in_s: 1e-9,
        ..KalmanParams::default()
    };
    let q = prm.q_accel();
    let mut k = Kalman::new(prm, DT);
    let mut p0 = Cov::zeros();
    p0[(V, V)] = 1.0;
    k.set(State::zeros(), p0);
    let mut fw = ForwardPass::new(k);
    fw.zero_velocity();
    let n = 600;
    for i in 0..n {
        fw.predict(0.0);
        if i == n - 1 {
            fw.zero_velocity();
        }
        fw.end_sample(i as u64);
    }
    let s = fw.smooth();
    let big_t = n as f64 * DT;
    for i in [99, 299, 449, 599] {
        let t = (i + 1) as f64 * DT;
        let var_v = s.smoothed(i).1[(V, V)];
        let want_v = q * t * (big_t - t) / big_t;
        if i < n - 1 {
            assert!(
                (var_v / want_v - 1.0).abs() < 1e-6,
                "t = {t}: {var_v} vs {want_v}"
            );
        }
        let want_p = q * (t.powi(3) / 3.0 - t.powi(4) / (4.0 * big_t));
        let got_p = s.position_sigma_in(i).powi(2);
        assert!(
            (got_p / want_p - 1.0).abs() < 1e-6,
            "t = {t}: {got_p} vs {want_p}"
        );
    }
    // At the midpoint, q_a·T/4 itself.
    assert!((s.smoothed(299).1[(V, V)] / (q * big_t / 4.0) - 1.0).abs() < 1e-6);
}

/// What the batch test does at each step.
enum Step {
    Predict(f64),
    Zv,
    Fix(f64, f64),
    Assign(usize, f64),
    Rebase(f64),
    End,
}

#[test]
fn agrees_with_gaussian_conditioning_of_the_whole_pass() {
    // Independent of the recursion: the stacked node states X are jointly Gaussian
    // (x₀ from the prior, x_{n+1} = F·x_n + u_n + w_n), the measurements z = H·X + r;
    // the posterior is m + Σ·Hᵀ·(HΣHᵀ + R)⁻¹·(z − H·m), Σ − Σ·Hᵀ·(HΣHᵀ + R)⁻¹·H·Σ.
    // F and Q per prediction are the filter's (its exact discretisation, tested in
    // kalman); the input u is the trapezoid's mean, worked here. Every state but the
    // bias rate uncertain, inputs off a sine, ZV at both ends, a
    // position fix in the middle, a new frame and a bias rebase between samples.
    use nalgebra::{DMatrix, DVector};
    // A narrower bias prior and wider ZV σ than the defaults, so that the batch's
    // Σ − Σ·Hᵀ·S⁻¹·H·Σ does not cancel away the digits it is compared on.
    let prm = KalmanParams {
        initial_bias_ug: 100.0,
        zero_velocity_sigma_in_s: 2e-3,
        ..KalmanParams::default()
    };
    let dt = 0.01;
    let mut steps = Vec::new();
    for k in 0..24 {
        steps.push(Step::Predict(0.3 * (k as f64 * 0.7).sin() + 0.05));
        if !(4..19).contains(&k) {
            steps.push(Step::Zv);
        }
        if k == 11 {
            steps.push(Step::Fix(0.0123, 2e-4));
        }
        steps.push(Step::End);
        if k == 7 {
            steps.push(Step::Assign(P, 0.5));
        }
        if k == 15 {
            steps.push(Step::Rebase(0.02));
        }
    }
    // The recursion.
    let mut fw = ForwardPass::new(Kalman::new(prm, dt));
    for (i, st) in steps.iter().enumerate() {
        match *st {
            Step::Predict(a) => fw.predict(a),
            Step::Zv => fw.zero_velocity(),
            Step::Fix(z, s) => fw.position(z, s),
            Step::Assign(j, v) => fw.assign(j, v),
            Step::Rebase(b) => fw.rebase_bias(b, 0.0),
            Step::End => fw.end_sample(i as u64),
        }
    }
    let s = fw.smooth();
    // The batch: nodes' prior means and the joint covariance, built forward.
    let k0 = Kalman::new(prm, dt);
    let mut phi_k = k0;
    let q = *k0.process_noise();
    let mut means: Vec<State> = vec![State::zeros()];
    let mut fs: Vec<Cov> = vec![Cov::identity()];
    let mut qs: Vec<Cov> = vec![Cov::zeros()];
    let mut meas: Vec<(usize, usize, f64, f64)> = Vec::new(); // node, state, z, r
    let mut sample_nodes = Vec::new();
    let mut a_prev = f64::NAN;
    for st in &steps {
        let last = *means.last().unwrap();
        match *st {
            Step::Predict(a) => {
                let abar = if a_prev.is_nan() {
                    a
                } else {
                    0.5 * (a_prev + a)
                };
                a_prev = a;
                phi_k.predict(a);
                let f = *phi_k.last_transition();
                let mut u = State::zeros();
                u[P] = abar * dt * dt / 2.0;
                u[V] = abar * dt;
                means.push(f * last + u);
                fs.push(f);
                qs.push(q);
            }
            Step::Zv => meas.push((
                means.len() - 1,
                V,
                0.0,
                prm.zero_velocity_sigma_in_s.powi(2),
            )),
            Step::Fix(z, sg) => meas.push((means.len() - 1, P, z, sg * sg)),
            Step::Assign(j, v) => {
                let mut f = Cov::identity();
                f[(j, j)] = 0.0;
                let mut u = State::zeros();
                u[j] = v;
                means.push(f * last + u);
                fs.push(f);
                qs.push(Cov::zeros());
            }
            Step::Rebase(b) => {
                let mut u = State::zeros();
                u[B] = -b;
                a_prev -= b;
                // (The Kalman that supplies Φ holds the same history.)
                phi_k.rebase_bias(b, 0.0);
                means.push(last + u);
                fs.push(Cov::identity());
                qs.push(Cov::zeros());
            }
            Step::End => sample_nodes.push(means.len() - 1),
        }
    }
    let nn = means.len();
    let dim = nn * N;
    let mut sig = DMatrix::<f64>::zeros(dim, dim);
    let p0 = prm.initial_covariance();
    for i in 0..N {
        for j in 0..N {
            sig[(i, j)] = p0[(i, j)];
        }
    }
    let block = |m: &DMatrix<f64>, a: usize, b: usize| -> Cov {
        Cov::from_fn(|i, j| m[(a * N + i, b * N + j)])
    };
    for n in 1..nn {
        let f = fs[n];
        // Σ_{n,j} = F·Σ_{n−1,j} for j < n; Σ_{n,n} = F·Σ_{n−1,n−1}·Fᵀ + Q.
        for j in 0..n {
            let c = f * block(&sig, n - 1, j);
            for a in 0..N {
                for b in 0..N {
                    sig[(n * N + a, j * N + b)] = c[(a, b)];
                    sig[(j * N + b, n * N + a)] = c[(a, b)];
                }
            }
        }
        let c = f * block(&sig, n - 1, n - 1) * f.transpose() + qs[n];
        for a in 0..N {
            for b in 0..N {
                sig[(n * N + a, n * N + b)] = c[(a, b)];
            }
        }
    }
    let m = DVector::from_iterator(dim, means.iter().flat_map(|x| x.iter().cloned()));
    let nm = meas.len();
    let mut h = DMatrix::<f64>::zeros(nm, dim);
    let mut z = DVector::<f64>::zeros(nm);
    let mut r = DMatrix::<f64>::zeros(nm, nm);
    for (row, &(node, st, zv, rv)) in meas.iter().enumerate() {
        h[(row, node * N + st)] = 1.0;
        z[row] = zv;
        r[(row, row)] = rv;
    }
    let sh = &sig * h.transpose();
    let inn = (&h * &sh + r)
        .try_inverse()
        .expect("S is positive definite");
    let post_m = &m + &sh * &inn * (z - &h * &m);
    let post_s = &sig - &sh * &inn * sh.transpose();
    for (i, &node) in sample_nodes.iter().enumerate() {
        let (xs, ps) = s.smoothed(i);
        for a in 0..N {
            let scale = post_s[(node * N + a, node * N + a)].max(0.0).sqrt();
            let want = post_m[node * N + a];
            assert!(
                (xs[a] - want).abs() <= 1e-6 * scale + 1e-12,
                "sample {i} state {a}: {} vs {want} (σ {scale})",
                xs[a]
            );
            for b in 0..N {
                let want = post_s[(node * N + a, node * N + b)];
                let scale = (post_s[(node * N + a, node * N + a)]
                    * post_s[(node * N + b, node * N + b)])
                    .max(0.0)
                    .sqrt();
                assert!(
                    (ps[(a, b)] - want).abs() <= 1e-6 * scale + 1e-24,
                    "sample {i} P[{a},{b}]: {} vs {want}",
                    ps[(a, b)]
                );
            }
        }
    }
    // Cross-covariance of two smoothed positions, from the gains, against the batch.
    let (i, j) = (10, 16);
    let want = post_s[(sample_nodes[i] * N + P, sample_nodes[j] * N + P)];
    let got = s.position_covariance(i, j);
    let scale = (s.position_sigma_in(i) * s.position_sigma_in(j)).max(1e-30);
    assert!((got - want).abs() <= 1e-6 * scale, "{got} vs {want}");
    assert_eq!(s.position_covariance(j, i), got);
}

#[test]
fn a_replayed_log_is_the_causal_filter_bit_for_bit() {
    // The engine's calls through LoggedKalman, replayed by smooth_log with nothing
    // added: the forward pass's filtered states are the causal filter's exactly.
    let mut lk = LoggedKalman::new(Kalman::new(KalmanParams::default(), DT));
    lk.predict(0.2);
    lk.end_sample(0, false);
    lk.record(true);
    let mut causal = Vec::new();
    for k in 1..400u64 {
        lk.predict(move_accel(k as usize) + 0.2);
        if k < 100 {
            lk.update_zero_velocity();
        }
        if k == 99 {
            lk.take_bias();
        }
        if k == 250 {
            lk.update_position(3.5, None);
            lk.rebase_scale_factor(1.0, 1.0002);
            lk.assign(P, 0.0);
        }
        lk.end_sample(k, false);
        causal.push((*lk.state(), *lk.filter().covariance()));
    }
    let log = lk.take_log();
    assert!(matches!(log[0], FilterOp::Init(_)));
    let s = smooth_log(&log, &Extra::default()).unwrap();
    assert_eq!(s.len(), causal.len());
    for (i, (x, p)) in causal.iter().enumerate() {
        assert_eq!(s.sequence(i), i as u64 + 1);
        assert_eq!(s.filtered(i), (x, p), "sample {i}");
    }
    // The log goes on from where it was taken.
    assert_eq!(lk.take_log(), vec![FilterOp::Init(Box::new(*lk.filter()))]);
}

#[test]
#[allow(clippy::single_range_in_vec_init)] // one interval of zero velocity, as meant
fn extra_zero_velocity_informs_the_pass_and_bad_logs_are_refused() {
    // A bias nobody measured: 600 samples at rest, no ZV in the log. Declared at
    // rest afterwards (the extra ZV over the last 300 samples), the smoother learns
    // the bias, so the position at the end is pinned near 0 instead of ½·b·t².
    let b = 5e-4 * G_IN_S2;
    let mut lk = LoggedKalman::new(Kalman::new(noise_free(), DT));
    lk.record(true);
    for k in 0..600 {
        lk.predict(b);
        lk.end_sample(k, false);
    }
    let log = lk.take_log();
    let plain = smooth_log(&log, &Extra::default()).unwrap();
    let t = 600.0 * DT;
    // The trapezoid from a held first sample: b/2·t² exactly.
    assert!((plain.position_in(599) - b * t * t / 2.0).abs() < 1e-9);
    let extra = Extra {
        zero_velocity: vec![300..600],
        ..Extra::default()
    };
    let s = smooth_log(&log, &extra).unwrap();
    // Noise-free: v = 0 over the interval makes b̂ = b, and p was 0 at the start.
    assert!(s.position_in(599).abs() < 1e-6, "{}", s.position_in(599));
    assert!(s.position_in(100).abs() < 1e-6);
    let fixed = Extra {
        position_fixes: vec![(599, 0.25, 1e-6)],
        ..Extra::default()
    };
    assert!((smooth_log(&log, &fixed).unwrap().position_in(599) - 0.25).abs() < 1e-5);
    assert_eq!(
        smooth_log(&log[1..], &extra).unwrap_err(),
        SmoothError::NoInit
    );
    assert_eq!(
        smooth_log(&log[..1], &extra).unwrap_err(),
        SmoothError::Empty
    );
}

#[test]
fn rest_runs_are_eroded_by_the_guard() {
    // Runs [1, 6), [8, 9), [10, 14) with guard 1: [2, 5), nothing, [11, 13).
    let f = |v: &[u8]| v.iter().map(|&b| b == 1).collect::<Vec<_>>();
    let flags = f(&[0, 1, 1, 1, 1, 1, 0, 0, 1, 0, 1, 1, 1, 1]);
    assert_eq!(eroded_intervals(&flags, 1), vec![2..5, 11..13]);
    assert_eq!(eroded_intervals(&flags, 0), vec![1..6, 8..9, 10..14]);
    assert!(eroded_intervals(&flags, 3).is_empty());
}
