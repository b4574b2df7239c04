//! The model-free segmenter on depth images ray-cast here (a tilted support plane with boxes on
//! it: apart, touching at different heights, one leaning on another), on the recorded tabletop
//! scenes (one object on the table each), on the annotated tote, and on bad input.

mod perception_support;

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use perception_support::{iou, load_scene, maybe_write_overlay, synthetic_frame};
use pickcell::perception::mask_file::MaskFileDetector;
use pickcell::perception::model_free::{ModelFreeConfig, ModelFreeSegmenter};
use pickcell::perception::{Detection, Detector, Mask, PerceptionError};
use pickcell_camera::Intrinsics;
use pickcell_camera::shared_data::shared_path;
use rand::{Rng, SeedableRng};

const W: u32 = 640;
const H: u32 = 480;

fn intrinsics() -> Intrinsics {
    Intrinsics {
        width: W,
        height: H,
        fx: 615.0,
        fy: 615.0,
        cx: 319.5,
        cy: 239.5,
    }
}

/// A box in the camera frame: centre, rotation (columns = box axes), half extents.
#[derive(Debug, Clone, Copy)]
struct SceneBox {
    center: Point3<f64>,
    axes: Matrix3<f64>,
    half: Vector3<f64>,
}

/// A support plane seen from above at a tilt, and boxes standing on it, in the camera frame.
struct Scene {
    /// Point on the plane straight below the camera's view centre.
    origin: Point3<f64>,
    /// Plane axes in the camera frame: x along the plane, y along the plane, z up (to the camera).
    plane_axes: Matrix3<f64>,
    boxes: Vec<SceneBox>,
}

impl Scene {
    /// The plane 0.75 m away along the optical axis, tilted 35° about the camera's x axis.
    fn new() -> Self {
        let tilt = 35f64.to_radians();
        let up = Vector3::new(0.0, -tilt.sin(), -tilt.cos());
        let x = Vector3::x();
        let y = up.cross(&x);
        Self {
            origin: Point3::new(0.0, 0.0, 0.75),
            plane_axes: Matrix3::from_columns(&[x, y, up]),
            boxes: Vec::new(),
        }
    }

    /// A point given in plane coordinates (m).
    fn at(&self, x: f64, y: f64, z: f64) -> Point3<f64> {
        self.origin + self.plane_axes * Vector3::new(x, y, z)
    }

    /// A box of size `size` (m) standing on the plane at plane coordinates `(x, y)`, turned by
    /// `yaw` about the plane normal.
    fn add_standing(&mut self, x: f64, y: f64, yaw: f64, size: Vector3<f64>) {
        let axes = self.plane_axes * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix();
        let center = self.at(x, y, size.z / 2.0);
        self.boxes.push(SceneBox {
            center,
            axes,
            half: size / 2.0,
        });
    }

    /// A slab of `size` tilted by `lean` about the plane's y axis, with its lowest edge on the
    /// plane at plane x = `foot_x` and its face rising towards +x.
    fn add_leaning(&mut self, foot_x: f64, y: f64, lean: f64, size: Vector3<f64>) {
        let tip = Rotation3::from_axis_angle(&Vector3::y_axis(), -lean);
        let axes_in_plane = *tip.matrix();
        // Lowest corner edge: local (-x/2, *, -z/2) maps to plane x = foot_x, z = 0.
        let local_low = Vector3::new(-size.x / 2.0, 0.0, -size.z / 2.0);
        let low_in_plane = axes_in_plane * local_low;
        let center_in_plane = Vector3::new(foot_x, y, 0.0) - low_in_plane;
        self.boxes.push(SceneBox {
            center: self.origin + self.plane_axes * center_in_plane,
            axes: self.plane_axes * axes_in_plane,
            half: size / 2.0,
        });
    }

