//! The mask-file detector against the annotated tote scene and against label images written
//! here (16-bit labels, no class table, bad files).

mod perception_support;

use std::path::Path;

use perception_support::{load_scene, synthetic_frame, temp_dir, write_gray_png};
use pickcell::perception::mask_file::{
    MaskFileConfig, MaskFileDetector, MaskSource, masks_from_labels, read_instance_classes, read_label_image,
};
use pickcell::perception::{Detector, PerceptionError};
use pickcell_camera::Intrinsics;
use pickcell_camera::shared_data::shared_path;

fn small_intrinsics(width: u32, height: u32) -> Intrinsics {
    Intrinsics {
        width,
        height,
        fx: 100.0,
        fy: 100.0,
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
    }
}

#[test]
fn tote_masks_match_the_instance_table() {
    let Some(dir) = shared_path("data/rgbd/tote-instance-masks") else {
        return;
    };
    let frame = load_scene(&dir);
    let table: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("instances.json")).expect("read"))
            .expect("instances.json");
    let table = table.as_array().expect("array");

    let mut fixed = MaskFileDetector::fixed(dir.join("instance_label.png")).expect("load");
    let detections = fixed.detect(&frame).expect("detect");
    assert_eq!(fixed.name(), "mask_file");
    assert_eq!(detections.len(), 8);
    assert_eq!(table.len(), 8);
    for (det, entry) in detections.iter().zip(table) {
        assert_eq!(det.class_name, entry["class_name"].as_str().expect("name"));
        assert_eq!(u64::from(det.class_id), entry["class_id"].as_u64().expect("id"));
        // instances.json counts each instance's whole mask; the label image keeps one instance a
        // pixel, so an instance overlapped by a later one shows fewer pixels there, never more.
        assert!(det.mask.count() as u64 <= entry["pixels"].as_u64().expect("pixels"));
        assert_eq!(det.score, 1.0);
        assert_eq!((det.mask.frame_width, det.mask.frame_height), (640, 480));
        // instances.json gives [y1, x1, y2, x2]; ours is [x0, y0, x1, y1] with x1, y1 exclusive.
        let b: Vec<f64> = entry["bbox_y1x1y2x2"]
            .as_array()
            .expect("bbox")
            .iter()
            .map(|v| v.as_f64().expect("number"))
            .collect();
        let ours = det.bbox.map(f64::from);
        // The visible part lies inside the whole mask's box.
        assert!(
            ours[0] + 1.0 >= b[1] && ours[1] + 1.0 >= b[0],
            "{}: {ours:?} vs {b:?}",
            det.class_name
        );
        assert!(
            ours[2] <= b[3] + 1.0 && ours[3] <= b[2] + 1.0,
            "{}: {ours:?} vs {b:?}",
            det.class_name
        );
        // Every pixel of the roi is the mask's or someone else's, never lost.
        let r = det.mask.roi;
        assert!(r.x + r.w <= 640 && r.y + r.h <= 480);
    }
    // Pixel counts against a brute-force histogram of the label image.
    let image = read_label_image(&dir.join("instance_label.png")).expect("labels");
    let mut histogram = [0usize; 9];
    for &l in &image.labels {
        histogram[usize::from(l)] += 1;
    }
    let counts: Vec<usize> = detections.iter().map(|d| d.mask.count()).collect();
    assert_eq!(counts, histogram[1..].to_vec());
    // The two instances nothing overlaps keep their whole masks.
    assert_eq!(counts[3], 6560);
    assert_eq!(counts[7], 39832);
    // No pixel belongs to two instances.
    for (i, a) in detections.iter().enumerate() {
        for b in &detections[i + 1..] {
            assert!(a.mask.pixels().all(|(x, y)| !b.mask.contains(x, y)));
        }
    }

    // Beside the frame: the same answer from the frame's source folder.
    let mut beside = MaskFileDetector::beside_frame();
    assert_eq!(beside.detect(&frame).expect("detect beside"), detections);
    // A second frame from the same folder reuses what was loaded and still agrees.
    assert_eq!(beside.detect(&frame).expect("detect again"), detections);
}

