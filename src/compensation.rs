//! The compensation mathematics of §6 (SPEC.md §6.4) as pure functions, each with its
//! derivation. Nothing here allocates, and nothing knows about samples: the engine and
//! the experiment runner feed in what they measured.
//!
//! # Conventions
//!
//! The *residual bias* `b(t)` (in/s²) is what the compensated acceleration reads beyond
//! the truth, after the compensation in use (scale factor and bias B0 + B1·t). It acts
//! over an interval of `T` seconds that started at rest with a known state (position
//! and velocity both right: a ZUPT, a reset, the start). At the end of the interval
//!
//! - `V` = velocity error = ∫₀ᵀ b(t) dt (the velocity estimate, when the truth is at rest),
//! - `P` = position error = ∫₀ᵀ∫₀ᵗ b(s) ds dt = ∫₀ᵀ (T − s)·b(s) ds.
//!
//! For `b = B0 + B1·t`: `V = B0·T + B1·T²/2`, `P = B0·T²/2 + B1·T³/6`.
//!
//! A residual is *added* to the compensation to remove it: with the engine's
//! `a = SF·(raw − bias_g)·G`, a residual `r` in/s² is removed by
//! `bias_g += r / (SF·G)` (and a residual slope likewise into `bias_rate_g_per_s`).
//!
//! # ZUPT models ([`ZuptModel`], [`zupt_correction`])
//!
//! At a ZUPT the table is at rest, so the velocity estimate *is* `V`; the engine also
//! averages the raw acceleration for a fresh bias, whose difference from the bias in
//! use at the end of the interval is the residual at the end, `r_T`. Each model turns
//! (`V`, `T`, `r_T`) into the position error `P` to subtract:
//!
//! - **Constant bias**, `b = B0`: `V = B0·T`, `P = B0·T²/2`, so `P = V·T/2` and the
//!   residual is `B0 = V/T`. Uses only `V` and `T`.
//! - **Bias ramp**, `b = r0 + r1·t` with `b(T) = r_T`: substituting `r0 = r_T − r1·T`,
//!   `V = r_T·T − r1·T²/2`, so `r1 = 2·(r_T·T − V)/T²`; and
//!   `P = r0·T²/2 + r1·T³/6 = r_T·T²/2 − r1·T³/3 = r_T·T²/2 − 2·r_T·T²/3 + 2·V·T/3`,
//!   i.e. `P = 2·V·T/3 − r_T·T²/6`. A constant bias is the ramp with `r1 = 0`
//!   (`r_T = V/T` gives back `V·T/2`), so this model covers both; it implies a residual
//!   slope `r1` as well as the residual `r_T` at the end.
//! - **Bias step** of size `r_T` at an unknown time `τ`: `V = r_T·(T − τ)`,
//!   `P = r_T·(T − τ)²/2`, so `P = V²/(2·r_T)` and `τ = T − V/r_T`. Consistent only
//!   when `0 ≤ V/r_T ≤ T`; otherwise (and for `r_T ≈ 0`) it falls back to the constant
//!   model, and says so in [`ZuptCorrection::model`].
//! - **Listing 1989** (free_run_mode): `slope = SF·(new_bias − bias)/T`,
//!   `p_correct = slope·T³/6`, i.e. `P = r_T·T²/6`, ignoring `V`. That is the ramp model
//!   with the extra assumption that the residual was zero at the start of the interval
//!   (`b = r_T·t/T` gives exactly `r_T·T²/6`). For a bias that was constant across the
//!   interval it leaves `b·T²/2 − b·T²/6 = b·T²/3` in the position.
//!
//! What each model leaves when the truth is another (derived in the tests):
//! constant model on a ramp `B0 + B1·t`: `P − V·T/2 = −B1·T³/12`; constant model on a
//! step: `−r_T·(T − τ)·τ/2`; ramp model on a step (`s = T − τ`): `r_T·(3s − T)(s − T)/6`;
//! step model on a ramp from zero: `B1·T³/24`; listing on a ramp `B0 + B1·t`: `B0·T²/3`.
//!
//! # Round trip (unknown / known base, [`round_trip_bias`])
//!
//! With `V` and `P` both measured over one interval `T` (a round trip back to the
//! start: `P` = computed − encoder distance), the two equations above solve for both
//! terms: `V·T/2 − P = B1·(T³/4 − T³/6) = B1·T³/12`, so `B1 = 6V/T² − 12P/T³`, and
//! `B0 = (V − B1·T²/2)/T = −2V/T + 6P/T²` (eq. 14–15; the OCR of eq. 15 lost the minus).
//! `T` is the whole elapsed time since the state was known, waits included, and the
//! integration must run continuously across it.
//!
//! # Two known bases (eq. 17–19, [`scale_factor_m1`], [`scale_factor_m2`])
//!
//! `β = true distance moved / computed distance moved`. A pure scale-factor error makes
//! the computed distance `K_old/K_true` times the true one, so `M1: K_new = β·K_old`
//! recovers `K_true`; `M2: K_new = (β·K_old + K_old)/2` moves halfway.