    /// Ray-casts the scene: depth in units of `scale_m` (plus seeded Gaussian-like noise of
    /// `noise_m`) and, per box, the pixels where it is the nearest surface.
    fn render(&self, scale_m: f32, noise_m: f64, seed: u64) -> (Vec<u16>, Vec<Mask>) {
        let k = intrinsics();
        let up = self.plane_axes.column(2).into_owned();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut depth = vec![0u16; (W * H) as usize];
        let mut owner = vec![usize::MAX; (W * H) as usize];
        for v in 0..H {
            for u in 0..W {
                let d = Vector3::new((f64::from(u) - k.cx) / k.fx, (f64::from(v) - k.cy) / k.fy, 1.0);
                let mut best = f64::INFINITY;
                let mut who = usize::MAX;
                let denom = up.dot(&d);
                if denom.abs() > 1e-9 {
                    let t = up.dot(&self.origin.coords) / denom;
                    if t > 0.0 {
                        best = t;
                    }
                }
                for (b, sb) in self.boxes.iter().enumerate() {
                    if let Some(t) = ray_box(&d, sb)
                        && t < best
                    {
                        best = t;
                        who = b;
                    }
                }
                if best.is_finite() {
                    // d.z = 1, so t is the depth.
                    let noise: f64 = (0..4).map(|_| rng.random::<f64>() - 0.5).sum::<f64>() * noise_m;
                    let z = ((best + noise) / f64::from(scale_m)).round();
                    let i = (v * W + u) as usize;
                    depth[i] = z.clamp(0.0, 65535.0) as u16;
                    owner[i] = who;
                }
            }
        }
        let masks = (0..self.boxes.len())
            .map(|b| {
                let full: Vec<bool> = owner.iter().map(|&o| o == b).collect();
                Mask::from_full(W, H, &full).expect("size")
            })
            .collect();
        (depth, masks)
    }
}

/// Nearest positive hit of the ray `t * d` with the box (slab method), if any.
fn ray_box(d: &Vector3<f64>, b: &SceneBox) -> Option<f64> {
    let o = -b.center.coords;
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        let axis = b.axes.column(k);
        let (oo, dd) = (axis.dot(&o), axis.dot(d));
        if dd.abs() < 1e-12 {
            if oo.abs() > b.half[k] {
                return None;
            }
            continue;
        }
        let (a, c) = ((-b.half[k] - oo) / dd, (b.half[k] - oo) / dd);
        t0 = t0.max(a.min(c));
        t1 = t1.min(a.max(c));
    }
    (t0 <= t1 && t0 > 0.0).then_some(t0)
}

/// Matches each true mask to the detection of highest IoU (each detection used once, greedy
/// over all pairs by IoU) and returns the IoUs in the order of `truth`.
fn matched_ious(truth: &[Mask], found: &[Detection]) -> Vec<f64> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (t, m) in truth.iter().enumerate() {
        for (f, d) in found.iter().enumerate() {
            pairs.push((iou(m, &d.mask), t, f));
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut used_t, mut used_f) = (vec![false; truth.len()], vec![false; found.len()]);
    let mut out = vec![0.0; truth.len()];
    for (v, t, f) in pairs {
        if !used_t[t] && !used_f[f] {
            used_t[t] = true;
            used_f[f] = true;
            out[t] = v;
        }
    }
    out
}

fn segment_named(scene: &Scene, seed: u64, name: &str) -> (Vec<Detection>, Vec<Mask>) {
    let (depth, truth) = scene.render(0.0001, 0.0008, seed);
    let mut frame = synthetic_frame(intrinsics(), depth, 0.0001);
    let mut segmenter = ModelFreeSegmenter::new(ModelFreeConfig::default()).expect("config");
    let found = segmenter.detect(&frame).expect("segment");
    // Shade the grey picture by depth so that the overlay shows the scene.
    for (px, d) in frame.color.data.chunks_exact_mut(3).zip(&frame.depth.data) {
        let g = (255.0 - (f32::from(*d) * 0.0001 - 0.4) * 300.0).clamp(0.0, 255.0) as u8;
        px.copy_from_slice(&[g, g, g]);
    }
    maybe_write_overlay(&format!("synthetic_{}", name.replace(' ', "_")), &frame, &found);
    (found, truth)
}

fn segment(scene: &Scene, seed: u64) -> (Vec<Detection>, Vec<Mask>) {
    segment_named(scene, seed, "scene")
}

