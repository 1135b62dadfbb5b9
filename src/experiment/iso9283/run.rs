//! The ISO 9283 cube and path tests on the virtual arm lab.
//!
//! Procedure (one run):
//! 1. The arm starts at rest at P1 holding the payload; the IMU has been powered up
//!    and settled there. For `calibration_s` the lab measures the IMU's per-sample
//!    noise at rest (the detector's σ, as the report's calibration measured the
//!    accelerometer at rest before a set) while the filter takes stand-still
//!    updates; the station P1 is calibrated once (the true flange pose against the
//!    joint sensors', with the instrument's error) and the filter takes its pose
//!    fix.
//! 2. `cycles` times: P1 → P2 → P3 → P4 → P5 → P1 along straight Cartesian lines at
//!    `speed_mps` with the tool pointing down. At each pose the arm settles and dwells
//!    `dwell_s` (stand-still updates when detector and controller agree); the pose is
//!    then read from the truth, the joint sensors and the filter. At P1 the estimate
//!    is read first (the *closure*: dead-reckoned through four stops since the last
//!    fix) and the station fix is taken before the visit is recorded, so P1's
//!    inertial figure is the station's calibration accuracy. Each cycle's forward
//!    pass, from one station fix to the next, is recorded and smoothed (RTS) at the
//!    second fix: the visits carry the smoothed estimate beside the forward one.
//! 3. `path_cycles` times: P2 → P4 (the plane's diagonal through P1) and back, the
//!    outbound line measured at 21 calculated points between 10 % and 90 % of its
//!    length, each at the instant the true flange crosses that point's normal plane;
//!    the way back stops at P1 for the station fix, as the cube's cycles do.

use super::cube::Cube;
use super::metrics::{self, MetricsError};
use super::report::{
    ErrorStats, IsoConditions, IsoReport, PathPoint, PathReport, PoseReport, SigmaHonesty, Visit,
};
use crate::arm::{CartesianLimits, CartesianLine, IkOptions, Joints, Trajectory, models};
use crate::dsp::ParamError;
use crate::lab::arm_lab::{ArmLab, ArmLabConfig, ArmLabError, DetectorCounts, LabSample};
use crate::nav::{EskfParams, GlrtParams};
use crate::sensor::imu::{G_MPS2, GyroParams, ImuChain, ImuParams};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// What a run is asked to do.
#[derive(Debug, Clone, PartialEq)]
pub struct IsoParams {
    /// `ur5e` or `puma560`.
    pub arm: String,
    pub payload_kg: f64,
    pub cycles: u32,
    pub path_cycles: u32,
    pub seed: u64,
    /// `None`: the arm's default cube.
    pub cube: Option<Cube>,
    pub speed_mps: f64,
    pub dwell_s: f64,
    /// `economy` (4 kHz / 4:1 → 1 kHz) or `modern` (20 kHz / 4:1 → 5 kHz).
    pub chain: String,
    pub station_sigma_m: f64,
    pub station_sigma_rad: f64,
    /// The gyros' grade: `dsp1760` (a fibre-optic gyro, the default) or `adis16495`
    /// (a tactical MEMS).
    pub gyro: String,
    /// The inertial pose extrapolated over the IMU chain's group delay (the default);
    /// off, the filter's state as it is (`--no-delay-compensation`).
    pub delay_compensation: bool,
    /// The arm's structure warms by this much over the run (aluminium links, a
    /// 10-minute time constant: [`crate::arm::ThermalGrowth::aluminium_warm_up`]),
    /// K: the non-repeatability the joint sensors cannot see. 0: the ideal, exactly
    /// repeatable arm.
    pub thermal_rise_k: f64,
    /// The filter holds the position while the arm is still (the default; see
    /// [`crate::lab::arm_lab::ArmLabConfig::zero_displacement`]); off
    /// (`--no-zero-displacement`), only the stops' zero-velocity updates.
    pub zero_displacement: bool,
}

