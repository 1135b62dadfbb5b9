//! The DAS end to end: the register-level AD1170 driver against the emulated card
//! (set-up sequence, interleaving, codes, counter and EIS arithmetic, limits, CMD
//! ERR, Fig. 4 noise, ECAL, non-volatile memory), the sensor through the card, the
//! modern profile, recording and replay, and the `iarctl` commands.

mod common;

use common::iarctl;

use iar::das::ad1170::card::{CardConfig, EmulatedCard};
use iar::das::ad1170::driver::{Ad1170Config, Ad1170Das, Converter};
use iar::das::ad1170::{noise_ppm, op, status};
use iar::das::modern::{self, ModernDas};
use iar::das::port::{PortError, PortIo};
use iar::das::record::{Format, Writer};
use iar::das::replay::ReplayDas;
use iar::das::{Das, DasErrorKind, Sample};
use iar::dsp::butterworth::analog_response;
use iar::sensor::Qa2000Params;
use iar::sensor::analog::Input;
use iar::sensor::motion::Motion;
use std::sync::{Arc, Mutex};

/// Every port access, in order: (write?, offset, value).
type Log = Arc<Mutex<Vec<(bool, u16, u8)>>>;

struct Logged<P> {
    inner: P,
    log: Log,
}

impl<P: PortIo> PortIo for Logged<P> {
    fn inb(&mut self, offset: u16) -> Result<u8, PortError> {
        let v = self.inner.inb(offset)?;
        self.log.lock().unwrap().push((false, offset, v));
        Ok(v)
    }
    fn outb(&mut self, offset: u16, value: u8) -> Result<(), PortError> {
        self.log.lock().unwrap().push((true, offset, value));
        self.inner.outb(offset, value)
    }
}

fn card(sensor: Qa2000Params, motion: Motion, seed: u64) -> EmulatedCard {
    EmulatedCard::new(
        CardConfig {
            seed,
            sensor,
            ..CardConfig::default()
        },
        Box::new(motion),
    )
    .unwrap()
}

fn das(sensor: Qa2000Params, motion: Motion) -> Ad1170Das<EmulatedCard> {
    Ad1170Das::new(card(sensor, motion, 1), Ad1170Config::default())
}

#[test]
fn setup_sequence_counter_and_eis_as_the_listing() {
    let log = Log::default();
    let mut d = Ad1170Das::new(
        Logged {
            inner: card(Qa2000Params::default(), Motion::Rest, 1),
            log: log.clone(),
        },
        Ad1170Config::default(),
    );
    let actual = d.configure(300.0).unwrap();
    // The report's logs: 300 Hz requested → 300.03 Hz (load = floor(2e6/300) = 6666).
    assert!((actual - 2.0e6 / 6666.0).abs() < 1e-9);
    assert!((actual - 300.03).abs() < 5e-4);
    let writes: Vec<(u16, u8)> = log
        .lock()
        .unwrap()
        .iter()
        .filter(|e| e.0)
        .map(|e| (e.1, e.2))
        .collect();
    // Each converter gets the listing's set-up in order: RST, SDC|300 ms, SDF (param 1 =
    // 0x0F, 22-bit offset binary), CALDI, NULDI, SCAL; then EIS and SDI 7.
    // The slot 2/fs holds T(int) + 3 ms + a 1 ms read window (when T(int) stays ≥ 1 ms).
    // Worked by hand for load 6666: the slot is 2·6666/2 MHz = 6.666 ms; less 3 ms of
    // conversion and the 1 ms window leaves 2.666 ms = 124.97 quanta of 21.333 µs, so
    // T(int) = 124 quanta = 2.6453 ms and EIS's N = 65536 − 124 = 65412 = 0xFF84.
    let slot = 6.666e-3;
    let quanta = 124.0;
    let n: u16 = 0xFF84;
    for base in [0u16, 4] {
        let cmds: Vec<u8> = writes.iter().filter(|w| w.0 == base).map(|w| w.1).collect();
        assert_eq!(
            cmds,
            vec![
                op::RST,
                op::SDC | 6,
                op::SDF,
                op::CALDI,
                op::NULDI,
                op::SCAL,
                op::EIS,
                op::SDI | 7
            ]
        );
        let p1: Vec<u8> = writes
            .iter()
            .filter(|w| w.0 == base + 1)
            .map(|w| w.1)
            .collect();
        let p2: Vec<u8> = writes
            .iter()
            .filter(|w| w.0 == base + 2)
            .map(|w| w.1)
            .collect();
        assert_eq!(p1, vec![0x0F, 0x84], "SDF then EIS low byte");
        assert_eq!(p2, vec![0xFF], "EIS high byte");
        assert_eq!(n, 0xFF84);
    }
    // Counter: stopped first, load 6666 = 0x1A0A low then high.
    assert_eq!(writes[0], (11, 0));
    let low = writes.iter().rposition(|w| w.0 == 8).unwrap();
    assert_eq!((writes[low], writes[low + 1]), ((8, 0x0A), (9, 0x1A)));
    // T(int) = (65536 − N)·21.333 µs fits the converter's 2/fs slot with 3 ms to spare.
    assert!(
        (d.tint_s() - quanta * 21.333e-6).abs() < 1e-12,
        "{}",
        d.tint_s()
    );
    assert!(d.tint_s() + 3e-3 + 1e-3 <= slot + 1e-12);
}

