//! Drawing the console: the numbers, the daemon's health and the table, the scrolling
//! charts (position & encoder; error with ±2σ), the experiments and calibration
//! views, the keys and the message line. Reads the state; sets only the envelope's
//! column count to the chart's width.

use super::app::{self, App, View};
use iar::grpc::pb;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Axis, Block, Cell, Chart, Dataset, Gauge, GraphType, Paragraph, Row, Table, Wrap,
};

/// The smallest terminal the full display fits.
pub const MIN_COLS: u16 = 80;
pub const MIN_ROWS: u16 = 24;

fn state_span(s: i32) -> Span<'static> {
    match pb::MotionState::try_from(s) {
        Ok(pb::MotionState::AtRest) => Span::styled("AT REST", Style::new().fg(Color::Green)),
        Ok(pb::MotionState::Moving) => Span::styled("MOVING", Style::new().fg(Color::Yellow)),
        Ok(pb::MotionState::ZuptInProgress) => Span::styled("ZUPT", Style::new().fg(Color::Cyan)),
        Ok(pb::MotionState::Fault) => Span::styled(
            "FAULT",
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        ),
        Ok(pb::MotionState::Degraded) => Span::styled(
            "DEGRADED: needs a position fix",
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        ),
        _ => Span::raw("?"),
    }
}

fn kv(k: &str, v: String) -> Line<'static> {
    Line::from(vec![
        Span::styled(format!("{k:<16}"), Style::new().fg(Color::Gray)),
        Span::styled(v, Style::new().add_modifier(Modifier::BOLD)),
    ])
}

pub fn draw(f: &mut Frame, a: &mut App) {
    let area = f.area();
    if area.width < MIN_COLS || area.height < MIN_ROWS {
        let p = Paragraph::new(vec![
            Line::from(format!(
                "terminal too small ({}×{}; the console needs {MIN_COLS}×{MIN_ROWS})",
                area.width, area.height
            )),
            Line::from(
                a.latest
                    .as_ref()
                    .map(|s| format!("position {:+.4} in", s.position_in))
                    .unwrap_or_default(),
            ),
            Line::from("* or q: leave"),
        ])
        .wrap(Wrap { trim: true });
        f.render_widget(p, area);
        return;
    }
    let [title, top, main, keys, msg] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(10),
        Constraint::Min(8),
        Constraint::Length(2),
        Constraint::Length(1),
    ])
    .areas(area);
    draw_title(f, a, title);
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(45), Constraint::Percentage(55)]).areas(top);
    draw_numbers(f, a, left);
    draw_health(f, a, right);
    match a.view {
        View::Display => draw_charts(f, a, main),
        View::Experiments => draw_experiments(f, a, main),
        View::Calibration => draw_calibration(f, a, main),
    }
    draw_keys(f, a, keys);
    draw_message(f, a, msg);
}

fn draw_title(f: &mut Frame, a: &App, r: Rect) {
    let tab = |v: View, name: &'static str| {
        if a.view == v {
            Span::styled(
                format!(" {name} "),
                Style::new().fg(Color::Black).bg(Color::Cyan),
            )
        } else {
            Span::raw(format!(" {name} "))
        }
    };
    f.render_widget(
        Paragraph::new(Line::from(vec![
            Span::styled("IAR console ", Style::new().add_modifier(Modifier::BOLD)),
            tab(View::Display, "Free-running display"),
            tab(View::Experiments, "Experiments"),
            tab(View::Calibration, "Calibration"),
            Span::styled(format!("  {}", a.addr), Style::new().fg(Color::Gray)),
        ])),
        r,
    );
}

