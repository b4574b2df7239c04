//! A D415-like depth sensor model applied to exact rendered depth.
//!
//! The D415 is an active stereo camera: depth comes from the disparity `d = f b / z` between
//! its left (reference) and right imagers, baseline `b = 0.055 m`. The model, in order:
//! 1. **Stereo shadow**: background points that the right imager (at `+b` along the optical
//!    x axis) cannot see behind a nearer surface get no depth. The band lies on the left
//!    (smaller u) of foreground objects and is `f b (1/z_near - 1/z_far)` pixels wide, e.g.
//!    about 5 px beside a lying can at 0.7 m.
//! 2. **Edge holes**: pixels within `edge_band_px` of a depth discontinuity (a neighbour
//!    nearer by more than `edge_jump_m`) on the far side are invalid, as block matching fails
//!    on windows that straddle the edge.
//! 3. **Disparity noise**: Gaussian noise of `subpixel_px` on the disparity, so the depth error
//!    is `σ_z ≈ z² s / (f b)` (Intel's RMS formula). With the defaults, `f = 615 px` (the
//!    640×480 stream), `s = 0.08 px`: σ_z = 2.37 mm · (z / 1 m)², i.e. 0.38 mm at 0.4 m,
//!    1.16 mm at 0.7 m, 2.4 mm at 1 m.
//! 4. **Dropout**: a random `dropout_fraction` of the remaining pixels is lost.
//! 5. **Range** `min_range_m..=max_range_m` and 1 mm quantisation to u16 (0 = no depth).
//!
//! The random draws come from ChaCha8 seeded with the scene seed and stream = frame sequence
//! number (each row its own window of the stream), so frame `seq` of a given config is the same
//! bytes on every run, machine and thread count.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Metres per depth unit of the simulated camera (1 mm, as the D415 default).
pub const DEPTH_SCALE_M: f32 = 0.001;

/// Parameters of the depth noise model (see the module doc). `enabled = false` gives exact
/// depth, quantised to 1 mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Apply the model at all.
    pub enabled: bool,
    /// Stereo baseline, metres (D415: 0.055).
    pub baseline_m: f64,
    /// Focal length of the depth imagers in pixels at the stream resolution.
    pub depth_fx_px: f64,
    /// Standard deviation of the disparity error, pixels (subpixel accuracy, D415 ≈ 0.08).
    pub subpixel_px: f64,
    /// Invalidate the stereo shadow beside foreground objects.
    pub stereo_shadow: bool,
    /// Width of the invalid band on the far side of depth discontinuities, pixels (0: none).
    pub edge_band_px: u32,
    /// Depth step between neighbours that counts as a discontinuity, metres.
    pub edge_jump_m: f64,
    /// Fraction of valid pixels dropped at random, `0..=1`.
    pub dropout_fraction: f64,
    /// Nearest depth the sensor reports, metres.
    pub min_range_m: f64,
    /// Farthest depth the sensor reports, metres.
    pub max_range_m: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            baseline_m: 0.055,
            depth_fx_px: 615.0,
            subpixel_px: 0.08,
            stereo_shadow: true,
            edge_band_px: 1,
            edge_jump_m: 0.01,
            dropout_fraction: 0.002,
            min_range_m: 0.2,
            max_range_m: 10.0,
        }
    }
}

impl NoiseConfig {
    /// Checks every field; returns each problem, naming the key under `prefix`.
    pub fn validate(&self, prefix: &str) -> Vec<String> {
        let mut problems = Vec::new();
        let positive = [
            ("baseline_m", self.baseline_m),
            ("depth_fx_px", self.depth_fx_px),
            ("edge_jump_m", self.edge_jump_m),
            ("max_range_m", self.max_range_m),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                problems.push(format!("{prefix}.{key} = {v} must be finite and positive"));
            }
        }
        for (key, v) in [
            ("subpixel_px", self.subpixel_px),
            ("min_range_m", self.min_range_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                problems.push(format!("{prefix}.{key} = {v} must be finite and not negative"));
            }
        }
        if !(0.0..=1.0).contains(&self.dropout_fraction) {
            problems.push(format!(
                "{prefix}.dropout_fraction = {} must be in 0..=1",
                self.dropout_fraction
            ));
        }
        if self.min_range_m >= self.max_range_m {
            problems.push(format!(
                "{prefix}.min_range_m = {} must be below max_range_m = {}",
                self.min_range_m, self.max_range_m
            ));
        }
        if self.edge_band_px > 16 {
            problems.push(format!(
                "{prefix}.edge_band_px = {} is more than 16",
                self.edge_band_px
            ));
        }
        problems
    }

    /// The standard deviation of the depth error at depth `z_m` to first order,
    /// `z² s / (f b)`, metres.
    pub fn depth_sigma_m(&self, z_m: f64) -> f64 {
        z_m * z_m * self.subpixel_px / (self.depth_fx_px * self.baseline_m)
    }
}

/// Depth in metres to sensor units (1 mm), 0 where there is no depth or it does not fit a u16.
pub fn quantize(depth_m: &[f32]) -> Vec<u16> {
    depth_m.iter().map(|&z| quantize_one(z as f64)).collect()
}

fn quantize_one(z_m: f64) -> u16 {
    // Rounds half up by truncating `x + 0.5` (hot; no rounding instruction on baseline x86-64).
    let units = z_m * 1000.0 + 0.5;
    if units >= 1.0 && units < u16::MAX as f64 + 1.0 {
        units as u16
    } else {
        // Also NaN.
        0
    }
}

