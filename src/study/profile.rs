//! The jerk-limited move of Appendix B: acceleration as a sum of ramps, with exact
//! velocity and position.
//!
//! The listing's profile is twelve ramps `c·Slope·(t − t_k)·Step(t_k)` with
//! breakpoints at `Td + {0, 2, 2+½, 5+½, 5+1½, 6+1½, …, 12+1½}` (in units of T1, with
//! T2 terms as shown in `ramps`). As OCR'd, the ramp at `Td + 9·T1 + 1.5·T2` carries a
//! minus sign: then the coefficients sum to −4 (acceleration would ramp off forever)
//! and velocity never returns to zero. With `+2` the jerk alternates ±Slope over the
//! last six T1 intervals, the acceleration is three negative triangles of height
//! Accel_Amp, and velocity returns exactly to zero — so that is the sign this
//! module uses (checked in the tests below).
//!
//! T2 from the distance: integrating the corrected profile gives, exactly,
//! `D = A·(¾·T2² + 7½·T1·T2 + 24·T1²)` with A = Accel_Amp and T1 = A/Slope. The
//! listing's quadratic (`A(1 + A/2S)·T2² + 5A²/(2S)·T2 + 2A³/S²`) mixes units and, for
//! the default 5 in, gives T2 = 0.38293 s and a move of 5.168 in; this module solves
//! the exact quadratic so the move covers the distance asked for.

use crate::dsp::ParamError;

/// Appendix B's defaults.
pub const SLOPE_IN_S3: f64 = 1600.0;
pub const ACCEL_AMP_IN_S2: f64 = 30.0;
pub const START_DELAY_S: f64 = 0.1;
pub const DISTANCE_IN: f64 = 5.0;
/// The run continues this long after the last breakpoint.
pub const TAIL_S: f64 = 0.1;

/// Ramp coefficients (units of Slope) and breakpoint offsets `(n1, n2)` meaning
/// `Td + n1·T1 + n2·T2`, after the sign fix described above.
const RAMPS: [(f64, f64, f64); 12] = [
    (1.0, 0.0, 0.0),
    (-1.0, 2.0, 0.0),
    (-1.0, 2.0, 0.5),
    (1.0, 5.0, 0.5),
    (1.0, 5.0, 1.5),
    (-2.0, 6.0, 1.5),
    (2.0, 7.0, 1.5),
    (-2.0, 8.0, 1.5),
    (2.0, 9.0, 1.5), // OCR: "−"; see the module docs.
    (-2.0, 10.0, 1.5),
    (2.0, 11.0, 1.5),
    (-1.0, 12.0, 1.5),
];

/// One jerk-limited move.
#[derive(Debug, Clone, PartialEq)]
pub struct JerkMove {
    pub slope_in_s3: f64,
    pub accel_amp_in_s2: f64,
    pub start_delay_s: f64,
    pub t1_s: f64,
    pub t2_s: f64,
    /// `(coefficient × slope, breakpoint time)`, in time order.
    ramps: [(f64, f64); 12],
}

impl JerkMove {
    /// The default profile scaled in T2 to cover `distance_in`.
    pub fn for_distance(distance_in: f64) -> Result<Self, ParamError> {
        Self::new(SLOPE_IN_S3, ACCEL_AMP_IN_S2, START_DELAY_S, distance_in)
    }

    pub fn new(
        slope_in_s3: f64,
        accel_amp_in_s2: f64,
        start_delay_s: f64,
        distance_in: f64,
    ) -> Result<Self, ParamError> {
        crate::dsp::positive_finite("slope_in_s3", slope_in_s3)?;
        crate::dsp::positive_finite("accel_amp_in_s2", accel_amp_in_s2)?;
        if !(start_delay_s.is_finite() && start_delay_s >= 0.0) {
            return Err(ParamError::new(
                "start_delay_s",
                start_delay_s,
                "must be finite and >= 0",
            ));
        }
        let a = accel_amp_in_s2;
        let t1 = a / slope_in_s3;
        let min_distance = 24.0 * a * t1 * t1;
        if !(distance_in.is_finite() && distance_in > min_distance) {
            return Err(ParamError::new(
                "distance_in",
                distance_in,
                format!(
                    "must exceed {min_distance:.4} in, the move with no constant-acceleration phase"
                ),
            ));
        }
        // ¾·T2² + 7½·T1·T2 + (24·T1² − D/A) = 0, positive root.
        let (qa, qb, qc) = (0.75, 7.5 * t1, 24.0 * t1 * t1 - distance_in / a);
        let t2 = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
        let ramps = RAMPS.map(|(c, n1, n2)| (c * slope_in_s3, start_delay_s + n1 * t1 + n2 * t2));
        Ok(Self {
            slope_in_s3,
            accel_amp_in_s2,
            start_delay_s,
            t1_s: t1,
            t2_s: t2,
            ramps,
        })
    }

