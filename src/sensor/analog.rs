//! The DAS analog chain (§4.2): transimpedance preamp (4000 or 8000 V/A, one pole at
//! 3 kHz), gravity-offset jumpers (+1/0/−1 G), the DAC gravity compensation of
//! Fig. 20, the 4-pole Butterworth anti-alias filter (Appendix B's continuous model,
//! advanced exactly), the external-input switch, and clipping at the ADC's ±6 V
//! linear range.
//!
//! The external input "is not connected to the preamp or filters" but reaches the
//! ×5 stage; the report does not say how it is scaled before that stage. ADCAL
//! applies +5 V to it for ECAL, which needs +5 V at the converter, so the model
//! delivers the external voltage to the converter at unity gain.

use crate::dsp::{AnalogButterworth4, ParamError, positive_finite};
use std::f64::consts::PI;

/// The gravity-compensation DAC: 12 bits over ±2 G of current.
pub const DAC_BITS: u32 = 12;
pub const DAC_RANGE_G: f64 = 2.0;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AnalogParams {
    /// Transimpedance gain (JMP4): 4000 V/A gives ±1 G across ±5 V, 8000 V/A ±½ G.
    pub gain_v_per_a: f64,
    /// The preamp's single pole.
    pub preamp_pole_hz: f64,
    /// Anti-alias filter bandwidth (JMP5/6: 40 or 80 Hz on the 1989 board).
    pub filter_hz: f64,
    /// Gravity-offset jumpers (JMP2/3): the G cancelled, +1, 0 or −1.
    pub gravity_offset_g: i8,
    /// The converter's linear input range.
    pub clip_v: f64,
    /// The sensor's nominal scale factor, for the jumper and DAC currents.
    pub nominal_ma_per_g: f64,
}

impl Default for AnalogParams {
    fn default() -> Self {
        Self {
            gain_v_per_a: 4000.0,
            preamp_pole_hz: 3000.0,
            filter_hz: 40.0,
            gravity_offset_g: 0,
            clip_v: 6.0,
            nominal_ma_per_g: 1.25,
        }
    }
}

impl AnalogParams {
    /// Volts at the converter per G of input, nominally.
    pub fn volts_per_g(&self) -> f64 {
        self.gain_v_per_a * self.nominal_ma_per_g * 1e-3
    }

    /// The G range across ±5 V.
    pub fn range_g(&self) -> f64 {
        5.0 / self.volts_per_g()
    }

    pub fn validate(&self, step_s: f64) -> Result<(), ParamError> {
        positive_finite("gain_v_per_a", self.gain_v_per_a)?;
        positive_finite("preamp_pole_hz", self.preamp_pole_hz)?;
        positive_finite("filter_hz", self.filter_hz)?;
        positive_finite("clip_v", self.clip_v)?;
        positive_finite("nominal_ma_per_g", self.nominal_ma_per_g)?;
        if !(-1..=1).contains(&self.gravity_offset_g) {
            return Err(ParamError::new(
                "gravity_offset_g",
                self.gravity_offset_g,
                "must be -1, 0 or +1",
            ));
        }
        if self.filter_hz >= 0.5 / step_s {
            return Err(ParamError::new(
                "filter_hz",
                self.filter_hz,
                format!(
                    "must be below the simulation's folding frequency {} Hz",
                    0.5 / step_s
                ),
            ));
        }
        Ok(())
    }
}

/// What the converter's input is switched to (SW2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    Accelerometer,
    /// An external voltage source (a reference for ECAL, a test voltage).
    External {
        volts: f64,
    },
}

/// One analog output sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnalogSample {
    pub volts: f64,
    /// The signal exceeded the converter's linear range and was clipped.
    pub clipped: bool,
}

#[derive(Debug, Clone)]
pub struct AnalogChain {
    p: AnalogParams,
    step_s: f64,
    preamp_alpha: f64,
    preamp_v: f64,
    filter: AnalogButterworth4,
    prev_filter_in: f64,
    offset_a: f64,
    dac_a: f64,
    input: Input,
}

impl AnalogChain {
    pub fn new(p: AnalogParams, step_s: f64) -> Result<Self, ParamError> {
        positive_finite("step_s", step_s)?;
        p.validate(step_s)?;
        let filter = AnalogButterworth4::new(p.filter_hz, step_s)?;
        let offset_a = -(p.gravity_offset_g as f64) * p.nominal_ma_per_g * 1e-3;
        Ok(Self {
            preamp_alpha: 1.0 - (-2.0 * PI * p.preamp_pole_hz * step_s).exp(),
            p,
            step_s,
            preamp_v: 0.0,
            filter,
            prev_filter_in: 0.0,
            offset_a,
            dac_a: 0.0,
            input: Input::Accelerometer,
        })
    }

