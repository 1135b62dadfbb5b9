//! Anorad table units (Appendix D): encoder counts, servo interrupts, and the F and
//! MA tables.

use crate::units::G_IN_S2;

/// EE1 encoder: 15.625 µin per count.
pub const COUNTS_PER_INCH: f64 = 64_000.0;
/// One servo interrupt.
pub const SERVO_INTERRUPT_S: f64 = 0.498e-3;
/// Maximum table velocity (F1000).
pub const MAX_VELOCITY_IN_S: f64 = 10.0;
/// Characters per second at 9600 baud, 7 data bits, even parity, 2 stop bits:
/// 1 start + 7 data + 1 parity + 2 stop = 11 bits per character.
pub const CHAR_TIME_S: f64 = 11.0 / 9600.0;

pub fn inches_to_counts(inches: f64) -> f64 {
    inches * COUNTS_PER_INCH
}

pub fn counts_to_inches(counts: f64) -> f64 {
    counts / COUNTS_PER_INCH
}

/// Inches as a command's count argument (A, I): `None` when not finite or beyond
/// the controller's seven digits (±9 999 999 counts = ±156 in).
pub fn command_counts(inches: f64) -> Option<i32> {
    let c = (inches * COUNTS_PER_INCH).round();
    (c.is_finite() && c.abs() <= 9_999_999.0).then_some(c as i32)
}

/// Counts per interrupt at `F` (0.1 % of 10 in/s per unit).
pub fn f_to_counts_per_interrupt(f: u32) -> f64 {
    f_to_velocity_in_s(f) * COUNTS_PER_INCH * SERVO_INTERRUPT_S
}

/// Velocity in in/s at `F`.
pub fn f_to_velocity_in_s(f: u32) -> f64 {
    MAX_VELOCITY_IN_S * f as f64 / 1000.0
}

/// `MAn`: 1/512 g × 2^n, n = 0..=11, in in/s². The manual's table rounds these.
pub fn ma_to_decel_in_s2(n: u32) -> f64 {
    G_IN_S2 / 512.0 * f64::powi(2.0, n as i32)
}

/// `MAn` in counts per interrupt².
pub fn ma_to_decel_counts_per_int2(n: u32) -> f64 {
    ma_to_decel_in_s2(n) * COUNTS_PER_INCH * SERVO_INTERRUPT_S * SERVO_INTERRUPT_S
}

/// Acceleration in in/s² from counts per interrupt².
pub fn counts_per_int2_to_in_s2(a: f64) -> f64 {
    a / COUNTS_PER_INCH / (SERVO_INTERRUPT_S * SERVO_INTERRUPT_S)
}

/// Velocity in in/s from counts per interrupt.
pub fn counts_per_int_to_in_s(v: f64) -> f64 {
    v / COUNTS_PER_INCH / SERVO_INTERRUPT_S
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ma_table_matches_manual() {
        // The manual: MA0 = .7539, MA4 = 12.063, MA7 = 96.5, MA9 = 386, MA11 = 1544 in/s².
        for (n, manual) in [
            (0, 0.7539),
            (4, 12.063),
            (7, 96.5),
            (9, 386.0),
            (11, 1544.0),
        ] {
            let got = ma_to_decel_in_s2(n);
            assert!(
                (got - manual).abs() / manual < 0.002,
                "MA{n}: {got} vs {manual}"
            );
        }
    }

    #[test]
    fn f_and_char_time() {
        assert_eq!(f_to_velocity_in_s(1000), 10.0);
        assert_eq!(f_to_velocity_in_s(250), 2.5);
        // 10 in/s = 640000 counts/s = 318.72 counts per 0.498 ms interrupt.
        assert!((f_to_counts_per_interrupt(1000) - 318.72).abs() < 1e-9);
        // 'Q' plus six hex digits and CR: 8 characters = 9.17 ms.
        assert!((8.0 * CHAR_TIME_S - 9.1667e-3).abs() < 1e-6);
    }
}
