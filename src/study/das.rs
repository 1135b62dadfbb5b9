//! §5.1 and Appendix B: how filter bandwidth, sampling rate and resolution affect
//! the position error of a DAS that samples a jerk-limited move.
//!
//! One run: the true acceleration (the jerk-limited move) drives the continuous
//! 4-pole Butterworth, advanced exactly from breakpoint to breakpoint and sample to
//! sample; at each sample time k/fs (k = 1, 2, … as the listing schedules them) the
//! filter output is quantised to Range/2^bits (Range = 386.4 in/s², truncating
//! toward zero) and integrated twice by the trapezoidal rule; the error is the exact
//! true position minus the estimate (the listing's `PE = Real_Posi − Position`),
//! taken at the sample instants. The run ends at Td + 12·T1 + 1.5·T2 + 0.1 s.

use super::profile::JerkMove;
use crate::dsp::{AnalogButterworth4, DoubleIntegrator, Method, ParamError, Quantiser, Rounding};

/// Appendix B's quantiser span, in/s² (1 G).
pub const RANGE_IN_S2: f64 = 386.4;

/// Table 8 defaults.
pub const DEFAULT_FC_HZ: f64 = 1000.0;
pub const DEFAULT_FS_HZ: f64 = 4000.0;
pub const DEFAULT_BITS: u32 = 32;

/// One DAS configuration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DasPoint {
    pub fs_hz: f64,
    pub fc_hz: f64,
    pub bits: u32,
    pub distance_in: f64,
}

impl Default for DasPoint {
    fn default() -> Self {
        Self {
            fs_hz: DEFAULT_FS_HZ,
            fc_hz: DEFAULT_FC_HZ,
            bits: DEFAULT_BITS,
            distance_in: super::profile::DISTANCE_IN,
        }
    }
}

/// Which parameter a sweep varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sweep {
    /// Filter bandwidth at the given fs and bits (Figs. 34, 37).
    Bandwidth,
    /// Sampling rate with fc = fs/4 (Figs. 35, 38).
    Rate,
    /// Resolution at the given fs and fc (Figs. 36, 39).
    Bits,
}

