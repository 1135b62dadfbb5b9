//! The two-AD1170 card of §4 and Appendix A: register map (Table 6), the converter's
//! command set and status bits, timing, and the register-level driver. The emulated
//! card implements the same ports, so the driver cannot tell it from the real one.

pub mod card;
pub mod chip;
pub mod driver;

/// Table 6: offsets from the base address.
pub mod reg {
    /// Converter A (AD#1): status (read) / command (write).
    pub const A_STATUS: u16 = 0;
    pub const A_COMMAND: u16 = 0;
    pub const A_LOW: u16 = 1;
    pub const A_PARAM1: u16 = 1;
    pub const A_MID: u16 = 2;
    pub const A_PARAM2: u16 = 2;
    pub const A_HIGH: u16 = 3;
    /// Converter B (AD#2) is the same layout at +4.
    pub const B_OFFSET: u16 = 4;
    pub const COUNTER_LOW: u16 = 8;
    pub const COUNTER_HIGH: u16 = 9;
    pub const COUNTER_START: u16 = 10;
    pub const COUNTER_STOP: u16 = 11;
    pub const COUNTER_LATCH: u16 = 12;
}

/// Status byte bits (Fig. 7).
pub mod status {
    pub const BUSY: u8 = 1 << 0;
    pub const DATA_RDY: u8 = 1 << 1;
    pub const DATA_SAT: u8 = 1 << 2;
    pub const CMD_ERR: u8 = 1 << 3;
    pub const INT: u8 = 1 << 4;
    pub const PWRUP: u8 = 1 << 5;
}

/// Opcodes (Appendix A). `|c` variants take a 3-bit code in the low bits.
pub mod op {
    pub const CNV: u8 = 0x08;
    pub const CNVP: u8 = 0x10;
    pub const ECAL: u8 = 0x18;
    pub const ELS: u8 = 0x20;
    pub const EIS: u8 = 0x28;
    pub const SDF: u8 = 0x30;
    pub const SDI: u8 = 0x38;
    pub const SDC: u8 = 0x40;
    pub const SAVA: u8 = 0x48;
    pub const RESA: u8 = 0x68;
    pub const NULL: u8 = 0x70;
    pub const NULEN: u8 = 0x78;
    pub const NULDI: u8 = 0x80;
    pub const EOI: u8 = 0x88;
    pub const RST: u8 = 0x90;
    pub const WRNV: u8 = 0x98;
    pub const RDNV: u8 = 0xA0;
    pub const CALDI: u8 = 0xB0;
    pub const CALEN: u8 = 0xB8;
    pub const SCAL: u8 = 0xC0;
}

/// Integration-time codes (Fig. 10); code 7 selects the EIS/ELS period.
pub const PRESET_TINT_S: [f64; 7] = [1e-3, 10e-3, 16.667e-3, 20e-3, 100e-3, 166.67e-3, 300e-3];
pub const TINT_EIS: u8 = 7;
/// The computation phase after integration.
pub const COMPUTE_S: f64 = 3e-3;
/// NULEN lengthens each conversion by this much.
pub const NULEN_EXTRA_S: f64 = 0.7e-3;
/// EIS period quantum: T(int) = (2^16 − N) × 21.333 µs.
pub const EIS_QUANTUM_S: f64 = 21.333e-6;
pub const TINT_MIN_S: f64 = 1e-3;
pub const TINT_MAX_S: f64 = 350e-3;
/// Non-volatile memory endurance (write cycles, minimum).
pub const NV_ENDURANCE: u32 = 1000;
/// Span of the converter, volts (±5 V).
pub const SPAN_V: f64 = 10.0;
/// Linear input range.
pub const LINEAR_V: f64 = 6.0;
/// The listing's format: 22-bit offset binary (SDF parameter 0x0F).
pub const FORMAT_22_OFFSET: u8 = 0x0F;