#[test]
fn label_image_of_the_wrong_size_is_an_error_naming_the_file() {
    let Some(dir) = shared_path("data/rgbd/tote-instance-masks") else {
        return;
    };
    let label = dir.join("instance_label.png");
    let mut detector = MaskFileDetector::fixed(&label).expect("load");
    let frame = synthetic_frame(small_intrinsics(320, 240), vec![0; 320 * 240], 0.001);
    match detector.detect(&frame) {
        Err(err @ PerceptionError::File { .. }) => {
            let text = err.to_string();
            assert!(text.contains("instance_label.png"), "{text}");
            assert!(text.contains("640x480") && text.contains("320x240"), "{text}");
        }
        other => panic!("expected a file error, got {other:?}"),
    }
}

#[test]
fn sixteen_bit_labels_without_a_class_table_are_objects() {
    let dir = temp_dir("mask16");
    let (w, h) = (40u32, 30u32);
    let mut labels = vec![0u16; (w * h) as usize];
    // Instance 300 is a 10x5 block, instance 7 an L of 3 pixels, 1000 a single pixel.
    for y in 2..7 {
        for x in 20..30 {
            labels[(y * w + x) as usize] = 300;
        }
    }
    for (x, y) in [(1u32, 1u32), (1, 2), (2, 2)] {
        labels[(y * w + x) as usize] = 7;
    }
    labels[(29 * w + 39) as usize] = 1000;
    let path = dir.join("instance_label.png");
    write_gray_png(&path, w, h, &labels, true);

    let image = read_label_image(&path).expect("read");
    assert_eq!((image.width, image.height), (w, h));
    assert_eq!(image.labels, labels);

    let mut detector = MaskFileDetector::fixed(&path).expect("load");
    let frame = synthetic_frame(small_intrinsics(w, h), vec![0; (w * h) as usize], 0.001);
    let dets = detector.detect(&frame).expect("detect");
    let summary: Vec<(String, u32, usize, [f32; 4])> = dets
        .iter()
        .map(|d| (d.class_name.clone(), d.class_id, d.mask.count(), d.bbox))
        .collect();
    assert_eq!(
        summary,
        vec![
            ("object".to_owned(), 0, 3, [1.0, 1.0, 3.0, 3.0]),
            ("object".to_owned(), 0, 50, [20.0, 2.0, 30.0, 7.0]),
            ("object".to_owned(), 0, 1, [39.0, 29.0, 40.0, 30.0]),
        ]
    );
    assert!(dets[0].mask.contains(1, 1) && !dets[0].mask.contains(2, 1));
}

#[test]
fn eight_bit_labels_round_trip_through_masks() {
    let dir = temp_dir("mask8");
    let (w, h) = (16u32, 9u32);
    let labels: Vec<u16> = (0..w * h).map(|i| ((i * 7) % 5) as u16).collect();
    let path = dir.join("labels.png");
    write_gray_png(&path, w, h, &labels, false);
    let image = read_label_image(&path).expect("read");
    let masks = masks_from_labels(&image);
    assert_eq!(
        masks.iter().map(|(l, _)| *l).collect::<Vec<_>>(),
        vec![1, 2, 3, 4]
    );
    // Brute force: every pixel is in exactly the mask of its label.
    for y in 0..h {
        for x in 0..w {
            let label = labels[(y * w + x) as usize];
            for (l, mask) in &masks {
                assert_eq!(mask.contains(x, y), *l == label, "pixel ({x}, {y})");
            }
        }
    }
}

#[test]
fn class_table_beside_the_labels_names_instances_and_unknown_ones_are_objects() {
    let dir = temp_dir("classes");
    let (w, h) = (8u32, 4u32);
    let mut labels = vec![0u16; (w * h) as usize];
    labels[0] = 2;
    labels[5] = 5;
    write_gray_png(&dir.join("instance_label.png"), w, h, &labels, false);
    std::fs::write(
        dir.join("instances.json"),
        r#"[{"instance": 2, "class_id": 11, "class_name": "can", "pixels": 1}, {"instance": 9, "class_name": "ghost"}]"#,
    )
    .expect("write table");
    let classes = read_instance_classes(&dir.join("instances.json")).expect("table");
    assert_eq!(classes.len(), 2);
    assert_eq!(classes[&9].class_id, 0);

    let mut detector = MaskFileDetector::beside_frame();
    let mut frame = synthetic_frame(small_intrinsics(w, h), vec![0; (w * h) as usize], 0.001);
    frame.source = Some(dir.clone());
    let dets = detector.detect(&frame).expect("detect");
    let names: Vec<(&str, u32)> = dets.iter().map(|d| (d.class_name.as_str(), d.class_id)).collect();
    assert_eq!(names, vec![("can", 11), ("object", 0)]);
}

