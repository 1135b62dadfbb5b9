//! The register-level AD1170 driver, generic over [`PortIo`]: the same code drives
//! `/dev/port` on the lab machine and the emulated card everywhere else.
//!
//! Set-up follows the listing's `setup_ADC_defaults` (RST, SDC 300 ms, SDF 0x0F for
//! 22-bit offset binary, CALDI, NULDI, SCAL, on both converters), then the counter
//! (`load = floor(2 MHz / fs)`) and the integration time. The listing's
//! `setup_ADC_int_time` is on a page missing from the report. Each converter has
//! 2/fs per conversion, which must hold T(int) + 3 ms; its DATA RDY drops at its next
//! trigger, so what is left over is the window in which the reader must fetch the
//! result. This driver leaves a 1 ms window where T(int) can still be ≥ 1 ms, else a
//! 50 µs guard, and gives T(int) the rest, rounded down to the EIS quantum (loaded
//! with EIS, selected with SDI 7): 2.65 ms at 300 Hz. The top rate is
//! 2/(1 ms + 3.05 ms) ≈ 493.8 Hz (the menu stops at 490 Hz).
//!
//! Samples are read A, B, A, … by polling DATA RDY, high byte first as the listing
//! does; every poll loop is bounded (`max_polls`) and ends in a timeout error.

use super::*;
use crate::das::port::{PortError, PortIo};
use crate::das::{
    AdcPhase, AdcReadback, Das, DasError, DasErrorKind, DasInfo, Sample, TriggerPhase,
};
use crate::dsp::CounterRate;

/// Time a conversion slot keeps free beyond T(int) + 3 ms, at the least.
pub const GUARD_S: f64 = 50e-6;
/// How long a result should stay readable where the rate allows: DATA RDY drops at
/// the converter's next trigger, so a reader that wakes later than this loses it.
pub const READ_WINDOW_S: f64 = 1e-3;

#[derive(Debug, Clone, PartialEq)]
pub struct Ad1170Config {
    /// SDF code (0x0F: 22-bit offset binary, as the listing).
    pub format: u8,
    /// SDC code for the calibration period (6: 300 ms, as the listing).
    pub tcal_code: u8,
    /// Polls before a wait gives up.
    pub max_polls: u64,
    /// For volts → G: the analog chain's nominal volts per G and jumper offset.
    pub volts_per_g: f64,
    pub gravity_offset_g: f64,
    /// Recorded in `DasInfo`.
    pub filter_hz: f64,
    pub gain_v_per_a: f64,
    pub seed: Option<u64>,
}

impl Default for Ad1170Config {
    fn default() -> Self {
        Self {
            format: FORMAT_22_OFFSET,
            tcal_code: 6,
            max_polls: 50_000_000,
            volts_per_g: 5.0,
            gravity_offset_g: 0.0,
            filter_hz: 40.0,
            gain_v_per_a: 4000.0,
            seed: None,
        }
    }
}

/// Which converter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Converter {
    A = 0,
    B = 1,
}

impl Converter {
    fn base(self) -> u16 {
        self as u16 * reg::B_OFFSET
    }
    fn name(self) -> &'static str {
        match self {
            Converter::A => "A",
            Converter::B => "B",
        }
    }
}

const BOTH: [Converter; 2] = [Converter::A, Converter::B];

fn port_err(e: PortError) -> DasError {
    let kind = match e {
        PortError::Permission(_) => DasErrorKind::Disconnected,
        _ => DasErrorKind::Disconnected,
    };
    DasError::new(kind, e.to_string())
}

/// The integration time and EIS value for a sampling rate, or why it cannot be kept up.
pub fn integration_for_rate(actual_hz: f64) -> Result<(f64, u16), DasError> {
    let slot = 2.0 / actual_hz;
    let max_rate = 2.0 / (TINT_MIN_S + COMPUTE_S + GUARD_S);
    // Leave the reader a 1 ms window where T(int) can still be ≥ 1 ms; else the guard.
    let quantised = |t: f64| (t.min(TINT_MAX_S) / EIS_QUANTUM_S).floor() * EIS_QUANTUM_S;
    let with_window = slot - COMPUTE_S - READ_WINDOW_S;
    let tmax = if quantised(with_window) >= TINT_MIN_S {
        with_window
    } else {
        slot - COMPUTE_S - GUARD_S
    }
    .min(TINT_MAX_S);
    let quanta = (tmax / EIS_QUANTUM_S).floor();
    let tint = quanta * EIS_QUANTUM_S;
    if tint < TINT_MIN_S {
        return Err(DasError::new(
            DasErrorKind::InvalidConfiguration,
            format!(
                "rate_hz = {actual_hz:.3}: the AD1170 pair cannot keep up — each converter needs \
                 T(int) ≥ 1 ms + 3 ms + 50 µs per 2/fs, so at most {max_rate:.1} Hz"
            ),
        ));
    }
    Ok((tint, (65536.0 - quanta) as u16))
}

