//! The six experiment procedures of §6.2 (the listing's exper_1 … exper_6), written
//! once against a [`Rig`] — the virtual-time lab or the live daemon — in two modes:
//!
//! - [`Mode::Correct`] (the default): the mathematics of SPEC §6.4.
//! - [`Mode::Compat1989`]: the listing exactly, each defect named where it is used.
//!
//! Every run starts as the listing's do: `A5.` (back to the start), wait 8 s, stop
//! the counter, SCAL both converters, restart it, read the start position. "Wait"
//! and "integrate T seconds" are counted in samples, never in wall time.
//!
//! Choices where the report is ambiguous (written down, as the issue asks):
//! - *Integration windows.* The listing's integrate_and_move restarts position and
//!   velocity at zero for each 3 s window. Schemes 1, 2 and 6 keep that in both modes
//!   (their compensation needs nothing across windows). Schemes 3, 4 and 5 estimate
//!   the bias from the velocity and position errors *over the whole interval from one
//!   base to the next* (eq. 14–15 with T the whole elapsed time): in `correct` mode
//!   they integrate continuously from the first base through the wait to the second
//!   (3 s + 2 s + 3 s), so V, P and T describe one interval; the listing's two
//!   restarted windows with T = 3 s are `compat-1989`.
//! - *Unknown versus known base* (identical in the listing). Scheme 3, unknown base:
//!   the round trip ends where it began, so the position error is the computed net
//!   displacement (no encoder used by the compensation). Scheme 4, known base: the
//!   base positions are read (the encoder at both ends), so P = computed − true.
//! - *Bias drift across runs.* B0, B1 describe the interval just measured; the next
//!   run starts with the bias at that interval's end (B0 + B1·T) and keeps B1 as the
//!   drift within its windows.
//! - *Scheme 5 (M1), correct.* Two forward moves between two known bases give two
//!   measurements (V, P) for three unknowns (B0, B1, K). The correct mode models a
//!   constant bias and a scale-factor error: the end velocity carries only the bias
//!   (the true velocity is zero at both bases), V = b·T, so b = V/T; the rest of the
//!   position error is the scale factor's, β = true distance / (computed − V·T/2).
//!   The listing updates B0/B1 from (V, P) *and* K from the same P (compat).
//! - *The set-up.* A set starts from the listing's calibrate_QA2000 (A5., 6 s, ZUPT,
//!   SF = 1, integrate 4 s over the standard move, SF = encoder / computed) unless
//!   the caller supplies a calibration (the live daemon's persisted one). The daemon's
//!   own CalibrateAccelerometer runs this same procedure ([`calibrate_with`]).

use super::record::{Mode, RunRecord, TracePoint};
use crate::compensation::{self, BiasTerms};
use crate::engine::Compensation;
use crate::table::driver::STANDARD_MOVE;
use crate::units::G_IN_S2;

/// The listing's return to the start: absolute 5 counts.
pub const RETURN_MOVE: &str = "A5.";
/// integrate_and_move's window (`data_time`).
pub const WINDOW_S: f64 = 3.0;
/// The wait after `A5.` before each run.
pub const SETTLE_S: f64 = 8.0;
/// The wait between moves.
pub const BETWEEN_S: f64 = 2.0;
/// calibrate_QA2000's wait and window.
pub const CAL_SETTLE_S: f64 = 6.0;
pub const CAL_WINDOW_S: f64 = 4.0;

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum RigError {
    #[error("{0}")]
    Failed(String),
    /// The set was cancelled (the table has been stopped).
    #[error("cancelled")]
    Cancelled,
    /// Samples were lost inside an integration window and the engine could not
    /// bridge them (more than a few: the estimate degraded): the run measured
    /// nothing. (A bridged loss keeps the run, its σ widened, its count recorded.)
    #[error("{0} samples were lost inside an integration window, too many to bridge")]
    SamplesLost(u64),
}

/// A run whose window lost samples it could not bridge is run again, at most this
/// many times, before the set fails: a stored run is always one the lab saw whole or
/// bridged (its σ widened by the bridge, the count in the record).
pub const RUN_ATTEMPTS: u32 = 3;

/// The end of an integration window, relative to its start.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Window {
    pub position_in: f64,
    pub velocity_in_s: f64,
    /// Samples integrated since the window started.
    pub samples: u64,
    pub elapsed_s: f64,
    /// The engine's 1-σ of `position_in` at the window's end.
    pub position_sigma_in: f64,
    /// The engine's covariance of `position_in` with its scale-factor error, over
    /// that error's σ ([`crate::engine::Estimate::position_scale_cov_in`]).
    pub position_scale_cov_in: f64,
}

