//! The Anorad controller's serial protocol (Appendix D), with no I/O: commands
//! encode to bytes and decode from a byte buffer (the simulated controller's side);
//! replies encode (simulator) and decode incrementally (driver).
//!
//! Grammar: a command letter (or `M` and a parameter letter), then for data commands
//! an optional sign and one to seven decimal digits (missing digits mean 0), then a
//! terminator — any non-digit; the encoder always sends `.`. `D` is followed by
//! ten-hex-digit frames `ttttiiffff` and ends at a zero-time frame or a non-hex
//! character. Bytes 0x01–0x08 address an axis.
//!
//! Replies: `Q` → six hex digits (24-bit two's complement counts) and CR. `W` →
//! the status format is on a page missing from the report; iar defines it as four
//! hex digits (a 16-bit word, bits in [`Status`]) and CR.

use std::fmt;

/// The axis address byte the listing sends first.
pub const AXIS_ADDRESS: u8 = 0x01;
/// The largest number of digits a data command takes.
pub const MAX_DIGITS: usize = 7;
/// A contour longer than this is refused (bounds memory on garbage input).
pub const MAX_FRAMES: usize = 4096;

/// The `M` family of axis parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Param {
    /// Square-root deceleration, 1/512 g × 2^n.
    Ma,
    /// Velocity offset (signed).
    Mb,
    /// MA for low-speed mode (tach-switching systems).
    Mc,
    /// Home search distance.
    Md,
    /// DAC bias compensation.
    Mf,
    /// Interpolation error gain.
    Mg,
    /// Home speed in DAC counts.
    Mh,
    /// Interpolation velocity scale factor.
    Mi,
    /// Linear deceleration distance (usually 2 × predistance).
    Ml,
    /// Predistance.
    Mp,
    /// Linear deceleration slope.
    Mr,
}

impl Param {
    pub const ALL: [Param; 11] = [
        Param::Ma,
        Param::Mb,
        Param::Mc,
        Param::Md,
        Param::Mf,
        Param::Mg,
        Param::Mh,
        Param::Mi,
        Param::Ml,
        Param::Mp,
        Param::Mr,
    ];

    pub fn letter(self) -> u8 {
        match self {
            Param::Ma => b'A',
            Param::Mb => b'B',
            Param::Mc => b'C',
            Param::Md => b'D',
            Param::Mf => b'F',
            Param::Mg => b'G',
            Param::Mh => b'H',
            Param::Mi => b'I',
            Param::Ml => b'L',
            Param::Mp => b'P',
            Param::Mr => b'R',
        }
    }

    fn from_letter(b: u8) -> Option<Param> {
        Param::ALL.into_iter().find(|p| p.letter() == b)
    }

    /// The values the controller accepts (from the manual's tables and formats).
    pub fn range(self) -> (i64, i64) {
        match self {
            Param::Ma | Param::Mc => (0, 11),
            Param::Mb => (-999, 999),
            Param::Md | Param::Mf => (0, 99),
            Param::Mg => (0, 7),
            Param::Mh => (0, 4095),
            Param::Mi => (0, 13),
            Param::Ml | Param::Mp => (0, 99_999),
            Param::Mr => (0, 6),
        }
    }
}

/// One contour frame: hold an acceleration for a number of servo interrupts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    pub interrupts: u16,
    /// Acceleration in counts/interrupt² as signed 8.16 fixed point (24 bits).
    pub accel_fx: i32,
}

impl Frame {
    pub const ACCEL_FX_MIN: i32 = -(1 << 23);
    pub const ACCEL_FX_MAX: i32 = (1 << 23) - 1;

    pub fn new(interrupts: u16, accel_fx: i32) -> Result<Self, CommandError> {
        if !(Self::ACCEL_FX_MIN..=Self::ACCEL_FX_MAX).contains(&accel_fx) {
            return Err(CommandError::OutOfRange {
                command: "D".into(),
                field: "acceleration (8.16 fixed point)",
                value: accel_fx as i64,
                min: Self::ACCEL_FX_MIN as i64,
                max: Self::ACCEL_FX_MAX as i64,
            });
        }
        Ok(Self {
            interrupts,
            accel_fx,
        })
    }

    /// Acceleration in counts per interrupt².
    pub fn accel_counts_per_int2(&self) -> f64 {
        self.accel_fx as f64 / 65536.0
    }

