//! The simulated arm: servoed motors, flexible joints, and the flange's true motion.
//!
//! State: 24 numbers — per joint the motor angle and rate (q_m, q̇_m; the servo of
//! [`super::servo`]) and the link angle and rate (θ, θ̇; the flexible joint of
//! [`super::compliance`]), integrated by classical RK4 at a fixed `step_s`. The
//! encoders read q_m; the flange truly is at FK(θ).
//!
//! The flange's motion comes from θ, θ̇ and θ̈ (θ̈ from the model's own equations at the
//! step instant) by the standard forward recursion (Luh, Walker & Paul 1980; Craig,
//! *Introduction to Robotics* §6.6), in the base frame, with o_i the origin of frame i:
//! `ω_i = ω_{i−1} + z_{i−1} θ̇_i`, `α_i = α_{i−1} + z_{i−1} θ̈_i + ω_{i−1} × z_{i−1} θ̇_i`,
//! `v_i = v_{i−1} + ω_i × r_i`, `a_i = a_{i−1} + α_i × r_i + ω_i × (ω_i × r_i)` with
//! `r_i = o_i − o_{i−1}` (o_{i−1} lies on joint i's axis, so it moves with both links).
//! The IMU sees `ω_b = Rᵀ ω_6` and `f_b = Rᵀ (a_6 − g_n)`, g_n = (0, 0, −g): exact at
//! the instant, not differenced.

use super::compliance::{Compliance, DEFAULT_STIFFNESS_NM_PER_RAD, MassModel};
use super::dh::{ArmModel, Frames, Joints};
use super::servo::ServoParams;
use super::trajectory::{Trajectory, TrajectoryError};
use crate::dsp::{ParamError, positive_finite};
use crate::sensor::imu::BodyMotion;
use nalgebra::{Isometry3, Vector3};
use std::collections::VecDeque;

/// The simulation's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSimParams {
    /// RK4 step, s.
    pub step_s: f64,
    pub gravity_mps2: f64,
    pub payload_kg: f64,
    /// The payload's centre of mass in the flange frame, m.
    pub payload_offset_m: Vector3<f64>,
    pub stiffness_nm_per_rad: [f64; 6],
    /// Damping ratio of each link mode (c = 2ζ√(kJ)).
    pub link_damping_ratio: f64,
    /// The smallest effective link inertia, kg·m² (a wrist turning a payload on its
    /// own axis still turns the flange, the tool and the gear's output side).
    pub link_inertia_floor_kg_m2: f64,
    pub servo: ServoParams,
    /// Below this on every joint (motor and link) with no command running, the arm is
    /// settled, rad/s.
    pub settle_rate_rad_s: f64,
    /// The links' thermal growth, which the joint sensors' forward kinematics (the
    /// nominal DH lengths) cannot see. None by default (the ideal arm the closed
    /// forms describe).
    pub thermal: ThermalGrowth,
}

/// The arm's structure warming as its joints work: every DH length (`a_i`, `d_i`)
/// of the true chain scales by `1 + α·ΔT(t)`, `ΔT(t) = rise_k·(1 − e^(−t/τ))` from
/// the start of the simulation, while the joint sensors' FK and every planner keep
/// the nominal lengths. The growth's own velocity (≈ α·rise·L/τ, 1e-7 m/s for the
/// defaults of [`ThermalGrowth::aluminium_warm_up`]) is left out of the flange's
/// motion: over the ≈ 15 s between two station fixes it is under a micrometre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermalGrowth {
    pub rise_k: f64,
    pub time_constant_s: f64,
    /// Linear expansion coefficient, 1/K.
    pub expansion_per_k: f64,
}

impl ThermalGrowth {
    /// No growth: the true chain is the nominal one.
    pub const NONE: Self = Self {
        rise_k: 0.0,
        time_constant_s: 1.0,
        expansion_per_k: 0.0,
    };

    /// Aluminium links (6061-T6: α = 23.6e-6 /K) warming by `rise_k` with a
    /// 10-minute time constant.
    pub fn aluminium_warm_up(rise_k: f64) -> Self {
        Self {
            rise_k,
            time_constant_s: 600.0,
            expansion_per_k: 23.6e-6,
        }
    }