/// One sample seen while integrating: time since the window started, the window's
/// position, and the encoder's absolute reading (NaN where not known).
pub type OnSample<'a> = &'a mut dyn FnMut(f64, f64, f64);

/// What an experiment needs of a lab.
pub trait Rig {
    /// The DAS's actual sampling rate.
    fn rate_hz(&self) -> f64;
    /// Samples a ZUPT averages (the listing's ZUPT_POINTS).
    fn zupt_samples(&self) -> u32;
    /// Sends a command string to the table (validated first), without waiting.
    fn command_table(&mut self, text: &str) -> Result<(), RigError>;
    /// Lets `n` samples pass.
    fn wait_samples(&mut self, n: u64) -> Result<(), RigError>;
    /// Stops the counter, SCALs both converters and restarts it (a no-op for a DAS
    /// without self-calibration).
    fn self_calibrate(&mut self) -> Result<(), RigError>;
    /// The encoder, inches.
    fn read_position_in(&mut self) -> Result<f64, RigError>;
    /// Averages `samples` raw samples at rest: the accelerometer's bias now, in G.
    fn zupt(&mut self, samples: u32) -> Result<f64, RigError>;
    /// Restarts integration at zero position and velocity under `comp`; the bias
    /// drift term uses the listing's time base (dt·i, i counting sample pairs) when
    /// `listing_time`.
    fn start_window(&mut self, comp: Compensation, listing_time: bool) -> Result<(), RigError>;
    /// Sends `commands` (if any) and integrates `n` more samples of the window.
    fn integrate(
        &mut self,
        n: u64,
        commands: Option<&str>,
        on_sample: OnSample<'_>,
    ) -> Result<Window, RigError>;
    /// Whether the caller has asked the set to stop.
    fn cancelled(&self) -> bool {
        false
    }
    /// A reference station: the current window's true position (the encoder's
    /// distance since the window started) as a measurement for the engine
    /// ([`crate::engine::EngineCommand::PositionFix`]), of which the scheme takes
    /// `scale_gain` of the relative innovation into its scale factor (1:
    /// calibrate_QA2000, ½: M2). The default tells the engine nothing (its σ then
    /// keeps the scale factor's prior).
    fn fix_position(&mut self, _window_position_in: f64, _scale_gain: f64) -> Result<(), RigError> {
        Ok(())
    }
    /// A run begins (before its return move): a rig that smooths keeps the filter's
    /// forward pass from here.
    fn begin_run(&mut self) {}
    /// The smoothed (RTS) sum of the end positions of the windows started since
    /// [`Rig::begin_run`], each in its own frame as [`Window::position_in`], and its
    /// 1-σ (their covariances included); None from a rig that does not smooth. Called
    /// at the run's measurement instant, before any fix of the distance it measures.
    fn smoothed_distance(&mut self) -> Result<Option<(f64, f64)>, RigError> {
        Ok(None)
    }
    /// The zero-velocity detector's counts against the table's moving state since
    /// the last take (the run's, taken at its end); zeros from a rig that does not
    /// count.
    fn take_zv_counts(&mut self) -> super::record::ZvCounts {
        super::record::ZvCounts::default()
    }
    /// Samples lost since [`Rig::begin_run`] and, of them, those the engine bridged
    /// ([`crate::engine::Estimate::bridged_samples`]); zeros from a rig that does not
    /// count.
    fn take_gap_counts(&mut self) -> (u64, u64) {
        (0, 0)
    }
    /// The sequence numbers of the current window's first and last samples; None
    /// from a rig that does not number them.
    fn window_sequences(&self) -> Option<(u64, u64)> {
        None
    }
}

/// The encoder's σ as a fix: its whole counts, 1/64 000 in, over √12.
pub const ENCODER_SIGMA_IN: f64 =
    1.0 / crate::table::units::COUNTS_PER_INCH / 3.464_101_615_137_754_6;

/// Samples in `seconds`, as integrate_and_move counts them: ⌊T/dt⌋ rounded down to
/// whole A/B pairs.
pub fn samples_for(rig: &dyn Rig, seconds: f64) -> u64 {
    let n = (seconds * rig.rate_hz()).floor() as u64;
    2 * (n / 2)
}