    /// `ttttiiffff`.
    pub fn encode(&self) -> [u8; 10] {
        let mut out = [0u8; 10];
        let text = format!(
            "{:04X}{:06X}",
            self.interrupts,
            (self.accel_fx as u32) & 0x00FF_FFFF
        );
        out.copy_from_slice(text.as_bytes());
        out
    }

    fn decode(digits: &[u8]) -> Frame {
        let v = |d: &[u8]| {
            d.iter()
                .fold(0u32, |acc, &c| acc * 16 + hex_value(c).unwrap_or(0) as u32)
        };
        let interrupts = v(&digits[0..4]) as u16;
        let raw = v(&digits[4..10]);
        // Sign-extend 24 bits.
        let accel_fx = ((raw << 8) as i32) >> 8;
        Frame {
            interrupts,
            accel_fx,
        }
    }
}

/// Every command of Appendix D.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// Axis address byte (0x01–0x08).
    Address(u8),
    /// `A`: absolute move, counts.
    Absolute(i32),
    /// `I`: incremental move, counts.
    Incremental(i32),
    /// `E`: early-ready distance, counts (0–255, default 13).
    EarlyReady(u32),
    /// `F`: maximum velocity in 0.1 % of 10 in/s (1–1000, default 250).
    MaxVelocity(u32),
    /// `O`: home offset, counts.
    HomeOffset(i32),
    /// `D`: contour frames (the zero-time terminator is implied).
    Contour(Vec<Frame>),
    /// `G`: acceleration-servo (contour) mode: execute the frames.
    Interpolate,
    /// `P`: point-to-point servo mode.
    PointToPoint,
    /// `J`: servo off.
    ServoOffJ,
    /// `R`: servo off.
    ServoOffR,
    /// `H`: home.
    Home,
    /// `Z`: define the current position as zero.
    Zero,
    /// `Mx n`: an axis parameter.
    Param(Param, i32),
    /// `Q` (immediate): output position.
    OutputPosition,
    /// `W` (immediate): output status.
    OutputStatus,
    /// `U` (immediate): synchronized ready on.
    SyncReadyOn,
    /// `V` (immediate): synchronized ready off.
    SyncReadyOff,
    /// `X` (immediate): abort.
    AbortX,
    /// `Y` (immediate): abort.
    AbortY,
}

impl Command {
    /// Immediate commands act on receipt; the rest queue behind the running one.
    pub fn is_immediate(&self) -> bool {
        matches!(
            self,
            Command::OutputPosition
                | Command::OutputStatus
                | Command::SyncReadyOn
                | Command::SyncReadyOff
                | Command::AbortX
                | Command::AbortY
        )
    }

