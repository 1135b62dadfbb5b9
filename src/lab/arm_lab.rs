//! The virtual arm lab (issue 23): the simulated manipulator ([`crate::arm::ArmSim`])
//! carrying the six-axis IMU ([`crate::sensor::imu::Imu`]) on its flange, the IMU's
//! samples run through the error-state filter ([`crate::nav::eskf::Eskf`]) with the
//! stand-still detector ([`crate::nav::detector::Glrt`]), all in virtual time on one
//! thread: the same pieces a live daemon will run, here as fast as the CPU allows.
//!
//! Time: the IMU's internal step `h` (the chain's raw rate) is the lab's tick. The arm
//! is stepped every `k = round(arm_step_s / h)` ticks and its exact flange motion
//! ([`crate::arm::ArmState::body`]) is interpolated linearly between its steps for
//! the ticks in between (k = 1: exact at every tick).
//!
//! Re-initialisation, the report's idea in six axes:
//! - **Stops.** When the GLRT says the IMU is still *and* the arm's controller says it
//!   is not moving, every `zupt_every` samples the filter takes a zero-velocity and a
//!   zero-angular-rate update. Disagreements are counted both ways (as the table's
//!   detector is cross-checked against the table's moving state).
//! - **The reference station.** A fixture at a known place (the report's reference
//!   stations, in six axes): when the flange rests in it, its gauges read the
//!   flange's pose. [`ArmLab::calibrate_station`] commissions it once, at rest there:
//!   the gauges' calibration against an external instrument of the stated σ (a laser
//!   tracker: its error is drawn once per seed and stays, a bias every later reading
//!   shares), and the joint sensors' reading there is kept (so a caller can check the
//!   arm is at the station). [`ArmLab::station_fix`] then gives the filter the
//!   gauges' reading of the true flange pose now: that bias plus a fresh draw of the
//!   gauges' *repeatability* σ. The fix sees where the flange really is, whatever
//!   the arm's thermal growth ([`crate::arm::ThermalGrowth`], which the joint
//!   sensors cannot see) has done to it since. The filter takes the fixes with the repeatability
//!   σ (it then estimates the pose in the calibrated station's frame) and the
//!   calibration's covariance is added to the filter's in every
//!   [`LabSample::pose_cov`]: repeated fixes cannot shrink the σ below what the
//!   instrument knew.

use crate::arm::{ArmModel, ArmSim, ArmSimParams, ArmState, Joints, Trajectory};
use crate::dsp::ParamError;
use crate::nav::detector::{Glrt, GlrtParams};
use crate::nav::eskf::{Eskf, EskfParams};
use crate::nav::strapdown::NavState;
use crate::sensor::Gaussian;
use crate::sensor::imu::{BodyMotion, Imu, ImuParams, ImuSample};
use nalgebra::{Matrix6, UnitQuaternion, Vector3};

/// The GLRT's window, samples.
pub const GLRT_WINDOW: usize = 32;

/// Everything the arm lab is made of.
#[derive(Debug, Clone)]
pub struct ArmLabConfig {
    pub model: ArmModel,
    pub arm: ArmSimParams,
    /// The arm's step, s (rounded to a whole number of IMU ticks).
    pub arm_step_s: f64,
    pub imu: ImuParams,
    pub filter: EskfParams,
    pub glrt: GlrtParams,
    /// Samples between stand-still updates.
    pub zupt_every: u32,
    /// The station calibration's σ (the external instrument's), m and rad.
    pub station_sigma_m: f64,
    pub station_sigma_rad: f64,
    /// The station gauges' repeatability, m and rad: the σ of each fix against the
    /// calibrated station.
    pub station_repeat_sigma_m: f64,
    pub station_repeat_sigma_rad: f64,
    pub seed: u64,
    /// Report the pose extrapolated over the IMU chain's group delay
    /// ([`ImuParams::group_delay_s`]): p + v·τ_a + ½a·τ_a², q ⊗ exp(ω·τ_g). Off: the
    /// filter's state as it is, which lags the motion by τ (≈ 1.1 ms on the economy
    /// chain: 0.27 mm at 0.25 m/s).
    pub delay_compensation: bool,
    /// While the detector and the controller agree the arm is still, the filter
    /// holds the position ([`Eskf::predict_held`], the zero-displacement model), so
    /// neither the estimate nor its σ walks at rest. Off: every sample is
    /// dead-reckoned, the stops' only aid their zero-velocity updates.
    pub zero_displacement: bool,
}

