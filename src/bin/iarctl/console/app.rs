//! The console's state and key handling, sans-IO: a key in, the actions it asks for
//! out (the gRPC tasks in `net` carry them out); a network event in, the state
//! changed. Nothing here touches the terminal or the network, so it is unit-tested.

use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use iar::grpc::pb;
use std::collections::VecDeque;

/// The jog steps `+`/`-` move between (inches). The report's table resolution is
/// 1/64000 in; the smallest step is 64 counts.
pub const JOG_STEPS_IN: [f64; 7] = [0.001, 0.01, 0.05, 0.1, 0.5, 1.0, 5.0];
/// The step a console starts with (0.1 in).
pub const DEFAULT_JOG_STEP: usize = 3;
/// Runs an experiment set may ask for (StartExperimentRequest.runs: 1..10000).
pub const MAX_RUNS: u32 = 10_000;

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum View {
    /// The 1989 program's free-running position display.
    Display,
    /// The experiments menu (§6.2): scheme, runs, mode, the runs as they complete.
    Experiments,
    /// The accelerometer calibration (calibrate_QA2000) with its progress.
    Calibration,
}

impl View {
    fn next(self) -> View {
        match self {
            View::Display => View::Experiments,
            View::Experiments => View::Calibration,
            View::Calibration => View::Display,
        }
    }
    fn prev(self) -> View {
        self.next().next()
    }
}

/// What a key asks the daemon for (or the console itself).
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    Zupt,
    /// MoveIncremental by the step.
    Jog {
        distance_in: f64,
    },
    /// Contour with the report's standard move.
    StandardMove,
    Home,
    Abort,
    EmergencyStop,
    ClearFaults,
    SetPosition {
        position_in: f64,
    },
    StartExperiment {
        scheme: u32,
        runs: u32,
        mode: pb::ExperimentMode,
    },
    CancelExperiment {
        id: i64,
    },
    Calibrate,
    Quit,
}

/// A refused or failed RPC: the gRPC code and the daemon's message.
#[derive(Clone, Debug, PartialEq)]
pub struct RpcError {
    pub code: tonic::Code,
    pub message: String,
}

impl From<tonic::Status> for RpcError {
    fn from(s: tonic::Status) -> Self {
        RpcError {
            code: s.code(),
            message: s.message().to_string(),
        }
    }
}

impl std::fmt::Display for RpcError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}: {}", self.code, self.message)
    }
}

