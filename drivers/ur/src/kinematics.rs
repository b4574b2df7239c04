//! UR kinematics from standard DH parameters: forward kinematics, the closed-form inverse with
//! all eight solutions, joint limits, and the UR pose-vector conversions.
//!
//! Frames: the robot base frame as UR defines it (z up, the base joint's axis), the flange at
//! the end of the chain; poses are `Isometry3<f64>` in metres. A TCP offset is the TCP pose in
//! the flange frame, `flange_from_tcp` (what URScript's `set_tcp` and [`Arm::set_tcp`] take), so
//! `base_from_tcp = base_from_flange * flange_from_tcp`.
//!
//! The inverse follows the usual geometric decomposition of the UR family (three parallel
//! joints between two offset wrist joints): the shoulder angle θ1 from the wrist centre (two
//! branches), the wrist angle θ5 from the flange's z axis (two branches), θ6 from the flange's x
//! and y axes, then a planar two-link problem for θ2, θ3 (two elbow branches) and θ4. This is
//! plain maths: no clocks, channels or sockets.
//!
//! [`Arm::set_tcp`]: crate::arm::Arm::set_tcp

use std::f64::consts::{PI, TAU};
use std::fmt;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::arm::{Joints, PoseVector};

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

    /// Every built-in model with its name, in the order of [`DhParams::by_name`].
    pub const ALL: [(&'static str, Self); 7] = [
        ("ur3", Self::UR3),
        ("ur3e", Self::UR3E),
        ("ur5", Self::UR5),
        ("ur5e", Self::UR5E),
        ("ur10", Self::UR10),
        ("ur10e", Self::UR10E),
        ("ur16e", Self::UR16E),
    ];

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

    /// Checks that these parameters have the structure the closed-form inverse needs: the
    /// twists `[π/2, 0, 0, π/2, -π/2, 0]`, `a1 = a4 = a5 = a6 = 0`, `d2 = d3 = 0`, and non-zero
    /// `a2`, `a3`. Calibrated parameters (small deviations) do not fit this structure and need
    /// a numeric solver instead.
    pub fn check_ur_structure(&self) -> Result<(), IkError> {
        let expected_alpha = [HALF_PI, 0.0, 0.0, HALF_PI, -HALF_PI, 0.0];
        let finite = self
            .a_m
            .iter()
            .chain(&self.d_m)
            .chain(&self.alpha_rad)
            .all(|v| v.is_finite());
        let alpha_ok = self
            .alpha_rad
            .iter()
            .zip(expected_alpha)
            .all(|(a, e)| (a - e).abs() < 1e-12);
        let zeros_ok = [
            self.a_m[0],
            self.a_m[3],
            self.a_m[4],
            self.a_m[5],
            self.d_m[1],
            self.d_m[2],
        ]
        .iter()
        .all(|v| *v == 0.0);
        let links_ok = self.a_m[1].abs() > 1e-6 && self.a_m[2].abs() > 1e-6;
        if finite && alpha_ok && zeros_ok && links_ok {
            Ok(())
        } else {
            Err(IkError::NotUrStructure { dh: Box::new(*self) })
        }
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

/// Below this `|sin θ5|` a pose is a wrist singularity (joints 4 and 6 aligned).
pub const WRIST_SINGULARITY_SIN: f64 = 1e-6;

/// Below this distance (metres) of the wrist centre from the plane of the shoulder axis and
/// the base axis, a pose is a shoulder singularity (the two shoulder branches meet).
pub const SHOULDER_SINGULARITY_M: f64 = 1e-6;

/// Errors of the kinematics. Each pose-related variant carries the pose asked for, as a UR pose
/// vector of the flange (or TCP, for the `_tcp` functions) in the base frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IkError {
    /// No joint angles reach the pose.
    #[error("pose {} is out of reach: {reason}", PoseDisplay(pose))]
    OutOfReach {
        /// The pose asked for.
        pose: PoseVector,
        /// Which part of the chain cannot reach it, with the numbers.
        reason: String,
    },
    /// Joints 4 and 6 are aligned (`|sin θ5| ≈ 0`): θ4 and θ6 are not determined separately.
    #[error(
        "pose {} is a wrist singularity (|sin θ5| = {sin_theta5:.3e})",
        PoseDisplay(pose)
    )]
    WristSingularity {
        /// The pose asked for.
        pose: PoseVector,
        /// `|sin θ5|` of the pose.
        sin_theta5: f64,
    },
    /// The wrist centre lies on the shoulder's singular surface: the two shoulder branches meet.
    #[error(
        "pose {} is a shoulder singularity (wrist centre {distance_m:.3e} m from the singular surface)",
        PoseDisplay(pose)
    )]
    ShoulderSingularity {
        /// The pose asked for.
        pose: PoseVector,
        /// Distance of the wrist centre from the singular surface, metres.
        distance_m: f64,
    },
    /// Solutions exist but none has all joints within the limits.
    #[error(
        "pose {}: none of the {solutions} solutions is within the joint limits",
        PoseDisplay(pose)
    )]
    OutsideJointLimits {
        /// The pose asked for.
        pose: PoseVector,
        /// How many solutions there were before the limits.
        solutions: usize,
    },
    /// A pose or joint vector had a NaN or infinite entry.
    #[error("{what} is not finite: {values:?}")]
    NonFinite {
        /// Which input ("pose", "current joints").
        what: &'static str,
        /// Its entries.
        values: [f64; 6],
    },
    /// Joint limits that are not `finite lower < upper`.
    #[error(
        "joint limits of joint {joint}: lower {lower_rad} rad must be finite and below upper {upper_rad} rad"
    )]
    InvalidLimits {
        /// Joint index, 0 (base) to 5 (wrist 3).
        joint: usize,
        /// The lower limit given.
        lower_rad: f64,
        /// The upper limit given.
        upper_rad: f64,
    },
    /// DH parameters without the UR structure the closed form needs.
    #[error("DH parameters do not have the UR structure the closed-form inverse needs: {dh:?}")]
    NotUrStructure {
        /// The parameters given (boxed: the error stays small).
        dh: Box<DhParams>,
    },
}

