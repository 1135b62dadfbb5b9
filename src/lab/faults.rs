//! Faults injected into the simulated lab on purpose — from the configuration
//! (`[[lab.inject]]`, at set times) or the test-only `LabService/InjectFault` — so that
//! every way the hardware can fail is exercised end to end through the daemon's real
//! code paths: serial silence, line noise, a controller reset, a limit switch trip, a
//! DAS stall and converter saturation.
//!
//! Invariant: the DAS-side faults are atomics only (they are read on the real-time
//! sampling thread, inside the simulated accelerometer); the table-side faults go
//! through [`LineFaults`], acted on by the table simulator's serving loop.

use crate::table::server::LineFaults;
use crate::units::G_IN_S2;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// What to inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultInjection {
    /// The controller neither hears nor answers for `duration_s`.
    SerialSilence,
    /// `bytes` of line noise, received by both the controller and the driver (default
    /// 0x05: an axis address byte, the stray byte that once cut the daemon off).
    GarbageBytes,
    /// The controller's processor resets: address, homing and offsets lost.
    ControllerReset,
    /// The + limit switch trips where the table is.
    LimitHit,
    /// The DAS stops delivering for `duration_s` (the sampling thread's read blocks).
    DasStall,
    /// The accelerometer sees 3 G more than the table's motion for `duration_s`: the
    /// converters saturate.
    ConverterSaturation,
    /// The sampling loop is descheduled for `duration_s` (a frozen daemon): its next
    /// wake-up comes that late, and what the DAS overwrote meanwhile is lost. The
    /// one fault of the virtual-time lab too (`SamplerShared::freeze_ns`).
    SamplerFreeze,
}

impl FaultInjection {
    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "serial-silence" => Self::SerialSilence,
            "garbage-bytes" => Self::GarbageBytes,
            "controller-reset" => Self::ControllerReset,
            "limit-hit" => Self::LimitHit,
            "das-stall" => Self::DasStall,
            "converter-saturation" => Self::ConverterSaturation,
            "sampler-freeze" => Self::SamplerFreeze,
            _ => return None,
        })
    }
}

/// The extra acceleration [`FaultInjection::ConverterSaturation`] applies: 3 G, past
/// both profiles' ranges (±1 G AD1170 board at 4000 V/A, ±2 G modern).
pub const SATURATION_ACCEL_IN_S2: f64 = 3.0 * G_IN_S2;

/// A fault in the configuration: `[[lab.inject]] at_s = 5, kind = "das-stall",
/// duration_s = 1`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledFault {
    /// Seconds after the daemon starts serving.
    pub at_s: f64,
    pub kind: FaultInjection,
    #[serde(default = "one_second")]
    pub duration_s: f64,
    #[serde(default)]
    pub bytes: Vec<u8>,
}

fn one_second() -> f64 {
    1.0
}

/// Longest silence, stall or saturation one injection may ask for.
pub const MAX_DURATION_S: f64 = 60.0;
/// Most garbage bytes in one injection.
pub const MAX_BYTES: usize = 4096;

/// `len` bytes of line noise from `seed` (xorshift64*): the garbage-bytes drills of
/// `iarctl bench safety` and the stop path's tests, reproducible per seed.
pub fn line_noise(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 56) as u8
        })
        .collect()
}

/// Checks an injection's arguments; the message names the field.
pub fn check(duration_s: f64, bytes: &[u8]) -> Result<(), String> {
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_DURATION_S) {
        return Err(format!(
            "duration_s = {duration_s}: must be in (0, {MAX_DURATION_S}]"
        ));
    }
    if bytes.len() > MAX_BYTES {
        return Err(format!("bytes: {} bytes, at most {MAX_BYTES}", bytes.len()));
    }
    Ok(())
}

impl ScheduledFault {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.at_s.is_finite() && (0.0..=86_400.0).contains(&self.at_s)) {
            return Err(format!("at_s = {}: must be in [0, 86400]", self.at_s));
        }
        check(self.duration_s, &self.bytes)
    }
}

