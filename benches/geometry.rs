//! Geometry benchmarks per stage on the shared 640x480 frames (see BENCHMARKS.md):
//!
//! - `cheezit/*` and `floor/*`: deprojection, 5 mm voxel filter, RANSAC plane (1 cm, at most
//!   1000 iterations) on the voxelized cloud, and DBSCAN (ε = 3.5 mm, μ = 30) on the full-resolution
//!   points more than 1 cm off that plane.
//! - `tote/*`: the whole seed-1 localization of the frame (deprojection, then for all 8 masks:
//!   selection, DBSCAN, largest cluster, minimal-volume box), with the seed's ε and the adaptive ε.
//!
//! `PICKCELL_BENCH_QUICK=1` shortens every measurement (about a minute in all) for CI. Set
//! `RAYON_NUM_THREADS` to fix the thread count; `PICKCELL_SHARED` to find the data.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

#[path = "../tests/geometry_support/mod.rs"]
mod geometry_support;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use pickcell::geometry::{
    DbscanParams, Eps, LocalizeParams, Obb, OrganizedCloud, Point3, RansacParams, dbscan_organized,
    localize_frame, segment_plane, voxel_down_sample,
};
use rayon::prelude::*;

const LEAF_M: f32 = 0.005;
const PLANE: RansacParams = RansacParams {
    distance_threshold_m: 0.01,
    iterations: 1000,
    confidence: 0.999_999,
    seed: 0,
};

fn config() -> Criterion {
    let quick = std::env::var("PICKCELL_BENCH_QUICK").is_ok_and(|v| v != "0" && !v.is_empty());
    let c = Criterion::default();
    if quick {
        c.sample_size(10)
            .warm_up_time(Duration::from_millis(300))
            .measurement_time(Duration::from_secs(1))
    } else {
        c.sample_size(30).measurement_time(Duration::from_secs(4))
    }
}

fn scene_stages(c: &mut Criterion, name: &str, relative: &str) {
    let scene = match geometry_support::load_scene(relative) {
        Ok(Some(s)) => s,
        Ok(None) => return,
        Err(e) => panic!("{e}"),
    };
    let cloud = OrganizedCloud::from_depth(&scene.depth, &scene.intrinsics).expect("valid scene");
    let valid = cloud.select_valid().points(&cloud);
    let down = voxel_down_sample(&valid, LEAF_M).expect("leaf is positive");
    let fit = segment_plane(&down, &PLANE)
        .expect("valid parameters")
        .expect("a plane");
    let off = cloud.select_where(|_, p| fit.plane.signed_distance(p).abs() > PLANE.distance_threshold_m);
    eprintln!(
        "{name}: {} valid points, {} voxels, plane inliers {} (normal {:?}, offset {:.3} m), {} off-plane",
        valid.len(),
        down.len(),
        fit.inlier_count,
        fit.plane.normal.as_slice(),
        fit.plane.offset,
        off.len()
    );
    let mut g = c.benchmark_group(name);
    g.bench_function("deproject", |b| {
        b.iter(|| OrganizedCloud::from_depth(black_box(&scene.depth), &scene.intrinsics))
    });
    g.bench_function("voxel_5mm", |b| {
        b.iter(|| voxel_down_sample(black_box(&valid), LEAF_M))
    });
    g.bench_function("plane_ransac", |b| {
        b.iter(|| segment_plane(black_box(&down), &PLANE))
    });
    g.bench_function("dbscan_off_plane", |b| {
        b.iter(|| dbscan_organized(&cloud, black_box(&off), &DbscanParams::SEED))
    });
    g.finish();
}

fn cheezit(c: &mut Criterion) {
    scene_stages(c, "cheezit", "data/rgbd/tabletop-realsense/cheezit");
}

fn floor(c: &mut Criterion) {
    scene_stages(c, "floor", "data/rgbd/floor-realsense/data");
}

fn tote(c: &mut Criterion) {
    let (scene, masks) = match geometry_support::load_tote() {
        Ok(Some(s)) => s,
        Ok(None) => return,
        Err(e) => panic!("{e}"),
    };
    let refs: Vec<_> = masks.iter().collect();
    let seed = LocalizeParams::default();
    let adaptive = LocalizeParams {
        dbscan: DbscanParams {
            eps: Eps::adaptive_pixels(0.0035, 5.0, &scene.intrinsics),
            min_points: 30,
        },
        ..LocalizeParams::default()
    };
    let mut g = c.benchmark_group("tote");
    // Stages of the fixed-ε frame, over all 8 masks in parallel like `localize_instances`.
    let cloud = OrganizedCloud::from_depth(&scene.depth, &scene.intrinsics).expect("valid scene");
    let sels: Vec<_> = refs
        .iter()
        .map(|m| cloud.select_mask(m).expect("mask fits"))
        .collect();
    let kept: Vec<Vec<Point3<f32>>> = sels
        .iter()
        .map(|s| {
            let r = dbscan_organized(&cloud, s, &DbscanParams::SEED).expect("valid parameters");
            r.largest_cluster()
                .map(|c| {
                    r.members(c)
                        .map(|k| cloud.points()[s.indices[k] as usize])
                        .collect()
                })
                .unwrap_or_default()
        })
        .collect();
    g.bench_function("stage_select_8", |b| {
        b.iter(|| {
            refs.par_iter()
                .map(|m| cloud.select_mask(black_box(m)).map(|s| s.len()))
                .collect::<Vec<_>>()
        })
    });
    g.bench_function("stage_dbscan_8", |b| {
        b.iter(|| {
            sels.par_iter()
                .map(|s| dbscan_organized(&cloud, black_box(s), &DbscanParams::SEED).map(|r| r.labels.len()))
                .collect::<Vec<_>>()
        })
    });
    g.bench_function("stage_min_box_8", |b| {
        b.iter(|| {
            kept.par_iter()
                .map(|k| Obb::min_volume(black_box(k)))
                .collect::<Vec<_>>()
        })
    });
    g.bench_function("seed1_frame_fixed_eps", |b| {
        b.iter(|| localize_frame(black_box(&scene.depth), &scene.intrinsics, &refs, &seed))
    });
    g.bench_function("seed1_frame_adaptive_eps", |b| {
        b.iter(|| localize_frame(black_box(&scene.depth), &scene.intrinsics, &refs, &adaptive))
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = config();
    targets = cheezit, floor, tote
}
criterion_main!(benches);