#[test]
fn samples_interleave_a_then_b_high_byte_first() {
    let log = Log::default();
    let mut d = Ad1170Das::new(
        Logged {
            inner: card(Qa2000Params::default(), Motion::Rest, 1),
            log: log.clone(),
        },
        Ad1170Config::default(),
    );
    d.configure(200.0).unwrap();
    d.start().unwrap();
    log.lock().unwrap().clear();
    let samples: Vec<Sample> = (0..6).map(|_| d.read().unwrap()).collect();
    assert_eq!(
        samples.iter().map(|s| s.index).collect::<Vec<_>>(),
        vec![0, 1, 2, 3, 4, 5]
    );
    let data_reads: Vec<u16> = log
        .lock()
        .unwrap()
        .iter()
        .filter(|e| !e.0 && ![0, 4].contains(&e.1))
        .map(|e| e.1)
        .collect();
    assert_eq!(
        data_reads,
        vec![3, 2, 1, 7, 6, 5, 3, 2, 1, 7, 6, 5, 3, 2, 1, 7, 6, 5]
    );
    // Sample times follow the counter: k/fs.
    assert!((samples[5].time_s - 6.0 / 200.0).abs() < 1e-12);
}

#[test]
fn volts_at_zero_mid_and_full_scale_and_saturation() {
    let mut d = das(Qa2000Params::default(), Motion::Rest);
    d.configure(100.0).unwrap();
    for v in [-4.5, 0.0, 2.5, 4.9] {
        d.port_mut().set_input(Input::External { volts: v });
        let (got, sat) = d.convert_once(Converter::A).unwrap();
        // Gain residual after the factory ECAL (≈50 ppm), ±10 ppm-of-span INL, noise.
        assert!((got - v).abs() < 1e-3, "{v} V read {got}");
        assert!(!sat);
    }
    for v in [5.5, -5.5] {
        d.port_mut().set_input(Input::External { volts: v });
        let (got, sat) = d.convert_once(Converter::B).unwrap();
        assert!(sat, "{v} V should saturate");
        assert!((got.abs() - 5.0).abs() < 1e-5, "{got}");
    }
}

#[test]
fn rates_the_pair_cannot_keep_up_with_are_refused_with_the_limit() {
    let mut d = das(Qa2000Params::default(), Motion::Rest);
    let e = d.configure(495.0).unwrap_err();
    assert_eq!(e.kind, DasErrorKind::InvalidConfiguration);
    assert!(
        e.message.contains("495") && e.message.contains("493.8"),
        "{}",
        e.message
    );
    assert!(d.configure(490.0).is_ok());
    let e = d.configure(20.0).unwrap_err();
    assert!(
        e.message.contains("20") && e.message.contains("30.518"),
        "{}",
        e.message
    );
}

#[test]
fn a_bad_command_sets_cmd_err() {
    let mut d = das(Qa2000Params::default(), Motion::Rest);
    d.configure(100.0).unwrap();
    let e = d.command(Converter::A, 0xFF, &[]).unwrap_err();
    assert!(e.message.contains("CMD ERR"), "{}", e.message);
    assert_ne!(d.status(Converter::A).unwrap() & status::CMD_ERR, 0);
    // The next good command clears it.
    d.command(Converter::A, op::EOI, &[]).unwrap();
    assert_eq!(d.status(Converter::A).unwrap() & status::CMD_ERR, 0);
    // An EIS period beyond 350 ms is refused too.
    assert!(d.command(Converter::B, op::EIS, &[0, 0]).is_err());
}

/// σ of the conversion noise, from differences of successive samples of one
/// converter (insensitive to slow offset drift and to gain differences between the two).
fn noise_sigma_v(samples: &[Sample]) -> f64 {
    let d: Vec<f64> = samples
        .windows(3)
        .step_by(2)
        .map(|w| w[2].volts - w[0].volts)
        .collect();
    let m = d.iter().sum::<f64>() / d.len() as f64;
    (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / d.len() as f64).sqrt() / 2f64.sqrt()
}

