//! Truncated jets: a value and its first three time derivatives, propagated exactly.
//!
//! Forward-mode automatic differentiation to order [`ORDER`]. The references need ẍ, ÿ for
//! (10), and the formation form needs one order more (the leader's heading θ_L comes from
//! its velocity, so ω̇_L needs the leader's third derivative). Finite differences would
//! cost digits exactly where (10) divides by v_r².
//!
//! A derivative that a jet cannot know (the top order after [`Jet::derivative`]) is NaN,
//! so a computation that needs more orders than it was given shows up as NaN instead of a
//! silently wrong number. Arithmetic at order k reads only orders ≤ k of its inputs, so a
//! NaN at the top never leaks into lower orders.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// Highest derivative order carried.
pub const ORDER: usize = 3;

/// f(t) and its derivatives d^k f/dt^k for k = 1..=[`ORDER`] (derivatives, not Taylor
/// coefficients).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Jet(pub [f64; ORDER + 1]);

/// Binomial coefficients C(n, k) for n ≤ 3, used by the Leibniz rule.
const BINOM: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [1.0, 1.0, 0.0, 0.0],
    [1.0, 2.0, 1.0, 0.0],
    [1.0, 3.0, 3.0, 1.0],
];

impl Jet {
    /// A constant: all derivatives zero.
    pub const fn constant(c: f64) -> Self {
        Jet([c, 0.0, 0.0, 0.0])
    }

    /// The independent variable t at value `t` (dt/dt = 1).
    pub const fn variable(t: f64) -> Self {
        Jet([t, 1.0, 0.0, 0.0])
    }

    /// The affine function a + b·t evaluated at `t`.
    pub fn affine(a: f64, b: f64, t: f64) -> Self {
        Jet([a + b * t, b, 0.0, 0.0])
    }

    /// The value f(t).
    pub const fn value(&self) -> f64 {
        self.0[0]
    }

    /// The k-th derivative (k ≤ [`ORDER`]).
    pub const fn d(&self, k: usize) -> f64 {
        self.0[k]
    }

    /// The jet of df/dt; its top order is unknown and set to NaN.
    pub const fn derivative(&self) -> Self {
        Jet([self.0[1], self.0[2], self.0[3], f64::NAN])
    }

    /// The jet of F with F(t) = `value` and dF/dt = `rate` (the top order of `rate` is
    /// dropped, it is not needed).
    pub const fn antiderivative(value: f64, rate: Jet) -> Self {
        Jet([value, rate.0[0], rate.0[1], rate.0[2]])
    }

    /// The same jet with its value replaced (derivatives unchanged); used to move an
    /// angle by a multiple of 2π.
    pub const fn with_value(mut self, value: f64) -> Self {
        self.0[0] = value;
        self
    }

    /// φ∘f given φ(f₀), φ'(f₀), φ''(f₀), φ'''(f₀) (Faà di Bruno to order 3).
    pub fn compose(&self, phi: [f64; 4]) -> Self {
        let [_, f1, f2, f3] = self.0;
        Jet([
            phi[0],
            phi[1] * f1,
            phi[2] * f1 * f1 + phi[1] * f2,
            phi[3] * f1 * f1 * f1 + 3.0 * phi[2] * f1 * f2 + phi[1] * f3,
        ])
    }

    /// sin f.
    pub fn sin(&self) -> Self {
        let (s, c) = self.0[0].sin_cos();
        self.compose([s, c, -s, -c])
    }

    /// cos f.
    pub fn cos(&self) -> Self {
        let (s, c) = self.0[0].sin_cos();
        self.compose([c, -s, -c, s])
    }

    /// (sin f, cos f), sharing one evaluation of the value.
    pub fn sin_cos(&self) -> (Self, Self) {
        let (s, c) = self.0[0].sin_cos();
        (self.compose([s, c, -s, -c]), self.compose([c, -s, -c, s]))
    }

