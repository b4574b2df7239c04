//! Perception benchmarks on the shared 640x480 recordings:
//!
//! - `model_free/<scene>`: the whole model-free segmentation of one frame (deprojection, voxel
//!   filter, RANSAC support plane, normals, edge graph, components, merges, masks), default
//!   config, on two tabletop scenes and the tote.
//! - `mask_file/tote`: handing out the tote's annotated masks (loaded once).
//! - `overlay/tote`: drawing the tote's 8 masks with labels over its colour image.
//!
//! `PICKCELL_BENCH_QUICK=1` shortens every measurement; `PICKCELL_SHARED` finds the data;
//! `RAYON_NUM_THREADS` fixes the thread count of the parallel stages.

// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

#[path = "../tests/perception_support/mod.rs"]
mod perception_support;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use pickcell::overlay::{OverlayItem, render_overlay};
use pickcell::perception::Detector;
use pickcell::perception::mask_file::MaskFileDetector;
use pickcell::perception::model_free::{ModelFreeConfig, ModelFreeSegmenter};
use pickcell_camera::shared_data::shared_path;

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

fn model_free(c: &mut Criterion) {
    let segmenter = ModelFreeSegmenter::new(ModelFreeConfig::default()).expect("default config is valid");
    for (name, relative) in [
        ("cheezit", "data/rgbd/tabletop-realsense/cheezit"),
        ("blue_mug", "data/rgbd/tabletop-realsense/blue_mug"),
        ("tote", "data/rgbd/tote-instance-masks"),
    ] {
        let Some(dir) = shared_path(relative) else {
            return;
        };
        let frame = perception_support::load_scene(&dir);
        let found = segmenter.segment(&frame).expect("segments");
        eprintln!("model_free/{name}: {} objects", found.detections.len());
        c.bench_function(&format!("model_free/{name}"), |b| {
            b.iter(|| black_box(segmenter.segment(black_box(&frame))))
        });
    }
}

fn mask_file_and_overlay(c: &mut Criterion) {
    let Some(dir) = shared_path("data/rgbd/tote-instance-masks") else {
        return;
    };
    let frame = perception_support::load_scene(&dir);
    let mut detector = MaskFileDetector::fixed(dir.join("instance_label.png")).expect("labels load");
    c.bench_function("mask_file/tote", |b| {
        b.iter(|| black_box(detector.detect(black_box(&frame))))
    });
    let detections = detector.detect(&frame).expect("labels fit");
    let items: Vec<OverlayItem> = detections
        .iter()
        .enumerate()
        .map(|(k, d)| OverlayItem::from_detection(k as u32 + 1, d))
        .collect();
    c.bench_function("overlay/tote", |b| {
        b.iter(|| black_box(render_overlay(&frame.color, &frame.intrinsics, black_box(&items))))
    });
}

criterion_group! {
    name = benches;
    config = config();
    targets = model_free, mask_file_and_overlay
}
criterion_main!(benches);
