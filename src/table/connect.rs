//! Opening the table by name: a serial device path, or `sim` for a simulated
//! controller served in-process over an in-memory pipe.

use super::driver::{DriverConfig, Table, TableError};
use super::protocol::{AXIS_ADDRESS, Command};
use super::server::{self, SimHandle, SimOptions};
use super::transport::{PipeEnd, SerialSettings, Transport, open_serial, pipe};
use std::io::{self, Read, Write};
use std::time::Duration;

/// Either kind of link, so one driver type serves both.
pub enum Link {
    Serial(serialport::TTYPort),
    Pipe(PipeEnd),
}

impl Read for Link {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Link::Serial(p) => p.read(buf),
            Link::Pipe(p) => p.read(buf),
        }
    }
}

impl Write for Link {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Link::Serial(p) => p.write(buf),
            Link::Pipe(p) => p.write(buf),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        match self {
            Link::Serial(p) => p.flush(),
            Link::Pipe(p) => p.flush(),
        }
    }
}

impl Transport for Link {
    fn set_read_timeout(&mut self, timeout: Duration) -> io::Result<()> {
        match self {
            Link::Serial(p) => p.set_read_timeout(timeout),
            Link::Pipe(p) => p.set_read_timeout(timeout),
        }
    }
}

/// A driver and, for `sim`, the simulator it talks to (kept alive with it).
pub struct Connection {
    pub table: Table<Link>,
    pub sim: Option<SimHandle>,
}

/// Opens `port` and addresses the axis.
pub fn connect(
    port: &str,
    settings: &SerialSettings,
    cfg: DriverConfig,
) -> Result<Connection, TableError> {
    let (link, sim) = if port == "sim" {
        let (ours, theirs) = pipe();
        (
            Link::Pipe(ours),
            Some(server::spawn(theirs, SimOptions::default())),
        )
    } else {
        (
            Link::Serial(open_serial(port, settings).map_err(TableError::Disconnected)?),
            None,
        )
    };
    let mut table = Table::new(link, cfg);
    table.send(&[Command::Address(AXIS_ADDRESS)])?;
    Ok(Connection { table, sim })
}
