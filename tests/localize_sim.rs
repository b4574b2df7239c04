//! Localization against the simulator's ground truth: oriented boxes in the robot base frame and
//! the grasps planned on them, for unoccluded objects at 0.45-0.95 m.
//!
//! Masks come from the simulator's exact label image, so these tests measure localization
//! (deprojection, DBSCAN, OBB, support-plane extension, hand-eye), not detection; the model-free
//! detector is checked against the same truth in its own test below.
//!
//! Tolerances. Without depth noise: centre within 3 mm, extents within 5 mm, axes within 3°.
//! With the D415 noise model (σ_z = z²·0.08 px/(f·b), 2.2 mm at 0.95 m, holes at edges, 1 mm
//! steps) the box is fitted to noisy extreme points: extents grow by about two σ on each noisy
//! face and the edge holes eat up to 2 px of each silhouette (≈ 3 mm at 0.95 m), so the noisy
//! test allows centre 6 mm, extents 10 mm, axes 4°.
//!
//! Lying cans and bottles: seen from above, the far flank of a round object meets the view
//! rays at grazing angles, so its points are few and far apart; DBSCAN (μ = 30) drops them as
//! it drops interfering points, and the width across comes out short (13 mm of 65 mm for the
//! preset's bottle). The width across a lying round object is allowed 15 mm (16 with noise) and
//! its centre, which moves by half the missing width, 8 mm (9 with noise); its length, height
//! and axis keep the tolerances above.

use nalgebra::{Point3, Vector3};
use pickcell::config::Config;
use pickcell::grasp::Rejection;
use pickcell::localize::{InstanceReport, Localizer};
use pickcell::perception::{Detection, Mask};
use pickcell_camera::Camera;
use pickcell_camera::sim::{GroundTruth, LitterClass, ObjectTruth, SimCamera, SimPreset};

struct Tolerance {
    center_m: f64,
    extent_m: f64,
    axis_rad: f64,
    /// Width across a lying can or bottle, seen from above.
    round_across_m: f64,
    /// Centre of a lying can or bottle (half the missing width moves it).
    round_center_m: f64,
}

const EXACT: Tolerance = Tolerance {
    center_m: 0.003,
    extent_m: 0.005,
    axis_rad: 3.0 * std::f64::consts::PI / 180.0,
    round_across_m: 0.015,
    round_center_m: 0.008,
};
const NOISY: Tolerance = Tolerance {
    center_m: 0.006,
    extent_m: 0.010,
    axis_rad: 4.0 * std::f64::consts::PI / 180.0,
    round_across_m: 0.016,
    round_center_m: 0.009,
};

fn localizer_for(camera: &SimCamera) -> Localizer {
    let config = Config::embedded_default().expect("embedded default is valid");
    let mut grasp = config.grasp;
    // Truth comparison only: let every object through the workspace check.
    grasp.workspace.min_m = [-5.0; 3];
    grasp.workspace.max_m = [5.0; 3];
    Localizer::new(config.localization, camera.base_from_camera(), grasp)
}

fn truth_detections(truth: &GroundTruth) -> Vec<(u32, Detection)> {
    truth
        .objects
        .iter()
        .filter(|o| o.visible_pixels > 0)
        .map(|o| {
            let full: Vec<bool> = truth.labels.iter().map(|&l| u32::from(l) == o.id).collect();
            let mask =
                Mask::from_full(truth.width, truth.height, &full).expect("label image has the frame's size");
            let bbox = [
                mask.roi.x as f32,
                mask.roi.y as f32,
                (mask.roi.x + mask.roi.w) as f32,
                (mask.roi.y + mask.roi.h) as f32,
            ];
            (
                o.id,
                Detection {
                    class_id: 0,
                    class_name: o.class.name().into(),
                    score: 1.0,
                    bbox,
                    mask,
                },
            )
        })
        .collect()
}

