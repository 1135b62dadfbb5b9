//! Numerical integrators of §5.3, single and double (acceleration → velocity →
//! position), named for what they are, with the report's menu names as aliases.

use num_complex::Complex64;
use std::f64::consts::PI;

/// An integration rule. Each is `y_k = y_{k-d} + T·Σ b_i·x_{k-i}` with `d` = 1,
/// except Simpson's ⅓ rule, which spans two steps (`d` = 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Eq. 1: `y_k = y_{k-1} + (x_k + x_{k-1})·T/2`.
    Trapezoidal,
    /// The listing's "Simpson": `y_k = y_{k-1} + (5x_k + 8x_{k-1} − x_{k-2})·T/12`,
    /// which is the third-order Adams–Moulton formula.
    AdamsMoulton3,
    /// Simpson's ⅓ rule over two steps, `y_k = y_{k-2} + (x_k + 4x_{k-1} + x_{k-2})·T/3`:
    /// the rule eq. 4's pole at the folding frequency and Table 9's discussion describe.
    Simpson13,
    /// The listing's "Adams–Bashforth": `(55x_k − 59x_{k-1} + 37x_{k-2} − 9x_{k-3})·T/24`.
    /// Textbook AB4 applies these weights to `x_{k-1} … x_{k-4}`; the listing applies
    /// them to `x_k … x_{k-3}`, which extrapolates one step ahead.
    AdamsBashforthListing,
}

impl Method {
    /// Every method, in the order the studies print them.
    pub const ALL: [Method; 4] = [
        Method::Trapezoidal,
        Method::AdamsMoulton3,
        Method::Simpson13,
        Method::AdamsBashforthListing,
    ];

    /// Canonical name (CLI, JSON, config).
    pub fn name(self) -> &'static str {
        match self {
            Method::Trapezoidal => "trapezoidal",
            Method::AdamsMoulton3 => "adams-moulton-3",
            Method::Simpson13 => "simpson-1-3",
            Method::AdamsBashforthListing => "adams-bashforth-listing",
        }
    }

    /// What the report's menu and tables call it.
    pub fn report_name(self) -> &'static str {
        match self {
            Method::Trapezoidal => "Trapezoidal",
            Method::AdamsMoulton3 => "Simpson (listing)",
            Method::Simpson13 => "Simpson 1/3 (eq. 4)",
            Method::AdamsBashforthListing => "Adams-Bashforth (listing)",
        }
    }

    /// Accepts the canonical names and the report's menu names: `simpson` is the
    /// listing's rule (Adams–Moulton 3), `adams-bashforth` the listing's AB.
    pub fn from_name(name: &str) -> Option<Method> {
        let n = name.trim().to_ascii_lowercase().replace(['_', ' '], "-");
        Some(match n.as_str() {
            "trapezoidal" | "trapezoid" | "trap" | "trapeziodal" => Method::Trapezoidal,
            "adams-moulton-3" | "am3" | "simpson" | "simpsons" => Method::AdamsMoulton3,
            "simpson-1-3" | "simpson-1/3" | "simpson13" | "simpsons-rule" => Method::Simpson13,
            "adams-bashforth-listing" | "adams-bashforth" | "adam-basforth" | "ab" => {
                Method::AdamsBashforthListing
            }
            _ => return None,
        })
    }

    /// Weights `b_0..b_3` (multiplied by T) and the step span `d`.
    fn rule(self) -> ([f64; 4], usize) {
        match self {
            Method::Trapezoidal => ([0.5, 0.5, 0.0, 0.0], 1),
            Method::AdamsMoulton3 => ([5.0 / 12.0, 8.0 / 12.0, -1.0 / 12.0, 0.0], 1),
            Method::Simpson13 => ([1.0 / 3.0, 4.0 / 3.0, 1.0 / 3.0, 0.0], 2),
            Method::AdamsBashforthListing => {
                ([55.0 / 24.0, -59.0 / 24.0, 37.0 / 24.0, -9.0 / 24.0], 1)
            }
        }
    }

    /// Transfer function `H(z) = T·Σ b_i z^{-i} / (1 − z^{-d})` evaluated on the unit
    /// circle at `f_hz` for sampling rate `fs_hz`. At a pole the result is infinite.
    pub fn frequency_response(self, f_hz: f64, fs_hz: f64) -> Complex64 {
        let (b, d) = self.rule();
        let t = 1.0 / fs_hz;
        let zinv = Complex64::from_polar(1.0, -2.0 * PI * f_hz / fs_hz);
        let mut num = Complex64::new(0.0, 0.0);
        let mut zi = Complex64::new(1.0, 0.0);
        for bi in b {
            num += zi * bi;
            zi *= zinv;
        }
        let den = Complex64::new(1.0, 0.0) - zinv.powi(d as i32);
        if den.norm() < 1e-12 {
            return Complex64::new(f64::INFINITY, f64::NEG_INFINITY);
        }
        num * t / den
    }
}

