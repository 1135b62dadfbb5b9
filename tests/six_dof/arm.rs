//! Issue 23: the arm part's end-to-end tests (see main.rs).

use iar::arm::compliance::DEFAULT_STIFFNESS_NM_PER_RAD;
use iar::arm::models::ur5e;
use iar::arm::{
    ArmSim, ArmSimParams, ArmState, JointLimits, JointMove, JointRamp, Joints, Trajectory,
    Workspace,
};
use nalgebra::{UnitQuaternion, Vector3};

const G: f64 = 9.80665;
/// A UR5e working pose: elbow up, tool pointing down.
const Q_WORK: Joints = [0.2, -1.3, 1.6, -1.9, -1.57, 0.4];

fn sim(payload_kg: f64, q0: Joints) -> ArmSim {
    let p = ArmSimParams {
        payload_kg,
        ..ArmSimParams::default()
    };
    ArmSim::new(ur5e(), p, q0).unwrap()
}

#[test]
fn arm_at_rest_feels_gravity_only_rotated_by_its_attitude() {
    // At rest a = 0, so f_b = Rᵀ (0, 0, g) and ω_b = 0. At q = 0 the UR5e's flange has
    // R = Rx(π/2) (the hand derivation in arm::dh's tests), so f_b ≈ Rx(π/2)ᵀ ẑ g =
    // (0, g, 0), up to the droop's milliradians (≤ 5e-3 · g).
    for q0 in [Q_WORK, [0.0; 6]] {
        let mut s = sim(5.0, q0);
        let mut st = s.state();
        for _ in 0..200 {
            st = s.step();
        }
        let want = st.pose_true.rotation.inverse() * Vector3::new(0.0, 0.0, G);
        assert!(
            (st.body.specific_force_b_mps2 - want).norm() < 1e-9,
            "{:?}",
            st.body
        );
        assert!(st.body.omega_b_rad_s.norm() < 1e-9);
        assert!(!st.moving && s.is_settled());
    }
    let mut s = sim(5.0, [0.0; 6]);
    let f = s.step().body.specific_force_b_mps2;
    assert!((f - Vector3::new(0.0, G, 0.0)).norm() < 5e-3 * G, "{f}");
}

#[test]
fn arm_joint6_at_constant_rate_turns_the_flange_about_its_z() {
    // Joint 6 turns about z5 = z6 (α6 = 0): ω_b = (0, 0, rate) once the servo's and the
    // wrist mode's transients are gone (servo e^(−ζω_n t) = e^(−63) at 1.5 s; wrist
    // mode √(1.5e4/0.05) = 548 rad/s at ζ = 0.1, e^(−82)). Link 6's centre of mass and
    // the flange origin lie on the axis, so the spin changes no gravity torque and the
    // specific force stays g in magnitude.
    let rate = 1.0;
    let mut s = sim(0.0, Q_WORK);
    let mut r = [0.0; 6];
    r[5] = rate;
    s.command(Trajectory::Ramp(JointRamp {
        q_start_rad: Q_WORK,
        rate_rad_s: r,
        duration_s: 3.0,
    }))
    .unwrap();
    let mut st = s.step();
    while st.t_s < 2.0 {
        st = s.step();
    }
    assert!(st.moving);
    let w = st.body.omega_b_rad_s;
    assert!((w - Vector3::new(0.0, 0.0, rate)).norm() < 1e-6, "{w}");
    assert!((st.body.specific_force_b_mps2.norm() - G).abs() < 1e-6);
}

