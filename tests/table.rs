//! The table end to end: the driver against the simulated controller over a
//! pseudo-terminal (`TTYPort::pair()`) and over the in-memory pipe; the driver
//! against scripted byte streams for garbled, partial and missing replies; and
//! `iarctl table` / `iarctl table-sim` through their command lines.

mod common;

use common::iarctl;

use iar::table::driver::{DriverConfig, STANDARD_MOVE, Table, TableError, parse_contour};
use iar::table::protocol::{AXIS_ADDRESS, Command, Status};
use iar::table::server::{self, SimHandle, SimOptions};
use iar::table::transport::{Transport, pipe};
use iar::table::units::{COUNTS_PER_INCH, SERVO_INTERRUPT_S, ma_to_decel_in_s2};
use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Records everything written, for checking bytes on the wire.
struct Recording<T> {
    inner: T,
    written: Arc<Mutex<Vec<u8>>>,
}

impl<T: Read> Read for Recording<T> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.inner.read(buf)
    }
}

impl<T: Write> Write for Recording<T> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.written.lock().unwrap().extend_from_slice(buf);
        self.inner.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

impl<T: Transport> Transport for Recording<T> {
    fn set_read_timeout(&mut self, t: Duration) -> io::Result<()> {
        self.inner.set_read_timeout(t)
    }
}

type Wire = Arc<Mutex<Vec<u8>>>;

