//! Serves a simulated controller over any [`Transport`] in real time: a pseudo-
//! terminal for `iarctl table-sim` and the daemon's simulated lab, an in-memory pipe
//! for in-process use. The same loop for both.

use super::link::LinkTiming;
use super::sim::{Controller, SimConfig, TrueState};
use super::transport::Transport;
use super::units::{CHAR_TIME_S, SERVO_INTERRUPT_S};
use std::io;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimOptions {
    pub config: SimConfig,
    /// Model 9600-baud 7E2 character time (1.146 ms per character each way).
    pub char_timing: bool,
}

/// A running simulated controller.
pub struct SimHandle {
    controller: Arc<Mutex<Controller>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<io::Result<()>>>,
}

fn lock(c: &Mutex<Controller>) -> MutexGuard<'_, Controller> {
    c.lock().unwrap_or_else(|e| e.into_inner())
}

impl SimHandle {
    /// The table's true motion now.
    pub fn true_state(&self) -> TrueState {
        lock(&self.controller).true_state()
    }

    /// Runs `f` on the controller (for inspection in tests and the simulated lab).
    pub fn with_controller<R>(&self, f: impl FnOnce(&Controller) -> R) -> R {
        f(&lock(&self.controller))
    }

    /// Whether the serving loop has ended (its transport closed or failed).
    pub fn finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops serving and closes the transport; returns how the loop ended.
    pub fn stop(mut self) -> io::Result<()> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(io::Error::other("table simulator thread panicked")),
            None => Ok(()),
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The acceleration the servo applied during one interrupt, published for the
/// simulated accelerometer.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrajectoryPoint {
    pub interrupt: u64,
    pub accel_in_s2: f64,
    /// The velocity at the end of the interrupt.
    pub velocity_in_s: f64,
}

/// Interrupts the serving loop publishes ahead of the servo (≈255 ms; 127 ms was
/// shorter than the 136 ms stalls this VM showed in a 10-minute run): the simulated
/// accelerometer, reading the table from the real-time sampling thread, finds its
/// instant already published unless the serving thread has been starved for longer
/// than this plus the DAS's delay.
pub const PREDICT_AHEAD_INTERRUPTS: u64 = 512;

/// Slots on the board: ≈1.02 s of interrupts.
pub const BOARD_SLOTS: usize = 2048;

#[derive(Debug)]
struct Slot {
    seq: AtomicU64,
    interrupt: AtomicU64,
    accel_bits: AtomicU64,
    velocity_bits: AtomicU64,
}

/// The table's trajectory by interrupt, published ahead of time: one writer (the
/// serving loop), readers that never wait or lock (a seqlock per slot). A slot holds
/// the latest prediction for its interrupt; a prediction is exact, because the
/// controller's future is determined by its state until it receives bytes, and the
/// serving loop re-predicts from the real controller whenever it does (the real one
/// is always stepped through the elapsed interrupts *before* it acts on new bytes).
#[derive(Debug)]
pub struct TrajectoryBoard {
    slots: Box<[Slot]>,
}

impl Default for TrajectoryBoard {
    fn default() -> Self {
        Self {
            slots: (0..BOARD_SLOTS)
                .map(|_| Slot {
                    seq: AtomicU64::new(0),
                    interrupt: AtomicU64::new(u64::MAX),
                    accel_bits: AtomicU64::new(0),
                    velocity_bits: AtomicU64::new(0),
                })
                .collect(),
        }
    }
}