    /// Checks ranges; the error names the command and the reason.
    pub fn validate(&self) -> Result<(), CommandError> {
        let range = |command: &str, field: &'static str, v: i64, min: i64, max: i64| {
            if (min..=max).contains(&v) {
                Ok(())
            } else {
                Err(CommandError::OutOfRange {
                    command: command.into(),
                    field,
                    value: v,
                    min,
                    max,
                })
            }
        };
        const SEVEN: i64 = 9_999_999;
        match self {
            Command::Address(a) => range("address", "axis", *a as i64, 1, 8),
            Command::Absolute(n) => range("A", "position (counts)", *n as i64, -SEVEN, SEVEN),
            Command::Incremental(n) => range("I", "distance (counts)", *n as i64, -SEVEN, SEVEN),
            Command::HomeOffset(n) => range("O", "offset (counts)", *n as i64, -SEVEN, SEVEN),
            Command::EarlyReady(n) => range("E", "distance (counts)", *n as i64, 0, 255),
            Command::MaxVelocity(n) => range("F", "velocity (0.1 % of max)", *n as i64, 1, 1000),
            Command::Param(p, n) => {
                let (lo, hi) = p.range();
                range(
                    &format!("M{}", p.letter() as char),
                    "value",
                    *n as i64,
                    lo,
                    hi,
                )
            }
            Command::Contour(frames) => {
                if frames.len() > MAX_FRAMES {
                    return Err(CommandError::TooManyFrames { max: MAX_FRAMES });
                }
                for f in frames {
                    Frame::new(f.interrupts, f.accel_fx)?;
                    if f.interrupts == 0 {
                        return Err(CommandError::Invalid {
                            command: "D".into(),
                            reason: "a zero-time frame inside the contour would end it early"
                                .into(),
                        });
                    }
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Appends the command's bytes, after validating it.
    pub fn encode(&self, out: &mut Vec<u8>) -> Result<(), CommandError> {
        self.validate()?;
        let data = |out: &mut Vec<u8>, letters: &[u8], n: i64| {
            out.extend_from_slice(letters);
            out.extend_from_slice(n.to_string().as_bytes());
            out.push(b'.');
        };
        match self {
            Command::Address(a) => out.push(*a),
            Command::Absolute(n) => data(out, b"A", *n as i64),
            Command::Incremental(n) => data(out, b"I", *n as i64),
            Command::EarlyReady(n) => data(out, b"E", *n as i64),
            Command::MaxVelocity(n) => data(out, b"F", *n as i64),
            Command::HomeOffset(n) => data(out, b"O", *n as i64),
            Command::Param(p, n) => data(out, &[b'M', p.letter()], *n as i64),
            Command::Contour(frames) => {
                out.push(b'D');
                for f in frames {
                    out.extend_from_slice(&f.encode());
                }
                out.extend_from_slice(b"0000000000");
            }
            Command::Interpolate => out.push(b'G'),
            Command::PointToPoint => out.push(b'P'),
            Command::ServoOffJ => out.push(b'J'),
            Command::ServoOffR => out.push(b'R'),
            Command::Home => out.push(b'H'),
            Command::Zero => out.push(b'Z'),
            Command::OutputPosition => out.push(b'Q'),
            Command::OutputStatus => out.push(b'W'),
            Command::SyncReadyOn => out.push(b'U'),
            Command::SyncReadyOff => out.push(b'V'),
            Command::AbortX => out.push(b'X'),
            Command::AbortY => out.push(b'Y'),
        }
        Ok(())
    }

    pub fn to_bytes(&self) -> Result<Vec<u8>, CommandError> {
        let mut v = Vec::new();
        self.encode(&mut v)?;
        Ok(v)
    }
}

/// Why a command could not be encoded or parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    #[error("unknown command {text:?}")]
    Unknown { text: String },
    #[error("command {command}: {digits} digits, at most 7 allowed")]
    TooManyDigits { command: String, digits: usize },
    #[error("command {command}: {field} {value} out of range {min}..={max}")]
    OutOfRange {
        command: String,
        field: &'static str,
        value: i64,
        min: i64,
        max: i64,
    },
    #[error("command {command}: takes no sign")]
    Unsigned { command: String },
    #[error("command {command}: {reason}")]
    Invalid { command: String, reason: String },
    #[error("command D: contour frame cut off after {digits} of 10 hex digits")]
    TruncatedFrame { digits: usize },
    #[error("command D: more than {max} frames")]
    TooManyFrames { max: usize },
    #[error("command {command}: incomplete")]
    Incomplete { command: String },
}

fn hex_value(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'A'..=b'F' => Some(c - b'A' + 10),
        b'a'..=b'f' => Some(c - b'a' + 10),
        _ => None,
    }
}

enum Parsed {
    /// More bytes are needed.
    Incomplete,
    /// Consumed this many bytes that carry no command (terminators, white space).
    Skip(usize),
    /// Consumed this many bytes, giving a command or an error.
    Done(usize, Result<Command, CommandError>),
}

fn is_address(b: u8) -> bool {
    (0x01..=0x08).contains(&b)
}

/// Parses `sign? digits{0,7}` starting at `i`; returns (value, next index).
fn parse_number(
    buf: &[u8],
    mut i: usize,
    at_eof: bool,
    name: &str,
    signed: bool,
) -> Result<Option<(i64, usize, bool)>, (usize, CommandError)> {
    let mut negative = false;
    if i < buf.len() && (buf[i] == b'-' || buf[i] == b'+') {
        if !signed {
            return Err((
                i + 1,
                CommandError::Unsigned {
                    command: name.into(),
                },
            ));
        }
        negative = buf[i] == b'-';
        i += 1;
    }
    let start = i;
    while i < buf.len() && buf[i].is_ascii_digit() {
        i += 1;
    }
    let digits = i - start;
    if digits > MAX_DIGITS {
        return Err((
            i,
            CommandError::TooManyDigits {
                command: name.into(),
                digits,
            },
        ));
    }
    let terminated = i < buf.len();
    if !terminated && !at_eof {
        return Ok(None);
    }
    let mut v: i64 = 0;
    for &d in &buf[start..i] {
        v = v * 10 + (d - b'0') as i64;
    }
    if negative {
        v = -v;
    }
    // A '.' terminator belongs to this command; any other terminator starts the next.
    let consumed_terminator = terminated && buf[i] == b'.';
    Ok(Some((
        v,
        if consumed_terminator { i + 1 } else { i },
        terminated,
    )))
}

fn parse_one(buf: &[u8], at_eof: bool) -> Parsed {
    let Some(&b) = buf.first() else {
        return Parsed::Incomplete;
    };
    if is_address(b) {
        return Parsed::Done(1, Ok(Command::Address(b)));
    }
    let simple = match b {
        b'.' | b' ' | b'\r' | b'\n' | b'\t' | 0 => return Parsed::Skip(1),
        b'G' => Some(Command::Interpolate),
        b'P' => Some(Command::PointToPoint),
        b'J' => Some(Command::ServoOffJ),
        b'R' => Some(Command::ServoOffR),
        b'H' => Some(Command::Home),
        b'Z' => Some(Command::Zero),
        b'Q' => Some(Command::OutputPosition),
        b'W' => Some(Command::OutputStatus),
        b'U' => Some(Command::SyncReadyOn),
        b'V' => Some(Command::SyncReadyOff),
        b'X' => Some(Command::AbortX),
        b'Y' => Some(Command::AbortY),
        _ => None,
    };
    if let Some(c) = simple {
        return Parsed::Done(1, Ok(c));
    }
    let data = |name: &str, start: usize, signed: bool, make: &dyn Fn(i64) -> Command| {
        match parse_number(buf, start, at_eof, name, signed) {
            Ok(None) => Parsed::Incomplete,
            Ok(Some((v, next, _))) => {
                // At most seven digits: the value always fits an i32.
                let c = make(v);
                Parsed::Done(next, c.validate().map(|()| c))
            }
            Err((next, e)) => Parsed::Done(next, Err(e)),
        }
    };
    match b {
        b'A' => data("A", 1, true, &|v| Command::Absolute(v as i32)),
        b'I' => data("I", 1, true, &|v| Command::Incremental(v as i32)),
        b'O' => data("O", 1, true, &|v| Command::HomeOffset(v as i32)),
        b'E' => data("E", 1, false, &|v| Command::EarlyReady(v as u32)),
        b'F' => data("F", 1, false, &|v| Command::MaxVelocity(v as u32)),
        b'M' => {
            let Some(&l) = buf.get(1) else {
                return if at_eof {
                    Parsed::Done(
                        1,
                        Err(CommandError::Incomplete {
                            command: "M".into(),
                        }),
                    )
                } else {
                    Parsed::Incomplete
                };
            };
            match Param::from_letter(l) {
                Some(p) => {
                    let name = format!("M{}", l as char);
                    data(&name, 2, p == Param::Mb, &|v| Command::Param(p, v as i32))
                }
                None => Parsed::Done(
                    2,
                    Err(CommandError::Unknown {
                        text: format!("M{}", (l & 0x7F) as char),
                    }),
                ),
            }
        }
        b'D' => parse_contour(buf, at_eof),
        _ => {
            let text = if b.is_ascii_graphic() {
                (b as char).to_string()
            } else {
                format!("\\x{b:02x}")
            };
            Parsed::Done(1, Err(CommandError::Unknown { text }))
        }
    }
}

fn parse_contour(buf: &[u8], at_eof: bool) -> Parsed {
    let mut frames = Vec::new();
    let mut i = 1;
    loop {
        let start = i;
        while i < buf.len() && i - start < 10 && hex_value(buf[i]).is_some() {
            i += 1;
        }
        let digits = i - start;
        let zero_time = digits >= 4 && buf[start..start + 4] == *b"0000";
        if digits == 10 {
            if zero_time {
                return Parsed::Done(i, Ok(Command::Contour(frames)));
            }
            if frames.len() == MAX_FRAMES {
                return Parsed::Done(i, Err(CommandError::TooManyFrames { max: MAX_FRAMES }));
            }
            frames.push(Frame::decode(&buf[start..i]));
            continue;
        }
        if i == buf.len() && !at_eof {
            return Parsed::Incomplete;
        }
        // The data ended: at a non-hex character, or at the end of the input.
        let consumed = if i < buf.len() && buf[i] == b'.' {
            i + 1
        } else {
            i
        };
        return if digits == 0 || zero_time {
            Parsed::Done(consumed, Ok(Command::Contour(frames)))
        } else {
            Parsed::Done(consumed, Err(CommandError::TruncatedFrame { digits }))
        };
    }
}

/// Incremental command decoder (the controller's receiving side).
#[derive(Debug, Default, Clone)]
pub struct CommandDecoder {
    buf: Vec<u8>,
}

impl CommandDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds received bytes, masked to 7 bits (a pty reads 7E2 back as 8N1).
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend(bytes.iter().map(|b| b & 0x7F));
    }

    /// The next command or error; `None` when more bytes are needed.
    pub fn next_command(&mut self) -> Option<Result<Command, CommandError>> {
        loop {
            match parse_one(&self.buf, false) {
                Parsed::Incomplete => return None,
                Parsed::Skip(n) => {
                    self.buf.drain(..n);
                }
                Parsed::Done(n, r) => {
                    self.buf.drain(..n);
                    return Some(r);
                }
            }
        }
    }

    /// Bytes held waiting for a terminator.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }
}

