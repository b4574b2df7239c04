//! Scene-folder playback: the shared recordings (order, pixels, intrinsics, source folder),
//! pacing and looping on a manual clock, and bad scene folders built in temp dirs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use nalgebra::{Isometry3, Vector3};
use pickcell_camera::recorded::{
    ManualClock, SceneCameraJson, ScenesCamera, ScenesConfig, TransformJson, align_depth_to_color,
};
use pickcell_camera::shared_data::shared_path;
use pickcell_camera::{Camera, CameraError};
use pickcell_camera::{DepthImage, Intrinsics};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A fresh, empty folder in the temp folder.
fn temp_dir(name: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("pickcell-scenes-{}-{n}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

fn config(path: &Path, fps: Option<f64>, looping: bool) -> ScenesConfig {
    ScenesConfig {
        path: path.to_path_buf(),
        fps,
        looping,
    }
}

fn open(path: &Path) -> Result<ScenesCamera, CameraError> {
    ScenesCamera::open_with_clock(&config(path, None, false), Arc::new(ManualClock::new()))
}

/// Decodes a PNG with no transformations: (width, height, color type, bit depth, bytes).
fn png_raw(path: &Path) -> (u32, u32, png::ColorType, png::BitDepth, Vec<u8>) {
    let file = std::fs::File::open(path).expect("png opens");
    let decoder = png::Decoder::new(std::io::BufReader::new(file));
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let out = reader.next_frame(&mut buf).expect("png data");
    buf.truncate(out.buffer_size());
    (out.width, out.height, out.color_type, out.bit_depth, buf)
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    ct: png::ColorType,
    bd: png::BitDepth,
    data: &[u8],
    palette: Option<&[u8]>,
) {
    let file = std::fs::File::create(path).expect("create png");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(ct);
    enc.set_depth(bd);
    if let Some(p) = palette {
        enc.set_palette(p.to_vec());
    }
    let mut writer = enc.write_header().expect("png header");
    writer.write_image_data(data).expect("png data");
}

const W: u32 = 6;
const H: u32 = 4;

fn camera_json(w: u32, h: u32, fx: &str, aligned: bool) -> String {
    format!(
        r#"{{"width": {w}, "height": {h}, "fx": {fx}, "fy": 5.0, "cx": 2.5, "cy": 1.5,
            "depth_scale_m": 0.001, "depth_aligned_to_color": {aligned},
            "sensor": "test", "license": "MIT", "instance_masks": "none"}}"#
    )
}

fn rgb(w: u32, h: u32) -> Vec<u8> {
    (0..w * h * 3).map(|i| (i * 5 % 251) as u8).collect()
}

fn depth16(w: u32, h: u32, base: u16) -> Vec<u8> {
    (0..w * h).flat_map(|i| (base + i as u16).to_be_bytes()).collect()
}

/// A valid scene folder with `depth_base` as its first depth value (0 for all-zero depth).
fn write_scene(dir: &Path, depth_base: u16) {
    std::fs::create_dir_all(dir).expect("scene dir");
    std::fs::write(dir.join("camera.json"), camera_json(W, H, "5.0", true)).expect("json");
    write_png(
        &dir.join("color.png"),
        W,
        H,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &rgb(W, H),
        None,
    );
    let depth = if depth_base == 0 {
        vec![0; (W * H * 2) as usize]
    } else {
        depth16(W, H, depth_base)
    };
    write_png(
        &dir.join("depth.png"),
        W,
        H,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &depth,
        None,
    );
}

#[test]
fn tabletop_scenes_play_in_sorted_order_with_their_pixels() {
    let Some(root) = shared_path("data/rgbd/tabletop-realsense") else {
        return;
    };
    let cam = open(&root).expect("scenes open");
    let mut expected: Vec<PathBuf> = std::fs::read_dir(&root)
        .expect("list")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("camera.json").is_file())
        .collect();
    expected.sort();
    assert_eq!(expected.len(), 10);
    assert_eq!(cam.scene_dirs(), expected);
    for (k, dir) in expected.iter().enumerate() {
        let frame = cam.capture().expect("frame");
        assert_eq!(frame.seq, k as u64);
        assert_eq!(frame.source.as_deref(), Some(dir.as_path()));
        frame.validate().expect("valid frame");
        let json: SceneCameraJson =
            serde_json::from_str(&std::fs::read_to_string(dir.join("camera.json")).expect("json"))
                .expect("parses");
        assert_eq!(frame.intrinsics, json.intrinsics());
        assert_eq!(frame.depth.scale_m, json.depth_scale_m as f32);
        let (_, _, ct, _, color) = png_raw(&dir.join("color.png"));
        assert_eq!(ct, png::ColorType::Rgb);
        assert!(frame.color.data == color, "{} colour pixels", dir.display());
        let (_, _, _, _, depth) = png_raw(&dir.join("depth.png"));
        let depth: Vec<u16> = depth
            .chunks_exact(2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .collect();
        assert!(frame.depth.data == depth, "{} depth pixels", dir.display());
        assert_eq!(cam.intrinsics(), json.intrinsics());
    }
    assert!(matches!(cam.capture(), Err(CameraError::EndOfStream)));
    assert_eq!(cam.stats().delivered, 10);
}