impl TrajectoryBoard {
    /// Single writer.
    pub fn publish(&self, p: TrajectoryPoint) {
        let slot = &self.slots[(p.interrupt % BOARD_SLOTS as u64) as usize];
        let s = slot.seq.load(Ordering::Relaxed);
        slot.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        slot.interrupt.store(p.interrupt, Ordering::Relaxed);
        slot.accel_bits
            .store(p.accel_in_s2.to_bits(), Ordering::Relaxed);
        slot.velocity_bits
            .store(p.velocity_in_s.to_bits(), Ordering::Relaxed);
        slot.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The published point for `interrupt`: found, not yet published, or gone (its
    /// slot already holds a later interrupt: the reader is more than
    /// [`BOARD_SLOTS`] interrupts behind). Wait-free for the reader except for a retry
    /// while the writer is inside the same slot.
    pub fn read(&self, interrupt: u64) -> Lookup {
        let slot = &self.slots[(interrupt % BOARD_SLOTS as u64) as usize];
        loop {
            let s1 = slot.seq.load(Ordering::Acquire);
            if s1 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let k = slot.interrupt.load(Ordering::Relaxed);
            let a = slot.accel_bits.load(Ordering::Relaxed);
            let v = slot.velocity_bits.load(Ordering::Relaxed);
            std::sync::atomic::fence(Ordering::Acquire);
            if slot.seq.load(Ordering::Relaxed) != s1 {
                continue;
            }
            return match k {
                k if k == interrupt => Lookup::Found(TrajectoryPoint {
                    interrupt: k,
                    accel_in_s2: f64::from_bits(a),
                    velocity_in_s: f64::from_bits(v),
                }),
                u64::MAX => Lookup::NotYet,
                k if k < interrupt => Lookup::NotYet,
                _ => Lookup::Gone,
            };
        }
    }
}

/// What [`TrajectoryBoard::read`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lookup {
    Found(TrajectoryPoint),
    NotYet,
    Gone,
}

fn point_of(c: &Controller) -> TrajectoryPoint {
    let st = c.true_state();
    TrajectoryPoint {
        interrupt: c.interrupts() - 1,
        accel_in_s2: st.accel_in_s2,
        velocity_in_s: st.velocity_in_s,
    }
}

/// Faults the serving loop injects on request (the simulated lab's drills): set by
/// any thread, acted on by the serving loop at its next turn.
#[derive(Debug, Default)]
pub struct LineFaults {
    state: Mutex<LineFaultState>,
}

#[derive(Debug, Default)]
struct LineFaultState {
    /// The controller neither hears nor answers until this servo time.
    silent_until_s: f64,
    /// Line noise: bytes both ends receive.
    garbage: Vec<u8>,
    reset: bool,
    limit: Option<bool>,
}

impl LineFaults {
    fn with<R>(&self, f: impl FnOnce(&mut LineFaultState) -> R) -> R {
        f(&mut self.state.lock().unwrap_or_else(|e| e.into_inner()))
    }
    /// Silence for `duration_s` from servo time `now_s`.
    pub fn silence(&self, now_s: f64, duration_s: f64) {
        self.with(|s| s.silent_until_s = s.silent_until_s.max(now_s + duration_s));
    }
    /// Line noise toward the driver.
    pub fn garbage(&self, bytes: &[u8]) {
        self.with(|s| s.garbage.extend_from_slice(bytes));
    }
    /// A controller processor reset.
    pub fn reset(&self) {
        self.with(|s| s.reset = true);
    }
    /// A limit switch trip (`positive`: the + switch).
    pub fn limit(&self, positive: bool) {
        self.with(|s| s.limit = Some(positive));
    }
}

/// Starts serving a fresh controller over `transport` on its own thread.
pub fn spawn<T: Transport + 'static>(transport: T, options: SimOptions) -> SimHandle {
    spawn_with(transport, options, Instant::now(), None, None)
}

/// As [`spawn`], with the servo's clock starting at `epoch` and every interrupt's
/// acceleration pushed to `trajectory` (dropped, not waited for, when it is full).
pub fn spawn_with<T: Transport + 'static>(
    transport: T,
    options: SimOptions,
    epoch: Instant,
    trajectory: Option<Arc<TrajectoryBoard>>,
    faults: Option<Arc<LineFaults>>,
) -> SimHandle {
    let controller = Arc::new(Mutex::new(Controller::new(options.config.clone())));
    let stop = Arc::new(AtomicBool::new(false));
    let (c, s) = (controller.clone(), stop.clone());
    let thread = std::thread::Builder::new()
        .name("table-sim".into())
        .spawn(move || {
            serve_with(
                transport,
                &c,
                options.char_timing,
                &s,
                epoch,
                trajectory,
                faults.as_deref(),
            )
        })
        .expect("spawning a thread");
    SimHandle {
        controller,
        stop,
        thread: Some(thread),
    }
}