/// Parses a whole command string (the end of the text terminates the last command),
/// as `iarctl table raw` takes it. Every command must be valid.
pub fn parse_commands(text: &str) -> Result<Vec<Command>, CommandError> {
    let bytes = text.as_bytes();
    let mut i = 0;
    let mut out = Vec::new();
    while i < bytes.len() {
        match parse_one(&bytes[i..], true) {
            Parsed::Incomplete => break,
            Parsed::Skip(n) => i += n,
            Parsed::Done(n, r) => {
                out.push(r?);
                i += n;
            }
        }
    }
    Ok(out)
}

/// Controller status, as iar's `W` reply carries it.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct Status(pub u16);

impl Status {
    /// The commanded position is reached (within E) and nothing is queued.
    pub const READY: u16 = 1 << 0;
    pub const MOVING: u16 = 1 << 1;
    pub const HOMED: u16 = 1 << 2;
    pub const SERVO_ON: u16 = 1 << 3;
    /// Acceleration-servo (contour) mode; clear in point-to-point mode.
    pub const CONTOUR_MODE: u16 = 1 << 4;
    pub const POS_LIMIT: u16 = 1 << 5;
    pub const NEG_LIMIT: u16 = 1 << 6;
    /// Any fault: a limit reached, or a command refused.
    pub const FAULT: u16 = 1 << 7;
    /// The last command received was malformed or out of range.
    pub const COMMAND_ERROR: u16 = 1 << 8;
    pub const SYNC_READY: u16 = 1 << 9;
    pub const QUEUE_NONEMPTY: u16 = 1 << 10;
    pub const ADDRESSED: u16 = 1 << 11;
    pub const HOMING: u16 = 1 << 12;