#[test]
fn conversion_noise_follows_fig_4() {
    for rate in [490.0, 31.0] {
        let mut d = das(Qa2000Params::default(), Motion::Rest);
        d.configure(rate).unwrap();
        d.port_mut().set_input(Input::External { volts: 1.0 });
        d.start().unwrap();
        let s: Vec<Sample> = (0..4000).map(|_| d.read().unwrap()).collect();
        // Fig. 4 gives ± the bound for 95 % of conversions in ppm of the 10 V span.
        let want = noise_ppm(d.tint_s()) * 1e-6 * 10.0 / 1.96;
        let got = noise_sigma_v(&s);
        assert!(
            (got - want).abs() < 0.1 * want,
            "{rate} Hz, T(int) {} s: σ {got:e} V vs {want:e}",
            d.tint_s()
        );
    }
}

#[test]
fn a_sinusoid_through_sensor_filter_and_integrating_converter() {
    // 0.1 G at 5 Hz, ideal sensor, 40 Hz filter, 200 Hz sampling. Expected amplitude:
    // 0.1 G × |H_butterworth(5 Hz)| × the integrating window's sinc(π·f·T(int)).
    let (a, f, fs) = (0.1, 5.0, 200.0);
    let mut d = das(
        Qa2000Params::ideal(),
        Motion::Sinusoid {
            amplitude_g: a,
            freq_hz: f,
        },
    );
    d.configure(fs).unwrap();
    d.start().unwrap();
    let s: Vec<Sample> = (0..2000).map(|_| d.read().unwrap()).collect();
    let x = std::f64::consts::PI * f * d.tint_s();
    let want = a * analog_response(40.0, f).norm() * x.sin() / x;
    let tail = &s[400..];
    let (mut re, mut im) = (0.0, 0.0);
    for v in tail {
        let ph = 2.0 * std::f64::consts::PI * f * v.time_s;
        re += v.accel_g * ph.cos();
        im += v.accel_g * ph.sin();
    }
    let got = 2.0 * (re * re + im * im).sqrt() / tail.len() as f64;
    assert!(
        (got - want).abs() < 2e-3 * want,
        "amplitude {got} vs {want}"
    );
}

#[test]
fn ecal_corrects_a_span_error_and_refuses_a_bad_reference() {
    // A converter whose stored ECAL coefficient is 0.1 % off reads 2 V as ≈2.002 V.
    let fresh = card(Qa2000Params::default(), Motion::Rest, 9);
    let mut nv = fresh.nv();
    nv[0].ecal_coef *= 1.001;
    nv[1].ecal_coef *= 1.001;
    let c = EmulatedCard::new(
        CardConfig {
            seed: 9,
            nv: Some(nv),
            ..CardConfig::default()
        },
        Box::new(Motion::Rest),
    )
    .unwrap();
    let mut d = Ad1170Das::new(c, Ad1170Config::default());
    d.setup_for_ecal().unwrap();
    d.port_mut().set_input(Input::External { volts: 2.0 });
    let before = d.convert_once(Converter::A).unwrap().0;
    assert!((before - 2.002).abs() < 3e-4, "{before}");
    d.port_mut().set_input(Input::External { volts: 5.0 });
    d.ecal().unwrap();
    d.port_mut().set_input(Input::External { volts: 2.0 });
    let after = d.convert_once(Converter::A).unwrap().0;
    // Left: the ±10 ppm-of-span INL bow at 2 V (84 µV) and conversion noise.
    assert!(
        (after - 2.0).abs() < 84e-6 + 4.0 * 3.5e-6 * 10.0 / 1.96,
        "{after}"
    );
    d.port_mut().set_input(Input::External { volts: 3.0 });
    assert!(d.ecal().unwrap_err().message.contains("CMD ERR"));
}

#[test]
fn non_volatile_memory_saves_restores_and_counts_writes() {
    let mut d = das(Qa2000Params::default(), Motion::Rest);
    d.setup_defaults().unwrap(); // format 0x0F in RAM
    d.sava().unwrap();
    assert_eq!(
        d.port().nv().map(|n| (n.writes, n.format)),
        [(1, 0x0F), (1, 0x0F)]
    );
    d.command(Converter::A, op::SDF, &[0x19]).unwrap(); // 16-bit two's complement
    d.resa().unwrap();
    assert_eq!(d.port().chip(0).format(), 0x0F);
    // A new card with the saved memory powers up with it.
    let c = EmulatedCard::new(
        CardConfig {
            nv: Some(d.port().nv()),
            ..CardConfig::default()
        },
        Box::new(Motion::Rest),
    )
    .unwrap();
    assert_eq!(c.chip(1).format(), 0x0F);
}