fn draw_numbers(f: &mut Frame, a: &App, r: Rect) {
    let mut lines = Vec::new();
    match &a.latest {
        Some(s) => {
            lines.push(kv("position", format!("{:+10.4} in", s.position_in)));
            lines.push(kv(
                "encoder",
                s.encoder_in
                    .map_or("       n/a".into(), |e| format!("{e:+10.4} in")),
            ));
            lines.push(kv(
                "error",
                s.encoder_in.map_or("       n/a".into(), |e| {
                    format!("{:+10.4} in", s.position_in - e)
                }),
            ));
            lines.push(kv("σ", format!("{:10.4} in", s.position_sigma_in)));
            lines.push(kv("velocity", format!("{:+10.3} in/s", s.velocity_in_s)));
            lines.push(Line::from(vec![
                Span::styled(format!("{:<16}", "state"), Style::new().fg(Color::Gray)),
                state_span(s.state),
            ]));
            lines.push(kv("since ZUPT", format!("{:10.1} s", s.time_since_zupt_s)));
            lines.push(kv(
                "sample",
                format!("t {:.3} s  #{}", s.sample_time_s, s.sequence),
            ));
        }
        None => lines.push(Line::from("waiting for the position stream…")),
    }
    if let Some(e) = &a.stream_error {
        lines.push(Line::styled(
            format!("position stream: {e}"),
            Style::new().fg(Color::Red),
        ));
    }
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" Position ")),
        r,
    );
}

fn draw_health(f: &mut Frame, a: &App, r: Rect) {
    let mut lines = Vec::new();
    let health = |why: &str| {
        if why.is_empty() {
            Span::styled("SERVING", Style::new().fg(Color::Green))
        } else {
            Span::styled(format!("NOT_SERVING ({why})"), Style::new().fg(Color::Red))
        }
    };
    if let Some(s) = &a.status {
        lines.push(Line::from(vec![
            Span::raw("health position "),
            health(&s.not_serving),
        ]));
        lines.push(Line::from(vec![
            Span::raw("health motion   "),
            health(&s.motion_not_serving),
        ]));
        lines.push(Line::from(format!(
            "das {} at {:.1} Hz{}  samples {}",
            s.das_profile,
            s.rate_hz,
            if s.simulated { " (simulated lab)" } else { "" },
            s.samples
        )));
        lines.push(Line::from(format!(
            "lost {}  bridged {}  gaps {}  display skipped {}",
            s.lost_samples, s.bridged_samples, s.gaps_total, a.stream_gaps
        )));
        if !s.faults.is_empty() {
            lines.push(Line::styled(
                format!("faults: {}", s.faults.join(", ")),
                Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
            ));
        }
    } else if let Some(e) = &a.status_error {
        lines.push(Line::styled(
            format!("GetStatus: {e}"),
            Style::new().fg(Color::Red),
        ));
    } else {
        lines.push(Line::from("waiting for GetStatus…"));
    }
    if let Some(t) = &a.table {
        lines.push(Line::from(format!(
            "table {:+.4} in  {}  {}{}{}",
            t.encoder_in,
            t.mode,
            if t.moving { "moving" } else { "still" },
            if t.ready { "  ready" } else { "" },
            if t.homed { "  homed" } else { "  NOT HOMED" },
        )));
        if !t.faults.is_empty() {
            lines.push(Line::styled(
                format!("table faults: {}", t.faults.join(", ")),
                Style::new().fg(Color::Red),
            ));
        }
    }
    f.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(" Daemon & table ")),
        r,
    );
}

/// A y range with a margin, never empty.
fn y_bounds(r: Option<(f64, f64)>, min_span: f64) -> [f64; 2] {
    let (lo, hi) = r.unwrap_or((-min_span, min_span));
    let mid = (lo + hi) / 2.0;
    let half = ((hi - lo) / 2.0).max(min_span / 2.0) * 1.1;
    [mid - half, mid + half]
}

fn axis_labels(b: [f64; 2], digits: usize) -> Vec<Line<'static>> {
    vec![
        Line::from(format!("{:+.*}", digits, b[0])),
        Line::from(format!("{:+.*}", digits, (b[0] + b[1]) / 2.0)),
        Line::from(format!("{:+.*}", digits, b[1])),
    ]
}