    /// √f; requires f > 0 for finite derivatives.
    pub fn sqrt(&self) -> Self {
        let a = self.0[0];
        let r = a.sqrt();
        self.compose([r, 0.5 / r, -0.25 / (a * r), 0.375 / (a * a * r)])
    }

    /// f².
    pub fn square(&self) -> Self {
        *self * *self
    }

    /// atan2(y, x) of two jets: the principal value in (−π, π] and the exact derivatives
    /// d/dt atan2 = (x·ẏ − y·ẋ)/(x² + y²).
    ///
    /// Because the rate uses the derivatives of x and y, the result is exact to the order
    /// of the inputs (order 3 inputs give order 3 output). Requires (x, y) ≠ (0, 0).
    pub fn atan2(y: Jet, x: Jet) -> Self {
        let rate = (x * y.derivative() - y * x.derivative()) / (x.square() + y.square());
        Jet::antiderivative(y.value().atan2(x.value()), rate)
    }

    /// True when every carried order is finite.
    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|c| c.is_finite())
    }
}

impl From<f64> for Jet {
    fn from(c: f64) -> Self {
        Jet::constant(c)
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet(std::array::from_fn(|k| self.0[k] + o.0[k]))
    }
}

impl Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        Jet(std::array::from_fn(|k| self.0[k] - o.0[k]))
    }
}

impl Neg for Jet {
    type Output = Jet;
    fn neg(self) -> Jet {
        Jet(self.0.map(|c| -c))
    }
}

impl Mul for Jet {
    type Output = Jet;
    /// Leibniz rule.
    fn mul(self, o: Jet) -> Jet {
        Jet(std::array::from_fn(|n| {
            (0..=n).map(|k| BINOM[n][k] * self.0[k] * o.0[n - k]).sum()
        }))
    }
}

impl Div for Jet {
    type Output = Jet;
    /// h = f/g from f = g·h solved order by order.
    fn div(self, g: Jet) -> Jet {
        let mut h = [0.0; ORDER + 1];
        for n in 0..=ORDER {
            let mut acc = self.0[n];
            for k in 1..=n {
                acc -= BINOM[n][k] * g.0[k] * h[n - k];
            }
            h[n] = acc / g.0[0];
        }
        Jet(h)
    }
}

impl Add<f64> for Jet {
    type Output = Jet;
    fn add(mut self, c: f64) -> Jet {
        self.0[0] += c;
        self
    }
}

impl Sub<f64> for Jet {
    type Output = Jet;
    fn sub(mut self, c: f64) -> Jet {
        self.0[0] -= c;
        self
    }
}

impl Mul<f64> for Jet {
    type Output = Jet;
    fn mul(self, c: f64) -> Jet {
        Jet(self.0.map(|x| x * c))
    }
}

impl Div<f64> for Jet {
    type Output = Jet;
    fn div(self, c: f64) -> Jet {
        Jet(self.0.map(|x| x / c))
    }
}

impl Add<Jet> for f64 {
    type Output = Jet;
    fn add(self, j: Jet) -> Jet {
        j + self
    }
}

impl Sub<Jet> for f64 {
    type Output = Jet;
    fn sub(self, j: Jet) -> Jet {
        -j + self
    }
}

impl Mul<Jet> for f64 {
    type Output = Jet;
    fn mul(self, j: Jet) -> Jet {
        j * self
    }
}

impl Div<Jet> for f64 {
    type Output = Jet;
    fn div(self, j: Jet) -> Jet {
        Jet::constant(self) / j
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: Jet, b: [f64; 4], tol: f64) {
        for k in 0..=ORDER {
            let scale = 1.0 + b[k].abs();
            assert!(
                (a.0[k] - b[k]).abs() <= tol * scale,
                "order {k}: got {}, want {} (jet {a:?})",
                a.0[k],
                b[k]
            );
        }
    }