fn check(rig: &dyn Rig) -> Result<(), RigError> {
    if rig.cancelled() {
        Err(RigError::Cancelled)
    } else {
        Ok(())
    }
}

/// integrate_and_move's timing: the listing sends the command one character per A/B
/// sample pair from the window's first sample, so the table starts (on the final
/// `G` or `.`) after 2·len samples of integration. The command goes out whole at
/// that sample here: the motion starts when the listing's would, always after the
/// integration has begun. (Sent before the first sample, the start of the move falls
/// before the first conversion window and its first milliseconds of acceleration are
/// never integrated: −0.14 in/s left after the standard move at 200 Hz, measured.)
fn integrate_and_move(
    rig: &mut dyn Rig,
    n: u64,
    command: &str,
    on_sample: OnSample<'_>,
) -> Result<Window, RigError> {
    let lead = (2 * command.len() as u64).min(n);
    if lead > 0 {
        rig.integrate(lead, None, on_sample)?;
    }
    rig.integrate(n - lead, Some(command), on_sample)
}

/// A step of [`calibrate_with`], as it begins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationStep {
    pub step: &'static str,
    /// How far through the procedure, 0..1.
    pub fraction: f64,
}

/// What [`calibrate_with`] measured: the compensation, and the two distances its
/// scale factor is the ratio of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub compensation: Compensation,
    /// The encoder's distance over the window (end − start, whole counts).
    pub encoder_distance_in: f64,
    /// The window's integrated distance under a scale factor of 1 (smoothed where
    /// the rig smooths).
    pub computed_distance_in: f64,
    /// The samples of the window's first and last estimates, where the rig knows
    /// them ([`Rig::window_sequences`]).
    pub window_sequences: Option<(u64, u64)>,
}

/// calibrate_QA2000: the scale factor and bias the set starts from.
pub fn calibrate(rig: &mut dyn Rig) -> Result<Compensation, RigError> {
    calibrate_with(rig, &mut |_| {}).map(|c| c.compensation)
}

/// calibrate_QA2000, telling `progress` each step as it begins: back to the start
/// (`A5.`), settle 6 s (counted in samples), ZUPT, a 4 s window over the standard
/// move from a scale factor of 1, SF = encoder distance / computed distance. The one
/// calibration procedure: every set's set-up and the daemon's CalibrateAccelerometer
/// (over [`crate::daemon::rig::LiveRig`]).
///
/// A rig that smooths computes the scale factor from the smoothed distance (the
/// offline estimate of the same window), before the encoder's fix reaches it.
pub fn calibrate_with(
    rig: &mut dyn Rig,
    progress: &mut dyn FnMut(CalibrationStep),
) -> Result<Calibration, RigError> {
    let mut say = |step, fraction| progress(CalibrationStep { step, fraction });
    rig.begin_run();
    say("back to the start (A5.)", 0.0);
    rig.command_table(RETURN_MOVE)?;
    say("settling", 0.2);
    rig.wait_samples(samples_for(rig, CAL_SETTLE_S))?;
    say("zero-velocity update", 0.35);
    let start_p = rig.read_position_in()?;
    let bias_g = rig.zupt(rig.zupt_samples())?;
    let comp = Compensation {
        scale_factor: 1.0,
        bias_g,
        bias_rate_g_per_s: 0.0,
    };
    say("standard move", 0.5);
    rig.start_window(comp, false)?;
    let n = samples_for(rig, CAL_WINDOW_S);
    let mut w = integrate_and_move(rig, n, STANDARD_MOVE, &mut |_, _, _| {})?;
    let window_sequences = rig.window_sequences();
    if let Some((smoothed_in, _)) = rig.smoothed_distance()? {
        w.position_in = smoothed_in;
    }
    let end_p = rig.read_position_in()?;
    let dist = end_p - start_p;
    // The encoder's distance is a fix: the engine's σ learns the scale factor from the
    // same number the calibration computes it from.
    rig.fix_position(dist, 1.0)?;
    if !(w.position_in.is_finite() && w.position_in.abs() > 0.1 * dist.abs().max(0.1)) {
        return Err(RigError::Failed(format!(
            "calibration failed: computed {:.4} in for an encoder distance of {dist:.4} in",
            w.position_in
        )));
    }
    Ok(Calibration {
        compensation: Compensation {
            scale_factor: dist / w.position_in,
            ..comp
        },
        encoder_distance_in: dist,
        computed_distance_in: w.position_in,
        window_sequences,
    })
}

