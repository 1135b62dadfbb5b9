//! N:1 averaging decimator (the report's 20 kHz → 5 kHz recommendation, §9).

use super::ParamError;

#[derive(Debug, Clone)]
pub struct AveragingDecimator {
    factor: u32,
    inv: f64,
    count: u32,
    sum: f64,
}

impl AveragingDecimator {
    pub fn new(factor: u32) -> Result<Self, ParamError> {
        if factor == 0 {
            return Err(ParamError::new(
                "decimation_factor",
                factor,
                "must be at least 1",
            ));
        }
        Ok(Self {
            factor,
            inv: 1.0 / factor as f64,
            count: 0,
            sum: 0.0,
        })
    }

    pub fn factor(&self) -> u32 {
        self.factor
    }

    /// Adds one input; every `factor`-th call returns the mean of the last `factor`.
    #[inline]
    pub fn step(&mut self, x: f64) -> Option<f64> {
        self.sum += x;
        self.count += 1;
        if self.count == self.factor {
            let mean = self.sum * self.inv;
            self.sum = 0.0;
            self.count = 0;
            Some(mean)
        } else {
            None
        }
    }

    /// Decimates a block into `output` (at least `input.len() / factor` long, plus
    /// one if a partial group is pending); returns how many outputs were written.
    pub fn process(&mut self, input: &[f64], output: &mut [f64]) -> usize {
        let mut n = 0;
        for &x in input {
            if let Some(y) = self.step(x) {
                output[n] = y;
                n += 1;
            }
        }
        n
    }

    pub fn reset(&mut self) {
        self.count = 0;
        self.sum = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_groups_of_four() {
        let mut d = AveragingDecimator::new(4).unwrap();
        let x = [1.0, 2.0, 3.0, 4.0, 10.0, 10.0, 10.0, 14.0, 7.0];
        let mut y = [0.0; 3];
        assert_eq!(d.process(&x, &mut y), 2);
        assert_eq!(&y[..2], &[2.5, 11.0]);
        // The trailing 7.0 is pending: three more complete the group.
        assert_eq!(d.step(1.0), None);
        assert_eq!(d.step(1.0), None);
        assert_eq!(d.step(3.0), Some(3.0));
        assert!(AveragingDecimator::new(0).is_err());
    }

    #[test]
    fn rejects_a_line_at_the_output_rate() {
        // A sinusoid at the output sampling rate (20 kHz → 5 kHz, so 5 kHz) averages to
        // zero over each group of four: Σ sin(2π·k/4 + φ) over k = 0..3 = 0.
        let mut d = AveragingDecimator::new(4).unwrap();
        for k in 0..400 {
            let x = (2.0 * std::f64::consts::PI * 5000.0 * k as f64 / 20_000.0 + 0.3).sin();
            if let Some(y) = d.step(x) {
                assert!(y.abs() < 1e-12);
            }
        }
    }
}