    pub fn params(&self) -> &AnalogParams {
        &self.p
    }

    pub fn set_input(&mut self, input: Input) {
        self.input = input;
    }

    pub fn input(&self) -> Input {
        self.input
    }

    /// Fig. 20: feed the negative of `gravity_g` (a ZUPT average) through the DAC into
    /// the preamp. Quantised to the DAC's 12 bits over ±2 G; returns what was set.
    pub fn set_dac_compensation_g(&mut self, gravity_g: f64) -> f64 {
        let lsb = 2.0 * DAC_RANGE_G / f64::powi(2.0, DAC_BITS as i32);
        let g = (gravity_g.clamp(-DAC_RANGE_G, DAC_RANGE_G - lsb) / lsb).round() * lsb;
        self.dac_a = -g * self.p.nominal_ma_per_g * 1e-3;
        g
    }

    /// Settles the filters at the output for a constant input current (so a run can
    /// start without the power-on transient).
    pub fn settle(&mut self, current_a: f64) {
        let v = (current_a + self.offset_a + self.dac_a) * self.p.gain_v_per_a;
        self.preamp_v = v;
        self.prev_filter_in = v;
        self.filter.reset_to(v);
    }

    /// One step of the sensor's output current (A) to the converter's input.
    #[inline]
    pub fn step(&mut self, current_a: f64) -> AnalogSample {
        let i = current_a + self.offset_a + self.dac_a;
        self.preamp_v += self.preamp_alpha * (i * self.p.gain_v_per_a - self.preamp_v);
        self.filter
            .advance(self.step_s, self.prev_filter_in, self.preamp_v);
        self.prev_filter_in = self.preamp_v;
        self.output()
    }

    /// What the converter sees now, from the state after the last step.
    pub fn output(&self) -> AnalogSample {
        let v = match self.input {
            Input::Accelerometer => self.filter.output(),
            Input::External { volts } => volts,
        };
        let clipped = v.abs() > self.p.clip_v || v.is_nan();
        AnalogSample {
            volts: if v.is_nan() {
                0.0
            } else {
                v.clamp(-self.p.clip_v, self.p.clip_v)
            },
            clipped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_g_is_five_volts_at_4000_v_per_a() {
        // 1.25 mA/G × 4000 V/A = 5 V/G; × 8000 = 10 V/G (±½ G across ±5 V).
        let p = AnalogParams::default();
        assert_eq!(p.volts_per_g(), 5.0);
        assert_eq!(
            AnalogParams {
                gain_v_per_a: 8000.0,
                ..p.clone()
            }
            .range_g(),
            0.5
        );
        let mut c = AnalogChain::new(p, 1e-4).unwrap();
        let mut s = c.step(0.0);
        for _ in 0..20_000 {
            s = c.step(0.2 * 1.25e-3); // 0.2 G for 2 s
        }
        assert!((s.volts - 1.0).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn gravity_jumper_and_dac_cancel_one_g() {
        let p = AnalogParams {
            gravity_offset_g: 1,
            ..AnalogParams::default()
        };
        let mut c = AnalogChain::new(p, 1e-4).unwrap();
        c.settle(1.25e-3);
        assert!(c.step(1.25e-3).volts.abs() < 1e-12);
        let mut d = AnalogChain::new(AnalogParams::default(), 1e-4).unwrap();
        let set = d.set_dac_compensation_g(0.3);
        // 12 bits over ±2 G: LSB = 4/4096 G; 0.3 G → 307 LSB = 0.2998 G.
        assert!((set - 307.0 * 4.0 / 4096.0).abs() < 1e-15);
        d.settle(0.3 * 1.25e-3);
        let v = d.step(0.3 * 1.25e-3).volts;
        assert!((v - (0.3 - set) * 5.0).abs() < 1e-12);
    }

    #[test]
    fn clips_at_six_volts_and_switches_to_external() {
        let mut c = AnalogChain::new(AnalogParams::default(), 1e-4).unwrap();
        c.settle(2.0 * 1.25e-3); // 2 G → 10 V
        let s = c.step(2.0 * 1.25e-3);
        assert_eq!((s.volts, s.clipped), (6.0, true));
        c.set_input(Input::External { volts: 5.0 });
        assert_eq!(
            c.step(0.0),
            AnalogSample {
                volts: 5.0,
                clipped: false
            }
        );
        assert!(
            AnalogChain::new(
                AnalogParams {
                    gravity_offset_g: 2,
                    ..AnalogParams::default()
                },
                1e-4
            )
            .is_err()
        );
        assert!(
            AnalogChain::new(
                AnalogParams {
                    filter_hz: 6000.0,
                    ..AnalogParams::default()
                },
                1e-4
            )
            .is_err()
        );
    }
}
