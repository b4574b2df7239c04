//! The RealSense bag backend against the shared D435 recording and the PNGs and JSON that
//! were extracted from it with other tools (`extracted/`): raw pixels must be identical,
//! intrinsics, depth units and extrinsics equal, and the aligned frames sane.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use pickcell_camera::recorded::{BagCamera, BagConfig, ManualClock, Pace, RealSenseBag};
use pickcell_camera::shared_data::shared_path;
use pickcell_camera::{Camera, CameraError};
use serde_json::Value;

fn bag_dir() -> Option<PathBuf> {
    shared_path("data/rgbd/d435-office-bag")
}

fn bag_path(dir: &Path) -> PathBuf {
    dir.join("single_depth_color_640x480.bag")
}

fn info(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("extracted/bag_info.json")).expect("bag_info.json readable");
    serde_json::from_str(&text).expect("bag_info.json is JSON")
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

/// Equal up to float parsing: serde_json's default parser may miss the nearest double by one
/// unit in the last place, so "equal" is within 2 ulps.
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs())
}

fn f64_at(v: &Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is a number in bag_info.json"))
}

#[test]
fn raw_depth_and_color_equal_extracted_pngs() {
    let Some(dir) = bag_dir() else { return };
    let mut bag = RealSenseBag::open(&bag_path(&dir)).expect("bag opens");
    assert_eq!(bag.depth_count(), 2);
    assert_eq!(bag.color_count(), 1);
    for (i, name) in ["Depth_0_0.png", "Depth_0_1.png"].iter().enumerate() {
        let (w, h, ct, bd, bytes) = png_raw(&dir.join("extracted").join(name));
        assert_eq!((ct, bd), (png::ColorType::Grayscale, png::BitDepth::Sixteen));
        let expected: Vec<u16> = bytes
            .chunks_exact(2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .collect();
        let depth = bag.read_depth(i).expect("depth decodes");
        assert_eq!((depth.width, depth.height), (w, h));
        assert!(depth.data == expected, "depth image {i} differs from {name}");
        assert!(depth.data.iter().any(|&d| d != 0), "depth image {i} has data");
    }
    let (w, h, ct, bd, bytes) = png_raw(&dir.join("extracted/Color_0_0.png"));
    assert_eq!((ct, bd), (png::ColorType::Rgb, png::BitDepth::Eight));
    let color = bag.read_color(0).expect("colour decodes");
    assert_eq!((color.width, color.height), (w, h));
    assert!(color.data == bytes, "colour image differs from Color_0_0.png");
}

#[test]
fn stamps_intrinsics_scale_and_extrinsics_equal_bag_info() {
    let Some(dir) = bag_dir() else { return };
    let bag = RealSenseBag::open(&bag_path(&dir)).expect("bag opens");
    let info = info(&dir);
    for (stream, intr) in [
        (
            "/device_0/sensor_0/Depth_0/info/camera_info",
            bag.depth_intrinsics(),
        ),
        (
            "/device_0/sensor_1/Color_0/info/camera_info",
            bag.color_intrinsics(),
        ),
    ] {
        let ci = &info["camera_info"][stream];
        let k: Vec<f64> = ci["K"]
            .as_array()
            .expect("K")
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        assert_eq!(k.len(), 9);
        assert!(same(intr.fx, k[0]), "{stream} fx: {} vs {}", intr.fx, k[0]);
        assert!(same(intr.fy, k[4]), "{stream} fy: {} vs {}", intr.fy, k[4]);
        assert!(same(intr.cx, k[2]), "{stream} cx: {} vs {}", intr.cx, k[2]);
        assert!(same(intr.cy, k[5]), "{stream} cy: {} vs {}", intr.cy, k[5]);
        assert_eq!(f64::from(intr.width), f64_at(ci, &["width"]));
        assert_eq!(f64::from(intr.height), f64_at(ci, &["height"]));
    }
    assert!((bag.depth_intrinsics().fx - 390.43).abs() < 0.01);
    let units = f64_at(&info, &["options", "/device_0/sensor_0/option/Depth Units/value"]);
    assert!(
        same(f64::from(bag.depth_scale_m()), units),
        "depth units {}",
        bag.depth_scale_m()
    );

    let tf = &info["tf"]["/device_0/sensor_1/Color_0/tf/0"];
    let t: Vec<f64> = tf["t"]
        .as_array()
        .expect("t")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let q: Vec<f64> = tf["q"]
        .as_array()
        .expect("q")
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    let iso = bag.color_from_depth();
    let tv = iso.translation.vector;
    for (got, want) in [tv.x, tv.y, tv.z].iter().zip(&t) {
        assert!(same(*got, *want), "translation {got} vs {want}");
    }
    let rq = iso.rotation.quaternion();
    // The recorded quaternion has unit length to f32 precision; ours is normalised.
    for (got, want) in [rq.i, rq.j, rq.k, rq.w].iter().zip(&q) {
        assert!((got - want).abs() < 1e-7, "quaternion {got} vs {want}");
    }

    let frames = info["frames"].as_array().expect("frames");
    let stamp_of = |topic: &str| -> Vec<f64> {
        frames
            .iter()
            .filter(|f| f["topic"] == topic)
            .map(|f| f["stamp"].as_f64().expect("stamp"))
            .collect()
    };
    let depth_stamps: Vec<f64> = bag.depth_stamps().iter().map(Duration::as_secs_f64).collect();
    let color_stamps: Vec<f64> = bag.color_stamps().iter().map(Duration::as_secs_f64).collect();
    for (got, want) in [
        (depth_stamps, stamp_of("/device_0/sensor_0/Depth_0/image/data")),
        (color_stamps, stamp_of("/device_0/sensor_1/Color_0/image/data")),
    ] {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "stamp {g} vs {w}");
        }
    }
    // One colour image: both depth images pair with it.
    assert_eq!(bag.color_for_depth(0), Some(0));
    assert_eq!(bag.color_for_depth(1), Some(0));
}