fn draw_charts(f: &mut Frame, a: &mut App, r: Rect) {
    let [top, bottom] =
        Layout::vertical([Constraint::Percentage(55), Constraint::Percentage(45)]).areas(r);
    // Braille: two dots a cell across; the y labels and borders take about 12 cells.
    let columns = (r.width.saturating_sub(12) as usize * 2).max(10);
    let window_s = a.envelope.window_s();
    a.envelope.set_geometry(window_s, columns);
    let e = &a.envelope;
    let right = e.newest_s().unwrap_or(window_s);
    let x = [right - window_s, right];
    let x_labels = vec![
        Line::from(format!("{:.0} s", x[0])),
        Line::from(format!("{:.0} s", x[1])),
    ];

    let pos = e.points(app::S_POSITION);
    let enc = e.points(app::S_ENCODER);
    let yb = y_bounds(e.range(&[app::S_POSITION, app::S_ENCODER]), 0.01);
    let chart = Chart::new(vec![
        Dataset::default()
            .name("encoder")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Yellow))
            .data(&enc),
        Dataset::default()
            .name("position")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Cyan))
            .data(&pos),
    ])
    .block(Block::bordered().title(" position & encoder (in) "))
    .x_axis(Axis::default().bounds(x).labels(x_labels.clone()))
    .y_axis(Axis::default().bounds(yb).labels(axis_labels(yb, 3)));
    f.render_widget(chart, top);

    let err = e.points(app::S_ERROR);
    let (up, down) = e.sigma_band(2.0);
    // The error's extent and the newest ±2σ: an old, wide σ (a degraded spell) runs
    // off the chart rather than flattening today's error.
    let mut r_err = e.range(&[app::S_ERROR]);
    if let (Some((lo, hi)), Some(&(_, s2))) = (r_err, up.last()) {
        r_err = Some((lo.min(-s2), hi.max(s2)));
    }
    let yb = y_bounds(r_err, 0.002);
    let chart = Chart::new(vec![
        Dataset::default()
            .name("+2σ")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::DarkGray))
            .data(&up),
        Dataset::default()
            .name("−2σ")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::DarkGray))
            .data(&down),
        Dataset::default()
            .name("error")
            .marker(Marker::Braille)
            .graph_type(GraphType::Line)
            .style(Style::new().fg(Color::Magenta))
            .data(&err),
    ])
    .block(Block::bordered().title(" error = position − encoder (in), ±2σ "))
    .x_axis(Axis::default().bounds(x).labels(x_labels))
    .y_axis(Axis::default().bounds(yb).labels(axis_labels(yb, 4)));
    f.render_widget(chart, bottom);
}