/// Collects a run's trace across its windows: run time, the computed distance so
/// far, the encoder relative to the run's start.
struct Tracer {
    on: bool,
    points: Vec<TracePoint>,
    t0_s: f64,
    p0_in: f64,
    start_p_in: f64,
    period_s: f64,
}

impl Tracer {
    fn sink(&mut self) -> impl FnMut(f64, f64, f64) + '_ {
        move |t, p, enc| {
            if self.on {
                self.points.push(TracePoint {
                    t_s: self.t0_s + t,
                    position_in: self.p0_in + p,
                    encoder_in: enc - self.start_p_in,
                });
            }
        }
    }

    /// The next window starts `gap` samples after the last one ended, `p0` in along.
    fn next_window(&mut self, w: &Window, gap_samples: u64, p0_in: f64) {
        self.t0_s += w.elapsed_s + gap_samples as f64 * self.period_s;
        self.p0_in = p0_in;
    }
}

/// The six procedures, numbered and named as the report's Appendix E (the listing's
/// exper_1 … exper_6). Parsed once from the number a set is asked for
/// ([`Scheme::from_number`]); each has its own function, which [`run_once`] calls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheme {
    /// 1, SINGLE: one window over the standard move, no compensation update.
    Single = 1,
    /// 2, ZUPT ONLY: ZUPT, move, wait 2 s, three times; no update.
    ZuptOnly = 2,
    /// 3, ZUPT W/ONE UNKNOWN BASE: out and back, the round trip's bias (eq. 14–15)
    /// with all displacement taken as error.
    UnknownBase = 3,
    /// 4, ZUPT W/ONE BASE: out and back, the round trip's bias against the encoder.
    KnownBase = 4,
    /// 5, ZUPT W/2 BASES (M1): two forward moves between known bases, bias and M1.
    TwoBasesM1 = 5,
    /// 6, ZUPT W/2 BASES (M2): ZUPT, move, wait, ZUPT, move, the M2 update.
    TwoBasesM2 = 6,
}

impl Scheme {
    pub const ALL: [Scheme; 6] = [
        Scheme::Single,
        Scheme::ZuptOnly,
        Scheme::UnknownBase,
        Scheme::KnownBase,
        Scheme::TwoBasesM1,
        Scheme::TwoBasesM2,
    ];

    /// The scheme numbered `n` (the CLI's `--scheme`, the RPC's and a record's
    /// `scheme`); any other number is an error naming it.
    pub fn from_number(n: u32) -> Result<Self, RigError> {
        Self::ALL
            .into_iter()
            .find(|s| s.number() as u32 == n)
            .ok_or_else(|| RigError::Failed(format!("scheme = {n}: must be 1..=6")))
    }

    /// The report's number, 1..=6.
    pub fn number(self) -> u8 {
        self as u8
    }

    /// The report's title (Appendix E's log heading).
    pub fn title(self) -> &'static str {
        super::record::scheme_title(self.number())
    }
}

/// What a run's windows end with, before it becomes a [`RunRecord`].
struct Outcome {
    calc_in: f64,
    v: f64,
    t: f64,
    /// The engine's σ of `calc_in`: the windows' end σ combined by [`sum_sigma`].
    sigma_in: f64,
}

/// A run under way: its mode and window lengths, where it started, its trace.
struct Run {
    compat: bool,
    win: u64,
    between: u64,
    start_p: f64,
    tracer: Tracer,
}

/// A run measured: its windows' outcome against the encoder at the measurement
/// instant, and the position error P the compensation update uses (the run's error
/// unless the scheme says otherwise).
struct Measured {
    out: Outcome,
    smoothed: Option<(f64, f64)>,
    end_p: f64,
    actual: f64,
    err: f64,
    p: f64,
}

/// The σ of a sum of window end positions. Each window starts from a Reset
/// (position known in its own frame), so the windows' errors are independent but
/// for what they share: the scale-factor error (a constant of the session, not
/// re-measured by a ZUPT), whose part in each is `k_i·s̃/σ_s` with `k_i` the window's
/// [`Window::position_scale_cov_in`]. So `σ² = Σσ_i² + 2·Σ_{i<j} k_i·k_j` — three
/// moves of 3.58 in under a scale-factor error σ_s share 3²·(3.58·σ_s)², not 3·.
/// (The bias errors after separate ZUPTs are independent; their Gauss–Markov drifts
/// over separate windows nearly so, at 3 s against τ = 60 s.)
pub fn sum_sigma(windows: &[Window]) -> f64 {
    let mut var: f64 = windows.iter().map(|w| w.position_sigma_in.powi(2)).sum();
    for (i, a) in windows.iter().enumerate() {
        for b in &windows[i + 1..] {
            var += 2.0 * a.position_scale_cov_in * b.position_scale_cov_in;
        }
    }
    var.max(0.0).sqrt()
}

