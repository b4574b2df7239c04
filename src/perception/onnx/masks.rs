//! Mask assembly: prototypes × coefficients, sigmoid, crop to the box, upsample to the frame.
//!
//! The mask is computed directly in frame pixels: for each frame pixel inside the box (its
//! centre in `[x0, x1) × [y0, y1)`), the pixel centre is mapped into the model input through
//! the exact [`InputTransform`], then into prototype cells (a prototype cell covers
//! `input / proto` input pixels), and the mask logit `Σ_k c_k P_k` is sampled there bilinearly
//! with cell centres aligned (PyTorch `interpolate(..., align_corners=False)`, clamped at the
//! border). The pixel is set when `sigmoid(logit) > threshold`, i.e. `logit > ln(t / (1 - t))`.
//! One resampling from prototypes to frame, no intermediate input-size mask.

use crate::perception::{Mask, PixelRect};

use super::letterbox::InputTransform;

/// Memory order of a prototype tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProtoLayout {
    /// `[K, H, W]` (YOLO `output1` without the batch axis).
    Chw,
    /// `[H, W, K]` (YOLACT `proto`).
    Hwc,
}

/// A borrowed prototype tensor.
#[derive(Debug, Clone, Copy)]
pub struct Protos<'a> {
    /// The values.
    pub data: &'a [f32],
    /// Number of prototypes `K`.
    pub channels: usize,
    /// Prototype rows.
    pub height: usize,
    /// Prototype columns.
    pub width: usize,
    /// Memory order.
    pub layout: ProtoLayout,
}

impl Protos<'_> {
    /// Checks that the data length matches the dimensions.
    pub fn check(&self) -> Result<(), String> {
        let n = self.channels * self.height * self.width;
        if self.data.len() != n || n == 0 {
            return Err(format!(
                "prototypes have {} values, expected {}x{}x{}",
                self.data.len(),
                self.channels,
                self.height,
                self.width
            ));
        }
        Ok(())
    }

    /// Logits `Σ_k c_k P_k` over the cell rectangle `rows × cols`, row-major.
    fn logits(&self, coeffs: &[f32], rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> Vec<f32> {
        let (h, w) = (rows.len(), cols.len());
        let mut out = vec![0f32; h * w];
        match self.layout {
            ProtoLayout::Chw => {
                let plane = self.height * self.width;
                for (k, &c) in coeffs.iter().enumerate() {
                    let p = &self.data[k * plane..(k + 1) * plane];
                    for (r, row_out) in rows.clone().zip(out.chunks_exact_mut(w)) {
                        let src = &p[r * self.width + cols.start..r * self.width + cols.end];
                        for (o, s) in row_out.iter_mut().zip(src) {
                            *o += c * s;
                        }
                    }
                }
            }
            ProtoLayout::Hwc => {
                let k = self.channels;
                for (r, row_out) in rows.clone().zip(out.chunks_exact_mut(w)) {
                    for (col, o) in cols.clone().zip(row_out.iter_mut()) {
                        let cell = &self.data[(r * self.width + col) * k..(r * self.width + col + 1) * k];
                        *o = cell.iter().zip(coeffs).map(|(p, c)| p * c).sum();
                    }
                }
            }
        }
        out
    }
}

/// The frame pixels whose centres lie in `bbox_frame` (`[x0, y0, x1, y1]`, frame pixels,
/// already clipped to the frame): columns `c0..c1`, rows `r0..r1`.
pub fn pixel_range(bbox_frame: [f32; 4], width: u32, height: u32) -> (u32, u32, u32, u32) {
    // Centre x + 0.5 >= x0  <=>  x >= x0 - 0.5; centre < x1  <=>  x < x1 - 0.5.
    let first = |v: f32, max: u32| ((v - 0.5).ceil().max(0.0) as u32).min(max);
    let c0 = first(bbox_frame[0], width);
    let c1 = first(bbox_frame[2], width).max(c0);
    let r0 = first(bbox_frame[1], height);
    let r1 = first(bbox_frame[3], height).max(r0);
    (c0, c1, r0, r1)
}

