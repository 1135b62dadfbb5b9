//! Uniform quantiser: bits over a full-scale span, truncation toward zero (Appendix
//! B's `Resolution*DInt(x/Resolution)`) or rounding, with a saturation flag.

use super::{ParamError, positive_finite};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rounding {
    /// Fortran `DInt`: drop the fraction.
    TowardZero,
    /// Round half away from zero.
    Nearest,
}

/// A quantised value and whether it hit the end of the code range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantised {
    pub code: i64,
    pub value: f64,
    pub saturated: bool,
}

/// `2^bits` codes of `span / 2^bits` each, from `−2^(bits−1)` to `2^(bits−1) − 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantiser {
    bits: u32,
    resolution: f64,
    min_code: f64,
    max_code: f64,
    rounding: Rounding,
}

impl Quantiser {
    /// `bits` in 1..=64; `span` is the full-scale range (Appendix B: 386.4 in/s²).
    pub fn new(bits: u32, span: f64, rounding: Rounding) -> Result<Self, ParamError> {
        if !(1..=64).contains(&bits) {
            return Err(ParamError::new("bits", bits, "must be in 1..=64"));
        }
        positive_finite("span", span)?;
        let levels = 2f64.powi(bits as i32);
        let half = levels / 2.0;
        Ok(Self {
            bits,
            resolution: span / levels,
            min_code: -half,
            max_code: half - 1.0,
            rounding,
        })
    }

    pub fn bits(&self) -> u32 {
        self.bits
    }

    /// The size of one code (the LSB).
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    #[inline]
    pub fn step(&self, x: f64) -> Quantised {
        let r = x / self.resolution;
        let c = match self.rounding {
            Rounding::TowardZero => r.trunc(),
            Rounding::Nearest => r.round(),
        };
        // NaN input saturates to zero code rather than propagating.
        let (c, saturated) = if c.is_nan() {
            (0.0, true)
        } else if c > self.max_code {
            (self.max_code, true)
        } else if c < self.min_code {
            (self.min_code, true)
        } else {
            (c, false)
        };
        Quantised {
            code: c as i64,
            value: c * self.resolution,
            saturated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncates_toward_zero_like_dint() {
        // 4 bits over 16 → resolution 1, codes −8..=7.
        let q = Quantiser::new(4, 16.0, Rounding::TowardZero).unwrap();
        assert_eq!(q.resolution(), 1.0);
        for (x, want) in [
            (2.7, 2.0),
            (-2.7, -2.0),
            (0.999, 0.0),
            (-0.999, 0.0),
            (7.5, 7.0),
        ] {
            let r = q.step(x);
            assert_eq!(r.value, want, "x = {x}");
            assert!(!r.saturated);
        }
        let s = q.step(9.0);
        assert_eq!((s.value, s.code, s.saturated), (7.0, 7, true));
        let s = q.step(-9.0);
        assert_eq!((s.value, s.saturated), (-8.0, true));
        assert!(q.step(f64::NAN).saturated);
    }

    #[test]
    fn rounding_mode() {
        let q = Quantiser::new(4, 16.0, Rounding::Nearest).unwrap();
        assert_eq!(q.step(2.7).value, 3.0);
        assert_eq!(q.step(-2.5).value, -3.0);
    }

    #[test]
    fn appendix_b_resolution() {
        // Range/2^bits with Range = 386.4 in/s²: 16 bits → 0.005896 in/s².
        let q = Quantiser::new(16, 386.4, Rounding::TowardZero).unwrap();
        assert!((q.resolution() - 386.4 / 65536.0).abs() < 1e-18);
        assert!(Quantiser::new(64, 386.4, Rounding::TowardZero).is_ok());
        assert_eq!(
            Quantiser::new(0, 1.0, Rounding::Nearest).unwrap_err().name,
            "bits"
        );
        assert_eq!(
            Quantiser::new(65, 1.0, Rounding::Nearest).unwrap_err().name,
            "bits"
        );
        assert_eq!(
            Quantiser::new(8, -1.0, Rounding::Nearest).unwrap_err().name,
            "span"
        );
    }
}