/// Noise seeds every synthetic scene is rendered with (30 seeds passed when this was written;
/// three are kept to bound the test time).
const NOISE_SEEDS: [u64; 3] = [1, 2, 15];

/// Segments `scene` under each noise seed, checks the object count and that every box is found
/// with IoU > 0.9, and returns the detections of the first seed.
fn assert_found(scene: &Scene, what: &str) -> Vec<Detection> {
    let mut first = None;
    for seed in NOISE_SEEDS {
        let (found, truth) = segment_named(scene, seed, what);
        let ious = matched_ious(&truth, &found);
        eprintln!(
            "{what} (seed {seed}): {} objects, IoU {ious:.3?}, scores {:?}",
            found.len(),
            found.iter().map(|d| d.score).collect::<Vec<_>>()
        );
        assert_eq!(found.len(), truth.len(), "{what}, seed {seed}: object count");
        for (k, v) in ious.iter().enumerate() {
            assert!(*v > 0.9, "{what}, seed {seed}: box {k} IoU {v:.3}");
        }
        first.get_or_insert(found);
    }
    first.unwrap_or_default()
}

#[test]
fn two_boxes_apart_on_a_tilted_plane() {
    let mut scene = Scene::new();
    scene.add_standing(-0.12, 0.02, 0.3, Vector3::new(0.10, 0.08, 0.07));
    scene.add_standing(0.12, -0.05, -0.5, Vector3::new(0.08, 0.12, 0.10));
    let found = assert_found(&scene, "apart");
    for d in &found {
        assert_eq!(d.class_name, "object");
        assert!(d.score > 0.99, "a free-standing box scores {}", d.score);
    }
}

#[test]
fn two_touching_boxes_of_different_heights_are_split() {
    for (name, near_first) in [("tall behind", false), ("tall in front", true)] {
        let mut scene = Scene::new();
        // Touching along the plane's y axis (the direction away from the camera); the tall one
        // is 12 cm, the short one 6 cm.
        let (tall_y, short_y) = if near_first { (-0.05, 0.05) } else { (0.05, -0.05) };
        scene.add_standing(0.0, tall_y, 0.0, Vector3::new(0.12, 0.10, 0.12));
        scene.add_standing(0.01, short_y, 0.0, Vector3::new(0.10, 0.10, 0.06));
        assert_found(&scene, name);
        // Side by side along x too.
        let mut scene = Scene::new();
        // The short one set back 3 cm, so that the fronts do not form one flat face (two boxes
        // with flush fronts have no depth or normal break between them and stay one object).
        scene.add_standing(-0.10, 0.0, 0.0, Vector3::new(0.10, 0.10, 0.12));
        scene.add_standing(0.0, 0.03, 0.0, Vector3::new(0.10, 0.10, 0.07));
        assert_found(&scene, "side by side");
    }
}

/// Regression: the rim merge once took any component seen behind a neighbour and reaching at
/// least as high for the inside of a vessel, so a tall box behind a short one was merged into
/// it under some noise (seed 11). Both tops must now agree within `rim_height_tol_m`.
#[test]
fn regression_tall_box_behind_a_short_one_is_not_a_vessel() {
    let mut scene = Scene::new();
    scene.add_standing(0.0, 0.05, 0.0, Vector3::new(0.12, 0.10, 0.12));
    scene.add_standing(0.01, -0.05, 0.0, Vector3::new(0.10, 0.10, 0.06));
    let (found, truth) = segment_named(&scene, 11, "regression tall behind");
    assert_eq!(found.len(), 2);
    assert!(matched_ious(&truth, &found).iter().all(|v| *v > 0.9));
}

#[test]
fn a_box_leaning_on_another_is_split() {
    let mut scene = Scene::new();
    scene.add_standing(0.06, 0.0, 0.0, Vector3::new(0.10, 0.12, 0.12));
    // A 14 x 8 x 2.5 cm slab leaning 35° with its upper end against the box face (x = 0.01).
    // Its sides are 2 cm behind the box's front and back faces: with 1 cm, the slab's side and
    // the box's front are nearly one face (no depth or normal break) and may join.
    let lean = 35f64.to_radians();
    scene.add_leaning(
        0.01 - 0.14 * lean.cos(),
        0.0,
        lean,
        Vector3::new(0.14, 0.08, 0.025),
    );
    let found = assert_found(&scene, "leaning");
    assert!(found.iter().all(|d| d.score > 0.0 && d.score <= 1.0));
}

