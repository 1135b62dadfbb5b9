//! `iarctl console`: the 1989 program's menu with today's functions in the terminal
//! (ratatui): the free-running display (position, encoder, error, σ, a scrolling
//! chart), keys that go to the table, `Z` for a ZUPT, the experiments and the
//! calibration with their progress; `*` or `q` leaves. Over the same gRPC API as every
//! client (`--addr`, `--token`, the TLS options).
//!
//! The draw loop runs on the main thread and never waits on the network: the gRPC
//! calls run as tokio tasks (`net`) and report through a channel it drains. The
//! terminal is restored on every way out: `*`/`q`, an error, a panic (ratatui's hook
//! leaves raw mode and the alternate screen before the message), SIGTERM and SIGHUP.

mod app;
mod net;
mod ui;

use crate::Failure;
use crate::client::{Conn, connect, runtime};
use app::{Action, App};
use clap::Args;
use crossterm::event::{self, Event, KeyEventKind};
use std::time::{Duration, Instant};

#[derive(Args, Clone, Debug)]
pub struct ConsoleArgs {
    /// Seconds of history the charts show.
    #[arg(long, value_name = "S", default_value = "30", value_parser = crate::cli::positive)]
    pub window_s: f64,
    /// Samples per second the display asks for (SubscribePosition, latest-only).
    #[arg(long, value_name = "HZ", default_value = "50", value_parser = crate::cli::positive)]
    pub rate_hz: f64,
}

/// Redraws at most this often (and at once after a key).
const FRAME: Duration = Duration::from_millis(100);

/// Leaves raw mode and the alternate screen when dropped: every return and `?`.
struct Restore;

impl Drop for Restore {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

pub fn run(c: Conn, args: ConsoleArgs) -> Result<(), Failure> {
    let rt = runtime()?;
    // Connect before taking the terminal: an unreachable daemon is a plain error.
    let ch = rt.block_on(connect(&c))?;
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    rt.spawn(net::position(ch.clone(), args.rate_hz, tx.clone()));
    rt.spawn(net::status(
        ch.clone(),
        Duration::from_millis(500),
        tx.clone(),
    ));
    rt.spawn(net::signals(tx.clone()));

    let mut app = App::new(c.addr.clone(), args.window_s);
    let mut terminal =
        ratatui::try_init().map_err(|e| Failure::Other(anyhow::anyhow!("the terminal: {e}")))?;
    let _restore = Restore;
    // A terminal that hangs up (its tmux or ssh gone, no SIGHUP to us) polls readable
    // for ever, and crossterm's reader spins on its end-of-file inside its own loop
    // (seen: half a core each, until killed). Nothing can be shown or restored on a
    // terminal that is gone: leave; a call in flight ends as a vanished client's does.
    std::thread::spawn(|| {
        loop {
            std::thread::sleep(Duration::from_millis(200));
            if terminal_hung_up() {
                std::process::exit(0);
            }
        }
    });
    let mut last_draw: Option<Instant> = None;
    let mut dirty = true;
    loop {
        while let Ok(ev) = rx.try_recv() {
            app.apply(ev);
            dirty = true;
        }
        if app.quit.is_some() {
            break;
        }
        if dirty && last_draw.is_none_or(|t| t.elapsed() >= FRAME) {
            terminal.draw(|f| ui::draw(f, &mut app))?;
            last_draw = Some(Instant::now());
            dirty = false;
        }
        if event::poll(Duration::from_millis(20))? {
            match event::read()? {
                Event::Key(k) if k.kind != KeyEventKind::Release => {
                    for a in app.on_key(k) {
                        if a != Action::Quit {
                            rt.spawn(net::act(ch.clone(), c.clone(), a, tx.clone()));
                        }
                    }
                    // The key's effect shows at once.
                    last_draw = None;
                    dirty = true;
                }
                Event::Resize(..) => {
                    last_draw = None;
                    dirty = true;
                }
                _ => {}
            }
        }
    }
    drop(_restore);
    drop(terminal);
    if let Some(why) = app.quit.as_deref() {
        if why.starts_with("SIG") {
            eprintln!("iarctl console: ended by {why}");
        }
    }
    // Calls still under way (a move waiting for its end) are dropped with the runtime.
    rt.shutdown_background();
    Ok(())
}

/// Whether standard input's terminal has hung up (poll says POLLHUP or an error).
fn terminal_hung_up() -> bool {
    let mut fd = libc::pollfd {
        fd: 0,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd, a zero timeout.
    let n = unsafe { libc::poll(&mut fd, 1, 0) };
    n > 0 && fd.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0
}
