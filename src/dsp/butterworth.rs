//! 4-pole Butterworth low-pass filters: the continuous-time model of Appendix B
//! (the analog anti-alias filter, advanced exactly between samples) and a discrete
//! biquad cascade for digital filtering.

use super::{ParamError, positive_finite};
use nalgebra::{Matrix4, SMatrix, Vector4};
use num_complex::Complex64;
use std::f64::consts::PI;

/// Damping terms of the two second-order sections: 2·cos(3π/8) and 2·cos(π/8). The
/// report rounds them to 0.7654 and 1.8478.
pub const DAMPING: [f64; 2] = [0.765_366_864_730_179_9, 1.847_759_065_022_573_5];

/// Group delay at DC of the 4-pole Butterworth, in units of 1/ωc: the sum of the
/// sections' damping terms (2.6131).
pub const DC_GROUP_DELAY_OVER_WC: f64 = DAMPING[0] + DAMPING[1];

/// Exact discretisation of the filter for one step length: the input is taken to
/// vary linearly across the step (first-order hold), which is exact for the
/// piecewise-linear acceleration profiles the studies use when steps are split at
/// the profile's breakpoints.
#[derive(Debug, Clone, Copy)]
struct Step {
    h_s: f64,
    phi: Matrix4<f64>,
    /// Response to the input held at its start value.
    gamma_u: Vector4<f64>,
    /// Response to the input's slope (per second) across the step.
    gamma_s: Vector4<f64>,
}

/// The analog 4-pole Butterworth of Appendix B, as two cascaded second-order
/// sections with damping 0.7654·ωc and 1.8478·ωc:
///
/// ```text
/// x1' = −0.7654·ωc·x1 + x2    x2' = −ωc²·x1 + ωc²·u
/// x3' = −1.8478·ωc·x3 + x4    x4' = −ωc²·x3 + ωc²·x1      output x3
/// ```
///
/// Internally x2 and x4 are stored divided by ωc so that every matrix entry is of
/// order ωc, which keeps the matrix exponential well conditioned.
#[derive(Debug, Clone)]
pub struct AnalogButterworth4 {
    fc_hz: f64,
    a: Matrix4<f64>,
    b: Vector4<f64>,
    x: Vector4<f64>,
    nominal: Step,
}

impl AnalogButterworth4 {
    /// A filter with cut-off `fc_hz`, precomputed for steps of `nominal_step_s`.
    pub fn new(fc_hz: f64, nominal_step_s: f64) -> Result<Self, ParamError> {
        positive_finite("fc_hz", fc_hz)?;
        positive_finite("step_s", nominal_step_s)?;
        let wc = 2.0 * PI * fc_hz;
        #[rustfmt::skip]
        let a = Matrix4::new(
            -DAMPING[0] * wc, wc,  0.0,              0.0,
            -wc,              0.0, 0.0,              0.0,
            0.0,              0.0, -DAMPING[1] * wc, wc,
            wc,               0.0, -wc,              0.0,
        );
        let b = Vector4::new(0.0, wc, 0.0, 0.0);
        let nominal = Self::discretise(&a, &b, nominal_step_s);
        Ok(Self {
            fc_hz,
            a,
            b,
            x: Vector4::zeros(),
            nominal,
        })
    }