/// Fig. 4's "CAL DISABLED" column: typical peak-to-peak noise (±ppm of span, the
/// bound not exceeded by 95 % of conversions) against T(int).
pub const NOISE_PPM: [(f64, f64); 7] = [
    (1e-3, 110.0),
    (10e-3, 12.0),
    (16.7e-3, 8.0),
    (20e-3, 7.0),
    (100e-3, 3.5),
    (166.7e-3, 3.5),
    (300e-3, 3.5),
];

/// Peak-to-peak noise (±ppm of span) at `tint_s`, interpolated log-log in Fig. 4.
pub fn noise_ppm(tint_s: f64) -> f64 {
    let t = tint_s.clamp(NOISE_PPM[0].0, NOISE_PPM[6].0);
    for w in NOISE_PPM.windows(2) {
        let ((t0, n0), (t1, n1)) = (w[0], w[1]);
        if t <= t1 {
            let f = (t.ln() - t0.ln()) / (t1.ln() - t0.ln());
            return (n0.ln() + f * (n1.ln() - n0.ln())).exp();
        }
    }
    NOISE_PPM[6].1
}

/// EIS parameter for an integration time: `N = 2^16 − T(int)/21.333 µs`.
pub fn eis_value(tint_s: f64) -> Option<u16> {
    if !(TINT_MIN_S..=TINT_MAX_S).contains(&tint_s) {
        return None;
    }
    let n = 65536.0 - (tint_s / EIS_QUANTUM_S).round();
    (0.0..=65535.0).contains(&n).then_some(n as u16)
}

/// The integration time an EIS value selects.
pub fn eis_tint_s(n: u16) -> f64 {
    (65536 - n as u32) as f64 * EIS_QUANTUM_S
}

/// Data bits of an SDF format code.
pub fn format_bits(code: u8) -> u32 {
    (code & 0x0F) as u32 + 7
}

/// Volts from the three data bytes in format `code` (the listing's formula for
/// 22-bit offset binary: 10·code/2²² − 5).
pub fn code_to_volts(raw: u32, code: u8) -> f64 {
    let bits = format_bits(code);
    let scale = SPAN_V / f64::powi(2.0, bits as i32);
    if code & 0x10 != 0 {
        // Two's complement, sign-extended through the high byte.
        let v = ((raw << 8) as i32) >> 8;
        v as f64 * scale
    } else {
        (raw & 0x00FF_FFFF) as f64 * scale - SPAN_V / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn code_to_volts_at_zero_mid_and_full_scale() {
        // 22-bit offset binary: 0 → −5 V, 2^21 → 0 V, 2^22 − 1 → +5 V − 1 LSB.
        assert_eq!(code_to_volts(0, FORMAT_22_OFFSET), -5.0);
        assert_eq!(code_to_volts(1 << 21, FORMAT_22_OFFSET), 0.0);
        assert_eq!(
            code_to_volts((1 << 22) - 1, FORMAT_22_OFFSET),
            5.0 - 10.0 / 4_194_304.0
        );
        // 16-bit two's complement: 0xFFFF8000 sign-extended = −32768 → −5 V.
        assert_eq!(code_to_volts(0x00FF_8000, 0x10 | 9), -5.0);
        assert_eq!(format_bits(FORMAT_22_OFFSET), 22);
    }

    #[test]
    fn eis_formula() {
        // N = 65536 − T/21.333 µs: 1 ms → 65536 − 46.875 → 65489 (rounded).
        assert_eq!(eis_value(1e-3), Some(65489));
        // 100 ms / 21.333 µs = 4687.6 → 4688 quanta → N = 65536 − 4688 = 60848.
        assert_eq!(eis_value(100e-3), Some(60848));
        assert!((eis_tint_s(60848) - 0.1).abs() < 21.333e-6);
        assert_eq!(eis_value(0.5e-3), None);
        assert_eq!(eis_value(0.4), None);
    }

    #[test]
    fn noise_table() {
        // At the table's own points the interpolation returns the table's values.
        for (t, ppm) in NOISE_PPM {
            assert!((noise_ppm(t) - ppm).abs() < 1e-9 * ppm, "{t}");
        }
        let mid = noise_ppm(3e-3);
        assert!(mid < 110.0 && mid > 12.0);
    }
}
