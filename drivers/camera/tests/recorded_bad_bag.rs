//! Bad RealSense bags: each must give a clear error naming the file (and the record, topic or
//! field), or, for one unusable frame in a stream, a skipped and counted frame. The bags are
//! written here by a small ROS1 bag v2.0 writer, and the real D435 bag is cut short.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

use pickcell_camera::recorded::{BagCamera, BagConfig, ManualClock, Pace, RealSenseBag};
use pickcell_camera::shared_data::shared_path;
use pickcell_camera::{Camera, CameraError};

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// A fresh file path in the temp folder.
fn temp_file(name: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    std::env::temp_dir().join(format!("pickcell-recorded-{}-{n}-{name}", std::process::id()))
}

fn field(name: &str, value: &[u8]) -> Vec<u8> {
    let mut f = Vec::new();
    f.extend_from_slice(&((name.len() + 1 + value.len()) as u32).to_le_bytes());
    f.extend_from_slice(name.as_bytes());
    f.push(b'=');
    f.extend_from_slice(value);
    f
}

fn record(fields: &[(&str, Vec<u8>)], data: &[u8]) -> Vec<u8> {
    let header: Vec<u8> = fields.iter().flat_map(|(n, v)| field(n, v)).collect();
    let mut r = Vec::new();
    r.extend_from_slice(&(header.len() as u32).to_le_bytes());
    r.extend_from_slice(&header);
    r.extend_from_slice(&(data.len() as u32).to_le_bytes());
    r.extend_from_slice(data);
    r
}

fn ros_string(s: &str) -> Vec<u8> {
    let mut v = (s.len() as u32).to_le_bytes().to_vec();
    v.extend_from_slice(s.as_bytes());
    v
}

fn ros_header(stamp_s: f64) -> Vec<u8> {
    let mut v = 0u32.to_le_bytes().to_vec();
    v.extend_from_slice(&(stamp_s.trunc() as u32).to_le_bytes());
    v.extend_from_slice(&((stamp_s.fract() * 1e9).round() as u32).to_le_bytes());
    v.extend(ros_string("0"));
    v
}

fn image_msg(stamp_s: f64, w: u32, h: u32, encoding: &str, bpp: u32, pixels: &[u8]) -> Vec<u8> {
    let mut v = ros_header(stamp_s);
    v.extend_from_slice(&h.to_le_bytes());
    v.extend_from_slice(&w.to_le_bytes());
    v.extend(ros_string(encoding));
    v.push(0);
    v.extend_from_slice(&(w * bpp).to_le_bytes());
    v.extend_from_slice(&(pixels.len() as u32).to_le_bytes());
    v.extend_from_slice(pixels);
    v
}

