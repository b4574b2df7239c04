//! Top-down grasps from oriented boxes in the robot base frame.
//!
//! The approach is along the box axis nearest to vertical, pointing down; the fingers close
//! across the narrowest of the two other (horizontal) extents; the opening is that width plus a
//! margin. A grasp is rejected, with the reason and its numbers, when the object is wider than
//! the gripper, when the grasp or its pre-grasp lies outside the workspace box, or when too few
//! points support the box. Choosing among the grasps that survive is the sequencer's job.
//!
//! Frames: everything here is in the robot base frame (z up), metres and radians. The tool
//! frame follows UR's convention: tool z is the approach direction (out of the flange), tool y
//! the closing direction of the fingers, tool x = y × z.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// An oriented box in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxInBase {
    /// Centre, metres.
    pub center: Point3<f64>,
    /// Columns are the box axes (unit, right-handed).
    pub rotation: Rotation3<f64>,
    /// Full edge lengths along the three axes, metres.
    pub extents: Vector3<f64>,
}

/// An axis-aligned box in the base frame that the TCP must stay in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceBox {
    /// Lower corner `[x, y, z]`, metres.
    pub min_m: [f64; 3],
    /// Upper corner `[x, y, z]`, metres.
    pub max_m: [f64; 3],
}

impl WorkspaceBox {
    /// True when `p` lies inside (boundary included).
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min_m[i] && p[i] <= self.max_m[i])
    }
}

/// Parameters of grasp planning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspConfig {
    /// The gripper's largest opening, metres.
    pub max_opening_m: f64,
    /// Added to the object's width to get the opening before closing, metres.
    pub opening_margin_m: f64,
    /// How far below the object's top face the TCP goes (clamped to half the height), metres.
    pub depth_m: f64,
    /// Distance of the pre-grasp pose above the grasp, along the approach, metres.
    pub approach_distance_m: f64,
    /// Fewest points a box must be built from.
    pub min_points: usize,
    /// Where the TCP may go.
    pub workspace: WorkspaceBox,
}

/// A planned grasp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Grasp {
    /// The TCP pose at the grasp, as a UR pose vector `[x, y, z, rx, ry, rz]` in the base frame.
    pub tcp_pose: [f64; 6],
    /// The pre-grasp pose, `approach_distance_m` back along the approach.
    pub pre_grasp_pose: [f64; 6],
    /// Opening of the gripper before closing, metres.
    pub opening_m: f64,
    /// The object's width across the fingers, metres.
    pub width_m: f64,
    /// Unit approach direction (tool z) in the base frame.
    pub approach_in_base: [f64; 3],
    /// Unit closing direction (tool y) in the base frame.
    pub closing_in_base: [f64; 3],
}

/// Why a box gets no grasp.
#[derive(Debug, Clone, PartialEq, Serialize, thiserror::Error)]
#[serde(tag = "reason", rename_all = "snake_case")]
#[non_exhaustive]
pub enum Rejection {
    /// Narrower horizontal extent plus margin is wider than the gripper opens.
    #[error("too wide: {width_m:.3} m + margin > gripper opening {max_opening_m:.3} m")]
    TooWide {
        /// Object width across the fingers, metres.
        width_m: f64,
        /// The gripper's largest opening, metres.
        max_opening_m: f64,
    },
    /// The grasp or pre-grasp TCP position is outside the workspace box.
    #[error("outside workspace: {which} at [{:.3}, {:.3}, {:.3}] m", point_m[0], point_m[1], point_m[2])]
    OutsideWorkspace {
        /// `grasp` or `pre_grasp`.
        which: &'static str,
        /// The position, base frame.
        point_m: [f64; 3],
    },
    /// Too few points support the box.
    #[error("too few points: {points} < {min_points}")]
    TooFewPoints {
        /// Points the box was built from.
        points: usize,
        /// The configured minimum.
        min_points: usize,
    },
    /// The box is degenerate (NaN, zero size).
    #[error("degenerate box: {what}")]
    Degenerate {
        /// What is wrong.
        what: String,
    },
}

impl Rejection {
    /// A few words for a picture's label (the [`Display`](std::fmt::Display) text is longer).
    pub fn short(&self) -> String {
        match self {
            Self::TooWide {
                width_m,
                max_opening_m,
            } => {
                format!("too wide {:.0}>{:.0} mm", width_m * 1e3, max_opening_m * 1e3)
            }
            Self::OutsideWorkspace { which, .. } => format!("{which} outside workspace"),
            Self::TooFewPoints { points, min_points } => format!("{points}<{min_points} points"),
            Self::Degenerate { .. } => "degenerate box".into(),
        }
    }
}

/// Converts a base-frame TCP pose into a UR pose vector (position, rotation vector).
pub fn pose_vector(base_from_tcp: &Isometry3<f64>) -> [f64; 6] {
    let t = base_from_tcp.translation.vector;
    let r = base_from_tcp.rotation.scaled_axis();
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// The tool orientation grasps are kept close to: tool z down (−z of the base), tool x along
/// base x. Of the two finger directions (±closing axis) the one nearer this is chosen.
fn reference_tool_rotation() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0))
}