/// Formats a pose vector with millimetre-level precision for error messages.
struct PoseDisplay<'a>(&'a PoseVector);

impl fmt::Display for PoseDisplay<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let p = self.0;
        write!(
            f,
            "[x {:.4} m, y {:.4} m, z {:.4} m, rx {:.4}, ry {:.4}, rz {:.4} rad]",
            p[0], p[1], p[2], p[3], p[4], p[5]
        )
    }
}

/// Joint limits, radians, inclusive. The default is UR's ±2π on every joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lower limits, radians, base to wrist 3.
    pub lower_rad: Joints,
    /// Upper limits, radians, base to wrist 3.
    pub upper_rad: Joints,
}

impl Default for JointLimits {
    fn default() -> Self {
        Self {
            lower_rad: [-TAU; 6],
            upper_rad: [TAU; 6],
        }
    }
}

impl JointLimits {
    /// Limits from lower and upper bounds, checked by [`JointLimits::validate`].
    pub fn new(lower_rad: Joints, upper_rad: Joints) -> Result<Self, IkError> {
        let limits = Self { lower_rad, upper_rad };
        limits.validate()?;
        Ok(limits)
    }

    /// Every joint whose limits are not `finite lower < upper`, one error each.
    pub fn problems(&self) -> Vec<IkError> {
        (0..6)
            .filter(|&j| {
                let (lo, hi) = (self.lower_rad[j], self.upper_rad[j]);
                !(lo.is_finite() && hi.is_finite() && lo < hi)
            })
            .map(|joint| IkError::InvalidLimits {
                joint,
                lower_rad: self.lower_rad[joint],
                upper_rad: self.upper_rad[joint],
            })
            .collect()
    }