/// One streaming integrator. Histories start at zero, as the listing's do at each
/// integrate-and-move.
#[derive(Debug, Clone)]
pub struct Integrator {
    method: Method,
    weights: [f64; 4],
    /// `x_{k-1}, x_{k-2}, x_{k-3}`.
    x: [f64; 3],
    /// `y_{k-1}`.
    y1: f64,
    /// `y_{k-2}`.
    y2: f64,
}

impl Integrator {
    /// An integrator for sample period `dt_s` (not validated here: callers hold a
    /// validated rate).
    pub fn new(method: Method, dt_s: f64) -> Self {
        let (b, _) = method.rule();
        Self {
            method,
            weights: [b[0] * dt_s, b[1] * dt_s, b[2] * dt_s, b[3] * dt_s],
            x: [0.0; 3],
            y1: 0.0,
            y2: 0.0,
        }
    }

    pub fn method(&self) -> Method {
        self.method
    }

    /// Consumes `x_k`, returns `y_k`.
    #[inline]
    pub fn step(&mut self, xk: f64) -> f64 {
        let w = &self.weights;
        let [x1, x2, x3] = self.x;
        // The increment is formed first so the recurrence through y carries one add,
        // not a chain of four.
        let (base, inc) = match self.method {
            Method::Trapezoidal => (self.y1, w[0] * (xk + x1)),
            Method::AdamsMoulton3 => (self.y1, w[0] * xk + (w[1] * x1 + w[2] * x2)),
            Method::Simpson13 => (self.y2, w[0] * (xk + x2) + w[1] * x1),
            Method::AdamsBashforthListing => {
                (self.y1, (w[0] * xk + w[1] * x1) + (w[2] * x2 + w[3] * x3))
            }
        };
        let y = base + inc;
        self.x = [xk, x1, x2];
        self.y2 = self.y1;
        self.y1 = y;
        y
    }

    /// Clears the input history and sets the output to `y`.
    pub fn reset_to(&mut self, y: f64) {
        self.x = [0.0; 3];
        self.y1 = y;
        self.y2 = y;
    }

    /// Clears everything to zero.
    pub fn reset(&mut self) {
        self.reset_to(0.0);
    }

    /// The last output.
    pub fn output(&self) -> f64 {
        self.y1
    }
}

/// Velocity and position from one acceleration sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    pub velocity: f64,
    pub position: f64,
}

/// The same rule applied twice: acceleration → velocity → position.
#[derive(Debug, Clone)]
pub struct DoubleIntegrator {
    velocity: Integrator,
    position: Integrator,
}

impl DoubleIntegrator {
    pub fn new(method: Method, dt_s: f64) -> Self {
        Self {
            velocity: Integrator::new(method, dt_s),
            position: Integrator::new(method, dt_s),
        }
    }

    #[inline]
    pub fn step(&mut self, accel: f64) -> Kinematics {
        let velocity = self.velocity.step(accel);
        let position = self.position.step(velocity);
        Kinematics { velocity, position }
    }

    /// Restarts both histories from rest at `position`.
    pub fn reset_to(&mut self, velocity: f64, position: f64) {
        self.velocity.reset_to(velocity);
        self.position.reset_to(position);
    }

    pub fn reset(&mut self) {
        self.reset_to(0.0, 0.0);
    }