#[test]
fn polling_without_triggers_times_out() {
    let mut d = Ad1170Das::new(
        card(Qa2000Params::default(), Motion::Rest, 1),
        Ad1170Config {
            max_polls: 500,
            ..Ad1170Config::default()
        },
    );
    d.configure(100.0).unwrap();
    // Counter never started: DATA RDY never comes.
    let e = d.read_converter(Converter::A).unwrap_err();
    assert_eq!(e.kind, DasErrorKind::Timeout);
}

#[test]
fn constant_acceleration_reads_back_through_the_sensor_model() {
    // 0.5 G with the default sensor: the reading carries the misalignment leak (2 mrad
    // of 1 G), the drawn turn-on bias and SF error; an ideal sensor reads 0.5 G to the
    // converter's gain residual and INL.
    let mut d = das(Qa2000Params::ideal(), Motion::Constant { accel_g: 0.5 });
    d.configure(300.0).unwrap();
    d.start().unwrap();
    let s: Vec<Sample> = (0..600).map(|_| d.read().unwrap()).collect();
    let mean = s[100..].iter().map(|x| x.accel_g).sum::<f64>() / 500.0;
    assert!((mean - 0.5).abs() < 100e-6, "{mean}");
}

#[test]
fn modern_profile_range_rate_and_resolution() {
    let mk = |g| {
        ModernDas::new(
            Box::new(Motion::Constant { accel_g: g }),
            Qa2000Params::ideal(),
            modern::analog_params(),
            1,
        )
        .unwrap()
    };
    let mut m = mk(1.5);
    assert!(m.configure(6000.0).unwrap_err().message.contains("5000"));
    let mut m2 = mk(1.5);
    assert_eq!(m2.configure(5000.0).unwrap(), 5000.0);
    m2.start().unwrap();
    let s: Vec<Sample> = (0..2000).map(|_| m2.read().unwrap()).collect();
    // 16 bits over ±5 V at 2.5 V/G: one LSB = 61 µG.
    let lsb_g = 10.0 / 65536.0 / 2.5;
    assert!(
        s[1000..]
            .iter()
            .all(|x| (x.accel_g - 1.5).abs() <= lsb_g && !x.saturated)
    );
    assert!((s[1].time_s - 2.0 / 5000.0).abs() < 1e-15);
    let mut sat = mk(2.5);
    sat.configure(5000.0).unwrap();
    sat.start().unwrap();
    assert!(
        (0..100)
            .map(|_| sat.read().unwrap())
            .last()
            .unwrap()
            .saturated
    );
    let _ = m;
}

fn recorded(format: Format, dir: &std::path::Path) -> (std::path::PathBuf, Vec<Sample>) {
    let mut d = das(
        Qa2000Params::default(),
        Motion::Sinusoid {
            amplitude_g: 0.2,
            freq_hz: 3.0,
        },
    );
    d.configure(250.0).unwrap();
    d.start().unwrap();
    let path = dir.join(match format {
        Format::Csv => "run.csv",
        Format::Legacy => "run.txt",
    });
    let mut w = Writer::create(&path, format, &d.info()).unwrap();
    let s: Vec<Sample> = (0..500).map(|_| d.read().unwrap()).collect();
    for x in &s {
        w.write(x).unwrap();
    }
    assert_eq!(w.finish().unwrap(), 500);
    (path, s)
}

fn replay_all(r: &mut ReplayDas) -> (Vec<Sample>, iar::das::DasError) {
    let mut out = Vec::new();
    loop {
        match r.read() {
            Ok(s) => out.push(s),
            Err(e) => return (out, e),
        }
    }
}

