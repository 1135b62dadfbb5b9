//! The DAS counter/timer's rate quantisation (§4.4): a 2 MHz clock divided by a
//! 16-bit load value.

use super::{ParamError, positive_finite};

/// The counter/timer's input clock.
pub const COUNTER_CLOCK_HZ: f64 = 2.0e6;

/// A requested rate after quantisation by the counter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CounterRate {
    pub load: u16,
    pub actual_hz: f64,
}

impl CounterRate {
    /// `load = floor(2e6 / fs)`, `actual = 2e6 / load`; the load must fit 16 bits and
    /// be at least 2 (the two 180°-apart outputs need a divisible period).
    pub fn for_rate(requested_hz: f64) -> Result<Self, ParamError> {
        positive_finite("rate_hz", requested_hz)?;
        let load = (COUNTER_CLOCK_HZ / requested_hz).floor();
        if !(2.0..=65535.0).contains(&load) {
            let lo = COUNTER_CLOCK_HZ / 65535.0;
            let hi = COUNTER_CLOCK_HZ / 2.0;
            return Err(ParamError::new(
                "rate_hz",
                requested_hz,
                format!("the counter can divide 2 MHz to between {lo:.3} Hz and {hi} Hz"),
            ));
        }
        let load = load as u16;
        Ok(Self {
            load,
            actual_hz: COUNTER_CLOCK_HZ / load as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_hundred_hz_is_300_03() {
        // The report's logs: 300 Hz requested → 300.03 Hz. 2e6/300 = 6666.67 → 6666,
        // 2e6/6666 = 300.030003...
        let r = CounterRate::for_rate(300.0).unwrap();
        assert_eq!(r.load, 6666);
        assert!((r.actual_hz - 300.03).abs() < 0.0001);
        let r = CounterRate::for_rate(200.0).unwrap();
        assert_eq!((r.load, r.actual_hz), (10000, 200.0));
    }

    #[test]
    fn limits() {
        assert!(CounterRate::for_rate(30.0).is_err()); // load 66666 > 16 bits
        assert!(CounterRate::for_rate(31.0).is_ok());
        assert!(CounterRate::for_rate(0.0).is_err());
        assert!(CounterRate::for_rate(f64::NAN).is_err());
        assert!(CounterRate::for_rate(2.0e6).is_err());
    }
}
