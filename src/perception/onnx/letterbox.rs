//! Preprocessing: fitting an RGB8 frame into the model input (letterbox as ultralytics does it,
//! or stretch as YOLACT does it) as a planar `[3, H, W]` f32 tensor, and the exact affine map
//! between frame pixels and input pixels that boxes and masks are mapped back through.
//!
//! Coordinates are continuous: pixel `(x, y)` covers `[x, x + 1) × [y, y + 1)`, its centre is
//! `(x + 0.5, y + 0.5)`. The map is `u = x * scale_x + pad_x`, `v = y * scale_y + pad_y`, where
//! the scales are the ratio of the resized size to the frame size (after rounding, so the map is
//! what the resampling really did) and the pads are the whole-pixel offsets of the resized image.

use serde::{Deserialize, Serialize};

/// How a frame is fitted into the model input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ResizeMode {
    /// Keep the aspect ratio, scale to fit, centre, pad the rest (ultralytics `LetterBox`).
    Letterbox,
    /// Scale each axis to the input size independently (YOLACT).
    Stretch,
}

/// The affine map from frame pixels to model-input pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputTransform {
    /// Frame width in pixels.
    pub src_width: u32,
    /// Frame height in pixels.
    pub src_height: u32,
    /// Model input width in pixels.
    pub input_width: u32,
    /// Model input height in pixels.
    pub input_height: u32,
    /// Width of the resized frame inside the input.
    pub resized_width: u32,
    /// Height of the resized frame inside the input.
    pub resized_height: u32,
    /// Columns of padding left of the resized frame.
    pub pad_left: u32,
    /// Rows of padding above the resized frame.
    pub pad_top: u32,
}

impl InputTransform {
    /// Letterbox: scale `r = min(in_w / w, in_h / h)`, resized size `round(w r) × round(h r)`,
    /// padding split as ultralytics splits it (the smaller half on the left/top).
    pub fn letterbox(src_width: u32, src_height: u32, input_width: u32, input_height: u32) -> Self {
        let r = (input_width as f64 / src_width as f64).min(input_height as f64 / src_height as f64);
        let rw = ((src_width as f64 * r).round() as u32).clamp(1, input_width);
        let rh = ((src_height as f64 * r).round() as u32).clamp(1, input_height);
        Self {
            src_width,
            src_height,
            input_width,
            input_height,
            resized_width: rw,
            resized_height: rh,
            pad_left: (input_width - rw) / 2,
            pad_top: (input_height - rh) / 2,
        }
    }

    /// Stretch: each axis scaled to the input size, no padding.
    pub fn stretch(src_width: u32, src_height: u32, input_width: u32, input_height: u32) -> Self {
        Self {
            src_width,
            src_height,
            input_width,
            input_height,
            resized_width: input_width,
            resized_height: input_height,
            pad_left: 0,
            pad_top: 0,
        }
    }

    /// The transform for a mode.
    pub fn new(
        mode: ResizeMode,
        src_width: u32,
        src_height: u32,
        input_width: u32,
        input_height: u32,
    ) -> Self {
        match mode {
            ResizeMode::Letterbox => Self::letterbox(src_width, src_height, input_width, input_height),
            ResizeMode::Stretch => Self::stretch(src_width, src_height, input_width, input_height),
        }
    }

    /// Input pixels per frame pixel along x.
    pub fn scale_x(&self) -> f32 {
        self.resized_width as f32 / self.src_width as f32
    }

    /// Input pixels per frame pixel along y.
    pub fn scale_y(&self) -> f32 {
        self.resized_height as f32 / self.src_height as f32
    }

    /// A frame point in input coordinates.
    pub fn input_from_frame(&self, x: f32, y: f32) -> (f32, f32) {
        (
            x * self.scale_x() + self.pad_left as f32,
            y * self.scale_y() + self.pad_top as f32,
        )
    }

    /// An input point in frame coordinates (not clipped).
    pub fn frame_from_input(&self, u: f32, v: f32) -> (f32, f32) {
        (
            (u - self.pad_left as f32) / self.scale_x(),
            (v - self.pad_top as f32) / self.scale_y(),
        )
    }

    /// A box `[x0, y0, x1, y1]` in input pixels mapped to frame pixels and clipped to the frame.
    pub fn box_to_frame(&self, b: [f32; 4]) -> [f32; 4] {
        let (x0, y0) = self.frame_from_input(b[0], b[1]);
        let (x1, y1) = self.frame_from_input(b[2], b[3]);
        let (w, h) = (self.src_width as f32, self.src_height as f32);
        [
            x0.clamp(0.0, w),
            y0.clamp(0.0, h),
            x1.clamp(0.0, w),
            y1.clamp(0.0, h),
        ]
    }
}

/// Per-channel normalisation `(value - mean) / std` of 0..255 R, G, B values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalization {
    /// Subtracted from R, G, B.
    pub mean_rgb: [f32; 3],
    /// Divides R, G, B after the mean.
    pub std_rgb: [f32; 3],
}