/// One IMU sample's worth of the lab: the sample, the arm at its instant, the filter
/// after it.
#[derive(Debug, Clone, Copy)]
pub struct LabSample {
    pub imu: ImuSample,
    pub arm: ArmState,
    pub nav: NavState,
    /// The pose reported: `nav`'s, extrapolated over the chain's group delay when
    /// `delay_compensation` is on (else `nav`'s own).
    pub p_now_m: Vector3<f64>,
    pub q_now: UnitQuaternion<f64>,
    /// The (position, attitude) covariance against the truth: the filter's plus the
    /// station calibration's, once calibrated.
    pub pose_cov: Matrix6<f64>,
    pub detector_still: bool,
    /// A stand-still update was applied at this sample.
    pub updated: bool,
}

/// What the smoother changes at a marked sample: the smoothed pose is
/// `p + dp_m`, `dq · q` of the forward one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothedCorrection {
    pub dp_m: Vector3<f64>,
    pub dq: UnitQuaternion<f64>,
    /// The smoothed (position, attitude) covariance against the truth.
    pub pose_cov: Matrix6<f64>,
}

/// How the detector agreed with the arm's controller, sample by sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DetectorCounts {
    pub agree: u64,
    /// Still by the detector while the controller moved the arm.
    pub false_rest: u64,
    /// Moving by the detector while the controller held the arm.
    pub missed_rest: u64,
}

/// What the lab could not do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmLabError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("no station calibrated: calibrate_station first")]
    NoStation,
    #[error("the arm had not settled {limit_s} s after t = {from_s:.3} s")]
    NotSettled { from_s: f64, limit_s: f64 },
    /// The trajectory's own error, not its message: formatting happens where it is
    /// shown, never on a real-time thread.
    #[error("the arm's trajectory failed at t = {t_s:.4} s: {why}")]
    Trajectory {
        t_s: f64,
        why: crate::arm::trajectory::TrajectoryError,
    },
}

pub struct ArmLab {
    sim: ArmSim,
    imu: Imu,
    filter: Eskf,
    glrt: Glrt<GLRT_WINDOW>,
    k: u32,
    tick_in_arm_step: u32,
    prev: ArmState,
    next: ArmState,
    since_update: u32,
    zupt_every: u32,
    /// The station gauges' calibration error (position, rotation vector), drawn
    /// once at commissioning.
    station: Option<(Vector3<f64>, Vector3<f64>)>,
    repeat_sigma: (f64, f64),
    station_cov: Matrix6<f64>,
    repeat_cov: Matrix6<f64>,
    station_sigma_m: f64,
    station_sigma_rad: f64,
    rng: Gaussian,
    counts: DetectorCounts,
    /// Where the station was calibrated: the joint sensors' reading there.
    station_q_rad: Option<Joints>,
    /// The arm time of the last station fix.
    last_fix_t_s: Option<f64>,
    /// The chain's group delays (accelerometers, gyros), s; zero without
    /// compensation.
    delay_s: (f64, f64),
    gravity_mps2: f64,
    zero_displacement: bool,
    /// The last sample was still by the detector and the controller both.
    still_before: bool,
}