#[test]
fn arm_static_droop_is_the_closed_form() {
    // UR5e at q = 0: upper arm and forearm horizontal along −x, joints 2, 3, 4 turn
    // about z = −ŷ, joints 1 and 5 about vertical axes, joint 6 about −ŷ through the
    // payload and link 6's centre (no torque). Closed form, first order: a joint
    // about −ŷ through x_o holds τ_i = g Σ_outboard m_j (x_j − x_o) (weight × lever);
    // it yields δθ_i = τ_i/k_i, which lowers the flange by δθ_i · (x_o − x_flange)·(−1)
    // = δθ_i · |lever to the flange| (the lever points along −x). Second-order terms
    // are ~δθ ≈ 1e-3 relative; accepted within 1 %.
    let model = ur5e();
    let payload = 5.0;
    let f = model.frames(&[0.0; 6]);
    let mut pts: Vec<(usize, f64, f64)> = (0..6)
        .map(|j| {
            let c = f[j + 1] * nalgebra::Point3::from(model.link_com_m[j]);
            (j, model.link_mass_kg[j], c.x)
        })
        .collect();
    pts.push((5, payload, f[6].translation.x));
    let x_flange = f[6].translation.x;
    let mut droop_m = 0.0;
    for i in [1usize, 2, 3] {
        let x_o = f[i].translation.x;
        let tau: f64 = pts
            .iter()
            .filter(|(j, _, _)| *j >= i)
            .map(|(_, m, x)| G * m * (x - x_o))
            .sum();
        droop_m += tau / DEFAULT_STIFFNESS_NM_PER_RAD[i] * (x_flange - x_o);
    }
    // Both signs flip together (x_j < x_o), so droop_m > 0 means "down".
    let mut s = sim(payload, [0.0; 6]);
    let st = s.state();
    let dz = st.pose_joints.translation.z - st.pose_true.translation.z;
    assert!(droop_m >= 1e-3, "closed form {droop_m} m");
    assert!(
        (dz - droop_m).abs() < 0.01 * droop_m,
        "sim {dz} m vs closed form {droop_m} m"
    );
    eprintln!(
        "UR5e, 5 kg, horizontal stretch: droop {:.3} mm (closed form {:.3} mm)",
        dz * 1e3,
        droop_m * 1e3
    );
}

/// An independent strapdown of `body` at the sim's step h: attitude by the two-sample
/// rotation vector φ = ½(ω_k + ω_{k+1})h + (1/12)(ω_k h) × (ω_{k+1} h) (exact to
/// O(h³) for linear ω; Savage 1998 eq. 7.1.1.1-6 style coning term), velocity and
/// position by the trapezoid rule. The composite trapezoid's error is
/// −h²/12 [f′]₀ᵀ + O(h⁴) (Euler–Maclaurin): its leading term vanishes when the motion
/// starts and ends at rest, as here.
fn strapdown(states: &[ArmState], stride: usize) -> (Vec<f64>, Vec<f64>) {
    let g_n = Vector3::new(0.0, 0.0, -G);
    let s0 = &states[0];
    let mut c = s0.pose_true.rotation;
    let mut v = Vector3::zeros();
    let mut p = s0.pose_true.translation.vector;
    let mut f_n_prev = c * s0.body.specific_force_b_mps2;
    let (mut pos_err, mut att_err) = (vec![0.0], vec![0.0]);
    let mut k = 0;
    while k + stride < states.len() {
        let (a, b) = (&states[k], &states[k + stride]);
        let h = b.t_s - a.t_s;
        let (wa, wb) = (a.body.omega_b_rad_s * h, b.body.omega_b_rad_s * h);
        let phi = (wa + wb) * 0.5 + wa.cross(&wb) / 12.0;
        c *= UnitQuaternion::from_scaled_axis(phi);
        let f_n = c * b.body.specific_force_b_mps2;
        let v_new = v + (f_n_prev + f_n) * (0.5 * h) + g_n * h;
        p += (v + v_new) * (0.5 * h);
        v = v_new;
        f_n_prev = f_n;
        pos_err.push((p - b.pose_true.translation.vector).norm());
        att_err.push(c.angle_to(&b.pose_true.rotation));
        k += stride;
    }
    (pos_err, att_err)
}