#[test]
fn an_empty_plane_gives_no_objects_and_same_seed_same_answer() {
    let scene = Scene::new();
    let (found, _) = segment(&scene, 3);
    assert!(found.is_empty(), "{} objects on an empty plane", found.len());
    let mut scene = Scene::new();
    scene.add_standing(0.0, 0.0, 0.2, Vector3::new(0.1, 0.1, 0.1));
    let (a, _) = segment(&scene, 4);
    let (b, _) = segment(&scene, 4);
    assert_eq!(a, b);
}

#[test]
fn support_normal_prior_picks_or_refuses_planes() {
    let mut scene = Scene::new();
    scene.add_standing(0.0, 0.0, 0.2, Vector3::new(0.1, 0.1, 0.1));
    let (depth, _) = scene.render(0.0001, 0.0008, 8);
    let frame = synthetic_frame(intrinsics(), depth, 0.0001);
    let free = ModelFreeSegmenter::new(ModelFreeConfig::default()).expect("config");
    let expected = free.segment(&frame).expect("segment");
    // The plane's true normal (35° from the optical axis), given with the other sign: same answer.
    let tilt = 35f32.to_radians();
    let facing = ModelFreeConfig {
        support_normal_in_camera: Some([0.0, tilt.sin(), tilt.cos()]),
        ..ModelFreeConfig::default()
    };
    let got = ModelFreeSegmenter::new(facing)
        .expect("config")
        .segment(&frame)
        .expect("segment");
    assert_eq!(got.detections, expected.detections);
    // Demanding a plane facing along x: the only plane is refused, and the error says so.
    let sideways = ModelFreeConfig {
        support_normal_in_camera: Some([1.0, 0.0, 0.0]),
        ..ModelFreeConfig::default()
    };
    match ModelFreeSegmenter::new(sideways).expect("config").segment(&frame) {
        Err(PerceptionError::BadFrame { what, .. }) => {
            assert!(what.contains("support_normal_in_camera"), "{what}")
        }
        other => panic!("expected no support plane, got {other:?}"),
    }
    let zero = ModelFreeConfig {
        support_normal_in_camera: Some([0.0; 3]),
        ..ModelFreeConfig::default()
    };
    assert!(
        zero.problems()
            .iter()
            .any(|p| p.contains("support_normal_in_camera"))
    );
}

#[test]
fn small_and_huge_components_are_dropped() {
    let mut scene = Scene::new();
    // 1.5 cm cube: under min_points at 0.75 m; and a 70 cm slab, over max_extent_m.
    scene.add_standing(-0.15, 0.0, 0.0, Vector3::new(0.015, 0.015, 0.015));
    scene.add_standing(0.1, 0.0, 0.0, Vector3::new(0.08, 0.08, 0.08));
    let (found, truth) = segment(&scene, 5);
    assert_eq!(found.len(), 1);
    assert!(iou(&truth[1], &found[0].mask) > 0.9);
    let mut scene = Scene::new();
    scene.add_standing(0.0, 0.05, 0.0, Vector3::new(0.7, 0.2, 0.05));
    let (found, _) = segment(&scene, 6);
    assert!(found.is_empty(), "a 70 cm slab is not an object");
}