    pub fn has(self, bit: u16) -> bool {
        self.0 & bit != 0
    }
    pub fn ready(self) -> bool {
        self.has(Self::READY)
    }
    pub fn moving(self) -> bool {
        self.has(Self::MOVING)
    }
    pub fn fault(self) -> bool {
        self.has(Self::FAULT)
    }
}

impl fmt::Debug for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names = [
            (Self::READY, "ready"),
            (Self::MOVING, "moving"),
            (Self::HOMED, "homed"),
            (Self::SERVO_ON, "servo-on"),
            (Self::CONTOUR_MODE, "contour-mode"),
            (Self::POS_LIMIT, "+limit"),
            (Self::NEG_LIMIT, "-limit"),
            (Self::FAULT, "fault"),
            (Self::COMMAND_ERROR, "command-error"),
            (Self::SYNC_READY, "sync-ready"),
            (Self::QUEUE_NONEMPTY, "queued"),
            (Self::ADDRESSED, "addressed"),
            (Self::HOMING, "homing"),
        ];
        let set: Vec<&str> = names
            .iter()
            .filter(|(b, _)| self.has(*b))
            .map(|(_, n)| *n)
            .collect();
        write!(f, "Status({:#06x}: {})", self.0, set.join(" "))
    }
}

/// What the driver expects back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplyKind {
    /// Six hex digits and CR.
    Position,
    /// Four hex digits and CR.
    Status,
}