/// What the gRPC tasks report.
#[derive(Debug)]
pub enum NetEvent {
    Batch(pb::PositionBatch),
    /// The position stream failed (it is re-opened after a pause).
    StreamError(RpcError),
    Status(Box<pb::SystemStatus>),
    StatusError(RpcError),
    Table(pb::TableStatus),
    /// One RPC's answer: what was asked (as shown) and the reply's text or the refusal.
    Reply {
        what: String,
        result: Result<String, RpcError>,
    },
    Experiment(pb::ExperimentEvent),
    /// The StartExperiment stream ended (Ok after the summary).
    ExperimentEnded(Result<(), RpcError>),
    Calibration(pb::CalibrationProgress),
    CalibrationEnded(Result<(), RpcError>),
    /// SIGTERM or SIGHUP: leave as `q` does.
    Signal(&'static str),
}

/// The message line: the last RPC's answer.
#[derive(Clone, Debug, PartialEq)]
pub struct Message {
    pub text: String,
    pub error: bool,
}

/// An experiment set under way or finished, as its events arrived.
#[derive(Clone, Debug, Default)]
pub struct ExperimentProgress {
    pub set_id: Option<i64>,
    pub runs_asked: u32,
    pub rows: Vec<pb::ExperimentRun>,
    pub summary: Option<pb::ExperimentSummary>,
    /// None while the stream is open; then Ok or the refusal/failure.
    pub ended: Option<Result<(), RpcError>>,
}

/// The calibration under way or finished.
#[derive(Clone, Debug, Default)]
pub struct CalibrationProgress {
    pub steps: Vec<String>,
    pub fraction: f64,
    pub encoder_distance_in: f64,
    pub computed_distance_in: f64,
    pub result: Option<pb::Calibration>,
    pub ended: Option<Result<(), RpcError>>,
}

/// Min/max per chart column of the series the charts draw, over the last `window_s`
/// of sample time: the chart's resolution, whatever the sample rate.
#[derive(Clone, Debug)]
pub struct Envelope {
    window_s: f64,
    columns: usize,
    bins: VecDeque<Bin>,
}

/// A chart's (time_s, value) points.
pub type Points = Vec<(f64, f64)>;

/// The series an envelope keeps, in this order.
pub const SERIES: usize = 4;
pub const S_POSITION: usize = 0;
pub const S_ENCODER: usize = 1;
pub const S_ERROR: usize = 2;
pub const S_SIGMA: usize = 3;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bin {
    /// floor(sample_time_s / bin_s).
    pub index: i64,
    pub lo: [f64; SERIES],
    pub hi: [f64; SERIES],
}

impl Bin {
    fn empty(index: i64) -> Bin {
        Bin {
            index,
            lo: [f64::INFINITY; SERIES],
            hi: [f64::NEG_INFINITY; SERIES],
        }
    }
    fn add(&mut self, v: &[f64; SERIES]) {
        for (k, x) in v.iter().enumerate().filter(|(_, x)| x.is_finite()) {
            self.lo[k] = self.lo[k].min(*x);
            self.hi[k] = self.hi[k].max(*x);
        }
    }
    fn merge(&mut self, o: &Bin) {
        for k in 0..SERIES {
            self.lo[k] = self.lo[k].min(o.lo[k]);
            self.hi[k] = self.hi[k].max(o.hi[k]);
        }
    }
    /// Whether series `k` has a value in this bin.
    pub fn has(&self, k: usize) -> bool {
        self.lo[k] <= self.hi[k]
    }
}

impl Envelope {
    pub fn new(window_s: f64, columns: usize) -> Envelope {
        Envelope {
            window_s,
            columns: columns.max(1),
            bins: VecDeque::new(),
        }
    }

    pub fn bin_s(&self) -> f64 {
        self.window_s / self.columns as f64
    }

    pub fn window_s(&self) -> f64 {
        self.window_s
    }

    #[cfg(test)]
    pub fn bins(&self) -> impl Iterator<Item = &Bin> {
        self.bins.iter()
    }

    /// The newest bin's end time (the chart's right edge).
    pub fn newest_s(&self) -> Option<f64> {
        self.bins
            .back()
            .map(|b| (b.index + 1) as f64 * self.bin_s())
    }

    /// One sample (non-finite values are skipped for their series). A time before the
    /// newest bin (the daemon's sample clock restarted) starts the envelope anew.
    pub fn push(&mut self, t_s: f64, v: [f64; SERIES]) {
        if !t_s.is_finite() {
            return;
        }
        let index = (t_s / self.bin_s()).floor() as i64;
        match self.bins.back_mut() {
            Some(b) if b.index == index => b.add(&v),
            Some(b) if b.index > index => {
                self.bins.clear();
                self.push(t_s, v);
                return;
            }
            _ => {
                let mut b = Bin::empty(index);
                b.add(&v);
                self.bins.push_back(b);
            }
        }
        self.trim();
    }

    fn trim(&mut self) {
        let Some(newest) = self.bins.back().map(|b| b.index) else {
            return;
        };
        while self
            .bins
            .front()
            .is_some_and(|b| b.index <= newest - self.columns as i64)
        {
            self.bins.pop_front();
        }
    }

    /// A new window or column count (the chart was resized): the bins kept are merged
    /// into the new columns (each by its centre), so a resize keeps the history at the
    /// coarser of the two resolutions.
    pub fn set_geometry(&mut self, window_s: f64, columns: usize) {
        let columns = columns.max(1);
        if columns == self.columns && window_s == self.window_s {
            return;
        }
        let old_bin_s = self.bin_s();
        self.window_s = window_s;
        self.columns = columns;
        let new_bin_s = self.bin_s();
        let old = std::mem::take(&mut self.bins);
        for b in old {
            let centre_s = (b.index as f64 + 0.5) * old_bin_s;
            let index = (centre_s / new_bin_s).floor() as i64;
            match self.bins.back_mut() {
                Some(last) if last.index == index => last.merge(&b),
                _ => {
                    let mut n = b;
                    n.index = index;
                    self.bins.push_back(n);
                }
            }
        }
        self.trim();
    }

