//! Sources of true acceleration along the sensitive axis: scripted profiles for tests
//! and tools; the simulated table provides another.

use crate::units::G_IN_S2;

/// The true acceleration at a time. Called with non-decreasing times.
pub trait MotionSource: Send {
    /// Acceleration along the sensitive axis, in/s², at `t_s` since start.
    fn accel_in_s2(&mut self, t_s: f64) -> f64;
}

/// Scripted motion profiles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// No motion.
    Rest,
    /// A constant acceleration, in G.
    Constant { accel_g: f64 },
    /// `amplitude·sin(2π·f·t)`, in G.
    Sinusoid { amplitude_g: f64, freq_hz: f64 },
}

impl MotionSource for Motion {
    fn accel_in_s2(&mut self, t_s: f64) -> f64 {
        match *self {
            Motion::Rest => 0.0,
            Motion::Constant { accel_g } => accel_g * G_IN_S2,
            Motion::Sinusoid {
                amplitude_g,
                freq_hz,
            } => amplitude_g * G_IN_S2 * (2.0 * std::f64::consts::PI * freq_hz * t_s).sin(),
        }
    }
}

impl std::str::FromStr for Motion {
    type Err = String;

    /// `rest`, `const:G`, `sine:AMPLITUDE_G:FREQ_HZ`.
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let num = |x: &str, what: &str| -> Result<f64, String> {
            x.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{what} {x:?} is not a finite number"))
        };
        match parts.as_slice() {
            ["rest"] => Ok(Motion::Rest),
            ["const", g] => Ok(Motion::Constant {
                accel_g: num(g, "acceleration")?,
            }),
            ["sine", a, f] => {
                let freq_hz = num(f, "frequency")?;
                if freq_hz <= 0.0 {
                    return Err(format!("frequency {f:?} must be positive"));
                }
                Ok(Motion::Sinusoid {
                    amplitude_g: num(a, "amplitude")?,
                    freq_hz,
                })
            }
            _ => Err(format!(
                "{s:?}: expected rest, const:G or sine:AMPLITUDE_G:FREQ_HZ"
            )),
        }
    }
}