#[test]
fn floor_parent_and_single_scene_folders_open() {
    let Some(floor) = shared_path("data/rgbd/floor-realsense") else {
        return;
    };
    let cam = open(&floor).expect("floor opens");
    assert_eq!(cam.scene_dirs(), vec![floor.join("data"), floor.join("data2")]);
    let Some(tote) = shared_path("data/rgbd/tote-instance-masks") else {
        return;
    };
    let cam = open(&tote).expect("tote opens");
    let frame = cam.capture().expect("frame");
    let source = frame.source.expect("source");
    assert_eq!(source, tote);
    assert!(
        source.join("instance_label.png").is_file(),
        "mask file beside the frame"
    );
    assert!(matches!(cam.capture(), Err(CameraError::EndOfStream)));
}

#[test]
fn fps_pacing_and_looping_on_a_manual_clock() {
    let root = temp_dir("loop");
    write_scene(&root.join("a"), 1000);
    write_scene(&root.join("b"), 2000);
    let clock = Arc::new(ManualClock::new());
    let cam = ScenesCamera::open_with_clock(&config(&root, Some(4.0), true), clock.clone()).expect("opens");
    let mut firsts = Vec::new();
    for seq in 0..5u64 {
        let frame = cam.capture().expect("frame");
        assert_eq!(frame.seq, seq);
        assert_eq!(frame.device_time, Duration::from_millis(250) * seq as u32);
        firsts.push(frame.depth.data[0]);
    }
    assert_eq!(firsts, vec![1000, 2000, 1000, 2000, 1000]);
    let wakes: Vec<f64> = clock.wakes().iter().map(Duration::as_secs_f64).collect();
    assert_eq!(wakes, vec![0.25, 0.5, 0.75, 1.0]);
    // A slow consumer gets the next frame at once, without a burst after it.
    clock.advance(Duration::from_secs(2));
    let late = cam.capture().expect("frame");
    assert_eq!(late.device_time, Duration::from_secs(3));
    let next = cam.capture().expect("frame");
    assert_eq!(next.device_time, Duration::from_millis(3250));
    assert_eq!(cam.stats().delivered, 7);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn rgba_palette_and_grey_colour_are_converted() {
    let root = temp_dir("convert");
    write_scene(&root, 500);
    let pixels = rgb(W, H);
    let rgba: Vec<u8> = pixels.chunks(3).flat_map(|p| [p[0], p[1], p[2], 99]).collect();
    write_png(
        &root.join("color.png"),
        W,
        H,
        png::ColorType::Rgba,
        png::BitDepth::Eight,
        &rgba,
        None,
    );
    let frame = open(&root).expect("opens").capture().expect("rgba frame");
    assert_eq!(frame.color.data, pixels);

    let palette: Vec<u8> = (0..4u8).flat_map(|i| [i * 60, 255 - i * 60, i * 20]).collect();
    let indices: Vec<u8> = (0..W * H).map(|i| (i % 4) as u8).collect();
    write_png(
        &root.join("color.png"),
        W,
        H,
        png::ColorType::Indexed,
        png::BitDepth::Eight,
        &indices,
        Some(&palette),
    );
    let frame = open(&root).expect("opens").capture().expect("palette frame");
    let expect: Vec<u8> = indices
        .iter()
        .flat_map(|&i| palette[i as usize * 3..i as usize * 3 + 3].to_vec())
        .collect();
    assert_eq!(frame.color.data, expect);

    let grey: Vec<u8> = (0..W * H).map(|i| i as u8 * 9).collect();
    write_png(
        &root.join("color.png"),
        W,
        H,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &grey,
        None,
    );
    let frame = open(&root).expect("opens").capture().expect("grey frame");
    let expect: Vec<u8> = grey.iter().flat_map(|&g| [g, g, g]).collect();
    assert_eq!(frame.color.data, expect);

    let rgb16: Vec<u8> = pixels.iter().flat_map(|&c| [c, 0x5a]).collect();
    write_png(
        &root.join("color.png"),
        W,
        H,
        png::ColorType::Rgb,
        png::BitDepth::Sixteen,
        &rgb16,
        None,
    );
    let frame = open(&root).expect("opens").capture().expect("16-bit frame");
    assert_eq!(frame.color.data, pixels, "16-bit channels keep their high byte");
    let _ = std::fs::remove_dir_all(&root);
}

/// Asserts an error naming `file` (as its path) whose text contains all of `needles`.
fn assert_names(err: &CameraError, file: &Path, needles: &[&str]) {
    let (path, what) = match err {
        CameraError::Format { path, what } => (path, what.clone()),
        CameraError::Io { path, source } => (path, source.to_string()),
        other => panic!("expected an error naming {}, got {other:?}", file.display()),
    };
    assert_eq!(path, file, "error names the file: {err}");
    for n in needles {
        assert!(what.contains(n), "error {what:?} should mention {n:?}");
    }
}

#[test]
fn missing_files_are_named() {
    let root = temp_dir("missing");
    write_scene(&root, 500);
    std::fs::remove_file(root.join("color.png")).expect("rm");
    assert_names(&open(&root).expect_err("refused"), &root.join("color.png"), &[]);
    write_scene(&root, 500);
    std::fs::remove_file(root.join("depth.png")).expect("rm");
    assert_names(&open(&root).expect_err("refused"), &root.join("depth.png"), &[]);

    let empty = temp_dir("empty");
    assert_names(&open(&empty).expect_err("refused"), &empty, &["no scene folder"]);
    let nowhere = empty.join("nowhere");
    assert!(matches!(open(&nowhere), Err(CameraError::Io { .. })));
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&empty);
}

