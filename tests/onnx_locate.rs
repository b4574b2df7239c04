//! The COCO-pretrained model through the whole chain: its masks select depth pixels that
//! localization turns into boxes of the objects' real size (a mug is about 8-12 cm across with
//! its handle and 8-10 cm tall; a bowl 12-20 cm across).
//!
//! Needs libonnxruntime (scripts/install_onnxruntime.sh) and the shared folder: skipped plainly
//! when either is missing, failed under CI.

use pickcell::config::{CameraConfig, Config};
use pickcell::perception::onnx::runtime;
use pickcell::pipeline::{Perception, build_camera, build_detector};

fn ci() -> bool {
    std::env::var("CI")
        .map(|v| v != "false" && v != "0")
        .unwrap_or(false)
}

#[test]
fn coco_masks_give_boxes_of_the_objects_size() {
    let Some(shared) = pickcell_camera::shared_data::shared_dir() else {
        return;
    };
    if let Err(e) = runtime::find_runtime(None) {
        assert!(!ci(), "{e}; CI must not skip");
        pickcell_camera::shared_data::say_skipped(&e.to_string());
        return;
    }
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/tabletop-onnx.toml"))
        .expect("config file")
        .replace("../../shared", &shared.display().to_string());
    let config = Config::parse(&text, std::path::Path::new("tabletop-onnx.toml")).expect("valid config");
    let detector = build_detector(&config.detector).expect("the COCO model loads");
    let mut perception = Perception::new(detector, &config).expect("perception");
    // (scene, class, largest extent range m)
    let cases = [
        ("blue_mug", "cup", 0.08..0.14),
        ("red_mug", "cup", 0.08..0.14),
        ("green_bowl", "bowl", 0.11..0.21),
        ("white_bowl", "bowl", 0.11..0.21),
    ];
    for (scene, class, range) in cases {
        let CameraConfig::Scenes(mut scenes) = config.camera.clone() else {
            panic!("scenes camera")
        };
        scenes.path = shared.join("data/rgbd/tabletop-realsense").join(scene);
        let camera = build_camera(&CameraConfig::Scenes(scenes)).expect("scene opens");
        let frame = camera.capture().expect("frame");
        let (_, report) = perception.process(&frame).expect("frame processes");
        let best = report
            .instances
            .iter()
            .filter(|i| i.class_name == class)
            .max_by(|a, b| a.score.total_cmp(&b.score))
            .unwrap_or_else(|| panic!("{scene}: no {class}"));
        let b = best
            .obb_in_camera
            .unwrap_or_else(|| panic!("{scene}: {class} has no box"));
        let longest = b.extents_m.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "{scene}: {class} {:.2}, box {:?} m, {} of {} points kept",
            best.score, b.extents_m, best.kept, best.points_in_mask
        );
        assert!(
            range.contains(&longest),
            "{scene}: {class} box {:?} m",
            b.extents_m
        );
        assert!(
            best.kept * 2 > best.points_in_mask,
            "{scene}: most mask points are the object's"
        );
    }
}