/// The default warm-up (see [`IsoParams::thermal_rise_k`]), K.
pub const DEFAULT_THERMAL_RISE_K: f64 = 2.0;

impl Default for IsoParams {
    fn default() -> Self {
        Self {
            arm: "ur5e".into(),
            payload_kg: 5.0,
            cycles: 30,
            path_cycles: 10,
            seed: 1,
            cube: None,
            speed_mps: 0.25,
            dwell_s: 0.5,
            chain: "economy".into(),
            // A laser tracker's few-hundredths of a millimetre, a fixture's 50 µrad.
            station_sigma_m: 2.0e-5,
            station_sigma_rad: 5.0e-5,
            gyro: "dsp1760".into(),
            delay_compensation: true,
            thermal_rise_k: DEFAULT_THERMAL_RISE_K,
            zero_displacement: true,
        }
    }
}

/// What stops a run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IsoError {
    #[error("{0}")]
    Param(#[from] ParamError),
    #[error("{0}")]
    Lab(#[from] ArmLabError),
    #[error("{0}")]
    Metrics(#[from] MetricsError),
    #[error("{what}: {why}")]
    Plan { what: String, why: String },
}

/// The cube the arm's tests use by default: inside the reach with the tool pointing
/// down, edges parallel to the base axes.
pub fn default_cube(arm: &str) -> Cube {
    match arm {
        "puma560" => Cube::new([0.45, -0.15, 0.0], 0.25).expect("a valid cube"),
        _ => Cube::new([-0.55, -0.15, 0.25], 0.40).expect("a valid cube"),
    }
}

/// The tool pointing down (flange z along base −z).
pub fn tool_down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

/// An elbow-up seed for the arm's IK near the cube.
pub fn seed_joints(arm: &str) -> Joints {
    match arm {
        "puma560" => [0.0, 0.3, -0.8, 0.0, -0.9, 0.0],
        _ => [0.0, -1.2, 1.5, -1.9, -1.57, 0.0],
    }
}

/// KVH DSP-1760, a fibre-optic gyro (data sheet, 2017: bias instability ≤ 0.05 °/h,
/// angle random walk ≤ 0.012 °/√h, ±490 °/s, bandwidth 440 Hz, bias offset ±2 °/h at
/// 25 °C taken as the turn-on 1σ of 1 °/h). A FOG's g-sensitivity is negligible (0
/// here); correlation time and scale-factor stability as the MEMS's class figures
/// scaled by the data sheet's 50 ppm linearity.
pub fn dsp1760() -> GyroParams {
    let deg = std::f64::consts::PI / 180.0;
    GyroParams {
        range_rad_s: 490.0 * deg,
        bandwidth_hz: 440.0,
        arw_rad_s_rt_hz: 0.012 / 60.0 * deg,
        rrw_rad_s2_rt_hz: 0.0,
        // The Allan minimum B of a Gauss–Markov bias is 0.6174 σ (as for the MEMS).
        bias_instability_rad_s: 0.05 / 3600.0 * deg / 0.6174,
        bias_correlation_s: 100.0,
        bias_rad_s: [0.0; 3],
        bias_turn_on_rad_s: 1.0 / 3600.0 * deg,
        scale_factor_ppm: [0.0; 3],
        sf_stability_ppm: 50.0,
        g_sensitivity_rad_s_per_mps2: [[0.0; 3]; 3],
        ..GyroParams::adis16495_1()
    }
}

/// The gyro grade by name.
pub fn gyro_grade(name: &str) -> Result<(GyroParams, &'static str), IsoError> {
    match name {
        "dsp1760" => Ok((
            dsp1760(),
            "KVH DSP-1760 FOG (ARW 0.012 °/√h, bias 0.05 °/h)",
        )),
        "adis16495" => Ok((
            GyroParams::adis16495_1(),
            "ADIS16495-1 MEMS (ARW 0.09 °/√h, bias 0.8 °/h)",
        )),
        other => Err(IsoError::Plan {
            what: format!("gyro = {other:?}"),
            why: "use dsp1760 or adis16495".into(),
        }),
    }
}

/// The IMU as after a multi-position calibration: each accelerometer the QA2000 of
/// Table 1 but with its scale factor known to 50 ppm and its axes to 50 µrad, the
/// gyros (of the grade given) with scale factor to 100 ppm and axes to 50 µrad; turn-on
/// biases and in-run instability as the datasheets give them (the filter estimates
/// those). The chain by name.
pub fn calibrated_imu(chain: &str, gyro: GyroParams) -> Result<ImuParams, IsoError> {
    let mut p = ImuParams {
        gyro,
        ..ImuParams::default()
    };
    p.chain = match chain {
        "economy" => ImuChain::economy(),
        "modern" => ImuChain::modern(),
        other => {
            return Err(IsoError::Plan {
                what: format!("chain = {other:?}"),
                why: "use economy or modern".into(),
            });
        }
    };
    let m = 5.0e-5;
    for a in p.accel.iter_mut() {
        a.sf_stability_ppm = 50.0;
    }
    p.accel_misalignment = [[1.0, m, -m], [-m, 1.0, m], [m, -m, 1.0]];
    p.gyro.sf_stability_ppm = 100.0;
    p.gyro.scale_factor_ppm = [0.0; 3];
    p.gyro.misalignment = [[1.0, m, -m], [-m, 1.0, m], [m, -m, 1.0]];
    Ok(p)
}

/// The filter's figures from the IMU's: the accelerometer's white floor, the gyro's
/// ARW, each Gauss–Markov instability as the random walk it looks like over a cycle
/// (σ·√(2/τ)) plus any walk, the turn-on draws as the bias priors.
pub fn filter_for(imu: &ImuParams, gravity_mps2: f64) -> EskfParams {
    let a = &imu.accel[0];
    let g = &imu.gyro;
    let ug = 1e-6 * G_MPS2;
    let dt = imu.chain.decimation as f64 / imu.chain.raw_rate_hz;
    EskfParams {
        gravity_mps2,
        accel_noise_mps2_rt_hz: a.noise.white_ug_rt_hz * ug,
        gyro_arw_rad_s_rt_hz: g.arw_rad_s_rt_hz,
        accel_bias_rw_mps2_rt_s: (a.bias_instability_ug * ug * (2.0 / a.bias_correlation_s).sqrt())
            .hypot(a.bias_random_walk_ug_per_rt_s * ug),
        gyro_bias_rw_rad_s_rt_s: (g.bias_instability_rad_s * (2.0 / g.bias_correlation_s).sqrt())
            .hypot(g.rrw_rad_s2_rt_hz),
        initial_position_sigma_m: 5e-3,
        initial_velocity_sigma_mps: 1e-3,
        initial_attitude_sigma_rad: 5e-3,
        initial_accel_bias_sigma_mps2: (a.bias_turn_on_ug * ug).hypot(a.bias_ug.abs() * ug),
        initial_gyro_bias_sigma_rad_s: g
            .bias_turn_on_rad_s
            .hypot(g.bias_rad_s.iter().fold(0.0, |m: f64, b| m.max(b.abs()))),
        // The arm counts as settled below 1e-4 rad/s on every joint: at the
        // cube's ≈ 0.5 m from the joints, ≤ 5e-5 m/s of residual motion.
        zero_velocity_sigma_mps: 5e-5,
        zero_rate_sigma_rad_s: 1.5 * g.arw_rad_s_rt_hz / dt.sqrt(),
        covariance_every: 10,
    }
}

fn line(lab: &ArmLab, to: &Vector3<f64>, limits: &CartesianLimits) -> Result<Trajectory, IsoError> {
    let q = lab.planned_end_rad();
    let end = Isometry3::from_parts(Translation3::from(*to), tool_down());
    let l = CartesianLine::new(lab.sim().model(), q, end, limits, IkOptions::default()).map_err(
        |e| IsoError::Plan {
            what: format!("the line to ({:.4}, {:.4}, {:.4}) m", to.x, to.y, to.z),
            why: e.to_string(),
        },
    )?;
    Ok(Trajectory::Line(Box::new(l)))
}

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn visit(cycle: u32, pose: u8, s: &LabSample, commanded: &UnitQuaternion<f64>) -> Visit {
    let dev = |q: &UnitQuaternion<f64>| arr(&metrics::orientation_deviation_rad(q, commanded));
    let c = &s.pose_cov;
    Visit {
        cycle,
        pose,
        t_s: s.arm.t_s,
        true_m: arr(&s.arm.pose_true.translation.vector),
        joints_m: arr(&s.arm.pose_joints.translation.vector),
        inertial_m: arr(&s.p_now_m),
        true_rad: dev(&s.arm.pose_true.rotation),
        joints_rad: dev(&s.arm.pose_joints.rotation),
        inertial_rad: dev(&s.q_now),
        inertial_sigma_m: [c[(0, 0)].sqrt(), c[(1, 1)].sqrt(), c[(2, 2)].sqrt()],
        inertial_sigma_rad: [c[(3, 3)].sqrt(), c[(4, 4)].sqrt(), c[(5, 5)].sqrt()],
        smoothed_m: None,
        smoothed_rad: None,
        smoothed_sigma_m: None,
        smoothed_sigma_rad: None,
    }
}

/// Nodes the recording of one cube cycle may hold (a cycle of the default cube is
/// ≈ 15 s: ≈ 1 500 covariance blocks and as many stand-still updates).
const CYCLE_NODES: usize = 16_384;

/// Smooths the cycle just closed by a station fix and writes the smoothed estimate
/// into its visits (`pending`: visit index, recording mark).
fn smooth_cycle(
    lab: &ArmLab,
    visits: &mut [Visit],
    pending: &mut Vec<(usize, usize)>,
    commanded: &UnitQuaternion<f64>,
) {
    let marks: Vec<usize> = pending.iter().map(|p| p.1).collect();
    if let Some(corr) = lab.smoothed(&marks) {
        for (&(vi, _), c) in pending.iter().zip(corr) {
            let v = &mut visits[vi];
            let p = Vector3::from(v.inertial_m) + c.dp_m;
            let q =
                c.dq * UnitQuaternion::from_scaled_axis(Vector3::from(v.inertial_rad)) * commanded;
            let k = &c.pose_cov;
            v.smoothed_m = Some(arr(&p));
            v.smoothed_rad = Some(arr(&metrics::orientation_deviation_rad(&q, commanded)));
            v.smoothed_sigma_m = Some([k[(0, 0)].sqrt(), k[(1, 1)].sqrt(), k[(2, 2)].sqrt()]);
            v.smoothed_sigma_rad = Some([k[(3, 3)].sqrt(), k[(4, 4)].sqrt(), k[(5, 5)].sqrt()]);
        }
    }
    pending.clear();
}

/// The per-sample σ of the IMU's accelerometer and gyro means at rest, measured.
fn measure_noise(samples: &[LabSample]) -> (f64, f64) {
    let n = samples.len() as f64;
    let sd = |f: &dyn Fn(&LabSample) -> Vector3<f64>| {
        let mean = samples.iter().map(f).sum::<Vector3<f64>>() / n;
        let var = samples
            .iter()
            .map(|s| (f(s) - mean).norm_squared())
            .sum::<f64>()
            / (3.0 * (n - 1.0));
        var.sqrt()
    };
    (sd(&|s| s.imu.accel_mps2), sd(&|s| s.imu.gyro_rad_s))
}

/// The lab a run (or a test) starts from: the arm of `p` at rest at `start` with the
/// tool down, carrying the calibrated IMU of `p`'s grades, the filter set from the
/// IMU's figures; then calibrated at rest (section 1 of the procedure): the
/// detector's σ measured, the station calibrated there and its fix taken. Returns
/// the lab and the droop measured at the station.
pub fn calibrated_lab(p: &IsoParams, start: &Vector3<f64>) -> Result<(ArmLab, f64), IsoError> {
    let model = models::by_name(&p.arm).ok_or_else(|| IsoError::Plan {
        what: format!("arm = {:?}", p.arm),
        why: "use ur5e or puma560".into(),
    })?;
    if !(p.payload_kg.is_finite() && p.payload_kg >= 0.0) {
        return Err(ParamError::new("payload_kg", p.payload_kg, "must be finite and >= 0").into());
    }
    crate::dsp::positive_finite("dwell_s", p.dwell_s)?;
    let down = tool_down();
    let (gyro, _) = gyro_grade(&p.gyro)?;
    let imu = calibrated_imu(&p.chain, gyro)?;
    if !(p.thermal_rise_k.is_finite() && p.thermal_rise_k >= 0.0) {
        return Err(ParamError::new(
            "thermal_rise_k",
            p.thermal_rise_k,
            "must be finite and >= 0",
        )
        .into());
    }
    let arm = crate::arm::ArmSimParams {
        payload_kg: p.payload_kg,
        payload_offset_m: Vector3::zeros(),
        thermal: crate::arm::ThermalGrowth::aluminium_warm_up(p.thermal_rise_k),
        ..Default::default()
    };
    let gravity = arm.gravity_mps2;
    let filter = filter_for(&imu, gravity);
    let at = Isometry3::from_parts(Translation3::from(*start), down);
    let q0 = model
        .ik(&at, &seed_joints(&p.arm), &IkOptions::default())
        .map_err(|e| IsoError::Plan {
            what: format!(
                "the start ({:.4}, {:.4}, {:.4}) m",
                start.x, start.y, start.z
            ),
            why: e.to_string(),
        })?;
    let cfg = ArmLabConfig {
        model,
        arm,
        arm_step_s: imu.chain.decimation as f64 / imu.chain.raw_rate_hz / 2.0,
        imu: imu.clone(),
        filter,
        // Placeholder until the noise is measured at rest (below).
        glrt: GlrtParams {
            sigma_accel_mps2: 1e-2,
            sigma_gyro_rad_s: 1e-2,
            gravity_mps2: gravity,
            threshold: 1.0,
        },
        zupt_every: 10,
        station_sigma_m: p.station_sigma_m,
        station_sigma_rad: p.station_sigma_rad,
        // The encoders' few microradians at the UR5e's reach.
        station_repeat_sigma_m: 5.0e-6,
        station_repeat_sigma_rad: 1.0e-5,
        seed: p.seed,
        delay_compensation: p.delay_compensation,
        zero_displacement: p.zero_displacement,
    };
    let mut lab = ArmLab::new(cfg, q0)?;
    let mut rest = Vec::new();
    let calibration_s = 0.5;
    while lab.arm().t_s < calibration_s {
        rest.push(lab.step()?);
    }
    let (sa, sg) = measure_noise(&rest);
    lab.set_detector(GlrtParams {
        sigma_accel_mps2: sa,
        sigma_gyro_rad_s: sg,
        gravity_mps2: gravity,
        // E[T] = 6 at rest (nav::detector); residual bias and the ring-down of the
        // links after a stop sit above it: a generous margin, with the controller's
        // state as the cross-check.
        threshold: 60.0,
    })?;
    lab.run_until_settled(p.dwell_s, 10.0, |_| {})?;
    let droop = lab.calibrate_station();
    lab.station_fix()?;
    Ok((lab, droop))
}

/// Runs the tests. `wall` reads a clock for the report's wall time (injected: the
/// core reads none).
pub fn run(p: &IsoParams, wall: &dyn Fn() -> f64) -> Result<IsoReport, IsoError> {
    let started = wall();
    if p.cycles < 2 {
        return Err(
            ParamError::new("cycles", p.cycles, "ISO 9283 needs at least 2 (it uses 30)").into(),
        );
    }
    if p.path_cycles == 1 {
        return Err(ParamError::new(
            "path_cycles",
            p.path_cycles,
            "must be 0 (none) or at least 2",
        )
        .into());
    }
    crate::dsp::positive_finite("speed_mps", p.speed_mps)?;
    let cube = p.cube.unwrap_or_else(|| default_cube(&p.arm));
    cube.validate()?;
    let poses = cube.poses_m();
    let down = tool_down();
    let (_, gyro_name) = gyro_grade(&p.gyro)?;
    // 1. Calibration at rest at the station, P1.
    let (mut lab, droop_at_p1_m) = calibrated_lab(p, &poses[0])?;
    let imu_rate_hz = 1.0 / lab.imu().sample_dt_s();
    let limits = CartesianLimits {
        max_speed_mps: p.speed_mps,
        ..Default::default()
    };

    // 2. The cube's cycles.
    // Each cycle's forward pass is recorded from just after one station fix to the
    // next and smoothed there (`pending`: the cycle's visits and their marks).
    let mut visits: Vec<Visit> = Vec::new();
    let mut closures: Vec<f64> = Vec::new();
    let mut pending: Vec<(usize, usize)> = Vec::new();
    lab.start_recording(CYCLE_NODES);
    let mut first = lab.step()?;
    visits.push(visit(1, 1, &first, &down));
    if let Some(m) = lab.mark() {
        pending.push((visits.len() - 1, m));
    }
    for cycle in 1..=p.cycles {
        for (k, target) in poses
            .iter()
            .enumerate()
            .skip(1)
            .chain(std::iter::once((0, &poses[0])))
        {
            let t = line(&lab, target, &limits)?;
            lab.command(t)?;
            let s = lab.run_until_settled(p.dwell_s, 30.0, |_| {})?;
            if k == 0 {
                closures.push((s.p_now_m - s.arm.pose_true.translation.vector).norm());
                lab.station_fix()?;
                smooth_cycle(&lab, &mut visits, &mut pending, &down);
                if cycle < p.cycles {
                    lab.start_recording(CYCLE_NODES);
                }
                first = lab.step()?;
                if cycle < p.cycles {
                    visits.push(visit(cycle + 1, 1, &first, &down));
                    if let Some(m) = lab.mark() {
                        pending.push((visits.len() - 1, m));
                    }
                }
            } else {
                visits.push(visit(cycle, k as u8 + 1, &s, &down));
                if let Some(m) = lab.mark() {
                    pending.push((visits.len() - 1, m));
                }
            }
        }
    }

    // 3. The path.
    let mut path_dev_robot = Vec::new();
    let mut path_dev_joints = Vec::new();
    let mut path_dev_inertial = Vec::new();
    let (a, b) = (poses[1], poses[3]);
    let dir = (b - a).normalize();
    let len = (b - a).norm();
    let s_points: Vec<f64> = (0..21)
        .map(|i| len * (0.1 + 0.8 * i as f64 / 20.0))
        .collect();
    let mut path_trace = Vec::new();
    let trace_every = (0.01 / lab.imu().sample_dt_s()).round().max(1.0) as u64;
    if p.path_cycles >= 2 {
        let t = line(&lab, &a, &limits)?;
        lab.command(t)?;
        lab.run_until_settled(p.dwell_s, 30.0, |_| {})?;
        for _ in 0..p.path_cycles {
            let t = line(&lab, &b, &limits)?;
            lab.command(t)?;
            let mut tr = Vec::new();
            let mut jo = Vec::new();
            let mut ine = Vec::new();
            lab.run_until_settled(0.05, 30.0, |s| {
                if s.imu.seq % trace_every == 0 {
                    path_trace.push(PathPoint {
                        t_s: s.arm.t_s,
                        true_m: arr(&s.arm.pose_true.translation.vector),
                        joints_m: arr(&s.arm.pose_joints.translation.vector),
                        inertial_m: arr(&s.p_now_m),
                    });
                }
                tr.push(s.arm.pose_true.translation.vector);
                jo.push(s.arm.pose_joints.translation.vector);
                ine.push(s.p_now_m);
            })?;
            let mut r = Vec::new();
            let mut j = Vec::new();
            let mut i = Vec::new();
            for &s in &s_points {
                let c = metrics::normal_plane_crossing(&tr, &a, &dir, s).ok_or_else(|| {
                    IsoError::Plan {
                        what: format!("the path's point at {s:.4} m"),
                        why: "the true flange never crossed its normal plane".into(),
                    }
                })?;
                let t_at = metrics::at_crossing(&tr, c);
                r.push(t_at - (a + dir * s));
                j.push(metrics::at_crossing(&jo, c) - t_at);
                i.push(metrics::at_crossing(&ine, c) - t_at);
            }
            path_dev_robot.push(r);
            path_dev_joints.push(j);
            path_dev_inertial.push(i);
            // Back by the station, as the cube's cycles are: P4 → P1 (fix) → P2.
            for to in [poses[0], a] {
                let t = line(&lab, &to, &limits)?;
                lab.command(t)?;
                lab.run_until_settled(p.dwell_s, 30.0, |_| {})?;
                if to == poses[0] {
                    lab.station_fix()?;
                }
            }
        }
    }

    // Figures.
    let v3 = |a: &[f64; 3]| Vector3::new(a[0], a[1], a[2]);
    let q_of = |r: &[f64; 3]| UnitQuaternion::from_scaled_axis(v3(r)) * down;
    let mut pose_reports = Vec::new();
    for (k, commanded) in poses.iter().enumerate() {
        let vs: Vec<&Visit> = visits.iter().filter(|v| v.pose as usize == k + 1).collect();
        let pts = |f: &dyn Fn(&Visit) -> [f64; 3]| vs.iter().map(|v| v3(&f(v))).collect::<Vec<_>>();
        let qs =
            |f: &dyn Fn(&Visit) -> [f64; 3]| vs.iter().map(|v| q_of(&f(v))).collect::<Vec<_>>();
        let (tm, jm, im) = (
            pts(&|v| v.true_m),
            pts(&|v| v.joints_m),
            pts(&|v| v.inertial_m),
        );
        let (tq, jq, iq) = (
            qs(&|v| v.true_rad),
            qs(&|v| v.joints_rad),
            qs(&|v| v.inertial_rad),
        );
        pose_reports.push(PoseReport {
            pose: k as u8 + 1,
            commanded_m: arr(commanded),
            robot: metrics::pose(commanded, &down, &tm, &tq)?,
            robot_by_joints: metrics::pose(commanded, &down, &jm, &jq)?,
            robot_by_inertial: metrics::pose(commanded, &down, &im, &iq)?,
            joints_error: metrics::error_pose(&jm, &tm, &jq, &tq)?,
            inertial_error: metrics::error_pose(&im, &tm, &iq, &tq)?,
            smoothed_error: match (
                vs.iter()
                    .map(|v| v.smoothed_m.map(|m| v3(&m)))
                    .collect::<Option<Vec<_>>>(),
                vs.iter()
                    .map(|v| v.smoothed_rad.map(|r| q_of(&r)))
                    .collect::<Option<Vec<_>>>(),
            ) {
                (Some(sm), Some(sq)) => Some(metrics::error_pose(&sm, &tm, &sq, &tq)?),
                _ => None,
            },
        });
    }
    let path = if p.path_cycles >= 2 {
        Some(PathReport {
            from_pose: 2,
            to_pose: 4,
            robot: metrics::path(&path_dev_robot)?,
            joints_error: metrics::path(&path_dev_joints)?,
            inertial_error: metrics::path(&path_dev_inertial)?,
        })
    } else {
        None
    };
    let err = |f: &dyn Fn(&Visit) -> [f64; 3]| {
        visits
            .iter()
            .map(|v| (v3(&f(v)) - v3(&v.true_m)).norm())
            .collect::<Vec<_>>()
    };
    let (ej, ei) = (err(&|v| v.joints_m), err(&|v| v.inertial_m));
    let mut within = [0.0; 6];
    let mut max_att: f64 = 0.0;
    for v in &visits {
        let ep = v3(&v.inertial_m) - v3(&v.true_m);
        let ea = metrics::orientation_deviation_rad(&q_of(&v.inertial_rad), &q_of(&v.true_rad));
        max_att = max_att.max(ea.norm());
        for k in 0..3 {
            if ep[k].abs() <= 2.0 * v.inertial_sigma_m[k] {
                within[k] += 1.0;
            }
            if ea[k].abs() <= 2.0 * v.inertial_sigma_rad[k] {
                within[3 + k] += 1.0;
            }
        }
    }
    for w in within.iter_mut() {
        *w /= visits.len() as f64;
    }
    // The smoothed estimate's figures, when every visit has one.
    type Smoothed = (([f64; 3], [f64; 3]), ([f64; 3], [f64; 3]));
    let smoothed: Option<Vec<Smoothed>> = visits
        .iter()
        .map(|v| {
            Some((
                v.smoothed_m.zip(v.smoothed_sigma_m)?,
                v.smoothed_rad.zip(v.smoothed_sigma_rad)?,
            ))
        })
        .collect();
    let (smoothed_error, smoothed_sigma) = match smoothed {
        Some(sm) => {
            let mut w = [0.0; 6];
            let n = visits.len() as f64;
            for (v, ((m, sd), (r, sr))) in visits.iter().zip(&sm) {
                let ea = metrics::orientation_deviation_rad(&q_of(r), &q_of(&v.true_rad));
                for k in 0..3 {
                    if (m[k] - v.true_m[k]).abs() <= 2.0 * sd[k] {
                        w[k] += 1.0 / n;
                    }
                    if ea[k].abs() <= 2.0 * sr[k] {
                        w[3 + k] += 1.0 / n;
                    }
                }
            }
            (
                Some(ErrorStats::of(
                    visits
                        .iter()
                        .zip(&sm)
                        .map(|(v, ((m, _), _))| (v3(m) - v3(&v.true_m)).norm()),
                )),
                Some(SigmaHonesty {
                    within_2sigma: w,
                    visits: visits.len(),
                }),
            )
        }
        None => (None, None),
    };
    let counts: DetectorCounts = lab.counts();
    let simulated_s = lab.arm().t_s;
    Ok(IsoReport {
        conditions: IsoConditions {
            arm: p.arm.clone(),
            payload_kg: p.payload_kg,
            cycles: p.cycles,
            path_cycles: p.path_cycles,
            seed: p.seed,
            cube,
            imu_profile: p.chain.clone(),
            imu_rate_hz,
            gyro: format!("{gyro_name}; calibrated: SF 100 ppm, axes 50 µrad"),
            speed_mps: p.speed_mps,
            dwell_s: p.dwell_s,
            station_sigma_m: p.station_sigma_m,
            station_sigma_rad: p.station_sigma_rad,
            droop_at_p1_m,
            delay_compensation: p.delay_compensation,
            thermal_rise_k: p.thermal_rise_k,
            zero_displacement: p.zero_displacement,
        },
        poses: pose_reports,
        path,
        joints_error: ErrorStats::of(ej.iter().copied()),
        inertial_error: ErrorStats::of(ei.iter().copied()),
        smoothed_error,
        smoothed_sigma,
        closure: ErrorStats::of(closures.iter().copied()),
        detector: counts,
        sigma: SigmaHonesty {
            within_2sigma: within,
            visits: visits.len(),
        },
        inertial_max_attitude_error_rad: max_att,
        visits,
        path_trace,
        simulated_s,
        wall_s: wall() - started,
    })
}
