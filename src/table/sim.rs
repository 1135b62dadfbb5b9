//! A simulated Anorad controller, stepped one servo interrupt (0.498 ms) at a time.
//! Sans-IO: bytes go in through [`Controller::receive`], replies come out of
//! [`Controller::take_output`], time advances only through [`Controller::step`].
//!
//! Model (what a lab engineer would expect of the real axis, where Appendix D is
//! silent the choice is stated):
//! - Coordinates: the machine position `x` in counts; the reported position is
//!   `x − home_ref − O − Z` (home reference found by `H`, home offset `O`, zero `Z`).
//!   Travel limits and the home switch are in machine inches.
//! - The servo tracks its command ideally, so the commanded trajectory *is* the true
//!   motion: within each interrupt the acceleration is constant, velocity linear and
//!   position quadratic (`x += v + a/2; v += a`). The encoder reads `floor(x)`.
//! - Point-to-point (A, I, H): speed limited by F (H: by MH/4095 of full speed);
//!   square-root deceleration at the MA rate, `v = √(2·a·distance)`; the controller's
//!   acceleration is not documented, so it accelerates at the MA rate too.
//!   A move completes (the next buffered command starts, READY rises) within E counts
//!   of the target; the servo keeps driving to the target.
//! - Contour (D then G): each frame's acceleration held for its interrupts, then back
//!   to point-to-point holding the end position.
//! - X/Y abort: queue flushed, the axis decelerates at the MA rate to a stop.
//! - J/R servo off: the axis coasts to rest (modelled at the MA rate) and motion
//!   commands are refused (COMMAND_ERROR) until P turns the servo on again.
//! - Limits: reaching a travel limit stops the axis there at once (the limit switch),
//!   flushes the queue and latches FAULT and the limit bit until the next motion
//!   command. COMMAND_ERROR latches until a `W` reports it.
//! - Only commands after the axis's address byte are accepted.

use super::protocol::{
    Command, CommandDecoder, Frame, Param, Status, encode_position, encode_status,
};
use super::units::{self, COUNTS_PER_INCH, SERVO_INTERRUPT_S};
use std::collections::VecDeque;

/// Where the simulated axis is and what bounds it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Travel limits, machine inches.
    pub travel_min_in: f64,
    pub travel_max_in: f64,
    /// The home switch, machine inches.
    pub home_switch_in: f64,
    /// Machine position at power-on.
    pub start_in: f64,
    /// This axis's address byte.
    pub address: u8,
}

impl SimConfig {
    /// The limit switches in reported inches once homed (the home switch is the
    /// reference, offsets zero): the travel a soft limit must stay inside. Default:
    /// −0.25 and 11.75 in.
    pub fn switches_reported_in(&self) -> (f64, f64) {
        (
            self.travel_min_in - self.home_switch_in,
            self.travel_max_in - self.home_switch_in,
        )
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            travel_min_in: 0.0,
            travel_max_in: 12.0,
            home_switch_in: 0.25,
            start_in: 1.0,
            address: 1,
        }
    }
}

/// The true motion at an instant: what the simulated accelerometer reads.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrueState {
    /// Time since power-on.
    pub time_s: f64,
    /// Servo interrupts since power-on.
    pub interrupt: u64,
    /// Machine position.
    pub position_in: f64,
    pub velocity_in_s: f64,
    /// Acceleration during the interrupt that just ended.
    pub accel_in_s2: f64,
}