use crate::units::G_IN_S2;

/// How a ZUPT turns the velocity error it sees into a position correction.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum ZuptModel {
    /// `P = V·T/2`: needs only `V` and `T`.
    #[default]
    ConstantBias,
    /// `P = 2VT/3 − r_T·T²/6`: a linearly drifting residual ending at `r_T`.
    BiasRamp,
    /// `P = V²/(2·r_T)`: a step of `r_T` at an unknown time in the interval.
    BiasStep,
    /// The 1989 listing's free run: `P = r_T·T²/6`, ignoring `V`.
    Listing1989,
}

/// What a ZUPT model makes of one interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZuptCorrection {
    /// Position error to subtract from the estimate.
    pub position_correction_in: f64,
    /// The residual bias at the end of the interval the model infers (add it to the
    /// compensation: `bias_g += residual_bias_in_s2 / (SF·G)`).
    pub residual_bias_in_s2: f64,
    /// The residual slope the model infers (only the ramp model has one).
    pub residual_bias_rate_in_s3: f64,
    /// The model actually applied: [`ZuptModel::BiasStep`] falls back to
    /// [`ZuptModel::ConstantBias`] when its data are inconsistent with a step.
    pub model: ZuptModel,
}

impl ZuptCorrection {
    const NONE: Self = Self {
        position_correction_in: 0.0,
        residual_bias_in_s2: 0.0,
        residual_bias_rate_in_s3: 0.0,
        model: ZuptModel::ConstantBias,
    };
}

/// The position correction (to subtract) and the bias update a ZUPT model implies, from
/// the velocity error `velocity_error_in_s` (V), the elapsed time since the state was
/// known `elapsed_s` (T) and the residual bias newly averaged at the end
/// `residual_bias_in_s2` (r_T). An interval that is empty or not finite corrects nothing.
pub fn zupt_correction(
    model: ZuptModel,
    velocity_error_in_s: f64,
    elapsed_s: f64,
    residual_bias_in_s2: f64,
) -> ZuptCorrection {
    let (v, t, r) = (velocity_error_in_s, elapsed_s, residual_bias_in_s2);
    if !(t > 0.0 && t.is_finite() && v.is_finite() && r.is_finite()) {
        return ZuptCorrection {
            model,
            ..ZuptCorrection::NONE
        };
    }
    let constant = ZuptCorrection {
        position_correction_in: v * t / 2.0,
        residual_bias_in_s2: v / t,
        residual_bias_rate_in_s3: 0.0,
        model: ZuptModel::ConstantBias,
    };
    match model {
        ZuptModel::ConstantBias => constant,
        ZuptModel::BiasRamp => ZuptCorrection {
            position_correction_in: 2.0 * v * t / 3.0 - r * t * t / 6.0,
            residual_bias_in_s2: r,
            residual_bias_rate_in_s3: 2.0 * (r * t - v) / (t * t),
            model,
        },
        ZuptModel::BiasStep => {
            // The step's duration s = T − τ = V/r_T must lie in [0, T]; r_T ≈ 0 makes
            // it infinite (or 0/0), which fails the same test.
            let s = v / r;
            if s.is_finite() && s > 0.0 && s <= t * (1.0 + 1e-12) {
                ZuptCorrection {
                    position_correction_in: v * v / (2.0 * r),
                    residual_bias_in_s2: r,
                    residual_bias_rate_in_s3: 0.0,
                    model,
                }
            } else {
                constant
            }
        }
        ZuptModel::Listing1989 => ZuptCorrection {
            position_correction_in: r * t * t / 6.0,
            residual_bias_in_s2: r,
            residual_bias_rate_in_s3: 0.0,
            model,
        },
    }
}

