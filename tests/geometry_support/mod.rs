//! Loading the shared RGB-D scenes for the geometry tests and benchmarks: `camera.json`, the
//! 16-bit depth PNG and, for the tote, the 8-bit instance label PNG.

#![allow(dead_code, unreachable_pub)] // Each test binary uses a different part of this module.

use std::fs::File;
use std::path::{Path, PathBuf};

use pickcell::perception::Mask;
use pickcell_camera::{DepthImage, Intrinsics};

/// One recorded scene.
pub struct Scene {
    pub dir: PathBuf,
    pub intrinsics: Intrinsics,
    pub depth: DepthImage,
}

fn read_png(path: &Path) -> Result<(u32, u32, png::BitDepth, Vec<u8>), String> {
    let file = File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut decoder = png::Decoder::new(file);
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    if info.color_type != png::ColorType::Grayscale {
        return Err(format!(
            "{}: expected a grayscale PNG, got {:?}",
            path.display(),
            info.color_type
        ));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, info.bit_depth, buf))
}

/// Loads `camera.json` and `depth.png` of a scene folder under the shared data.
pub fn load_scene(relative: &str) -> Result<Option<Scene>, String> {
    let Some(dir) = pickcell_camera::shared_data::shared_path(relative) else {
        return Ok(None);
    };
    let cam_path = dir.join("camera.json");
    let text = std::fs::read_to_string(&cam_path).map_err(|e| format!("{}: {e}", cam_path.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", cam_path.display()))?;
    let num = |key: &str| {
        json.get(key)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| format!("{}: field {key} missing or not a number", cam_path.display()))
    };
    let intrinsics = Intrinsics {
        width: num("width")? as u32,
        height: num("height")? as u32,
        fx: num("fx")?,
        fy: num("fy")?,
        cx: num("cx")?,
        cy: num("cy")?,
    };
    let scale_m = num("depth_scale_m")? as f32;
    let depth_path = dir.join("depth.png");
    let (w, h, bits, raw) = read_png(&depth_path)?;
    if bits != png::BitDepth::Sixteen {
        return Err(format!("{}: expected 16-bit depth", depth_path.display()));
    }
    let data = raw
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    Ok(Some(Scene {
        dir,
        intrinsics,
        depth: DepthImage {
            width: w,
            height: h,
            data,
            scale_m,
        },
    }))
}

/// The instance masks of a label PNG (`0` background, `k` instance `k`), for `k = 1..=count`.
pub fn load_instance_masks(path: &Path, count: u8) -> Result<Vec<Mask>, String> {
    let (w, h, bits, raw) = read_png(path)?;
    if bits != png::BitDepth::Eight {
        return Err(format!("{}: expected 8-bit labels", path.display()));
    }
    (1..=count)
        .map(|k| {
            let full: Vec<bool> = raw.iter().map(|&l| l == k).collect();
            Mask::from_full(w, h, &full).ok_or_else(|| format!("{}: size mismatch", path.display()))
        })
        .collect()
}

/// The tote scene with its 8 instance masks.
pub fn load_tote() -> Result<Option<(Scene, Vec<Mask>)>, String> {
    let Some(scene) = load_scene("data/rgbd/tote-instance-masks")? else {
        return Ok(None);
    };
    let masks = load_instance_masks(&scene.dir.join("instance_label.png"), 8)?;
    Ok(Some((scene, masks)))
}