    /// The length scale at `t_s`: `1 + α·ΔT(t)`.
    pub fn scale(&self, t_s: f64) -> f64 {
        1.0 + self.expansion_per_k * self.rise_k * (1.0 - (-t_s / self.time_constant_s).exp())
    }

    fn validate(&self) -> Result<(), ParamError> {
        for (name, v) in [
            ("thermal.rise_k", self.rise_k),
            ("thermal.expansion_per_k", self.expansion_per_k),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(name, v, "must be a finite number ≥ 0"));
            }
        }
        positive_finite("thermal.time_constant_s", self.time_constant_s)?;
        Ok(())
    }
}

impl Default for ArmSimParams {
    fn default() -> Self {
        Self {
            step_s: 0.0005,
            gravity_mps2: 9.80665,
            payload_kg: 0.0,
            payload_offset_m: Vector3::zeros(),
            stiffness_nm_per_rad: DEFAULT_STIFFNESS_NM_PER_RAD,
            link_damping_ratio: 0.1,
            link_inertia_floor_kg_m2: 0.05,
            servo: ServoParams::default(),
            settle_rate_rad_s: 1e-4,
            thermal: ThermalGrowth::NONE,
        }
    }
}

/// What one step gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub t_s: f64,
    /// The encoders (motor side).
    pub q_joint_sensor_rad: Joints,
    pub qd_joint_sensor_rad_s: Joints,
    /// The servo's command at `t_s`.
    pub q_command_rad: Joints,
    /// The link side.
    pub q_link_rad: Joints,
    pub qd_link_rad_s: Joints,
    /// FK of θ: where the flange truly is.
    pub pose_true: Isometry3<f64>,
    /// FK of the encoders: what the joint sensors say.
    pub pose_joints: Isometry3<f64>,
    /// The flange origin's true velocity and acceleration, base frame.
    pub velocity_n_mps: Vector3<f64>,
    pub accel_n_mps2: Vector3<f64>,
    /// The flange's true angular rate, base frame.
    pub omega_n_rad_s: Vector3<f64>,
    /// The IMU case's true motion (b = flange).
    pub body: BodyMotion,
    /// A command is running or queued, or a joint still moves.
    pub moving: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    qm: Joints,
    qmd: Joints,
    th: Joints,
    thd: Joints,
}

impl State {
    fn axpy(&self, h: f64, d: &State) -> State {
        let mut s = *self;
        for i in 0..6 {
            s.qm[i] += h * d.qm[i];
            s.qmd[i] += h * d.qmd[i];
            s.th[i] += h * d.th[i];
            s.thd[i] += h * d.thd[i];
        }
        s
    }
}

/// The flange's motion from the link frames and the link rates and accelerations (the
/// forward recursion of the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlangeMotion {
    pub velocity_n_mps: Vector3<f64>,
    pub accel_n_mps2: Vector3<f64>,
    pub omega_n_rad_s: Vector3<f64>,
    pub body: BodyMotion,
}

/// See [`FlangeMotion`].
pub fn flange_motion(frames: &Frames, thd: &Joints, thdd: &Joints, g_mps2: f64) -> FlangeMotion {
    let mut w = Vector3::zeros();
    let mut al = Vector3::zeros();
    let mut v = Vector3::zeros();
    let mut a = Vector3::zeros();
    for i in 0..6 {
        let z = frames[i].rotation * Vector3::z();
        let r = frames[i + 1].translation.vector - frames[i].translation.vector;
        al += z * thdd[i] + w.cross(&z) * thd[i];
        w += z * thd[i];
        v += w.cross(&r);
        a += al.cross(&r) + w.cross(&w.cross(&r));
    }
    let rinv = frames[6].rotation.inverse();
    let f_n = a + Vector3::new(0.0, 0.0, g_mps2);
    FlangeMotion {
        velocity_n_mps: v,
        accel_n_mps2: a,
        omega_n_rad_s: w,
        body: BodyMotion {
            omega_b_rad_s: rinv * w,
            specific_force_b_mps2: rinv * f_n,
        },
    }
}

const NO_CMD: (f64, Joints, Joints) = (f64::NAN, [0.0; 6], [0.0; 6]);

