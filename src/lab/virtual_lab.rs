//! The simulated lab in virtual time: the table controller, the emulated AD1170 card
//! (or the modern DAS), the QA2000 model and the position engine, stepped
//! deterministically on one thread, as fast as the CPU allows.
//!
//! The pieces are the live lab's own — [`Controller`], [`EmulatedCard`] behind the
//! register-level [`Ad1170Das`] driver, [`ModernDas`], [`Engine`], and the table's
//! serial driver [`Table`] — only the clock differs:
//!
//! - Time is the DAS's sample clock. Reading a sample runs the card (or the modern
//!   converter) to that sample's instant; its accelerometer asks the table for the
//!   acceleration at each analog step, and the controller is stepped, one servo
//!   interrupt at a time, up to that instant ([`ControllerMotion`]).
//! - The serial line ([`VirtualLine`]) hands written bytes to the controller at the
//!   current instant and gives its replies back at once (no character time); the
//!   driver over it runs on a [`VirtualClock`] (a reply never comes late, and a wait
//!   for one that never comes advances the driver's clock at once), so nothing in
//!   the lab reads the wall clock.
//! - Waiting is stepping: "wait 2 s" is 2·fs samples through the pipeline; "until the
//!   move ends" polls `W` between samples.
//!
//! Invariant: a session from one seed and one sequence of calls is bit-identical
//! every time (tested).

use crate::das::DasProfile;
use crate::das::{Das, DasError, DasInfo};
use crate::engine::{Engine, EngineCommand, EngineConfig, Estimate};
use crate::sensor::Qa2000Params;
use crate::sensor::analog::AnalogParams;
use crate::sensor::motion::MotionSource;
use crate::table::clock::VirtualClock;
use crate::table::driver::{DriverConfig, Table, TableError};
use crate::table::protocol::Status;
use crate::table::sim::{Controller, SimConfig, TrueState};
use crate::table::transport::Transport;
use crate::table::units::{COUNTS_PER_INCH, SERVO_INTERRUPT_S};
use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// The controller and the line's pending output, shared on one thread by the
/// accelerometer and the serial line (the mutex is never contended).
struct World {
    controller: Controller,
    out: VecDeque<u8>,
}

type Shared = Arc<Mutex<World>>;

fn lock(w: &Shared) -> MutexGuard<'_, World> {
    w.lock().unwrap_or_else(|e| e.into_inner())
}

/// The table's true acceleration as the accelerometer feels it: the controller is
/// stepped to the instant asked for (times never decrease).
///
/// The servo's acceleration is constant within each 0.498 ms interrupt and jumps
/// between them. Sampling it at the front end's steps (0.1 ms) and interpolating,
/// as the analog model's first-order hold does, misplaces each jump by up to half a
/// step: ±a·h/2 of velocity per jump, 5 mm/s for the standard move's 96 in/s² — a
/// velocity error left after a move that ends at rest. So this returns the *mean*
/// acceleration since the previous query, Δv/Δt from the exact piecewise-linear
/// velocity: the interpolated input then integrates to the true change of velocity.
pub struct ControllerMotion {
    world: Shared,
    last: Option<(f64, f64)>,
}

impl ControllerMotion {
    fn new(world: Shared) -> Self {
        Self { world, last: None }
    }
}

impl MotionSource for ControllerMotion {
    fn accel_in_s2(&mut self, t_s: f64) -> f64 {
        // Interrupt k covers [k·T, (k+1)·T); its acceleration is known once it ran.
        let k = (t_s / SERVO_INTERRUPT_S).floor().max(0.0) as u64;
        let mut w = lock(&self.world);
        while w.controller.interrupts() <= k {
            w.controller.step();
        }
        let st = w.controller.true_state();
        // The velocity at t: the end of interrupt k less what its acceleration adds
        // between t and that end.
        let v = st.velocity_in_s - st.accel_in_s2 * (st.time_s - t_s);
        let a = match self.last {
            Some((t0, v0)) if t_s > t0 => (v - v0) / (t_s - t0),
            _ => st.accel_in_s2,
        };
        self.last = Some((t_s, v));
        a
    }
}

/// The serial line to the simulated controller in virtual time.
pub struct VirtualLine(Shared);

impl io::Read for VirtualLine {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let mut w = lock(&self.0);
        if w.out.is_empty() {
            let o = w.controller.take_output();
            w.out.extend(o);
        }
        if w.out.is_empty() {
            // Nothing more will arrive until the lab is stepped.
            return Err(io::ErrorKind::WouldBlock.into());
        }
        let n = buf.len().min(w.out.len());
        for (slot, b) in buf.iter_mut().zip(w.out.drain(..n)) {
            *slot = b;
        }
        Ok(n)
    }
}

