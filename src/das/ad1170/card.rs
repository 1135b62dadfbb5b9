//! The emulated DAS card: two [`Chip`]s, the 2 MHz counter/timer whose two outputs
//! trigger them 180° apart, and the simulated analog front end that feeds them —
//! behind the same ports (Table 6) as the real card, so the register-level driver
//! runs unchanged against it.
//!
//! Time: in virtual mode the card keeps its own clock, and a status read that would
//! show the converter busy or without data jumps the clock to the card's next event —
//! the poll loop "waited" — so a simulation runs as fast as the CPU allows and is
//! deterministic. In real-time mode the clock is the wall clock.

use super::chip::{Chip, Integrate, NvMemory};
use super::{reg, status};
use crate::das::port::{PortError, PortIo};
use crate::dsp::{COUNTER_CLOCK_HZ, ParamError};
use crate::sensor::Qa2000Params;
use crate::sensor::analog::{AnalogParams, Input};
use crate::sensor::frontend::FrontEnd;
use crate::sensor::motion::MotionSource;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// Jumps to the next event on a waiting poll: as fast as the CPU allows.
    Virtual,
    /// Follows the wall clock: card time = time since `epoch` − `delay`. The delay keeps
    /// the card behind the simulated table whose motion it reads.
    RealTime {
        epoch: Instant,
        delay: std::time::Duration,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct CardConfig {
    pub seed: u64,
    /// The analog front end's simulation rate.
    pub analog_rate_hz: f64,
    pub sensor: Qa2000Params,
    pub analog: AnalogParams,
    pub clock: Clock,
    /// What the two converters' non-volatile memories held at power-up.
    pub nv: Option<[NvMemory; 2]>,
    /// The counter's crystal against its nominal 2 MHz, in parts per million (a
    /// real crystal is off by tens of ppm): the triggers, and so the results, come
    /// on the card's clock, which the host's clock does not share.
    pub counter_ppm: f64,
}

impl Default for CardConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            analog_rate_hz: 10_000.0,
            sensor: Qa2000Params::default(),
            analog: AnalogParams::default(),
            clock: Clock::Virtual,
            nv: None,
            counter_ppm: 0.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Window {
    chip: usize,
    job: Integrate,
    acc: f64,
    clipped: bool,
}

impl Window {
    fn end(&self) -> f64 {
        self.job.start_s + self.job.tint_s
    }
}

/// At most: one window per chip from triggers or commands, plus slack.
const MAX_WINDOWS: usize = 4;

pub struct EmulatedCard {
    chips: [Chip; 2],
    fe: FrontEnd,
    clock: Clock,
    now: f64,
    load: u16,
    /// The counter's true clock (nominal × (1 + ppm·10⁻⁶)).
    counter_hz: f64,
    running: bool,
    counter_start: f64,
    triggers: u64,
    latched: u16,
    windows: [Option<Window>; MAX_WINDOWS],
    last_step: (f64, f64, f64, f64),
    dropped_windows: u64,
}

impl EmulatedCard {
    pub fn new(cfg: CardConfig, motion: Box<dyn MotionSource>) -> Result<Self, ParamError> {
        crate::dsp::positive_finite("analog_rate_hz", cfg.analog_rate_hz)?;
        if !(cfg.counter_ppm.is_finite() && cfg.counter_ppm.abs() <= 1000.0) {
            return Err(ParamError::new(
                "counter_ppm",
                cfg.counter_ppm,
                "must be within ±1000 ppm",
            ));
        }
        let h = 1.0 / cfg.analog_rate_hz;
        let t0 = match cfg.clock {
            Clock::Virtual => 0.0,
            Clock::RealTime { epoch, delay } => {
                (epoch.elapsed().as_secs_f64() - delay.as_secs_f64()).max(0.0)
            }
        };
        let fe = FrontEnd::starting_at(motion, cfg.sensor, cfg.analog, h, cfg.seed, t0)?;
        let nv = cfg.nv.clone();
        let chips = [
            Chip::new(
                cfg.seed.wrapping_mul(31).wrapping_add(1),
                nv.as_ref().map(|n| n[0].clone()),
            ),
            Chip::new(
                cfg.seed.wrapping_mul(31).wrapping_add(2),
                nv.map(|n| n[1].clone()),
            ),
        ];
        let v0 = fe.output().volts;
        Ok(Self {
            chips,
            fe,
            clock: cfg.clock,
            now: t0,
            load: 0,
            counter_hz: COUNTER_CLOCK_HZ * (1.0 + cfg.counter_ppm * 1e-6),
            running: false,
            counter_start: 0.0,
            triggers: 0,
            latched: 0,
            windows: [None; MAX_WINDOWS],
            last_step: (t0, v0, t0, v0),
            dropped_windows: 0,
        })
    }

    /// The card's clock.
    pub fn now_s(&self) -> f64 {
        self.now
    }

    pub fn chip(&self, i: usize) -> &Chip {
        &self.chips[i & 1]
    }

    /// Both converters' non-volatile memories (to persist across runs).
    pub fn nv(&self) -> [NvMemory; 2] {
        [self.chips[0].nv().clone(), self.chips[1].nv().clone()]
    }

    /// SW2: the accelerometer, or an external voltage (a reference for ECAL).
    pub fn set_input(&mut self, input: Input) {
        self.fe.set_input(input);
        // The switch happens now: no part of the last analog step, which carried the
        // old input, is counted by a window opened after it.
        let (t, v) = (self.fe.time_s(), self.fe.output().volts);
        self.last_step = (self.now.min(t), v, t, v);
    }

    pub fn front_end(&self) -> &FrontEnd {
        &self.fe
    }

    pub fn front_end_mut(&mut self) -> &mut FrontEnd {
        &mut self.fe
    }

    /// Counter triggers so far.
    pub fn triggers(&self) -> u64 {
        self.triggers
    }

    fn period_s(&self) -> f64 {
        self.load.max(1) as f64 / self.counter_hz
    }

    fn next_trigger_s(&self) -> f64 {
        if self.running && self.load >= 2 {
            self.counter_start + (self.triggers + 1) as f64 * self.period_s()
        } else {
            f64::INFINITY
        }
    }

    fn next_window_end(&self) -> Option<(usize, f64)> {
        self.windows
            .iter()
            .enumerate()
            .filter_map(|(i, w)| w.map(|w| (i, w.end())))
            .reduce(|a, b| if b.1 < a.1 { b } else { a })
    }

    /// ∫ of the straight line through (t0, v0), (t1, v1) over [a, b] ∩ [t0, t1].
    fn overlap(t0: f64, v0: f64, t1: f64, v1: f64, a: f64, b: f64) -> f64 {
        let (lo, hi) = (a.max(t0), b.min(t1));
        if hi <= lo || t1 <= t0 {
            return 0.0;
        }
        let at = |t: f64| v0 + (v1 - v0) * (t - t0) / (t1 - t0);
        (at(lo) + at(hi)) / 2.0 * (hi - lo)
    }

    /// Steps the front end until its time reaches `t`, integrating open windows.
    fn run_front_end_to(&mut self, t: f64) {
        while self.fe.time_s() < t {
            let (t0, v0) = (self.fe.time_s(), self.fe.output().volts);
            let s = self.fe.step();
            let t1 = self.fe.time_s();
            self.last_step = (t0, v0, t1, s.volts);
            for w in self.windows.iter_mut().flatten() {
                w.acc += Self::overlap(t0, v0, t1, s.volts, w.job.start_s, w.end());
                w.clipped |= s.clipped && t1 > w.job.start_s && t0 < w.end();
            }
        }
    }

    fn open_window(&mut self, chip: usize, job: Integrate) {
        // The front end may already be past the window's start: count that part now.
        let (t0, v0, t1, v1) = self.last_step;
        let mut acc = 0.0;
        if self.fe.time_s() > job.start_s {
            acc = Self::overlap(t0, v0, t1, v1, job.start_s, job.start_s + job.tint_s);
        }
        let w = Window {
            chip,
            job,
            acc,
            clipped: self.fe.output().clipped,
        };
        match self.windows.iter_mut().find(|w| w.is_none()) {
            Some(slot) => *slot = Some(w),
            None => self.dropped_windows += 1,
        }
    }

    /// Advances the card to `t`: triggers fire, windows close, results appear.
    fn advance_to(&mut self, t: f64) {
        loop {
            let trig = self.next_trigger_s();
            let end = self.next_window_end();
            let next = end.map_or(trig, |(_, e)| e.min(trig));
            if next > t {
                break;
            }
            self.run_front_end_to(next);
            match end {
                Some((i, e)) if e <= trig => {
                    let w = self.windows[i].take().expect("window just found");
                    let avg = w.acc / w.job.tint_s;
                    self.chips[w.chip].finish(w.job, avg, w.clipped);
                }
                _ => {
                    self.triggers += 1;
                    // Odd triggers go to converter A, even ones to B: 180° apart at fs/2 each.
                    let chip = if self.triggers % 2 == 1 { 0 } else { 1 };
                    if let Some(job) = self.chips[chip].trigger(next) {
                        self.open_window(chip, job);
                    }
                }
            }
        }
        // The sensor and whatever moves it do not stop while the converters are idle
        // (counter stopped, a SCAL running): keep the front end — and the motion it
        // reads, such as the simulated table — at the card's time.
        self.run_front_end_to(t);
        self.now = self.now.max(t);
        for c in &mut self.chips {
            c.update(self.now);
        }
    }

    fn sync_clock(&mut self) {
        if let Clock::RealTime { epoch, delay } = self.clock {
            let t = epoch.elapsed().as_secs_f64() - delay.as_secs_f64();
            if t > self.now {
                self.advance_to(t);
            }
        }
    }

    /// The next event anywhere on the card after now.
    fn next_event_s(&self) -> f64 {
        let chip_events = self.chips.iter().filter_map(|c| c.next_event_s(self.now));
        let window = self.next_window_end().map(|w| w.1);
        chip_events
            .chain(window)
            .chain(std::iter::once(self.next_trigger_s()))
            .filter(|t| *t > self.now)
            .fold(f64::INFINITY, f64::min)
    }

    fn read_status(&mut self, chip: usize) -> u8 {
        self.sync_clock();
        let s = self.chips[chip].status(self.now);
        let waiting = s & (status::BUSY | status::PWRUP) != 0 || s & status::DATA_RDY == 0;
        if self.clock == Clock::Virtual && waiting {
            // The poll loop would spin until something changes: move the clock there
            // (or by a millisecond when nothing is scheduled, so bounded polls end).
            let next = self.next_event_s();
            let t = if next.is_finite() {
                next
            } else {
                self.now + 1e-3
            };
            self.advance_to(t);
        } else if waiting {
            // Real time: a poll loop on the real card spins on the bus; the emulator
            // sleeps until its next event instead (at most 1 ms), so a waiting driver
            // does not burn a core the rest of the simulated lab needs.
            let next = self.next_event_s();
            let wait = if next.is_finite() {
                (next - self.now).clamp(0.0, 1e-3)
            } else {
                1e-3
            };
            if wait > 0.0 {
                std::thread::sleep(std::time::Duration::from_secs_f64(wait));
            }
            self.sync_clock();
        }
        self.chips[chip].status(self.now)
    }
}

impl PortIo for EmulatedCard {
    fn inb(&mut self, offset: u16) -> Result<u8, PortError> {
        match offset {
            0 | 4 => Ok(self.read_status((offset / reg::B_OFFSET) as usize)),
            1..=3 | 5..=7 => {
                self.sync_clock();
                let chip = (offset / reg::B_OFFSET) as usize;
                Ok(self.chips[chip].read_data((offset % reg::B_OFFSET - 1) as usize))
            }
            reg::COUNTER_LOW => Ok(self.latched as u8),
            reg::COUNTER_HIGH => Ok((self.latched >> 8) as u8),
            10..=15 => Ok(0xFF),
            _ => Err(PortError::Offset(offset)),
        }
    }

    fn outb(&mut self, offset: u16, value: u8) -> Result<(), PortError> {
        self.sync_clock();
        match offset {
            0 | 4 => {
                let chip = (offset / reg::B_OFFSET) as usize;
                let now = self.now;
                if let Some(job) = self.chips[chip].command(value, now) {
                    self.run_front_end_to(now);
                    self.open_window(chip, job);
                }
            }
            1 | 2 | 5 | 6 => {
                let chip = (offset / reg::B_OFFSET) as usize;
                self.chips[chip].write_param((offset % reg::B_OFFSET - 1) as usize, value);
            }
            3 | 7 => {}
            reg::COUNTER_LOW => self.load = (self.load & 0xFF00) | value as u16,
            reg::COUNTER_HIGH => self.load = (self.load & 0x00FF) | (value as u16) << 8,
            reg::COUNTER_START => {
                self.running = true;
                self.counter_start = self.now;
                self.triggers = 0;
            }
            reg::COUNTER_STOP => self.running = false,
            reg::COUNTER_LATCH => {
                let elapsed = ((self.now - self.counter_start) * self.counter_hz) as u64;
                self.latched = if self.running {
                    (elapsed % self.load.max(1) as u64) as u16
                } else {
                    0
                };
            }
            13..=15 => {}
            _ => return Err(PortError::Offset(offset)),
        }
        Ok(())
    }

    fn set_external_input(&mut self, volts: Option<f64>) -> bool {
        self.set_input(volts.map_or(Input::Accelerometer, |volts| Input::External { volts }));
        true
    }

    fn nv_writes(&self) -> Option<u32> {
        Some(self.chips[0].nv().writes.max(self.chips[1].nv().writes))
    }
}
