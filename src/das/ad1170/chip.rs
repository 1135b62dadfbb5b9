//! One emulated AD1170, as Appendix A describes it: command set, status bits,
//! BUSY/PWRUP timing, conversion time T(int) + 3 ms, external triggering (BUSY stays
//! low, completion shows only as DATA RDY), Fig. 4 noise, ±10 ppm integral
//! non-linearity, offset drift removed by calibration cycles, NULL, ECAL, and the
//! non-volatile memory with its writes counted. The card feeds it the average input
//! over each integration window.
//!
//! Choices where the data sheet is silent: ELS finds no line signal on this card and
//! sets CMD ERR (the real part "may hang"); ECAL refuses (CMD ERR) an input outside
//! the 4.5–5.5 V a reference may have; the internal reference's error is drawn per
//! device (σ 300 ppm) and the factory ECAL leaves 50 ppm of it; without background
//! calibration the offset drifts as a random walk of 2 µV/√s until the next SCAL.

use super::*;
use crate::sensor::Gaussian;

/// What the non-volatile memory holds (SAVA/RESA), persisted by the emulator.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NvMemory {
    pub format: u8,
    pub tint_code: u8,
    pub tcal_code: u8,
    pub eis_n: u16,
    pub null_v: f64,
    pub ecal_coef: f64,
    pub user: [u16; 8],
    /// Write cycles so far (endurance ≥ 1000).
    pub writes: u32,
}

impl NvMemory {
    /// Factory defaults: 16-bit offset binary, T(int) 16.667 ms, T(cal) 100 ms.
    pub fn factory(ecal_coef: f64) -> Self {
        Self {
            format: 9,
            tint_code: 2,
            tcal_code: 4,
            eis_n: 0,
            null_v: 0.0,
            ecal_coef,
            user: [0; 8],
            writes: 0,
        }
    }
}

/// What a finished integration is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Purpose {
    Data,
    Null,
    Ecal,
}

/// An integration the card must run for this chip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Integrate {
    pub purpose: Purpose,
    pub start_s: f64,
    pub tint_s: f64,
    /// When the result appears (DATA RDY) or the command completes.
    pub ready_at_s: f64,
}

const REF_ERROR_SIGMA: f64 = 300e-6;
const FACTORY_RESIDUAL: f64 = 50e-6;
pub(crate) const OFFSET_DRIFT_V_PER_RT_S: f64 = 2e-6;

#[derive(Debug, Clone)]
pub struct Chip {
    nv: NvMemory,
    format: u8,
    tint_code: u8,
    tcal_code: u8,
    eis_n: u16,
    null_v: f64,
    ecal_coef: f64,
    user: [u16; 8],
    cal_enabled: bool,
    null_enabled: bool,
    param: [u8; 2],
    data: [u8; 3],
    busy_until: f64,
    pwrup_until: f64,
    integrating_until: f64,
    /// A conversion in flight: (ready time, is a bus conversion).
    converting: Option<(f64, bool)>,
    pending: Option<(f64, [u8; 3], bool)>,
    data_ready: bool,
    data_sat: bool,
    cmd_err: bool,
    ref_error: f64,
    offset_v: f64,
    offset_t: f64,
    rng: Gaussian,
    missed_triggers: u64,
    unread_overwritten: u64,
    unread: bool,
}

impl Chip {
    /// A chip at power-up. `nv` is what its memory held; `None` for a new part.
    pub fn new(seed: u64, nv: Option<NvMemory>) -> Self {
        let mut rng = Gaussian::new(seed);
        let ref_error = REF_ERROR_SIGMA * rng.next();
        let factory = NvMemory::factory((1.0 + FACTORY_RESIDUAL * rng.next()) / (1.0 + ref_error));
        let nv = nv.unwrap_or(factory);
        let mut c = Self {
            format: nv.format,
            tint_code: nv.tint_code,
            tcal_code: nv.tcal_code,
            eis_n: nv.eis_n,
            null_v: nv.null_v,
            ecal_coef: nv.ecal_coef,
            user: nv.user,
            nv,
            cal_enabled: true,
            null_enabled: false,
            param: [0; 2],
            data: [0; 3],
            busy_until: 0.0,
            pwrup_until: 0.0,
            integrating_until: f64::NEG_INFINITY,
            converting: None,
            pending: None,
            data_ready: false,
            data_sat: false,
            cmd_err: false,
            ref_error,
            offset_v: 0.0,
            offset_t: 0.0,
            rng,
            missed_triggers: 0,
            unread_overwritten: 0,
            unread: false,
        };
        c.reset(0.0);
        c
    }