#[test]
fn record_then_replay_is_bit_exact_in_both_formats() {
    let dir = tempfile::tempdir().unwrap();
    let (csv, orig) = recorded(Format::Csv, dir.path());
    let mut r = ReplayDas::open(&csv, None, 5.0).unwrap();
    assert!((r.rate_hz() - 2.0e6 / 8000.0).abs() < 1e-9);
    assert_eq!(r.meta()["das"], "ad1170");
    let (back, end) = replay_all(&mut r);
    assert_eq!(end.kind, DasErrorKind::EndOfRecording);
    assert_eq!(back.len(), 500);
    for (a, b) in orig.iter().zip(&back) {
        assert_eq!(
            (a.index, a.volts.to_bits(), a.accel_g.to_bits()),
            (b.index, b.volts.to_bits(), b.accel_g.to_bits())
        );
    }
    let (legacy, orig) = recorded(Format::Legacy, dir.path());
    assert!(
        ReplayDas::open(&legacy, None, 5.0).is_err(),
        "a legacy file needs its rate"
    );
    let (back, end) = replay_all(&mut ReplayDas::open(&legacy, Some(250.0), 5.0).unwrap());
    assert_eq!(end.kind, DasErrorKind::EndOfRecording);
    assert!(
        orig.iter()
            .zip(&back)
            .all(|(a, b)| a.volts.to_bits() == b.volts.to_bits())
    );
}

#[test]
fn truncated_and_corrupt_recordings_name_file_and_line_after_the_good_samples() {
    let dir = tempfile::tempdir().unwrap();
    let (csv, _) = recorded(Format::Csv, dir.path());
    let text = std::fs::read_to_string(&csv).unwrap();
    // Cut in the middle of sample 300's row (header: 10 lines; row k is line 11 + k).
    let cut: String = text.lines().take(10 + 300).collect::<Vec<_>>().join("\n") + "\n300,0.12";
    std::fs::write(&csv, cut).unwrap();
    let (good, e) = replay_all(&mut ReplayDas::open(&csv, None, 5.0).unwrap());
    assert_eq!(good.len(), 300);
    assert_eq!(e.kind, DasErrorKind::Corrupt);
    assert!(
        e.message.contains(&format!("{}:311", csv.display())),
        "{}",
        e.message
    );
    // Cut cleanly after a row: no end line, so the file is known to be truncated.
    let cut: String = text.lines().take(10 + 200).collect::<Vec<_>>().join("\n") + "\n";
    std::fs::write(&csv, cut).unwrap();
    let (good, e) = replay_all(&mut ReplayDas::open(&csv, None, 5.0).unwrap());
    assert_eq!((good.len(), e.kind), (200, DasErrorKind::Corrupt));
    assert!(e.message.contains("truncated"), "{}", e.message);
    // A legacy file with garbage on line 5.
    let legacy = dir.path().join("bad.txt");
    std::fs::write(&legacy, "\n0.1\n0.2\n0.3\nfoo\n0.5\n").unwrap();
    let (good, e) = replay_all(&mut ReplayDas::open(&legacy, Some(100.0), 5.0).unwrap());
    assert_eq!(good.len(), 3);
    assert!(
        e.message.contains(&format!("{}:5", legacy.display())) && e.message.contains("foo"),
        "{}",
        e.message
    );
}

#[test]
fn iarctl_record_and_replay() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("a.csv");
    let o = out.to_str().unwrap();
    let r = iarctl(&[
        "record",
        "--das",
        "sim",
        "--rate",
        "300",
        "--samples",
        "3000",
        "--out",
        o,
        "--motion",
        "const:0.25",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.contains("# rate_hz: 300.03000300030004") && text.contains("# end: 3000 samples"));
    let r = iarctl(&["replay", o]);
    let s = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success() && s.contains("samples: 3000"), "{s}");
    let modern_out = dir.path().join("m.txt");
    let r = iarctl(&[
        "record",
        "--das",
        "modern",
        "--rate",
        "5000",
        "--samples",
        "5000",
        "--format",
        "legacy",
        "--out",
        modern_out.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(
        std::fs::read_to_string(&modern_out)
            .unwrap()
            .lines()
            .count(),
        5000
    );
}

#[test]
fn iarctl_record_refuses_what_the_das_cannot_do() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("x.csv");
    let o = o.to_str().unwrap();
    for (args, needle) in [
        (vec!["--rate", "495"], "493.8"),
        (vec!["--rate", "300", "--filter-hz", "60"], "40 or 80"),
        (vec!["--rate", "300", "--range-g", "2"], "±1 or ±0.5"),
        (vec!["--das", "modern", "--rate", "6000"], "5000"),
        (vec!["--rate", "0"], "--rate"),
        (vec!["--rate", "300", "--motion", "wobble"], "--motion"),
    ] {
        let mut a = vec!["record", "--samples", "10", "--out", o];
        a.extend(args.iter());
        let r = iarctl(&a);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{a:?}: {err}");
        assert!(err.contains(needle), "{a:?}: {err}");
    }
}