impl Normalization {
    /// 0..255 to 0..1 (YOLO).
    pub const UNIT: Self = Self {
        mean_rgb: [0.0; 3],
        std_rgb: [255.0; 3],
    };
    /// ImageNet mean and standard deviation on the 0..255 scale (YOLACT).
    pub const IMAGENET: Self = Self {
        mean_rgb: [123.68, 116.78, 103.94],
        std_rgb: [58.40, 57.12, 57.38],
    };
}

/// Writes the frame (RGB8, `width * height * 3` bytes) into `out` (`3 * in_h * in_w` values,
/// planar R, G, B) through `t`: bilinear resampling with pixel centres aligned (the OpenCV
/// `INTER_LINEAR` formula `src = (dst + 0.5) / scale - 0.5`, clamped at the edges), a straight
/// copy when the scale is 1, padding with `pad_value` grey, then normalisation.
///
/// Returns an error naming the mismatch when the buffers do not fit `t`.
pub fn preprocess_rgb8(
    rgb: &[u8],
    t: &InputTransform,
    pad_value: u8,
    norm: &Normalization,
    out: &mut [f32],
) -> Result<(), String> {
    preprocess_rgb8_with(rgb, t, Some(pad_value), norm, out)
}

/// As [`preprocess_rgb8`], but with `pad_value = None` the padding is left as it is in `out`
/// (a caller that reuses one buffer for frames of one size fills it once).
pub fn preprocess_rgb8_with(
    rgb: &[u8],
    t: &InputTransform,
    pad_value: Option<u8>,
    norm: &Normalization,
    out: &mut [f32],
) -> Result<(), String> {
    let (sw, sh) = (t.src_width as usize, t.src_height as usize);
    let (iw, ih) = (t.input_width as usize, t.input_height as usize);
    if rgb.len() != sw * sh * 3 {
        return Err(format!(
            "image buffer has {} bytes, expected {sw}x{sh}x3 = {}",
            rgb.len(),
            sw * sh * 3
        ));
    }
    if out.len() != 3 * iw * ih {
        return Err(format!(
            "input buffer has {} values, expected 3x{ih}x{iw}",
            out.len()
        ));
    }
    let mut lut = [[0f32; 256]; 3];
    for (c, table) in lut.iter_mut().enumerate() {
        for (v, entry) in table.iter_mut().enumerate() {
            *entry = (v as f32 - norm.mean_rgb[c]) / norm.std_rgb[c];
        }
    }
    let (rw, rh) = (t.resized_width as usize, t.resized_height as usize);
    let (pl, pt) = (t.pad_left as usize, t.pad_top as usize);
    let plane = iw * ih;
    let (r_plane, rest) = out.split_at_mut(plane);
    let (g_plane, b_plane) = rest.split_at_mut(plane);
    let planes = [r_plane, g_plane, b_plane];
    for (c, p) in planes.into_iter().enumerate() {
        let Some(pad_value) = pad_value else { break };
        let pad = lut[c][pad_value as usize];
        for (y, row) in p.chunks_exact_mut(iw).enumerate() {
            if y < pt || y >= pt + rh {
                row.fill(pad);
            } else {
                row[..pl].fill(pad);
                row[pl + rw..].fill(pad);
            }
        }
    }
    let (r_plane, rest) = out.split_at_mut(plane);
    let (g_plane, b_plane) = rest.split_at_mut(plane);
    if rw == sw && rh == sh {
        for y in 0..sh {
            let src = &rgb[y * sw * 3..(y + 1) * sw * 3];
            let o = (y + pt) * iw + pl;
            let (r, g, b) = (
                &mut r_plane[o..o + sw],
                &mut g_plane[o..o + sw],
                &mut b_plane[o..o + sw],
            );
            for (x, px) in src.chunks_exact(3).enumerate() {
                r[x] = lut[0][px[0] as usize];
                g[x] = lut[1][px[1] as usize];
                b[x] = lut[2][px[2] as usize];
            }
        }
        return Ok(());
    }
    let taps = |dst: usize, scale: f64, src_len: usize| -> (usize, usize, f32) {
        let s = ((dst as f64 + 0.5) / scale - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(src_len - 1);
        let i1 = (i0 + 1).min(src_len - 1);
        (i0, i1, (s - i0 as f64).clamp(0.0, 1.0) as f32)
    };
    let sx = rw as f64 / sw as f64;
    let sy = rh as f64 / sh as f64;
    let xtaps: Vec<(usize, usize, f32)> = (0..rw).map(|x| taps(x, sx, sw)).collect();
    let mut row_top = vec![0f32; rw * 3];
    let mut row_bot = vec![0f32; rw * 3];
    for y in 0..rh {
        let (y0, y1, wy) = taps(y, sy, sh);
        for (row, sy) in [(&mut row_top, y0), (&mut row_bot, y1)] {
            let src = &rgb[sy * sw * 3..(sy + 1) * sw * 3];
            for (x, &(x0, x1, wx)) in xtaps.iter().enumerate() {
                for c in 0..3 {
                    let a = src[x0 * 3 + c] as f32;
                    let b = src[x1 * 3 + c] as f32;
                    row[x * 3 + c] = a + (b - a) * wx;
                }
            }
        }
        let o = (y + pt) * iw + pl;
        let (r, g, b) = (
            &mut r_plane[o..o + rw],
            &mut g_plane[o..o + rw],
            &mut b_plane[o..o + rw],
        );
        for x in 0..rw {
            let v = |c: usize| {
                let top = row_top[x * 3 + c];
                top + (row_bot[x * 3 + c] - top) * wy
            };
            r[x] = (v(0) - norm.mean_rgb[0]) / norm.std_rgb[0];
            g[x] = (v(1) - norm.mean_rgb[1]) / norm.std_rgb[1];
            b[x] = (v(2) - norm.mean_rgb[2]) / norm.std_rgb[2];
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_of_640x480_into_640_pads_80_rows_and_maps_back() {
        let t = InputTransform::letterbox(640, 480, 640, 640);
        assert_eq!(
            (t.resized_width, t.resized_height, t.pad_left, t.pad_top),
            (640, 480, 0, 80)
        );
        let t = InputTransform::letterbox(640, 480, 320, 320);
        assert_eq!(
            (t.resized_width, t.resized_height, t.pad_left, t.pad_top),
            (320, 240, 0, 40)
        );
        let (u, v) = t.input_from_frame(100.0, 200.0);
        assert_eq!((u, v), (50.0, 140.0));
        assert_eq!(t.frame_from_input(u, v), (100.0, 200.0));
        assert_eq!(
            t.box_to_frame([-5.0, 30.0, 400.0, 141.0]),
            [0.0, 0.0, 640.0, 202.0]
        );
        // Odd padding: ultralytics puts the smaller half on top.
        let t = InputTransform::letterbox(100, 51, 100, 100);
        assert_eq!((t.resized_height, t.pad_top), (51, 24));
    }

    #[test]
    fn identity_scale_copies_pixels_and_pads_with_114() {
        let rgb: Vec<u8> = (0..4 * 2 * 3).map(|i| i as u8 * 10).collect();
        let t = InputTransform::letterbox(4, 2, 4, 4);
        let mut out = vec![f32::NAN; 3 * 16];
        preprocess_rgb8(&rgb, &t, 114, &Normalization::UNIT, &mut out).expect("sizes fit");
        // Row 0 is padding; row 1 holds frame row 0.
        assert_eq!(out[0], 114.0 / 255.0);
        assert_eq!(out[4 + 1], rgb[3] as f32 / 255.0); // R of pixel (1, 0)
        assert_eq!(out[16 + 4 + 1], rgb[4] as f32 / 255.0); // G of pixel (1, 0)
        assert_eq!(out[32 + 2 * 4 + 3], rgb[(4 + 3) * 3 + 2] as f32 / 255.0); // B of (3, 1)
        assert_eq!(out[32 + 3 * 4], 114.0 / 255.0);
    }

    #[test]
    fn halving_averages_pixel_pairs_and_wrong_sizes_are_errors() {
        // A 4x2 image halved to 2x1: each output is the mean of a 2x2 block.
        let mut rgb = vec![0u8; 4 * 2 * 3];
        for (i, px) in rgb.chunks_exact_mut(3).enumerate() {
            px.copy_from_slice(&[(i * 20) as u8, 100, 0]);
        }
        let t = InputTransform::stretch(4, 2, 2, 1);
        let mut out = vec![0f32; 3 * 2];
        preprocess_rgb8(&rgb, &t, 114, &Normalization::UNIT, &mut out).expect("sizes fit");
        let block0 = (0.0 + 20.0 + 80.0 + 100.0) / 4.0;
        assert!((out[0] * 255.0 - block0).abs() < 1e-3, "{}", out[0] * 255.0);
        assert!((out[2] * 255.0 - 100.0).abs() < 1e-3);
        assert!(preprocess_rgb8(&rgb[1..], &t, 114, &Normalization::UNIT, &mut out).is_err());
        assert!(preprocess_rgb8(&rgb, &t, 114, &Normalization::UNIT, &mut out[1..]).is_err());
        // Without padding the pad cells keep what they had.
        let t = InputTransform::letterbox(4, 2, 4, 4);
        let mut out = vec![-7.0f32; 3 * 16];
        preprocess_rgb8_with(&rgb[..24], &t, None, &Normalization::UNIT, &mut out).expect("fits");
        assert_eq!((out[0], out[3 * 4 + 3]), (-7.0, -7.0));
        assert_eq!(out[4], 0.0);
    }
}