#[test]
fn arm_body_motion_integrates_to_the_true_pose() {
    // The key consistency check: the IMU's true input, integrated, is the true pose.
    // A 5 kg UR5e makes a ≈2 s joint move (several joints, up to 0.6 rad), rings and
    // settles; 0.5 s of rest before and after.
    let q1: Joints = [0.8, -1.0, 1.1, -1.4, -1.0, 1.0];
    let lim = JointLimits {
        max_speed_rad_s: [0.6; 6],
        max_accel_rad_s2: [1.5; 6],
    };
    let mv = JointMove::new(Q_WORK, q1, &lim).unwrap();
    assert!((1.5..2.5).contains(&mv.duration_s), "{}", mv.duration_s);
    let mut s = sim(5.0, Q_WORK);
    let mut states = vec![s.state()];
    for _ in 0..1000 {
        states.push(s.step());
    }
    s.command(Trajectory::Joint(mv)).unwrap();
    while states.last().unwrap().t_s < 4.0 {
        states.push(s.step());
    }
    // The flange really moves, and the true pose departs from the encoders' under
    // acceleration by more than at rest (compliance at work).
    let travel = (states.last().unwrap().pose_true.translation.vector
        - states[0].pose_true.translation.vector)
        .norm();
    assert!(travel > 0.2, "travel {travel} m");
    let (pos, att) = strapdown(&states, 1);
    let (pos_max, att_max) = (
        pos.iter().fold(0.0f64, |a, b| a.max(*b)),
        att.iter().fold(0.0f64, |a, b| a.max(*b)),
    );
    let (pos2, att2) = strapdown(&states, 2);
    let (pos2_max, att2_max) = (
        pos2.iter().fold(0.0f64, |a, b| a.max(*b)),
        att2.iter().fold(0.0f64, |a, b| a.max(*b)),
    );
    eprintln!(
        "strapdown vs truth over 4 s: h = 0.5 ms: {pos_max:.3e} m, {att_max:.3e} rad; h = 1 ms: {pos2_max:.3e} m, {att2_max:.3e} rad"
    );
    assert!(pos_max < 1e-5, "position {pos_max} m");
    assert!(att_max < 1e-6, "attitude {att_max} rad");
    // An integration error shrinks with the step (second order: ≈ 4× from 1 ms to
    // 0.5 ms); a body inconsistent with the truth would leave an error that does not.
    assert!(pos2_max > 2.0 * pos_max && att2_max > 2.0 * att_max);
}

#[test]
fn arm_workspace_check_names_the_axis_and_value() {
    let w = Workspace::new(Vector3::new(-0.8, -0.8, 0.0), Vector3::new(0.8, 0.8, 1.0)).unwrap();
    assert!(w.check(&Vector3::new(0.1, 0.2, 0.3)).is_ok());
    let e = w.check(&Vector3::new(0.1, 0.2, -0.05)).unwrap_err();
    assert_eq!((e.axis, e.value_m), ('z', -0.05));
    assert!(e.to_string().contains("z = -0.0500 m"), "{e}");
    let bad = Workspace::new(Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.0, 1.0, 0.5)).unwrap_err();
    assert_eq!(bad.name, "workspace.z_m");
}

#[test]
fn arm_bad_parameters_name_the_field() {
    let p = ArmSimParams {
        step_s: 0.01,
        ..ArmSimParams::default()
    };
    let e = ArmSim::new(ur5e(), p, Q_WORK).unwrap_err();
    assert_eq!(e.name, "step_s", "{e:?}");
    let p = ArmSimParams {
        payload_kg: -1.0,
        ..ArmSimParams::default()
    };
    assert_eq!(
        ArmSim::new(ur5e(), p, Q_WORK).unwrap_err().name,
        "payload_kg"
    );
    let mut s = sim(0.0, Q_WORK);
    let mv = JointMove::new([0.0; 6], Q_WORK, &JointLimits::default()).unwrap();
    assert_eq!(
        s.command(Trajectory::Joint(mv)).unwrap_err().name,
        "trajectory.start_joints"
    );
}

