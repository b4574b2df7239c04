//! Writes one simulated frame as PNG files to look at: `color.png`, `depth.png` (16-bit, mm)
//! with an 8-bit `depth_preview.png`, and `labels.png` (16-bit instance ids).
//!
//! Usage: `cargo run -p pickcell-camera --example sim_snapshot -- OUT_DIR [SEED] [OBJECTS] [preset]`
//! where the last word is `near_far` for [`SimPreset::UnoccludedNearFar`] or `cluster` for
//! touching objects in a 0.15 m cluster.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use pickcell_camera::sim::{SimCamera, SimPreset};

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), Box<dyn std::error::Error>> {
    let file = File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    encoder.write_header()?.write_image_data(data)?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(
        args.first()
            .ok_or("usage: sim_snapshot OUT_DIR [SEED] [OBJECTS] [near_far]")?,
    );
    let mut config = if args.get(3).map(String::as_str) == Some("near_far") {
        SimPreset::UnoccludedNearFar.config()
    } else {
        SimPreset::Default.config()
    };
    if args.get(3).map(String::as_str) == Some("cluster") {
        config.cluster_radius_m = Some(0.15);
        config.min_gap_m = 0.0;
    }
    if let Some(seed) = args.get(1) {
        config.seed = seed.parse().map_err(|e| format!("SEED {seed:?}: {e}"))?;
    }
    if let Some(count) = args.get(2) {
        config.object_count = count.parse().map_err(|e| format!("OBJECTS {count:?}: {e}"))?;
    }
    let camera = SimCamera::new(&config)?;
    let (frame, truth) = camera.capture_with_truth()?;
    std::fs::create_dir_all(&out).map_err(|e| format!("{}: {e}", out.display()))?;
    let (w, h) = (frame.color.width, frame.color.height);
    write_png(
        &out.join("color.png"),
        w,
        h,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &frame.color.data,
    )?;
    let be16 = |values: &[u16]| values.iter().flat_map(|v| v.to_be_bytes()).collect::<Vec<u8>>();
    write_png(
        &out.join("depth.png"),
        w,
        h,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &be16(&frame.depth.data),
    )?;
    // An 8-bit preview of the depth: 0.3 m white, 1.2 m dark, holes black.
    let preview: Vec<u8> = frame
        .depth
        .data
        .iter()
        .map(|&d| {
            if d == 0 {
                0
            } else {
                (255.0 - (d as f64 - 300.0) / 900.0 * 235.0).clamp(20.0, 255.0) as u8
            }
        })
        .collect();
    write_png(
        &out.join("depth_preview.png"),
        w,
        h,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &preview,
    )?;
    write_png(
        &out.join("labels.png"),
        w,
        h,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &be16(&truth.labels),
    )?;
    for o in &truth.objects {
        let t = o.camera_from_object.translation.vector;
        eprintln!(
            "object {:>2} {:<13} visible {:>6} projected {:>6} occluded {:.2} truncated {} at camera z {:.3} m",
            o.id,
            o.class.name(),
            o.visible_pixels,
            o.projected_pixels,
            o.occlusion_fraction,
            o.truncated,
            t.z
        );
    }
    Ok(())
}