/// One run of `scheme`; `comp` carries the compensation from run to run. Returns
/// the run's record and, when `trace`, its trace.
pub fn run_once(
    rig: &mut dyn Rig,
    scheme: Scheme,
    mode: Mode,
    run: u32,
    comp: &mut Compensation,
    trace: bool,
) -> Result<(RunRecord, Vec<TracePoint>), RigError> {
    check(rig)?;
    let mut r = Run::start(rig, mode == Mode::Compat1989, trace)?;
    let m = match scheme {
        Scheme::Single => single(rig, &mut r, comp)?,
        Scheme::ZuptOnly => zupt_only(rig, &mut r, comp)?,
        Scheme::UnknownBase => unknown_base(rig, &mut r, comp)?,
        Scheme::KnownBase => known_base(rig, &mut r, comp)?,
        Scheme::TwoBasesM1 => two_bases_m1(rig, &mut r, comp)?,
        Scheme::TwoBasesM2 => two_bases_m2(rig, &mut r, comp)?,
    };
    Ok(r.record(rig, run, &m, comp))
}

impl Run {
    /// Every run's start: back to the start, settle, SCAL, read the start.
    fn start(rig: &mut dyn Rig, compat: bool, trace: bool) -> Result<Self, RigError> {
        let win = samples_for(rig, WINDOW_S);
        let between = samples_for(rig, BETWEEN_S);
        rig.begin_run();
        rig.command_table(RETURN_MOVE)?;
        rig.wait_samples(samples_for(rig, SETTLE_S))?;
        check(rig)?;
        rig.self_calibrate()?;
        let start_p = rig.read_position_in()?;
        let tracer = Tracer {
            on: trace,
            points: Vec::new(),
            t0_s: 0.0,
            p0_in: 0.0,
            start_p_in: start_p,
            period_s: 1.0 / rig.rate_hz(),
        };
        Ok(Self {
            compat,
            win,
            between,
            start_p,
            tracer,
        })
    }

    /// The measurement instant: the smoothed distance (before any fix of it), the
    /// encoder, and — `fix_from` a base — the last window's distance from that base
    /// as a fix (M2's second base; the σ recorded is the one reported before it).
    fn measure(
        &self,
        rig: &mut dyn Rig,
        out: Outcome,
        fix_from: Option<f64>,
    ) -> Result<Measured, RigError> {
        let smoothed = rig.smoothed_distance()?;
        let end_p = rig.read_position_in()?;
        if let Some(base_p) = fix_from {
            rig.fix_position(end_p - base_p, 0.5)?;
        }
        let actual = end_p - self.start_p;
        let err = out.calc_in - actual;
        Ok(Measured {
            out,
            smoothed,
            end_p,
            actual,
            err,
            p: err,
        })
    }

    /// The run's record, after its compensation update.
    fn record(
        self,
        rig: &mut dyn Rig,
        run: u32,
        m: &Measured,
        comp: &Compensation,
    ) -> (RunRecord, Vec<TracePoint>) {
        let (actual, smoothed) = (m.actual, m.smoothed);
        let record = RunRecord {
            run,
            calc_in: m.out.calc_in,
            actual_in: actual,
            err_in: m.err,
            velocity_error_in_s: m.out.v,
            position_error_in: m.p,
            elapsed_s: m.out.t,
            b0_g: comp.bias_g,
            b1_g_per_s: comp.bias_rate_g_per_s,
            scale_factor: comp.scale_factor,
            sigma_in: m.out.sigma_in,
            smoothed_calc_in: smoothed.map_or(f64::NAN, |s| s.0),
            smoothed_err_in: smoothed.map_or(f64::NAN, |s| s.0 - actual),
            smoothed_sigma_in: smoothed.map_or(f64::NAN, |s| s.1),
            zv: rig.take_zv_counts(),
            lost_samples: 0,
            bridged_samples: 0,
        };
        let (lost, bridged) = rig.take_gap_counts();
        let record = RunRecord {
            lost_samples: lost,
            bridged_samples: bridged,
            ..record
        };
        (record, self.tracer.points)
    }
}