    fn reset(&mut self, now: f64) {
        self.restore();
        self.cal_enabled = true;
        self.null_enabled = false;
        self.converting = None;
        self.pending = None;
        self.data_ready = false;
        self.pwrup_until = now + 0.210;
        self.busy_until = now + 0.210;
    }

    fn restore(&mut self) {
        let nv = self.nv.clone();
        self.format = nv.format;
        self.tint_code = nv.tint_code;
        self.tcal_code = nv.tcal_code;
        self.eis_n = nv.eis_n;
        self.null_v = nv.null_v;
        self.ecal_coef = nv.ecal_coef;
        self.user = nv.user;
    }

    pub fn nv(&self) -> &NvMemory {
        &self.nv
    }

    /// Triggers that arrived while a conversion was still running.
    pub fn missed_triggers(&self) -> u64 {
        self.missed_triggers
    }

    /// Results overwritten before anyone read them.
    pub fn unread_overwritten(&self) -> u64 {
        self.unread_overwritten
    }

    pub fn format(&self) -> u8 {
        self.format
    }

    fn preset(&self, code: u8) -> f64 {
        if code == TINT_EIS {
            eis_tint_s(self.eis_n)
        } else {
            PRESET_TINT_S[code as usize & 7]
        }
    }

    /// The default integration time.
    pub fn tint_s(&self) -> f64 {
        self.preset(self.tint_code)
    }

    fn conversion_s(&self, tint: f64) -> f64 {
        tint + COMPUTE_S
            + if self.null_enabled {
                NULEN_EXTRA_S
            } else {
                0.0
            }
    }

    /// Promotes results whose time has come.
    pub fn update(&mut self, now: f64) {
        if let Some((at, data, sat)) = self.pending {
            if now >= at {
                self.data = data;
                self.data_sat = sat;
                if self.unread {
                    self.unread_overwritten += 1;
                }
                self.data_ready = true;
                self.unread = true;
                self.pending = None;
            }
        }
        if let Some((at, _)) = self.converting {
            if now >= at {
                self.converting = None;
            }
        }
    }

    pub fn status(&self, now: f64) -> u8 {
        let mut s = 0;
        if now < self.busy_until {
            s |= status::BUSY;
        }
        if self.data_ready {
            s |= status::DATA_RDY;
        }
        if self.data_sat {
            s |= status::DATA_SAT;
        }
        if self.cmd_err {
            s |= status::CMD_ERR;
        }
        if now < self.integrating_until {
            s |= status::INT;
        }
        if now < self.pwrup_until {
            s |= status::PWRUP;
        }
        s
    }

    /// The next time this chip's status changes, if any.
    pub fn next_event_s(&self, now: f64) -> Option<f64> {
        [
            self.busy_until,
            self.pwrup_until,
            self.integrating_until,
            self.pending.map_or(f64::INFINITY, |p| p.0),
        ]
        .into_iter()
        .filter(|t| *t > now && t.is_finite())
        .reduce(f64::min)
    }

    pub fn write_param(&mut self, which: usize, value: u8) {
        self.param[which & 1] = value;
    }

    /// LOW, MID, HIGH data bytes.
    pub fn read_data(&mut self, which: usize) -> u8 {
        // Reading the data counts as consuming it for overwrite accounting.
        if which == 0 {
            self.unread = false;
        }
        self.data[which.min(2)]
    }

