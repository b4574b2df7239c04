//! Plane segmentation and DBSCAN on the shared tabletop and floor RealSense frames.

mod geometry_support;

use pickcell::geometry::{
    DbscanParams, OrganizedCloud, RansacParams, dbscan_brute_force, dbscan_organized, segment_plane,
    voxel_down_sample,
};

const PLANE: RansacParams = RansacParams {
    distance_threshold_m: 0.01,
    iterations: 1000,
    confidence: 0.999_999,
    seed: 0,
};

/// Deprojects, voxelizes at 5 mm, finds the support plane and checks it, then checks that the
/// organized DBSCAN equals brute force on a band of the off-plane points.
fn check_scene(relative: &str, min_inlier_share: f32) {
    let Some(scene) = geometry_support::load_scene(relative).expect("scene loads") else {
        return;
    };
    let cloud = OrganizedCloud::from_depth(&scene.depth, &scene.intrinsics).expect("cloud");
    let valid = cloud.select_valid();
    assert!(valid.len() > 150_000, "{relative}: {} valid points", valid.len());
    let down = voxel_down_sample(&valid.points(&cloud), 0.005).expect("leaf");
    assert!(down.len() * 4 < valid.len());
    let fit = segment_plane(&down, &PLANE).expect("params").expect("a plane");
    // The support surface: most voxels, seen from above (normal towards the camera, which looks
    // down on it), in front of the camera.
    assert!(
        fit.inlier_count as f32 > min_inlier_share * down.len() as f32,
        "{relative}"
    );
    assert!(
        fit.plane.normal.z < -0.4 && fit.plane.offset > 0.2,
        "{relative}: {:?}",
        fit.plane
    );
    // Refit inliers really are within the threshold, and the same seed gives the same plane.
    for (p, &inl) in down.iter().zip(&fit.inliers) {
        assert_eq!(
            inl,
            fit.plane.signed_distance(p).abs() <= PLANE.distance_threshold_m
        );
    }
    assert_eq!(
        segment_plane(&down, &PLANE)
            .expect("params")
            .expect("a plane")
            .plane,
        fit.plane
    );

    let off = cloud.select_where(|_, p| fit.plane.signed_distance(p).abs() > PLANE.distance_threshold_m);
    assert!(off.len() > 20_000, "{relative}: {} off-plane points", off.len());
    let w = cloud.width();
    let mut band = off.clone();
    let mid_row = off.indices[off.len() / 2] / w;
    band.indices
        .retain(|&i| (mid_row..mid_row + 30).contains(&(i / w)));
    band.indices.truncate(2500);
    let fast = dbscan_organized(&cloud, &band, &DbscanParams::SEED).expect("dbscan");
    let slow = dbscan_brute_force(&band.points(&cloud), &DbscanParams::SEED).expect("dbscan");
    assert_eq!(fast, slow, "{relative}");
    assert!(!fast.cluster_sizes.is_empty());
}

#[test]
fn tabletop_cheezit_plane_and_dbscan() {
    check_scene("data/rgbd/tabletop-realsense/cheezit", 0.5);
}

#[test]
fn floor_plane_and_dbscan() {
    check_scene("data/rgbd/floor-realsense/data", 0.5);
}