/// The serving loop: steps the controller to wall-clock time, passes bytes through
/// the line model, and ends on `stop`, end of stream or a transport error.
pub fn serve<T: Transport>(
    port: T,
    controller: &Mutex<Controller>,
    char_timing: bool,
    stop: &AtomicBool,
) -> io::Result<()> {
    serve_with(
        port,
        controller,
        char_timing,
        stop,
        Instant::now(),
        None,
        None,
    )
}

/// The serving loop with the servo clock's epoch and an optional trajectory output.
pub fn serve_with<T: Transport>(
    mut port: T,
    controller: &Mutex<Controller>,
    char_timing: bool,
    stop: &AtomicBool,
    start: Instant,
    trajectory: Option<Arc<TrajectoryBoard>>,
    faults: Option<&LineFaults>,
) -> io::Result<()> {
    let mut link = LinkTiming::new(if char_timing { CHAR_TIME_S } else { 0.0 });
    let mut buf = [0u8; 256];
    let idle = Duration::from_millis(1);
    let mut timeout_set = None;
    // The copy run ahead for the board, and whether it must be re-made from the real
    // controller (after bytes, an injected fault, or at the start).
    let mut predictor: Option<Controller> = None;
    while !stop.load(Ordering::Relaxed) {
        // Wait for input, or until the next character completes on the line.
        let now = start.elapsed().as_secs_f64();
        let wait = match link.next_event_s() {
            Some(t) if t > now => Duration::from_secs_f64(t - now).min(idle),
            Some(_) => Duration::ZERO,
            None => idle,
        };
        if wait < idle {
            std::thread::sleep(wait);
            if timeout_set != Some(Duration::ZERO) {
                port.set_read_timeout(Duration::ZERO)?;
                timeout_set = Some(Duration::ZERO);
            }
        } else if timeout_set != Some(idle) {
            port.set_read_timeout(idle)?;
            timeout_set = Some(idle);
        }
        let incoming = match port.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(n) => &buf[..n],
            Err(e) if super::transport::no_data_yet(&e) => &[],
            Err(e) => return Err(e),
        };
        let now = start.elapsed().as_secs_f64();
        let mut silent = false;
        let mut noise = Vec::new();
        let mut reset = false;
        let mut limit = None;
        if let Some(f) = faults {
            f.with(|s| {
                silent = now < s.silent_until_s;
                noise = std::mem::take(&mut s.garbage);
                reset = std::mem::take(&mut s.reset);
                limit = s.limit.take();
            });
        }
        if !noise.is_empty() {
            port.write_all(&noise)?;
            port.flush()?;
        }
        // A silent controller hears nothing.
        link.send_in(now, if silent { &[] } else { incoming });
        let out = {
            let mut c = lock(controller);
            // Catch the servo up to now before acting on what arrived (bytes and
            // injected faults alike), so what was predicted for the elapsed
            // interrupts is what happened.
            let due = (now / SERVO_INTERRUPT_S) as u64;
            while c.interrupts() < due {
                c.step();
                // Past the prediction's reach (the loop was starved): publish as it goes.
                if let Some(board) = &trajectory {
                    let ahead = predictor.as_ref().map_or(0, |p| p.interrupts());
                    if c.interrupts() > ahead {
                        board.publish(point_of(&c));
                    }
                }
            }
            if reset {
                c.reset_cpu();
            }
            // Line noise reaches the controller too (a stray address byte deselects it).
            if !noise.is_empty() {
                c.receive(&noise);
            }
            if let Some(positive) = limit {
                c.trip_limit(positive);
            }
            let mut changed = reset || limit.is_some() || !noise.is_empty();
            let received = link.received(now);
            if !received.is_empty() {
                c.receive(&received);
                changed = true;
            }
            if let Some(board) = &trajectory {
                if changed || predictor.is_none() {
                    predictor = Some(c.clone());
                }
                if let Some(p) = predictor.as_mut() {
                    while p.interrupts() < c.interrupts() + PREDICT_AHEAD_INTERRUPTS {
                        p.step();
                        board.publish(point_of(p));
                    }
                    // Replies the copy would send are not the line's.
                    let _ = p.take_output();
                }
            }
            let out = c.take_output();
            if silent { Vec::new() } else { out }
        };
        link.send_out(now, &out);
        let sent = link.sent(now);
        if !sent.is_empty() {
            port.write_all(&sent)?;
            port.flush()?;
        }
    }
    Ok(())
}