impl ReplyKind {
    fn digits(self) -> usize {
        match self {
            ReplyKind::Position => 6,
            ReplyKind::Status => 4,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// Position in counts.
    Position(i32),
    Status(Status),
}

/// A reply line that is not what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("garbled {kind:?} reply {}", escape(.bytes))]
pub struct ReplyError {
    pub kind: ReplyKind,
    pub bytes: Vec<u8>,
}

/// Shows bytes as text with escapes, for error messages.
pub fn escape(bytes: &[u8]) -> String {
    bytes
        .iter()
        .flat_map(|b| std::ascii::escape_default(*b))
        .map(char::from)
        .collect::<String>()
}

/// The longest line accepted before giving up on finding a CR.
const MAX_LINE: usize = 16;

/// Incremental reply decoder (the driver's receiving side).
#[derive(Debug, Default)]
pub struct ReplyDecoder {
    buf: Vec<u8>,
}

impl ReplyDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds received bytes, masked to 7 bits.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend(bytes.iter().map(|b| b & 0x7F));
    }

    /// Drops everything buffered (before a new request, so stale bytes from an
    /// earlier timed-out reply cannot be taken for the answer).
    pub fn clear(&mut self) {
        self.buf.clear();
    }

    /// `Ok(None)`: incomplete. An error consumes the bad bytes, so the next call
    /// resynchronises on what follows.
    pub fn next_reply(&mut self, kind: ReplyKind) -> Result<Option<Reply>, ReplyError> {
        // Line noise before a reply: LF and NUL are skipped.
        let lead = self
            .buf
            .iter()
            .take_while(|&&b| b == b'\n' || b == 0)
            .count();
        self.buf.drain(..lead);
        let Some(cr) = self.buf.iter().position(|&b| b == b'\r') else {
            if self.buf.len() > MAX_LINE {
                let bytes: Vec<u8> = self.buf.drain(..).collect();
                return Err(ReplyError { kind, bytes });
            }
            return Ok(None);
        };
        let line: Vec<u8> = self.buf.drain(..=cr).collect();
        let body = &line[..line.len() - 1];
        let n = kind.digits();
        if body.len() != n
            || !body
                .iter()
                .all(|&c| hex_value(c).is_some() && !c.is_ascii_lowercase())
        {
            return Err(ReplyError { kind, bytes: line });
        }
        let v = body
            .iter()
            .fold(0u32, |a, &c| a * 16 + hex_value(c).unwrap_or(0) as u32);
        Ok(Some(match kind {
            ReplyKind::Position => Reply::Position(((v << 8) as i32) >> 8),
            ReplyKind::Status => Reply::Status(Status(v as u16)),
        }))
    }
}

/// `Q`'s reply for a position in counts (wrapped to 24 bits as the controller does).
pub fn encode_position(counts: i32) -> Vec<u8> {
    format!("{:06X}\r", (counts as u32) & 0x00FF_FFFF).into_bytes()
}