/// Bilinear taps for sample position `s` (in cell units, centres at `i + 0.5`) over `len` cells.
fn taps(s: f32, len: usize) -> (usize, usize, f32) {
    let p = (s - 0.5).max(0.0);
    let i0 = (p.floor() as usize).min(len - 1);
    let i1 = (i0 + 1).min(len - 1);
    (i0, i1, (p - i0 as f32).clamp(0.0, 1.0))
}

/// The instance mask of one detection, in frame pixels, with `roi` the box's pixel range.
///
/// `coeffs` has `protos.channels` values; `bbox_frame` is the detection box in frame pixels;
/// `t` maps the frame into the model input; `threshold` is the probability cut (0..1).
pub fn assemble_mask(
    protos: &Protos<'_>,
    coeffs: &[f32],
    bbox_frame: [f32; 4],
    t: &InputTransform,
    threshold: f32,
) -> Mask {
    let (fw, fh) = (t.src_width, t.src_height);
    let (c0, c1, r0, r1) = pixel_range(bbox_frame, fw, fh);
    let roi = PixelRect {
        x: c0,
        y: r0,
        w: c1 - c0,
        h: r1 - r0,
    };
    if roi.w == 0 || roi.h == 0 || coeffs.len() != protos.channels {
        return Mask {
            frame_width: fw,
            frame_height: fh,
            roi: PixelRect::default(),
            bits: Vec::new(),
        };
    }
    let logit_cut = (threshold / (1.0 - threshold)).ln();
    // Frame pixel centre -> input -> prototype cells.
    let cells_per_input_x = protos.width as f32 / t.input_width as f32;
    let cells_per_input_y = protos.height as f32 / t.input_height as f32;
    let xs: Vec<(usize, usize, f32)> = (c0..c1)
        .map(|x| {
            let (u, _) = t.input_from_frame(x as f32 + 0.5, 0.0);
            taps(u * cells_per_input_x, protos.width)
        })
        .collect();
    let ys: Vec<(usize, usize, f32)> = (r0..r1)
        .map(|y| {
            let (_, v) = t.input_from_frame(0.0, y as f32 + 0.5);
            taps(v * cells_per_input_y, protos.height)
        })
        .collect();
    let col_lo = xs.iter().map(|t| t.0).min().unwrap_or(0);
    let col_hi = xs.iter().map(|t| t.1).max().unwrap_or(0) + 1;
    let row_lo = ys.iter().map(|t| t.0).min().unwrap_or(0);
    let row_hi = ys.iter().map(|t| t.1).max().unwrap_or(0) + 1;
    let logits = protos.logits(coeffs, row_lo..row_hi, col_lo..col_hi);
    let lw = col_hi - col_lo;
    // Separable: interpolate every prototype row of the region along x once (one value per
    // frame column), then each pixel is one lerp between two of those rows.
    let mut along_x = vec![0f32; (row_hi - row_lo) * xs.len()];
    for (r, out) in along_x.chunks_exact_mut(xs.len()).enumerate() {
        let row = &logits[r * lw..(r + 1) * lw];
        for (o, &(x0, x1, wx)) in out.iter_mut().zip(&xs) {
            let (a, b) = (row[x0 - col_lo], row[x1 - col_lo]);
            *o = a + (b - a) * wx;
        }
    }
    let mut bits = Vec::with_capacity(roi.w as usize * roi.h as usize);
    let n = xs.len();
    for &(y0, y1, wy) in &ys {
        let top = &along_x[(y0 - row_lo) * n..(y0 - row_lo + 1) * n];
        let bottom = &along_x[(y1 - row_lo) * n..(y1 - row_lo + 1) * n];
        bits.extend(top.iter().zip(bottom).map(|(a, b)| a + (b - a) * wy > logit_cut));
    }
    Mask {
        frame_width: fw,
        frame_height: fh,
        roi,
        bits,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: the full-resolution logit image computed naively at every frame pixel
    /// (map the centre to input, to cells, clamp, four taps, Σ_k c_k P_k at each tap), then
    /// the box cut. Random prototypes, coefficients, frame sizes, letterbox or stretch, boxes
    /// partly outside the frame.
    #[test]
    fn region_limited_separable_masks_match_brute_force_on_random_inputs() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for round in 0..60 {
            let (fw, fh) = (rng.random_range(8..90u32), rng.random_range(8..90u32));
            let (iw, ih) = (rng.random_range(2..12u32) * 8, rng.random_range(2..12u32) * 8);
            let (pw, ph) = ((iw / 4) as usize, (ih / 4) as usize);
            let k = rng.random_range(1..5usize);
            let layout = if round % 2 == 0 {
                ProtoLayout::Chw
            } else {
                ProtoLayout::Hwc
            };
            let data: Vec<f32> = (0..k * pw * ph).map(|_| rng.random_range(-1.0..1.0)).collect();
            let protos = Protos {
                data: &data,
                channels: k,
                height: ph,
                width: pw,
                layout,
            };
            let at = |c: usize, r: usize, x: usize| match layout {
                ProtoLayout::Chw => data[(c * ph + r) * pw + x],
                ProtoLayout::Hwc => data[(r * pw + x) * k + c],
            };
            let coeffs: Vec<f32> = (0..k).map(|_| rng.random_range(-2.0..2.0)).collect();
            let t = if round % 3 == 0 {
                InputTransform::stretch(fw, fh, iw, ih)
            } else {
                InputTransform::letterbox(fw, fh, iw, ih)
            };
            let x0 = rng.random_range(-10.0..fw as f32);
            let y0 = rng.random_range(-10.0..fh as f32);
            let (u0, v0) = t.input_from_frame(x0, y0);
            let (u1, v1) =
                t.input_from_frame(x0 + rng.random_range(0.0..60.0), y0 + rng.random_range(0.0..60.0));
            let bbox = t.box_to_frame([u0, v0, u1, v1]);
            let threshold = rng.random_range(0.2..0.8f32);
            let m = assemble_mask(&protos, &coeffs, bbox, &t, threshold);
            for y in 0..fh {
                for x in 0..fw {
                    let (cxp, cyp) = (x as f32 + 0.5, y as f32 + 0.5);
                    let in_box = cxp >= bbox[0] && cxp < bbox[2] && cyp >= bbox[1] && cyp < bbox[3];
                    let (u, v) = t.input_from_frame(cxp, cyp);
                    let (sx, sy) = (u * pw as f32 / iw as f32, v * ph as f32 / ih as f32);
                    let (px, py) = ((sx - 0.5).max(0.0), (sy - 0.5).max(0.0));
                    let (ix0, iy0) = (
                        (px.floor() as usize).min(pw - 1),
                        (py.floor() as usize).min(ph - 1),
                    );
                    let (ix1, iy1) = ((ix0 + 1).min(pw - 1), (iy0 + 1).min(ph - 1));
                    let (wx, wy) = (
                        (px - ix0 as f32).clamp(0.0, 1.0),
                        (py - iy0 as f32).clamp(0.0, 1.0),
                    );
                    let logit = |r: usize, c: usize| (0..k).map(|ch| coeffs[ch] * at(ch, r, c)).sum::<f32>();
                    let top = logit(iy0, ix0) + (logit(iy0, ix1) - logit(iy0, ix0)) * wx;
                    let bot = logit(iy1, ix0) + (logit(iy1, ix1) - logit(iy1, ix0)) * wx;
                    let value = top + (bot - top) * wy;
                    let cut = (threshold / (1.0 - threshold)).ln();
                    // Values within float noise of the cut may go either way.
                    if (value - cut).abs() > 1e-4 {
                        assert_eq!(
                            m.contains(x, y),
                            in_box && value > cut,
                            "round {round} pixel ({x}, {y})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn pixel_range_uses_pixel_centres() {
        assert_eq!(pixel_range([10.0, 20.0, 15.0, 22.0], 100, 100), (10, 15, 20, 22));
        assert_eq!(pixel_range([10.4, 20.6, 15.5, 22.4], 100, 100), (10, 15, 21, 22));
        assert_eq!(pixel_range([0.0, 0.0, 100.0, 100.0], 100, 100), (0, 100, 0, 100));
        assert_eq!(pixel_range([5.0, 5.0, 5.2, 5.2], 100, 100), (5, 5, 5, 5));
    }

    /// A prototype tensor that is +1 on a block of cells and -1 elsewhere, at identity
    /// scale (proto = input = frame): the mask is the block cut to the box, exactly.
    #[test]
    fn mask_is_the_prototype_block_cut_to_the_box() {
        let (w, h) = (16usize, 12usize);
        let mut chw = vec![-1f32; 2 * w * h];
        for y in 3..9 {
            for x in 4..12 {
                chw[y * w + x] = 1.0;
            }
        }
        // Channel 1 is a constant that the zero coefficient must ignore.
        chw[w * h..].fill(100.0);
        let protos = Protos {
            data: &chw,
            channels: 2,
            height: h,
            width: w,
            layout: ProtoLayout::Chw,
        };
        let t = InputTransform::stretch(w as u32, h as u32, w as u32, h as u32);
        let m = assemble_mask(&protos, &[2.0, 0.0], [2.0, 5.0, 10.0, 12.0], &t, 0.5);
        assert_eq!(
            m.roi,
            PixelRect {
                x: 2,
                y: 5,
                w: 8,
                h: 7
            }
        );
        for y in 0..h as u32 {
            for x in 0..w as u32 {
                let inside_block = (4..12).contains(&x) && (3..9).contains(&y);
                let inside_box = (2..10).contains(&x) && (5..12).contains(&y);
                assert_eq!(m.contains(x, y), inside_block && inside_box, "pixel ({x}, {y})");
            }
        }
        // The same tensor as HWC gives the same mask.
        let mut hwc = vec![0f32; 2 * w * h];
        for i in 0..w * h {
            hwc[i * 2] = chw[i];
            hwc[i * 2 + 1] = chw[w * h + i];
        }
        let protos_hwc = Protos {
            data: &hwc,
            layout: ProtoLayout::Hwc,
            ..protos
        };
        assert_eq!(
            assemble_mask(&protos_hwc, &[2.0, 0.0], [2.0, 5.0, 10.0, 12.0], &t, 0.5),
            m
        );
    }

    /// Letterbox 8x4 frame into 8x8 input with 2x2 prototypes (one cell = 4x4 input pixels):
    /// the logit is linear in x along the prototype row, so the mask edge falls where the
    /// bilinear interpolation crosses zero, which we compute by hand.
    #[test]
    fn mask_edge_through_letterbox_and_upsampling_is_where_the_interpolation_crosses_zero() {
        // Cells: left column -3, right column +1 (both rows).
        let chw = [-3.0f32, 1.0, -3.0, 1.0];
        let protos = Protos {
            data: &chw,
            channels: 1,
            height: 2,
            width: 2,
            layout: ProtoLayout::Chw,
        };
        let t = InputTransform::letterbox(8, 4, 8, 8);
        assert_eq!(t.pad_top, 2);
        let m = assemble_mask(&protos, &[1.0], [0.0, 0.0, 8.0, 4.0], &t, 0.5);
        // Frame x centre (x + 0.5) = input u; cell position p = u / 4 - 0.5, weight p clamped to
        // 0..1; logit = -3 + 4 p > 0  <=>  p > 0.75  <=>  u > 5  <=>  x >= 5.
        for y in 0..4 {
            for x in 0..8 {
                assert_eq!(m.contains(x, y), x >= 5, "pixel ({x}, {y})");
            }
        }
        // sigmoid > 0.9 <=> logit > ln 9 = 2.197, but the logit never exceeds the right
        // column's +1 (the weight is clamped at the border): nothing.
        assert_eq!(
            assemble_mask(&protos, &[1.0], [0.0, 0.0, 8.0, 4.0], &t, 0.9).count(),
            0
        );
    }
}
