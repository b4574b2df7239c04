//! Helpers shared by the perception and overlay tests: a scene-folder loader (colour, depth,
//! camera.json), temporary folders, and mask comparison.

#![allow(dead_code, unreachable_pub)] // Each test crate uses a different part of this module.

use std::path::{Path, PathBuf};
use std::time::Duration;

use pickcell::perception::Mask;
use pickcell_camera::{ColorImage, DepthImage, Frame, Intrinsics};

/// Decodes a PNG into (width, height, color type, bit depth, bytes).
pub fn read_png(path: &Path) -> (u32, u32, png::ColorType, png::BitDepth, Vec<u8>) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    buf.truncate(info.buffer_size());
    (info.width, info.height, info.color_type, info.bit_depth, buf)
}

/// Loads a recorded scene folder (`color.png`, `depth.png`, `camera.json`) as frame 0, with
/// `source` set to the folder.
pub fn load_scene(dir: &Path) -> Frame {
    let text = std::fs::read_to_string(dir.join("camera.json")).expect("camera.json");
    let cam: serde_json::Value = serde_json::from_str(&text).expect("camera.json is JSON");
    let num = |k: &str| cam[k].as_f64().unwrap_or_else(|| panic!("camera.json: {k}"));
    let intrinsics = Intrinsics {
        width: num("width") as u32,
        height: num("height") as u32,
        fx: num("fx"),
        fy: num("fy"),
        cx: num("cx"),
        cy: num("cy"),
    };
    let (w, h, ct, bd, rgb) = read_png(&dir.join("color.png"));
    assert_eq!(
        (ct, bd),
        (png::ColorType::Rgb, png::BitDepth::Eight),
        "color.png format"
    );
    let (dw, dh, dct, dbd, raw) = read_png(&dir.join("depth.png"));
    assert_eq!(
        (dct, dbd),
        (png::ColorType::Grayscale, png::BitDepth::Sixteen),
        "depth.png format"
    );
    assert_eq!((w, h, dw, dh), (intrinsics.width, intrinsics.height, w, h));
    let depth: Vec<u16> = raw
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Frame {
        seq: 0,
        device_time: Duration::ZERO,
        color: ColorImage {
            width: w,
            height: h,
            data: rgb,
        },
        depth: DepthImage {
            width: w,
            height: h,
            data: depth,
            scale_m: num("depth_scale_m") as f32,
        },
        intrinsics,
        source: Some(dir.to_path_buf()),
    }
}

/// A fresh, empty temporary folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pickcell-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// Writes a grayscale PNG (8- or 16-bit) of `values`.
pub fn write_gray_png(path: &Path, width: u32, height: u32, values: &[u16], sixteen: bool) {
    let file = std::fs::File::create(path).expect("create png");
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(png::ColorType::Grayscale);
    let data: Vec<u8> = if sixteen {
        enc.set_depth(png::BitDepth::Sixteen);
        values.iter().flat_map(|v| v.to_be_bytes()).collect()
    } else {
        enc.set_depth(png::BitDepth::Eight);
        values
            .iter()
            .map(|&v| u8::try_from(v).expect("8-bit value"))
            .collect()
    };
    let mut writer = enc.write_header().expect("png header");
    writer.write_image_data(&data).expect("png data");
    writer.finish().expect("png finish");
}

/// Intersection over union of two masks of the same frame (0 when both are empty).
pub fn iou(a: &Mask, b: &Mask) -> f64 {
    let inter = a.pixels().filter(|&(x, y)| b.contains(x, y)).count();
    let union = a.count() + b.count() - inter;
    if union == 0 {
        0.0
    } else {
        inter as f64 / union as f64
    }
}

/// A frame of the given intrinsics with a grey colour image and the given depth (m per unit
/// `scale_m`).
pub fn synthetic_frame(intrinsics: Intrinsics, depth: Vec<u16>, scale_m: f32) -> Frame {
    let (w, h) = (intrinsics.width, intrinsics.height);
    Frame {
        seq: 7,
        device_time: Duration::from_millis(100),
        color: ColorImage {
            width: w,
            height: h,
            data: vec![128; w as usize * h as usize * 3],
        },
        depth: DepthImage {
            width: w,
            height: h,
            data: depth,
            scale_m,
        },
        intrinsics,
        source: None,
    }
}

/// When `PICKCELL_OVERLAY_DIR` is set, draws `detections` over the frame's colour image into
/// `$PICKCELL_OVERLAY_DIR/<name>.png` for a person to look at; otherwise does nothing.
pub fn maybe_write_overlay(name: &str, frame: &Frame, detections: &[pickcell::perception::Detection]) {
    let Some(dir) = std::env::var_os("PICKCELL_OVERLAY_DIR") else {
        return;
    };
    let items: Vec<pickcell::overlay::OverlayItem> = detections
        .iter()
        .enumerate()
        .map(|(k, d)| pickcell::overlay::OverlayItem::from_detection(k as u32 + 1, d))
        .collect();
    let image = pickcell::overlay::render_overlay(&frame.color, &frame.intrinsics, &items);
    let path = PathBuf::from(dir).join(format!("{name}.png"));
    pickcell::overlay::write_png(&path, &image).expect("write overlay");
    eprintln!("overlay written to {}", path.display());
}