/// The six-joint arm, simulated.
#[derive(Debug, Clone)]
pub struct ArmSim {
    /// The nominal chain: what the joint sensors' FK and the planners use.
    model: ArmModel,
    /// The true chain (the nominal one grown by [`ThermalGrowth`]): where the links
    /// really are.
    true_model: ArmModel,
    masses: MassModel,
    compliance: Compliance,
    params: ArmSimParams,
    t_s: f64,
    steps: u64,
    x: State,
    /// The command and its trajectory's start time.
    current: Option<(Trajectory, f64)>,
    queue: VecDeque<Trajectory>,
    /// The command when no trajectory runs.
    hold_rad: Joints,
    /// The last Cartesian-line solution (the next IK's seed).
    line_seed_rad: Joints,
    /// The last two command evaluations (RK4 asks for t + h/2 twice, t + h again next step).
    cmd_cache: [(f64, Joints, Joints); 2],
    fault: Option<TrajectoryError>,
    /// The last trajectory to end (completed or stopped), kept for its owner to take
    /// ([`ArmSim::take_retired`]): a real-time loop hands it to another thread to
    /// drop, so a Cartesian line's box is never freed there.
    retired: [Option<Trajectory>; 2],
}

/// Trajectories the command queue holds without allocating (`command` beyond it
/// grows the queue).
pub const QUEUE_CAPACITY: usize = 4;

impl ArmSim {
    /// An arm at rest with its encoders at `q0_rad`, its links in static equilibrium
    /// under gravity and the payload (so it starts without ringing).
    pub fn new(model: ArmModel, params: ArmSimParams, q0_rad: Joints) -> Result<Self, ParamError> {
        positive_finite("step_s", params.step_s)?;
        positive_finite("gravity_mps2", params.gravity_mps2)?;
        positive_finite("settle_rate_rad_s", params.settle_rate_rad_s)?;
        params.servo.validate()?;
        params.thermal.validate()?;
        if !q0_rad.iter().all(|x| x.is_finite()) {
            return Err(ParamError::new(
                "q0_rad",
                format!("{q0_rad:?}"),
                "must be finite",
            ));
        }
        let masses = MassModel::new(&model, params.payload_kg, params.payload_offset_m)?;
        let compliance = Compliance::new(
            params.stiffness_nm_per_rad,
            params.link_damping_ratio,
            masses.axis_inertia_kg_m2(&model.frames(&q0_rad)),
            params.link_inertia_floor_kg_m2,
        )?;
        // RK4's stability limit on an undamped mode is ωh ≈ 2.8; for accuracy the
        // fastest mode (a link's √(k/J) or the servo's 2ω_n) must have ωh < 1.
        let fastest = compliance
            .max_mode_rad_s()
            .max(2.0 * params.servo.omega_n_rad_s);
        if fastest * params.step_s >= 1.0 {
            return Err(ParamError::new(
                "step_s",
                params.step_s,
                format!(
                    "must be below 1/ω = {:.3e} s for the fastest mode, {fastest:.1} rad/s",
                    1.0 / fastest
                ),
            ));
        }
        let th = compliance.static_link_angles(&model, &masses, &q0_rad, params.gravity_mps2);
        Ok(Self {
            true_model: model.clone(),
            model,
            masses,
            compliance,
            params,
            t_s: 0.0,
            steps: 0,
            x: State {
                qm: q0_rad,
                qmd: [0.0; 6],
                th,
                thd: [0.0; 6],
            },
            current: None,
            queue: VecDeque::with_capacity(QUEUE_CAPACITY),
            hold_rad: q0_rad,
            line_seed_rad: q0_rad,
            cmd_cache: [NO_CMD; 2],
            fault: None,
            retired: [None, None],
        })
    }

    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    pub fn params(&self) -> &ArmSimParams {
        &self.params
    }

    pub fn compliance(&self) -> &Compliance {
        &self.compliance
    }

    pub fn masses(&self) -> &MassModel {
        &self.masses
    }

    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// A Cartesian line's IK failure during the run (the command then holds its last
    /// solution), if any.
    pub fn fault(&self) -> Option<&TrajectoryError> {
        self.fault.as_ref()
    }

    /// Forgets the fault (after the arm was stopped for it).
    pub fn clear_fault(&mut self) {
        self.fault = None;
    }

    /// Where the last queued command ends (or the current hold).
    pub fn planned_end_rad(&self) -> Joints {
        if let Some(t) = self.queue.back() {
            return t.end_joints();
        }
        if let Some((t, _)) = &self.current {
            return t.end_joints();
        }
        self.hold_rad
    }

