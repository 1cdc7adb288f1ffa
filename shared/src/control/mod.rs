//! The saturated formation-control law (24)-(26).

pub mod law;
pub mod lyapunov;
pub mod pairwise;
pub mod saturation;

use serde::{Deserialize, Serialize};

pub use law::{command, commands, commands_over, commands_over_into, FleetErrors};
pub use saturation::Saturation;
/// Range k_χ,i(t) of the saturation in (24a).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum KChi {
    /// A constant range, m/s.
    Constant(f64),
    /// k_χ(t) = v_max − v_r(t) − margin, the paper's choice (with margin 0): the largest range
    /// (27c) allows.
    VmaxMinusVr {
        /// Subtracted from v_max − v_r(t), m/s (≥ 0).
        #[serde(default)]
        margin: f64,
    },
}

impl KChi {
    /// k_χ at a reference speed `v_r` for a robot with speed limit `v_max`.
    pub fn at(&self, v_r: f64, v_max: f64) -> f64 {
        match *self {
            KChi::Constant(k) => k,
            KChi::VmaxMinusVr { margin } => v_max - v_r - margin,
        }
    }
}

/// Design parameters of (24)-(26), identical for every agent (27b).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// c_χ of (24a), 1/m (> 0).
    pub c_chi: f64,
    /// c_θ of (24b), 1/rad (> 0).
    pub c_theta: f64,
    /// c_γ of (24b), 1/m (> 0).
    pub c_gamma: f64,
    /// k of (26), the normaliser's floor, m (> 0).
    pub k: f64,
    /// Coupling l = l_ij of (25)-(27b) (> 0).
    pub l: f64,
    /// Range k_χ(t) of (24a), m/s.
    pub k_chi: KChi,
    /// Range k_θ of (24b), rad/s (> 0).
    pub k_theta: f64,
    /// The saturation function φ of class S (4); default r·tanh(kx) (5).
    #[serde(default)]
    pub saturation: Saturation,
}

impl Gains {
    /// The gains of the paper's experiment (Section V): c_χ = c_γ = k = 10, c_θ = 1,
    /// k_χ = v_max − v_r(t), k_θ = 0.4, l = 2, φ = r·tanh.
    pub fn paper() -> Self {
        Self {
            c_chi: 10.0,
            c_theta: 1.0,
            c_gamma: 10.0,
            k: 10.0,
            l: 2.0,
            k_chi: KChi::VmaxMinusVr { margin: 0.0 },
            k_theta: 0.4,
            saturation: Saturation::Tanh,
        }
    }
}