impl Sweep {
    pub fn name(self) -> &'static str {
        match self {
            Sweep::Bandwidth => "bandwidth",
            Sweep::Rate => "rate",
            Sweep::Bits => "bits",
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DasRow {
    /// The sweep this row belongs to, or `point` for a single run.
    pub sweep: &'static str,
    pub fs_hz: f64,
    pub fc_hz: f64,
    pub bits: u32,
    pub distance_in: f64,
    pub samples: u64,
    pub final_error_in: f64,
    pub max_error_in: f64,
}

/// Checks a point; the error names the offending field.
pub fn validate(p: &DasPoint) -> Result<(), ParamError> {
    crate::dsp::positive_finite("fs_hz", p.fs_hz)?;
    crate::dsp::positive_finite("fc_hz", p.fc_hz)?;
    if p.fc_hz >= p.fs_hz / 2.0 {
        return Err(ParamError::new(
            "fc_hz",
            p.fc_hz,
            format!(
                "must be below the folding frequency fs/2 = {} Hz",
                p.fs_hz / 2.0
            ),
        ));
    }
    if p.fs_hz > 1.0e7 {
        return Err(ParamError::new("fs_hz", p.fs_hz, "must be at most 10 MHz"));
    }
    Ok(())
}

/// Runs one configuration.
pub fn simulate(p: &DasPoint, sweep: &'static str) -> Result<DasRow, ParamError> {
    validate(p)?;
    let profile = JerkMove::for_distance(p.distance_in)?;
    let quantiser = Quantiser::new(p.bits, RANGE_IN_S2, Rounding::TowardZero)?;
    let dt = 1.0 / p.fs_hz;
    let mut filter = AnalogButterworth4::new(p.fc_hz, dt)?;
    let mut integ = DoubleIntegrator::new(Method::Trapezoidal, dt);
    let breakpoints: Vec<f64> = profile.breakpoints().collect();
    let mut next_bp = 0;
    let end = profile.run_end_s();
    let (mut t_prev, mut max_err, mut final_err) = (0.0_f64, 0.0_f64, 0.0);
    let mut k: u64 = 1;
    loop {
        let t = k as f64 * dt;
        if t > end {
            break;
        }
        // Split the step at every breakpoint inside it so the input is linear on
        // each piece and the filter's update is exact.
        let mut t0 = t_prev;
        while next_bp < breakpoints.len() && breakpoints[next_bp] < t {
            let tb = breakpoints[next_bp].max(t0);
            filter.advance(tb - t0, profile.accel(t0), profile.accel(tb));
            t0 = tb;
            next_bp += 1;
        }
        let h = if t0 == t_prev { dt } else { t - t0 };
        filter.advance(h, profile.accel(t0), profile.accel(t));
        let sample = quantiser.step(filter.output()).value;
        let est = integ.step(sample).position;
        let err = profile.position(t) - est;
        max_err = max_err.max(err.abs());
        final_err = err;
        t_prev = t;
        k += 1;
    }
    Ok(DasRow {
        sweep,
        fs_hz: p.fs_hz,
        fc_hz: p.fc_hz,
        bits: p.bits,
        distance_in: p.distance_in,
        samples: k - 1,
        final_error_in: final_err,
        max_error_in: max_err,
    })
}

/// Bandwidths swept (Hz). The figures' axes are not legible in the report's text;
/// these span its range of interest (40 Hz hardware up to the 1 kHz default), kept
/// below the folding frequency of the chosen fs.
pub const BANDWIDTHS_HZ: [f64; 12] = [
    40.0, 80.0, 100.0, 200.0, 300.0, 400.0, 500.0, 750.0, 1000.0, 1250.0, 1500.0, 1900.0,
];
/// Sampling rates swept (Hz), with fc = fs/4: from the AD1170 pair's reach to 20 kHz.
pub const RATES_HZ: [f64; 13] = [
    100.0, 200.0, 300.0, 500.0, 1000.0, 1500.0, 2000.0, 3000.0, 4000.0, 6000.0, 8000.0, 12000.0,
    20000.0,
];
/// Resolutions swept (bits).
pub const BITS: [u32; 15] = [8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 20, 22, 24, 32];

/// Runs a sweep around `base` (the swept parameter of `base` is ignored; in the rate
/// sweep fc is fs/4 as in the report).
pub fn sweep(kind: Sweep, base: &DasPoint) -> Result<Vec<DasRow>, ParamError> {
    let points: Vec<DasPoint> = match kind {
        Sweep::Bandwidth => BANDWIDTHS_HZ
            .iter()
            .filter(|&&fc| fc < base.fs_hz / 2.0)
            .map(|&fc_hz| DasPoint { fc_hz, ..*base })
            .collect(),
        Sweep::Rate => RATES_HZ
            .iter()
            .map(|&fs_hz| DasPoint {
                fs_hz,
                fc_hz: fs_hz / 4.0,
                ..*base
            })
            .collect(),
        Sweep::Bits => BITS
            .iter()
            .map(|&bits| DasPoint { bits, ..*base })
            .collect(),
    };
    points.iter().map(|p| simulate(p, kind.name())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ideal_das_has_tiny_final_error() {
        // At 32 bits the only errors are the filter's delay and the trapezoid's: the
        // move starts and ends at rest, so they cancel (§5.1, Fig. 33).
        let r = simulate(&DasPoint::default(), "point").unwrap();
        assert!(r.final_error_in.abs() < 1e-3, "{r:?}");
        // The maximum error is the filter's delay times the peak velocity, at most:
        // τ = 2.6131/ωc at fc = 1 kHz is 0.416 ms; peak speed is below 14 in/s → ≲ 6 mil.
        let tau = 2.6131 / (2.0 * std::f64::consts::PI * 1000.0);
        assert!(
            r.max_error_in > 0.5 * tau * 10.0 && r.max_error_in < tau * 14.0,
            "{r:?}"
        );
    }

    #[test]
    fn sample_count_matches_run_length() {
        let p = DasPoint {
            fs_hz: 1000.0,
            fc_hz: 250.0,
            ..DasPoint::default()
        };
        let r = simulate(&p, "point").unwrap();
        let end = JerkMove::for_distance(5.0).unwrap().run_end_s();
        assert_eq!(r.samples, (end * 1000.0).floor() as u64);
    }

    #[test]
    fn coarse_resolution_hurts() {
        let fine = simulate(
            &DasPoint {
                bits: 20,
                ..DasPoint::default()
            },
            "bits",
        )
        .unwrap();
        let coarse = simulate(
            &DasPoint {
                bits: 8,
                ..DasPoint::default()
            },
            "bits",
        )
        .unwrap();
        assert!(coarse.final_error_in.abs() > 10.0 * fine.final_error_in.abs());
    }

    #[test]
    fn rejects_bandwidth_at_folding() {
        let p = DasPoint {
            fc_hz: 2000.0,
            ..DasPoint::default()
        };
        assert_eq!(simulate(&p, "point").unwrap_err().name, "fc_hz");
    }
}
