//! The report's recommended DAS (§9): a 16-bit converter sampling at 20 kHz,
//! averaged 4:1 into 5 kHz acceleration updates, over ±2 G, with the same sensor.
//!
//! Its anti-alias filter (not specified by the report) is the same 4-pole
//! Butterworth topology at 2 kHz: flat through the sensor's 1 kHz band, −56 dB at the
//! 10 kHz folding frequency; the 4:1 average then nulls 5 and 10 kHz. Gain 2000 V/A
//! puts ±2 G across ±5 V. The converter samples and holds (no integration window).

use super::{Das, DasError, DasErrorKind, DasInfo, Sample};
use crate::dsp::{AveragingDecimator, ParamError, Quantiser, Rounding};
use crate::sensor::Qa2000Params;
use crate::sensor::analog::AnalogParams;
use crate::sensor::frontend::FrontEnd;
use crate::sensor::motion::MotionSource;

pub const RAW_RATE_MAX_HZ: f64 = 20_000.0;
pub const DECIMATION: u32 = 4;
pub const BITS: u32 = 16;

/// The profile's analog chain.
pub fn analog_params() -> AnalogParams {
    AnalogParams {
        gain_v_per_a: 2000.0,
        filter_hz: 2000.0,
        ..AnalogParams::default()
    }
}

pub struct ModernDas {
    fe: Option<FrontEnd>,
    motion: Option<Box<dyn MotionSource>>,
    sensor: Qa2000Params,
    analog: AnalogParams,
    seed: u64,
    quantiser: Quantiser,
    decimator: AveragingDecimator,
    rate_hz: f64,
    index: u64,
    running: bool,
    origin: Option<(std::time::Instant, f64)>,
}

impl ModernDas {
    pub fn new(
        motion: Box<dyn MotionSource>,
        sensor: Qa2000Params,
        analog: AnalogParams,
        seed: u64,
    ) -> Result<Self, ParamError> {
        Ok(Self {
            fe: None,
            motion: Some(motion),
            sensor,
            analog,
            seed,
            quantiser: Quantiser::new(BITS, 10.0, Rounding::Nearest)?,
            decimator: AveragingDecimator::new(DECIMATION)?,
            rate_hz: 0.0,
            index: 0,
            running: false,
            origin: None,
        })
    }

    /// Puts the front end's clock on the motion's: time since `epoch` − `delay_s` at
    /// configuration (for a simulated table running in real time).
    pub fn with_origin(mut self, epoch: std::time::Instant, delay_s: f64) -> Self {
        self.origin = Some((epoch, delay_s));
        self
    }
}

/// Whether the profile can produce `rate_hz` (output rate, at most 20 kHz / 4).
pub fn check_rate(rate_hz: f64) -> Result<(), DasError> {
    let max = RAW_RATE_MAX_HZ / DECIMATION as f64;
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= max) {
        return Err(DasError::new(
            DasErrorKind::InvalidConfiguration,
            format!(
                "rate_hz = {rate_hz}: the modern profile's output rate must be in (0, {max}] Hz (20 kHz raw, 4:1)"
            ),
        ));
    }
    Ok(())
}

impl Das for ModernDas {
    fn check_rate(&self, rate_hz: f64) -> Result<(), DasError> {
        check_rate(rate_hz)
    }

    /// `rate_hz` is the output rate; the converter runs at 4× it, at most 20 kHz.
    fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        check_rate(rate_hz)?;
        let raw = rate_hz * DECIMATION as f64;
        let Some(motion) = self.motion.take() else {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                "the modern DAS can be configured once",
            ));
        };
        let t0 = self
            .origin
            .map_or(0.0, |(e, d)| (e.elapsed().as_secs_f64() - d).max(0.0));
        self.fe = Some(FrontEnd::starting_at(
            motion,
            self.sensor.clone(),
            self.analog.clone(),
            1.0 / raw,
            self.seed,
            t0,
        )?);
        self.rate_hz = rate_hz;
        Ok(rate_hz)
    }

    fn start(&mut self) -> Result<(), DasError> {
        if self.fe.is_none() {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                "start before configure",
            ));
        }
        self.running = true;
        Ok(())
    }

    #[inline]
    fn read(&mut self) -> Result<Sample, DasError> {
        let (Some(fe), true) = (self.fe.as_mut(), self.running) else {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                "read before start",
            ));
        };
        let mut saturated = false;
        loop {
            let a = fe.step();
            let q = self.quantiser.step(a.volts);
            saturated |= q.saturated || a.clipped;
            if let Some(volts) = self.decimator.step(q.value) {
                let index = self.index;
                self.index += 1;
                let vpg = self.analog.volts_per_g();
                return Ok(Sample {
                    index,
                    time_s: (index + 1) as f64 / self.rate_hz,
                    volts,
                    accel_g: volts / vpg + self.analog.gravity_offset_g as f64,
                    saturated,
                });
            }
        }
    }

    fn stop(&mut self) -> Result<(), DasError> {
        self.running = false;
        Ok(())
    }

    /// The profile's converter is assumed to have a 4096-sample FIFO.
    fn buffered_samples(&self) -> u64 {
        4096
    }

    fn info(&self) -> DasInfo {
        DasInfo {
            profile: "modern".into(),
            rate_hz: self.rate_hz,
            requested_rate_hz: self.rate_hz,
            range_g: self.analog.range_g(),
            filter_hz: self.analog.filter_hz,
            gain_v_per_a: self.analog.gain_v_per_a,
            seed: Some(self.seed),
        }
    }
}