fn camera_info_msg(w: u32, h: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Vec<u8> {
    let mut v = ros_header(0.0);
    v.extend_from_slice(&h.to_le_bytes());
    v.extend_from_slice(&w.to_le_bytes());
    v.extend(ros_string("Brown Conrady"));
    v.extend_from_slice(&5u32.to_le_bytes());
    for _ in 0..5 {
        v.extend_from_slice(&0f64.to_le_bytes());
    }
    for k in [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0] {
        v.extend_from_slice(&k.to_le_bytes());
    }
    for _ in 0..(9 + 12) {
        v.extend_from_slice(&0f64.to_le_bytes());
    }
    v.extend_from_slice(&[0u8; 4 * 6 + 1]);
    v
}

fn transform_msg(t: [f64; 3], q: [f64; 4]) -> Vec<u8> {
    t.iter().chain(q.iter()).flat_map(|v| v.to_le_bytes()).collect()
}

const DEPTH_IMAGE: &str = "/device_0/sensor_0/Depth_0/image/data";
const COLOR_IMAGE: &str = "/device_0/sensor_1/Color_0/image/data";
const DEPTH_INFO: &str = "/device_0/sensor_0/Depth_0/info/camera_info";
const COLOR_INFO: &str = "/device_0/sensor_1/Color_0/info/camera_info";
const DEPTH_TF: &str = "/device_0/sensor_0/Depth_0/tf/0";
const COLOR_TF: &str = "/device_0/sensor_1/Color_0/tf/0";
const DEPTH_UNITS: &str = "/device_0/sensor_0/option/Depth Units/value";

const W: u32 = 4;
const H: u32 = 3;

/// A small RealSense-like bag: messages `(topic, type, time_s, data)`.
#[derive(Clone)]
struct BagSpec {
    compression: &'static str,
    messages: Vec<(String, String, f64, Vec<u8>)>,
}

fn depth_pixels(base: u16) -> Vec<u8> {
    (0..W * H).flat_map(|i| (base + i as u16).to_le_bytes()).collect()
}

fn color_pixels(seed: u8) -> Vec<u8> {
    (0..W * H * 3).map(|i| seed.wrapping_add(i as u8 * 7)).collect()
}

impl BagSpec {
    /// Three depth images (stamps 1.0, 1.1, 1.2 s), two bgr8 colour images (1.02, 1.17 s),
    /// equal intrinsics, identity extrinsics, 1 mm depth units.
    fn valid(compression: &'static str) -> Self {
        let mut s = Self {
            compression,
            messages: Vec::new(),
        };
        s.push(
            DEPTH_INFO,
            "sensor_msgs/CameraInfo",
            0.0,
            camera_info_msg(W, H, 4.0, 4.0, 1.5, 1.0),
        );
        s.push(
            COLOR_INFO,
            "sensor_msgs/CameraInfo",
            0.0,
            camera_info_msg(W, H, 4.0, 4.0, 1.5, 1.0),
        );
        s.push(
            DEPTH_UNITS,
            "std_msgs/Float32",
            0.0,
            0.001f32.to_le_bytes().to_vec(),
        );
        s.push(
            DEPTH_TF,
            "geometry_msgs/Transform",
            0.0,
            transform_msg([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        );
        s.push(
            COLOR_TF,
            "geometry_msgs/Transform",
            0.0,
            transform_msg([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
        );
        for (k, stamp) in [1.0, 1.1, 1.2].iter().enumerate() {
            let px = depth_pixels(1000 + 100 * k as u16);
            s.push(
                DEPTH_IMAGE,
                "sensor_msgs/Image",
                *stamp,
                image_msg(*stamp, W, H, "mono16", 2, &px),
            );
        }
        for (k, stamp) in [1.02, 1.17].iter().enumerate() {
            let px = color_pixels(10 * k as u8);
            s.push(
                COLOR_IMAGE,
                "sensor_msgs/Image",
                *stamp,
                image_msg(*stamp, W, H, "bgr8", 3, &px),
            );
        }
        s
    }

    fn push(&mut self, topic: &str, ty: &str, time_s: f64, data: Vec<u8>) {
        self.messages.push((topic.into(), ty.into(), time_s, data));
    }

    fn replace(&mut self, topic: &str, index: usize, data: Vec<u8>) {
        let m = self
            .messages
            .iter_mut()
            .filter(|m| m.0 == topic)
            .nth(index)
            .expect("message exists");
        m.3 = data;
    }

    fn remove(&mut self, topic: &str) {
        self.messages.retain(|m| m.0 != topic);
    }

    /// The chunk body (connections and messages), uncompressed.
    fn chunk_body(&self) -> Vec<u8> {
        let mut topics: Vec<(String, String)> = Vec::new();
        let mut body = Vec::new();
        for (topic, ty, time_s, data) in &self.messages {
            let conn = match topics.iter().position(|(t, _)| t == topic) {
                Some(c) => c as u32,
                None => {
                    topics.push((topic.clone(), ty.clone()));
                    let c = topics.len() as u32 - 1;
                    let conn_data: Vec<u8> = [
                        field("topic", topic.as_bytes()),
                        field("type", ty.as_bytes()),
                        field("md5sum", b"*"),
                        field("message_definition", b""),
                    ]
                    .concat();
                    body.extend(record(
                        &[
                            ("op", vec![7]),
                            ("conn", c.to_le_bytes().to_vec()),
                            ("topic", topic.as_bytes().to_vec()),
                        ],
                        &conn_data,
                    ));
                    c
                }
            };
            let mut time = (time_s.trunc() as u32).to_le_bytes().to_vec();
            time.extend_from_slice(&((time_s.fract() * 1e9).round() as u32).to_le_bytes());
            body.extend(record(
                &[
                    ("op", vec![2]),
                    ("conn", conn.to_le_bytes().to_vec()),
                    ("time", time),
                ],
                data,
            ));
        }
        body
    }

    /// The whole file, and the byte offset of the chunk's (compressed) data in it.
    fn bytes(&self) -> (Vec<u8>, usize) {
        let body = self.chunk_body();
        let stored = match self.compression {
            "lz4" => {
                use std::io::Write;
                let mut enc = lz4_flex::frame::FrameEncoder::new(Vec::new());
                enc.write_all(&body).expect("lz4 in memory");
                enc.finish().expect("lz4 finish")
            }
            _ => body.clone(),
        };
        let mut out = b"#ROSBAG V2.0\n".to_vec();
        out.extend(record(
            &[
                ("op", vec![3]),
                ("index_pos", 1u64.to_le_bytes().to_vec()),
                ("conn_count", 7u32.to_le_bytes().to_vec()),
                ("chunk_count", 1u32.to_le_bytes().to_vec()),
            ],
            &[b' '; 64],
        ));
        let chunk = record(
            &[
                ("op", vec![5]),
                ("compression", self.compression.as_bytes().to_vec()),
                ("size", (body.len() as u32).to_le_bytes().to_vec()),
            ],
            &stored,
        );
        let data_at = out.len() + chunk.len() - stored.len();
        out.extend(chunk);
        (out, data_at)
    }

    fn write(&self, name: &str) -> PathBuf {
        let path = temp_file(name);
        std::fs::write(&path, self.bytes().0).expect("temp file written");
        path
    }
}

fn open_err(path: &Path) -> CameraError {
    let err = RealSenseBag::open(path).expect_err("bag must be refused");
    let _ = std::fs::remove_file(path);
    err
}

/// Asserts a Format error for `path` whose text contains all of `needles`.
fn assert_format(err: &CameraError, path: &Path, needles: &[&str]) {
    match err {
        CameraError::Format { path: p, what } => {
            assert_eq!(p, path, "error names the file: {err}");
            for n in needles {
                assert!(what.contains(n), "error {what:?} should mention {n:?}");
            }
        }
        other => panic!("expected a format error for {}, got {other:?}", path.display()),
    }
}

#[test]
fn synthetic_bag_plays_with_nearest_colour_and_bgr_swapped() {
    for compression in ["none", "lz4"] {
        let path = BagSpec::valid(compression).write("valid.bag");
        let mut bag = RealSenseBag::open(&path).expect("valid bag opens");
        assert_eq!((bag.depth_count(), bag.color_count()), (3, 2));
        // Depth at 1.0, 1.1, 1.2 s; colour at 1.02, 1.17 s.
        assert_eq!(
            [
                bag.color_for_depth(0),
                bag.color_for_depth(1),
                bag.color_for_depth(2)
            ],
            [Some(0), Some(1), Some(1)]
        );
        let color = bag.read_color(1).expect("colour");
        let bgr = color_pixels(10);
        let expect: Vec<u8> = bgr.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
        assert_eq!(color.data, expect, "bgr8 converted to rgb");
        let raw = bag.read_depth(2).expect("depth");
        let frame = bag.read_frame(2, 0, std::time::Duration::ZERO).expect("frame");
        assert_eq!(
            frame.depth.data, raw.data,
            "equal cameras, identity tf: alignment keeps the image"
        );
        let _ = std::fs::remove_file(&path);
    }
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let path = temp_file("missing.bag");
    match RealSenseBag::open(&path) {
        Err(CameraError::Io { path: p, .. }) => assert_eq!(p, path),
        other => panic!("expected an I/O error, got {other:?}"),
    }
}

#[test]
fn not_a_bag_is_refused() {
    let path = temp_file("text.bag");
    std::fs::write(&path, b"this is not a bag file at all, just text\n").expect("write");
    let err = open_err(&path);
    assert_format(&err, &path, &["not a ROS bag v2.0"]);
}

#[test]
fn truncated_real_bag_is_refused_at_every_cut() {
    let Some(dir) = shared_path("data/rgbd/d435-office-bag") else {
        return;
    };
    let bytes = std::fs::read(dir.join("single_depth_color_640x480.bag")).expect("bag readable");
    // Inside the magic, the bag header record, the first chunk, and the last record.
    for cut in [5usize, 20, 4200, 500_000, bytes.len() - 10] {
        let path = temp_file("cut.bag");
        std::fs::write(&path, &bytes[..cut]).expect("write");
        let err = open_err(&path);
        match &err {
            CameraError::Format { path: p, what } => {
                assert_eq!(p, &path);
                assert!(
                    what.contains("truncated") || what.contains("too short"),
                    "cut at {cut}: {what}"
                );
            }
            other => panic!("cut at {cut}: expected a format error, got {other:?}"),
        }
    }
}

#[test]
fn corrupt_lz4_chunk_is_refused() {
    let spec = BagSpec::valid("lz4");
    let (bytes, data_at) = spec.bytes();
    // A broken frame magic.
    let mut broken = bytes.clone();
    broken[data_at] ^= 0xff;
    let path = temp_file("badmagic.bag");
    std::fs::write(&path, &broken).expect("write");
    assert_format(&open_err(&path), &path, &["lz4", "record at byte"]);

    // Compressed data cut short (record lengths kept consistent).
    let body_len = spec.chunk_body().len() as u32;
    let stored_len = bytes.len() - data_at;
    let keep = stored_len / 2;
    let mut cut = bytes[..data_at - 4].to_vec();
    cut.extend_from_slice(&(keep as u32).to_le_bytes());
    cut.extend_from_slice(&bytes[data_at..data_at + keep]);
    let path = temp_file("cutlz4.bag");
    std::fs::write(&path, &cut).expect("write");
    let err = open_err(&path);
    assert_format(&err, &path, &["chunk"]);
    assert!(body_len > 0);
}

#[test]
fn chunk_size_mismatch_and_bz2_are_refused() {
    let mut spec = BagSpec::valid("none");
    let (mut bytes, data_at) = spec.bytes();
    // Drop the last byte of the uncompressed chunk but keep the header's size field.
    bytes.pop();
    let len_at = data_at - 4;
    let new_len = (bytes.len() - data_at) as u32;
    bytes[len_at..len_at + 4].copy_from_slice(&new_len.to_le_bytes());
    let path = temp_file("size.bag");
    std::fs::write(&path, &bytes).expect("write");
    assert_format(&open_err(&path), &path, &["once decompressed"]);

    spec.compression = "bz2";
    let path = spec.write("bz2.bag");
    assert_format(&open_err(&path), &path, &["bz2"]);
}

#[test]
fn unknown_encoding_names_topic_and_field() {
    let mut spec = BagSpec::valid("none");
    spec.replace(
        COLOR_IMAGE,
        1,
        image_msg(1.17, W, H, "yuyv", 2, &vec![0; (W * H * 2) as usize]),
    );
    let path = spec.write("yuyv.bag");
    assert_format(&open_err(&path), &path, &[COLOR_IMAGE, "encoding", "yuyv"]);
}

#[test]
fn missing_depth_units_and_tf_are_named() {
    let mut spec = BagSpec::valid("lz4");
    spec.remove(DEPTH_UNITS);
    let path = spec.write("nounits.bag");
    assert_format(&open_err(&path), &path, &["Depth Units", "missing"]);

    let mut spec = BagSpec::valid("lz4");
    spec.remove(COLOR_TF);
    let path = spec.write("notf.bag");
    assert_format(&open_err(&path), &path, &["Color_0/tf", "missing"]);
}

#[test]
fn nan_intrinsics_and_bad_quaternion_are_named() {
    let mut spec = BagSpec::valid("none");
    spec.replace(DEPTH_INFO, 0, camera_info_msg(W, H, f64::NAN, 4.0, 1.5, 1.0));
    let path = spec.write("nan.bag");
    assert_format(&open_err(&path), &path, &[DEPTH_INFO, "fx"]);

    let mut spec = BagSpec::valid("none");
    spec.replace(COLOR_TF, 0, transform_msg([0.0; 3], [0.0, 0.0, 0.0, 2.0]));
    let path = spec.write("quat.bag");
    assert_format(&open_err(&path), &path, &[COLOR_TF, "quaternion"]);

    let mut spec = BagSpec::valid("none");
    spec.replace(DEPTH_UNITS, 0, f32::NAN.to_le_bytes().to_vec());
    let path = spec.write("nanunits.bag");
    assert_format(&open_err(&path), &path, &[DEPTH_UNITS, "depth units"]);
}

#[test]
fn wrong_type_size_and_short_message_are_named() {
    let mut spec = BagSpec::valid("none");
    spec.messages
        .iter_mut()
        .filter(|m| m.0 == DEPTH_IMAGE)
        .for_each(|m| m.1 = "sensor_msgs/CompressedImage".into());
    let path = spec.write("type.bag");
    assert_format(
        &open_err(&path),
        &path,
        &[DEPTH_IMAGE, "sensor_msgs/CompressedImage"],
    );

    let mut spec = BagSpec::valid("none");
    spec.replace(
        DEPTH_IMAGE,
        0,
        image_msg(1.0, 5, H, "mono16", 2, &vec![0; (5 * H * 2) as usize]),
    );
    let path = spec.write("size.bag");
    assert_format(&open_err(&path), &path, &[DEPTH_IMAGE, "5x3"]);

    let mut spec = BagSpec::valid("none");
    let mut short = image_msg(1.0, W, H, "mono16", 2, &depth_pixels(1000));
    short.truncate(30);
    spec.replace(DEPTH_IMAGE, 0, short);
    let path = spec.write("short.bag");
    assert_format(&open_err(&path), &path, &[DEPTH_IMAGE, "runs past"]);
}

#[test]
fn all_zero_depth_frame_is_skipped_and_counted() {
    let mut spec = BagSpec::valid("lz4");
    spec.replace(
        DEPTH_IMAGE,
        1,
        image_msg(1.1, W, H, "mono16", 2, &vec![0; (W * H * 2) as usize]),
    );
    let path = spec.write("zero.bag");
    let clock = Arc::new(ManualClock::new());
    let config = BagConfig {
        path: path.clone(),
        pace: Pace::Max,
        looping: false,
    };
    let cam = BagCamera::open_with_clock(&config, clock.clone()).expect("opens");
    assert_eq!(cam.capture().expect("frame 0").seq, 0);
    match cam.capture() {
        Err(CameraError::BadFrame { seq, what }) => {
            assert_eq!(seq, 1);
            assert!(what.contains("zero"), "{what}");
        }
        other => panic!("expected a bad frame, got {other:?}"),
    }
    assert_eq!(cam.capture().expect("frame 2").seq, 2);
    assert!(matches!(cam.capture(), Err(CameraError::EndOfStream)));
    assert_eq!(cam.stats().delivered, 2);
    assert_eq!(cam.stats().skipped, 1);
    assert!(clock.wakes().is_empty(), "max pace never sleeps");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn bag_config_is_strict() {
    let ok: BagConfig =
        serde_json::from_str(r#"{"path": "x.bag", "pace": {"fps": 5.0}, "looping": true}"#).expect("parses");
    assert_eq!(ok.pace, Pace::Fps(5.0));
    let default: BagConfig = serde_json::from_str(r#"{"path": "x.bag"}"#).expect("parses");
    assert_eq!((default.pace, default.looping), (Pace::Recorded, false));
    assert!(serde_json::from_str::<BagConfig>(r#"{"path": "x.bag", "loop": true}"#).is_err());
    let config = BagConfig {
        path: temp_file("never.bag"),
        pace: Pace::Fps(0.0),
        looping: false,
    };
    assert!(matches!(BagCamera::open(&config), Err(CameraError::Config(_))));
}

#[test]
fn corrupt_record_headers_are_named() {
    let (bytes, _) = BagSpec::valid("none").bytes();
    // The bag header record starts right after the 13-byte magic; its first field is "op=\x03".
    let magic = b"#ROSBAG V2.0\n".len();
    let find = |needle: &[u8]| {
        bytes
            .windows(needle.len())
            .position(|w| w == needle)
            .expect("field present")
    };

    let mut no_eq = bytes.clone();
    let at = find(b"op=\x03");
    no_eq[at + 2] = b'#';
    let path = temp_file("noeq.bag");
    std::fs::write(&path, &no_eq).expect("write");
    assert_format(
        &open_err(&path),
        &path,
        &[&format!("record at byte {magic}"), "no '='"],
    );

    let mut huge = bytes.clone();
    huge[magic..magic + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let path = temp_file("huge.bag");
    std::fs::write(&path, &huge).expect("write");
    assert_format(&open_err(&path), &path, &["truncated", "runs past the end"]);

    let mut no_op = bytes.clone();
    let at = find(b"op=\x05");
    no_op[at..at + 2].copy_from_slice(b"xx");
    let path = temp_file("noop.bag");
    std::fs::write(&path, &no_op).expect("write");
    assert_format(&open_err(&path), &path, &["'op' missing"]);
}