/// `W`'s reply.
pub fn encode_status(s: Status) -> Vec<u8> {
    format!("{:04X}\r", s.0).into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_move_decodes_to_its_frames() {
        let cmds = parse_commands("D00D001881D01FF00000000D0FE77E3000000000G").unwrap();
        assert_eq!(
            cmds,
            vec![
                Command::Contour(vec![
                    Frame {
                        interrupts: 0xD0,
                        accel_fx: 0x1881D
                    },
                    Frame {
                        interrupts: 0x1FF,
                        accel_fx: 0
                    },
                    Frame {
                        interrupts: 0xD0,
                        accel_fx: -0x1881D
                    },
                ]),
                Command::Interpolate,
            ]
        );
    }

    #[test]
    fn manual_example_frames() {
        // The manual's breakdown "0008 00 8000 / 0008 FF 8000 / 0000 00 0000": 0.5
        // counts/int² for 8 interrupts, −0.5 for 8, end. (Its run-together example
        // string has lost two digits; the breakdown is self-consistent.)
        let cmds = parse_commands("D00080080000008FF80000000000000").unwrap();
        let Command::Contour(f) = &cmds[0] else {
            panic!("{cmds:?}")
        };
        assert_eq!(f.len(), 2);
        assert_eq!((f[0].interrupts, f[0].accel_counts_per_int2()), (8, 0.5));
        assert_eq!((f[1].interrupts, f[1].accel_counts_per_int2()), (8, -0.5));
        assert_eq!(
            &Frame {
                interrupts: 8,
                accel_fx: -0x8000
            }
            .encode(),
            b"0008FF8000"
        );
    }

    #[test]
    fn encodes_listing_setup() {
        let mut out = Vec::new();
        for c in [
            Command::Address(AXIS_ADDRESS),
            Command::Param(Param::Mh, 1000),
            Command::Home,
            Command::EarlyReady(13),
            Command::MaxVelocity(250),
            Command::Param(Param::Ma, 7),
            Command::Absolute(5),
            Command::Incremental(-1234),
        ] {
            c.encode(&mut out).unwrap();
        }
        assert_eq!(out, b"\x01MH1000.HE13.F250.MA7.A5.I-1234.");
    }

    #[test]
    fn manual_examples_parse() {
        assert_eq!(
            parse_commands("A10000.").unwrap(),
            vec![Command::Absolute(10000)]
        );
        assert_eq!(
            parse_commands("A-1234.").unwrap(),
            vec![Command::Absolute(-1234)]
        );
        assert_eq!(parse_commands("E.").unwrap(), vec![Command::EarlyReady(0)]);
        assert_eq!(
            parse_commands("O-20000.").unwrap(),
            vec![Command::HomeOffset(-20000)]
        );
        assert_eq!(
            parse_commands("MA7.MA4.").unwrap(),
            vec![Command::Param(Param::Ma, 7), Command::Param(Param::Ma, 4)]
        );
        // The next command letter terminates a data command.
        assert_eq!(
            parse_commands("A5Q").unwrap(),
            vec![Command::Absolute(5), Command::OutputPosition]
        );
    }

    #[test]
    fn bad_commands_name_the_command_and_reason() {
        let e = parse_commands("K").unwrap_err();
        assert_eq!(e.to_string(), "unknown command \"K\"");
        let e = parse_commands("A12345678.").unwrap_err();
        assert_eq!(e.to_string(), "command A: 8 digits, at most 7 allowed");
        let e = parse_commands("MA12.").unwrap_err();
        assert_eq!(e.to_string(), "command MA: value 12 out of range 0..=11");
        let e = parse_commands("E-3.").unwrap_err();
        assert_eq!(e.to_string(), "command E: takes no sign");
        assert!(matches!(
            parse_commands("MZ1."),
            Err(CommandError::Unknown { .. })
        ));
        assert!(matches!(
            parse_commands("D00D0018.").unwrap_err(),
            CommandError::TruncatedFrame { digits: 7 }
        ));
        assert!(Command::MaxVelocity(0).to_bytes().is_err());
        assert!(Command::EarlyReady(256).to_bytes().is_err());
        assert!(Command::Absolute(10_000_000).to_bytes().is_err());
    }

    #[test]
    fn incremental_decoding_waits_for_terminator() {
        let mut d = CommandDecoder::new();
        d.push(b"\x01A5");
        assert_eq!(d.next_command(), Some(Ok(Command::Address(1))));
        assert_eq!(d.next_command(), None);
        d.push(b".Q");
        assert_eq!(d.next_command(), Some(Ok(Command::Absolute(5))));
        assert_eq!(d.next_command(), Some(Ok(Command::OutputPosition)));
        assert_eq!(d.next_command(), None);
        // High bits (a pty reading 7E2 as 8N1) are masked off: 'Q' | 0x80.
        d.push(&[b'Q' | 0x80]);
        assert_eq!(d.next_command(), Some(Ok(Command::OutputPosition)));
    }

    #[test]
    fn q_replies_positive_and_negative() {
        let mut d = ReplyDecoder::new();
        d.push(b"00000F\rFFFFF0\r");
        assert_eq!(
            d.next_reply(ReplyKind::Position),
            Ok(Some(Reply::Position(15)))
        );
        assert_eq!(
            d.next_reply(ReplyKind::Position),
            Ok(Some(Reply::Position(-16)))
        );
        assert_eq!(d.next_reply(ReplyKind::Position), Ok(None));
        assert_eq!(encode_position(-1), b"FFFFFF\r");
        assert_eq!(encode_position(320_000), b"04E200\r");
    }

    #[test]
    fn replies_resynchronise_after_garbage() {
        let mut d = ReplyDecoder::new();
        d.push(b"0?0\x7f1\r00A000\r");
        assert!(d.next_reply(ReplyKind::Position).is_err());
        assert_eq!(
            d.next_reply(ReplyKind::Position),
            Ok(Some(Reply::Position(0xA000)))
        );
        // Endless garbage without CR is bounded.
        d.push(&[b'Z'; 40]);
        assert!(d.next_reply(ReplyKind::Position).is_err());
        assert_eq!(d.next_reply(ReplyKind::Position), Ok(None));
        d.push(b"0003\r");
        assert_eq!(
            d.next_reply(ReplyKind::Status),
            Ok(Some(Reply::Status(Status(3))))
        );
    }
}