    /// The chart's points for series `k`: per column its minimum then its maximum, at
    /// the column's start time, so a line through them draws the envelope.
    pub fn points(&self, k: usize) -> Points {
        let bin_s = self.bin_s();
        let mut p = Vec::with_capacity(self.bins.len() * 2);
        for b in self.bins.iter().filter(|b| b.has(k)) {
            let t = b.index as f64 * bin_s;
            p.push((t, b.lo[k]));
            if b.hi[k] != b.lo[k] {
                p.push((t, b.hi[k]));
            }
        }
        p
    }

    /// The ± band from the σ series: per column (t, +factor·max σ) and (t, −factor·max σ).
    pub fn sigma_band(&self, factor: f64) -> (Points, Points) {
        let bin_s = self.bin_s();
        let (mut up, mut down) = (Vec::new(), Vec::new());
        for b in self.bins.iter().filter(|b| b.has(S_SIGMA)) {
            let t = b.index as f64 * bin_s;
            up.push((t, factor * b.hi[S_SIGMA]));
            down.push((t, -factor * b.hi[S_SIGMA]));
        }
        (up, down)
    }

    /// The extent of the given series over the window (None when none has a value).
    pub fn range(&self, series: &[usize]) -> Option<(f64, f64)> {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for b in &self.bins {
            for &k in series {
                if b.has(k) {
                    lo = lo.min(b.lo[k]);
                    hi = hi.max(b.hi[k]);
                }
            }
        }
        (lo <= hi).then_some((lo, hi))
    }
}

/// The console's whole state.
pub struct App {
    pub addr: String,
    pub view: View,
    pub latest: Option<pb::PositionSample>,
    pub samples_received: u64,
    /// Samples the position stream skipped (latest-only), summed.
    pub stream_gaps: u64,
    pub stream_error: Option<RpcError>,
    pub status: Option<Box<pb::SystemStatus>>,
    pub status_error: Option<RpcError>,
    pub table: Option<pb::TableStatus>,
    pub envelope: Envelope,
    pub jog_step: usize,
    /// The set-position prompt's text while it is open.
    pub prompt: Option<String>,
    pub message: Option<Message>,
    pub scheme: u32,
    pub runs: u32,
    pub mode: pb::ExperimentMode,
    pub experiment: Option<ExperimentProgress>,
    pub calibration: Option<CalibrationProgress>,
    pub quit: Option<String>,
}

fn fmt_in(v: f64) -> String {
    format!("{v:+.4} in")
}

impl App {
    pub fn new(addr: String, window_s: f64) -> App {
        App {
            addr,
            view: View::Display,
            latest: None,
            samples_received: 0,
            stream_gaps: 0,
            stream_error: None,
            status: None,
            status_error: None,
            table: None,
            envelope: Envelope::new(window_s, 100),
            jog_step: DEFAULT_JOG_STEP,
            prompt: None,
            message: None,
            scheme: 1,
            runs: 10,
            mode: pb::ExperimentMode::Correct,
            experiment: None,
            calibration: None,
            quit: None,
        }
    }

    pub fn jog_step_in(&self) -> f64 {
        JOG_STEPS_IN[self.jog_step]
    }

    fn say(&mut self, text: impl Into<String>, error: bool) {
        self.message = Some(Message {
            text: text.into(),
            error,
        });
    }

    fn experiment_running(&self) -> bool {
        self.experiment.as_ref().is_some_and(|e| e.ended.is_none())
    }

    fn calibration_running(&self) -> bool {
        self.calibration.as_ref().is_some_and(|c| c.ended.is_none())
    }

