//! The per-frame seed-1 localization: deproject the depth image, then for every instance mask
//! select its points (formula 2), cluster them with DBSCAN, keep the largest cluster (the
//! interfering points are the rest) and fit an oriented box to it, in the camera frame.
//!
//! Instances run in parallel on rayon's pool. Memory is bounded by the frame: the organized
//! cloud, and per instance its selection, a few arrays over its bounding rectangle and its
//! labels; no neighbour lists.

use pickcell_camera::{DepthImage, Intrinsics};
use rayon::prelude::*;

use super::dbscan::{DbscanParams, dbscan_organized};
use super::{GeometryError, Obb, OrganizedCloud};
use crate::perception::Mask;

/// Which box [`localize_instances`] fits to the kept points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BoxFit {
    /// The PCA box ([`Obb::pca`]).
    Pca,
    /// The minimal-volume refinement ([`Obb::min_volume`]).
    #[default]
    MinVolume,
}

/// Parameters of the seed-1 localization.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalizeParams {
    /// DBSCAN parameters (seed 1: ε = 3.5 mm, μ = 30, see [`DbscanParams::SEED`]).
    pub dbscan: DbscanParams,
    /// Which box to fit.
    pub box_fit: BoxFit,
}

impl Default for LocalizeParams {
    /// Seed 1's DBSCAN and the minimal-volume box.
    fn default() -> Self {
        Self {
            dbscan: DbscanParams::SEED,
            box_fit: BoxFit::MinVolume,
        }
    }
}

/// The localization of one instance, camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceLocalization {
    /// Pixels in the mask, with or without depth.
    pub mask_pixels: usize,
    /// Mask pixels with depth: the instance's points before clustering.
    pub points_in_mask: usize,
    /// Points in the largest cluster.
    pub kept: usize,
    /// `points_in_mask - kept`: interfering points removed.
    pub removed: usize,
    /// `removed / points_in_mask` (0 when the mask has no points).
    pub removal_rate: f32,
    /// Number of DBSCAN clusters found.
    pub clusters: usize,
    /// Pixel indices (`u + v * width`) of the kept points, increasing.
    pub kept_pixels: Vec<u32>,
    /// Box around the kept points; `None` when nothing was kept.
    pub obb: Option<Obb>,
}

/// Localizes one instance on an already deprojected cloud.
pub fn localize_instance(
    cloud: &OrganizedCloud,
    mask: &Mask,
    params: &LocalizeParams,
) -> Result<InstanceLocalization, GeometryError> {
    let sel = cloud.select_mask(mask)?;
    let result = dbscan_organized(cloud, &sel, &params.dbscan)?;
    let (kept_pixels, kept_points): (Vec<u32>, Vec<_>) = match result.largest_cluster() {
        Some(c) => result
            .members(c)
            .map(|k| (sel.indices[k], cloud.points()[sel.indices[k] as usize]))
            .unzip(),
        None => (Vec::new(), Vec::new()),
    };
    let obb = match params.box_fit {
        BoxFit::Pca => Obb::pca(&kept_points),
        BoxFit::MinVolume => Obb::min_volume(&kept_points),
    };
    let n = sel.len();
    Ok(InstanceLocalization {
        mask_pixels: sel.mask_pixels,
        points_in_mask: n,
        kept: kept_points.len(),
        removed: n - kept_points.len(),
        removal_rate: result.removal_rate(),
        clusters: result.cluster_sizes.len(),
        kept_pixels,
        obb,
    })
}

/// Localizes every mask on `cloud`, in parallel; one result per mask, in mask order. A mask that
/// does not fit the cloud gives an error in its slot and does not stop the others.
pub fn localize_instances(
    cloud: &OrganizedCloud,
    masks: &[&Mask],
    params: &LocalizeParams,
) -> Vec<Result<InstanceLocalization, GeometryError>> {
    masks
        .par_iter()
        .map(|m| localize_instance(cloud, m, params))
        .collect()
}

/// The whole seed-1 localization of one frame: deprojection (formula 1), then
/// [`localize_instances`]. Returns the cloud too, for callers that go on with it.
pub fn localize_frame(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    masks: &[&Mask],
    params: &LocalizeParams,
) -> Result<(OrganizedCloud, Vec<Result<InstanceLocalization, GeometryError>>), GeometryError> {
    let cloud = OrganizedCloud::from_depth(depth, intrinsics)?;
    let out = localize_instances(&cloud, masks, params);
    Ok((cloud, out))
}
