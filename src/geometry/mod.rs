//! Geometry on organized RGB-D clouds: pure functions and structs, f32 clouds, nalgebra.
//!
//! Everything here is in the camera's optical frame (x right, y down, z forward, metres) unless a
//! name says otherwise, and nothing here does I/O, keeps clocks or spawns threads except through
//! rayon's global pool in [`localize`].
//!
//! - [`cloud`]: deprojection of a depth image into an [`OrganizedCloud`] (seed 1, formula 1) and
//!   mask selection (formula 2).
//! - [`dbscan`]: DBSCAN on a selection of an organized cloud, searching only a pixel window that
//!   provably holds every neighbour, plus a brute-force reference with the same rules.
//! - [`obb`]: oriented bounding boxes (PCA box and a minimal-volume refinement).
//! - [`voxel`]: voxel-grid down-sampling (centroid per voxel).
//! - [`plane`]: seeded RANSAC plane segmentation with a least-squares refit.
//! - [`localize`]: the per-frame seed-1 pipeline (deproject, select, DBSCAN, largest cluster, OBB)
//!   over every instance mask.

pub mod cloud;
pub mod dbscan;
pub mod localize;
pub mod obb;
pub mod plane;
pub mod support;
pub mod voxel;

pub use cloud::{OrganizedCloud, Selection};
pub use dbscan::{Dbscan, DbscanParams, Eps, dbscan_brute_force, dbscan_organized};
pub use localize::{
    BoxFit, InstanceLocalization, LocalizeParams, localize_frame, localize_instance, localize_instances,
};
pub use obb::Obb;
pub use plane::{Plane, PlaneFit, RansacParams, segment_plane};
pub use voxel::voxel_down_sample;

/// Point and vector types used for clouds (f32, camera frame unless named otherwise).
pub use nalgebra::{Point3, Rotation3, Vector3};

/// Errors from the geometry functions: all of them are bad input, named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    /// Two inputs that must have the same size do not (depth vs intrinsics, mask vs cloud).
    #[error("{what} is {got_w}x{got_h} but {expected_w}x{expected_h} was expected")]
    SizeMismatch {
        /// Which input is wrong.
        what: &'static str,
        /// Its width.
        got_w: u32,
        /// Its height.
        got_h: u32,
        /// The expected width.
        expected_w: u32,
        /// The expected height.
        expected_h: u32,
    },
    /// A buffer has the wrong length for its stated size.
    #[error("{what} has {got} values, expected {expected}")]
    BadLength {
        /// Which buffer.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The expected length.
        expected: usize,
    },
    /// A parameter is out of its range (non-finite, not positive...).
    #[error("parameter {name} = {value}: {why}")]
    BadParameter {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is required.
        why: &'static str,
    },
    /// Intrinsics that do not describe a camera.
    #[error("intrinsics: {0}")]
    BadIntrinsics(String),
}

/// Checks that `value` is finite and strictly positive, naming the parameter otherwise.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<(), GeometryError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GeometryError::BadParameter {
            name,
            value,
            why: "must be finite and positive",
        })
    }
}