    fn discretise(a: &Matrix4<f64>, b: &Vector4<f64>, h_s: f64) -> Step {
        // exp([[A, B, 0], [0, 0, 1], [0, 0, 0]]·h) = [[Φ, Γu, Γs], [0, 1, h], [0, 0, 1]]
        // for the augmented state (x, u, du/dt).
        let mut m = SMatrix::<f64, 6, 6>::zeros();
        m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * h_s));
        m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * h_s));
        m[(4, 5)] = h_s;
        let e = m.exp();
        Step {
            h_s,
            phi: e.fixed_view::<4, 4>(0, 0).into_owned(),
            gamma_u: e.fixed_view::<4, 1>(0, 4).into_owned(),
            gamma_s: e.fixed_view::<4, 1>(0, 5).into_owned(),
        }
    }

    pub fn fc_hz(&self) -> f64 {
        self.fc_hz
    }

    /// Advances the filter by `h_s` with the input going linearly from `u_start` to
    /// `u_end`. Exact for such an input, whatever the step. Steps equal to the
    /// nominal one use the precomputed matrices; any other length computes its own
    /// (a 6×6 matrix exponential, no heap allocation).
    pub fn advance(&mut self, h_s: f64, u_start: f64, u_end: f64) {
        if h_s <= 0.0 {
            return;
        }
        let slope = (u_end - u_start) / h_s;
        let step = if h_s == self.nominal.h_s {
            self.nominal
        } else {
            Self::discretise(&self.a, &self.b, h_s)
        };
        self.x = step.phi * self.x + step.gamma_u * u_start + step.gamma_s * slope;
    }

    /// The filter output (x3).
    pub fn output(&self) -> f64 {
        self.x[2]
    }

    /// Sets the state to rest at output `value` (the steady state for input `value`).
    pub fn reset_to(&mut self, value: f64) {
        // Steady state: x1 = u, x2/ωc = d1·x1, x3 = x1, x4/ωc = d2·x3.
        self.x = Vector4::new(value, DAMPING[0] * value, value, DAMPING[1] * value);
    }

    /// The filter's frequency response `Π ωc² / (ωc² − ω² + j·d·ωc·ω)`.
    pub fn response(&self, f_hz: f64) -> Complex64 {
        analog_response(self.fc_hz, f_hz)
    }
}

/// Frequency response of the analog 4-pole Butterworth with cut-off `fc_hz`.
pub fn analog_response(fc_hz: f64, f_hz: f64) -> Complex64 {
    let wc = 2.0 * PI * fc_hz;
    let w = 2.0 * PI * f_hz;
    DAMPING
        .iter()
        .map(|d| Complex64::new(wc * wc, 0.0) / Complex64::new(wc * wc - w * w, d * wc * w))
        .product()
}

/// One second-order section in transposed direct form II.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    pub b0: f64,
    pub b1: f64,
    pub b2: f64,
    pub a1: f64,
    pub a2: f64,
    s1: f64,
    s2: f64,
}

impl Biquad {
    /// Low-pass section with quality factor `q`, by the bilinear transform with the
    /// cut-off pre-warped so that the analog and digital responses agree at `fc_hz`.
    pub fn lowpass(fc_hz: f64, fs_hz: f64, q: f64) -> Self {
        let k = (PI * fc_hz / fs_hz).tan();
        let norm = 1.0 / (1.0 + k / q + k * k);
        let b0 = k * k * norm;
        Self {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (k * k - 1.0) * norm,
            a2: (1.0 - k / q + k * k) * norm,
            s1: 0.0,
            s2: 0.0,
        }
    }

    #[inline(always)]
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.b0 * x + self.s1;
        self.s1 = self.b1 * x - self.a1 * y + self.s2;
        self.s2 = self.b2 * x - self.a2 * y;
        y
    }

    pub fn reset(&mut self) {
        self.s1 = 0.0;
        self.s2 = 0.0;
    }

    /// The state it holds after a constant input `x` for ever: the next output is
    /// `H(1)·x` (DC gain), and so is every one after it while `x` stays.
    pub fn settle(&mut self, x: f64) {
        let y = x * (self.b0 + self.b1 + self.b2) / (1.0 + self.a1 + self.a2);
        self.s1 = self.b1 * x - self.a1 * y + self.b2 * x - self.a2 * y;
        self.s2 = self.b2 * x - self.a2 * y;
    }

    /// `H(e^{jω/fs})`.
    pub fn response(&self, f_hz: f64, fs_hz: f64) -> Complex64 {
        let z1 = Complex64::from_polar(1.0, -2.0 * PI * f_hz / fs_hz);
        let z2 = z1 * z1;
        (self.b0 + z1 * self.b1 + z2 * self.b2) / (1.0 + z1 * self.a1 + z2 * self.a2)
    }
}

/// Digital 4-pole Butterworth low-pass: two biquads with Q = 1/(2·cos(3π/8)) ≈ 1.3066
/// and 1/(2·cos(π/8)) ≈ 0.5412.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DigitalButterworth4 {
    sections: [Biquad; 2],
}

