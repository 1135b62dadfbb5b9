//! Port I/O for the AD1170 card: the trait the register-level driver is generic
//! over, and the Linux `/dev/port` implementation. The emulated card is the other.

use std::fs::File;
use std::os::unix::fs::FileExt;

/// The card's default I/O base address.
pub const DEFAULT_BASE: u16 = 0x380;

/// Byte-wide port I/O relative to the card's base address.
pub trait PortIo: Send {
    fn inb(&mut self, offset: u16) -> Result<u8, PortError>;
    fn outb(&mut self, offset: u16, value: u8) -> Result<(), PortError>;

    /// Switches the converters' input to an external voltage (SW2), where the card
    /// can do it itself; `false` when an operator has to (the real card).
    fn set_external_input(&mut self, volts: Option<f64>) -> bool {
        let _ = volts;
        false
    }

    /// Non-volatile write cycles so far, where known.
    fn nv_writes(&self) -> Option<u32> {
        None
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PortError {
    #[error("opening /dev/port: {0} (port I/O needs root or CAP_SYS_RAWIO)")]
    Permission(String),
    #[error("port I/O at {address:#x}: {message}")]
    Io { address: u32, message: String },
    #[error("offset {0:#x} is outside the card's 16 ports")]
    Offset(u16),
}

/// `/dev/port`: each byte offset is an I/O port.
pub struct DevPort {
    file: File,
    base: u16,
}

impl DevPort {
    pub fn open(base: u16) -> Result<Self, PortError> {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open("/dev/port")
            .map_err(|e| PortError::Permission(e.to_string()))?;
        Ok(Self { file, base })
    }

    fn address(&self, offset: u16) -> Result<u64, PortError> {
        if offset > 15 {
            return Err(PortError::Offset(offset));
        }
        Ok(self.base as u64 + offset as u64)
    }
}

impl PortIo for DevPort {
    fn inb(&mut self, offset: u16) -> Result<u8, PortError> {
        let a = self.address(offset)?;
        let mut b = [0u8];
        self.file
            .read_exact_at(&mut b, a)
            .map_err(|e| PortError::Io {
                address: a as u32,
                message: e.to_string(),
            })?;
        Ok(b[0])
    }

    fn outb(&mut self, offset: u16, value: u8) -> Result<(), PortError> {
        let a = self.address(offset)?;
        self.file
            .write_all_at(&[value], a)
            .map_err(|e| PortError::Io {
                address: a as u32,
                message: e.to_string(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permission_error_says_what_is_needed() {
        let e = PortError::Permission("Permission denied (os error 13)".into());
        assert!(e.to_string().contains("root or CAP_SYS_RAWIO"));
        assert!(e.to_string().contains("/dev/port"));
    }
}