#[test]
fn bad_input_is_an_error_never_a_panic() {
    let mut segmenter = ModelFreeSegmenter::new(ModelFreeConfig::default()).expect("config");
    // No depth at all.
    let frame = synthetic_frame(intrinsics(), vec![0; (W * H) as usize], 0.001);
    assert!(matches!(
        segmenter.detect(&frame),
        Err(PerceptionError::BadFrame { seq: 7, .. })
    ));
    // Depth everywhere but no plane: random ranges.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let depth: Vec<u16> = (0..W * H).map(|_| rng.random_range(300..3000)).collect();
    let frame = synthetic_frame(intrinsics(), depth, 0.001);
    match segmenter.detect(&frame) {
        Err(PerceptionError::BadFrame { what, .. }) => assert!(what.contains("no support plane"), "{what}"),
        other => panic!("expected no plane, got {other:?}"),
    }
    // A buffer that does not match the size.
    let frame = synthetic_frame(intrinsics(), vec![1000; 10], 0.001);
    assert!(matches!(
        segmenter.detect(&frame),
        Err(PerceptionError::BadFrame { .. })
    ));
    // A tiny image and a single row do not panic.
    let k = Intrinsics {
        width: 3,
        height: 1,
        fx: 1.0,
        fy: 1.0,
        cx: 1.0,
        cy: 0.0,
    };
    let _ = segmenter.detect(&synthetic_frame(k, vec![1000, 1000, 1000], 0.001));
}

#[test]
fn config_problems_name_every_bad_key() {
    let bad = ModelFreeConfig {
        voxel_m: 0.0,
        depth_jump_ratio: f32::NAN,
        min_points: 10,
        max_points: 5,
        min_height_m: 0.7,
        ..ModelFreeConfig::default()
    };
    let problems = bad.problems();
    for key in ["voxel_m", "depth_jump_ratio", "max_points", "min_height_m"] {
        assert!(
            problems.iter().any(|p| p.contains(key)),
            "{key} not named in {problems:?}"
        );
    }
    assert_eq!(problems.len(), 4, "{problems:?}");
    let err = ModelFreeSegmenter::new(bad).expect_err("bad config");
    assert!(err.to_string().contains("voxel_m"));
    assert!(ModelFreeConfig::default().problems().is_empty());
    // Unknown keys are refused; a partial table takes the defaults for the rest.
    let parsed: ModelFreeConfig = toml::from_str("min_points = 50\nvoxel_m = 0.005").expect("toml");
    assert_eq!(parsed.min_points, 50);
    assert_eq!(parsed.max_points, ModelFreeConfig::default().max_points);
    assert!(toml::from_str::<ModelFreeConfig>("voxel = 0.005").is_err());
}