/// A simulated table and a driver for it, over the named link.
fn lab(link: &str) -> (Table<Box<dyn Transport>>, SimHandle, Wire) {
    let written = Wire::default();
    let (ours, sim): (Box<dyn Transport>, SimHandle) = match link {
        "pty" => {
            let (master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
            (
                Box::new(slave),
                server::spawn(master, SimOptions::default()),
            )
        }
        _ => {
            let (a, b) = pipe();
            (Box::new(a), server::spawn(b, SimOptions::default()))
        }
    };
    let rec = Recording {
        inner: ours,
        written: written.clone(),
    };
    let t = Table::new(Box::new(rec) as Box<dyn Transport>, DriverConfig::default());
    (t, sim, written)
}

const LINKS: [&str; 2] = ["pty", "pipe"];
const WAIT: Duration = Duration::from_secs(30);

#[test]
fn setup_sequence_homes_the_axis() {
    for link in LINKS {
        let (mut t, sim, wire) = lab(link);
        t.setup().unwrap();
        // The listing's sequence: axis address 0x01, MH, H, E, F, MA, each ended by '.'
        // (H takes no data).
        assert_eq!(
            &wire.lock().unwrap()[..],
            b"\x01MH1000.HE13.F1000.MA7.",
            "{link}"
        );
        let s = t.wait_until_ready(WAIT).unwrap();
        assert!(s.has(Status::HOMED), "{link}: {s:?}");
        assert_eq!(t.position_counts().unwrap(), 0);
        // Home switch of the default simulated axis: 0.25 in.
        assert!((sim.true_state().position_in - 0.25).abs() < 1e-12);
    }
}

#[test]
fn a5_goes_back_to_the_start() {
    for link in LINKS {
        let (mut t, _sim, _) = lab(link);
        t.send(&[
            Command::Address(AXIS_ADDRESS),
            Command::MaxVelocity(1000),
            Command::Absolute(5),
        ])
        .unwrap();
        t.wait_until_ready(WAIT).unwrap();
        assert_eq!(t.position_counts().unwrap(), 5, "{link}");
    }
}

#[test]
fn standard_contour_distance_and_duration() {
    // Derived from the frames by hand: 0x00D0 = 208 interrupts at a = 0x01881D/65536 =
    // 1.53169 counts/int², 0x01FF = 511 coasting, 208 at −a (0xFE77E3 = −0x01881D).
    // With the acceleration constant inside each interrupt, the distance is
    // ½a·208² + (208a)·511 + (208a·208 − ½a·208²) = 208·719·a = 229 067.68 counts =
    // 3.579182 in, and the duration 927 × 0.498 ms = 0.4616 s. (The report's logs:
    // 3.57917 in per move, e.g. 7.15834 in for two.)
    let a = 0x01881D as f64 / 65536.0;
    let counts = 208.0 * 719.0 * a;
    for link in LINKS {
        let (mut t, sim, _) = lab(link);
        t.send(&[Command::Address(AXIS_ADDRESS)]).unwrap();
        let before = sim.true_state().position_in;
        let q_before = t.position_counts().unwrap();
        t.contour(parse_contour(STANDARD_MOVE).unwrap()).unwrap();
        t.wait_until_ready(WAIT).unwrap();
        let moved_in = sim.true_state().position_in - before;
        assert!(
            (moved_in - counts / COUNTS_PER_INCH).abs() < 1e-9,
            "{link}: {moved_in}"
        );
        let q_after = t.position_counts().unwrap();
        assert_eq!(
            q_after - q_before,
            counts.floor() as i32,
            "{link}: encoder counts"
        );
        let interrupts = sim
            .with_controller(|c| c.last_contour_interrupts())
            .unwrap();
        assert_eq!(interrupts, 927);
        assert!((interrupts as f64 * SERVO_INTERRUPT_S - 0.461_646).abs() < 1e-9);
    }
}

#[test]
fn q_reports_positive_and_negative_positions() {
    for link in LINKS {
        let (mut t, _sim, _) = lab(link);
        t.setup().unwrap();
        t.wait_until_ready(WAIT).unwrap();
        t.move_absolute_in(-0.1).unwrap();
        t.wait_until_ready(WAIT).unwrap();
        assert_eq!(t.position_counts().unwrap(), -6400, "{link}");
        assert!((t.position_in().unwrap() + 0.1).abs() < 1e-12);
        t.move_absolute_in(2.0).unwrap();
        t.wait_until_ready(WAIT).unwrap();
        assert_eq!(t.position_in().unwrap(), 2.0);
    }
}

#[test]
fn abort_mid_move_stops_within_the_deceleration_distance() {
    for link in LINKS {
        let (mut t, sim, _) = lab(link);
        t.send(&[
            Command::Address(AXIS_ADDRESS),
            Command::MaxVelocity(1000),
            Command::Param(iar::table::protocol::Param::Ma, 7),
        ])
        .unwrap();
        t.move_absolute_in(10.0).unwrap();
        let deadline = Instant::now() + WAIT;
        while sim.true_state().velocity_in_s < 9.9 {
            assert!(
                Instant::now() < deadline,
                "{link}: never reached full speed"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        let at = sim.true_state();
        t.abort().unwrap();
        t.wait_until_ready(WAIT).unwrap();
        let end = sim.true_state();
        // From v the MA7 deceleration (1/4 g = 96.6 in/s²) stops in v²/(2a) = 0.52 in; the
        // X reaches the simulator a few milliseconds after `at` was read, at up to v.
        let d = at.velocity_in_s.powi(2) / (2.0 * ma_to_decel_in_s2(7));
        let travelled = end.position_in - at.position_in;
        assert!(
            travelled <= d + at.velocity_in_s * 0.05,
            "{link}: {travelled} > {d}"
        );
        assert!(
            end.position_in < 1.0 + 9.0,
            "{link}: it went on to the target"
        );
        assert_eq!(end.velocity_in_s, 0.0);
    }
}

#[test]
fn a_move_past_the_limit_faults() {
    for link in LINKS {
        let (mut t, sim, _) = lab(link);
        t.send(&[Command::Address(AXIS_ADDRESS), Command::MaxVelocity(1000)])
            .unwrap();
        t.move_absolute_in(13.0).unwrap(); // the travel ends at 12 in
        match t.wait_until_ready(WAIT) {
            Err(TableError::Fault(s)) => assert!(s.has(Status::POS_LIMIT), "{link}: {s:?}"),
            other => panic!("{link}: {other:?}"),
        }
        assert!((sim.true_state().position_in - 12.0).abs() < 1e-9);
    }
}

#[test]
fn closing_the_line_mid_move_is_disconnected() {
    for link in LINKS {
        let (mut t, sim, _) = lab(link);
        t.send(&[Command::Address(AXIS_ADDRESS)]).unwrap();
        t.contour(parse_contour(STANDARD_MOVE).unwrap()).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        sim.stop().unwrap();
        let r = t.wait_until_ready(WAIT);
        assert!(
            matches!(r, Err(TableError::Disconnected(_))),
            "{link}: {r:?}"
        );
        assert!(matches!(t.position_in(), Err(TableError::Disconnected(_))));
    }
}

/// A controller that answers each request from a script of byte chunks.
struct Scripted {
    replies: VecDeque<Vec<u8>>,
    inbox: VecDeque<u8>,
}

impl Read for Scripted {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.inbox.is_empty() {
            return Err(io::ErrorKind::TimedOut.into());
        }
        let n = buf.len().min(self.inbox.len());
        for (d, s) in buf.iter_mut().zip(self.inbox.drain(..n)) {
            *d = s;
        }
        Ok(n)
    }
}

impl Write for Scripted {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if buf.contains(&b'Q') || buf.contains(&b'W') {
            if let Some(r) = self.replies.pop_front() {
                self.inbox.extend(r);
            }
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Transport for Scripted {
    fn set_read_timeout(&mut self, _: Duration) -> io::Result<()> {
        Ok(())
    }
}

fn scripted(replies: &[&[u8]], retries: u32) -> Table<Scripted> {
    let s = Scripted {
        replies: replies.iter().map(|r| r.to_vec()).collect(),
        inbox: VecDeque::new(),
    };
    Table::new(
        s,
        DriverConfig {
            retries,
            reply_timeout: Duration::from_millis(20),
            ..DriverConfig::default()
        },
    )
}

#[test]
fn garbled_partial_and_missing_replies_are_typed_and_recovered_from() {
    // Garbled, then a good reply: the driver reports Garbled, then reads on.
    let mut t = scripted(&[b"0?0\x7f1\r", b"00000F\r"], 0);
    assert!(matches!(t.position_counts(), Err(TableError::Garbled(_))));
    assert_eq!(t.position_counts().unwrap(), 15);
    // Partial (no CR): a timeout, and the fragment does not poison the next reply.
    let mut t = scripted(&[b"0000", b"FFFFF0\r"], 0);
    assert!(matches!(
        t.position_counts(),
        Err(TableError::Timeout { .. })
    ));
    assert_eq!(t.position_counts().unwrap(), -16);
    // Missing: a timeout naming the request.
    let mut t = scripted(&[], 0);
    let e = t.position_counts().unwrap_err();
    assert!(matches!(e, TableError::Timeout { what: "Q", .. }), "{e}");
    // With retries the driver rides over one bad reply.
    let mut t = scripted(&[b"\x00\x00zz\r", b"000010\r"], 3);
    assert_eq!(t.position_counts().unwrap(), 16);
    // An implausible position (8388607 counts = 131 in) is retried, then refused.
    let mut t = scripted(&[&b"7FFFFF\r"[..]; 4], 3);
    assert!(matches!(
        t.position_in(),
        Err(TableError::OutOfRange { .. })
    ));
    // A status word with high bits set (parity on an 8N1 read) is masked to 7 bits.
    let mut t = scripted(&[&[b'0' | 0x80, b'8', b'0', b'9', b'\r']], 0);
    assert_eq!(t.status().unwrap(), Status(0x0809));
}

#[test]
fn invalid_commands_are_never_sent() {
    let mut t = scripted(&[], 0);
    for bad in [
        Command::MaxVelocity(0),
        Command::EarlyReady(300),
        Command::Absolute(10_000_000),
    ] {
        assert!(matches!(t.send(&[bad]), Err(TableError::Command(_))));
    }
    assert!(t.move_absolute_in(200.0).is_err());
    assert!(t.move_absolute_in(f64::NAN).is_err());
}

#[test]
fn iarctl_table_standard_move_on_the_in_process_simulator() {
    let out = iarctl(&["table", "--port", "sim", "standard-move"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let value = |key: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("{key} in {text}"))
            .trim()
            .parse()
            .unwrap()
    };
    // 229 067 whole encoder counts of the 229 067.68 moved.
    assert_eq!(
        value("distance_in:"),
        (229_067.0 / 64_000.0 * 1e6_f64).round() / 1e6
    );
    assert_eq!(value("frames_distance_in:"), 3.579182);
    assert_eq!(value("frames_duration_s:"), 0.4616);
    assert!(value("duration_s:") >= 0.4616);
}

#[test]
fn iarctl_table_raw_refuses_bad_commands_before_sending() {
    for (cmd, reason) in [
        ("K", "unknown command"),
        ("A12345678.", "8 digits"),
        ("MA12.", "out of range"),
        ("D00D0018.", "cut off"),
    ] {
        let out = iarctl(&["table", "--port", "/nonexistent/tty", "raw", cmd]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {err}");
        assert!(err.contains(cmd) && err.contains(reason), "{cmd}: {err}");
    }
    let out = iarctl(&["table", "--port", "/nonexistent/tty", "position"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/tty"));
}

#[test]
fn iarctl_table_sim_serves_a_pty_that_iarctl_table_drives() {
    use std::io::BufRead;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args(["table-sim"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let path = line.trim().to_string();
    assert!(path.starts_with("/dev/"), "{path}");
    let out = iarctl(&["table", "--port", &path, "move-abs", "2.5"]);
    let pos = iarctl(&["table", "--port", &path, "position"]);
    child.kill().unwrap();
    let _ = child.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&pos.stdout).contains("counts: 160000"),
        "{}",
        String::from_utf8_lossy(&pos.stdout)
    );
}

#[test]
fn the_driver_resynchronises_after_silence_with_bounded_retries() {
    use std::sync::atomic::Ordering::Relaxed;
    // One silent request, then an answer: one resynchronisation, the value read.
    let mut t = scripted(&[b"", b"00000F\r"], 3);
    assert_eq!(t.position_counts().unwrap(), 15);
    let st = t.stats();
    assert_eq!(
        (st.resyncs.load(Relaxed), st.failures.load(Relaxed)),
        (1, 0)
    );
    // Silence throughout: every retry resynchronises, then a typed timeout, counted.
    let mut t = scripted(&[], 3);
    let t0 = Instant::now();
    assert!(matches!(
        t.status(),
        Err(TableError::Timeout { what: "W", .. })
    ));
    let st = t.stats();
    assert_eq!(
        (st.resyncs.load(Relaxed), st.failures.load(Relaxed)),
        (3, 1)
    );
    // Bounded: 4 attempts × 20 ms plus backoff 5 + 10 + 20 ms (and scheduling).
    assert!(t0.elapsed() >= Duration::from_millis(4 * 20 + 35));
}

#[test]
fn a_stray_address_byte_or_a_controller_reset_costs_one_retry_not_the_link() {
    use iar::table::server::LineFaults;
    use std::sync::atomic::Ordering::Relaxed;
    for link in LINKS {
        let (mut t, _sim, wire) = lab(link);
        t.send(&[Command::Address(AXIS_ADDRESS)]).unwrap();
        t.status().unwrap();
        // Address 5 deselects axis 1: the next W goes unanswered, the driver drains,
        // re-addresses (0x01 on the wire) and asks again.
        t.send(&[Command::Address(5)]).unwrap();
        wire.lock().unwrap().clear();
        let s = t.status().unwrap();
        assert!(s.has(Status::ADDRESSED), "{link}: {s:?}");
        assert_eq!(t.stats().resyncs.load(Relaxed), 1, "{link}");
        let w = wire.lock().unwrap().clone();
        assert_eq!(w, b"W\x01W", "{link}: {w:?}");
    }
    // A controller reset (through the serving loop's fault switch): re-addressed, it
    // answers again, not homed.
    let (a, b) = pipe();
    let faults = Arc::new(LineFaults::default());
    let _sim = server::spawn_with(
        b,
        SimOptions::default(),
        Instant::now(),
        None,
        Some(faults.clone()),
    );
    let mut t = Table::new(a, DriverConfig::default());
    t.send(&[Command::Address(AXIS_ADDRESS), Command::Home])
        .unwrap();
    assert!(t.wait_until_ready(WAIT).unwrap().has(Status::HOMED));
    faults.reset();
    std::thread::sleep(Duration::from_millis(20));
    let s = t.status().unwrap();
    assert!(!s.has(Status::HOMED) && s.has(Status::ADDRESSED), "{s:?}");
    assert_eq!(t.stats().resyncs.load(Relaxed), 1);
}

#[test]
fn the_trajectory_board_holds_the_motion_published_ahead_exactly() {
    use iar::table::server::{Lookup, PREDICT_AHEAD_INTERRUPTS, TrajectoryBoard};
    let board = Arc::new(TrajectoryBoard::default());
    let (a, b) = pipe();
    let epoch = Instant::now();
    let sim = server::spawn_with(b, SimOptions::default(), epoch, Some(board.clone()), None);
    let mut t = Table::new(a, DriverConfig::default());
    t.send(&[Command::Address(AXIS_ADDRESS)]).unwrap();
    t.wait_until_ready(WAIT).unwrap();
    // Ahead: an interrupt ≈100 ms in the future is already on the board.
    let now_k = (epoch.elapsed().as_secs_f64() / SERVO_INTERRUPT_S) as u64;
    assert!(matches!(
        board.read(now_k + PREDICT_AHEAD_INTERRUPTS / 2),
        Lookup::Found(_)
    ));
    t.contour(parse_contour(STANDARD_MOVE).unwrap()).unwrap();
    t.wait_until_ready(WAIT).unwrap();
    let end_k = sim.with_controller(|c| c.interrupts());
    // The move (927 interrupts) lies within the board's last second: integrate what
    // the board says the table did, interrupt by interrupt (constant acceleration in
    // each: displacement (v_end − a·dt/2)·dt).
    let (mut x_in, mut v_max, mut moved) = (0.0, 0.0f64, 0u32);
    for k in end_k.saturating_sub(1500)..end_k {
        let Lookup::Found(p) = board.read(k) else {
            panic!("interrupt {k} missing")
        };
        x_in += (p.velocity_in_s - p.accel_in_s2 * SERVO_INTERRUPT_S / 2.0) * SERVO_INTERRUPT_S;
        v_max = v_max.max(p.velocity_in_s.abs());
        moved += (p.velocity_in_s != 0.0) as u32;
    }
    // The frames' distance by hand: 208·719·(0x1881D/65536) counts = 229 067.68 counts.
    let want_in = 208.0 * 719.0 * (0x1881D as f64 / 65536.0) / COUNTS_PER_INCH;
    assert!((x_in - want_in).abs() < 1e-6, "{x_in} vs {want_in}");
    assert!((v_max - 9.996).abs() < 1e-3, "{v_max}");
    assert_eq!(
        moved,
        927 - 1,
        "interrupts with motion (the last ends at rest)"
    );
    // An interrupt more than the board's length behind is reported gone, not waited for.
    std::thread::sleep(Duration::from_millis(1200));
    assert_eq!(board.read(1), Lookup::Gone);
}