    fn start_conversion(&mut self, purpose: Purpose, tint: f64, now: f64, bus: bool) -> Integrate {
        let ready = now + self.conversion_s(tint);
        self.data_ready = false;
        self.integrating_until = now + tint;
        self.converting = Some((ready, bus));
        if bus {
            self.busy_until = ready;
        }
        Integrate {
            purpose,
            start_s: now,
            tint_s: tint,
            ready_at_s: ready,
        }
    }

    /// An external convert command (the counter's trigger).
    pub fn trigger(&mut self, now: f64) -> Option<Integrate> {
        self.update(now);
        if self.converting.is_some() || now < self.busy_until {
            self.missed_triggers += 1;
            return None;
        }
        Some(self.start_conversion(Purpose::Data, self.tint_s(), now, false))
    }

    /// A command byte written at `now`.
    pub fn command(&mut self, opcode: u8, now: f64) -> Option<Integrate> {
        self.update(now);
        if now < self.busy_until || now < self.pwrup_until {
            return None; // ignored while busy
        }
        self.cmd_err = false;
        let busy = |c: &mut Chip, s: f64| c.busy_until = now + s;
        let code = opcode & 0x07;
        match opcode {
            op::CNV => return Some(self.start_conversion(Purpose::Data, self.tint_s(), now, true)),
            0x10..=0x17 => {
                return Some(self.start_conversion(Purpose::Data, self.preset(code), now, true));
            }
            op::ECAL => {
                self.busy_until = now + 1.5;
                self.integrating_until = now + 0.1;
                return Some(Integrate {
                    purpose: Purpose::Ecal,
                    start_s: now,
                    tint_s: 0.1,
                    ready_at_s: now + 1.5,
                });
            }
            op::NULL => {
                let tint = self.tint_s();
                let ready = now + tint + COMPUTE_S;
                self.busy_until = ready;
                self.integrating_until = now + tint;
                return Some(Integrate {
                    purpose: Purpose::Null,
                    start_s: now,
                    tint_s: tint,
                    ready_at_s: ready,
                });
            }
            op::ELS => self.cmd_err = true,
            op::EIS => {
                let n = self.param[0] as u16 | (self.param[1] as u16) << 8;
                let t = eis_tint_s(n);
                if (TINT_MIN_S..=TINT_MAX_S).contains(&t) {
                    self.eis_n = n;
                } else {
                    self.cmd_err = true;
                }
                busy(self, 130e-6);
            }
            op::SDF => {
                self.format = self.param[0] & 0x1F;
                busy(self, 140e-6);
            }
            0x38..=0x3F => {
                self.tint_code = code;
                busy(self, 150e-6);
            }
            0x40..=0x47 => {
                self.tcal_code = code;
                busy(self, 160e-6);
            }
            op::SAVA => {
                self.nv = NvMemory {
                    format: self.format,
                    tint_code: self.tint_code,
                    tcal_code: self.tcal_code,
                    eis_n: self.eis_n,
                    null_v: self.null_v,
                    ecal_coef: self.ecal_coef,
                    user: self.user,
                    writes: self.nv.writes + 1,
                };
                busy(self, 0.150);
            }
            op::RESA => {
                self.restore();
                busy(self, 2.3e-3);
            }
            op::NULEN => {
                self.null_enabled = true;
                busy(self, 250e-6);
            }
            op::NULDI => {
                self.null_enabled = false;
                busy(self, 250e-6);
            }
            op::EOI => {
                self.data_ready = false;
                busy(self, 260e-6);
            }
            op::RST => self.reset(now),
            0x98..=0x9F => {
                self.user[code as usize] = self.param[0] as u16 | (self.param[1] as u16) << 8;
                self.nv.user[code as usize] = self.user[code as usize];
                self.nv.writes += 1;
                busy(self, 22e-3);
            }
            0xA0..=0xA7 => {
                let w = self.user[code as usize];
                self.data = [w as u8, (w >> 8) as u8, 0];
                busy(self, 600e-6);
            }
            op::CALDI => {
                self.cal_enabled = false;
                self.offset_t = now;
                busy(self, 310e-6);
            }
            op::CALEN => {
                self.cal_enabled = true;
                self.offset_v = 0.0;
                busy(self, 300e-6);
            }
            op::SCAL => {
                let tcal = self.preset(self.tcal_code);
                // A calibration measures zero and span with conversion noise of its own.
                self.offset_v = self.noise_sigma_v(tcal) * self.rng.next() / 2f64.sqrt();
                self.offset_t = now;
                // The result register no longer holds a conversion made with the
                // calibration in force: DATA RDY falls (as EOI drops it), so a reader
                // after the listing's stop–SCAL–restart waits for a fresh conversion
                // instead of re-reading the last one.
                self.data_ready = false;
                self.unread = false;
                busy(self, 2.0 * tcal + 9e-3);
            }
            _ => self.cmd_err = true,
        }
        None
    }