#[derive(Debug, Clone, PartialEq)]
enum Active {
    /// Point-to-point move (A, I) to the servo's set point.
    Move,
    /// Homing: a move to the home switch at home speed.
    Home,
    /// Executing contour frames: index of the frame, interrupts left in it.
    Contour { frame: usize, left: u32 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    PointToPoint,
    Contour,
}

/// The simulated controller. `Clone` so the serving loop can run a copy ahead of
/// time: the future of a controller that receives nothing is determined by its state.
#[derive(Debug, Clone)]
pub struct Controller {
    cfg: SimConfig,
    interrupt: u64,
    /// Machine position, counts, and velocity, counts/interrupt.
    x: f64,
    v: f64,
    a_last: f64,
    early_ready: u32,
    max_velocity_f: u32,
    params: [i32; 11],
    home_ref: f64,
    home_offset: f64,
    zero_offset: f64,
    addressed: bool,
    servo_on: bool,
    homed: bool,
    sync_ready: bool,
    mode: Mode,
    pos_limit: bool,
    neg_limit: bool,
    command_error: bool,
    /// The point-to-point servo's target (machine counts) and speed limit.
    setpoint: Option<f64>,
    speed_limit: f64,
    queue: VecDeque<Command>,
    active: Option<Active>,
    frames: Vec<Frame>,
    decoder: CommandDecoder,
    output: Vec<u8>,
    last_error: Option<String>,
    /// First and one-past-last interrupt of the last contour executed.
    contour_span: (Option<u64>, Option<u64>),
}

/// Controller power-on defaults of Appendix D's command summary.
fn default_params() -> [i32; 11] {
    // MA, MB, MC, MD, MF, MG, MH, MI, ML, MP, MR
    [7, 0, 0, 50, 2, 4, 1000, 6, 0, 0, 0]
}

fn param_index(p: Param) -> usize {
    Param::ALL.iter().position(|q| *q == p).unwrap_or(0)
}

impl Controller {
    pub fn new(cfg: SimConfig) -> Self {
        let x = cfg.start_in * COUNTS_PER_INCH;
        Self {
            cfg,
            interrupt: 0,
            x,
            v: 0.0,
            a_last: 0.0,
            early_ready: 13,
            max_velocity_f: 250,
            params: default_params(),
            home_ref: 0.0,
            home_offset: 0.0,
            zero_offset: 0.0,
            addressed: false,
            servo_on: true,
            homed: false,
            sync_ready: false,
            mode: Mode::PointToPoint,
            pos_limit: false,
            neg_limit: false,
            command_error: false,
            setpoint: Some(x),
            speed_limit: 0.0,
            queue: VecDeque::new(),
            active: None,
            frames: Vec::new(),
            decoder: CommandDecoder::new(),
            output: Vec::new(),
            last_error: None,
            contour_span: (None, None),
        }
    }

    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Bytes from the serial line. Immediate commands are answered at once.
    pub fn receive(&mut self, bytes: &[u8]) {
        self.decoder.push(bytes);
        while let Some(r) = self.decoder.next_command() {
            match r {
                Ok(Command::Address(a)) => self.addressed = a == self.cfg.address,
                Ok(_) if !self.addressed => {}
                Ok(c) if c.is_immediate() => self.immediate(c),
                Ok(c) => {
                    // A new motion command acknowledges a latched limit fault.
                    if matches!(
                        c,
                        Command::Absolute(_)
                            | Command::Incremental(_)
                            | Command::Home
                            | Command::Interpolate
                    ) {
                        self.pos_limit = false;
                        self.neg_limit = false;
                    }
                    self.queue.push_back(c)
                }
                Err(e) => {
                    if self.addressed {
                        self.command_error = true;
                        self.last_error = Some(e.to_string());
                    }
                }
            }
        }
    }

    /// Replies waiting to go out on the line.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.output)
    }