    #[test]
    fn polynomial_products_match_their_derivatives() {
        // t³ at t = 2: 8, 12, 12, 6.
        let t = Jet::variable(2.0);
        close(t * t * t, [8.0, 12.0, 12.0, 6.0], 1e-15);
    }

    #[test]
    fn sine_of_scaled_time_matches_analytic_derivatives() {
        let (w, t) = (1.7, 0.4);
        let j = (Jet::variable(t) * w).sin();
        let (s, c) = (w * t).sin_cos();
        close(j, [s, w * c, -w * w * s, -w * w * w * c], 1e-14);
    }

    #[test]
    fn cosine_of_a_square_matches_the_chain_rule() {
        // cos(t²): −2t sin, −2 sin − 4t² cos, −12t cos + 8t³ sin.
        let t0 = 0.9;
        let t = Jet::variable(t0);
        let j = t.square().cos();
        let (s, c) = (t0 * t0).sin_cos();
        close(
            j,
            [
                c,
                -2.0 * t0 * s,
                -2.0 * s - 4.0 * t0 * t0 * c,
                -12.0 * t0 * c + 8.0 * t0.powi(3) * s,
            ],
            1e-14,
        );
    }

    #[test]
    fn square_root_matches_power_rule() {
        // √(1 + t²) at t = 0.5.
        let t0: f64 = 0.5;
        let u = 1.0 + t0 * t0;
        let j = (1.0 + Jet::variable(t0).square()).sqrt();
        let d1 = t0 / u.sqrt();
        let d2 = 1.0 / u.powf(1.5);
        let d3 = -3.0 * t0 / u.powf(2.5);
        close(j, [u.sqrt(), d1, d2, d3], 1e-14);
    }

    #[test]
    fn quotient_matches_analytic_derivatives() {
        // 1/(1 + t) at t = 1: 1/2, −1/4, 2/8, −6/16.
        let j = 1.0 / (Jet::variable(1.0) + 1.0);
        close(j, [0.5, -0.25, 0.25, -0.375], 1e-15);
    }

    #[test]
    fn atan2_of_a_rotating_vector_is_the_angle_with_its_rate() {
        // (cos ωt, sin ωt): angle ωt, rate ω, higher orders zero.
        let (w, t0) = (0.8, 1.1);
        let a = Jet::variable(t0) * w;
        let j = Jet::atan2(a.sin(), a.cos());
        close(j, [w * t0, w, 0.0, 0.0], 1e-14);
    }

    #[test]
    fn atan2_is_invariant_to_scaling_by_a_positive_jet() {
        let t = Jet::variable(0.3);
        let (x, y) = (t.cos() + 2.0, t.sin() * 3.0);
        let s = t.square() + 1.5;
        close(Jet::atan2(y * s, x * s), Jet::atan2(y, x).0, 1e-13);
    }

    #[test]
    fn derivative_marks_the_unknown_top_order_as_nan() {
        let d = Jet::variable(2.0).square().derivative();
        assert_eq!(&d.0[..3], &[4.0, 2.0, 0.0]);
        assert!(d.0[3].is_nan());
        // The NaN stays at the top order through arithmetic.
        let p = d * d.sin() / (d + 3.0);
        assert!(p.0[..3].iter().all(|c| c.is_finite()));
    }

    proptest! {
        #[test]
        fn division_undoes_multiplication(
            a in prop::array::uniform4(-5.0f64..5.0),
            b0 in 0.5f64..5.0,
            b in prop::array::uniform3(-5.0f64..5.0),
        ) {
            let f = Jet(a);
            let g = Jet([b0, b[0], b[1], b[2]]);
            close((f * g) / g, a, 1e-10);
        }

        #[test]
        fn sine_and_cosine_satisfy_the_pythagorean_identity(
            a in prop::array::uniform4(-5.0f64..5.0),
        ) {
            let (s, c) = Jet(a).sin_cos();
            close(s * s + c * c, [1.0, 0.0, 0.0, 0.0], 1e-10);
        }
    }
}
