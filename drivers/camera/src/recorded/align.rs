//! Depth-to-colour alignment: the depth image re-rendered in the colour camera, as
//! librealsense's `rs2::align` (align to colour) does it.
//!
//! Each depth pixel is a small square on the surface it sees. Its two corners
//! `(u - 0.5, v - 0.5)` and `(u + 0.5, v + 0.5)` are deprojected at the pixel's depth with the
//! depth intrinsics, moved into the colour camera with `color_from_depth`, and projected with
//! the colour intrinsics; every colour pixel the projected rectangle covers gets the depth.
//! Where several depth pixels cover one colour pixel the nearest wins (librealsense keeps the
//! smallest non-zero value); colour pixels nothing covers stay 0 (no depth).
//!
//! Two details differ from librealsense's generic C++ path, on purpose:
//! - the value written is the point's depth in the *colour* camera (z after the transform),
//!   so deprojecting the aligned image with the colour intrinsics gives the right points;
//!   librealsense copies the depth camera's z, which is off by the cameras' relative tilt;
//! - a colour pixel counts as covered when the rectangle overlaps it with positive area, so a
//!   corner exactly on a pixel border does not claim the neighbour (with equal cameras the
//!   result is the input, as librealsense's SSE path gets by using one corner only).
//!
//! Footprints wider or taller than [`MAX_FOOTPRINT_PX`] colour pixels (a point almost at the
//! colour camera) and points behind the colour camera are dropped.

use nalgebra::{Isometry3, Vector3};

use crate::{DepthImage, Intrinsics};

/// The largest footprint, in colour pixels each way, that one depth pixel may fill.
pub const MAX_FOOTPRINT_PX: i64 = 64;

/// Overlaps thinner than this (colour pixels) do not count, so rounding in the projection
/// does not make a footprint edge on a pixel border claim the neighbour.
const COVER_EPS_PX: f64 = 1e-6;

