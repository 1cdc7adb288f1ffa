//! The serde shape of a scenario file, before range checks.
//!
//! Every struct denies unknown fields so a misspelt key is an error rather than a silently
//! ignored setting.

use std::fmt;

use serde::de::{self, Deserializer, Visitor};
use serde::Deserialize;

use super::compat::OffsetSpec;
use crate::control::{Gains, KChi, Saturation};
use crate::reference::ReferenceSpec;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FileSpec {
    pub name: Option<String>,
    pub description: Option<String>,
    pub h: f64,
    pub duration: f64,
    pub limits: LimitsSpec,
    pub gains: GainsSpec,
    pub formation: Option<FormationSpec>,
    #[serde(default)]
    pub agents: Vec<AgentSpec>,
    #[serde(default)]
    pub disturbances: Vec<DisturbanceSpec>,
    #[serde(default)]
    pub membership: Vec<MembershipSpec>,
    pub safety: Option<SafetyFileSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct MembershipSpec {
    pub t: f64,
    pub agent: u64,
    pub event: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SafetyFileSpec {
    pub radius: Option<f64>,
    pub arena: Option<ArenaSpec>,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct ArenaSpec {
    pub x: [f64; 2],
    pub y: [f64; 2],
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct LimitsSpec {
    pub v_max: f64,
    pub w_max: f64,
}

/// The `[gains]` table: the design parameters of (24)-(26) as written in a scenario file.
///
/// Positivity (27a,b) is not checked on reading: [`crate::validate::check`] reports it, so
/// a user can still run a deliberately broken design with an explicit override.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsSpec {
    /// c_χ of (24a), 1/m.
    pub c_chi: f64,
    /// c_θ of (24b), 1/rad.
    pub c_theta: f64,
    /// c_γ of (24b), 1/m.
    pub c_gamma: f64,
    /// k of (26), m.
    pub k: f64,
    /// Coupling gain l of (25)-(27b), dimensionless.
    pub l: f64,
    /// k_θ of (24b), rad/s.
    pub k_theta: f64,
    /// k_χ of (24a): a number (constant, m/s) or `"vmax_minus_vr"`.
    pub k_chi: KChiSpec,
    /// With `k_chi = "vmax_minus_vr"`: k_χ(t) = v_max − v_r(t) − margin, m/s, ≥ 0; default 0.
    pub k_chi_margin: Option<f64>,
    /// `"tanh"` (default, (5)), `"atan"` or `"rational"`.
    #[serde(default)]
    pub saturation: Saturation,
}

/// How `k_chi` is written: `k_chi = 0.05` or `k_chi = "vmax_minus_vr"`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KChiSpec {
    /// A constant range, m/s.
    Constant(f64),
    /// The paper's k_χ(t) = v_max − v_r(t) (Section V).
    VmaxMinusVr,
}

impl GainsSpec {
    /// The control module's gains.
    pub fn to_gains(&self) -> Gains {
        let k_chi = match self.k_chi {
            KChiSpec::Constant(c) => KChi::Constant(c),
            KChiSpec::VmaxMinusVr => KChi::VmaxMinusVr {
                margin: self.k_chi_margin.unwrap_or(0.0),
            },
        };
        Gains {
            c_chi: self.c_chi,
            c_theta: self.c_theta,
            c_gamma: self.c_gamma,
            k: self.k,
            l: self.l,
            k_chi,
            k_theta: self.k_theta,
            saturation: self.saturation,
        }
    }
}

impl<'de> Deserialize<'de> for KChiSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = KChiSpec;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number (m/s) or the string \"vmax_minus_vr\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<KChiSpec, E> {
                Ok(KChiSpec::Constant(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<KChiSpec, E> {
                Ok(KChiSpec::Constant(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<KChiSpec, E> {
                Ok(KChiSpec::Constant(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<KChiSpec, E> {
                match v {
                    "vmax_minus_vr" => Ok(KChiSpec::VmaxMinusVr),
                    other => Err(E::invalid_value(de::Unexpected::Str(other), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct FormationSpec {
    pub leader: ReferenceSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct AgentSpec {
    pub id: u64,
    pub reference: Option<ReferenceSpec>,
    pub offset: Option<OffsetSpec>,
    pub initial: Option<PoseSpec>,
    pub radius: Option<f64>,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct PoseSpec {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct BySpec {
    pub dx: f64,
    pub dy: f64,
    #[serde(default)]
    pub dtheta: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct DisturbanceSpec {
    pub t: f64,
    pub agent: u64,
    pub by: Option<BySpec>,
    pub to: Option<PoseSpec>,
}