    /// The first problem [`JointLimits::problems`] finds, if any.
    pub fn validate(&self) -> Result<(), IkError> {
        match self.problems().into_iter().next() {
            Some(problem) => Err(problem),
            None => Ok(()),
        }
    }

    /// True when every joint is within its limits (inclusive).
    pub fn contains(&self, q: &Joints) -> bool {
        (0..6).all(|j| q[j] >= self.lower_rad[j] && q[j] <= self.upper_rad[j])
    }

    /// The 2π-equivalent of `angle` within joint `joint`'s limits that is nearest to
    /// `reference`, or `None` when no equivalent lies within them.
    pub fn nearest_equivalent(&self, joint: usize, angle: f64, reference: f64) -> Option<f64> {
        let (lo, hi) = (self.lower_rad[joint], self.upper_rad[joint]);
        let k_min = ((lo - angle) / TAU).ceil();
        let k_max = ((hi - angle) / TAU).floor();
        if k_min > k_max {
            return None;
        }
        let k = ((reference - angle) / TAU).round().clamp(k_min, k_max);
        // Rounding at the limits can land a hair outside: clamp the result as well.
        Some((angle + k * TAU).clamp(lo, hi))
    }

    /// Each joint of `q` replaced by its 2π-equivalent within the limits nearest to
    /// `reference`; `None` when some joint has no equivalent within its limits.
    pub fn wrap_nearest(&self, q: &Joints, reference: &Joints) -> Option<Joints> {
        let mut out = [0.0; 6];
        for j in 0..6 {
            out[j] = self.nearest_equivalent(j, q[j], reference[j])?;
        }
        Some(out)
    }
}

/// One raw solution of the inverse, joint angles in `(-π, π]`, and which branch it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint angles, radians, each in `(-π, π]`.
    pub q: Joints,
    /// Branch index 0-7: bit 2 the shoulder branch, bit 1 the wrist branch (sign of sin θ5),
    /// bit 0 the elbow branch (sign of sin θ3).
    pub branch: u8,
}

