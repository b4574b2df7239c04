//! pickcell: a vision-guided litter-picking cell for a Universal Robots arm, a RealSense D415
//! and a gripper.
//!
//! - [`geometry`]: pure maths on organized clouds (deprojection, mask selection, DBSCAN,
//!   oriented boxes, voxel filter, plane segmentation). No I/O.
//! - [`perception`]: the [`Detector`](perception::Detector) trait and its implementations.
//! - [`overlay`]: overlay pictures of detections, boxes and grasps over a colour image.
//! - [`kinematics`]: UR forward and inverse kinematics (from the UR driver crate).
//!
//! Drivers live in their own crates: `pickcell-camera`, `pickcell-ur`, `pickcell-gripper`.

pub mod calibration;
pub mod cli;
pub mod config;
pub mod geometry;
pub mod grasp;
pub mod localize;
pub mod overlay;
pub mod perception;
pub mod pipeline;
pub mod problems;

/// UR kinematics, re-exported from the UR driver crate so the simulator and the daemon share
/// one model.
pub use pickcell_ur::kinematics;
