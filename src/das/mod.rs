//! Data acquisition: the blocking [`Das`] trait the sampling thread reads, and its
//! implementations — the AD1170 pair at register level (over `/dev/port` or the
//! emulated card, which is the simulated DAS), the modern 16-bit 20 kHz profile, and
//! replay of a recording — plus the recording formats.
//!
//! Architecture invariant: `Das::read` on the simulated and replayed sources never
//! allocates; errors on the read path are small `Copy` values.

pub mod ad1170;
pub mod floor;
pub mod modern;
pub mod port;
pub mod record;
pub mod replay;
pub mod trigger_clock;

/// Which DAS a lab simulates: the report's AD1170 pair or the modern 16-bit profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DasProfile {
    Ad1170,
    Modern,
}

use std::fmt;

/// One sample from a DAS.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Consecutive from 0 at start; a gap means samples were lost.
    pub index: u64,
    /// Sample-clock time since start (index / actual rate).
    pub time_s: f64,
    /// Converter input.
    pub volts: f64,
    /// Acceleration, from the volts with the nominal analog gain.
    pub accel_g: f64,
    /// The converter or the analog chain saturated.
    pub saturated: bool,
}

/// What went wrong, as a small `Copy` kind (embedded-hal style).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum DasErrorKind {
    /// The reader fell behind and data were overwritten.
    Overrun,
    /// A value beyond the converter's range.
    Saturated,
    /// The hardware did not answer in time.
    Timeout,
    /// The source is gone: device closed, file unreadable.
    Disconnected,
    /// A recording was read to its end: every sample it holds was delivered. Not a
    /// failure of anything; the sampling loop that reads it stops there.
    EndOfRecording,
    /// A rate, range, gain or filter the DAS cannot do.
    InvalidConfiguration,
    /// A recording that cannot be parsed.
    Corrupt,
}

/// A [`Das::read_batch`] that an error ended early: the samples read before it (the
/// batch's first `read`) and the error.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchEnded {
    pub read: usize,
    pub error: DasError,
}

/// A DAS error: its kind and what to tell the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct DasError {
    pub kind: DasErrorKind,
    pub message: String,
}

impl DasError {
    pub fn new(kind: DasErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
    pub fn kind(&self) -> DasErrorKind {
        self.kind
    }
}

impl fmt::Display for DasError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for DasError {}

impl From<crate::dsp::ParamError> for DasError {
    fn from(e: crate::dsp::ParamError) -> Self {
        DasError::new(DasErrorKind::InvalidConfiguration, e.to_string())
    }
}

/// What a DAS is set up as, for recordings and status.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DasInfo {
    /// `ad1170`, `modern`, `replay`.
    pub profile: String,
    /// Actual sampling rate (after counter quantisation).
    pub rate_hz: f64,
    pub requested_rate_hz: f64,
    /// Full-scale acceleration across ±5 V.
    pub range_g: f64,
    pub filter_hz: f64,
    pub gain_v_per_a: f64,
    pub seed: Option<u64>,
}

/// A data acquisition system, read by the sampling thread. Blocking.
pub trait Das: Send {
    /// Sets the rate; returns the rate the hardware will actually run at.
    fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError>;

    /// Whether `configure(rate_hz)` would succeed, without touching the hardware.
    fn check_rate(&self, rate_hz: f64) -> Result<(), DasError> {
        let _ = rate_hz;
        Ok(())
    }

    /// Starts conversions.
    fn start(&mut self) -> Result<(), DasError>;

    /// The next sample, waiting for it if need be.
    fn read(&mut self) -> Result<Sample, DasError>;

    /// Fills `out` with the next samples: all of them, or — an error ending the batch
    /// early — the samples read before it (`out[..read]`) with that error, never
    /// dropped ([`BatchEnded`]).
    fn read_batch(&mut self, out: &mut [Sample]) -> Result<usize, BatchEnded> {
        for (read, slot) in out.iter_mut().enumerate() {
            match self.read() {
                Ok(s) => *slot = s,
                Err(error) => return Err(BatchEnded { read, error }),
            }
        }
        Ok(out.len())
    }

    /// Stops conversions.
    fn stop(&mut self) -> Result<(), DasError>;

    fn info(&self) -> DasInfo;

    /// How many samples the source holds before a slow reader loses data: the
    /// AD1170 pair holds one result per converter, a FIFO holds more, a recording
    /// never loses any.
    fn buffered_samples(&self) -> u64 {
        u64::MAX
    }

    /// For a source holding one result per converter (`buffered_samples() == 2`): how
    /// long after a sample is ready it can still be read before the next conversion
    /// clears it.
    fn read_window_s(&self) -> f64 {
        f64::INFINITY
    }

    /// Accounts for `n` samples the reader was too late for: they are gone, and the
    /// next read returns the one after them. By default they are read and dropped.
    fn skip(&mut self, n: u64) -> Result<(), DasError> {
        for _ in 0..n {
            self.read()?;
        }
        Ok(())
    }