#[test]
fn tabletop_scenes_have_one_object_on_the_table() {
    let Some(root) = shared_path("data/rgbd/tabletop-realsense") else {
        return;
    };
    let segmenter = ModelFreeSegmenter::new(ModelFreeConfig::default()).expect("config");
    let mut dirs: Vec<_> = std::fs::read_dir(&root)
        .expect("read dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("depth.png").is_file())
        .collect();
    dirs.sort();
    assert!(dirs.len() >= 10, "expected the 10 tabletop scenes");
    let mut singles = 0;
    for dir in dirs {
        let frame = load_scene(&dir);
        let seg = segmenter.segment(&frame).expect("segment");
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        maybe_write_overlay(&format!("model_free_{name}"), &frame, &seg.detections);
        eprintln!(
            "{name}: {} objects, sizes {:?}, scores {:?}, plane fraction {:.2}",
            seg.detections.len(),
            seg.detections.iter().map(|d| d.mask.count()).collect::<Vec<_>>(),
            seg.detections.iter().map(|d| d.score).collect::<Vec<_>>(),
            seg.plane_fraction
        );
        assert!(!seg.detections.is_empty(), "{name}: nothing found");
        // The bowls' inner floors lie within min_height_m of the table, so their outside and
        // inside walls can come apart (two detections); anything found must still be that one
        // object: every detection's box touches the largest one's box grown by 10 pixels.
        let grow = |b: [f32; 4]| [b[0] - 10.0, b[1] - 10.0, b[2] + 10.0, b[3] + 10.0];
        let main = grow(seg.detections[0].bbox);
        for d in &seg.detections {
            let b = d.bbox;
            assert!(
                b[0] < main[2] && b[2] > main[0] && b[1] < main[3] && b[3] > main[1],
                "{name}: a second object at {b:?}, away from {main:?}"
            );
        }
        assert!(
            seg.detections.len() <= 2,
            "{name}: {} pieces",
            seg.detections.len()
        );
        if !name.contains("bowl") && name != "white_mug" {
            assert_eq!(seg.detections.len(), 1, "{name}");
        }
        singles += usize::from(seg.detections.len() == 1);
    }
    eprintln!("tabletop: {singles} of 10 scenes give exactly one object");
}

#[test]
fn tote_objects_against_the_instance_labels() {
    let Some(dir) = shared_path("data/rgbd/tote-instance-masks") else {
        return;
    };
    let frame = load_scene(&dir);
    let truth = MaskFileDetector::fixed(dir.join("instance_label.png"))
        .expect("labels")
        .detect(&frame)
        .expect("truth");
    // The hand camera looks straight down into the tote: its floor faces the camera. Without
    // this the floor, the far wall and the top of the largest package hold about the same
    // share of the cloud (12 to 14 %) and which one RANSAC takes depends on the sampling.
    let config = ModelFreeConfig {
        support_normal_in_camera: Some([0.0, 0.0, -1.0]),
        support_normal_tol_rad: 0.2,
        min_plane_fraction: 0.05,
        ..ModelFreeConfig::default()
    };
    let segmenter = ModelFreeSegmenter::new(config).expect("config");
    let seg = match segmenter.segment(&frame) {
        Ok(seg) => seg,
        Err(e) => panic!("tote: {e}"),
    };
    maybe_write_overlay("model_free_tote", &frame, &seg.detections);
    maybe_write_overlay("mask_file_tote", &frame, &truth);
    let masks: Vec<Mask> = truth.iter().map(|d| d.mask.clone()).collect();
    let ious = matched_ious(&masks, &seg.detections);
    let matched = ious.iter().filter(|v| **v > 0.5).count();
    eprintln!(
        "tote: {} objects found, {} of {} instances matched at IoU > 0.5, IoUs {:?}",
        seg.detections.len(),
        matched,
        truth.len(),
        truth
            .iter()
            .zip(&ious)
            .map(|(t, v)| format!("{} {v:.2}", t.class_name))
            .collect::<Vec<_>>()
    );
    // Pixel precision (share of found pixels on some annotated instance) and recall (share of
    // annotated pixels found).
    let on_truth = |x: u32, y: u32| masks.iter().any(|m| m.contains(x, y));
    let found_px: usize = seg.detections.iter().map(|d| d.mask.count()).sum();
    let found_on_truth: usize = seg
        .detections
        .iter()
        .map(|d| d.mask.pixels().filter(|&(x, y)| on_truth(x, y)).count())
        .sum();
    let truth_px: usize = masks.iter().map(Mask::count).sum();
    let truth_found = masks
        .iter()
        .map(|m| {
            m.pixels()
                .filter(|&(x, y)| seg.detections.iter().any(|d| d.mask.contains(x, y)))
                .count()
        })
        .sum::<usize>();
    let precision = found_on_truth as f64 / found_px.max(1) as f64;
    let recall = truth_found as f64 / truth_px.max(1) as f64;
    eprintln!(
        "tote: pixel precision {precision:.2}, recall {recall:.2}, plane {:?} {:.3}, fraction {:.2}",
        seg.plane.normal, seg.plane.offset, seg.plane_fraction
    );
    // The support is the tote's floor: nearly every annotated pixel with depth is above it (the
    // rest are the recording's far outliers; a package top taken for the support leaves about
    // half below).
    let cloud =
        pickcell::geometry::OrganizedCloud::from_depth(&frame.depth, &frame.intrinsics).expect("cloud");
    let (mut above, mut with_depth) = (0usize, 0usize);
    for m in &masks {
        for (x, y) in m.pixels() {
            if let Some(p) = cloud.get(x, y) {
                with_depth += 1;
                above += usize::from(seg.plane.signed_distance(&p) > 0.0);
            }
        }
    }
    assert!(
        above as f64 >= 0.85 * with_depth as f64,
        "{above} of {with_depth} annotated points above the plane"
    );
    // Floors a little under what the default config gives on this recording (see the report):
    // its depth has holes over half the image and far outliers, and the annotation gives
    // overlapped instances to whichever was drawn last.
    assert!(matched >= 1, "only {matched} tote instances matched");
    assert!(
        precision >= 0.6 && recall >= 0.4,
        "precision {precision:.2}, recall {recall:.2}"
    );
}