#[test]
#[ignore]
fn arm_bench() {
    // µs per ArmSim::step at 0.5 ms: measured in release (see the docs note).
    let mut s = sim(5.0, Q_WORK);
    let q1: Joints = [0.8, -1.0, 1.1, -1.4, -1.0, 1.0];
    let mv = JointMove::new(Q_WORK, q1, &JointLimits::default()).unwrap();
    s.command(Trajectory::Joint(mv)).unwrap();
    let n = 200_000;
    let t0 = std::time::Instant::now();
    let mut acc = 0.0;
    for _ in 0..n {
        acc += s.step().pose_true.translation.x;
    }
    let us = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
    println!("ArmSim::step (joint move): {us:.2} µs per step ({acc:.1})");
}

/// The stop ([`ArmSim::stop`]) holds each motor where the stop found it with zero
/// commanded velocity, so each joint's servo (q̈ = ω²(q_c − q) + 2ζω(q̇_c − q̇), the
/// motor side not loaded by its link in this model) rings down from (q₀, v₀) as the
/// damped oscillator: q(t) − q₀ = v₀/ω_d · e^{−ζωt} · sin(ω_d t), ω_d = ω√(1 − ζ²); its
/// largest excursion v₀/ω · exp(−ζ·atan(√(1−ζ²)/ζ)/√(1−ζ²)) (0.459 v₀/ω at ζ = 0.7).
/// The test stops a 1 rad base move at its middle (its fastest) and compares the
/// motor's angle against that closed form; a stop that let the trajectory run on, or
/// held the command rather than the motor, is off by the move's own travel.
#[test]
fn arm_stop_brakes_each_motor_as_the_servos_closed_form() {
    let mut s = sim(5.0, Q_WORK);
    let mut q1 = Q_WORK;
    q1[0] += 1.0;
    let m = JointMove::new(Q_WORK, q1, &JointLimits::default()).unwrap();
    let half = m.duration_s / 2.0;
    s.command(Trajectory::Joint(m)).unwrap();
    let mut st = s.step();
    while st.t_s < half {
        st = s.step();
    }
    let (t0, q0, v0) = (
        st.t_s,
        st.q_joint_sensor_rad[0],
        st.qd_joint_sensor_rad_s[0],
    );
    assert!(v0 > 0.5, "the base turns at {v0} rad/s mid-move");
    s.stop();
    let sp = s.params().servo;
    let (w, z) = (sp.omega_n_rad_s, sp.zeta);
    let wd = w * (1.0 - z * z).sqrt();
    let mut max_dev: f64 = 0.0;
    let mut peak: f64 = 0.0;
    while st.t_s < t0 + 0.3 {
        st = s.step();
        let t = st.t_s - t0;
        let want = v0 / wd * (-z * w * t).exp() * (wd * t).sin();
        let got = st.q_joint_sensor_rad[0] - q0;
        max_dev = max_dev.max((got - want).abs());
        peak = peak.max(got);
    }
    let peak_want =
        v0 / w * (-(z * ((1.0 - z * z).sqrt() / z).atan()) / (1.0 - z * z).sqrt()).exp();
    // RK4 at 0.5 ms on a 60 rad/s mode: errors of order (ωh)⁴ of the excursion.
    assert!(
        max_dev < 1e-6,
        "motor angle off the closed form by {max_dev:.2e} rad"
    );
    assert!(
        (peak - peak_want).abs() < 1e-5,
        "peak {peak} vs {peak_want}"
    );
    // At rest where the stop left it, not at the move's end.
    assert!(s.is_settled() || st.qd_joint_sensor_rad_s[0].abs() < 1e-3);
    assert!((st.q_joint_sensor_rad[0] - q0).abs() < 1e-3);
    // What ended is handed back, so a real-time loop can free it elsewhere.
    assert!(s.take_retired()[0].is_some());
}
