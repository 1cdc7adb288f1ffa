//! Saturation functions φ_r(kx) of class S_{r,k} (4).

use serde::{Deserialize, Serialize};

/// A saturation function of class S (4): odd, sign-preserving, bounded by its range r.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Saturation {
    /// φ_r(kx) = r·tanh(kx) (5).
    #[default]
    Tanh,
    /// φ_r(kx) = r·(2/π)·atan(kx).
    Atan,
    /// φ_r(kx) = r·kx / (1 + |kx|).
    Rational,
}

impl Saturation {
    /// φ_r(kx) (4): range `r`, gain `k`, argument `x`.
    pub fn phi(self, r: f64, k: f64, x: f64) -> f64 {
        let u = k * x;
        match self {
            Saturation::Tanh => r * u.tanh(),
            Saturation::Atan => r * std::f64::consts::FRAC_2_PI * u.atan(),
            Saturation::Rational => r * u / (1.0 + u.abs()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_saturation_is_of_class_s() {
        for s in [Saturation::Tanh, Saturation::Atan, Saturation::Rational] {
            assert_eq!(s.phi(0.4, 1.0, 0.0), 0.0);
            for &x in &[-1e6, -3.0, -1e-9, 1e-9, 0.5, 7.0, 1e6] {
                let y = s.phi(0.4, 2.0, x);
                assert!(x * y > 0.0, "{s:?} sign at {x}");
                assert!(y.abs() <= 0.4, "{s:?} bound at {x}");
                assert_eq!(y, -s.phi(0.4, 2.0, -x), "{s:?} odd at {x}");
            }
        }
    }
}