/// Re-renders `depth` (seen by a camera with `depth_intr`) in the colour camera `color_intr`,
/// `color_from_depth` taking points from the depth camera's optical frame to the colour
/// camera's (metres). The result has the colour image's size and the input's `scale_m`.
///
/// Fails when the depth buffer does not match `depth_intr` in size or the depth scale is not
/// finite and positive. Depth values of 0 are no data and are skipped.
///
/// ```
/// use nalgebra::Isometry3;
/// use pickcell_camera::{DepthImage, Intrinsics};
/// use pickcell_camera::recorded::align_depth_to_color;
///
/// let intr = Intrinsics { width: 4, height: 3, fx: 4.0, fy: 4.0, cx: 1.5, cy: 1.0 };
/// let depth = DepthImage { width: 4, height: 3, data: (1..=12).map(|d| 1000 + d).collect(), scale_m: 0.001 };
/// let aligned = align_depth_to_color(&depth, &intr, &intr, &Isometry3::identity()).unwrap();
/// assert_eq!(aligned.data, depth.data);
/// ```
pub fn align_depth_to_color(
    depth: &DepthImage,
    depth_intr: &Intrinsics,
    color_intr: &Intrinsics,
    color_from_depth: &Isometry3<f64>,
) -> Result<DepthImage, String> {
    depth_intr
        .validate()
        .map_err(|e| format!("depth intrinsics: {e}"))?;
    color_intr
        .validate()
        .map_err(|e| format!("colour intrinsics: {e}"))?;
    let (dw, dh) = (depth_intr.width as usize, depth_intr.height as usize);
    if depth.width != depth_intr.width || depth.height != depth_intr.height || depth.data.len() != dw * dh {
        return Err(format!(
            "depth image is {}x{} with {} values but the depth intrinsics are for {dw}x{dh}",
            depth.width,
            depth.height,
            depth.data.len()
        ));
    }
    if !(depth.scale_m.is_finite() && depth.scale_m > 0.0) {
        return Err(format!(
            "depth scale {} m is not finite and positive",
            depth.scale_m
        ));
    }
    let (cw, ch) = (color_intr.width as usize, color_intr.height as usize);
    let mut out = vec![0u16; cw * ch];
    let scale = f64::from(depth.scale_m);
    let rot = color_from_depth.rotation.to_rotation_matrix();
    let r = rot.matrix();
    let t = color_from_depth.translation.vector;
    let (c0, c1, c2) = (
        r.column(0).into_owned(),
        r.column(1).into_owned(),
        r.column(2).into_owned(),
    );
    // Normalised image coordinates of the pixel borders: border i is at pixel coordinate i - 0.5.
    let xs: Vec<f64> = (0..=dw)
        .map(|i| (i as f64 - 0.5 - depth_intr.cx) / depth_intr.fx)
        .collect();
    let ys: Vec<f64> = (0..=dh)
        .map(|j| (j as f64 - 0.5 - depth_intr.cy) / depth_intr.fy)
        .collect();
    let xc: Vec<f64> = (0..dw)
        .map(|i| (i as f64 - depth_intr.cx) / depth_intr.fx)
        .collect();
    let yc: Vec<f64> = (0..dh)
        .map(|j| (j as f64 - depth_intr.cy) / depth_intr.fy)
        .collect();
    let (r20, r21, r22) = (r[(2, 0)], r[(2, 1)], r[(2, 2)]);
    let (fx, fy, cx, cy) = (color_intr.fx, color_intr.fy, color_intr.cx, color_intr.cy);
    let project = |ray: Vector3<f64>, z: f64| -> Option<(f64, f64, f64)> {
        let p = ray * z + t;
        if p.z.is_nan() || p.z <= 0.0 {
            return None;
        }
        Some((fx * p.x / p.z + cx, fy * p.y / p.z + cy, p.z))
    };
    for v in 0..dh {
        for u in 0..dw {
            let d = depth.data[v * dw + u];
            if d == 0 {
                continue;
            }
            let z = f64::from(d) * scale;
            let ray0 = c0 * xs[u] + c1 * ys[v] + c2;
            let ray1 = c0 * xs[u + 1] + c1 * ys[v + 1] + c2;
            let (Some((x0, y0, _)), Some((x1, y1, _))) = (project(ray0, z), project(ray1, z)) else {
                continue;
            };
            // Depth of the pixel centre in the colour camera: the z row of R (x, y, 1) z + t.
            let zc = z * (r20 * xc[u] + r21 * yc[v] + r22) + t.z;
            if zc.is_nan() || zc <= 0.0 {
                continue;
            }
            // Round half up (zc > 0); the cast saturates at u16::MAX; 0 would mean no depth.
            let value = ((zc / scale + 0.5) as u16).max(1);
            let (ax, bx) = (x0.min(x1), x0.max(x1));
            let (ay, by) = (y0.min(y1), y0.max(y1));
            if !(ax.is_finite() && bx.is_finite() && ay.is_finite() && by.is_finite()) {
                continue;
            }
            let limit = MAX_FOOTPRINT_PX as f64;
            if bx - ax > limit || by - ay > limit || bx < -limit || ax > (cw as f64) + limit {
                continue;
            }
            if by < -limit || ay > (ch as f64) + limit {
                continue;
            }
            // Pixels overlapping [a, b] with positive area: first floor(a + 0.5), last ceil(b + 0.5) - 1.
            let px0 = floor_i64(ax + 0.5 + COVER_EPS_PX);
            let px1 = ceil_i64(bx + 0.5 - COVER_EPS_PX) - 1;
            let py0 = floor_i64(ay + 0.5 + COVER_EPS_PX);
            let py1 = ceil_i64(by + 0.5 - COVER_EPS_PX) - 1;
            if px1 - px0 >= MAX_FOOTPRINT_PX || py1 - py0 >= MAX_FOOTPRINT_PX {
                continue;
            }
            let (px0, px1) = (px0.max(0), px1.min(cw as i64 - 1));
            let (py0, py1) = (py0.max(0), py1.min(ch as i64 - 1));
            for y in py0..=py1 {
                let row = y as usize * cw;
                for x in px0..=px1 {
                    let slot = &mut out[row + x as usize];
                    if *slot == 0 || value < *slot {
                        *slot = value;
                    }
                }
            }
        }
    }
    Ok(DepthImage {
        width: color_intr.width,
        height: color_intr.height,
        data: out,
        scale_m: depth.scale_m,
    })
}

/// `x.floor()` as an integer, for finite `x` well inside the i64 range (the caller bounds it);
/// without the libm call that `f64::floor` is on targets without SSE4.1.
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) > x { i - 1 } else { i }
}

/// `x.ceil()` as an integer, under the same terms as [`floor_i64`].
fn ceil_i64(x: f64) -> i64 {
    let i = x as i64;
    if (i as f64) < x { i + 1 } else { i }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_floor_and_ceil_match_the_float_ones() {
        for x in [
            -3.5,
            -3.0,
            -2.999,
            -0.5,
            -0.0,
            0.0,
            0.25,
            1.0,
            1.5,
            639.999_999,
            640.0,
            1e6 + 0.5,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "floor {x}");
            assert_eq!(ceil_i64(x), x.ceil() as i64, "ceil {x}");
        }
    }
}