    /// The times at which the jerk changes.
    pub fn breakpoints(&self) -> impl Iterator<Item = f64> + '_ {
        self.ramps.iter().map(|r| r.1)
    }

    /// When the acceleration is back to zero for good.
    pub fn motion_end_s(&self) -> f64 {
        self.ramps[11].1
    }

    /// Appendix B's run length: `Td + 12·T1 + 1.5·T2 + 0.1 s`.
    pub fn run_end_s(&self) -> f64 {
        self.motion_end_s() + TAIL_S
    }

    fn sum_powers(&self, t: f64, power: i32, divisor: f64) -> f64 {
        self.ramps
            .iter()
            .filter(|(_, tk)| t > *tk)
            .map(|(c, tk)| c * (t - tk).powi(power) / divisor)
            .sum()
    }

    /// True acceleration (in/s²).
    pub fn accel(&self, t: f64) -> f64 {
        self.sum_powers(t, 1, 1.0)
    }

    /// True velocity (in/s), the exact integral.
    pub fn velocity(&self, t: f64) -> f64 {
        self.sum_powers(t, 2, 2.0)
    }

    /// True position (in), the exact double integral.
    pub fn position(&self, t: f64) -> f64 {
        self.sum_powers(t, 3, 6.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Composite Simpson integration of `f` over [a, b] — an independent integrator.
    fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for i in 1..n {
            s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0
    }

    #[test]
    fn velocity_returns_to_zero_and_distance_is_as_asked() {
        let m = JerkMove::for_distance(5.0).unwrap();
        let end = m.run_end_s();
        // Integrate the acceleration numerically (piecewise-linear: Simpson with a fine
        // grid is accurate to ~1e-9 here), independently of the closed forms.
        let n = 200_000;
        let v_end = simpson(|t| m.accel(t), 0.0, end, n);
        assert!(v_end.abs() < 1e-6, "velocity at end {v_end}");
        let p_end = simpson(|t| m.velocity(t), 0.0, end, n);
        assert!((p_end - 5.0).abs() < 1e-6, "distance {p_end}");
        assert!((m.position(end) - 5.0).abs() < 1e-12);
        assert!(m.velocity(end).abs() < 1e-12);
        assert!(m.accel(end).abs() < 1e-9);
    }

    #[test]
    fn profile_shape() {
        let m = JerkMove::for_distance(5.0).unwrap();
        // T1 = 30/1600 s; peak acceleration 2·A during the first plateau; −A plateau.
        assert_eq!(m.t1_s, 30.0 / 1600.0);
        let plateau = m.start_delay_s + 2.0 * m.t1_s + 0.25 * m.t2_s;
        assert!((m.accel(plateau) - 60.0).abs() < 1e-9);
        let neg = m.start_delay_s + 5.0 * m.t1_s + m.t2_s;
        assert!((m.accel(neg) + 30.0).abs() < 1e-9);
        assert_eq!(m.accel(0.05), 0.0);
    }

    #[test]
    fn the_ocr_sign_does_not_bring_velocity_to_zero() {
        // The reason for the fix: with the OCR'd minus sign on the ninth ramp the
        // velocity at the end of the run is far from zero.
        let m = JerkMove::for_distance(5.0).unwrap();
        let end = m.run_end_s();
        let v_ocr: f64 = m
            .ramps
            .iter()
            .enumerate()
            .map(|(i, (c, tk))| if i == 8 { -c } else { *c } * (end - tk).powi(2) / 2.0)
            .sum();
        assert!(v_ocr.abs() > 10.0, "OCR profile's end velocity {v_ocr}");
    }

    #[test]
    fn rejects_impossible_distance() {
        assert_eq!(JerkMove::for_distance(0.1).unwrap_err().name, "distance_in");
        assert!(JerkMove::for_distance(f64::NAN).is_err());
    }
}