#[test]
fn aligned_frames_are_sane() {
    let Some(dir) = bag_dir() else { return };
    let mut bag = RealSenseBag::open(&bag_path(&dir)).expect("bag opens");
    let raw = bag.read_depth(0).expect("depth");
    let frame = bag.read_frame(0, 7, Duration::from_secs(1)).expect("frame");
    frame.validate().expect("frame valid");
    assert_eq!(frame.seq, 7);
    assert_eq!(frame.intrinsics, bag.color_intrinsics());
    let raw_valid = raw.data.iter().filter(|&&d| d != 0).count();
    let aligned_valid = frame.depth.data.iter().filter(|&&d| d != 0).count();
    // The colour camera has 1.57 times the focal length: each depth pixel covers about 2.5
    // colour pixels, minus what falls outside the narrower colour view.
    let ratio = aligned_valid as f64 / raw_valid as f64;
    assert!(
        ratio > 1.0 && ratio < 3.0,
        "valid pixels {raw_valid} -> {aligned_valid}"
    );
    let median = |mut v: Vec<u16>| {
        v.sort_unstable();
        v[v.len() / 2]
    };
    let raw_med = median(raw.data.iter().copied().filter(|&d| d != 0).collect());
    let al_med = median(frame.depth.data.iter().copied().filter(|&d| d != 0).collect());
    // Same scene, cameras 15 mm apart: the median depth moves by well under 5 %.
    let rel = (f64::from(al_med) - f64::from(raw_med)).abs() / f64::from(raw_med);
    assert!(rel < 0.05, "median depth {raw_med} -> {al_med}");
    let source = frame.source.expect("source");
    assert!(source.to_string_lossy().ends_with(".bag#0"));
}

#[test]
fn bag_camera_plays_at_recorded_rate_then_ends() {
    let Some(dir) = bag_dir() else { return };
    let clock = Arc::new(ManualClock::new());
    let config = BagConfig {
        path: bag_path(&dir),
        pace: Pace::Recorded,
        looping: false,
    };
    let cam = BagCamera::open_with_clock(&config, clock.clone()).expect("camera opens");
    let f0 = cam.capture().expect("frame 0");
    let f1 = cam.capture().expect("frame 1");
    assert_eq!((f0.seq, f1.seq), (0, 1));
    let gap = f1.device_time - f0.device_time;
    // Depth stamps 360.815089 s and 360.981765 s.
    assert!((gap.as_secs_f64() - 0.166676).abs() < 1e-5, "gap {gap:?}");
    assert_eq!(clock.wakes(), vec![gap], "slept exactly one recorded gap");
    assert!(matches!(cam.capture(), Err(CameraError::EndOfStream)));
    assert!(matches!(cam.capture(), Err(CameraError::EndOfStream)));
    assert_eq!(cam.stats().delivered, 2);
    assert_eq!(cam.stats().skipped, 0);
}

#[test]
fn bag_camera_loops_with_increasing_device_time() {
    let Some(dir) = bag_dir() else { return };
    let clock = Arc::new(ManualClock::new());
    let config = BagConfig {
        path: bag_path(&dir),
        pace: Pace::Fps(10.0),
        looping: true,
    };
    let cam = BagCamera::open_with_clock(&config, clock.clone()).expect("camera opens");
    let mut last = None;
    for seq in 0..5u64 {
        let f = cam.capture().expect("frame");
        assert_eq!(f.seq, seq);
        if let Some(prev) = last {
            assert!(f.device_time > prev, "device time goes on across the loop");
        }
        last = Some(f.device_time);
        let source = f.source.expect("source");
        assert!(
            source.to_string_lossy().ends_with(&format!("#{}", seq % 2)),
            "{source:?}"
        );
    }
    let wakes = clock.wakes();
    assert_eq!(wakes.len(), 4);
    for (k, w) in wakes.iter().enumerate() {
        assert!(
            (w.as_secs_f64() - 0.1 * (k + 1) as f64).abs() < 1e-9,
            "wake {k} at {w:?}"
        );
    }
}

#[test]
fn intrinsics_json_agrees() {
    let Some(dir) = bag_dir() else { return };
    let bag = RealSenseBag::open(&bag_path(&dir)).expect("bag opens");
    let text = std::fs::read_to_string(dir.join("extracted/intrinsics.json")).expect("intrinsics.json");
    let j: Value = serde_json::from_str(&text).expect("JSON");
    for (key, intr) in [
        ("depth", bag.depth_intrinsics()),
        ("color", bag.color_intrinsics()),
    ] {
        for (name, got) in [("fx", intr.fx), ("fy", intr.fy), ("cx", intr.cx), ("cy", intr.cy)] {
            assert!(same(got, f64_at(&j, &[key, name])), "{key}.{name}");
        }
        assert_eq!(f64::from(intr.width), f64_at(&j, &[key, "width"]));
    }
    assert!(same(
        f64::from(bag.depth_scale_m()),
        f64_at(&j, &["depth_png_scale_m_per_unit"])
    ));
    assert_eq!(j["depth_aligned_to_color"], Value::Bool(false));
    // The file calls the Color_0 tf "color_to_depth_tf"; the numbers are the tf, which maps
    // depth-camera points into the colour camera (see the edge test in recorded_align.rs).
    let t = bag.color_from_depth().translation.vector;
    for (k, got) in [t.x, t.y, t.z].iter().enumerate() {
        let want = j["color_to_depth_tf"]["t"][k].as_f64().expect("t");
        assert!(same(*got, want), "t[{k}]");
    }
}