    /// Queues a trajectory; it must start where the previous one ends (within 1e-6 rad),
    /// so the command is continuous.
    pub fn command(&mut self, traj: Trajectory) -> Result<(), ParamError> {
        let end = self.planned_end_rad();
        let start = traj.start_joints();
        for i in 0..6 {
            // NaN differs too.
            if (start[i] - end[i]).abs().is_nan() || (start[i] - end[i]).abs() > 1e-6 {
                return Err(ParamError::new(
                    "trajectory.start_joints",
                    format!("{start:?}"),
                    format!(
                        "must start where the previous command ends, {end:?} (joint {} differs)",
                        i + 1
                    ),
                ));
            }
        }
        if !(traj.duration_s().is_finite() && traj.duration_s() >= 0.0) {
            return Err(ParamError::new(
                "trajectory.duration_s",
                traj.duration_s(),
                "must be finite ≥ 0",
            ));
        }
        self.queue.push_back(traj);
        Ok(())
    }

    fn retire(&mut self, t: Option<Trajectory>) {
        if t.is_some() {
            // An untaken older one is dropped here (outside a real-time loop, which
            // takes them every step).
            self.retired[1] = self.retired[0].take();
            self.retired[0] = t;
        }
    }

    /// The trajectories that ended since the last call (completed or stopped), newest
    /// first.
    pub fn take_retired(&mut self) -> [Option<Trajectory>; 2] {
        [self.retired[0].take(), self.retired[1].take()]
    }

    /// Stops at once: the running and queued trajectories are dropped from the
    /// command (and retired) and the servo holds the motor position of this instant,
    /// with zero commanded velocity, so it brakes the joints as hard as its gains
    /// allow (a stop category 0 of the drives' own loop: each joint comes to rest
    /// within about its speed / ω_n of where the stop found it). Queued trajectories
    /// beyond the first are dropped here.
    pub fn stop(&mut self) {
        let cur = self.current.take().map(|(t, _)| t);
        self.retire(cur);
        let queued = self.queue.pop_front();
        self.retire(queued);
        self.queue.clear();
        self.hold_rad = self.x.qm;
        self.line_seed_rad = self.x.qm;
        self.cmd_cache = [NO_CMD; 2];
    }

    /// No command running or queued and every joint slower than `settle_rate_rad_s`.
    pub fn is_settled(&self) -> bool {
        self.current.is_none() && self.queue.is_empty() && self.rates_below_settle()
    }

    fn rates_below_settle(&self) -> bool {
        let lim = self.params.settle_rate_rad_s;
        self.x
            .qmd
            .iter()
            .chain(self.x.thd.iter())
            .all(|r| r.abs() < lim)
    }

    fn command_at(&mut self, t: f64) -> (Joints, Joints) {
        for c in &self.cmd_cache {
            if c.0 == t {
                return (c.1, c.2);
            }
        }
        let out = match &self.current {
            None => (self.hold_rad, [0.0; 6]),
            Some((traj, t0)) => {
                let tl = t - t0;
                if tl >= traj.duration_s() {
                    (traj.end_joints(), [0.0; 6])
                } else {
                    match traj {
                        Trajectory::Joint(m) => m.eval(tl),
                        Trajectory::Ramp(r) => r.eval(tl),
                        Trajectory::Line(l) => match l.eval(tl, &self.line_seed_rad) {
                            Ok((q, qd)) => {
                                self.line_seed_rad = q;
                                (q, qd)
                            }
                            Err(e) => {
                                if self.fault.is_none() {
                                    self.fault = Some(e);
                                }
                                (self.line_seed_rad, [0.0; 6])
                            }
                        },
                    }
                }
            }
        };
        self.cmd_cache[1] = self.cmd_cache[0];
        self.cmd_cache[0] = (t, out.0, out.1);
        out
    }