/// All solutions of the inverse for the flange pose `base_from_flange`: up to eight, raw
/// (angles in `(-π, π]`, no joint limits applied), in branch order. Fewer than eight when some
/// branches cannot reach the pose (the elbow cannot stretch that far for that shoulder and
/// wrist choice).
///
/// Errors: [`IkError::OutOfReach`] when no branch reaches it, [`IkError::WristSingularity`] and
/// [`IkError::ShoulderSingularity`] at the singularities (within [`WRIST_SINGULARITY_SIN`] and
/// [`SHOULDER_SINGULARITY_M`]), [`IkError::NonFinite`] for NaN input,
/// [`IkError::NotUrStructure`] for DH parameters outside the UR family's structure.
///
/// ```
/// use pickcell_ur::kinematics::{forward, inverse_all, DhParams};
/// let q = [0.3, -1.2, 1.4, -1.7, -1.5, 0.2];
/// let base_from_flange = forward(&DhParams::UR5E, &q);
/// let solutions = inverse_all(&DhParams::UR5E, &base_from_flange).unwrap();
/// assert_eq!(solutions.len(), 8);
/// assert!(solutions.iter().any(|s| s.q.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-9)));
/// ```
pub fn inverse_all(dh: &DhParams, base_from_flange: &Isometry3<f64>) -> Result<Vec<IkSolution>, IkError> {
    dh.check_ur_structure()?;
    // The pose vector is only for error messages: computed when one is returned.
    let pose = || isometry_to_pose_vector(base_from_flange);
    let finite = base_from_flange.translation.vector.iter().all(|v| v.is_finite())
        && base_from_flange.rotation.coords.iter().all(|v| v.is_finite());
    if !finite {
        return Err(IkError::NonFinite {
            what: "pose",
            values: pose(),
        });
    }
    let (a2, a3) = (dh.a_m[1], dh.a_m[2]);
    let (d1, d4, d5, d6) = (dh.d_m[0], dh.d_m[3], dh.d_m[4], dh.d_m[5]);

    let rotation = base_from_flange.rotation.to_rotation_matrix();
    let r = rotation.matrix();
    let x6 = r.column(0).into_owned();
    let y6 = r.column(1).into_owned();
    let z6 = r.column(2).into_owned();
    let p06 = base_from_flange.translation.vector;

    // Shoulder: the wrist centre (frame 5's origin) sits d4 off the arm's plane, along joint 2's
    // axis, whose direction in the base frame is (sin θ1, -cos θ1, 0).
    let p05 = p06 - d6 * z6;
    let radius = p05.x.hypot(p05.y);
    let in_plane_sq = radius * radius - d4 * d4;
    if in_plane_sq < 0.0 {
        return Err(IkError::OutOfReach {
            pose: pose(),
            reason: format!(
                "wrist centre {radius:.4} m from the base axis, closer than the shoulder offset {:.4} m",
                d4.abs()
            ),
        });
    }
    let in_plane = in_plane_sq.sqrt();
    if in_plane < SHOULDER_SINGULARITY_M {
        return Err(IkError::ShoulderSingularity {
            pose: pose(),
            distance_m: in_plane,
        });
    }
    let psi = p05.y.atan2(p05.x);
    let phi = (d4 / radius).clamp(-1.0, 1.0).acos();
    let shoulder = [psi + phi + HALF_PI, psi - phi + HALF_PI];

    let mut solutions = Vec::with_capacity(8);
    let mut elbow_reason = String::new();
    for (si, &t1_raw) in shoulder.iter().enumerate() {
        let t1 = wrap_pi(t1_raw);
        let (s1, c1) = t1.sin_cos();
        let axis2 = Vector3::new(s1, -c1, 0.0);
        // cos θ5 is joint 2's axis seen along the flange's z axis.
        let c5 = axis2.dot(&z6).clamp(-1.0, 1.0);
        let t5_abs = c5.acos();
        let s5_abs = t5_abs.sin();
        if s5_abs < WRIST_SINGULARITY_SIN {
            return Err(IkError::WristSingularity {
                pose: pose(),
                sin_theta5: s5_abs,
            });
        }
        for (wi, t5) in [t5_abs, -t5_abs].into_iter().enumerate() {
            let s5 = t5.sin();
            // Joint 2's axis along the flange's x and y axes is (s5 c6, -s5 s6).
            let t6 = wrap_pi((-axis2.dot(&y6) / s5).atan2(axis2.dot(&x6) / s5));
            let base_from_1 = dh_link(t1, d1, 0.0, dh.alpha_rad[0]);
            let from4_to_6 = dh_link(t5, d5, 0.0, dh.alpha_rad[4]) * dh_link(t6, d6, 0.0, dh.alpha_rad[5]);
            let one_from_4 = base_from_1.inverse() * base_from_flange * from4_to_6.inverse();
            let p14 = one_from_4.translation.vector;
            let m14 = one_from_4.rotation.to_rotation_matrix();
            let t234 = m14[(1, 0)].atan2(m14[(0, 0)]);
            let reach_sq = p14.x * p14.x + p14.y * p14.y;
            let mut c3 = (reach_sq - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
            if c3.abs() > 1.0 {
                if c3.abs() > 1.0 + 1e-10 {
                    if elbow_reason.is_empty() {
                        elbow_reason = format!(
                            "elbow would need to span {:.4} m, links reach {:.4} to {:.4} m",
                            reach_sq.sqrt(),
                            (a2.abs() - a3.abs()).abs(),
                            a2.abs() + a3.abs()
                        );
                    }
                    continue;
                }
                c3 = c3.signum();
            }
            let t3_abs = c3.acos();
            for (ei, t3) in [t3_abs, -t3_abs].into_iter().enumerate() {
                let (s3, c3) = t3.sin_cos();
                let t2 = wrap_pi(p14.y.atan2(p14.x) - (a3 * s3).atan2(a2 + a3 * c3));
                let t4 = wrap_pi(t234 - t2 - t3);
                solutions.push(IkSolution {
                    q: [t1, t2, wrap_pi(t3), t4, wrap_pi(t5), t6],
                    branch: ((si as u8) << 2) | ((wi as u8) << 1) | ei as u8,
                });
            }
        }
    }
    if solutions.is_empty() {
        return Err(IkError::OutOfReach {
            pose: pose(),
            reason: elbow_reason,
        });
    }
    Ok(solutions)
}

/// Wraps an angle into `(-π, π]`.
fn wrap_pi(angle: f64) -> f64 {
    let wrapped = (angle + PI).rem_euclid(TAU) - PI;
    if wrapped <= -PI { wrapped + TAU } else { wrapped }
}

/// Sum of squared joint differences, rad²: the distance [`UrKinematics::inverse`] minimises.
pub fn joint_distance_sq(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// A UR arm's kinematic model: DH parameters, joint limits and a TCP offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrKinematics {
    dh: DhParams,
    limits: JointLimits,
    flange_from_tcp: Isometry3<f64>,
}

impl UrKinematics {
    /// A model with the default limits (±2π) and no TCP offset. Errors when the parameters do
    /// not have the UR structure ([`DhParams::check_ur_structure`]).
    pub fn new(dh: DhParams) -> Result<Self, IkError> {
        Self::with_limits(dh, JointLimits::default())
    }

    /// A model with the given joint limits and no TCP offset.
    pub fn with_limits(dh: DhParams, limits: JointLimits) -> Result<Self, IkError> {
        dh.check_ur_structure()?;
        limits.validate()?;
        Ok(Self {
            dh,
            limits,
            flange_from_tcp: Isometry3::identity(),
        })
    }

    /// The same model with a TCP offset: the TCP pose in the flange frame.
    pub fn with_tcp(mut self, flange_from_tcp: Isometry3<f64>) -> Self {
        self.flange_from_tcp = flange_from_tcp;
        self
    }

    /// The DH parameters.
    pub fn dh(&self) -> &DhParams {
        &self.dh
    }

    /// The joint limits.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The TCP pose in the flange frame.
    pub fn flange_from_tcp(&self) -> &Isometry3<f64> {
        &self.flange_from_tcp
    }

    /// The flange pose in the base frame.
    pub fn forward(&self, q: &Joints) -> Isometry3<f64> {
        forward(&self.dh, q)
    }

    /// The TCP pose in the base frame: `forward(q) * flange_from_tcp`.
    pub fn forward_tcp(&self, q: &Joints) -> Isometry3<f64> {
        forward(&self.dh, q) * self.flange_from_tcp
    }

    /// All solutions for a flange pose, each joint wrapped to its 2π-equivalent within the
    /// limits nearest to zero; solutions with a joint that has no equivalent within the limits
    /// are left out. Up to eight, in branch order. Errors as [`inverse_all`], plus
    /// [`IkError::OutsideJointLimits`] when the limits leave none.
    pub fn solutions(&self, base_from_flange: &Isometry3<f64>) -> Result<Vec<Joints>, IkError> {
        let raw = inverse_all(&self.dh, base_from_flange)?;
        let count = raw.len();
        let wrapped: Vec<Joints> = raw
            .iter()
            .filter_map(|s| self.limits.wrap_nearest(&s.q, &[0.0; 6]))
            .collect();
        if wrapped.is_empty() {
            return Err(IkError::OutsideJointLimits {
                pose: isometry_to_pose_vector(base_from_flange),
                solutions: count,
            });
        }
        Ok(wrapped)
    }

    /// The solution for a flange pose nearest to `current_q` (least sum of squared joint
    /// differences, [`joint_distance_sq`]) among all solutions and all their 2π-equivalents
    /// within the joint limits.
    ///
    /// ```
    /// use pickcell_ur::kinematics::{DhParams, UrKinematics};
    /// let kin = UrKinematics::new(DhParams::UR5E).unwrap();
    /// let q = [0.3, -1.2, 1.4, -1.7, -1.5, 0.2];
    /// let near = [0.35, -1.25, 1.3, -1.6, -1.4, 0.1];
    /// let solved = kin.inverse(&kin.forward(&q), &near).unwrap();
    /// assert!(solved.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-9));
    /// ```
    pub fn inverse(&self, base_from_flange: &Isometry3<f64>, current_q: &Joints) -> Result<Joints, IkError> {
        if current_q.iter().any(|v| !v.is_finite()) {
            return Err(IkError::NonFinite {
                what: "current joints",
                values: *current_q,
            });
        }
        let raw = inverse_all(&self.dh, base_from_flange)?;
        raw.iter()
            .filter_map(|s| self.limits.wrap_nearest(&s.q, current_q))
            .map(|q| (joint_distance_sq(&q, current_q), q))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, q)| q)
            .ok_or_else(|| IkError::OutsideJointLimits {
                pose: isometry_to_pose_vector(base_from_flange),
                solutions: raw.len(),
            })
    }

    /// The flange pose for a TCP pose: `base_from_tcp * flange_from_tcp⁻¹`.
    pub fn flange_for_tcp(&self, base_from_tcp: &Isometry3<f64>) -> Isometry3<f64> {
        base_from_tcp * self.flange_from_tcp.inverse()
    }

    /// [`UrKinematics::solutions`] for a TCP pose in the base frame. Errors carry the flange pose.
    pub fn solutions_tcp(&self, base_from_tcp: &Isometry3<f64>) -> Result<Vec<Joints>, IkError> {
        self.solutions(&self.flange_for_tcp(base_from_tcp))
    }

    /// [`UrKinematics::inverse`] for a TCP pose in the base frame. Errors carry the flange pose.
    pub fn inverse_tcp(&self, base_from_tcp: &Isometry3<f64>, current_q: &Joints) -> Result<Joints, IkError> {
        self.inverse(&self.flange_for_tcp(base_from_tcp), current_q)
    }
}