    /// The last command error, for diagnostics.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn immediate(&mut self, c: Command) {
        match c {
            Command::OutputPosition => {
                let p = self.reported_counts();
                self.output.extend_from_slice(&encode_position(p));
            }
            Command::OutputStatus => {
                let s = self.status();
                self.output.extend_from_slice(&encode_status(s));
                self.command_error = false;
            }
            Command::SyncReadyOn => self.sync_ready = true,
            Command::SyncReadyOff => self.sync_ready = false,
            Command::AbortX | Command::AbortY => self.abort(),
            _ => {}
        }
    }

    fn decel(&self) -> f64 {
        units::ma_to_decel_counts_per_int2(self.params[param_index(Param::Ma)].clamp(0, 11) as u32)
    }

    fn abort(&mut self) {
        self.queue.clear();
        self.active = None;
        self.mode = Mode::PointToPoint;
        let d = self.decel();
        let stop = self.x + self.v.signum() * self.v * self.v / (2.0 * d);
        self.setpoint = Some(stop);
        self.speed_limit = self
            .v
            .abs()
            .max(units::f_to_counts_per_interrupt(self.max_velocity_f));
    }

    fn origin(&self) -> f64 {
        self.home_ref + self.home_offset + self.zero_offset
    }

    /// The position `Q` reports, counts (24-bit wrap happens in the encoder).
    pub fn reported_counts(&self) -> i32 {
        (self.x - self.origin()).floor() as i32
    }

    pub fn status(&self) -> Status {
        let mut s = 0u16;
        let set = |s: &mut u16, bit: u16, on: bool| {
            if on {
                *s |= bit
            }
        };
        let at_target = self
            .setpoint
            .is_none_or(|t| (t - self.x).abs() <= self.early_ready as f64);
        set(
            &mut s,
            Status::READY,
            self.active.is_none() && self.queue.is_empty() && at_target,
        );
        set(&mut s, Status::MOVING, self.v.abs() > 1e-9);
        set(&mut s, Status::HOMED, self.homed);
        set(&mut s, Status::SERVO_ON, self.servo_on);
        set(&mut s, Status::CONTOUR_MODE, self.mode == Mode::Contour);
        set(&mut s, Status::POS_LIMIT, self.pos_limit);
        set(&mut s, Status::NEG_LIMIT, self.neg_limit);
        set(
            &mut s,
            Status::FAULT,
            self.pos_limit || self.neg_limit || self.command_error,
        );
        set(&mut s, Status::COMMAND_ERROR, self.command_error);
        set(&mut s, Status::SYNC_READY, self.sync_ready);
        set(&mut s, Status::QUEUE_NONEMPTY, !self.queue.is_empty());
        set(&mut s, Status::ADDRESSED, self.addressed);
        set(&mut s, Status::HOMING, self.active == Some(Active::Home));
        Status(s)
    }

    /// The true motion now.
    pub fn true_state(&self) -> TrueState {
        TrueState {
            time_s: self.interrupt as f64 * SERVO_INTERRUPT_S,
            interrupt: self.interrupt,
            position_in: self.x / COUNTS_PER_INCH,
            velocity_in_s: units::counts_per_int_to_in_s(self.v),
            accel_in_s2: units::counts_per_int2_to_in_s2(self.a_last),
        }
    }

    /// Interrupts the last completed contour took, counted by the servo.
    pub fn last_contour_interrupts(&self) -> Option<u64> {
        match self.contour_span {
            (Some(a), Some(b)) => Some(b - a),
            _ => None,
        }
    }

    /// Servo interrupts since power-on.
    pub fn interrupts(&self) -> u64 {
        self.interrupt
    }

    /// Starts buffered commands until one takes time.
    fn start_commands(&mut self) {
        while self.active.is_none() {
            let Some(c) = self.queue.pop_front() else {
                return;
            };
            let motion = matches!(
                c,
                Command::Absolute(_)
                    | Command::Incremental(_)
                    | Command::Home
                    | Command::Interpolate
            );
            if motion && !self.servo_on {
                self.command_error = true;
                self.last_error = Some("motion command with the servo off".into());
                continue;
            }
            if motion {
                self.pos_limit = false;
                self.neg_limit = false;
            }
            let vmax = units::f_to_counts_per_interrupt(self.max_velocity_f);
            match c {
                Command::Absolute(n) => {
                    self.setpoint = Some(n as f64 + self.origin());
                    self.speed_limit = vmax;
                    self.mode = Mode::PointToPoint;
                    self.active = Some(Active::Move);
                }
                Command::Incremental(n) => {
                    let base = self.setpoint.unwrap_or(self.x);
                    self.setpoint = Some(base + n as f64);
                    self.speed_limit = vmax;
                    self.mode = Mode::PointToPoint;
                    self.active = Some(Active::Move);
                }
                Command::Home => {
                    let mh = self.params[param_index(Param::Mh)].clamp(1, 4095) as f64;
                    self.setpoint = Some(self.cfg.home_switch_in * COUNTS_PER_INCH);
                    self.speed_limit = units::f_to_counts_per_interrupt(1000) * mh / 4095.0;
                    self.mode = Mode::PointToPoint;
                    self.active = Some(Active::Home);
                }
                Command::Interpolate => {
                    if let Some(first) = self.frames.first() {
                        self.mode = Mode::Contour;
                        self.setpoint = None;
                        self.active = Some(Active::Contour {
                            frame: 0,
                            left: first.interrupts as u32,
                        });
                        self.contour_span = (Some(self.interrupt), None);
                    }
                }
                Command::Contour(frames) => self.frames = frames,
                Command::EarlyReady(n) => self.early_ready = n,
                Command::MaxVelocity(n) => self.max_velocity_f = n,
                Command::HomeOffset(n) => self.home_offset = n as f64,
                Command::Zero => self.zero_offset = self.x - self.home_ref - self.home_offset,
                Command::Param(p, n) => self.params[param_index(p)] = n,
                Command::PointToPoint => {
                    self.servo_on = true;
                    self.mode = Mode::PointToPoint;
                    self.setpoint = Some(self.x);
                    self.speed_limit = vmax;
                }
                Command::ServoOffJ | Command::ServoOffR => {
                    self.servo_on = false;
                    self.setpoint = None;
                }
                _ => {}
            }
        }
    }

    /// One servo interrupt.
    pub fn step(&mut self) {
        self.start_commands();
        let d = self.decel();
        let a = match (&mut self.active, self.mode) {
            (Some(Active::Contour { frame, left }), Mode::Contour) => {
                let a = self.frames[*frame].accel_counts_per_int2();
                *left -= 1;
                if *left == 0 {
                    // Skip zero-length frames; past the last, back to point-to-point.
                    let mut next = *frame + 1;
                    while next < self.frames.len() && self.frames[next].interrupts == 0 {
                        next += 1;
                    }
                    if next < self.frames.len() {
                        *frame = next;
                        *left = self.frames[next].interrupts as u32;
                    } else {
                        self.active = None;
                        self.mode = Mode::PointToPoint;
                        self.contour_span.1 = Some(self.interrupt + 1);
                        // Hold where the contour ends (after this interrupt's motion).
                        self.setpoint = Some(self.x + self.v + a / 2.0);
                        self.speed_limit = units::f_to_counts_per_interrupt(self.max_velocity_f);
                    }
                }
                a
            }
            _ => match self.setpoint {
                Some(target) if self.servo_on => self.point_to_point(target, d),
                // Servo off (or nothing to hold): coast to rest.
                _ => -self.v.signum() * self.v.abs().min(d),
            },
        };
        let dx = self.v + a / 2.0;
        self.x += dx;
        self.v += a;
        self.a_last = a;
        if let Some(t) = self.setpoint {
            // Arrival: snap onto the target once within the last step's reach.
            if self.mode == Mode::PointToPoint
                && (t - self.x).abs() < 1e-6 + d
                && self.v.abs() <= 2.0 * d
            {
                self.a_last = a - self.v;
                self.x = t;
                self.v = 0.0;
            }
        }
        self.check_limits();
        self.complete_commands();
        self.interrupt += 1;
    }

    /// The acceleration the point-to-point servo applies this interrupt.
    fn point_to_point(&self, target: f64, d: f64) -> f64 {
        let dist = target - self.x;
        let s = if dist < 0.0 { -1.0 } else { 1.0 };
        let (big_d, v) = (dist.abs(), s * self.v);
        // Square-root deceleration with look-ahead: the fastest speed v' after this
        // interrupt from which a stop at rate d still fits in the distance left after
        // it, v'² ≤ 2d·(D − (v + v')/2), i.e. v' ≤ (−d + √(d² + 8dD − 4dv))/2. On the
        // stopping curve v = √(2dD) this gives exactly v − d, so the axis rides the
        // curve down instead of overshooting it.
        let radicand = d * d + 8.0 * d * big_d - 4.0 * d * v;
        let v_stop = if radicand > 0.0 {
            ((-d + radicand.sqrt()) / 2.0).max(0.0)
        } else {
            0.0
        };
        let v_target = self.speed_limit.max(d).min(v_stop);
        s * (v_target - v).clamp(-d, d)
    }

    fn check_limits(&mut self) {
        let lo = self.cfg.travel_min_in * COUNTS_PER_INCH;
        let hi = self.cfg.travel_max_in * COUNTS_PER_INCH;
        let hit = if self.x < lo {
            self.x = lo;
            self.neg_limit = true;
            true
        } else if self.x > hi {
            self.x = hi;
            self.pos_limit = true;
            true
        } else {
            false
        };
        if hit {
            self.v = 0.0;
            self.queue.clear();
            self.active = None;
            self.mode = Mode::PointToPoint;
            self.setpoint = Some(self.x);
        }
    }

    /// Fault injection: the limit switch on one side trips here and now, as if the
    /// travel ended at the current position (stop at once, queue flushed, FAULT and
    /// the limit bit latched until the next motion command).
    pub fn trip_limit(&mut self, positive: bool) {
        if positive {
            self.pos_limit = true;
        } else {
            self.neg_limit = true;
        }
        self.v = 0.0;
        self.queue.clear();
        self.active = None;
        self.mode = Mode::PointToPoint;
        self.setpoint = Some(self.x);
    }

    /// Fault injection: the controller's processor resets (a brown-out). The axis
    /// decelerates to a stop as on an abort; the address, homing, offsets, queued
    /// commands, parameters and any latched error are lost; the position counter
    /// restarts at 0 where the axis stops. (The machine position, the true motion,
    /// is continuous: only the controller's knowledge is lost.)
    pub fn reset_cpu(&mut self) {
        self.abort();
        let stop = self.setpoint.unwrap_or(self.x);
        self.addressed = false;
        self.homed = false;
        self.home_ref = stop;
        self.home_offset = 0.0;
        self.zero_offset = 0.0;
        self.params = default_params();
        self.early_ready = 13;
        self.max_velocity_f = 250;
        self.command_error = false;
        self.pos_limit = false;
        self.neg_limit = false;
        self.sync_ready = false;
        self.decoder = CommandDecoder::new();
        self.frames.clear();
    }

    fn complete_commands(&mut self) {
        let done = match (&self.active, self.setpoint) {
            (Some(Active::Move), Some(t)) => (t - self.x).abs() <= self.early_ready as f64,
            (Some(Active::Home), Some(t)) => (t - self.x).abs() < 1e-9 && self.v == 0.0,
            _ => false,
        };
        if done {
            if self.active == Some(Active::Home) {
                self.homed = true;
                self.home_ref = self.x;
                self.zero_offset = 0.0;
            }
            self.active = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::protocol::{Reply, ReplyDecoder, ReplyKind};

    fn addressed(cfg: SimConfig) -> Controller {
        let mut c = Controller::new(cfg);
        c.receive(&[1]);
        c
    }

    fn run(c: &mut Controller, interrupts: u64) {
        for _ in 0..interrupts {
            c.step();
        }
    }

    fn q(c: &mut Controller) -> i32 {
        c.receive(b"Q");
        let mut d = ReplyDecoder::new();
        d.push(&c.take_output());
        match d.next_reply(ReplyKind::Position) {
            Ok(Some(Reply::Position(p))) => p,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn ignores_commands_until_addressed() {
        let mut c = Controller::new(SimConfig::default());
        c.receive(b"Q");
        assert!(c.take_output().is_empty());
        c.receive(&[2, b'Q']);
        assert!(c.take_output().is_empty());
        c.receive(&[1, b'Q']);
        assert_eq!(c.take_output(), b"00FA00\r"); // 1.0 in = 64000 counts
    }

    #[test]
    fn standard_contour_by_hand() {
        // Frames: 208 interrupts at +a, 511 at 0, 208 at −a with a = 0x1881D/65536
        // counts/int². Constant acceleration within each interrupt: distance =
        // ½a·208² + 208a·511 + (208a·208 − ½a·208²) = 208·719·a counts.
        let mut c = addressed(SimConfig {
            start_in: 2.0,
            ..SimConfig::default()
        });
        let p0 = q(&mut c);
        c.receive(b"D00D001881D01FF00000000D0FE77E3000000000G");
        run(&mut c, 208 + 511 + 208);
        let a = 0x1881D as f64 / 65536.0;
        let want = p0 as f64 + 208.0 * 719.0 * a;
        assert_eq!(q(&mut c), want.floor() as i32);
        assert!(c.status().ready());
        assert!(!c.status().moving());
        // Peak velocity 208a counts/interrupt = 9.996 in/s.
        let v_peak = units::counts_per_int_to_in_s(208.0 * a);
        assert!((v_peak - 9.996).abs() < 1e-3);
    }

    #[test]
    fn absolute_move_reaches_target_and_readies() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"F1000.A128000.");
        run(&mut c, 1);
        assert!(!c.status().ready());
        // 1 in at up to 10 in/s with 1/4 g: well under a second (2000 interrupts).
        run(&mut c, 2000);
        assert_eq!(q(&mut c), 128_000);
        let s = c.status();
        assert!(s.ready() && !s.moving(), "{s:?}");
    }

    #[test]
    fn homing_sets_reference() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"MH4095.H");
        run(&mut c, 20_000);
        let s = c.status();
        assert!(s.has(Status::HOMED) && s.ready(), "{s:?}");
        assert_eq!(q(&mut c), 0);
        assert!((c.true_state().position_in - 0.25).abs() < 1e-12);
        // Below home reads negative: 0x FFE700 = −6400.
        c.receive(b"A-6400.");
        run(&mut c, 5000);
        assert_eq!(q(&mut c), -6400);
        c.receive(b"Q");
        assert_eq!(c.take_output(), b"FFE700\r");
    }

    #[test]
    fn zero_and_offset() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"Z");
        run(&mut c, 1);
        assert_eq!(q(&mut c), 0);
        c.receive(b"O1000.");
        run(&mut c, 1);
        assert_eq!(q(&mut c), -1000);
    }

    #[test]
    fn past_the_limit_faults() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"F1000.A900000."); // 14.06 in: beyond 12 in
        run(&mut c, 10_000);
        let s = c.status();
        assert!(s.fault() && s.has(Status::POS_LIMIT), "{s:?}");
        assert!((c.true_state().position_in - 12.0).abs() < 1e-9);
    }

    #[test]
    fn abort_stops_within_decel_distance() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"F1000.MA7.A640000.");
        run(&mut c, 600);
        let v = c.true_state().velocity_in_s;
        let x = c.true_state().position_in;
        assert!(v > 9.9, "{v}");
        c.receive(b"X");
        run(&mut c, 3000);
        let stopped = c.true_state().position_in;
        // v²/(2a) at 1/4 g (96.6 in/s²) from 10 in/s: 0.5176 in.
        let d = v * v / (2.0 * units::ma_to_decel_in_s2(7));
        assert!(
            stopped - x <= d + 1e-3 && stopped - x > 0.9 * d,
            "{} vs {d}",
            stopped - x
        );
        assert!(c.status().ready());
    }

    #[test]
    fn bad_command_sets_command_error_until_read() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"MA99.");
        assert!(c.status().has(Status::COMMAND_ERROR));
        c.receive(b"W");
        let _ = c.take_output();
        assert!(!c.status().has(Status::COMMAND_ERROR));
    }

    #[test]
    fn point_to_point_never_overshoots() {
        // Triangular and trapezoidal profiles, both directions, several MA rates: the
        // axis must arrive exactly and never pass the target on the way.
        for (start_in, target, f, ma) in [
            (1.0, 5i32, 1000u32, 7u32),
            (1.0, 600_000, 1000, 7),
            (5.0, 64_001, 250, 3),
            (2.0, 140_000, 1000, 11),
            (11.0, 10, 700, 0),
        ] {
            let mut c = addressed(SimConfig {
                start_in,
                ..SimConfig::default()
            });
            c.receive(format!("F{f}.MA{ma}.A{target}.").as_bytes());
            let from = c.x;
            let toward = (target as f64 - from).signum();
            for _ in 0..400_000 {
                c.step();
                assert!(
                    (c.x - target as f64) * toward <= 1e-9,
                    "passed {target} from {from}: {}",
                    c.x
                );
                if c.status().ready() && !c.status().moving() {
                    break;
                }
            }
            assert_eq!(q(&mut c), target, "MA{ma} F{f}");
            assert!(!c.status().fault());
        }
    }

    #[test]
    fn servo_off_refuses_motion() {
        let mut c = addressed(SimConfig::default());
        c.receive(b"JA100000.");
        run(&mut c, 100);
        assert!(c.status().has(Status::COMMAND_ERROR));
        assert_eq!(q(&mut c), 64_000);
        c.receive(b"PA100000.");
        run(&mut c, 3000);
        assert_eq!(q(&mut c), 100_000);
    }
}