/// exper_1: one window over the standard move, no compensation update.
fn single(rig: &mut dyn Rig, r: &mut Run, comp: &mut Compensation) -> Result<Measured, RigError> {
    rig.start_window(*comp, r.compat)?;
    let w = integrate_and_move(rig, r.win, STANDARD_MOVE, &mut r.tracer.sink())?;
    let out = Outcome {
        calc_in: w.position_in,
        v: w.velocity_in_s,
        t: w.elapsed_s,
        sigma_in: w.position_sigma_in,
    };
    r.measure(rig, out, None)
}

/// exper_2: ZUPT, move, wait 2 s, ZUPT, move, wait 2 s, ZUPT, move; no update.
fn zupt_only(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &mut Compensation,
) -> Result<Measured, RigError> {
    let (out, _) = zupt_moves(rig, r, comp, 3, false)?;
    r.measure(rig, out, None)
}

/// exper_6: ZUPT, move, wait 2 s, ZUPT, move, then M2 with the second base's fix.
/// Defect (compat): the listing's β uses the end position.
fn two_bases_m2(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &mut Compensation,
) -> Result<Measured, RigError> {
    let (out, base_p) = zupt_moves(rig, r, comp, 2, true)?;
    let m = r.measure(rig, out, Some(base_p))?;
    let truth = if r.compat { m.end_p } else { m.actual };
    if let Some(sf) = compensation::scale_factor_m2(comp.scale_factor, truth, m.out.calc_in) {
        comp.scale_factor = sf;
    }
    Ok(m)
}

/// Schemes 2 and 6's windows: `moves` times ZUPT and move, 2 s between; with
/// `read_base`, the encoder where the last window starts (its base). Returns the
/// windows' outcome and that base (the run's start without `read_base`).
fn zupt_moves(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &mut Compensation,
    moves: u32,
    read_base: bool,
) -> Result<(Outcome, f64), RigError> {
    let mut base_p = r.start_p;
    let mut calc = 0.0;
    let mut last = Window::default();
    let mut windows = Vec::new();
    for m in 0..moves {
        if m > 0 {
            rig.wait_samples(r.between)?;
            check(rig)?;
        }
        comp.bias_g = rig.zupt(rig.zupt_samples())?;
        if m > 0 {
            let gap = r.between + rig.zupt_samples() as u64;
            r.tracer.next_window(&last, gap, calc);
            if read_base {
                base_p = rig.read_position_in()?;
            }
        }
        rig.start_window(*comp, r.compat)?;
        last = integrate_and_move(rig, r.win, STANDARD_MOVE, &mut r.tracer.sink())?;
        calc += last.position_in;
        windows.push(last);
    }
    let out = Outcome {
        calc_in: calc,
        v: last.velocity_in_s,
        t: last.elapsed_s,
        sigma_in: sum_sigma(&windows),
    };
    Ok((out, base_p))
}

/// exper_3: out and back to an unknown base — the round trip ends where it began,
/// so all computed displacement is the position error P.
fn unknown_base(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &mut Compensation,
) -> Result<Measured, RigError> {
    let out = base_to_base(rig, r, comp, RETURN_MOVE)?;
    let mut m = r.measure(rig, out, None)?;
    if r.compat {
        listing_round_trip_update(comp, &m)?;
    } else {
        m.p = m.out.calc_in;
        round_trip_update(comp, &m)?;
    }
    Ok(m)
}

/// exper_4: out and back to a known base (the encoder at both ends): P = computed −
/// true.
fn known_base(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &mut Compensation,
) -> Result<Measured, RigError> {
    let out = base_to_base(rig, r, comp, RETURN_MOVE)?;
    let m = r.measure(rig, out, None)?;
    if r.compat {
        listing_round_trip_update(comp, &m)?;
    } else {
        round_trip_update(comp, &m)?;
    }
    Ok(m)
}