impl DigitalButterworth4 {
    pub fn new(fc_hz: f64, fs_hz: f64) -> Result<Self, ParamError> {
        positive_finite("fs_hz", fs_hz)?;
        positive_finite("fc_hz", fc_hz)?;
        if fc_hz >= fs_hz / 2.0 {
            return Err(ParamError::new(
                "fc_hz",
                fc_hz,
                format!("must be below the folding frequency {} Hz", fs_hz / 2.0),
            ));
        }
        Ok(Self {
            sections: [
                Biquad::lowpass(fc_hz, fs_hz, 1.0 / DAMPING[0]),
                Biquad::lowpass(fc_hz, fs_hz, 1.0 / DAMPING[1]),
            ],
        })
    }

    #[inline(always)]
    pub fn step(&mut self, x: f64) -> f64 {
        let y = self.sections[0].step(x);
        self.sections[1].step(y)
    }

    /// Filters a block; `output` must be as long as `input`.
    pub fn process(&mut self, input: &[f64], output: &mut [f64]) {
        let [mut s0, mut s1] = self.sections;
        for (x, y) in input.iter().zip(output.iter_mut()) {
            *y = s1.step(s0.step(*x));
        }
        self.sections = [s0, s1];
    }

    pub fn reset(&mut self) {
        self.sections.iter_mut().for_each(Biquad::reset);
    }