#[test]
fn mismatched_sizes_and_depth_format_are_named() {
    let root = temp_dir("sizes");
    write_scene(&root, 500);
    write_png(
        &root.join("color.png"),
        W + 1,
        H,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &rgb(W + 1, H),
        None,
    );
    assert_names(
        &open(&root).expect_err("refused"),
        &root.join("color.png"),
        &["7x4", "6x4"],
    );

    write_scene(&root, 500);
    write_png(
        &root.join("depth.png"),
        W,
        H + 1,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &depth16(W, H + 1, 9),
        None,
    );
    assert_names(
        &open(&root).expect_err("refused"),
        &root.join("depth.png"),
        &["6x5"],
    );

    write_scene(&root, 500);
    write_png(
        &root.join("depth.png"),
        W,
        H,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &vec![7; (W * H) as usize],
        None,
    );
    assert_names(
        &open(&root).expect_err("refused"),
        &root.join("depth.png"),
        &["16-bit"],
    );

    write_scene(&root, 500);
    write_png(
        &root.join("instance_label.png"),
        W,
        2,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &vec![1; (W * 2) as usize],
        None,
    );
    assert_names(
        &open(&root).expect_err("refused"),
        &root.join("instance_label.png"),
        &["6x2"],
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn bad_camera_json_names_file_and_key() {
    let root = temp_dir("json");
    let json = root.join("camera.json");
    write_scene(&root, 500);
    for (text, needle) in [
        (camera_json(W, H, "-1.0", true), "fx"),
        (camera_json(W, H, "NaN", true), "line"),
        (camera_json(W, H, "null", true), "null"),
        (camera_json(W, H, "5.0", false), "depth_aligned_to_color"),
        (r#"{"width": 6, "height": 4, "fy": 5, "cx": 1, "cy": 1, "depth_scale_m": 0.001, "depth_aligned_to_color": true}"#.to_string(), "fx"),
        (camera_json(W, H, "5.0", true).replace("0.001", "0.0"), "depth_scale_m"),
    ] {
        std::fs::write(&json, &text).expect("write json");
        assert_names(&open(&root).expect_err("refused"), &json, &[needle]);
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn zero_depth_and_truncated_png_are_skipped_and_counted() {
    let root = temp_dir("skip");
    write_scene(&root.join("a"), 100);
    write_scene(&root.join("b"), 0);
    write_scene(&root.join("c"), 300);
    write_scene(&root.join("d"), 400);
    // Cut the PNG body of d's depth: its header still reads, its pixels do not.
    let depth_d = root.join("d/depth.png");
    let bytes = std::fs::read(&depth_d).expect("read");
    std::fs::write(&depth_d, &bytes[..bytes.len() - 20]).expect("write");
    let cam = open(&root).expect("opens");
    assert_eq!(cam.capture().expect("a").depth.data[0], 100);
    match cam.capture() {
        Err(CameraError::BadFrame { seq: 1, what }) => {
            assert!(what.contains("zero") && what.contains("/b/"), "{what}")
        }
        other => panic!("expected scene b skipped, got {other:?}"),
    }
    assert_eq!(cam.capture().expect("c").seq, 2);
    match cam.capture() {
        Err(CameraError::BadFrame { seq: 3, what }) => assert!(what.contains("depth.png"), "{what}"),
        other => panic!("expected scene d skipped, got {other:?}"),
    }
    assert!(matches!(cam.capture(), Err(CameraError::EndOfStream)));
    assert_eq!(cam.stats().delivered, 2);
    assert_eq!(cam.stats().skipped, 2);
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn scenes_config_is_strict() {
    let ok: ScenesConfig = serde_json::from_str(r#"{"path": "scenes", "fps": 5.0}"#).expect("parses");
    assert_eq!((ok.fps, ok.looping), (Some(5.0), false));
    assert!(serde_json::from_str::<ScenesConfig>(r#"{"path": "s", "loop": true}"#).is_err());
    let bad = config(Path::new("anywhere"), Some(-2.0), false);
    assert!(matches!(ScenesCamera::open(&bad), Err(CameraError::Config(_))));
}

#[test]
fn unaligned_scene_with_extrinsics_is_aligned_on_read() {
    let root = temp_dir("unaligned");
    write_scene(&root, 500);
    let depth_intr = Intrinsics {
        width: 4,
        height: 3,
        fx: 3.0,
        fy: 3.0,
        cx: 1.5,
        cy: 1.0,
    };
    let tf = TransformJson {
        t: [0.01, 0.0, 0.002],
        q: [0.0, 0.0087265, 0.0, 0.9999619],
    };
    let mut json: serde_json::Value = serde_json::from_str(&camera_json(W, H, "5.0", false)).expect("json");
    json["depth_intrinsics"] = serde_json::to_value(depth_intr).expect("to json");
    json["color_from_depth"] = serde_json::to_value(tf).expect("to json");
    std::fs::write(root.join("camera.json"), json.to_string()).expect("write");
    let raw: Vec<u16> = (0..12).map(|i| 800 + 10 * i).collect();
    let bytes: Vec<u8> = raw.iter().flat_map(|d| d.to_be_bytes()).collect();
    write_png(
        &root.join("depth.png"),
        4,
        3,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &bytes,
        None,
    );
    let frame = open(&root).expect("opens").capture().expect("frame");
    frame.validate().expect("valid");
    let color_intr = frame.intrinsics;
    let depth = DepthImage {
        width: 4,
        height: 3,
        data: raw,
        scale_m: 0.001,
    };
    let iso = tf.isometry().expect("tf");
    assert!((iso.translation.vector - Vector3::new(0.01, 0.0, 0.002)).norm() < 1e-12);
    let expected = align_depth_to_color(&depth, &depth_intr, &color_intr, &iso).expect("aligns");
    assert_eq!(frame.depth, expected);
    assert_ne!(
        expected,
        align_depth_to_color(&depth, &depth_intr, &color_intr, &Isometry3::identity()).expect("aligns"),
        "the extrinsics matter"
    );

    // A depth image of the colour size no longer fits the depth intrinsics.
    write_png(
        &root.join("depth.png"),
        W,
        H,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &depth16(W, H, 9),
        None,
    );
    assert_names(
        &open(&root).expect_err("refused"),
        &root.join("depth.png"),
        &["6x4", "4x3"],
    );

    json["color_from_depth"]["q"] = serde_json::json!([0.0, 0.0, 0.0, 3.0]);
    std::fs::write(root.join("camera.json"), json.to_string()).expect("write");
    assert_names(
        &open(&root).expect_err("refused"),
        &root.join("camera.json"),
        &["color_from_depth", "quaternion"],
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// The shape the daemon's config will use: a tagged enum over the backends' configs.
#[derive(Debug, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum CameraConfig {
    Scenes(ScenesConfig),
    Bag(pickcell_camera::recorded::BagConfig),
}

#[test]
fn configs_work_inside_a_kind_tagged_enum() {
    use pickcell_camera::recorded::Pace;
    let scenes: CameraConfig = serde_json::from_str(
        r#"{"kind": "scenes", "path": "data/rgbd/tabletop-realsense", "fps": 5, "looping": true}"#,
    )
    .expect("scenes config");
    match scenes {
        CameraConfig::Scenes(c) => assert_eq!((c.fps, c.looping), (Some(5.0), true)),
        other => panic!("{other:?}"),
    }
    let bag: CameraConfig =
        serde_json::from_str(r#"{"kind": "bag", "path": "x.bag", "pace": {"fps": 15}}"#).expect("bag config");
    match bag {
        CameraConfig::Bag(c) => assert_eq!((c.pace, c.looping), (Pace::Fps(15.0), false)),
        other => panic!("{other:?}"),
    }
    let typo = serde_json::from_str::<CameraConfig>(r#"{"kind": "bag", "path": "x.bag", "pase": "max"}"#);
    assert!(typo.is_err(), "unknown keys are refused inside the enum too");
}