impl ArmLab {
    /// The arm at rest with its encoders at `q0_rad`, the IMU powered and settled, the
    /// filter started at the joint sensors' pose with its priors (a station fix
    /// follows, normally).
    pub fn new(cfg: ArmLabConfig, q0_rad: Joints) -> Result<Self, ArmLabError> {
        let delay_s = if cfg.delay_compensation {
            cfg.imu.group_delay_s()
        } else {
            (0.0, 0.0)
        };
        let gravity_mps2 = cfg.arm.gravity_mps2;
        let mut imu = Imu::new(cfg.imu.clone(), cfg.seed)?;
        let h = imu.step_s();
        crate::dsp::positive_finite("arm_step_s", cfg.arm_step_s)?;
        let k = (cfg.arm_step_s / h).round().max(1.0) as u32;
        let mut arm = cfg.arm.clone();
        arm.step_s = k as f64 * h;
        let mut sim = ArmSim::new(cfg.model.clone(), arm, q0_rad)?;
        let now = sim.state();
        imu.settle(&now.body);
        let nav = NavState::at_rest(now.pose_joints.rotation, now.pose_joints.translation.vector);
        let filter = Eskf::new(nav, cfg.filter)?;
        let glrt = Glrt::new(cfg.glrt)?;
        if cfg.zupt_every == 0 {
            return Err(ParamError::new("zupt_every", 0, "must be >= 1").into());
        }
        let next = sim.step();
        let sp = cfg.station_sigma_m.powi(2);
        let sr = cfg.station_sigma_rad.powi(2);
        let rp = crate::dsp::positive_finite("station_repeat_sigma_m", cfg.station_repeat_sigma_m)?
            .powi(2);
        let rr =
            crate::dsp::positive_finite("station_repeat_sigma_rad", cfg.station_repeat_sigma_rad)?
                .powi(2);
        Ok(Self {
            sim,
            imu,
            filter,
            glrt,
            k,
            tick_in_arm_step: 0,
            prev: now,
            next,
            since_update: 0,
            zupt_every: cfg.zupt_every,
            station: None,
            repeat_sigma: (cfg.station_repeat_sigma_m, cfg.station_repeat_sigma_rad),
            station_cov: Matrix6::from_diagonal(&nalgebra::Vector6::new(sp, sp, sp, sr, sr, sr)),
            repeat_cov: Matrix6::from_diagonal(&nalgebra::Vector6::new(rp, rp, rp, rr, rr, rr)),
            station_sigma_m: crate::dsp::positive_finite("station_sigma_m", cfg.station_sigma_m)?,
            station_sigma_rad: crate::dsp::positive_finite(
                "station_sigma_rad",
                cfg.station_sigma_rad,
            )?,
            rng: Gaussian::new(cfg.seed ^ 0x5A7_10A5),
            counts: DetectorCounts::default(),
            station_q_rad: None,
            last_fix_t_s: None,
            delay_s,
            gravity_mps2,
            zero_displacement: cfg.zero_displacement,
            still_before: false,
        })
    }

    pub fn sim(&self) -> &ArmSim {
        &self.sim
    }

    pub fn filter(&self) -> &Eskf {
        &self.filter
    }

    pub fn imu(&self) -> &Imu {
        &self.imu
    }

    pub fn counts(&self) -> DetectorCounts {
        self.counts
    }

    /// The arm's latest state (at or just after the last sample).
    pub fn arm(&self) -> &ArmState {
        &self.prev
    }

    /// Replaces the stand-still detector (its window starts empty).
    pub fn set_detector(&mut self, params: GlrtParams) -> Result<(), ArmLabError> {
        self.glrt = Glrt::new(params)?;
        Ok(())
    }

    /// Queues a trajectory on the arm.
    pub fn command(&mut self, traj: Trajectory) -> Result<(), ArmLabError> {
        Ok(self.sim.command(traj)?)
    }

    /// Stops the arm at once ([`ArmSim::stop`]).
    pub fn stop(&mut self) {
        self.sim.stop();
    }

    /// Forgets the arm's trajectory fault (after stopping it for the fault), so that
    /// [`ArmLab::step`] goes on.
    pub fn clear_fault(&mut self) {
        self.sim.clear_fault();
    }

    /// The trajectories that ended since the last call ([`ArmSim::take_retired`]).
    pub fn take_retired(&mut self) -> [Option<Trajectory>; 2] {
        self.sim.take_retired()
    }

    /// No command running or queued, every joint below the settle rate.
    pub fn is_settled(&self) -> bool {
        self.sim.is_settled()
    }

    /// The joint sensors' reading where the station was calibrated.
    pub fn station_joints_rad(&self) -> Option<Joints> {
        self.station_q_rad
    }

    /// The arm time of the last station fix.
    pub fn last_fix_t_s(&self) -> Option<f64> {
        self.last_fix_t_s
    }