    /// For a DAS whose results come on its own clock (the AD1170 pair's 2 MHz
    /// counter): the counter latched now. A reader that schedules its wake-ups from
    /// this follows the card's crystal rather than the host's clock, so it neither
    /// wakes before a result (and waits in the read) nor drifts out of the read
    /// window. `None`: nothing to lock to (a FIFO, a recording). The reader takes the
    /// host's time around the call: the latch happens between.
    fn trigger_phase(&mut self) -> Result<Option<TriggerPhase>, DasError> {
        Ok(None)
    }

    /// ADC calibration (two phases, §6.1), where the DAS has one.
    fn calibrate_adc(
        &mut self,
        phase: AdcPhase,
        input_v: Option<f64>,
        save: bool,
    ) -> Result<AdcReadback, DasError> {
        let _ = (phase, input_v, save);
        Err(DasError::new(
            DasErrorKind::InvalidConfiguration,
            format!("the {} DAS has no ADC calibration", self.info().profile),
        ))
    }
}

/// Where the converters' counter stands (`Das::trigger_phase`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerPhase {
    /// Time since the last trigger (either converter's), by the latched count.
    pub since_trigger_s: f64,
    /// The triggers' period by the nominal counter clock (1/fs); the card's own
    /// clock may differ by its crystal's error, which the latch reveals.
    pub period_s: f64,
    /// How long after its trigger a result is ready (T(int) + the computation).
    pub ready_after_trigger_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdcPhase {
    /// The +5 V reference is on the input: run ECAL (and SCAL).
    ReferenceApplied,
    /// About 2 V is on the input: read it back.
    Readback,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AdcReadback {
    pub reading_a_v: f64,
    pub reading_b_v: f64,
    pub nv_writes: u32,
}

impl<D: Das + ?Sized> Das for Box<D> {
    fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        (**self).configure(rate_hz)
    }
    fn check_rate(&self, rate_hz: f64) -> Result<(), DasError> {
        (**self).check_rate(rate_hz)
    }
    fn start(&mut self) -> Result<(), DasError> {
        (**self).start()
    }
    fn read(&mut self) -> Result<Sample, DasError> {
        (**self).read()
    }
    fn read_batch(&mut self, out: &mut [Sample]) -> Result<usize, BatchEnded> {
        (**self).read_batch(out)
    }
    fn stop(&mut self) -> Result<(), DasError> {
        (**self).stop()
    }
    fn info(&self) -> DasInfo {
        (**self).info()
    }
    fn buffered_samples(&self) -> u64 {
        (**self).buffered_samples()
    }
    fn skip(&mut self, n: u64) -> Result<(), DasError> {
        (**self).skip(n)
    }
    fn read_window_s(&self) -> f64 {
        (**self).read_window_s()
    }
    fn trigger_phase(&mut self) -> Result<Option<TriggerPhase>, DasError> {
        (**self).trigger_phase()
    }
    fn calibrate_adc(
        &mut self,
        phase: AdcPhase,
        input_v: Option<f64>,
        save: bool,
    ) -> Result<AdcReadback, DasError> {
        (**self).calibrate_adc(phase, input_v, save)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Samples 0, 1, 2, then a timeout, then samples again (a DAS whose next read
    /// after an error succeeds: a dropped error would not come back by itself).
    struct FailsOnce {
        reads: u64,
    }

    impl Das for FailsOnce {
        fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError> {
            Ok(rate_hz)
        }
        fn start(&mut self) -> Result<(), DasError> {
            Ok(())
        }
        fn read(&mut self) -> Result<Sample, DasError> {
            let k = self.reads;
            self.reads += 1;
            if k == 3 {
                return Err(DasError::new(DasErrorKind::Timeout, "no DATA RDY"));
            }
            Ok(Sample {
                index: k,
                time_s: k as f64,
                volts: 0.0,
                accel_g: 0.0,
                saturated: false,
            })
        }
        fn stop(&mut self) -> Result<(), DasError> {
            Ok(())
        }
        fn info(&self) -> DasInfo {
            DasInfo {
                profile: "fails-once".into(),
                rate_hz: 1.0,
                requested_rate_hz: 1.0,
                range_g: 1.0,
                filter_hz: 0.0,
                gain_v_per_a: 0.0,
                seed: None,
            }
        }
    }

    #[test]
    fn an_error_that_ends_a_batch_early_comes_with_the_samples_before_it() {
        let mut das = FailsOnce { reads: 0 };
        let mut out = [Sample::default(); 5];
        // Reads 0, 1, 2 fill the batch, read 3 fails: three samples and the timeout.
        let e = das.read_batch(&mut out).unwrap_err();
        assert_eq!(e.read, 3);
        assert_eq!(e.error.kind, DasErrorKind::Timeout);
        assert_eq!(
            out[..3].iter().map(|s| s.index).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        // The next batch goes on after the failed read: 4, 5 (through the Box too).
        let mut boxed: Box<dyn Das> = Box::new(das);
        assert_eq!(boxed.read_batch(&mut out[..2]), Ok(2));
        assert_eq!((out[0].index, out[1].index), (4, 5));
        // An error on the first read is a batch of none.
        let mut first = FailsOnce { reads: 3 };
        assert_eq!(first.read_batch(&mut out).unwrap_err().read, 0);
    }
}