    /// One key press: the actions it asks for (none for a key that only changes the
    /// console's own state, or means nothing).
    pub fn on_key(&mut self, key: KeyEvent) -> Vec<Action> {
        if key.modifiers.contains(KeyModifiers::CONTROL)
            && matches!(key.code, KeyCode::Char('c') | KeyCode::Char('C'))
        {
            self.quit = Some("ctrl-c".into());
            return vec![Action::Quit];
        }
        if let Some(text) = self.prompt.as_mut() {
            match key.code {
                KeyCode::Esc => {
                    self.prompt = None;
                    self.say("set position: cancelled", false);
                }
                KeyCode::Backspace => {
                    text.pop();
                }
                KeyCode::Enter => {
                    let t = self.prompt.take().unwrap_or_default();
                    return match t.trim().parse::<f64>() {
                        Ok(v) if v.is_finite() => vec![Action::SetPosition { position_in: v }],
                        _ => {
                            self.say(
                                format!("set position: '{t}' is not a finite number of inches"),
                                true,
                            );
                            vec![]
                        }
                    };
                }
                KeyCode::Char(c)
                    if (c.is_ascii_digit() || "+-.eE".contains(c)) && text.len() < 24 =>
                {
                    text.push(c);
                }
                _ => {}
            }
            return vec![];
        }
        // The view's own keys first.
        match (self.view, key.code) {
            (View::Experiments, KeyCode::Char(c @ '1'..='6')) => {
                self.scheme = c as u32 - '0' as u32;
                return vec![];
            }
            (View::Experiments, KeyCode::Char(c @ ('[' | ']' | '{' | '}'))) => {
                let d: i64 = match c {
                    '[' => -1,
                    ']' => 1,
                    '{' => -10,
                    _ => 10,
                };
                self.runs = (self.runs as i64 + d).clamp(1, MAX_RUNS as i64) as u32;
                return vec![];
            }
            (View::Experiments, KeyCode::Char('m' | 'M')) => {
                self.mode = match self.mode {
                    pb::ExperimentMode::Compat1989 => pb::ExperimentMode::Correct,
                    _ => pb::ExperimentMode::Compat1989,
                };
                return vec![];
            }
            (View::Experiments, KeyCode::Enter) => {
                if self.experiment_running() {
                    self.say("experiment: a set is already running (K cancels it)", true);
                    return vec![];
                }
                self.experiment = Some(ExperimentProgress {
                    runs_asked: self.runs,
                    ..Default::default()
                });
                return vec![Action::StartExperiment {
                    scheme: self.scheme,
                    runs: self.runs,
                    mode: self.mode,
                }];
            }
            (View::Experiments, KeyCode::Char('k' | 'K')) => {
                return match self.experiment.as_ref() {
                    Some(ExperimentProgress {
                        set_id: Some(id),
                        ended: None,
                        ..
                    }) => vec![Action::CancelExperiment { id: *id }],
                    _ => {
                        self.say("experiment: no set is running", true);
                        vec![]
                    }
                };
            }
            (View::Calibration, KeyCode::Enter) => {
                if self.calibration_running() {
                    self.say("calibration: already running", true);
                    return vec![];
                }
                self.calibration = Some(CalibrationProgress::default());
                return vec![Action::Calibrate];
            }
            _ => {}
        }
        match key.code {
            KeyCode::Char('*') | KeyCode::Char('q') | KeyCode::Char('Q') => {
                self.quit = Some("quit".into());
                vec![Action::Quit]
            }
            KeyCode::Tab => {
                self.view = self.view.next();
                vec![]
            }
            KeyCode::BackTab => {
                self.view = self.view.prev();
                vec![]
            }
            KeyCode::Char('z' | 'Z') => vec![Action::Zupt],
            KeyCode::Left => vec![Action::Jog {
                distance_in: -self.jog_step_in(),
            }],
            KeyCode::Right => vec![Action::Jog {
                distance_in: self.jog_step_in(),
            }],
            KeyCode::Char('+' | '=') => {
                self.jog_step = (self.jog_step + 1).min(JOG_STEPS_IN.len() - 1);
                self.say(format!("jog step {} in", self.jog_step_in()), false);
                vec![]
            }
            KeyCode::Char('-' | '_') => {
                self.jog_step = self.jog_step.saturating_sub(1);
                self.say(format!("jog step {} in", self.jog_step_in()), false);
                vec![]
            }
            KeyCode::Char('g' | 'G') => vec![Action::StandardMove],
            KeyCode::Char('h' | 'H') => vec![Action::Home],
            KeyCode::Char('a' | 'A' | 'x' | 'X' | ' ') => vec![Action::Abort],
            KeyCode::Char('e' | 'E') => vec![Action::EmergencyStop],
            KeyCode::Char('c' | 'C') => vec![Action::ClearFaults],
            KeyCode::Char('s' | 'S') => {
                self.prompt = Some(String::new());
                vec![]
            }
            _ => vec![],
        }
    }