fn expect_file_error(result: Result<MaskFileDetector, PerceptionError>, file: &Path, needle: &str) {
    match result {
        Err(err @ PerceptionError::File { .. }) => {
            let text = err.to_string();
            assert!(text.contains(&*file.to_string_lossy()), "{text}");
            assert!(text.contains(needle), "{text} should say {needle}");
        }
        other => panic!("expected a file error for {}, got {other:?}", file.display()),
    }
}

#[test]
fn bad_files_are_errors_naming_them() {
    let dir = temp_dir("badfiles");
    let missing = dir.join("nope.png");
    expect_file_error(MaskFileDetector::fixed(&missing), &missing, "cannot open");

    let garbage = dir.join("garbage.png");
    std::fs::write(&garbage, b"this is not a png").expect("write");
    expect_file_error(MaskFileDetector::fixed(&garbage), &garbage, "PNG");

    // An RGB image is not a label image.
    let rgb = dir.join("rgb.png");
    {
        let file = std::fs::File::create(&rgb).expect("create");
        let mut enc = png::Encoder::new(file, 2, 2);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().expect("header");
        writer.write_image_data(&[0; 12]).expect("data");
    }
    expect_file_error(MaskFileDetector::fixed(&rgb), &rgb, "grayscale");

    // A malformed instances.json beside a good label image names the table.
    let sub = dir.join("scene");
    std::fs::create_dir_all(&sub).expect("mkdir");
    write_gray_png(&sub.join("instance_label.png"), 2, 2, &[0, 1, 1, 0], false);
    let table = sub.join("instances.json");
    std::fs::write(&table, r#"{"instance": 1}"#).expect("write");
    expect_file_error(
        MaskFileDetector::fixed(sub.join("instance_label.png")),
        &table,
        "instance table",
    );
    std::fs::write(
        &table,
        r#"[{"instance": 1, "class_name": "a"}, {"instance": 1, "class_name": "b"}]"#,
    )
    .expect("write");
    expect_file_error(
        MaskFileDetector::fixed(sub.join("instance_label.png")),
        &table,
        "twice",
    );
}

#[test]
fn frame_without_a_source_is_a_bad_frame_for_beside_frame() {
    let mut detector = MaskFileDetector::beside_frame();
    let frame = synthetic_frame(small_intrinsics(4, 4), vec![0; 16], 0.001);
    assert!(matches!(
        detector.detect(&frame),
        Err(PerceptionError::BadFrame { seq: 7, .. })
    ));
    // A source folder without a label image names the file it looked for.
    let dir = temp_dir("nolabels");
    let mut frame = frame;
    frame.source = Some(dir.clone());
    match detector.detect(&frame) {
        Err(err) => assert!(err.to_string().contains("instance_label.png"), "{err}"),
        Ok(d) => panic!("expected an error, got {} detections", d.len()),
    }
}

#[test]
fn label_path_beside_a_bag_message_is_in_the_bag_folder() {
    let p = MaskFileDetector::label_path_beside(Path::new("/data/run1/scene.bag#42"));
    assert_eq!(p, Path::new("/data/run1/instance_label.png"));
}

#[test]
fn config_chooses_the_source_and_refuses_unknown_keys() {
    let beside: MaskFileConfig = toml::from_str("").expect("empty table");
    let detector = MaskFileDetector::from_config(&beside).expect("beside");
    assert_eq!(detector.source(), &MaskSource::BesideFrame);
    let dir = temp_dir("maskconfig");
    let path = dir.join("instance_label.png");
    write_gray_png(&path, 2, 2, &[0, 1, 0, 0], false);
    let fixed: MaskFileConfig =
        toml::from_str(&format!("label_path = {:?}", path.to_string_lossy())).expect("path");
    let detector = MaskFileDetector::from_config(&fixed).expect("fixed");
    assert_eq!(detector.source(), &MaskSource::Fixed(path));
    assert!(toml::from_str::<MaskFileConfig>("path = \"x.png\"").is_err());
    let missing = MaskFileConfig {
        label_path: Some(dir.join("missing.png")),
    };
    assert!(MaskFileDetector::from_config(&missing).is_err());
}