fn draw_experiments(f: &mut Frame, a: &App, r: Rect) {
    let [head, gauge, table] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Length(3),
        Constraint::Min(3),
    ])
    .areas(r);
    let mode = match a.mode {
        pb::ExperimentMode::Compat1989 => "compat-1989 (the listing, defects included)",
        _ => "correct (SPEC §6.4)",
    };
    f.render_widget(
        Paragraph::new(Line::from(format!(
            "scheme {} ({})   runs {}   mode {}",
            a.scheme,
            scheme_name(a.scheme),
            a.runs,
            mode
        )))
        .block(
            Block::bordered().title(
                " Experiment set (1-6 scheme, [ ] { } runs, m mode, Enter start, K cancel) ",
            ),
        ),
        head,
    );
    let (done, asked, label) = match &a.experiment {
        Some(p) => {
            let status = match &p.ended {
                None => "running".to_string(),
                Some(Ok(())) => "ended".to_string(),
                Some(Err(e)) => format!("{e}"),
            };
            (
                p.rows.len() as u32,
                p.runs_asked.max(1),
                format!(
                    "set {}: {}/{} runs  {status}",
                    p.set_id.map_or("-".into(), |i| i.to_string()),
                    p.rows.len(),
                    p.runs_asked
                ),
            )
        }
        None => (0, 1, "no set started".to_string()),
    };
    f.render_widget(
        Gauge::default()
            .block(Block::bordered().title(" progress "))
            .gauge_style(Style::new().fg(Color::Cyan))
            .ratio((done as f64 / asked as f64).clamp(0.0, 1.0))
            .label(label),
        gauge,
    );
    let mut rows: Vec<Row> = Vec::new();
    if let Some(p) = &a.experiment {
        let keep = table.height.saturating_sub(4) as usize;
        let skip = p.rows.len().saturating_sub(keep);
        for run in p.rows.iter().skip(skip) {
            rows.push(Row::new(vec![
                Cell::from(run.run.to_string()),
                Cell::from(format!("{:+.6}", run.calc_in)),
                Cell::from(format!("{:+.6}", run.actual_in)),
                Cell::from(format!("{:+.6}", run.err_in)),
                Cell::from(format!("{:.6}", run.sigma_in)),
                Cell::from(format!("{:.6}", run.scale_factor)),
            ]));
        }
        if let Some(s) = &p.summary {
            rows.push(
                Row::new(vec![
                    Cell::from("set"),
                    Cell::from(format!("mean {:+.6}", s.mean_in)),
                    Cell::from(format!("std {:.6}", s.std_in)),
                    Cell::from(format!("max {:+.6}", s.max_err_in)),
                    Cell::from(format!("≤2σ {:.0}%", s.within_2sigma * 100.0)),
                    Cell::from(format!("{:.0} Hz", s.rate_hz)),
                ])
                .style(Style::new().add_modifier(Modifier::BOLD)),
            );
        }
    }
    let widths = [
        Constraint::Length(5),
        Constraint::Length(16),
        Constraint::Length(16),
        Constraint::Length(16),
        Constraint::Length(12),
        Constraint::Length(12),
    ];
    f.render_widget(
        Table::new(rows, widths)
            .header(
                Row::new(vec![
                    "run",
                    "calc (in)",
                    "actual (in)",
                    "err (in)",
                    "σ (in)",
                    "SF",
                ])
                .style(Style::new().add_modifier(Modifier::BOLD)),
            )
            .block(Block::bordered().title(" runs ")),
        table,
    );
}

fn scheme_name(s: u32) -> &'static str {
    match s {
        1 => "single motion",
        2 => "ZUPT",
        3 => "ZUPT & unknown base",
        4 => "ZUPT & known base",
        5 => "ZUPT & 2 known bases, M1",
        6 => "ZUPT & 2 known bases, M2",
        _ => "?",
    }
}

fn draw_calibration(f: &mut Frame, a: &App, r: Rect) {
    let [gauge, body] = Layout::vertical([Constraint::Length(3), Constraint::Min(3)]).areas(r);
    let (ratio, label) = match &a.calibration {
        Some(c) => (
            c.fraction.clamp(0.0, 1.0),
            format!(
                "{:.0}%  {}",
                c.fraction * 100.0,
                match &c.ended {
                    None => c.steps.last().cloned().unwrap_or_else(|| "starting".into()),
                    Some(Ok(())) => "done".into(),
                    Some(Err(e)) => e.to_string(),
                }
            ),
        ),
        None => (
            0.0,
            "Enter: calibrate the accelerometer (A5., wait, ZUPT, standard move)".into(),
        ),
    };
    f.render_widget(
        Gauge::default()
            .block(Block::bordered().title(" calibrate_QA2000 "))
            .gauge_style(Style::new().fg(Color::Cyan))
            .ratio(ratio)
            .label(label),
        gauge,
    );
    let mut lines = Vec::new();
    if let Some(c) = &a.calibration {
        for s in &c.steps {
            lines.push(Line::from(format!("· {s}")));
        }
        if let Some(res) = &c.result {
            lines.push(Line::styled(
                format!(
                    "encoder distance {:.6} in, computed {:.6} in → scale factor {:.6}, bias {:+.6} G",
                    c.encoder_distance_in, c.computed_distance_in, res.scale_factor, res.bias_g
                ),
                Style::new().add_modifier(Modifier::BOLD),
            ));
        }
    }
    f.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(" steps ")),
        body,
    );
}