impl io::Write for VirtualLine {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        lock(&self.0).controller.receive(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Transport for VirtualLine {
    fn set_read_timeout(&mut self, _timeout: Duration) -> io::Result<()> {
        Ok(())
    }
}

/// What a virtual lab is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct VirtualLabConfig {
    pub das: DasProfile,
    pub seed: u64,
    pub rate_hz: f64,
    pub filter_hz: f64,
    /// Preamp gain (4000 V/A: ±1 G; 8000 V/A: ±½ G). The modern profile has its own.
    pub gain_v_per_a: f64,
    pub sensor: Qa2000Params,
    pub table: SimConfig,
    pub engine: EngineConfig,
    /// Send the driver's set-up (address, MH, H, E, F, MA) and wait for the homing.
    pub table_setup: bool,
}

impl Default for VirtualLabConfig {
    fn default() -> Self {
        Self {
            das: DasProfile::Ad1170,
            seed: 1,
            rate_hz: 300.0,
            filter_hz: 40.0,
            gain_v_per_a: 4000.0,
            sensor: Qa2000Params::default(),
            table: SimConfig::default(),
            engine: EngineConfig::default(),
            table_setup: true,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LabError {
    #[error("DAS: {0}")]
    Das(#[from] DasError),
    #[error("table: {0}")]
    Table(#[from] TableError),
    #[error("{0}")]
    Setup(String),
    #[error("the table did not finish its move within {0} s (virtual); it was stopped")]
    MoveTimeout(f64),
    #[error("table fault: {0:?}")]
    Fault(Status),
}

/// The whole simulated lab on one thread.
pub struct VirtualLab {
    world: Shared,
    table: Table<VirtualLine, VirtualClock>,
    das: Box<dyn Das>,
    engine: Engine,
    last: Estimate,
    info: DasInfo,
    analog: AnalogParams,
    samples: u64,
    /// Samples read from the DAS (processed or lost), the index [`VirtualLab::lose`]
    /// counts in.
    reads: u64,
    /// Reads to drop before the engine sees them (a test hook: lost samples at
    /// chosen instants, as the sampler skips those it was too late for).
    to_lose: std::collections::BTreeSet<u64>,
    lost: u64,
    bridged: u64,
}

/// The virtual lab's simulated controller as a pipeline outside [`VirtualLab`] sees
/// it (the daemon under the virtual clock): its true state and its encoder.
#[derive(Clone)]
pub struct VirtualWorld(Shared);

impl VirtualWorld {
    pub fn true_state(&self) -> TrueState {
        lock(&self.0).controller.true_state()
    }

    /// The encoder as the controller reports it (`Q`'s whole counts), inches.
    pub fn encoder_in(&self) -> f64 {
        lock(&self.0).controller.reported_counts() as f64 / COUNTS_PER_INCH
    }

    /// The controller's status word now (as `W` would report it, without reading it).
    pub fn status(&self) -> Status {
        lock(&self.0).controller.status()
    }

    /// Line noise at the current instant, as the real-time lab's serving loop makes
    /// it: the controller receives `bytes` (a stray address byte deselects it, a
    /// stray command acts) and so does the driver (ahead of any reply).
    pub fn garbage(&self, bytes: &[u8]) {
        let mut w = lock(&self.0);
        w.controller.receive(bytes);
        // Whatever the noise made the controller say goes out first, then the noise.
        let said = w.controller.take_output();
        w.out.extend(said);
        w.out.extend(bytes.iter().copied());
    }

    /// The controller's processor resets now (`Controller::reset_cpu`).
    pub fn reset_controller(&self) {
        lock(&self.0).controller.reset_cpu();
    }

    /// A limit switch trips where the table is (`Controller::trip_limit`).
    pub fn trip_limit(&self, positive: bool) {
        lock(&self.0).controller.trip_limit(positive);
    }
}

/// A virtual lab in pieces, for a pipeline that steps them itself: the DAS (not yet
/// configured) whose accelerometer reads the controller's motion, the serial line to
/// the same controller, and the controller itself.
pub struct VirtualParts {
    pub das: Box<dyn Das>,
    pub analog: AnalogParams,
    pub line: VirtualLine,
    pub world: VirtualWorld,
}

impl VirtualParts {
    pub fn new(
        das: DasProfile,
        seed: u64,
        sensor: &Qa2000Params,
        filter_hz: f64,
        gain_v_per_a: f64,
        table: SimConfig,
    ) -> Result<Self, LabError> {
        let world: Shared = Arc::new(Mutex::new(World {
            controller: Controller::new(table),
            out: VecDeque::new(),
        }));
        let motion = Box::new(ControllerMotion::new(world.clone()));
        let (das, analog) = crate::lab::simulated_das(
            das,
            seed,
            sensor,
            filter_hz,
            gain_v_per_a,
            motion,
            None,
            0.0,
        )
        .map_err(LabError::Setup)?;
        Ok(Self {
            das,
            analog,
            line: VirtualLine(world.clone()),
            world: VirtualWorld(world),
        })
    }
}

impl VirtualLab {
    pub fn new(cfg: &VirtualLabConfig) -> Result<Self, LabError> {
        let VirtualParts {
            mut das,
            analog,
            line,
            world,
        } = VirtualParts::new(
            cfg.das,
            cfg.seed,
            &cfg.sensor,
            cfg.filter_hz,
            cfg.gain_v_per_a,
            cfg.table.clone(),
        )?;
        let world = world.0;
        das.configure(cfg.rate_hz)?;
        das.start()?;
        let info = das.info();
        // The filter is told the lab's converter at the rate and gain in use (the
        // sensor's own terms are the config's), the bridge its anti-alias filter.
        let engine = Engine::new(cfg.engine.for_das(&info, analog.volts_per_g()));
        let table = Table::with_clock(line, DriverConfig::default(), VirtualClock::default());
        let mut lab = Self {
            world,
            table,
            das,
            engine,
            last: Estimate::default(),
            info,
            analog,
            samples: 0,
            reads: 0,
            to_lose: std::collections::BTreeSet::new(),
            lost: 0,
            bridged: 0,
        };
        if cfg.table_setup {
            lab.table.setup()?;
            lab.wait_for_table(30.0)?;
        } else {
            lab.table
                .send(&[crate::table::protocol::Command::Address(cfg.table.address)])?;
        }
        Ok(lab)
    }

    /// One sample through the pipeline: DAS → engine ([`crate::process::step`]).
    /// Reads marked by [`VirtualLab::lose`] are read and dropped first (not
    /// [`Das::skip`]ped: the emulated card's draws follow its reads, so a skip
    /// would change every later sample — tested): the engine sees an index
    /// gap, as after the sampler's skips.
    pub fn step(&mut self) -> Result<Estimate, LabError> {
        while self.to_lose.remove(&self.reads) {
            self.das.read()?;
            self.reads += 1;
            self.lost += 1;
        }
        let (_, mut e) = crate::process::step(self.das.as_mut(), &mut self.engine, 0)?;
        self.reads += 1;
        e.encoder_in = self.encoder_in();
        self.bridged += e.bridged_samples;
        self.last = e;
        self.samples += 1;
        Ok(e)
    }

    /// Loses the DAS's reads at these positions (counted from the lab's first read,
    /// lost ones included: [`VirtualLab::reads`]); a position already read is ignored.
    /// The samples are drawn as they would have been, so a session with losses
    /// differs from the same seed without them only by what the engine did not see.
    pub fn lose(&mut self, reads: impl IntoIterator<Item = u64>) {
        let next = self.reads;
        self.to_lose
            .extend(reads.into_iter().filter(|&k| k >= next));
    }

    /// Reads from the DAS so far, processed or lost.
    pub fn reads(&self) -> u64 {
        self.reads
    }

    /// Samples lost so far, and of them the ones the engine bridged.
    pub fn gap_counts(&self) -> (u64, u64) {
        (self.lost, self.bridged)
    }

    /// `n` samples; `f` sees each estimate.
    pub fn run(&mut self, n: u64, mut f: impl FnMut(&Estimate)) -> Result<Estimate, LabError> {
        for _ in 0..n {
            let e = self.step()?;
            f(&e);
        }
        Ok(self.last)
    }

    /// Steps until the table reports ready and still (polling `W` every ≈10 ms of
    /// virtual time, as the driver does), or aborts it after `timeout_s`.
    pub fn wait_for_table(&mut self, timeout_s: f64) -> Result<Status, LabError> {
        let per_poll = ((0.01 * self.info.rate_hz).ceil() as u64).max(1);
        let limit = (timeout_s * self.info.rate_hz).ceil() as u64;
        let mut waited = 0;
        loop {
            let s = self.table.status()?;
            if s.fault() {
                return Err(LabError::Fault(s));
            }
            // A command still queued has not started yet: not done.
            if s.ready() && !s.moving() && !s.has(Status::QUEUE_NONEMPTY) {
                return Ok(s);
            }
            if waited >= limit {
                self.table.abort()?;
                return Err(LabError::MoveTimeout(timeout_s));
            }
            self.run(per_poll, |_| {})?;
            waited += per_poll;
        }
    }

    /// A command to the engine, applied before the next sample.
    pub fn engine_command(&mut self, c: EngineCommand) {
        self.engine.apply(c);
    }

    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    /// The engine itself (offline uses: its filter log for the smoother).
    pub fn engine_mut(&mut self) -> &mut Engine {
        &mut self.engine
    }

    /// The table's serial driver (replies come at once in virtual time).
    pub fn table(&mut self) -> &mut Table<VirtualLine, VirtualClock> {
        &mut self.table
    }

    /// The DAS, for set-up between samples (SCAL, rate).
    pub fn das_mut(&mut self) -> &mut dyn Das {
        self.das.as_mut()
    }

    pub fn das_info(&self) -> &DasInfo {
        &self.info
    }

    pub fn analog(&self) -> &AnalogParams {
        &self.analog
    }

    /// The encoder as the controller reports it (`Q`'s whole counts), inches.
    pub fn encoder_in(&self) -> f64 {
        lock(&self.world).controller.reported_counts() as f64 / COUNTS_PER_INCH
    }

    /// The simulated table's true motion now (machine coordinates).
    pub fn true_state(&self) -> TrueState {
        lock(&self.world).controller.true_state()
    }

    /// The newest estimate.
    pub fn last(&self) -> Estimate {
        self.last
    }

    /// Virtual time since the lab was built: the table's servo clock (it never
    /// restarts, unlike the DAS's sample clock after a SCAL).
    pub fn time_total_s(&self) -> f64 {
        lock(&self.world).controller.true_state().time_s
    }

    /// Samples processed so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Virtual time: the newest sample's instant on the DAS's clock.
    pub fn time_s(&self) -> f64 {
        self.last.sample_time_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::driver::{STANDARD_MOVE, parse_contour};

    #[test]
    fn the_standard_move_through_the_serial_driver_moves_the_encoder_by_its_frames() {
        // The frames: 208 interrupts at +0x1881D/65536 counts/int², 511 coasting,
        // 208 at the opposite acceleration: distance = a·208·(208 + 511) counts
        // = 0x1881D/65536·208·719 = 229 067.68 counts; the encoder reads whole counts.
        let mut lab = VirtualLab::new(&VirtualLabConfig::default()).unwrap();
        let p0 = lab.table().position_counts().unwrap();
        let frames = parse_contour(STANDARD_MOVE).unwrap();
        lab.table().contour(frames).unwrap();
        lab.wait_for_table(5.0).unwrap();
        let p1 = lab.table().position_counts().unwrap();
        let want = 0x1881D as f64 / 65536.0 * 208.0 * 719.0;
        assert!(
            ((p1 - p0) as f64 - want).abs() <= 1.0,
            "{} vs {want}",
            p1 - p0
        );
    }

    /// An ideal sensor on the modern DAS (5 kHz, no converter gaps) measures the
    /// standard move from the table's own motion. Point-sampling the servo's
    /// piecewise-constant acceleration at the 20 kHz front end misplaced each of its
    /// four jumps by up to a·h/2 = 96.5 in/s² · 50 µs / 2 = 2.4 mm/s of velocity; with
    /// the interval means the velocity after the move is back to zero well inside
    /// that, and the distance within 0.001 in of the encoder's.
    #[test]
    fn an_ideal_sensor_integrates_the_tables_motion_to_the_encoder() {
        let mut lab = VirtualLab::new(&VirtualLabConfig {
            das: DasProfile::Modern,
            rate_hz: 5000.0,
            sensor: crate::sensor::Qa2000Params::ideal(),
            ..VirtualLabConfig::default()
        })
        .unwrap();
        let p0 = lab.encoder_in();
        lab.engine_command(EngineCommand::Reset {
            id: 1,
            position_in: 0.0,
        });
        lab.table()
            .contour(parse_contour(STANDARD_MOVE).unwrap())
            .unwrap();
        let e = lab.run(15_000, |_| {}).unwrap();
        let d = lab.encoder_in() - p0;
        assert!((d - 3.579172).abs() < 2e-5, "encoder moved {d}");
        assert!(
            e.velocity_in_s.abs() < 2.4e-4,
            "velocity after the move {}",
            e.velocity_in_s
        );
        assert!((e.position_in - d).abs() < 1e-3, "{} vs {d}", e.position_in);
    }

    #[test]
    fn a_session_from_one_seed_is_bit_identical() {
        let run = |seed| {
            let mut lab = VirtualLab::new(&VirtualLabConfig {
                seed,
                ..VirtualLabConfig::default()
            })
            .unwrap();
            lab.table()
                .contour(parse_contour(STANDARD_MOVE).unwrap())
                .unwrap();
            let mut trace = Vec::new();
            lab.run(600, |e| {
                trace.push((
                    e.position_in.to_bits(),
                    e.accel_in_s2.to_bits(),
                    e.encoder_in.to_bits(),
                ))
            })
            .unwrap();
            trace
        };
        let (a, b) = (run(7), run(7));
        assert_eq!(a.len(), 600);
        assert_eq!(a, b);
        // The seed matters: the same session with another seed has other noise,
        // while the table (no noise) moves identically.
        let c = run(8);
        assert_ne!(a[599].0, c[599].0);
        assert_eq!(a[599].2, c[599].2);
    }
}
#[cfg(test)]
mod restart {
    use crate::das::Das;
    use crate::das::ad1170::card::{CardConfig, EmulatedCard};
    use crate::das::ad1170::driver::{Ad1170Config, Ad1170Das};
    use crate::sensor::motion::Motion;

    /// The listing's stop–SCAL–restart before each run: afterwards every read is a
    /// fresh conversion, one counter period apart on the card's clock (before the fix
    /// the converters' last results stayed "ready" and were read forever, with the
    /// virtual clock standing still).
    #[test]
    fn after_stop_scal_restart_each_read_is_a_fresh_conversion() {
        let c = EmulatedCard::new(CardConfig::default(), Box::new(Motion::Rest)).unwrap();
        let mut d = Ad1170Das::new(c, Ad1170Config::default());
        let rate = d.configure(300.0).unwrap();
        d.start().unwrap();
        for _ in 0..5 {
            d.read().unwrap();
        }
        d.stop().unwrap();
        d.start().unwrap();
        let mut last = d.port().now_s();
        for k in 0..6 {
            d.read().unwrap();
            let now = d.port().now_s();
            if k > 0 {
                assert!(
                    ((now - last) - 1.0 / rate).abs() < 1e-9,
                    "read {k}: {}",
                    now - last
                );
            }
            last = now;
        }
    }
}

#[cfg(test)]
mod losses {
    use super::*;

    /// The loss hook: a lab that loses reads 100 and 101 sees the same samples as
    /// the same seed without the loss everywhere else (the compensated acceleration
    /// of every sample it processed is bit-identical: the loss draws nothing), the
    /// engine sees one index gap of 2, and the lab counts 2 lost, 2 bridged (at
    /// rest). A read already past is ignored.
    #[test]
    fn lost_reads_are_an_index_gap_and_nothing_else() {
        let cfg = VirtualLabConfig::default();
        let mut full = VirtualLab::new(&cfg).unwrap();
        let mut lossy = VirtualLab::new(&cfg).unwrap();
        let r0 = lossy.reads();
        assert_eq!(r0, full.reads());
        lossy.lose([r0 + 100, r0 + 101, 0]);
        let a: Vec<Estimate> = (0..300).map(|_| full.step().unwrap()).collect();
        let b: Vec<Estimate> = (0..298).map(|_| lossy.step().unwrap()).collect();
        assert_eq!(lossy.reads(), full.reads());
        let gaps: Vec<_> = b.iter().filter(|e| e.gap_samples > 0).collect();
        assert_eq!(gaps.len(), 1);
        assert_eq!((gaps[0].gap_samples, gaps[0].bridged_samples), (2, 2));
        assert_eq!(gaps[0].sequence, a[102].sequence);
        for e in &b {
            let f = a.iter().find(|x| x.sequence == e.sequence).unwrap();
            assert_eq!(
                e.accel_in_s2.to_bits(),
                f.accel_in_s2.to_bits(),
                "{}",
                e.sequence
            );
        }
        assert_eq!(lossy.gap_counts(), (2, 2));
        assert_eq!(full.gap_counts(), (0, 0));
    }
}