    /// Where the arm's command will rest when its queue is done.
    pub fn planned_end_rad(&self) -> Joints {
        self.sim.planned_end_rad()
    }

    /// The true motion at the end of the current tick (the instant `Imu::step` reads
    /// its input at: t = k·h after the step), interpolated between arm steps. (It was
    /// the tick's start: the IMU then saw the motion one raw step, 0.25 ms on the
    /// economy chain, late — found as lag the chain's derived group delay did not
    /// account for.)
    fn motion(&self) -> BodyMotion {
        let f = (self.tick_in_arm_step + 1) as f64 / self.k as f64;
        let (a, b) = (&self.prev.body, &self.next.body);
        BodyMotion {
            omega_b_rad_s: a.omega_b_rad_s * (1.0 - f) + b.omega_b_rad_s * f,
            specific_force_b_mps2: a.specific_force_b_mps2 * (1.0 - f)
                + b.specific_force_b_mps2 * f,
        }
    }

    /// Advances to the IMU's next sample and runs the filter on it.
    pub fn step(&mut self) -> Result<LabSample, ArmLabError> {
        let sample = loop {
            let m = self.motion();
            let out = self.imu.step(&m);
            self.tick_in_arm_step += 1;
            if self.tick_in_arm_step == self.k {
                self.tick_in_arm_step = 0;
                self.prev = self.next;
                self.next = self.sim.step();
                if let Some(f) = self.sim.fault() {
                    return Err(ArmLabError::Trajectory {
                        t_s: self.prev.t_s,
                        why: f.clone(),
                    });
                }
            }
            if let Some(s) = out {
                break s;
            }
        };
        // The rest decision is the last sample's (this one's needs it first): a
        // motion's first sample is held at most, ½·a·h² ≤ 1 µm at the lab's rates.
        if self.zero_displacement && self.still_before {
            self.filter.predict_held(&sample)?;
        } else {
            self.filter.predict(&sample)?;
        }
        // The detector sees the sample with the filter's bias estimates removed: a
        // turn-on accelerometer bias along gravity would otherwise read as motion.
        let corrected = ImuSample {
            accel_mps2: sample.accel_mps2 - self.filter.accel_bias_mps2(),
            gyro_rad_s: sample.gyro_rad_s - self.filter.gyro_bias_rad_s(),
            ..sample
        };
        let still = self.glrt.push(&corrected).is_some() && self.glrt.is_stationary();
        let arm_still = !self.prev.moving;
        match (still, arm_still) {
            (true, true) | (false, false) => self.counts.agree += 1,
            (true, false) => self.counts.false_rest += 1,
            (false, true) => self.counts.missed_rest += 1,
        }
        self.still_before = still && arm_still;
        self.since_update += 1;
        let mut updated = false;
        if still && arm_still && self.since_update >= self.zupt_every {
            self.filter.zero_velocity()?;
            self.filter.zero_angular_rate()?;
            self.since_update = 0;
            updated = true;
        }
        let nav = *self.filter.state();
        let (ta, tg) = self.delay_s;
        let a_n = nav.q_nb * corrected.accel_mps2 + Vector3::new(0.0, 0.0, -self.gravity_mps2);
        Ok(LabSample {
            imu: sample,
            arm: self.prev,
            nav,
            p_now_m: nav.p_n_m + nav.v_n_mps * ta + 0.5 * a_n * ta * ta,
            q_now: nav.q_nb * UnitQuaternion::from_scaled_axis(corrected.gyro_rad_s * tg),
            pose_cov: self.pose_covariance(),
            detector_still: still,
            updated,
        })
    }

    /// Records the filter's forward pass from here for [`ArmLab::smoothed`] (the
    /// store of `capacity` nodes allocated once and reused: a recording that outgrows
    /// it stops, and `mark` then says so). Offline use: never on a real-time thread.
    pub fn start_recording(&mut self, capacity: usize) {
        self.filter.restart_recording(capacity);
    }

    /// The recording's node for the sample just returned by [`ArmLab::step`] (its
    /// open covariance block closed here); `None` when not recording or the store
    /// ran out.
    pub fn mark(&mut self) -> Option<usize> {
        self.filter.flush();
        if self.filter.is_recording() {
            self.filter.nodes().len().checked_sub(1)
        } else {
            None
        }
    }