/// Compares a reported base-frame box with the object's truth; returns the worst errors
/// (centre m, extent m, axis rad) over the axes that are defined for the shape.
fn compare(inst: &InstanceReport, truth: &ObjectTruth) -> (f64, f64, f64, f64) {
    let b = inst.obb_in_base.expect("box in base frame");
    let center = Point3::from(b.center_m);
    let truth_center = Point3::from(truth.base_from_object.translation.vector);
    let center_err = (center - truth_center).norm();
    let truth_axes: Vec<Vector3<f64>> = (0..3)
        .map(|i| truth.base_from_object.rotation * Vector3::ith(i, 1.0))
        .collect();
    let axes: Vec<Vector3<f64>> = b.axes.iter().map(|a| Vector3::from(*a)).collect();
    let mut extent_err: f64 = 0.0;
    let mut round_across_err: f64 = 0.0;
    let mut axis_err: f64 = 0.0;
    for (i, ta) in truth_axes.iter().enumerate() {
        let (j, dot) = axes
            .iter()
            .enumerate()
            .map(|(j, a)| (j, a.dot(ta).abs()))
            .max_by(|x, y| x.1.total_cmp(&y.1))
            .expect("three axes");
        // The axes of a round section are not defined: for cylinders and bottles only the
        // long axis (object z) is compared.
        let round = matches!(truth.class, LitterClass::Can | LitterClass::Bottle) && i != 2;
        let err = (b.extents_m[j] - truth.size_m[i]).abs();
        if round && ta.z.abs() < 0.5 {
            round_across_err = round_across_err.max(err);
        } else {
            extent_err = extent_err.max(err);
        }
        if !round {
            axis_err = axis_err.max(dot.min(1.0).acos());
        }
    }
    (center_err, extent_err, round_across_err, axis_err)
}

fn check_preset(noise: bool, tol: &Tolerance) {
    let mut config = SimPreset::UnoccludedNearFar.config();
    config.noise.enabled = noise;
    let camera = SimCamera::new(&config).expect("preset is valid");
    let (frame, truth) = camera.capture_with_truth().expect("sim frame");
    let localizer = localizer_for(&camera);
    let detections = truth_detections(&truth);
    let dets: Vec<Detection> = detections.iter().map(|(_, d)| d.clone()).collect();
    let report = localizer.localize(&frame, &dets).expect("frame localizes");
    assert!(report.support_plane.is_some(), "the ground is found");
    let mut checked = 0;
    let mut failures: Vec<String> = Vec::new();
    for ((id, _), inst) in detections.iter().zip(&report.instances) {
        let t = truth.object(*id).expect("truth for the id");
        assert!(
            t.occlusion_fraction < 0.01 && !t.truncated,
            "preset objects are unoccluded: {t:?}"
        );
        let depth =
            (truth.base_from_camera.inverse() * Point3::from(t.base_from_object.translation.vector)).z;
        assert!((0.4..=1.0).contains(&depth), "object {id} at {depth} m");
        if t.class == LitterClass::Crumpled {
            // An irregular prism's box is not its bounding box along the object axes; its
            // centre is still checked.
            let c = Point3::from(inst.obb_in_base.expect("box").center_m);
            let horizontal = (c.coords.xy() - t.base_from_object.translation.vector.xy()).norm();
            assert!(horizontal < 0.02, "crumpled {id}: centre {horizontal} m off");
            continue;
        }
        let (c, e, r, a) = compare(inst, t);
        let lying_round = r > 0.0;
        eprintln!(
            "noise={noise} {:?} id={id} z={depth:.2} m: centre {:.1} mm, extents {:.1} mm, across round {:.1} mm, axes {:.2}°, removal {:.1}%",
            t.class,
            c * 1e3,
            e * 1e3,
            r * 1e3,
            a.to_degrees(),
            inst.removal_rate * 100.0
        );
        let center_tol = if lying_round {
            tol.round_center_m
        } else {
            tol.center_m
        };
        if c > center_tol || e > tol.extent_m || r > tol.round_across_m || a > tol.axis_rad {
            failures.push(format!(
                "{:?} {id}: centre {c:.4} m, extents {e:.4} m, axes {:.2} deg",
                t.class,
                a.to_degrees()
            ));
        }
        checked += 1;
    }
    assert!(failures.is_empty(), "outside tolerance: {failures:#?}");
    assert!(checked >= 4, "checked {checked} objects");
}