/// exper_5: two forward moves between known bases. Correct: a constant bias and a
/// scale-factor error (see the module doc). Defect (compat): the listing's round
/// trip, then M1 on the end position, not the distance moved.
fn two_bases_m1(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &mut Compensation,
) -> Result<Measured, RigError> {
    let out = base_to_base(rig, r, comp, STANDARD_MOVE)?;
    let mut m = r.measure(rig, out, None)?;
    if r.compat {
        listing_round_trip_update(comp, &m)?;
        if let Some(sf) = compensation::scale_factor_m1(comp.scale_factor, m.end_p, m.out.calc_in) {
            comp.scale_factor = sf;
        }
    } else {
        let (v, t) = (m.out.v, m.out.t);
        let k = comp.scale_factor * G_IN_S2;
        let b = v / t;
        let bias_free = m.out.calc_in - v * t / 2.0;
        if let Some(sf) = compensation::scale_factor_m1(comp.scale_factor, m.actual, bias_free) {
            comp.scale_factor = sf;
        }
        comp.bias_g += b / k;
        m.p = m.err;
    }
    Ok(m)
}

/// Schemes 3–5's windows: the standard move, 2 s, then `back`. Correct: one
/// interval from base to base (move, wait still integrating, move). Compat: the
/// listing's two restarted windows, vel_sum = v₁ + v₂, and (defect) the 3 s window
/// standing for T.
fn base_to_base(
    rig: &mut dyn Rig,
    r: &mut Run,
    comp: &Compensation,
    back: &str,
) -> Result<Outcome, RigError> {
    let (win, between) = (r.win, r.between);
    if r.compat {
        rig.start_window(*comp, true)?;
        let w1 = integrate_and_move(rig, win, STANDARD_MOVE, &mut r.tracer.sink())?;
        rig.wait_samples(between)?;
        check(rig)?;
        r.tracer.next_window(&w1, between, w1.position_in);
        rig.start_window(*comp, true)?;
        let w2 = integrate_and_move(rig, win, back, &mut r.tracer.sink())?;
        Ok(Outcome {
            calc_in: w1.position_in + w2.position_in,
            v: w1.velocity_in_s + w2.velocity_in_s,
            t: WINDOW_S,
            sigma_in: sum_sigma(&[w1, w2]),
        })
    } else {
        rig.start_window(*comp, false)?;
        let mut sink = r.tracer.sink();
        integrate_and_move(rig, win, STANDARD_MOVE, &mut sink)?;
        rig.integrate(between, None, &mut sink)?;
        let w = integrate_and_move(rig, win, back, &mut sink)?;
        Ok(Outcome {
            calc_in: w.position_in,
            v: w.velocity_in_s,
            t: w.elapsed_s,
            sigma_in: w.position_sigma_in,
        })
    }
}

/// Schemes 3 and 4, correct: B0, B1 of the interval (eq. 14–15 from V, P, T); the
/// next run starts with the bias at the interval's end, and its drift.
fn round_trip_update(comp: &mut Compensation, m: &Measured) -> Result<(), RigError> {
    let (v, p, t) = (m.out.v, m.p, m.out.t);
    let BiasTerms { b0_in_s2, b1_in_s3 } = compensation::round_trip_bias(v, p, t)
        .ok_or_else(|| RigError::Failed(format!("round trip: V = {v}, P = {p}, T = {t}")))?;
    let k = comp.scale_factor * G_IN_S2;
    comp.bias_g += (b0_in_s2 + b1_in_s3 * t) / k;
    comp.bias_rate_g_per_s += b1_in_s3 / k;
    Ok(())
}

/// Schemes 3–5, compat. Defects: +2V/T (eq. 14 has −2V/T), the 3 s window as T, P
/// as the run's error; the drift applies over dt·i (start_window's listing time
/// base).
fn listing_round_trip_update(comp: &mut Compensation, m: &Measured) -> Result<(), RigError> {
    let (v, err) = (m.out.v, m.err);
    let b = compensation::round_trip_bias_listing_1989(v, err, WINDOW_S)
        .ok_or_else(|| RigError::Failed(format!("round trip: V = {v}, P = {err}")))?;
    let (db, dr) = b.in_g(comp.scale_factor);
    comp.bias_g += db;
    comp.bias_rate_g_per_s += dr;
    Ok(())
}

/// A set to run.
#[derive(Debug, Clone, PartialEq)]
pub struct SetPlan {
    /// The scheme's number as asked (1..=6: [`Scheme::from_number`], checked by
    /// [`run_set`] before anything runs).
    pub scheme: u8,
    pub mode: Mode,
    pub runs: u32,
    /// Keep each run's trace.
    pub trace: bool,
    /// Start from this calibration instead of running calibrate_QA2000.
    pub calibration: Option<Compensation>,
}

/// How a set ended early: the error, and the runs completed before it.
#[derive(Debug)]
pub struct SetAborted {
    pub error: RigError,
    pub completed: Vec<RunRecord>,
}

