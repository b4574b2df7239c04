//! `pickcell locate` end to end, as a user runs it: the embedded default, every shared
//! recording through its config, JSON output, overlay pictures, and the errors of bad configs
//! and bad recordings (each naming its file and key, nothing run).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use pickcell::config::Config;

fn pickcell() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pickcell"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn run(args: &[&str]) -> Output {
    pickcell().args(args).output().expect("the pickcell binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pickcell-locate-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// Parses `--json` output: one object per line.
fn frames(o: &Output) -> Vec<serde_json::Value> {
    stdout(o)
        .lines()
        .map(|l| serde_json::from_str(l).expect("each line is a JSON object"))
        .collect()
}

/// A config file for a shared recording, with the path rewritten to `$PICKCELL_SHARED` so the
/// test works wherever the shared folder is.
fn config_for(shared: &Path, file: &str, dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config").join(file))
        .expect("config file");
    let text = text.replace("../../shared", &shared.display().to_string());
    let path = dir.join(file);
    std::fs::write(&path, text).expect("write config");
    path
}

#[test]
fn embedded_default_locates_simulated_litter_and_draws_the_overlay() {
    let dir = temp_dir("default");
    let overlay = dir.join("sim.png");
    let o = run(&[
        "locate",
        "--json",
        "--overlay",
        overlay.to_str().expect("utf-8 path"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let frames = frames(&o);
    assert_eq!(frames.len(), 1);
    let instances = frames[0]["instances"].as_array().expect("instances");
    assert!(
        instances.len() >= 5,
        "found {} objects of the 8 simulated",
        instances.len()
    );
    let grasps = instances.iter().filter(|i| !i["grasp"].is_null()).count();
    assert!(grasps >= 4, "{grasps} grasps");
    for i in instances {
        // Every instance has either a grasp or a stated reason.
        assert!(
            !i["grasp"].is_null() || i["rejection"]["reason"].is_string(),
            "{i}"
        );
    }
    let png = std::fs::read(&overlay).expect("overlay written");
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn table_output_names_its_columns_and_counts_frames() {
    let o = run(&["locate"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("centre base (m)") && text.contains("rm%"), "{text}");
    assert!(text.contains("1 frame(s) processed, 0 skipped"), "{text}");
}

#[test]
fn the_tote_with_its_masks_gives_eight_boxes() {
    let Some(shared) = pickcell_camera::shared_data::shared_dir() else {
        return;
    };
    let dir = temp_dir("tote");
    let config = config_for(&shared, "tote.toml", &dir);
    let overlay = dir.join("tote.png");
    let o = run(&[
        "locate",
        "--config",
        config.to_str().expect("utf-8"),
        "--json",
        "--overlay",
        overlay.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let frames = frames(&o);
    assert_eq!(frames.len(), 1);
    let instances = frames[0]["instances"].as_array().expect("instances");
    assert_eq!(instances.len(), 8);
    let names: Vec<&str> = instances
        .iter()
        .map(|i| i["class_name"].as_str().expect("name"))
        .collect();
    assert!(
        names.contains(&"hanes_socks") && names.contains(&"mouse_traps"),
        "{names:?}"
    );
    for i in instances {
        let extents = i["obb_in_camera"]["extents_m"]
            .as_array()
            .expect("a box for every tote instance");
        let longest = extents
            .iter()
            .map(|e| e.as_f64().expect("number"))
            .fold(0.0, f64::max);
        // ARC 2017 items are 3-40 cm long.
        assert!(
            (0.03..0.45).contains(&longest),
            "{}: {longest} m",
            i["class_name"]
        );
        // The adaptive eps keeps at least 40 % of every mask (the rest lies more than 15 mm
        // from the kept part; see tests/geometry_tote.rs).
        let rate = i["removal_rate"].as_f64().expect("rate");
        assert!(rate <= 0.6, "{}: adaptive eps removes {rate}", i["class_name"]);
    }
    assert!(overlay.exists());
}

#[test]
fn every_shared_recording_runs_through_locate() {
    let Some(shared) = pickcell_camera::shared_data::shared_dir() else {
        return;
    };
    let dir = temp_dir("all");
    for (file, frames_expected) in [("tabletop.toml", 10), ("floor.toml", 2), ("d435-bag.toml", 2)] {
        let config = config_for(&shared, file, &dir);
        let o = run(&["locate", "--config", config.to_str().expect("utf-8"), "--json"]);
        assert!(o.status.success(), "{file}: {}", stderr(&o));
        let frames = frames(&o);
        assert_eq!(frames.len(), frames_expected, "{file}");
        for f in &frames {
            assert!(f["instances"].is_array(), "{file}: {f}");
        }
    }
    // The tabletop scenes hold one object on a table each: the model-free detector finds it.
    let config = config_for(&shared, "tabletop.toml", &dir);
    let o = run(&["locate", "--config", config.to_str().expect("utf-8"), "--json"]);
    for f in frames(&o) {
        let n = f["instances"].as_array().map_or(0, Vec::len);
        assert!(n >= 1, "{}: no object found", f["source"]);
    }
    // --scene with the same folder as the config, table output.
    let scene = shared.join("data/rgbd/floor-realsense");
    let o = run(&["locate", "--scene", scene.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("2 frame(s) processed"), "{}", stdout(&o));
}

#[test]
fn a_bad_config_stops_before_anything_runs_naming_file_and_key() {
    let dir = temp_dir("badcfg");
    let default = pickcell::config::EMBEDDED_DEFAULT;

    let unknown = dir.join("unknown.toml");
    std::fs::write(
        &unknown,
        default.replace("min_points = 30", "min_points = 30\nmin_pionts = 3"),
    )
    .expect("write");
    let o = run(&["locate", "--config", unknown.to_str().expect("utf-8")]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("unknown.toml") && err.contains("min_pionts"),
        "{err}"
    );
    assert!(stdout(&o).is_empty(), "nothing was located: {}", stdout(&o));

    // Several bad values: every one is reported, each with its key.
    let bad = dir.join("values.toml");
    let text = default
        .replace("max_opening_m = 0.085", "max_opening_m = -0.085")
        .replace("support_distance_m = 0.008", "support_distance_m = nan")
        .replace("min_m = [-0.20, -0.70, -0.05]", "min_m = [1.0, -0.70, -0.05]")
        .replace("max_tcp_speed_m_s = 0.5", "max_tcp_speed_m_s = -1.0");
    std::fs::write(&bad, text).expect("write");
    let e = Config::load(&bad).expect_err("invalid");
    let keys: Vec<&str> = e.problems.iter().map(|p| p.key.as_str()).collect();
    assert!(keys.contains(&"grasp.max_opening_m"), "{keys:?}");
    assert!(keys.contains(&"localization.support_distance_m"), "{keys:?}");
    assert!(keys.contains(&"grasp.workspace"), "{keys:?}");
    assert!(keys.contains(&"safety.speed.max_tcp_speed_m_s"), "{keys:?}");
    assert!(e.to_string().contains("values.toml"), "{e}");

    // A hand-eye matrix that is not a rotation.
    let skew = dir.join("skew.toml");
    std::fs::write(
        &skew,
        default.replace(
            "base_from_camera = { pose = [0.45, 0.15, 0.7, 2.8797932657906435, 0.0, 0.0] }",
            "base_from_camera = { rotation = [[1, 0, 0], [0, 2, 0], [0, 0, 1]], translation_m = [0, 0, 1] }",
        ),
    )
    .expect("write");
    let e = Config::load(&skew).expect_err("invalid");
    assert!(
        e.problems
            .iter()
            .any(|p| p.key == "hand_eye.base_from_camera" && p.message.contains("orthonormal")),
        "{e}"
    );

    // A missing file is named.
    let o = run(&["locate", "--config", "/nonexistent/cell.toml"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/cell.toml"), "{}", stderr(&o));
}

#[test]
fn bad_recordings_are_named_and_bad_frames_skipped() {
    let dir = temp_dir("badrec");
    // A scene folder without depth.png.
    let scene = dir.join("scene");
    std::fs::create_dir_all(&scene).expect("dir");
    std::fs::write(scene.join("camera.json"), r#"{"width": 4, "height": 2, "fx": 1, "fy": 1, "cx": 1, "cy": 1, "depth_scale_m": 0.001, "depth_aligned_to_color": true}"#).expect("write");
    let o = run(&["locate", "--scene", scene.to_str().expect("utf-8")]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("scene") && (err.contains("depth.png") || err.contains("color.png")),
        "{err}"
    );

    // A bag that is not a bag.
    let bag = dir.join("broken.bag");
    std::fs::write(&bag, b"#ROSBAG V2.0\n\x10\x00").expect("write");
    let o = run(&["locate", "--bag", bag.to_str().expect("utf-8")]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("broken.bag"), "{}", stderr(&o));

    // Two scenes, the second with all-zero depth: it is skipped and counted, the first is located.
    let Some(shared) = pickcell_camera::shared_data::shared_dir() else {
        return;
    };
    let two = dir.join("two");
    for (name, zero) in [("a_good", false), ("b_zero", true)] {
        let d = two.join(name);
        std::fs::create_dir_all(&d).expect("dir");
        let src = shared.join("data/rgbd/tabletop-realsense/blue_mug");
        for f in ["color.png", "camera.json"] {
            std::fs::copy(src.join(f), d.join(f)).expect("copy");
        }
        if zero {
            let mut encoder = png::Encoder::new(
                std::fs::File::create(d.join("depth.png")).expect("create"),
                640,
                480,
            );
            encoder.set_color(png::ColorType::Grayscale);
            encoder.set_depth(png::BitDepth::Sixteen);
            let mut w = encoder.write_header().expect("header");
            w.write_image_data(&vec![0u8; 640 * 480 * 2]).expect("zero depth");
        } else {
            std::fs::copy(src.join("depth.png"), d.join("depth.png")).expect("copy");
        }
    }
    let o = run(&["locate", "--scene", two.to_str().expect("utf-8")]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("1 frame(s) processed, 1 skipped"),
        "{}",
        stdout(&o)
    );
}