#[test]
fn unoccluded_boxes_match_truth_without_noise() {
    check_preset(false, &EXACT);
}

#[test]
fn unoccluded_boxes_match_truth_with_d415_noise() {
    check_preset(true, &NOISY);
}

#[test]
fn grasps_close_across_the_narrow_side_of_the_true_object() {
    let mut config = SimPreset::UnoccludedNearFar.config();
    config.noise.enabled = true;
    let camera = SimCamera::new(&config).expect("preset is valid");
    let (frame, truth) = camera.capture_with_truth().expect("sim frame");
    let localizer = localizer_for(&camera);
    let detections = truth_detections(&truth);
    let dets: Vec<Detection> = detections.iter().map(|(_, d)| d.clone()).collect();
    let report = localizer.localize(&frame, &dets).expect("frame localizes");
    for ((id, _), inst) in detections.iter().zip(&report.instances) {
        let t = truth.object(*id).expect("truth");
        let Some(g) = &inst.grasp else {
            // Only an object wider than the gripper may go without a grasp.
            // Only an object too wide for the gripper may go without a grasp, and the width
            // that was too much is one of its true extents.
            let Some(Rejection::TooWide { width_m, .. }) = inst.rejection else {
                panic!("object {id}: no grasp: {:?}", inst.rejection)
            };
            assert!(
                t.size_m.iter().any(|e| (e - width_m).abs() < 0.016),
                "object {id}: width {width_m} vs {:?}",
                t.size_m
            );
            continue;
        };
        // The TCP lies inside the true object (it goes 2 cm below the top, or half the height).
        let tcp = Point3::new(g.tcp_pose[0], g.tcp_pose[1], g.tcp_pose[2]);
        let in_object = t.base_from_object.inverse() * tcp;
        let half = t.size_m / 2.0 + Vector3::repeat(0.006);
        assert!(
            in_object.x.abs() <= half.x && in_object.y.abs() <= half.y && in_object.z.abs() <= half.z,
            "object {id} ({:?}): TCP {in_object:?} outside the object {half:?}",
            t.class
        );
        // Approach points down.
        assert!(
            g.approach_in_base[2] < -0.9,
            "object {id}: approach {:?}",
            g.approach_in_base
        );
        // The fingers close across a width no larger than the true horizontal extents.
        assert!(g.width_m <= t.size_m.max() + 0.01);
    }
}

#[test]
fn the_model_free_detector_finds_every_preset_object() {
    let config = SimPreset::UnoccludedNearFar.config();
    let camera = SimCamera::new(&config).expect("preset is valid");
    let (frame, truth) = camera.capture_with_truth().expect("sim frame");
    let mut detector =
        pickcell::perception::model_free::ModelFreeSegmenter::new(Default::default()).expect("defaults");
    let found = pickcell::perception::Detector::detect(&mut detector, &frame).expect("detects");
    for o in truth.objects.iter().filter(|o| o.visible_pixels > 0) {
        let best_iou = found
            .iter()
            .map(|d| {
                let mut inter = 0usize;
                let mut union = 0usize;
                for v in 0..truth.height {
                    for u in 0..truth.width {
                        let t = truth.label_at(u, v) == Some(o.id as u16);
                        let m = d.mask.contains(u, v);
                        inter += usize::from(t && m);
                        union += usize::from(t || m);
                    }
                }
                inter as f64 / union.max(1) as f64
            })
            .fold(0.0f64, f64::max);
        assert!(best_iou > 0.8, "{:?} {}: best IoU {best_iou:.2}", o.class, o.id);
    }
    assert_eq!(camera.stats().delivered, 1);
}