    /// One network event.
    pub fn apply(&mut self, ev: NetEvent) {
        match ev {
            NetEvent::Batch(b) => {
                self.stream_error = None;
                self.stream_gaps += b.gap_count;
                for s in b.samples {
                    self.samples_received += 1;
                    let enc = s.encoder_in.unwrap_or(f64::NAN);
                    self.envelope.push(
                        s.sample_time_s,
                        [s.position_in, enc, s.position_in - enc, s.position_sigma_in],
                    );
                    self.latest = Some(s);
                }
            }
            NetEvent::StreamError(e) => self.stream_error = Some(e),
            NetEvent::Status(s) => {
                self.status = Some(s);
                self.status_error = None;
            }
            NetEvent::StatusError(e) => self.status_error = Some(e),
            NetEvent::Table(t) => self.table = Some(t),
            NetEvent::Reply { what, result } => match result {
                Ok(text) => self.say(format!("{what}: {text}"), false),
                Err(e) => self.say(format!("{what}: refused: {e}"), true),
            },
            NetEvent::Experiment(ev) => {
                let p = self.experiment.get_or_insert_with(Default::default);
                p.set_id = Some(ev.set_id);
                match ev.event {
                    Some(pb::experiment_event::Event::Started(s)) => {
                        p.runs_asked = s.runs_asked;
                        let text = format!(
                            "experiment: set {} started (scheme {}, {} runs, {})",
                            s.id, s.scheme, s.runs_asked, s.mode
                        );
                        self.say(text, false);
                    }
                    Some(pb::experiment_event::Event::Run(r)) => p.rows.push(r),
                    Some(pb::experiment_event::Event::Summary(s)) => {
                        let text = format!(
                            "experiment: set {} done: mean {}, std {:.4} in, max {}",
                            ev.set_id,
                            fmt_in(s.mean_in),
                            s.std_in,
                            fmt_in(s.max_err_in)
                        );
                        p.summary = Some(s);
                        self.say(text, false);
                    }
                    Some(pb::experiment_event::Event::Ended(s)) => {
                        p.ended = Some(Ok(()));
                        self.say(format!("experiment: set {} {}", s.id, s.status), false);
                    }
                    None => {}
                }
            }
            NetEvent::ExperimentEnded(r) => {
                let p = self.experiment.get_or_insert_with(Default::default);
                if let Err(e) = &r {
                    self.message = Some(Message {
                        text: format!("experiment: refused: {e}"),
                        error: true,
                    });
                }
                p.ended = Some(r);
            }
            NetEvent::Calibration(c) => {
                let p = self.calibration.get_or_insert_with(Default::default);
                if p.steps.last() != Some(&c.step) {
                    p.steps.push(c.step.clone());
                }
                p.fraction = c.fraction;
                p.encoder_distance_in = c.encoder_distance_in;
                p.computed_distance_in = c.computed_distance_in;
                if let Some(r) = c.result {
                    let text = format!(
                        "calibration: SF {:.6}, bias {:+.6} G (encoder {:.4} in, computed {:.4} in)",
                        r.scale_factor, r.bias_g, c.encoder_distance_in, c.computed_distance_in
                    );
                    p.result = Some(r);
                    self.say(text, false);
                }
            }
            NetEvent::CalibrationEnded(r) => {
                let p = self.calibration.get_or_insert_with(Default::default);
                if let Err(e) = &r {
                    self.message = Some(Message {
                        text: format!("calibration: refused: {e}"),
                        error: true,
                    });
                }
                p.ended = Some(r);
            }
            NetEvent::Signal(name) => self.quit = Some(name.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    fn ch(c: char) -> KeyEvent {
        key(KeyCode::Char(c))
    }

    fn app() -> App {
        App::new("http://x".into(), 10.0)
    }

    #[test]
    fn envelope_keeps_min_and_max_per_column_over_the_window() {
        // 10 s over 10 columns: 1 s bins. Samples every 0.25 s of t·(−1)^k.
        let mut e = Envelope::new(10.0, 10);
        for k in 0..80 {
            let t = k as f64 * 0.25;
            let v = if k % 2 == 0 { t } else { -t };
            e.push(t, [v, f64::NAN, 0.0, 0.0]);
        }
        // 0..20 s pushed: the last 10 bins are 10..19.
        let idx: Vec<i64> = e.bins().map(|b| b.index).collect();
        assert_eq!(idx, (10..20).collect::<Vec<_>>());
        let b = e.bins().next().unwrap();
        // Bin 10 holds t = 10, 10.25, 10.5, 10.75 (k = 40..43): +10, −10.25, +10.5, −10.75.
        assert_eq!(b.lo[0], -10.75);
        assert_eq!(b.hi[0], 10.5);
        // The encoder series had no value: no points, no range.
        assert!(!b.has(S_ENCODER));
        assert!(e.points(S_ENCODER).is_empty());
        assert_eq!(e.range(&[S_POSITION]), Some((-19.75, 19.5)));
        assert_eq!(e.newest_s(), Some(20.0));
    }

    #[test]
    fn envelope_resize_merges_into_coarser_columns_and_restarts_on_a_clock_reset() {
        let mut e = Envelope::new(10.0, 10);
        for k in 0..10 {
            e.push(k as f64 + 0.5, [k as f64, 0.0, 0.0, 0.0]);
        }
        e.set_geometry(10.0, 5);
        let b: Vec<_> = e.bins().map(|b| (b.index, b.lo[0], b.hi[0])).collect();
        assert_eq!(
            b,
            vec![
                (0, 0.0, 1.0),
                (1, 2.0, 3.0),
                (2, 4.0, 5.0),
                (3, 6.0, 7.0),
                (4, 8.0, 9.0)
            ]
        );
        e.push(0.1, [42.0, 0.0, 0.0, 0.0]);
        assert_eq!(e.bins().count(), 1);
        assert_eq!(e.range(&[S_POSITION]), Some((42.0, 42.0)));
    }

    #[test]
    fn keys_ask_for_the_daemon_actions() {
        let mut a = app();
        assert_eq!(a.on_key(ch('Z')), vec![Action::Zupt]);
        assert_eq!(a.on_key(ch('z')), vec![Action::Zupt]);
        assert_eq!(
            a.on_key(key(KeyCode::Right)),
            vec![Action::Jog { distance_in: 0.1 }]
        );
        a.on_key(ch('+'));
        assert_eq!(
            a.on_key(key(KeyCode::Left)),
            vec![Action::Jog { distance_in: -0.5 }]
        );
        for _ in 0..20 {
            a.on_key(ch('-'));
        }
        assert_eq!(a.jog_step_in(), 0.001);
        assert_eq!(a.on_key(ch('G')), vec![Action::StandardMove]);
        assert_eq!(a.on_key(ch('H')), vec![Action::Home]);
        assert_eq!(a.on_key(ch(' ')), vec![Action::Abort]);
        assert_eq!(a.on_key(ch('A')), vec![Action::Abort]);
        assert_eq!(a.on_key(ch('E')), vec![Action::EmergencyStop]);
        assert_eq!(a.on_key(ch('C')), vec![Action::ClearFaults]);
        assert_eq!(a.on_key(ch('*')), vec![Action::Quit]);
        let mut b = app();
        assert_eq!(b.on_key(ch('q')), vec![Action::Quit]);
        assert_eq!(b.quit.as_deref(), Some("quit"));
    }

    #[test]
    fn set_position_prompt_parses_or_names_the_bad_value() {
        let mut a = app();
        assert!(a.on_key(ch('S')).is_empty());
        for c in "-1.25".chars() {
            a.on_key(ch(c));
        }
        // A letter in the prompt is not a command.
        assert!(a.on_key(ch('Z')).is_empty());
        assert_eq!(
            a.on_key(key(KeyCode::Enter)),
            vec![Action::SetPosition { position_in: -1.25 }]
        );
        assert!(a.prompt.is_none());
        a.on_key(ch('s'));
        for c in "1.2.3".chars() {
            a.on_key(ch(c));
        }
        assert!(a.on_key(key(KeyCode::Enter)).is_empty());
        let m = a.message.clone().unwrap();
        assert!(m.error && m.text.contains("'1.2.3'"), "{m:?}");
    }

    #[test]
    fn experiments_view_chooses_scheme_runs_mode_and_fills_the_runs() {
        let mut a = app();
        a.on_key(key(KeyCode::Tab));
        assert_eq!(a.view, View::Experiments);
        a.on_key(ch('6'));
        a.on_key(ch('}'));
        a.on_key(ch('['));
        a.on_key(ch('m'));
        assert_eq!(
            a.on_key(key(KeyCode::Enter)),
            vec![Action::StartExperiment {
                scheme: 6,
                runs: 19,
                mode: pb::ExperimentMode::Compat1989
            }]
        );
        // Running: Enter again is refused by the console itself.
        assert!(a.on_key(key(KeyCode::Enter)).is_empty());
        a.apply(NetEvent::Experiment(pb::ExperimentEvent {
            set_id: 7,
            event: Some(pb::experiment_event::Event::Run(pb::ExperimentRun {
                run: 1,
                err_in: 0.01,
                ..Default::default()
            })),
        }));
        assert_eq!(a.experiment.as_ref().unwrap().rows.len(), 1);
        assert_eq!(a.on_key(ch('K')), vec![Action::CancelExperiment { id: 7 }]);
        a.apply(NetEvent::ExperimentEnded(Err(RpcError {
            code: tonic::Code::Aborted,
            message: "cancelled".into(),
        })));
        assert!(a.message.as_ref().unwrap().text.contains("Aborted"));
        assert!(a.on_key(ch('K')).is_empty());
        // Runs stay within 1..=10000.
        for _ in 0..5 {
            a.on_key(ch('{'));
        }
        assert_eq!(a.runs, 1);
    }

    #[test]
    fn a_refusal_shows_its_code_in_the_message_line() {
        let mut a = app();
        a.apply(NetEvent::Reply {
            what: "jog -5 in".into(),
            result: Err(RpcError {
                code: tonic::Code::OutOfRange,
                message: "distance_in = -5: outside".into(),
            }),
        });
        let m = a.message.unwrap();
        assert!(m.error);
        assert_eq!(
            m.text,
            "jog -5 in: refused: OutOfRange: distance_in = -5: outside"
        );
    }

    #[test]
    fn batches_update_the_latest_sample_and_the_error_series() {
        let mut a = app();
        a.apply(NetEvent::Batch(pb::PositionBatch {
            samples: vec![pb::PositionSample {
                sample_time_s: 1.0,
                position_in: 2.5,
                encoder_in: Some(2.0),
                position_sigma_in: 0.1,
                ..Default::default()
            }],
            gap_count: 3,
        }));
        assert_eq!(a.samples_received, 1);
        assert_eq!(a.stream_gaps, 3);
        assert_eq!(a.envelope.range(&[S_ERROR]), Some((0.5, 0.5)));
        assert_eq!(a.envelope.sigma_band(2.0).0, vec![(1.0, 0.2)]);
    }
}