/// Residual bias `B0` (in/s², at the start of the interval) and slope `B1` (in/s³).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BiasTerms {
    pub b0_in_s2: f64,
    pub b1_in_s3: f64,
}

impl BiasTerms {
    /// The same residual in the engine's units for a scale factor `sf`:
    /// `(bias_g, bias_rate_g_per_s)` to add to the compensation.
    pub fn in_g(self, scale_factor: f64) -> (f64, f64) {
        let k = scale_factor * G_IN_S2;
        (self.b0_in_s2 / k, self.b1_in_s3 / k)
    }
}

/// Round trip: `B0 = −2V/T + 6P/T²`, `B1 = 6V/T² − 12P/T³`, with `T` the whole elapsed
/// interval since the state was known. `None` for an interval that is empty or values
/// that are not finite.
pub fn round_trip_bias(
    velocity_error_in_s: f64,
    position_error_in: f64,
    elapsed_s: f64,
) -> Option<BiasTerms> {
    let (v, p, t) = (velocity_error_in_s, position_error_in, elapsed_s);
    if !(t > 0.0 && t.is_finite() && v.is_finite() && p.is_finite()) {
        return None;
    }
    Some(BiasTerms {
        b0_in_s2: -2.0 * v / t + 6.0 * p / (t * t),
        b1_in_s3: 6.0 * v / (t * t) - 12.0 * p / (t * t * t),
    })
}

/// exper_3/4/5's update exactly, in [`round_trip_bias`]'s convention (the residual to
/// add). The listing writes
///
/// ```text
/// bias      = bias      - (2.0*vel_sum/T + 6.0*err/(T*T))/SF;
/// bias_time = bias_time + (6.0*vel_sum/(T*T) - 12.0*err/(T*T*T))/SF;
/// ```
///
/// with `T = data_time`, the 3 s window; both terms enter the compensation alike
/// (`SF*(read - bias - bias_time*dt*i)`), so as residuals to add:
/// `B0 = −2V/T − 6P/T²` and `B1 = 6V/T² − 12P/T³`. Its defects (SPEC.md §6.4):
///
/// 1. **Sign.** The B0 term is `−(2V/T + 6P/T²)` where eq. 14 gives `−2V/T + 6P/T²`
///    (SPEC.md reads the parenthesis as B0 and calls it "+2V/T where the maths has
///    −2V/T"; the update is the same either way). For a constant residual `b` over the
///    window (`V = bT`, `P = bT²/2`) it adds `−5b` instead of `b`.
/// 2. **Time base.** `T` is one 3 s window, not the elapsed time of the round trip (two
///    windows and the 2 s wait between them), and each window restarts its integrators
///    from zero, so `vel_sum` (the sum of the two windows' end velocities) and `err`
///    are not the `V` and `P` of one interval.
/// 3. The B1 it computes is then applied with `bias_time*dt*i`, `i` counting A/B sample
///    pairs, i.e. at half the elapsed time (see the engine's `BiasTime::Listing1989`).
/// 4. `SF` in the listing carries the G → in/s² conversion; here the result is in in/s².
pub fn round_trip_bias_listing_1989(
    vel_sum_in_s: f64,
    err_in: f64,
    window_s: f64,
) -> Option<BiasTerms> {
    let (v, p, t) = (vel_sum_in_s, err_in, window_s);
    if !(t > 0.0 && t.is_finite() && v.is_finite() && p.is_finite()) {
        return None;
    }
    Some(BiasTerms {
        b0_in_s2: -(2.0 * v / t + 6.0 * p / (t * t)),
        b1_in_s3: 6.0 * v / (t * t) - 12.0 * p / (t * t * t),
    })
}