    pub fn response(&self, f_hz: f64, fs_hz: f64) -> Complex64 {
        self.sections[0].response(f_hz, fs_hz) * self.sections[1].response(f_hz, fs_hz)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn db(h: Complex64) -> f64 {
        20.0 * h.norm().log10()
    }

    /// −3.0103 dB: 20·log10(1/√2).
    const HALF_POWER_DB: f64 = -3.010_299_956_639_812;

    #[test]
    fn a_settled_low_pass_holds_a_constant_input() {
        // A low-pass section's DC gain is 1: b0 + b1 + b2 = 4k²·norm and
        // 1 + a1 + a2 = norm·(1 + k/q + k² + 2k² − 2 + 1 − k/q + k²) = 4k²·norm.
        // Settled on x, every output is x; from zero state the first is b0·x.
        let mut b = Biquad::lowpass(1000.0, 20_000.0, std::f64::consts::FRAC_1_SQRT_2);
        b.settle(0.625e-3);
        for _ in 0..5 {
            assert!((b.step(0.625e-3) - 0.625e-3).abs() < 1e-18);
        }
        let mut cold = Biquad::lowpass(1000.0, 20_000.0, std::f64::consts::FRAC_1_SQRT_2);
        assert!(cold.step(1.0) < 0.1);
    }

    #[test]
    fn analog_response_is_butterworth() {
        let fc = 40.0;
        assert!((analog_response(fc, 0.0).norm() - 1.0).abs() < 1e-15);
        assert!((db(analog_response(fc, fc)) - HALF_POWER_DB).abs() < 1e-9);
        // |H|² = 1/(1 + (f/fc)^8) for a 4-pole Butterworth.
        for r in [0.3, 2.0, 7.0] {
            let want = 1.0 / (1.0 + f64::powi(r, 8)).sqrt();
            assert!((analog_response(fc, r * fc).norm() - want).abs() < 1e-12);
        }
        let slope = db(analog_response(fc, 1000.0 * fc)) - db(analog_response(fc, 100.0 * fc));
        assert!((slope + 80.0).abs() < 1e-3, "slope {slope} dB/decade");
    }

    #[test]
    fn analog_filter_ramp_lags_by_dc_group_delay() {
        // A ramp u = t through a unity-DC-gain filter settles to y = t − τ with
        // τ = Σ 2ζ/ωn = (0.7654 + 1.8478)/ωc = 2.6131/ωc.
        let fc = 80.0;
        let wc = 2.0 * PI * fc;
        let h = 1e-4;
        let mut f = AnalogButterworth4::new(fc, h).unwrap();
        let n = 20_000;
        for k in 0..n {
            f.advance(h, k as f64 * h, (k + 1) as f64 * h);
        }
        let t = n as f64 * h;
        let lag = t - f.output();
        assert!(
            (lag - 2.6131 / wc).abs() < 1e-4 / wc,
            "lag {lag}, want {}",
            2.6131 / wc
        );
        assert!((lag - DC_GROUP_DELAY_OVER_WC / wc).abs() < 1e-12);
    }

    #[test]
    fn analog_filter_time_domain_matches_response() {
        // Drive with sin(ωt) in fine steps; the steady-state amplitude must equal |H|.
        let fc = 40.0;
        for ratio in [0.5, 1.0, 2.0] {
            let f_in = ratio * fc;
            let h = 1.0 / (f_in * 2000.0);
            let mut f = AnalogButterworth4::new(fc, h).unwrap();
            let w = 2.0 * PI * f_in;
            let mut peak: f64 = 0.0;
            let periods = 40;
            let n = 2000 * periods;
            for k in 0..n {
                let (t0, t1) = (k as f64 * h, (k + 1) as f64 * h);
                f.advance(h, (w * t0).sin(), (w * t1).sin());
                if k > n / 2 {
                    peak = peak.max(f.output().abs());
                }
            }
            let want = analog_response(fc, f_in).norm();
            assert!((peak - want).abs() < 2e-5, "at {f_in} Hz: {peak} vs {want}");
        }
    }

    #[test]
    fn analog_answer_does_not_depend_on_step() {
        // Same piecewise-linear input, one 1 ms step versus 13 unequal sub-steps.
        let mut a = AnalogButterworth4::new(100.0, 1e-3).unwrap();
        let mut b = a.clone();
        let u = |t: f64| if t < 0.01 { 0.0 } else { 500.0 * (t - 0.01) };
        let mut t = 0.0;
        for _ in 0..100 {
            a.advance(1e-3, u(t), u(t + 1e-3));
            // The profile's kink at 10 ms falls on a step boundary, so both are exact.
            let mut tb = t;
            for j in 0..13 {
                let hb = if j < 12 { 7e-5 } else { 1e-3 - 12.0 * 7e-5 };
                b.advance(hb, u(tb), u(tb + hb));
                tb += hb;
            }
            t += 1e-3;
            assert!((a.output() - b.output()).abs() < 1e-9 * a.output().abs().max(1.0));
        }
    }

    #[test]
    fn digital_butterworth_gain_cutoff_slope_delay() {
        let fs = 100_000.0;
        let fc = 100.0;
        let f = DigitalButterworth4::new(fc, fs).unwrap();
        // 1 + a1 + a2 ≈ K² ≈ 1e-5 here, so the DC sum cancels to ~1e-11.
        assert!((f.response(0.0, fs).norm() - 1.0).abs() < 1e-9);
        // Pre-warping puts the half-power point exactly at fc.
        assert!((db(f.response(fc, fs)) - HALF_POWER_DB).abs() < 1e-9);
        let slope = db(f.response(2000.0, fs)) - db(f.response(200.0, fs));
        assert!((slope + 80.0).abs() < 1.0, "slope {slope} dB/decade");
        // Group delay −dφ/dω near DC ≈ 2.6131/ωc (the bilinear warp is negligible at
        // fc/fs = 1e-3).
        let df = 0.01;
        let dphi = f.response(df, fs).arg() - f.response(0.0, fs).arg();
        let tau = -dphi / (2.0 * PI * df);
        let want = 2.6131 / (2.0 * PI * fc);
        assert!((tau - want).abs() < 1e-3 * want, "tau {tau} vs {want}");
    }

    #[test]
    fn digital_step_matches_process_and_response() {
        let fs = 1000.0;
        let mut a = DigitalButterworth4::new(40.0, fs).unwrap();
        let mut b = a;
        let w = 2.0 * PI * 40.0;
        let x: Vec<f64> = (0..4000).map(|k| (w * k as f64 / fs).sin()).collect();
        let mut y = vec![0.0; x.len()];
        b.process(&x, &mut y);
        let mut peak: f64 = 0.0;
        for (k, &xk) in x.iter().enumerate() {
            let yk = a.step(xk);
            assert_eq!(yk, y[k]);
            if k > 2000 {
                peak = peak.max(yk.abs());
            }
        }
        assert!(
            (peak - std::f64::consts::FRAC_1_SQRT_2).abs() < 2e-3,
            "peak {peak}"
        );
    }

    #[test]
    fn digital_rejects_cutoff_at_folding() {
        let e = DigitalButterworth4::new(50.0, 100.0).unwrap_err();
        assert_eq!(e.name, "fc_hz");
        assert!(DigitalButterworth4::new(f64::NAN, 100.0).is_err());
        assert!(AnalogButterworth4::new(0.0, 1e-3).is_err());
    }
}