    /// The RTS smoother over the recording so far ([`crate::nav::smoother`]), read at
    /// the `marks` given by [`ArmLab::mark`]: for each, the correction the smoother
    /// makes to the forward estimate there and the smoothed pose covariance against
    /// the truth (the station calibration's added, as in [`LabSample::pose_cov`]).
    /// `None` when the recording ran out or a mark is not in it.
    pub fn smoothed(&self, marks: &[usize]) -> Option<Vec<SmoothedCorrection>> {
        if !self.filter.is_recording() {
            return None;
        }
        let nodes = self.filter.nodes();
        if marks.iter().any(|&m| m >= nodes.len()) {
            return None;
        }
        let sm = crate::nav::smoother::smooth(nodes);
        let station = if self.station.is_some() {
            self.station_cov
        } else {
            Matrix6::zeros()
        };
        Some(
            marks
                .iter()
                .map(|&m| {
                    let (f, s) = (&nodes[m].nav, &sm[m].nav);
                    SmoothedCorrection {
                        dp_m: s.p_n_m - f.p_n_m,
                        dq: s.q_nb * f.q_nb.inverse(),
                        pose_cov: sm[m].pose_covariance() + station,
                    }
                })
                .collect(),
        )
    }

    /// The pose covariance against the truth (see [`LabSample::pose_cov`]).
    pub fn pose_covariance(&self) -> Matrix6<f64> {
        match self.station {
            Some(_) => self.filter.pose_covariance() + self.station_cov,
            None => self.filter.pose_covariance(),
        }
    }

    /// Runs until the arm has settled and then `dwell_s` more; an error if that has
    /// not happened within `limit_s` (a pose read from a moving arm is not a pose).
    pub fn run_until_settled(
        &mut self,
        dwell_s: f64,
        limit_s: f64,
        mut each: impl FnMut(&LabSample),
    ) -> Result<LabSample, ArmLabError> {
        let t0 = self.prev.t_s;
        let mut settled_at: Option<f64> = None;
        loop {
            let s = self.step()?;
            each(&s);
            let t = s.arm.t_s;
            if settled_at.is_none() && self.sim.is_settled() {
                settled_at = Some(t);
            }
            if let Some(ts) = settled_at
                && t - ts >= dwell_s
            {
                return Ok(s);
            }
            if t - t0 > limit_s {
                return Err(ArmLabError::NotSettled {
                    from_s: t0,
                    limit_s,
                });
            }
        }
    }

    /// Commissions the station here and now (at rest): the gauges' calibration
    /// error drawn with the instrument's σ, the joint sensors' reading kept. Returns
    /// the droop there (m: the true flange against the joint sensors' FK).
    pub fn calibrate_station(&mut self) -> f64 {
        let a = &self.prev;
        let mut bias = Vector3::zeros();
        let mut rot = Vector3::zeros();
        for k in 0..3 {
            bias[k] = self.rng.next() * self.station_sigma_m;
            rot[k] = self.rng.next() * self.station_sigma_rad;
        }
        self.station = Some((bias, rot));
        self.station_q_rad = Some(a.q_joint_sensor_rad);
        (a.pose_true.translation.vector - a.pose_joints.translation.vector).norm()
    }

    /// A pose fix from the station's gauges: the true flange pose with the
    /// calibration's bias and a fresh repeatability draw, taken with the
    /// repeatability σ. The caller checks the flange is at the station.
    pub fn station_fix(&mut self) -> Result<(), ArmLabError> {
        let (bias, rot) = self.station.ok_or(ArmLabError::NoStation)?;
        let (sp, sr) = self.repeat_sigma;
        let mut p = self.prev.pose_true.translation.vector + bias;
        let mut r = rot;
        for k in 0..3 {
            p[k] += self.rng.next() * sp;
            r[k] += self.rng.next() * sr;
        }
        let q = UnitQuaternion::from_scaled_axis(r) * self.prev.pose_true.rotation;
        self.filter.pose_fix(&p, &q, &self.repeat_cov)?;
        self.last_fix_t_s = Some(self.prev.t_s);
        Ok(())
    }
}