/// Computed distances smaller than this are refused as a divisor: a millionth of an
/// inch is below the encoder's count (15.6 µin) and below anything the double
/// integration resolves.
pub const MIN_COMPUTED_DISTANCE_IN: f64 = 1e-6;

/// `β = true / computed` distance moved (eq. 17). `None` when the computed distance is
/// ≈ 0 (below [`MIN_COMPUTED_DISTANCE_IN`]) or anything is not finite, and when β ≤ 0:
/// the two distances disagree in direction, which no scale factor can mend.
pub fn distance_ratio(true_distance_in: f64, computed_distance_in: f64) -> Option<f64> {
    if !(true_distance_in.is_finite() && computed_distance_in.is_finite())
        || computed_distance_in.abs() < MIN_COMPUTED_DISTANCE_IN
    {
        return None;
    }
    let beta = true_distance_in / computed_distance_in;
    (beta.is_finite() && beta > 0.0).then_some(beta)
}

/// M1 (eq. 18): `K_new = β·K_old`.
pub fn scale_factor_m1(
    scale_factor_old: f64,
    true_distance_in: f64,
    computed_distance_in: f64,
) -> Option<f64> {
    let beta = distance_ratio(true_distance_in, computed_distance_in)?;
    let k = beta * scale_factor_old;
    k.is_finite().then_some(k)
}