/// Applies the sensor model to an exact depth image (`width * height`, metres, 0 = none) and
/// returns it quantised. `shadow_fx_px` is the focal length of the image the depth is in (the
/// colour intrinsics it is registered to), which sets the width of the stereo shadow.
pub fn apply(
    config: &NoiseConfig,
    exact_m: &[f32],
    width: u32,
    height: u32,
    shadow_fx_px: f64,
    seed: u64,
    seq: u64,
) -> Vec<u16> {
    if !config.enabled {
        return quantize(exact_m);
    }
    let (w, h) = (width as usize, height as usize);
    let mut valid: Vec<bool> = exact_m.iter().map(|&z| z > 0.0).collect();
    if config.stereo_shadow {
        mark_stereo_shadow(exact_m, w, h, shadow_fx_px * config.baseline_m, &mut valid);
    }
    if config.edge_band_px > 0 {
        mark_edge_band(
            exact_m,
            w,
            h,
            config.edge_band_px as usize,
            config.edge_jump_m,
            &mut valid,
        );
    }
    let mut base_rng = ChaCha8Rng::seed_from_u64(seed);
    base_rng.set_stream(seq);
    let fb = config.depth_fx_px * config.baseline_m;
    let mut out = vec![0u16; exact_m.len()];
    // Rows in parallel; row v draws from its own window of the stream (2^32 words, far more
    // than a row uses), so the result does not depend on the number of threads.
    out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        let mut rng = base_rng.clone();
        rng.set_word_pos((v as u128) << 32);
        let start = v * w;
        for (u, out) in row.iter_mut().enumerate() {
            // Draw for every pixel, valid or not, so a change in one pixel's validity does not
            // shift the noise of the pixels after it.
            let noise: f64 = rng.sample(StandardNormal);
            let drop = rng.random::<f64>() < config.dropout_fraction;
            let (z, ok) = (exact_m[start + u], valid[start + u]);
            if !ok || drop {
                continue;
            }
            let disparity = fb / z as f64 + noise * config.subpixel_px;
            if disparity <= 0.0 {
                continue;
            }
            let noisy = fb / disparity;
            if noisy < config.min_range_m || noisy > config.max_range_m {
                continue;
            }
            *out = quantize_one(noisy);
        }
    });
    out
}

/// Marks the pixels the right imager cannot see. A pixel at column `u` with disparity `d(u)`
/// appears in the right image at `u - d(u)`; it is hidden when some pixel to its right in the
/// same row lands at or left of that spot with a larger disparity (it is nearer).
fn mark_stereo_shadow(depth_m: &[f32], w: usize, h: usize, fb_px_m: f64, valid: &mut [bool]) {
    for v in 0..h {
        let row = v * w;
        let mut min_right = f64::INFINITY;
        for u in (0..w).rev() {
            let z = depth_m[row + u];
            if z <= 0.0 {
                continue;
            }
            let x_right = u as f64 - fb_px_m / z as f64;
            // Half a pixel of slack, so a smooth slanted surface does not shadow itself.
            if x_right > min_right + 0.5 {
                valid[row + u] = false;
            }
            min_right = min_right.min(x_right);
        }
    }
}

/// Marks pixels that have a nearer neighbour (by more than `jump_m`) within `band` pixels
/// (Chebyshev distance), using a separable running minimum.
fn mark_edge_band(depth_m: &[f32], w: usize, h: usize, band: usize, jump_m: f64, valid: &mut [bool]) {
    let far = |z: f32| if z > 0.0 { z } else { f32::INFINITY };
    let mut row_min = vec![f32::INFINITY; w * h];
    for v in 0..h {
        let row = v * w;
        for u in 0..w {
            let (lo, hi) = (u.saturating_sub(band), (u + band).min(w - 1));
            row_min[row + u] = depth_m[row + lo..=row + hi]
                .iter()
                .map(|&z| far(z))
                .fold(f32::INFINITY, f32::min);
        }
    }
    for v in 0..h {
        let (lo, hi) = (v.saturating_sub(band), (v + band).min(h - 1));
        for u in 0..w {
            let z = depth_m[v * w + u];
            if z <= 0.0 {
                continue;
            }
            let nearest = (lo..=hi)
                .map(|vv| row_min[vv * w + u])
                .fold(f32::INFINITY, f32::min);
            if (z - nearest) as f64 > jump_m {
                valid[v * w + u] = false;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_rounds_to_millimetres_and_rejects_out_of_range() {
        assert_eq!(
            quantize(&[0.0, 0.7004, 0.7006, 70.0, f32::NAN]),
            vec![0, 700, 701, 0, 0]
        );
    }

    #[test]
    fn shadow_is_left_of_a_step_and_as_wide_as_the_disparity_jump() {
        // One row: background at 1.0 m, a foreground block at 0.5 m on columns 100..120.
        let w = 200;
        let mut depth = vec![1.0f32; w];
        depth[100..120].iter_mut().for_each(|z| *z = 0.5);
        let mut valid = vec![true; w];
        let fb = 615.0 * 0.055;
        mark_stereo_shadow(&depth, w, 1, fb, &mut valid);
        let hidden: Vec<usize> = (0..w).filter(|&u| !valid[u]).collect();
        // Width f b (1/0.5 - 1/1) = 33.8 px, right before column 100.
        let expected = (fb * (1.0 / 0.5 - 1.0)) as usize;
        assert!(
            hidden.iter().all(|&u| (100 - expected - 1..100).contains(&u)),
            "{hidden:?}"
        );
        assert!(
            hidden.len().abs_diff(expected) <= 1,
            "{} vs {expected}",
            hidden.len()
        );
    }
}