    fn noise_sigma_v(&self, tint: f64) -> f64 {
        // Fig. 4 gives the ± bound for 95 % of conversions: σ = bound / 1.96.
        noise_ppm(tint) * 1e-6 * SPAN_V / 1.96
    }

    /// The card's report of an integration: the average input over the window.
    pub fn finish(&mut self, job: Integrate, avg_v: f64, clipped: bool) {
        match job.purpose {
            Purpose::Ecal => {
                let measured = avg_v * (1.0 + self.ref_error);
                if (4.5..=5.5).contains(&avg_v) {
                    self.ecal_coef = 5.0 / measured;
                } else {
                    self.cmd_err = true;
                }
            }
            Purpose::Null => self.null_v = self.convert(avg_v, job.tint_s, job.start_s),
            Purpose::Data => {
                let mut v = self.convert(avg_v, job.tint_s, job.start_s);
                if self.null_enabled {
                    v -= self.null_v;
                }
                let (raw, sat) = self.encode(v);
                self.pending = Some((
                    job.ready_at_s,
                    [raw as u8, (raw >> 8) as u8, (raw >> 16) as u8],
                    sat || clipped,
                ));
            }
        }
    }

    /// Input volts → the converter's reading, before formatting.
    fn convert(&mut self, avg_v: f64, tint: f64, now: f64) -> f64 {
        if !self.cal_enabled {
            let dt = (now - self.offset_t).max(0.0);
            self.offset_v += OFFSET_DRIFT_V_PER_RT_S * dt.sqrt() * self.rng.next();
            self.offset_t = now;
        }
        let gain = (1.0 + self.ref_error) * self.ecal_coef;
        // Endpoint integral non-linearity: a ±10 ppm-of-span bow, zero at ±5 V.
        let x = (avg_v / 5.0).clamp(-1.0, 1.0);
        let inl = 10e-6 * SPAN_V * (1.0 - x * x);
        avg_v * gain + self.offset_v + inl + self.noise_sigma_v(tint) * self.rng.next()
    }

    /// Reading → right-justified code in the current format; and whether it saturated.
    fn encode(&self, v: f64) -> (u32, bool) {
        let full = f64::powi(2.0, 22);
        let c22 = ((v + 5.0) / SPAN_V * full).round();
        let sat = !(0.0..full).contains(&c22);
        let c22 = c22.clamp(0.0, full - 1.0) as u32;
        let bits = format_bits(self.format);
        let shift = 22 - bits;
        let c = if shift == 0 {
            c22
        } else {
            ((c22 + (1 << (shift - 1))) >> shift).min((1 << bits) - 1)
        };
        let raw = if self.format & 0x10 != 0 {
            // Two's complement: invert the MSB and extend the sign through 24 bits.
            let t = c ^ (1 << (bits - 1));
            if t & (1 << (bits - 1)) != 0 {
                t | (0x00FF_FFFF & !((1 << bits) - 1))
            } else {
                t
            }
        } else {
            c
        };
        (raw, sat)
    }
}
