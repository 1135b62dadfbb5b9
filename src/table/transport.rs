//! Byte transports for the table: serial ports (real or pseudo-terminal) and an
//! in-memory pipe, behind one small trait so the driver and the simulator's server
//! are the same code over all of them.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// Whether a read error only means "no data yet" (timed out, would block,
/// interrupted) rather than a failed line.
pub fn no_data_yet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

/// A byte stream with a read timeout. A read that times out returns
/// `ErrorKind::TimedOut` (or `WouldBlock`); end of stream returns `Ok(0)`.
pub trait Transport: Read + Write + Send {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()>;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        (**self).set_read_timeout(timeout)
    }
}

impl Transport for serialport::TTYPort {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        serialport::SerialPort::set_timeout(self, timeout).map_err(io::Error::other)
    }
}

impl Transport for Box<dyn serialport::SerialPort> {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        self.set_timeout(timeout).map_err(io::Error::other)
    }
}

/// Line settings for the controller's port (Appendix D: 9600 baud, 7E2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialSettings {
    pub baud: u32,
    pub data_bits: u8,
    /// `none`, `even` or `odd`.
    pub parity: String,
    pub stop_bits: u8,
}

impl Default for SerialSettings {
    fn default() -> Self {
        Self {
            baud: 9600,
            data_bits: 7,
            parity: "even".into(),
            stop_bits: 2,
        }
    }
}

/// Opens a serial device with `settings`. On a pseudo-terminal 7E2 is accepted
/// but not enforced (it reads back 8N1); the driver masks to 7 bits either way.
pub fn open_serial(path: &str, settings: &SerialSettings) -> Result<serialport::TTYPort, String> {
    use serialport::{DataBits, Parity, StopBits};
    let data_bits = match settings.data_bits {
        5 => DataBits::Five,
        6 => DataBits::Six,
        7 => DataBits::Seven,
        8 => DataBits::Eight,
        n => return Err(format!("data_bits = {n}: must be 5, 6, 7 or 8")),
    };
    let parity = match settings.parity.as_str() {
        "none" => Parity::None,
        "even" => Parity::Even,
        "odd" => Parity::Odd,
        p => return Err(format!("parity = {p:?}: must be none, even or odd")),
    };
    let stop_bits = match settings.stop_bits {
        1 => StopBits::One,
        2 => StopBits::Two,
        n => return Err(format!("stop_bits = {n}: must be 1 or 2")),
    };
    if settings.baud == 0 {
        return Err("baud = 0: must be positive".into());
    }
    serialport::new(path, settings.baud)
        .data_bits(data_bits)
        .parity(parity)
        .stop_bits(stop_bits)
        .timeout(Duration::from_millis(100))
        .open_native()
        .map_err(|e| format!("{path}: {e}"))
}

#[derive(Debug, Default)]
struct Channel {
    bytes: VecDeque<u8>,
    closed: bool,
}

type Shared = Arc<(Mutex<Channel>, Condvar)>;

/// One end of an in-memory byte pipe.
#[derive(Debug)]
pub struct PipeEnd {
    rx: Shared,
    tx: Shared,
    timeout: Duration,
}

/// A connected pair of in-memory byte streams, like a null-modem cable.
pub fn pipe() -> (PipeEnd, PipeEnd) {
    let a: Shared = Arc::default();
    let b: Shared = Arc::default();
    let t = Duration::from_millis(100);
    (
        PipeEnd {
            rx: a.clone(),
            tx: b.clone(),
            timeout: t,
        },
        PipeEnd {
            rx: b,
            tx: a,
            timeout: t,
        },
    )
}

fn lock(s: &Shared) -> std::sync::MutexGuard<'_, Channel> {
    // A poisoned pipe still holds valid bytes; keep using it.
    s.0.lock().unwrap_or_else(|e| e.into_inner())
}

impl Read for PipeEnd {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Ok(0);
        }
        let mut ch = lock(&self.rx);
        let deadline = std::time::Instant::now() + self.timeout;
        while ch.bytes.is_empty() {
            if ch.closed {
                return Ok(0);
            }
            let now = std::time::Instant::now();
            if now >= deadline {
                return Err(io::ErrorKind::TimedOut.into());
            }
            ch = self
                .rx
                .1
                .wait_timeout(ch, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        let n = buf.len().min(ch.bytes.len());
        for (dst, src) in buf.iter_mut().zip(ch.bytes.drain(..n)) {
            *dst = src;
        }
        Ok(n)
    }
}

impl Write for PipeEnd {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut ch = lock(&self.tx);
        if ch.closed {
            return Err(io::ErrorKind::BrokenPipe.into());
        }
        ch.bytes.extend(buf);
        self.tx.1.notify_all();
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Drop for PipeEnd {
    fn drop(&mut self) {
        for s in [&self.rx, &self.tx] {
            lock(s).closed = true;
            s.1.notify_all();
        }
    }
}

impl Transport for PipeEnd {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        self.timeout = timeout;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pipe_passes_bytes_times_out_and_closes() {
        let (mut a, mut b) = pipe();
        a.write_all(b"Q").unwrap();
        let mut buf = [0u8; 4];
        assert_eq!(b.read(&mut buf).unwrap(), 1);
        assert_eq!(buf[0], b'Q');
        b.set_read_timeout(Duration::from_millis(5)).unwrap();
        assert_eq!(
            b.read(&mut buf).unwrap_err().kind(),
            io::ErrorKind::TimedOut
        );
        drop(a);
        assert_eq!(b.read(&mut buf).unwrap(), 0);
        assert_eq!(b.write(b"x").unwrap_err().kind(), io::ErrorKind::BrokenPipe);
    }
}