/// Whether the pair can sample at `rate_hz` (counter range and converter timing).
pub fn check_rate(rate_hz: f64) -> Result<(), DasError> {
    let r = CounterRate::for_rate(rate_hz)?;
    integration_for_rate(r.actual_hz).map(|_| ())
}

pub struct Ad1170Das<P: PortIo> {
    port: P,
    cfg: Ad1170Config,
    rate: Option<CounterRate>,
    requested_hz: f64,
    tint_s: f64,
    next: Converter,
    index: u64,
}

impl<P: PortIo> Ad1170Das<P> {
    pub fn new(port: P, cfg: Ad1170Config) -> Self {
        Self {
            port,
            cfg,
            rate: None,
            requested_hz: 0.0,
            tint_s: 0.0,
            next: Converter::A,
            index: 0,
        }
    }

    pub fn port(&self) -> &P {
        &self.port
    }

    pub fn port_mut(&mut self) -> &mut P {
        &mut self.port
    }

    /// The integration time in use.
    pub fn tint_s(&self) -> f64 {
        self.tint_s
    }

    pub fn status(&mut self, c: Converter) -> Result<u8, DasError> {
        self.port.inb(c.base() + reg::A_STATUS).map_err(port_err)
    }

    /// The listing's `wait_for_A`: poll until neither BUSY nor PWRUP.
    pub fn wait_idle(&mut self, c: Converter) -> Result<u8, DasError> {
        for _ in 0..self.cfg.max_polls {
            let s = self.status(c)?;
            if s & (status::BUSY | status::PWRUP) == 0 {
                return Ok(s);
            }
        }
        Err(DasError::new(
            DasErrorKind::Timeout,
            format!("AD1170 {} stayed busy", c.name()),
        ))
    }