    /// The state's derivative at time t, and the link frames it used.
    fn deriv(&mut self, t: f64, s: &State) -> (State, Frames) {
        let (qc, qdc) = self.command_at(t);
        let frames = self.true_model.frames(&s.th);
        let tau = self
            .masses
            .gravity_torque_nm(&frames, self.params.gravity_mps2);
        let c = &self.compliance;
        let mut d = State {
            qm: s.qmd,
            qmd: [0.0; 6],
            th: s.thd,
            thd: [0.0; 6],
        };
        for i in 0..6 {
            d.qmd[i] = self
                .params
                .servo
                .accel_rad_s2(qc[i], qdc[i], s.qm[i], s.qmd[i]);
            d.thd[i] = (c.stiffness_nm_per_rad[i] * (s.qm[i] - s.th[i])
                + c.damping_nm_s_per_rad[i] * (s.qmd[i] - s.thd[i])
                - tau[i])
                / c.inertia_kg_m2[i];
        }
        (d, frames)
    }

    /// Starts the next queued trajectory if the current one is over (at step
    /// boundaries only, so a trajectory's start is on the step grid).
    fn advance_queue(&mut self) {
        if let Some((traj, t0)) = &self.current
            && self.t_s - t0 >= traj.duration_s()
        {
            self.hold_rad = traj.end_joints();
            let done = self.current.take().map(|(t, _)| t);
            self.retire(done);
        }
        if self.current.is_none()
            && let Some(next) = self.queue.pop_front()
        {
            self.line_seed_rad = next.start_joints();
            self.current = Some((next, self.t_s));
            self.cmd_cache = [NO_CMD; 2];
        }
    }

    /// The state now, without stepping.
    pub fn state(&mut self) -> ArmState {
        let x = self.x;
        let (d, frames) = self.deriv(self.t_s, &x);
        self.make_state(&x, &d, &frames)
    }

    fn make_state(&mut self, x: &State, d: &State, frames: &Frames) -> ArmState {
        let m = flange_motion(frames, &x.thd, &d.thd, self.params.gravity_mps2);
        let (qc, _) = self.command_at(self.t_s);
        let moving = self.current.is_some() || !self.queue.is_empty() || !self.rates_below_settle();
        ArmState {
            t_s: self.t_s,
            q_joint_sensor_rad: x.qm,
            qd_joint_sensor_rad_s: x.qmd,
            q_command_rad: qc,
            q_link_rad: x.th,
            qd_link_rad_s: x.thd,
            pose_true: frames[6],
            pose_joints: self.model.fk(&x.qm),
            velocity_n_mps: m.velocity_n_mps,
            accel_n_mps2: m.accel_n_mps2,
            omega_n_rad_s: m.omega_n_rad_s,
            body: m.body,
            moving,
        }
    }

    /// One RK4 step of `step_s`; the state at its end.
    pub fn step(&mut self) -> ArmState {
        self.advance_queue();
        let h = self.params.step_s;
        let t = self.t_s;
        let x = self.x;
        let (k1, _) = self.deriv(t, &x);
        let (k2, _) = self.deriv(t + h / 2.0, &x.axpy(h / 2.0, &k1));
        let (k3, _) = self.deriv(t + h / 2.0, &x.axpy(h / 2.0, &k2));
        let (k4, _) = self.deriv(t + h, &x.axpy(h, &k3));
        let mut n = x;
        for i in 0..6 {
            n.qm[i] += h / 6.0 * (k1.qm[i] + 2.0 * k2.qm[i] + 2.0 * k3.qm[i] + k4.qm[i]);
            n.qmd[i] += h / 6.0 * (k1.qmd[i] + 2.0 * k2.qmd[i] + 2.0 * k3.qmd[i] + k4.qmd[i]);
            n.th[i] += h / 6.0 * (k1.th[i] + 2.0 * k2.th[i] + 2.0 * k3.th[i] + k4.th[i]);
            n.thd[i] += h / 6.0 * (k1.thd[i] + 2.0 * k2.thd[i] + 2.0 * k3.thd[i] + k4.thd[i]);
        }
        self.x = n;
        self.steps += 1;
        // t = steps·h, not a running sum, so the grid does not drift.
        self.t_s = self.steps as f64 * h;
        if self.params.thermal.rise_k > 0.0 {
            let k = self.params.thermal.scale(self.t_s);
            for (t, l) in self.true_model.links.iter_mut().zip(&self.model.links) {
                t.a_m = l.a_m * k;
                t.d_m = l.d_m * k;
            }
        }
        let (d, frames) = self.deriv(self.t_s, &n);
        self.make_state(&n, &d, &frames)
    }
}