/// A UR pose vector `[x, y, z, rx, ry, rz]` (metres, rotation vector in radians) as an
/// isometry. Any rotation vector is accepted: one longer than π describes the same rotation
/// as the shorter one about the opposite axis. A zero vector is the identity rotation.
pub fn pose_vector_to_isometry(pose: &PoseVector) -> Isometry3<f64> {
    let rotvec = Vector3::new(pose[3], pose[4], pose[5]);
    let angle = rotvec.norm();
    let half = 0.5 * angle;
    // sin(θ/2)/θ, with its series near zero so tiny rotations stay exact.
    let sinc_half = if angle < 1e-6 {
        0.5 - angle * angle / 48.0
    } else {
        half.sin() / angle
    };
    let imag = rotvec * sinc_half;
    let rotation = UnitQuaternion::new_normalize(Quaternion::new(half.cos(), imag.x, imag.y, imag.z));
    Isometry3::from_parts(Translation3::new(pose[0], pose[1], pose[2]), rotation)
}

/// An isometry as a UR pose vector: the rotation vector has length in `[0, π]`; at exactly π
/// either of the two opposite vectors is returned. NaN entries pass through as NaN.
pub fn isometry_to_pose_vector(pose: &Isometry3<f64>) -> PoseVector {
    let q = pose.rotation.quaternion();
    // Take the hemisphere with w >= 0 so the angle is in [0, π].
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let sin_half = v.norm();
    let angle = 2.0 * sin_half.atan2(w);
    // θ / sin(θ/2), with its series near zero.
    let scale = if sin_half < 1e-9 {
        2.0 / w
    } else {
        angle / sin_half
    };
    let rotvec = v * scale;
    let t = pose.translation.vector;
    [t.x, t.y, t.z, rotvec.x, rotvec.y, rotvec.z]
}