    pub fn method(&self) -> Method {
        self.velocity.method()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(method: Method, xs: &[f64], dt: f64) -> Vec<f64> {
        let mut i = Integrator::new(method, dt);
        xs.iter().map(|&x| i.step(x)).collect()
    }

    #[test]
    fn trapezoid_by_hand() {
        // x = 1, 2, 4 at T = 0.5: y = 0.25, 1.0, 2.5 (areas of trapezoids from x_{-1} = 0).
        assert_eq!(
            run(Method::Trapezoidal, &[1.0, 2.0, 4.0], 0.5),
            vec![0.25, 1.0, 2.5]
        );
    }

    #[test]
    fn adams_moulton_by_hand() {
        // T = 12: y0 = 5·1 = 5; y1 = 5 + 5·2 + 8·1 = 23; y2 = 23 + 5·4 + 8·2 − 1 = 58.
        assert_eq!(
            run(Method::AdamsMoulton3, &[1.0, 2.0, 4.0], 12.0),
            vec![5.0, 23.0, 58.0]
        );
    }

    #[test]
    fn simpson_one_third_by_hand() {
        // T = 3: y0 = 0 + 1 = 1; y1 = 0 + 2 + 4 = 6 (y_{-1} = 0); y2 = y0 + 4 + 8 + 1 = 14.
        assert_eq!(
            run(Method::Simpson13, &[1.0, 2.0, 4.0], 3.0),
            vec![1.0, 6.0, 14.0]
        );
    }

    #[test]
    fn adams_bashforth_listing_by_hand() {
        // T = 24: y0 = 55; y1 = 55 + 110 − 59 = 106; y2 = 106 + 220 − 118 + 37 = 245;
        // y3 = 245 + 440 − 236 + 74 − 9 = 514.
        assert_eq!(
            run(Method::AdamsBashforthListing, &[1.0, 2.0, 4.0, 8.0], 24.0),
            vec![55.0, 106.0, 245.0, 514.0]
        );
    }

    #[test]
    fn every_rule_integrates_polynomials_it_should_exactly() {
        // Trapezoid is exact for linear x, AM3 and Simpson 1/3 for quadratics (once the
        // zero history has passed). Compare increments with the exact integral.
        let dt = 0.1;
        let cases: [(Method, fn(f64) -> f64, fn(f64) -> f64, usize); 3] = [
            (
                Method::Trapezoidal,
                |t| 3.0 * t + 1.0,
                |t| 1.5 * t * t + t,
                1,
            ),
            (Method::AdamsMoulton3, |t| t * t, |t| t * t * t / 3.0, 1),
            (Method::Simpson13, |t| t * t, |t| t * t * t / 3.0, 2),
        ];
        for (m, f, big_f, d) in cases {
            let xs: Vec<f64> = (0..20).map(|k| f(k as f64 * dt)).collect();
            let ys = run(m, &xs, dt);
            for k in 5..20 {
                let got = ys[k] - ys[k - d];
                let want = big_f(k as f64 * dt) - big_f((k - d) as f64 * dt);
                assert!((got - want).abs() < 1e-12, "{m:?} k={k}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn trapezoid_response_is_half_t_cot() {
        // Closed form: H(e^{jωT}) = (T/2)·(1+e^{-jωT})/(1−e^{-jωT}) = −j·(T/2)·cot(ωT/2).
        let fs = 100.0;
        for f in [1.0, 10.0, 33.0, 49.0] {
            let h = Method::Trapezoidal.frequency_response(f, fs);
            let want = 0.5 / fs / (PI * f / fs).tan();
            assert!((h.norm() - want).abs() < 1e-12 * want.max(1.0));
            assert!((h.arg() + PI / 2.0).abs() < 1e-9);
        }
        assert!(Method::Trapezoidal.frequency_response(50.0, fs).norm() < 1e-12);
    }

    #[test]
    fn simpson_one_third_has_a_pole_at_folding() {
        assert!(
            Method::Simpson13
                .frequency_response(50.0, 100.0)
                .norm()
                .is_infinite()
        );
        assert!(
            Method::AdamsMoulton3
                .frequency_response(50.0, 100.0)
                .norm()
                .is_finite()
        );
    }

    #[test]
    fn closed_form_response_matches_time_domain_steady_state() {
        // Independent check of `frequency_response`: drive the streaming integrator with
        // cos(ωkT) and compare the output increment ratio with the complex gain via
        // y_k − y_{k−1} = Re(H·(1 − z^{-1})·e^{jωkT}), which holds for any start.
        let fs = 100.0;
        let dt = 1.0 / fs;
        for m in Method::ALL {
            for f in [3.0, 17.0, 41.0] {
                let w = 2.0 * PI * f;
                let xs: Vec<f64> = (0..400).map(|k| (w * k as f64 * dt).cos()).collect();
                let ys = run(m, &xs, dt);
                let h = m.frequency_response(f, fs);
                let d = if m == Method::Simpson13 { 2 } else { 1 };
                let zd = Complex64::from_polar(1.0, -w * dt * d as f64);
                for k in 300..400 {
                    let e = Complex64::from_polar(1.0, w * k as f64 * dt);
                    let want = (h * (Complex64::new(1.0, 0.0) - zd) * e).re;
                    let got = ys[k] - ys[k - d];
                    assert!(
                        (got - want).abs() < 1e-12,
                        "{m:?} {f} Hz k={k}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn names_and_aliases_round_trip() {
        for m in Method::ALL {
            assert_eq!(Method::from_name(m.name()), Some(m));
        }
        assert_eq!(Method::from_name("Simpson"), Some(Method::AdamsMoulton3));
        assert_eq!(
            Method::from_name("Adams-Bashforth"),
            Some(Method::AdamsBashforthListing)
        );
        assert_eq!(Method::from_name("euler"), None);
    }

    #[test]
    fn double_integration_of_constant_acceleration() {
        // a = 2 from k = 0 with zero history, trapezoid: v_0 = (2 + 0)·T/2 = T and
        // v_k = v_{k-1} + 2T, so v_k = (2k+1)·T. p_0 = (v_0 + 0)·T/2 = T²/2 and
        // p_k = p_{k-1} + (v_k + v_{k-1})·T/2 = p_{k-1} + 2k·T², so p_k = T²·(k² + k + ½).
        let dt = 0.01;
        let mut d = DoubleIntegrator::new(Method::Trapezoidal, dt);
        for k in 0..50 {
            let s = d.step(2.0);
            let kf = k as f64;
            assert!((s.velocity - dt * (2.0 * kf + 1.0)).abs() < 1e-12);
            assert!((s.position - dt * dt * (kf * kf + kf + 0.5)).abs() < 1e-12);
        }
    }
}