#[cfg(test)]
mod proptests {
    use super::*;
    use proptest::prelude::*;

    fn command() -> impl Strategy<Value = Command> {
        let seven = -9_999_999i32..=9_999_999;
        let frame = (1u16..=u16::MAX, Frame::ACCEL_FX_MIN..=Frame::ACCEL_FX_MAX).prop_map(
            |(interrupts, accel_fx)| Frame {
                interrupts,
                accel_fx,
            },
        );
        let param = proptest::sample::select(Param::ALL.to_vec())
            .prop_flat_map(|p| {
                let (lo, hi) = p.range();
                (Just(p), lo as i32..=hi as i32)
            })
            .prop_map(|(p, v)| Command::Param(p, v));
        prop_oneof![
            (1u8..=8).prop_map(Command::Address),
            seven.clone().prop_map(Command::Absolute),
            seven.clone().prop_map(Command::Incremental),
            seven.prop_map(Command::HomeOffset),
            (0u32..=255).prop_map(Command::EarlyReady),
            (1u32..=1000).prop_map(Command::MaxVelocity),
            proptest::collection::vec(frame, 0..8).prop_map(Command::Contour),
            param,
            proptest::sample::select(vec![
                Command::Interpolate,
                Command::PointToPoint,
                Command::ServoOffJ,
                Command::ServoOffR,
                Command::Home,
                Command::Zero,
                Command::OutputPosition,
                Command::OutputStatus,
                Command::SyncReadyOn,
                Command::SyncReadyOff,
                Command::AbortX,
                Command::AbortY,
            ]),
        ]
    }

    proptest! {
        #[test]
        fn encode_then_decode_returns_the_commands(cmds in proptest::collection::vec(command(), 1..12)) {
            let mut bytes = Vec::new();
            for c in &cmds {
                c.encode(&mut bytes).unwrap();
            }
            let mut d = CommandDecoder::new();
            // Byte at a time: incremental decoding must not depend on chunking.
            let mut got = Vec::new();
            for b in &bytes {
                d.push(&[*b]);
                while let Some(r) = d.next_command() {
                    got.push(r.unwrap());
                }
            }
            prop_assert_eq!(&got, &cmds);
            prop_assert_eq!(parse_commands(std::str::from_utf8(&bytes).unwrap()).unwrap(), cmds);
        }

        #[test]
        fn position_and_status_replies_round_trip(p in -(1i32 << 23)..(1i32 << 23), s: u16) {
            let mut d = ReplyDecoder::new();
            d.push(&encode_position(p));
            d.push(&encode_status(Status(s)));
            prop_assert_eq!(d.next_reply(ReplyKind::Position), Ok(Some(Reply::Position(p))));
            prop_assert_eq!(d.next_reply(ReplyKind::Status), Ok(Some(Reply::Status(Status(s)))));
        }

        #[test]
        fn any_bytes_end_in_values_or_errors(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let mut d = CommandDecoder::new();
            d.push(&bytes);
            let mut n = 0;
            while d.next_command().is_some() {
                n += 1;
                prop_assert!(n <= bytes.len());
            }
            let _ = parse_commands(&String::from_utf8_lossy(&bytes));
            let mut r = ReplyDecoder::new();
            r.push(&bytes);
            let mut n = 0;
            while !matches!(r.next_reply(ReplyKind::Position), Ok(None)) {
                n += 1;
                prop_assert!(n <= bytes.len());
            }
        }
    }
}