#[test]
fn iarctl_adc_tools_keep_non_volatile_memory_between_runs() {
    let dir = tempfile::tempdir().unwrap();
    let nv = dir.path().join("nv.json");
    let nv = nv.to_str().unwrap();
    let r = iarctl(&["adc", "--nv-file", nv, "voltmeter", "--input", "1.5"]);
    let s = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success() && s.contains("A: +1.50"), "{s}");
    let r = iarctl(&["adc", "--nv-file", nv, "calibrate", "--save"]);
    let s = String::from_utf8_lossy(&r.stdout);
    assert!(
        r.status.success() && s.contains("read-back at 2 V: A +2.000"),
        "{s}"
    );
    assert!(s.contains("non-volatile writes: A 1 B 1"), "{s}");
    let r = iarctl(&["adc", "--nv-file", nv, "save"]);
    assert!(String::from_utf8_lossy(&r.stdout).contains("non-volatile writes: A 2 B 2"));
    let r = iarctl(&["adc", "--nv-file", nv, "recall"]);
    assert!(r.status.success());
    assert!(iarctl(&["adc", "--nv-file", nv, "stop"]).status.success());
    // A 3 V "reference" is refused by the converter (CMD ERR): bad input, exit 2.
    let r = iarctl(&["adc", "--nv-file", nv, "calibrate", "--reference", "3.0"]);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("CMD ERR"));
    std::fs::write(nv, "{ not json").unwrap();
    let r = iarctl(&["adc", "--nv-file", nv, "stop"]);
    assert!(String::from_utf8_lossy(&r.stderr).contains(nv));
}

#[test]
fn null_measures_and_subtracts_an_offset() {
    let mut d = das(Qa2000Params::default(), Motion::Rest);
    d.setup_defaults().unwrap();
    d.port_mut().set_input(Input::External { volts: 0.2 });
    d.null().unwrap();
    d.nulen().unwrap();
    let (v, _) = d.convert_once(Converter::A).unwrap();
    assert!(v.abs() < 1e-4, "nulled reading {v}");
    d.nuldi().unwrap();
    let (v, _) = d.convert_once(Converter::A).unwrap();
    assert!((v - 0.2).abs() < 1e-3, "{v}");
}