/// Plans a top-down grasp on a box in the base frame, built from `points` points.
///
/// The vertical axis is the box axis with the largest |z| component; the approach runs down
/// along it; the fingers close along the box axis of smaller extent among the other two. The
/// TCP goes `min(depth_m, height / 2)` below the top face centre.
pub fn plan_top_down_grasp(obb: &BoxInBase, points: usize, cfg: &GraspConfig) -> Result<Grasp, Rejection> {
    if points < cfg.min_points {
        return Err(Rejection::TooFewPoints {
            points,
            min_points: cfg.min_points,
        });
    }
    let finite = obb
        .center
        .coords
        .iter()
        .chain(obb.extents.iter())
        .chain(obb.rotation.matrix().iter())
        .all(|v| v.is_finite());
    if !finite {
        return Err(Rejection::Degenerate {
            what: "non-finite centre, extents or axes".into(),
        });
    }
    let axes = [
        obb.rotation.matrix().column(0).into_owned(),
        obb.rotation.matrix().column(1).into_owned(),
        obb.rotation.matrix().column(2).into_owned(),
    ];
    let vertical = (0..3)
        .max_by(|&a, &b| axes[a].z.abs().total_cmp(&axes[b].z.abs()))
        .unwrap_or(2);
    let others: Vec<usize> = (0..3).filter(|&i| i != vertical).collect();
    let (narrow, _wide) = if obb.extents[others[0]] <= obb.extents[others[1]] {
        (others[0], others[1])
    } else {
        (others[1], others[0])
    };
    let width_m = obb.extents[narrow];
    if width_m.is_nan() || width_m <= 0.0 {
        return Err(Rejection::Degenerate {
            what: format!("zero width across the fingers ({width_m} m)"),
        });
    }
    if width_m + cfg.opening_margin_m > cfg.max_opening_m {
        return Err(Rejection::TooWide {
            width_m,
            max_opening_m: cfg.max_opening_m,
        });
    }

    let approach: Vector3<f64> = if axes[vertical].z > 0.0 {
        -axes[vertical]
    } else {
        axes[vertical]
    };
    let height = obb.extents[vertical];
    let top_center = obb.center - approach * (height / 2.0);
    let grasp_position = top_center + approach * cfg.depth_m.min(height / 2.0).max(0.0);

    let reference = reference_tool_rotation();
    let candidates = [axes[narrow], -axes[narrow]].map(|closing| {
        let x = closing.cross(&approach);
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, closing, approach]))
    });
    let score = |r: &Rotation3<f64>| (reference.transpose() * r).matrix().trace();
    let tool_rotation = if score(&candidates[0]) >= score(&candidates[1]) {
        candidates[0]
    } else {
        candidates[1]
    };
    let closing = tool_rotation.matrix().column(1).into_owned();

    let rotation = UnitQuaternion::from_rotation_matrix(&tool_rotation);
    let base_from_tcp = Isometry3::from_parts(Translation3::from(grasp_position.coords), rotation);
    let pre_position = grasp_position - approach * cfg.approach_distance_m;
    let base_from_pre = Isometry3::from_parts(Translation3::from(pre_position.coords), rotation);

    for (which, p) in [("grasp", grasp_position), ("pre_grasp", pre_position)] {
        if !cfg.workspace.contains(&p) {
            return Err(Rejection::OutsideWorkspace {
                which,
                point_m: [p.x, p.y, p.z],
            });
        }
    }
    Ok(Grasp {
        tcp_pose: pose_vector(&base_from_tcp),
        pre_grasp_pose: pose_vector(&base_from_pre),
        opening_m: (width_m + cfg.opening_margin_m).min(cfg.max_opening_m),
        width_m,
        approach_in_base: approach.into(),
        closing_in_base: closing.into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> GraspConfig {
        GraspConfig {
            max_opening_m: 0.085,
            opening_margin_m: 0.01,
            depth_m: 0.02,
            approach_distance_m: 0.1,
            min_points: 50,
            workspace: WorkspaceBox {
                min_m: [-1.0, -1.0, -0.5],
                max_m: [1.0, 1.0, 1.0],
            },
        }
    }

    fn rotation_from_pose(p: &[f64; 6]) -> Rotation3<f64> {
        Rotation3::from_scaled_axis(Vector3::new(p[3], p[4], p[5]))
    }

    /// A flat box lying on the ground, rotated by `yaw` about z, with its axes listed in a
    /// scrambled order: the planner must find the vertical one and the narrow one.
    fn lying_box(yaw: f64, long: f64, narrow: f64, height: f64) -> BoxInBase {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw);
        let x = r * Vector3::x();
        let y = r * Vector3::y();
        let z = Vector3::z();
        // Columns: vertical first, then narrow, then long; flip the last to stay right-handed.
        let m = Matrix3::from_columns(&[z, y, x]);
        let m = if m.determinant() < 0.0 {
            Matrix3::from_columns(&[z, y, -x])
        } else {
            m
        };
        BoxInBase {
            center: Point3::new(0.4, -0.2, height / 2.0),
            rotation: Rotation3::from_matrix_unchecked(m),
            extents: Vector3::new(height, narrow, long),
        }
    }

    #[test]
    fn approach_is_down_and_fingers_close_across_the_narrow_side() {
        for k in 0..24 {
            let yaw = -3.0 + k as f64 * 0.25;
            let b = lying_box(yaw, 0.12, 0.05, 0.03);
            let g = plan_top_down_grasp(&b, 500, &cfg()).expect("grasp");
            let r = rotation_from_pose(&g.tcp_pose);
            let tool_z = r * Vector3::z();
            let tool_y = r * Vector3::y();
            assert!(
                (tool_z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9,
                "approach {tool_z:?}"
            );
            let narrow_axis = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * Vector3::y();
            assert!(
                (tool_y.dot(&narrow_axis).abs() - 1.0).abs() < 1e-9,
                "closing {tool_y:?} vs {narrow_axis:?}"
            );
            assert!((g.width_m - 0.05).abs() < 1e-12);
            assert!((g.opening_m - 0.06).abs() < 1e-12);
            // Depth 2 cm is clamped to half the 3 cm height: the TCP is 1.5 cm below the top face.
            assert!(
                (g.tcp_pose[2] - (0.03 - 0.015)).abs() < 1e-9,
                "z {}",
                g.tcp_pose[2]
            );
            assert!((g.pre_grasp_pose[2] - g.tcp_pose[2] - 0.1).abs() < 1e-9);
        }
    }

    #[test]
    fn finger_sign_is_the_one_nearer_the_reference() {
        // Brute force: of the two candidate rotations, the planner's has the smaller angle to the reference.
        for k in 0..36 {
            let yaw = k as f64 * 0.1745;
            let b = lying_box(yaw, 0.10, 0.04, 0.05);
            let g = plan_top_down_grasp(&b, 500, &cfg()).expect("grasp");
            let r = rotation_from_pose(&g.tcp_pose);
            let flipped = r * Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
            let reference = reference_tool_rotation();
            assert!(reference.angle_to(&r) <= reference.angle_to(&flipped) + 1e-9);
        }
    }

    #[test]
    fn tilted_box_approaches_along_its_own_axis() {
        let tilt = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3);
        let b = BoxInBase {
            center: Point3::new(0.3, 0.0, 0.05),
            rotation: tilt,
            extents: Vector3::new(0.06, 0.04, 0.1),
        };
        let g = plan_top_down_grasp(&b, 100, &cfg()).expect("grasp");
        let approach = Vector3::from(g.approach_in_base);
        assert!((approach + tilt * Vector3::z()).norm() < 1e-9);
        assert!((Vector3::from(g.closing_in_base).dot(&(tilt * Vector3::y())).abs() - 1.0).abs() < 1e-9);
        // TCP lies on the box axis, 2 cm below the top face centre.
        let top = b.center + tilt * Vector3::z() * 0.05;
        let expected = top + approach * 0.02;
        assert!((Point3::new(g.tcp_pose[0], g.tcp_pose[1], g.tcp_pose[2]) - expected).norm() < 1e-9);
    }

    #[test]
    fn rejections_carry_their_reason() {
        let wide = lying_box(0.2, 0.2, 0.09, 0.03);
        assert!(matches!(
            plan_top_down_grasp(&wide, 500, &cfg()),
            Err(Rejection::TooWide { .. })
        ));
        let few = lying_box(0.2, 0.1, 0.03, 0.03);
        assert_eq!(
            plan_top_down_grasp(&few, 10, &cfg()),
            Err(Rejection::TooFewPoints {
                points: 10,
                min_points: 50
            })
        );
        let mut far = lying_box(0.2, 0.1, 0.03, 0.03);
        far.center.x = 1.5;
        assert!(matches!(
            plan_top_down_grasp(&far, 500, &cfg()),
            Err(Rejection::OutsideWorkspace { which: "grasp", .. })
        ));
        let mut high = cfg();
        high.workspace.max_m[2] = 0.05;
        assert!(matches!(
            plan_top_down_grasp(&lying_box(0.0, 0.1, 0.03, 0.03), 500, &high),
            Err(Rejection::OutsideWorkspace {
                which: "pre_grasp",
                ..
            })
        ));
        let mut nan = lying_box(0.2, 0.1, 0.03, 0.03);
        nan.center.y = f64::NAN;
        assert!(matches!(
            plan_top_down_grasp(&nan, 500, &cfg()),
            Err(Rejection::Degenerate { .. })
        ));
        let too_wide = Rejection::TooWide {
            width_m: 0.09,
            max_opening_m: 0.085,
        };
        assert_eq!(too_wide.short(), "too wide 90>85 mm");
        let text = too_wide.to_string();
        assert!(text.contains("0.090") && text.contains("0.085"), "{text}");
    }

    #[test]
    fn pose_vector_round_trips_through_the_rotation_vector() {
        let iso = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -1.2, 2.5),
        );
        let p = pose_vector(&iso);
        let back = Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
        );
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
    }
}
