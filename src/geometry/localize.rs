//! The per-frame seed-1 localization: deproject the depth image, then for every instance mask
//! select its points (formula 2), cluster them with DBSCAN, keep the largest cluster (the
//! interfering points are the rest) and fit an oriented box to it, in the camera frame.
//!
//! Instances run in parallel on rayon's pool. Memory is bounded by the frame: the organized
//! cloud, and per instance its selection, a few arrays over its bounding rectangle and its
//! labels; no neighbour lists.

use pickcell_camera::{DepthImage, Intrinsics};
use std::sync::atomic::{AtomicUsize, Ordering};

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
///
/// The masks are dealt largest first (by rectangle: the work follows it) to one worker per pool
/// thread, each taking the next mask when it is done with one: the longest-first list schedule,
/// which keeps the threads busy to within one small mask. Rayon's halving split would hand the
/// two largest masks of a frame to the same thread.
pub fn localize_instances(
    cloud: &OrganizedCloud,
    masks: &[&Mask],
    params: &LocalizeParams,
) -> Vec<Result<InstanceLocalization, GeometryError>> {
    let mut order: Vec<usize> = (0..masks.len()).collect();
    order.sort_by_key(|&k| std::cmp::Reverse(masks[k].roi.w as usize * masks[k].roi.h as usize));
    let next = AtomicUsize::new(0);
    let workers = rayon::current_num_threads().clamp(1, masks.len().max(1));
    let done: Vec<Vec<(usize, Result<InstanceLocalization, GeometryError>)>> = (0..workers)
        .into_par_iter()
        .map(|_| {
            let mut mine = Vec::new();
            while let Some(&k) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                mine.push((k, localize_instance(cloud, masks[k], params)));
            }
            mine
        })
        .collect();
    let mut out: Vec<Option<Result<InstanceLocalization, GeometryError>>> =
        (0..masks.len()).map(|_| None).collect();
    for (k, r) in done.into_iter().flatten() {
        out[k] = Some(r);
    }
    out.into_iter().flatten().collect()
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::dbscan::Eps;

    /// A 0.8 m background, a flat 0.6 m object face covering pixels 40..80 x 30..70, and a mask
    /// that spills 3 pixels onto the background and holds 5 far outliers on the face.
    fn scene() -> (DepthImage, Intrinsics, Mask) {
        let k = Intrinsics {
            width: 120,
            height: 100,
            fx: 500.0,
            fy: 500.0,
            cx: 60.0,
            cy: 50.0,
        };
        let mut data = vec![800u16; 120 * 100];
        for v in 30..70 {
            for u in 40..80 {
                data[u + v * 120] = 600;
            }
        }
        for i in 0..5 {
            data[45 + 7 * i + (35 + 6 * i) * 120] = 1500;
        }
        data[50 + 50 * 120] = 0;
        let full: Vec<bool> = (0..120 * 100)
            .map(|i| (37..83).contains(&(i % 120)) && (27..73).contains(&(i / 120)))
            .collect();
        let depth = DepthImage {
            width: 120,
            height: 100,
            data,
            scale_m: 0.001,
        };
        (depth, k, Mask::from_full(120, 100, &full).expect("sizes match"))
    }

    #[test]
    fn localization_keeps_the_face_and_boxes_it() {
        let (depth, k, mask) = scene();
        for eps in [Eps::Fixed { eps_m: 0.004 }, Eps::adaptive_pixels(0.002, 4.0, &k)] {
            let params = LocalizeParams {
                dbscan: DbscanParams { eps, min_points: 10 },
                box_fit: BoxFit::MinVolume,
            };
            let (cloud, out) = localize_frame(&depth, &k, &[&mask], &params).expect("valid frame");
            let r = out.into_iter().next().expect("one mask").expect("mask fits");
            assert_eq!(r.mask_pixels, 46 * 46);
            assert_eq!(r.points_in_mask, 46 * 46 - 1);
            // The face minus its hole and its 5 outliers; the spilled ring and outliers removed.
            assert_eq!(r.kept, 40 * 40 - 1 - 5);
            assert_eq!(r.removed, r.points_in_mask - r.kept);
            assert!((r.removal_rate - r.removed as f32 / r.points_in_mask as f32).abs() < 1e-6);
            assert!(r.kept_pixels.iter().all(|&i| cloud.points()[i as usize].z == 0.6));
            // Face: pixels 40..=79 at 0.6 m and f = 500 span 39 * 1.2 mm = 46.8 mm.
            let b = r.obb.expect("a box");
            assert!(
                (b.extents.x - 0.0468).abs() < 1e-5 && (b.extents.y - 0.0468).abs() < 1e-5,
                "{b:?}"
            );
            assert!(b.extents.z < 1e-5);
            let c = b.center;
            assert!((c.x - 0.6 * (59.5 - 60.0) / 500.0).abs() < 1e-5, "{c:?}");
            assert!((c.y - 0.6 * (49.5 - 50.0) / 500.0).abs() < 1e-5 && (c.z - 0.6).abs() < 1e-5);
        }
    }

    #[test]
    fn a_bad_mask_fails_alone() {
        let (depth, k, mask) = scene();
        let other = Mask::from_full(10, 10, &[true; 100]).expect("sizes match");
        let (_, out) =
            localize_frame(&depth, &k, &[&other, &mask], &LocalizeParams::default()).expect("frame");
        assert!(matches!(out[0], Err(GeometryError::SizeMismatch { .. })));
        assert!(out[1].is_ok());
    }
}