#[test]
fn the_simulated_das_is_deterministic_for_a_seed() {
    let run = |seed| {
        let mut d = Ad1170Das::new(
            card(Qa2000Params::default(), Motion::Rest, seed),
            Ad1170Config::default(),
        );
        d.configure(200.0).unwrap();
        d.start().unwrap();
        (0..200)
            .map(|_| d.read().unwrap().volts.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

// The fuzz targets (tests/fuzz/src/lib.rs), compiled into this binary so every
// `cargo test` builds them, and run over a few thousand inputs of their own generator
// (a smoke run; README gives the 10^7-input runs).
#[path = "fuzz/src/lib.rs"]
mod fuzz;

#[test]
fn fuzz_targets_build_and_survive_their_generators_inputs() {
    // The seeds get past the first line: the recordings' seeds are read to the end.
    for seed in fuzz::seeds("recording_reader") {
        let legacy = (!seed.starts_with(b"#")).then_some(300.0);
        let src = std::io::Cursor::new(seed);
        let mut r = ReplayDas::from_reader(std::path::Path::new("seed"), src, legacy, 5.0).unwrap();
        let n = std::iter::from_fn(|| r.read().ok()).count();
        assert!(n >= 2, "{n} samples");
    }
    // The driver as `drive TARGET 3000 7` runs it: 0 is no panic.
    for (name, _) in fuzz::TARGETS {
        assert!(!fuzz::seeds(name).is_empty(), "{name}");
        let args = [name.to_string(), "3000".into(), "7".into()];
        assert_eq!(fuzz::drive(&args, false), 0, "{name}");
    }
    assert_eq!(fuzz::drive(&["nothing".into(), "1".into()], false), 2);
}

/// A recorded index of u64::MAX overflowed the time computation (seen while writing
/// the recording_reader fuzz target): time is (index + 1) / rate in f64.
#[test]
fn a_huge_recorded_index_is_a_sample_not_a_panic() {
    let text =
        "# iar recording: 1\n# rate_hz: 100\nindex,volts,accel_g\n18446744073709551615,0,0\n";
    let src = std::io::Cursor::new(text.as_bytes().to_vec());
    let mut r = ReplayDas::from_reader(std::path::Path::new("big.csv"), src, None, 5.0).unwrap();
    let s = r.read().unwrap();
    assert_eq!(s.index, u64::MAX);
    // (2^64 − 1 + 1) / 100 in f64: 2^64 / 100.
    assert_eq!(s.time_s, 18446744073709551616.0 / 100.0);
}

/// A line that is not UTF-8 ends the replay like any corrupt line: the error, then
/// nothing more (the reader used to deliver the lines after it; found by the
/// recording_reader target).
#[test]
fn a_line_that_is_not_utf8_ends_the_replay() {
    let mut text = b"# iar recording: 1\n# rate_hz: 100\nindex,volts,accel_g\n0,0,0\n".to_vec();
    text.extend_from_slice(b"1,0,\xff\n2,0,0\n");
    let mut r = ReplayDas::from_reader(
        std::path::Path::new("u.csv"),
        std::io::Cursor::new(text),
        None,
        5.0,
    )
    .unwrap();
    assert_eq!(r.read().unwrap().index, 0);
    let e = r.read().unwrap_err();
    assert_eq!(e.kind, DasErrorKind::Corrupt);
    assert!(e.message.contains("u.csv:5"), "{}", e.message);
    assert!(r.read().is_err());
}

/// A CSV recording's header (line 5 is the column row) and `rows` after it.
fn recording_text(header_rate: &str, rows: &[String], end: bool) -> String {
    let mut t = format!(
        "# iar recording: 1\n# das: ad1170\n# rate_hz: {header_rate}\n# range_g: 1\nindex,volts,accel_g\n"
    );
    for r in rows {
        t.push_str(r);
        t.push('\n');
    }
    if end {
        t.push_str(&format!("# end: {} samples\n", rows.len()));
    }
    t
}

/// Issue 19's item 6 through the reader: values a DAS cannot produce, a rate no
/// profile has, a range no profile records, lines past the bound — each an error
/// naming file and line, after the good samples before it (none of these used to
/// be refused; the long line was read whole).
#[test]
fn values_a_das_cannot_produce_end_the_replay_naming_the_line() {
    let rate = "300.03000300030004";
    let good = |n: usize| -> Vec<String> { (0..n).map(|i| format!("{i},0.5,0.1")).collect() };
    let with = |n: usize, bad: &str| {
        let mut r = good(n);
        r.push(bad.to_string());
        r
    };
    for (text, good_n, want) in [
        (
            recording_text(rate, &with(2, "2,1e308,1e308"), true),
            2,
            "x.csv:8: volts 1e308",
        ),
        (
            recording_text(rate, &with(2, "2,-5.0000001,0"), true),
            2,
            "x.csv:8: volts -5.0000001",
        ),
        (
            recording_text(rate, &with(0, "0,NaN,0"), true),
            0,
            "x.csv:6: volts NaN",
        ),
        (
            recording_text(rate, &with(1, "1,0,inf"), true),
            1,
            "x.csv:7: accel_g inf",
        ),
        // ±1 G of range and the 1 G gravity-offset jumper: 2 G is the most.
        (
            recording_text(rate, &with(1, "1,0,2.001"), true),
            1,
            "x.csv:7: accel_g 2.001",
        ),
        (
            recording_text(rate, &with(3, &"7".repeat(5000)), true),
            3,
            "x.csv:9: line longer than 4096 bytes",
        ),
    ] {
        let src = std::io::Cursor::new(text.into_bytes());
        let mut r = ReplayDas::from_reader(std::path::Path::new("x.csv"), src, None, 5.0).unwrap();
        let (got, e) = replay_all(&mut r);
        assert_eq!(got.len(), good_n, "{want}");
        assert_eq!(e.kind, DasErrorKind::Corrupt, "{want}");
        assert!(e.message.contains(want), "wanted {want:?}: {}", e.message);
        assert!(r.read().is_err(), "{want}: a sample after the error");
    }
    // Exactly full scale is a (saturated) sample, not an error.
    let text = recording_text(rate, &["0,5,2".into(), "1,-5,-2".into()], true);
    let mut r = ReplayDas::from_reader(
        std::path::Path::new("x.csv"),
        std::io::Cursor::new(text.into_bytes()),
        None,
        5.0,
    )
    .unwrap();
    let (got, e) = replay_all(&mut r);
    assert_eq!((got.len(), e.kind), (2, DasErrorKind::EndOfRecording));
    assert!(got.iter().all(|s| s.saturated));
    // Headers: a rate the recorded profile cannot have (the AD1170 pair keeps up with
    // at most ≈494 Hz; an unnamed profile at most the modern 5 kHz), a range no
    // profile records, another format version.
    for (text, want) in [
        (
            recording_text("1e9", &good(1), true),
            "x.csv:3: header rate_hz 1000000000",
        ),
        (
            recording_text("1000", &good(1), true),
            "x.csv:3: header rate_hz 1000: ",
        ),
        (
            recording_text("6000", &good(1), true).replace("# das: ad1170\n", ""),
            "x.csv:2: header rate_hz 6000",
        ),
        (
            recording_text(rate, &good(1), true).replace("range_g: 1", "range_g: 1e308"),
            "x.csv:4: header range_g \"1e308\"",
        ),
        (
            recording_text(rate, &good(1), true).replacen("recording: 1", "recording: 99", 1),
            "x.csv:1: recording format version \"99\"",
        ),
    ] {
        let e = ReplayDas::from_reader(
            std::path::Path::new("x.csv"),
            std::io::Cursor::new(text.into_bytes()),
            None,
            5.0,
        )
        .err()
        .expect(want);
        assert!(e.message.contains(want), "wanted {want:?}: {}", e.message);
    }
    // The modern profile's 5 kHz in a file that names no profile is a rate.
    let text = recording_text("5000", &good(1), true).replace("# das: ad1170\n", "");
    assert!(
        ReplayDas::from_reader(
            std::path::Path::new("x.csv"),
            std::io::Cursor::new(text.into_bytes()),
            None,
            5.0
        )
        .is_ok()
    );
}

/// A file without a newline is read to the bound, not into memory (it aborted the
/// process: "memory allocation of 4294967296 bytes failed").
#[test]
fn a_file_without_newlines_is_an_error_at_the_bound() {
    use std::io::Read;
    let zeros = std::io::repeat(0).take(1 << 30);
    let e = ReplayDas::from_reader(
        std::path::Path::new("zero"),
        std::io::BufReader::new(zeros),
        Some(300.0),
        5.0,
    )
    .err()
    .expect("refused");
    assert_eq!(e.kind, DasErrorKind::Corrupt);
    assert!(
        e.message.contains("zero:1: line longer than 4096 bytes"),
        "{}",
        e.message
    );
}

/// `ReplayDas::check` reads the whole file: the samples, or the first bad line.
#[test]
fn check_reads_the_whole_recording() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("r.csv");
    let rows: Vec<String> = (0..500).map(|i| format!("{i},0.25,0.05")).collect();
    std::fs::write(&p, recording_text("250", &rows, true)).unwrap();
    assert_eq!(ReplayDas::check(&p, None, 5.0).unwrap(), 500);
    let mut bad = rows.clone();
    bad[400] = "400,0.25,NaN".into();
    std::fs::write(&p, recording_text("250", &bad, true)).unwrap();
    let e = ReplayDas::check(&p, None, 5.0).unwrap_err();
    assert!(
        e.message
            .contains(&format!("{}:406: accel_g NaN", p.display())),
        "{}",
        e.message
    );
    // No end line: truncated, refused as a whole.
    std::fs::write(&p, recording_text("250", &rows, false)).unwrap();
    let e = ReplayDas::check(&p, None, 5.0).unwrap_err();
    assert!(e.message.contains("truncated"), "{}", e.message);
    std::fs::write(&p, recording_text("250", &[], true)).unwrap();
    let e = ReplayDas::check(&p, None, 5.0).unwrap_err();
    assert!(e.message.contains("no sample"), "{}", e.message);
    let e = ReplayDas::check(std::path::Path::new("/dev/zero"), Some(300.0), 5.0).unwrap_err();
    assert!(e.message.contains("not a regular file"), "{}", e.message);
}

/// `iarctl replay` of each bad recording: an error naming file and line, exit 1,
/// never the allocation abort (134) `/dev/zero` caused.
#[test]
fn iarctl_replay_of_a_bad_recording_names_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let huge = "x".repeat(1 << 20);
    let rate = "300.03000300030004";
    let cases: Vec<(String, String)> = vec![
        (
            recording_text(rate, &["0,1e308,1e308".into()], true),
            ":6: volts 1e308".into(),
        ),
        (
            recording_text(rate, &["0,0.1".into()], true),
            ":6: expected 3 fields".into(),
        ),
        (
            recording_text(rate, &[huge], true),
            ":6: line longer than 4096 bytes".into(),
        ),
        (
            recording_text("1e9", &["0,0,0".into()], true),
            ":3: header rate_hz".into(),
        ),
    ];
    for (i, (text, want)) in cases.into_iter().enumerate() {
        let p = dir.path().join(format!("{i}.csv"));
        std::fs::write(&p, text).unwrap();
        let r = iarctl(&["replay", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(1), "{want}: {err}");
        assert!(
            err.contains(&format!("{}{want}", p.display())),
            "{want}: {err}"
        );
    }
    let r = iarctl(&["replay", "/dev/zero", "--rate", "300"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(
        err.contains("/dev/zero:1: line longer than 4096 bytes"),
        "{err}"
    );
}