/// Runs a set: the set-up calibration (unless given), then `plan.runs` runs, each
/// handed to `on_run` as soon as it completes (to store it before the next begins).
pub fn run_set(
    rig: &mut dyn Rig,
    plan: &SetPlan,
    mut on_run: impl FnMut(&RunRecord, &[TracePoint]) -> Result<(), RigError>,
) -> Result<(Compensation, Vec<RunRecord>), SetAborted> {
    let scheme = Scheme::from_number(plan.scheme.into()).map_err(|error| SetAborted {
        error,
        completed: Vec::new(),
    })?;
    let mut done = Vec::new();
    let mut comp = match plan.calibration {
        Some(c) => c,
        None => calibrate(rig).map_err(|error| SetAborted {
            error,
            completed: Vec::new(),
        })?,
    };
    for run in 1..=plan.runs {
        let mut attempt = 1;
        let r = loop {
            // The compensation is only updated by a run that completes.
            let mut trial = comp;
            match run_once(rig, scheme, plan.mode, run, &mut trial, plan.trace) {
                Err(RigError::SamplesLost(_)) if attempt < RUN_ATTEMPTS => attempt += 1,
                r => {
                    if r.is_ok() {
                        comp = trial;
                    }
                    break r;
                }
            }
        }
        .and_then(|(rec, trace)| on_run(&rec, &trace).map(|_| rec));
        match r {
            Ok(rec) => done.push(rec),
            Err(error) => {
                return Err(SetAborted {
                    error,
                    completed: done,
                });
            }
        }
    }
    Ok((comp, done))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rig whose table never moves and whose integration windows fail with lost
    /// samples the first `lose` times.
    struct Flaky {
        lose: u32,
        windows: u32,
    }

    impl Rig for Flaky {
        fn rate_hz(&self) -> f64 {
            100.0
        }
        fn zupt_samples(&self) -> u32 {
            10
        }
        fn command_table(&mut self, _: &str) -> Result<(), RigError> {
            Ok(())
        }
        fn wait_samples(&mut self, _: u64) -> Result<(), RigError> {
            Ok(())
        }
        fn self_calibrate(&mut self) -> Result<(), RigError> {
            Ok(())
        }
        fn read_position_in(&mut self) -> Result<f64, RigError> {
            Ok(0.0)
        }
        fn zupt(&mut self, _: u32) -> Result<f64, RigError> {
            Ok(0.001)
        }
        fn start_window(&mut self, _: Compensation, _: bool) -> Result<(), RigError> {
            Ok(())
        }
        fn integrate(
            &mut self,
            n: u64,
            _: Option<&str>,
            _: OnSample<'_>,
        ) -> Result<Window, RigError> {
            self.windows += 1;
            if self.lose > 0 {
                self.lose -= 1;
                return Err(RigError::SamplesLost(2));
            }
            Ok(Window {
                samples: n,
                elapsed_s: n as f64 / 100.0,
                ..Window::default()
            })
        }
    }

    fn plan(runs: u32) -> SetPlan {
        SetPlan {
            scheme: 1,
            mode: Mode::Correct,
            runs,
            trace: false,
            calibration: Some(Compensation::default()),
        }
    }

    #[test]
    fn a_run_that_lost_samples_is_run_again_and_stored_once() {
        // Scheme 1's window is two integrate calls (the lead-in, then the move):
        // losing the first call retries the run; the set still has runs 1 and 2.
        let mut rig = Flaky {
            lose: 1,
            windows: 0,
        };
        let mut stored = Vec::new();
        let (_, runs) = run_set(&mut rig, &plan(2), |r, _| {
            stored.push(r.run);
            Ok(())
        })
        .unwrap();
        assert_eq!(stored, vec![1, 2]);
        assert_eq!(runs.len(), 2);
        // 1 failed call, then 2 runs × 2 calls.
        assert_eq!(rig.windows, 5);
    }

    #[test]
    fn a_set_fails_after_the_last_attempt_keeping_the_runs_before() {
        let mut rig = Flaky {
            lose: RUN_ATTEMPTS,
            windows: 0,
        };
        let e = run_set(&mut rig, &plan(2), |_, _| Ok(())).unwrap_err();
        assert_eq!(e.error, RigError::SamplesLost(2));
        assert!(e.completed.is_empty());
        assert_eq!(rig.windows, RUN_ATTEMPTS);
    }
}