    /// Writes parameters (if any), then the command byte; waits for it to finish and
    /// checks CMD ERR.
    pub fn command(&mut self, c: Converter, opcode: u8, params: &[u8]) -> Result<(), DasError> {
        self.wait_idle(c)?;
        for (i, p) in params.iter().enumerate().take(2) {
            self.port
                .outb(c.base() + reg::A_PARAM1 + i as u16, *p)
                .map_err(port_err)?;
        }
        self.port
            .outb(c.base() + reg::A_COMMAND, opcode)
            .map_err(port_err)?;
        let s = self.wait_idle(c)?;
        if s & status::CMD_ERR != 0 {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                format!(
                    "AD1170 {} refused command {opcode:#04x} (CMD ERR)",
                    c.name()
                ),
            ));
        }
        Ok(())
    }

    fn both(&mut self, opcode: u8, params: &[u8]) -> Result<(), DasError> {
        for c in BOTH {
            self.command(c, opcode, params)?;
        }
        Ok(())
    }

    /// 1170STOP: stops the conversion triggers.
    pub fn stop_counter(&mut self) -> Result<(), DasError> {
        self.port.outb(reg::COUNTER_STOP, 0).map_err(port_err)
    }

    /// The listing's set-up of both converters.
    pub fn setup_defaults(&mut self) -> Result<(), DasError> {
        self.stop_counter()?;
        let f = self.cfg.format;
        self.both(op::RST, &[])?;
        self.both(op::SDC | (self.cfg.tcal_code & 7), &[])?;
        self.both(op::SDF, &[f])?;
        self.both(op::CALDI, &[])?;
        self.both(op::NULDI, &[])?;
        self.both(op::SCAL, &[])
    }

    /// Programs the counter and the integration time for `rate_hz`.
    pub fn set_rate(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        let r = CounterRate::for_rate(rate_hz)?;
        let (tint, n) = integration_for_rate(r.actual_hz)?;
        self.stop_counter()?;
        self.both(op::EIS, &[n as u8, (n >> 8) as u8])?;
        self.both(op::SDI | TINT_EIS, &[])?;
        self.port
            .outb(reg::COUNTER_LOW, r.load as u8)
            .map_err(port_err)?;
        self.port
            .outb(reg::COUNTER_HIGH, (r.load >> 8) as u8)
            .map_err(port_err)?;
        self.rate = Some(r);
        self.requested_hz = rate_hz;
        self.tint_s = tint;
        Ok(r.actual_hz)
    }

    /// Reads the three data bytes, high first as the listing does.
    fn read_code(&mut self, c: Converter) -> Result<u32, DasError> {
        let b = c.base();
        let high = self.port.inb(b + reg::A_HIGH).map_err(port_err)? as u32;
        let mid = self.port.inb(b + reg::A_MID).map_err(port_err)? as u32;
        let low = self.port.inb(b + reg::A_LOW).map_err(port_err)? as u32;
        Ok(high << 16 | mid << 8 | low)
    }

    /// Polls DATA RDY, then reads: volts and DATA SAT.
    pub fn read_converter(&mut self, c: Converter) -> Result<(f64, bool), DasError> {
        for _ in 0..self.cfg.max_polls {
            let s = self.status(c)?;
            if s & status::DATA_RDY != 0 {
                let code = self.read_code(c)?;
                return Ok((
                    code_to_volts(code, self.cfg.format),
                    s & status::DATA_SAT != 0,
                ));
            }
        }
        Err(DasError::new(
            DasErrorKind::Timeout,
            format!("AD1170 {} never signalled DATA RDY", c.name()),
        ))
    }

    /// A single bus-triggered conversion (the AD1170 voltmeter; counter stopped).
    pub fn convert_once(&mut self, c: Converter) -> Result<(f64, bool), DasError> {
        self.command(c, op::CNV, &[])?;
        self.read_converter(c)
    }

    /// A single conversion with a preset integration time (CNVP), as ADCAL's read-back
    /// uses 166.67 ms (code 5).
    pub fn convert_preset(&mut self, c: Converter, code: u8) -> Result<(f64, bool), DasError> {
        self.command(c, op::CNVP | (code & 7), &[])?;
        self.read_converter(c)
    }

    /// Back to the sampling set-up without RST (which would restore the non-volatile
    /// ECAL coefficient over a new, unsaved one).
    fn restore_sampling(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        let f = self.cfg.format;
        self.both(op::SDC | (self.cfg.tcal_code & 7), &[])?;
        self.both(op::SDF, &[f])?;
        self.both(op::CALDI, &[])?;
        self.both(op::NULDI, &[])?;
        self.set_rate(rate_hz)
    }

    /// ECAL on both (a +5 V reference must be on the input), then SCAL.
    pub fn ecal(&mut self) -> Result<(), DasError> {
        self.both(op::ECAL, &[])?;
        self.both(op::SCAL, &[])
    }

    /// ADCAL's set-up before ECAL: RST, SDI 166.67 ms, SDC 300 ms, SDF, NULDI.
    pub fn setup_for_ecal(&mut self) -> Result<(), DasError> {
        self.stop_counter()?;
        let f = self.cfg.format;
        self.both(op::RST, &[])?;
        self.both(op::SDI | 5, &[])?;
        self.both(op::SDC | 6, &[])?;
        self.both(op::SDF, &[f])?;
        self.both(op::NULDI, &[])
    }

    pub fn scal(&mut self) -> Result<(), DasError> {
        self.both(op::SCAL, &[])
    }
    pub fn sava(&mut self) -> Result<(), DasError> {
        self.both(op::SAVA, &[])
    }
    pub fn resa(&mut self) -> Result<(), DasError> {
        self.both(op::RESA, &[])
    }
    pub fn null(&mut self) -> Result<(), DasError> {
        self.both(op::NULL, &[])
    }
    pub fn nulen(&mut self) -> Result<(), DasError> {
        self.both(op::NULEN, &[])
    }
    pub fn nuldi(&mut self) -> Result<(), DasError> {
        self.both(op::NULDI, &[])
    }
}

impl<P: PortIo> Das for Ad1170Das<P> {
    fn check_rate(&self, rate_hz: f64) -> Result<(), DasError> {
        check_rate(rate_hz)
    }

    fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        self.setup_defaults()?;
        self.set_rate(rate_hz)
    }

    fn start(&mut self) -> Result<(), DasError> {
        if self.rate.is_none() {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                "start before configure",
            ));
        }
        self.next = Converter::A;
        self.index = 0;
        // The listing stops the counter, SCALs both converters and restarts it.
        self.scal()?;
        self.port.outb(reg::COUNTER_START, 0).map_err(port_err)
    }

    fn read(&mut self) -> Result<Sample, DasError> {
        let Some(rate) = self.rate else {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                "read before configure",
            ));
        };
        let c = self.next;
        let (volts, saturated) = self.read_converter(c)?;
        self.next = if c == Converter::A {
            Converter::B
        } else {
            Converter::A
        };
        let index = self.index;
        self.index += 1;
        Ok(Sample {
            index,
            time_s: (index + 1) as f64 / rate.actual_hz,
            volts,
            accel_g: volts / self.cfg.volts_per_g + self.cfg.gravity_offset_g,
            saturated,
        })
    }

    fn stop(&mut self) -> Result<(), DasError> {
        self.stop_counter()
    }

    /// One result per converter: a reader more than two samples late loses data.
    fn buffered_samples(&self) -> u64 {
        2
    }

    fn read_window_s(&self) -> f64 {
        self.rate.map_or(f64::INFINITY, |r| {
            2.0 / r.actual_hz - self.tint_s - COMPUTE_S
        })
    }

    /// COUNTER LATCH, then the count (low, high): this card's counter counts up from
    /// each trigger, as the emulator's does. (A down-counting timer would give
    /// `load − count`; check the sense on the real card before trusting the phase.)
    fn trigger_phase(&mut self) -> Result<Option<TriggerPhase>, DasError> {
        let Some(r) = self.rate else {
            return Ok(None);
        };
        self.port.outb(reg::COUNTER_LATCH, 0).map_err(port_err)?;
        let low = self.port.inb(reg::COUNTER_LOW).map_err(port_err)? as u32;
        let high = self.port.inb(reg::COUNTER_HIGH).map_err(port_err)? as u32;
        Ok(Some(TriggerPhase {
            since_trigger_s: (high << 8 | low) as f64 / crate::dsp::COUNTER_CLOCK_HZ,
            period_s: 1.0 / r.actual_hz,
            ready_after_trigger_s: self.tint_s + COMPUTE_S,
        }))
    }

    fn skip(&mut self, n: u64) -> Result<(), DasError> {
        // The lost results were overwritten in the converters; keep the A/B order
        // and the sample clock.
        self.index += n;
        if n % 2 == 1 {
            self.next = if self.next == Converter::A {
                Converter::B
            } else {
                Converter::A
            };
        }
        Ok(())
    }

    fn calibrate_adc(
        &mut self,
        phase: AdcPhase,
        input_v: Option<f64>,
        save: bool,
    ) -> Result<AdcReadback, DasError> {
        let rate = self.requested_hz;
        let result = match phase {
            AdcPhase::ReferenceApplied => {
                self.port.set_external_input(Some(input_v.unwrap_or(5.0)));
                self.setup_for_ecal()?;
                self.ecal()?;
                AdcReadback::default()
            }
            AdcPhase::Readback => {
                self.port.set_external_input(Some(input_v.unwrap_or(2.0)));
                self.stop_counter()?;
                let (a, _) = self.convert_preset(Converter::A, 5)?;
                let (b, _) = self.convert_preset(Converter::B, 5)?;
                if save {
                    self.sava()?;
                }
                AdcReadback {
                    reading_a_v: a,
                    reading_b_v: b,
                    nv_writes: self.port.nv_writes().unwrap_or(0),
                }
            }
        };
        self.port.set_external_input(None);
        // Back to the sampling set-up (ADCAL changed SDI and SDC on the converters).
        if rate > 0.0 {
            self.restore_sampling(rate)?;
        }
        Ok(result)
    }

    fn info(&self) -> DasInfo {
        DasInfo {
            profile: "ad1170".into(),
            rate_hz: self.rate.map_or(0.0, |r| r.actual_hz),
            requested_rate_hz: self.requested_hz,
            range_g: 5.0 / self.cfg.volts_per_g,
            filter_hz: self.cfg.filter_hz,
            gain_v_per_a: self.cfg.gain_v_per_a,
            seed: self.cfg.seed,
        }
    }
}