fn draw_keys(f: &mut Frame, a: &App, r: Rect) {
    let k = |key: &'static str, what: String| {
        vec![
            Span::styled(key, Style::new().fg(Color::Black).bg(Color::Gray)),
            Span::raw(format!(" {what}  ")),
        ]
    };
    let mut l1 = Vec::new();
    l1.extend(k("Z", "ZUPT".into()));
    l1.extend(k("←→", format!("jog {} in", a.jog_step_in())));
    l1.extend(k("+-", "step".into()));
    l1.extend(k("G", "standard move".into()));
    l1.extend(k("H", "home".into()));
    l1.extend(k("A/space", "abort".into()));
    let mut l2 = Vec::new();
    l2.extend(k("E", "emergency stop".into()));
    l2.extend(k("C", "clear faults".into()));
    l2.extend(k("S", "set position".into()));
    l2.extend(k("Tab", "view".into()));
    l2.extend(k("* q", "leave".into()));
    f.render_widget(Paragraph::new(vec![Line::from(l1), Line::from(l2)]), r);
}

fn draw_message(f: &mut Frame, a: &App, r: Rect) {
    let line = if let Some(p) = &a.prompt {
        Line::from(vec![
            Span::styled("set position (in): ", Style::new().fg(Color::Cyan)),
            Span::raw(p.clone()),
            Span::styled("█", Style::new().fg(Color::Cyan)),
            Span::styled("  Enter set, Esc cancel", Style::new().fg(Color::Gray)),
        ])
    } else if let Some(m) = &a.message {
        Line::styled(
            m.text.clone(),
            if m.error {
                Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
            } else {
                Style::new().fg(Color::Green)
            },
        )
    } else {
        Line::from("")
    };
    f.render_widget(Paragraph::new(line), r);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn sample_app() -> App {
        let mut a = App::new("http://127.0.0.1:1".into(), 30.0);
        a.apply(app::NetEvent::Batch(pb::PositionBatch {
            samples: (0..200)
                .map(|k| pb::PositionSample {
                    sample_time_s: k as f64 * 0.1,
                    position_in: 1.0 + 0.001 * k as f64,
                    encoder_in: Some(1.0),
                    position_sigma_in: 0.002,
                    state: pb::MotionState::Degraded as i32,
                    ..Default::default()
                })
                .collect(),
            gap_count: 0,
        }));
        a
    }

    fn text(t: &Terminal<TestBackend>) -> String {
        let b = t.backend().buffer();
        let mut s = String::new();
        for y in 0..b.area.height {
            for x in 0..b.area.width {
                s.push_str(b[(x, y)].symbol());
            }
            s.push('\n');
        }
        s
    }

    #[test]
    fn every_view_draws_at_many_sizes_without_panicking() {
        for (w, h) in [(1, 1), (40, 12), (79, 23), (80, 24), (120, 40), (250, 70)] {
            let mut a = sample_app();
            let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
            for _ in 0..3 {
                t.draw(|f| draw(f, &mut a)).unwrap();
                a.on_key(crossterm::event::KeyEvent::from(
                    crossterm::event::KeyCode::Tab,
                ));
            }
            let s = text(&t);
            if w < MIN_COLS || h < MIN_ROWS {
                assert!(w < 20 || s.contains("terminal too small"), "{w}×{h}:\n{s}");
            }
        }
    }

    #[test]
    fn the_display_shows_the_numbers_and_a_degraded_state() {
        let mut a = sample_app();
        let mut t = Terminal::new(TestBackend::new(120, 40)).unwrap();
        t.draw(|f| draw(f, &mut a)).unwrap();
        let s = text(&t);
        // The last sample: 1.0 + 0.199 in, encoder 1.0 in.
        assert!(s.contains("+1.1990 in"), "{s}");
        assert!(s.contains("+0.1990 in"), "{s}");
        assert!(s.contains("DEGRADED"), "{s}");
    }
}
