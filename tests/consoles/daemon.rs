#![allow(dead_code)]
//! An iard process on the simulated lab for the console tests: its own state
//! directory, free ports for gRPC and the web console, stderr kept in a log file.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A free loopback port (bound, read, released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A running iard; killed (SIGKILL) when dropped, after `stop` otherwise.
pub struct Iard {
    pub child: Child,
    pub grpc_port: u16,
    /// The web console's port (`[web] listen = 127.0.0.1:<port>`).
    pub web_port: u16,
    pub state: tempfile::TempDir,
    pub log: PathBuf,
}

impl Iard {
    /// Starts iard with `extra` appended to its configuration (`[rt] priority = 50`,
    /// SCHED_FIFO where permitted as tests/daemon.rs has it, and the web console on a
    /// free port are already there) and waits until GetStatus answers and health is
    /// SERVING.
    pub fn start(extra: &str) -> Iard {
        Self::start_with_top_level("", extra)
    }

    /// As `start`, with `top` (top-level keys such as `tokens = [...]`, which must
    /// come before any section) at the head of the configuration.
    pub fn start_with_top_level(top: &str, extra: &str) -> Iard {
        Self::spawn(top, 50, extra)
    }

    /// As `start`, with the sampling thread at SCHED_FIFO `priority` (`[rt]
    /// priority`): for a live set that must not lose samples on a busy machine.
    pub fn start_realtime(priority: u8, extra: &str) -> Iard {
        Self::spawn("", priority, extra)
    }

    fn spawn(top: &str, priority: u8, extra: &str) -> Iard {
        let state = tempfile::tempdir().unwrap();
        let (grpc_port, web_port) = (free_port(), free_port());
        let cfg = state.path().join("iard.toml");
        std::fs::write(
            &cfg,
            format!(
                "{top}\n[rt]\npriority = {priority}\n[web]\nlisten = \"127.0.0.1:{web_port}\"\n{extra}\n"
            ),
        )
        .unwrap();
        let log = state.path().join("iard.log");
        let child = Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--listen", &format!("127.0.0.1:{grpc_port}")])
            .args(["--state-dir", state.path().to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut d = Iard {
            child,
            grpc_port,
            web_port,
            state,
            log,
        };
        d.wait_serving();
        d
    }

    pub fn grpc_url(&self) -> String {
        format!("http://127.0.0.1:{}", self.grpc_port)
    }

    pub fn web_url(&self) -> String {
        format!("http://127.0.0.1:{}/", self.web_port)
    }

    /// The daemon's stderr so far.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// `iarctl --addr <this daemon> args…`.
    pub fn iarctl(&self, args: &[&str]) -> std::process::Output {
        let url = self.grpc_url();
        let mut all = vec!["--addr", url.as_str()];
        all.extend_from_slice(args);
        super::common::iarctl(&all)
    }

    fn wait_serving(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(180);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                panic!("iard exited ({s}) before serving:\n{}", self.log_text());
            }
            let out = self.iarctl(&["status"]);
            if out.status.success() && String::from_utf8_lossy(&out.stdout).contains("SERVING") {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "iard not SERVING after 180 s:\n{}",
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(300));
        }
    }

    /// SIGTERM, then the exit status (SIGKILL after 20 s).
    pub fn stop(mut self) -> std::process::ExitStatus {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                return self.child.wait().unwrap();
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Iard {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