/// The lab's fault switches, shared by the daemon (which injects) and the lab.
#[derive(Debug)]
pub struct LabFaults {
    pub line: Arc<LineFaults>,
    epoch: Instant,
    /// DAS stall until this many ns after the epoch (0: none).
    stall_until_ns: AtomicU64,
    /// Saturating input until this sample time (f64 bits; lab seconds).
    saturate_until_s: AtomicU64,
}

impl LabFaults {
    pub fn new(epoch: Instant) -> Self {
        Self {
            line: Arc::new(LineFaults::default()),
            epoch,
            stall_until_ns: AtomicU64::new(0),
            saturate_until_s: AtomicU64::new(0f64.to_bits()),
        }
    }

    fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Injects one fault now.
    pub fn inject(&self, kind: FaultInjection, duration_s: f64, bytes: &[u8]) {
        let now = self.now_s();
        match kind {
            FaultInjection::SerialSilence => self.line.silence(now, duration_s),
            FaultInjection::GarbageBytes => {
                self.line
                    .garbage(if bytes.is_empty() { &[0x05] } else { bytes })
            }
            FaultInjection::ControllerReset => self.line.reset(),
            FaultInjection::LimitHit => self.line.limit(true),
            FaultInjection::DasStall => {
                let until = ((now + duration_s) * 1e9) as u64;
                self.stall_until_ns.fetch_max(until, Ordering::Relaxed);
            }
            // The sampling loop's, injected through `SamplerShared` (Core::inject).
            FaultInjection::SamplerFreeze => {}
            FaultInjection::ConverterSaturation => {
                // The DAS reads the table up to its delay behind the wall clock: start
                // from the wall clock's now, which covers the samples about to be read.
                let until = now + duration_s;
                self.saturate_until_s
                    .store(until.to_bits(), Ordering::Relaxed);
            }
        }
    }

    /// Called by the simulated accelerometer (sampling thread): blocks while a DAS
    /// stall is injected — that is the fault — and returns the extra acceleration at
    /// lab time `t_s`.
    pub fn on_sensor_read(&self, t_s: f64) -> f64 {
        let until = self.stall_until_ns.load(Ordering::Relaxed);
        if until != 0 {
            let now = self.epoch.elapsed().as_nanos() as u64;
            if now < until {
                std::thread::sleep(Duration::from_nanos(until - now));
            }
            self.stall_until_ns.store(0, Ordering::Relaxed);
        }
        let sat = f64::from_bits(self.saturate_until_s.load(Ordering::Relaxed));
        if t_s < sat && sat - t_s < MAX_DURATION_S + 1.0 {
            SATURATION_ACCEL_IN_S2
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn configured_faults_parse_and_bad_ones_are_named() {
        #[derive(serde::Deserialize)]
        struct W {
            inject: Vec<ScheduledFault>,
        }
        let w: W = toml::from_str(
            "[[inject]]\nat_s = 2\nkind = \"das-stall\"\n[[inject]]\nat_s = 3\nkind = \"garbage-bytes\"\nbytes = [5, 255]",
        )
        .unwrap();
        assert_eq!(w.inject[0].kind, FaultInjection::DasStall);
        assert_eq!(w.inject[0].duration_s, 1.0);
        assert_eq!(w.inject[1].bytes, vec![5, 255]);
        assert!(w.inject.iter().all(|f| f.validate().is_ok()));
        let bad = ScheduledFault {
            duration_s: 1e9,
            ..w.inject[0].clone()
        };
        assert!(bad.validate().unwrap_err().contains("duration_s"));
        assert!(toml::from_str::<W>("[[inject]]\nat_s = 1\nkind = \"meteor\"").is_err());
    }

    #[test]
    fn saturation_lasts_its_duration_in_lab_time() {
        let f = LabFaults::new(Instant::now());
        assert_eq!(f.on_sensor_read(0.0), 0.0);
        f.inject(FaultInjection::ConverterSaturation, 0.5, &[]);
        let now = f.now_s();
        assert_eq!(f.on_sensor_read(now), SATURATION_ACCEL_IN_S2);
        assert_eq!(f.on_sensor_read(now + 0.6), 0.0);
    }
}