/// M2 (eq. 19): `K_new = (β·K_old + K_old)/2`.
pub fn scale_factor_m2(
    scale_factor_old: f64,
    true_distance_in: f64,
    computed_distance_in: f64,
) -> Option<f64> {
    let beta = distance_ratio(true_distance_in, computed_distance_in)?;
    let k = (beta * scale_factor_old + scale_factor_old) / 2.0;
    k.is_finite().then_some(k)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// V and P by Simpson's rule on pieces `(from_s, to_s, b)` where `b` is a polynomial
    /// of degree ≤ 2 (so the integrands `b` and `(T − s)·b` have degree ≤ 3 and Simpson
    /// is exact): an independent check of the closed forms used below.
    /// `(from_s, to_s, b)`.
    type Piece<'a> = (f64, f64, &'a dyn Fn(f64) -> f64);

    fn simpson_vp(pieces: &[Piece], t: f64) -> (f64, f64) {
        let (mut v, mut p) = (0.0, 0.0);
        for &(a, z, b) in pieces {
            let m = 0.5 * (a + z);
            let (ba, bm, bz) = (b(a), b(m), b(z));
            v += (z - a) / 6.0 * (ba + 4.0 * bm + bz);
            p += (z - a) / 6.0 * ((t - a) * ba + 4.0 * (t - m) * bm + (t - z) * bz);
        }
        (v, p)
    }

    const T_S: f64 = 5.0;
    // 1 mG and 20 µG/s of residual, in in/s² and in/s³.
    const B0: f64 = 1e-3 * G_IN_S2;
    const B1: f64 = 2e-5 * G_IN_S2;

    /// Constant `b = B0`: V = B0·T, P = B0·T²/2, r_T = B0.
    fn constant_case() -> (f64, f64, f64) {
        (B0 * T_S, B0 * T_S * T_S / 2.0, B0)
    }
    /// Ramp `b = B0 + B1·t`: V = B0·T + B1·T²/2, P = B0·T²/2 + B1·T³/6, r_T = B0 + B1·T.
    fn ramp_case() -> (f64, f64, f64) {
        let t = T_S;
        (
            B0 * t + B1 * t * t / 2.0,
            B0 * t * t / 2.0 + B1 * t * t * t / 6.0,
            B0 + B1 * t,
        )
    }
    /// Step of B0 at τ = 1.5 s: s = T − τ = 3.5 s, V = B0·s, P = B0·s²/2, r_T = B0.
    const TAU_S: f64 = 1.5;
    fn step_case() -> (f64, f64, f64) {
        let s = T_S - TAU_S;
        (B0 * s, B0 * s * s / 2.0, B0)
    }

    #[test]
    fn the_closed_forms_agree_with_independent_quadrature() {
        let checks = [
            (simpson_vp(&[(0.0, T_S, &|_| B0)], T_S), constant_case()),
            (
                simpson_vp(&[(0.0, T_S, &|t| B0 + B1 * t)], T_S),
                ramp_case(),
            ),
            (
                simpson_vp(&[(0.0, TAU_S, &|_| 0.0), (TAU_S, T_S, &|_| B0)], T_S),
                step_case(),
            ),
        ];
        for ((v, p), (cv, cp, _)) in checks {
            assert!(
                (v - cv).abs() < 1e-12 && (p - cp).abs() < 1e-12,
                "{v} {p} vs {cv} {cp}"
            );
        }
    }

    fn left(model: ZuptModel, (v, p, r): (f64, f64, f64)) -> f64 {
        p - zupt_correction(model, v, T_S, r).position_correction_in
    }

    #[test]
    fn each_model_removes_the_case_it_covers() {
        use ZuptModel::*;
        assert!(left(ConstantBias, constant_case()).abs() <= 1e-9);
        assert!(left(BiasRamp, constant_case()).abs() <= 1e-9);
        assert!(left(BiasRamp, ramp_case()).abs() <= 1e-9);
        assert!(left(BiasStep, step_case()).abs() <= 1e-9);
        assert!(
            left(BiasStep, constant_case()).abs() <= 1e-9,
            "a step at τ = 0"
        );
        // The listing covers a ramp that starts from zero residual: b = B1·t,
        // V = B1·T²/2, P = B1·T³/6, r_T = B1·T.
        let from_zero = (B1 * T_S * T_S / 2.0, B1 * T_S.powi(3) / 6.0, B1 * T_S);
        assert!(left(Listing1989, from_zero).abs() <= 1e-9);
    }

    #[test]
    fn what_each_model_leaves_where_it_does_not_apply() {
        use ZuptModel::*;
        let t = T_S;
        // Constant model on the ramp: P − V·T/2 = B1·T³/6 − B1·T³/4 = −B1·T³/12.
        let want = -B1 * t.powi(3) / 12.0;
        assert!((left(ConstantBias, ramp_case()) - want).abs() < 1e-12);
        assert!(want.abs() > 0.05, "{want}: a real error, 0.08 in");
        // Constant model on the step: P − V·T/2 = B0·s²/2 − B0·s·T/2 = −B0·s·τ/2.
        let s = t - TAU_S;
        let want = -B0 * s * TAU_S / 2.0;
        assert!((left(ConstantBias, step_case()) - want).abs() < 1e-12);
        // Ramp model on the step: B0·(s²/2 − 2sT/3 + T²/6) = B0·(3s − T)(s − T)/6.
        let want = B0 * (3.0 * s - t) * (s - t) / 6.0;
        assert!((left(BiasRamp, step_case()) - want).abs() < 1e-12);
        // Step model on a ramp from zero (b = B1·t): P − V²/(2·r_T) with V = B1·T²/2,
        // r_T = B1·T: B1·T³/6 − B1·T³/8 = B1·T³/24.
        let from_zero = (B1 * t * t / 2.0, B1 * t.powi(3) / 6.0, B1 * t);
        assert!((left(BiasStep, from_zero) - B1 * t.powi(3) / 24.0).abs() < 1e-12);
        // The listing on a constant bias: b·T²/2 − b·T²/6 = b·T²/3 (issue 9's ≈280 in
        // after a fresh daemon's first ZUPT), and on the ramp B0 + B1·t:
        // B0·T²/2 + B1·T³/6 − (B0 + B1·T)·T²/6 = B0·T²/3.
        let want = B0 * t * t / 3.0;
        assert!((left(Listing1989, constant_case()) - want).abs() < 1e-12);
        assert!((left(Listing1989, ramp_case()) - want).abs() < 1e-12);
    }

    #[test]
    fn bias_updates_each_model_implies() {
        use ZuptModel::*;
        let (v, _, r) = constant_case();
        assert!((zupt_correction(ConstantBias, v, T_S, r).residual_bias_in_s2 - B0).abs() < 1e-15);
        // Ramp: the residual at the end B0 + B1·T and the slope B1.
        let (v, _, r) = ramp_case();
        let c = zupt_correction(BiasRamp, v, T_S, r);
        assert!((c.residual_bias_in_s2 - (B0 + B1 * T_S)).abs() < 1e-15);
        assert!((c.residual_bias_rate_in_s3 - B1).abs() < 1e-14);
        assert_eq!(c.model, BiasRamp);
        let (v, _, r) = step_case();
        let c = zupt_correction(BiasStep, v, T_S, r);
        assert_eq!((c.model, c.residual_bias_in_s2), (BiasStep, B0));
    }

    #[test]
    fn the_step_model_falls_back_where_no_step_fits() {
        use ZuptModel::*;
        let (v, p, _) = constant_case();
        for r in [0.0, 1e-300, -B0, B0 / 2.0] {
            // r = 0: V/r infinite; r < 0: a step against the velocity; r = B0/2: the
            // step would have to start before the interval (V/r = 2T).
            let c = zupt_correction(BiasStep, v, T_S, r);
            assert_eq!(c.model, ConstantBias, "r = {r}");
            assert!((p - c.position_correction_in).abs() <= 1e-9);
        }
    }

    #[test]
    fn an_empty_interval_corrects_nothing() {
        for t in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            for m in [
                ZuptModel::ConstantBias,
                ZuptModel::BiasRamp,
                ZuptModel::BiasStep,
                ZuptModel::Listing1989,
            ] {
                assert_eq!(zupt_correction(m, 1.0, t, 1.0).position_correction_in, 0.0);
            }
        }
        assert!(round_trip_bias(1.0, 1.0, 0.0).is_none());
        assert!(round_trip_bias(f64::NAN, 1.0, 1.0).is_none());
    }

    #[test]
    fn the_round_trip_recovers_bias_and_drift() {
        for (b0, b1, t) in [(B0, B1, 8.0), (-B0, 3.0 * B1, 12.5), (0.0, -B1, 1.0)] {
            // V = B0·T + B1·T²/2, P = B0·T²/2 + B1·T³/6.
            let v = b0 * t + b1 * t * t / 2.0;
            let p = b0 * t * t / 2.0 + b1 * t * t * t / 6.0;
            let e = round_trip_bias(v, p, t).unwrap();
            assert!((e.b0_in_s2 - b0).abs() < 1e-12, "{e:?}");
            assert!((e.b1_in_s3 - b1).abs() < 1e-12, "{e:?}");
        }
        // In the engine's units: 1 mG and 20 µG/s at SF = 1.
        let (g, g_s) = BiasTerms {
            b0_in_s2: B0,
            b1_in_s3: B1,
        }
        .in_g(1.0);
        assert!((g - 1e-3).abs() < 1e-18 && (g_s - 2e-5).abs() < 1e-18);
    }

    #[test]
    fn the_listing_round_trip_is_exper_3_and_gets_a_constant_bias_wrong() {
        // exper_3's two lines, as the listing writes them (SF = 1, data_time = 3).
        let (vel_sum, err, data_time, sf) = (0.37, -0.051, 3.0, 1.0);
        let (bias, bias_time) = (0.0, 0.0);
        let bias_new =
            bias - (2.0 * vel_sum / data_time + 6.0 * err / (data_time * data_time)) / sf;
        let bias_time_new = bias_time
            + (6.0 * vel_sum / (data_time * data_time)
                - 12.0 * err / (data_time * data_time * data_time))
                / sf;
        let l = round_trip_bias_listing_1989(vel_sum, err, data_time).unwrap();
        // Adding a residual r to the compensation means bias += r/SF (both bias and
        // bias_time are subtracted from the reading), so bias_new − bias is the
        // residual the listing adds.
        assert!((bias + l.b0_in_s2 / sf - bias_new).abs() < 1e-15);
        assert!((bias_time + l.b1_in_s3 / sf - bias_time_new).abs() < 1e-15);
        // A constant residual b over one 3 s window: V = 3b, P = 4.5b. The maths gives
        // B0 = −2·3b/3 + 6·4.5b/9 = b, B1 = 6·3b/9 − 12·4.5b/27 = 0; the listing gives
        // B0 = −(2b + 3b) = −5b and the same B1 = 0.
        let b = B0;
        let (v, p) = (3.0 * b, 4.5 * b);
        let right = round_trip_bias(v, p, 3.0).unwrap();
        let listing = round_trip_bias_listing_1989(v, p, 3.0).unwrap();
        assert!((right.b0_in_s2 - b).abs() < 1e-14 && right.b1_in_s3.abs() < 1e-14);
        assert!((listing.b0_in_s2 + 5.0 * b).abs() < 1e-14 && listing.b1_in_s3.abs() < 1e-14);
    }

    #[test]
    fn two_known_bases() {
        // Hand values: K_old = 1, true 5 in, computed 4 in: β = 1.25, M1 1.25,
        // M2 (1.25 + 1)/2 = 1.125.
        assert_eq!(distance_ratio(5.0, 4.0), Some(1.25));
        assert_eq!(scale_factor_m1(1.0, 5.0, 4.0), Some(1.25));
        assert_eq!(scale_factor_m2(1.0, 5.0, 4.0), Some(1.125));
        // A pure scale-factor error: the raw double integral D = 3.58 in/unit-SF, the
        // true SF 1.0005, the engine's 1.0. Computed = 1.0·D, true = 1.0005·D: M1 gives
        // 1.0005, M2 halves the error to 1.00025.
        let d = 3.58;
        let (k_true, k_old) = (1.0005, 1.0);
        let m1 = scale_factor_m1(k_old, k_true * d, k_old * d).unwrap();
        let m2 = scale_factor_m2(k_old, k_true * d, k_old * d).unwrap();
        assert!((m1 - k_true).abs() < 1e-15);
        assert!((m2 - (k_true + k_old) / 2.0).abs() < 1e-15);
        // Refusals.
        for (t, c) in [
            (5.0, 0.0),
            (5.0, 1e-9),
            (5.0, -1e-7),
            (5.0, f64::NAN),
            (5.0, f64::INFINITY),
            (f64::NAN, 4.0),
            (-5.0, 4.0),
            (5.0, -4.0),
        ] {
            assert_eq!(scale_factor_m1(1.0, t, c), None, "{t} {c}");
            assert_eq!(scale_factor_m2(1.0, t, c), None, "{t} {c}");
        }
        // Both directions of travel: a move back has negative distances.
        assert_eq!(scale_factor_m1(1.0, -5.0, -4.0), Some(1.25));
    }
}
