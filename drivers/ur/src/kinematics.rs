//! UR kinematics from standard DH parameters: forward kinematics (and, in time, the analytic
//! inverse with all eight solutions).
//!
//! Frames: the robot base frame as UR defines it (z up, the base joint's axis), the flange at
//! the end of the chain; poses are `Isometry3<f64>` in metres.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::arm::Joints;

/// Standard DH parameters of a six-joint UR arm (`a`, `d` in metres, `alpha` in radians),
/// the convention of UR's own kinematics page: `T_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DhParams {
    /// Link lengths a_i, metres.
    pub a_m: [f64; 6],
    /// Link offsets d_i, metres.
    pub d_m: [f64; 6],
    /// Link twists α_i, radians.
    pub alpha_rad: [f64; 6],
}

const HALF_PI: f64 = std::f64::consts::FRAC_PI_2;

impl DhParams {
    /// UR5 (CB3).
    pub const UR5: Self = Self::ur(
        [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0],
        [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823],
    );
    /// UR5e.
    pub const UR5E: Self = Self::ur(
        [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0],
        [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996],
    );
    /// UR3 (CB3).
    pub const UR3: Self = Self::ur(
        [0.0, -0.24365, -0.21325, 0.0, 0.0, 0.0],
        [0.1519, 0.0, 0.0, 0.11235, 0.08535, 0.0819],
    );
    /// UR3e.
    pub const UR3E: Self = Self::ur(
        [0.0, -0.24355, -0.2132, 0.0, 0.0, 0.0],
        [0.15185, 0.0, 0.0, 0.13105, 0.08535, 0.0921],
    );
    /// UR10 (CB3).
    pub const UR10: Self = Self::ur(
        [0.0, -0.612, -0.5723, 0.0, 0.0, 0.0],
        [0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922],
    );
    /// UR10e.
    pub const UR10E: Self = Self::ur(
        [0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0],
        [0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655],
    );
    /// UR16e.
    pub const UR16E: Self = Self::ur(
        [0.0, -0.4784, -0.36, 0.0, 0.0, 0.0],
        [0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655],
    );

    const fn ur(a_m: [f64; 6], d_m: [f64; 6]) -> Self {
        Self {
            a_m,
            d_m,
            alpha_rad: [HALF_PI, 0.0, 0.0, HALF_PI, -HALF_PI, 0.0],
        }
    }

    /// The parameters of a named model (`ur3`, `ur3e`, `ur5`, `ur5e`, `ur10`, `ur10e`, `ur16e`).
    pub fn by_name(model: &str) -> Option<Self> {
        Some(match model.to_ascii_lowercase().as_str() {
            "ur3" => Self::UR3,
            "ur3e" => Self::UR3E,
            "ur5" => Self::UR5,
            "ur5e" => Self::UR5E,
            "ur10" => Self::UR10,
            "ur10e" => Self::UR10E,
            "ur16e" => Self::UR16E,
            _ => return None,
        })
    }
}

/// The transform of one DH link: `Rz(θ) Tz(d) Tx(a) Rx(α)`.
pub fn dh_link(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    let translation = rz * Vector3::new(a, 0.0, d);
    Isometry3::from_parts(Translation3::from(translation), rz * rx)
}

/// Forward kinematics: the flange pose in the base frame for joint angles `q`.
pub fn forward(dh: &DhParams, q: &Joints) -> Isometry3<f64> {
    (0..6).fold(Isometry3::identity(), |acc, i| {
        acc * dh_link(q[i], dh.d_m[i], dh.a_m[i], dh.alpha_rad[i])
    })
}
