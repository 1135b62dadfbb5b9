//! `iarctl console` under tmux (helper h22-tui): one tmux server and one iard per test;
//! keys sent with send-keys, the screen read with capture-pane, and every expectation
//! read independently from the daemon over gRPC (GetPosition, GetTableStatus).

use super::common;
use super::daemon::Iard;
use iar::grpc::pb;
use std::process::Command;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

/// One count of the table's encoder (64000 counts per inch).
const COUNT_IN: f64 = 1.0 / 64000.0;

/// The daemon for these tests (the shared spawner: its web console on a free port too).
fn iard() -> Iard {
    Iard::start("")
}

/// A tmux server of its own (`-L <name>`), one 120×40 session running `iarctl console`
/// against `d`, then `echo EXIT=$?` so the exit status stays on the screen, and the
/// tty's canonical and echo flags as stty reads them after the exit.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn console(d: &Iard, name: &str) -> Tmux {
        let socket = format!("iar-{name}-{}", std::process::id());
        let cmd = format!(
            "'{}' --addr {} console; echo EXIT=$?; \
             echo TTY: $(stty -a | tr ' ;' '\\n\\n' | grep -E -x -- '-?(icanon|echo)'); sleep 60",
            env!("CARGO_BIN_EXE_iarctl"),
            d.grpc_url()
        );
        let t = Tmux { socket };
        let out = t
            .tmux()
            .args(["new-session", "-d", "-x", "120", "-y", "40", &cmd])
            .output()
            .expect("tmux runs (it is installed here and by .ci/run)");
        assert!(
            out.status.success(),
            "tmux new-session: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        t
    }

    fn tmux(&self) -> Command {
        let mut c = Command::new("tmux");
        c.args(["-L", &self.socket]);
        c
    }

    fn screen(&self) -> String {
        let out = self.tmux().args(["capture-pane", "-p"]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn keys(&self, keys: &[&str]) {
        let s = self.tmux().arg("send-keys").args(keys).status().unwrap();
        assert!(s.success());
    }

    fn format(&self, f: &str) -> String {
        let out = self.tmux().args(["display", "-p", f]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }

    /// Polls the screen until `pred` holds (`secs` at most); the last screen in the panic.
    fn wait_for(&self, what: &str, secs: u64, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let s = self.screen();
            if pred(&s) {
                return s;
            }
            assert!(Instant::now() < deadline, "no {what} after {secs} s:\n{s}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Until the display shows a sample.
    fn wait_display(&self) -> String {
        self.wait_for("sample on the display", 30, |s| shown(s).is_some())
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.tmux().arg("kill-server").status();
    }
}

/// What the display shows: (position_in, encoder_in, sample_time_s) from the Position
/// panel's lines (`│position  +1.2345 in`, `│sample  t 12.345 s  #3701`).
fn shown(screen: &str) -> Option<(f64, f64, f64)> {
    let field = |name: &str, at: usize| {
        screen.lines().find_map(|l| {
            let t: Vec<&str> = l.trim_start_matches('│').split_whitespace().collect();
            (t.first() == Some(&name))
                .then(|| t.get(at).and_then(|v| v.parse::<f64>().ok()))
                .flatten()
        })
    };
    Some((
        field("position", 1)?,
        field("encoder", 1)?,
        field("sample", 2)?,
    ))
}

/// The message line (the screen's last non-empty line).
fn message(screen: &str) -> String {
    screen
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .to_string()
}

struct Grpc {
    rt: tokio::runtime::Runtime,
    ch: Channel,
}

impl Grpc {
    fn new(d: &Iard) -> Grpc {
        // A worker of its own: a spawned stream reader runs while the test waits.
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let ch = rt.block_on(async {
            Channel::from_shared(d.grpc_url())
                .unwrap()
                .connect()
                .await
                .unwrap()
        });
        Grpc { rt, ch }
    }
    fn position(&self) -> pb::PositionSample {
        self.rt.block_on(common::latest(&self.ch))
    }
    fn table(&self) -> pb::TableStatus {
        self.rt.block_on(common::table_still(&self.ch))
    }
}

#[test]
fn terminal_display_updates_and_shows_the_daemons_position() {
    let d = iard();
    let g = Grpc::new(&d);
    // Every sample from now on, from a lossless stream of the test's own: the sample the
    // display shows is found there by its sequence number.
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<pb::PositionSample>::new()));
    let mut stream = g.rt.block_on(common::lossless_stream(&g.ch));
    let keep = seen.clone();
    g.rt.spawn(async move {
        while let Ok(Some(b)) = stream.message().await {
            keep.lock().unwrap().extend(b.samples);
        }
    });
    let t = Tmux::console(&d, "display");
    let (_, _, t1) = shown(&t.wait_display()).unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let screen = t.screen();
    let (pos, enc, t2) = shown(&screen).expect("a sample on the display");
    let seq: u64 = screen
        .lines()
        .find_map(|l| l.split('#').nth(1))
        .and_then(|x| x.split_whitespace().next())
        .and_then(|x| x.parse().ok())
        .expect("the sample's sequence on the display");
    assert!(
        t2 >= t1 + 1.0,
        "the sample time did not advance: {t1} → {t2}\n{screen}"
    );
    std::thread::sleep(Duration::from_millis(500));
    let s = seen
        .lock()
        .unwrap()
        .iter()
        .find(|s| s.sequence == seq)
        .cloned()
        .unwrap_or_else(|| panic!("sample #{seq} not in the daemon's stream"));
    // The display rounds to 4 decimals.
    let round = 0.5e-4 + 1e-9;
    assert!(
        (s.sample_time_s - t2).abs() <= 0.5e-3 + 1e-9,
        "t {} vs {t2}",
        s.sample_time_s
    );
    assert!(
        (s.position_in - pos).abs() <= round,
        "#{seq}: shown {pos} in, the daemon's {} in",
        s.position_in
    );
    let e = s.encoder_in.expect("the simulated lab has an encoder");
    assert!(
        (enc - e).abs() <= round,
        "#{seq}: encoder shown {enc}, the daemon's {e}"
    );
    // And the newest: GetPosition is at most half a second (a batch and a frame) ahead.
    let now = g.position();
    assert!(
        now.sample_time_s >= t2 && now.sample_time_s - t2 <= 1.0,
        "shown t {t2} s, GetPosition then {} s",
        now.sample_time_s
    );
}

#[test]
fn terminal_z_performs_a_zupt() {
    let d = iard();
    let g = Grpc::new(&d);
    let t = Tmux::console(&d, "zupt");
    t.wait_display();
    // Let the time since the start-up ZUPT grow past what a reset would leave.
    let deadline = Instant::now() + Duration::from_secs(30);
    while g.position().time_since_zupt_s < 3.0 {
        assert!(Instant::now() < deadline, "time_since_zupt_s does not grow");
        std::thread::sleep(Duration::from_millis(200));
    }
    let before = g.position().time_since_zupt_s;
    let sent = Instant::now();
    t.keys(&["Z"]);
    let screen = t.wait_for("ZUPT reply", 20, |s| message(s).starts_with("ZUPT: bias"));
    let after = g.position().time_since_zupt_s;
    let elapsed = sent.elapsed().as_secs_f64();
    assert!(
        after < elapsed + 0.5 && after < before,
        "time_since_zupt_s {before} → {after} s, {elapsed:.2} s after Z\n{screen}"
    );
    assert!(message(&screen).contains("samples"), "{}", message(&screen));
}

#[test]
fn terminal_a_jog_moves_the_table_by_the_step() {
    let d = iard();
    let g = Grpc::new(&d);
    let t = Tmux::console(&d, "jog");
    t.wait_display();
    let e0 = g.table().encoder_in;
    // 0.1 in to start with; `+` makes it 0.5 in.
    t.keys(&["+"]);
    t.wait_for("jog step 0.5", 10, |s| s.contains("jog 0.5 in"));
    t.keys(&["Right"]);
    let screen = t.wait_for("jog reply", 20, |s| {
        message(s).starts_with("jog +0.5 in: done")
    });
    let e1 = g.table().encoder_in;
    assert!(
        (e1 - e0 - 0.5).abs() <= 2.0 * COUNT_IN,
        "encoder {e0} → {e1} in for a 0.5 in jog\n{screen}"
    );
    t.keys(&["Left"]);
    t.wait_for("jog back reply", 20, |s| {
        message(s).starts_with("jog -0.5 in: done")
    });
    let e2 = g.table().encoder_in;
    assert!((e2 - e0).abs() <= 2.0 * COUNT_IN, "back: {e0} → {e2} in");
}

#[test]
fn terminal_a_refused_jog_shows_the_refusal_with_its_code() {
    let d = iard();
    let g = Grpc::new(&d);
    let t = Tmux::console(&d, "refused");
    t.wait_display();
    let e0 = g.table().encoder_in;
    // 0.1 → 0.5 → 1 → 5 in: a 5 in jog back from below 5 in passes the 0 in limit.
    assert!(e0 < 5.0, "the lab's table starts at {e0} in");
    t.keys(&["+", "+", "+"]);
    t.wait_for("jog step 5", 10, |s| s.contains("jog 5 in"));
    t.keys(&["Left"]);
    let screen = t.wait_for("refusal", 20, |s| {
        message(s).starts_with("jog -5 in: refused")
    });
    assert!(
        message(&screen).contains("OutOfRange") && message(&screen).contains("distance_in"),
        "{}",
        message(&screen)
    );
    let e1 = g.table().encoder_in;
    assert!((e1 - e0).abs() <= COUNT_IN, "refused, yet {e0} → {e1} in");
}

/// The console's own pid: the pane's shell's child.
fn console_pid(t: &Tmux) -> i32 {
    let shell = t.format("#{pane_pid}");
    let children = std::fs::read_to_string(format!("/proc/{shell}/task/{shell}/children")).unwrap();
    children.split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn terminal_star_q_and_sigterm_leave_cleanly_and_restore_the_terminal() {
    let d = iard();
    for (name, how) in [("star", "*"), ("q", "q"), ("term", "SIGTERM")] {
        let t = Tmux::console(&d, name);
        t.wait_display();
        assert_eq!(
            t.format("#{alternate_on}"),
            "1",
            "{name}: the console's screen"
        );
        if how == "SIGTERM" {
            // SAFETY: kill(2) on the console this test started.
            unsafe { libc::kill(console_pid(&t), libc::SIGTERM) };
        } else {
            t.keys(&[how]);
        }
        let screen = t.wait_for("EXIT=", 10, |s| s.contains("EXIT="));
        assert!(screen.contains("EXIT=0"), "{name}:\n{screen}");
        assert_eq!(
            t.format("#{alternate_on}"),
            "0",
            "{name}: alternate screen left"
        );
        if how == "SIGTERM" {
            assert!(screen.contains("ended by SIGTERM"), "{screen}");
        }
        // Raw mode is off: the tty is canonical and echoes again (stty after the exit).
        let screen = t.wait_for("TTY:", 10, |s| s.contains("TTY:"));
        assert!(
            screen.contains("TTY: icanon echo"),
            "{name}: raw mode left on?\n{screen}"
        );
    }
}

#[test]
fn terminal_a_console_whose_terminal_hangs_up_ends() {
    // tmux killed outright (no SIGHUP from it): the pty's master closes, and the
    // console must leave rather than spin on end-of-file (seen: 50 % of a core each,
    // for as long as nobody killed them).
    let d = iard();
    let t = Tmux::console(&d, "hangup");
    t.wait_display();
    let pid = console_pid(&t);
    let server: i32 = t.format("#{pid}").parse().unwrap();
    // SAFETY: signalling the test's own tmux server.
    unsafe { libc::kill(server, libc::SIGKILL) };
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let state = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        // Gone, or a zombie waiting for its (dead) parent's reaper.
        let after = state.rfind(')').map(|i| &state[i + 2..]).unwrap_or("");
        if state.is_empty() || after.starts_with('Z') {
            break;
        }
        if Instant::now() > deadline {
            // SAFETY: our own test's leftover process.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            panic!("the console {pid} still runs 10 s after its terminal hung up");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
