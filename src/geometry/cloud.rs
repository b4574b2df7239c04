//! Organized clouds: deprojection of a registered depth image (seed 1, formula 1) and selection of
//! the points under an instance mask (formula 2).
//!
//! An [`OrganizedCloud`] keeps one point per pixel, row-major (`i = u + v * width`), so a pixel and
//! its point share an index. A pixel with depth 0 has no point: its slot holds the origin and
//! [`OrganizedCloud::is_valid`] is false. The pixel grid is what makes neighbour search fast in
//! [`dbscan`](super::dbscan).

use nalgebra::Point3;
use pickcell_camera::{DepthImage, Intrinsics};
use rayon::prelude::*;

use super::GeometryError;
use crate::perception::Mask;

/// Rows of the depth image per parallel task of [`OrganizedCloud::from_depth`].
const ROWS_PER_TASK: usize = 32;

/// A cloud with one slot per pixel of a `width x height` depth image, in the camera's optical
/// frame (x right, y down, z forward), metres, f32.
#[derive(Debug, Clone, PartialEq)]
pub struct OrganizedCloud {
    intrinsics: Intrinsics,
    points: Vec<Point3<f32>>,
}

/// Pixels of an [`OrganizedCloud`] chosen by a mask or a predicate: indices `u + v * width` of
/// valid points, increasing (row-major).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Selection {
    /// Pixel indices of the selected valid points, strictly increasing.
    pub indices: Vec<u32>,
    /// How many pixels the mask had, with or without depth.
    pub mask_pixels: usize,
}

impl Selection {
    /// Number of selected points.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// True when nothing is selected.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// The selected points, in selection order.
    pub fn points(&self, cloud: &OrganizedCloud) -> Vec<Point3<f32>> {
        self.indices.iter().map(|&i| cloud.points[i as usize]).collect()
    }
}

impl OrganizedCloud {
    /// Deprojects a depth image with formula 1 of seed 1:
    /// `X = z (u - cx) / fx`, `Y = z (v - cy) / fy`, `Z = z`, with `z = depth(v, u) * scale_m`
    /// and `(u, v)` the integer pixel coordinates. Depth 0 gives an invalid slot.
    ///
    /// Errors when the intrinsics are invalid, the depth image's size differs from theirs, its
    /// buffer length is wrong, or its scale is not finite and positive.
    ///
    /// ```
    /// use pickcell::geometry::OrganizedCloud;
    /// use pickcell_camera::{DepthImage, Intrinsics};
    /// let k = Intrinsics { width: 2, height: 1, fx: 500.0, fy: 500.0, cx: 0.0, cy: 0.0 };
    /// let depth = DepthImage { width: 2, height: 1, data: vec![0, 1000], scale_m: 0.001 };
    /// let cloud = OrganizedCloud::from_depth(&depth, &k).unwrap();
    /// assert!(cloud.get(0, 0).is_none());
    /// let p = cloud.get(1, 0).unwrap();
    /// assert!((p.x - 0.002).abs() < 1e-7 && p.z == 1.0);
    /// ```
    pub fn from_depth(depth: &DepthImage, intrinsics: &Intrinsics) -> Result<Self, GeometryError> {
        intrinsics.validate().map_err(GeometryError::BadIntrinsics)?;
        let (w, h) = (intrinsics.width, intrinsics.height);
        if depth.width != w || depth.height != h {
            return Err(GeometryError::SizeMismatch {
                what: "depth image",
                got_w: depth.width,
                got_h: depth.height,
                expected_w: w,
                expected_h: h,
            });
        }
        let n = w as usize * h as usize;
        if depth.data.len() != n {
            return Err(GeometryError::BadLength {
                what: "depth buffer",
                got: depth.data.len(),
                expected: n,
            });
        }
        super::positive("depth scale_m", f64::from(depth.scale_m))?;
        let scale = depth.scale_m;
        // Per-column and per-row rays: X = z * ray_x[u], Y = z * ray_y[v].
        let ray_x: Vec<f32> = (0..w)
            .map(|u| ((f64::from(u) - intrinsics.cx) / intrinsics.fx) as f32)
            .collect();
        let ray_y: Vec<f32> = (0..h)
            .map(|v| ((f64::from(v) - intrinsics.cy) / intrinsics.fy) as f32)
            .collect();
        // Rows in parallel, written straight into the allocation (zero-filling 3.7 MB first
        // cost as much as the deprojection itself).
        let w = w as usize;
        let mut points: Vec<Point3<f32>> = Vec::with_capacity(n);
        let written: usize = points.spare_capacity_mut()[..n]
            .par_chunks_mut(w * ROWS_PER_TASK)
            .zip(depth.data.par_chunks(w * ROWS_PER_TASK))
            .zip(ray_y.par_chunks(ROWS_PER_TASK))
            .map(|((out, raw), ray_y)| {
                let mut written = 0;
                for ((out_row, raw_row), &ry) in out.chunks_mut(w).zip(raw.chunks(w)).zip(ray_y) {
                    for ((p, &d), &rx) in out_row.iter_mut().zip(raw_row).zip(&ray_x) {
                        let z = f32::from(d) * scale;
                        p.write(Point3::new(z * rx, z * ry, z));
                    }
                    written += out_row.len();
                }
                written
            })
            .sum();
        assert_eq!(written, n, "every slot is written");
        // SAFETY: the first `n` slots were all written above (counted, and checked).
        unsafe { points.set_len(n) };
        Ok(Self {
            intrinsics: *intrinsics,
            points,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.intrinsics.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.intrinsics.height
    }

    /// The intrinsics the cloud was deprojected with.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// Every slot, row-major; invalid slots hold the origin (check [`Self::is_valid`]).
    pub fn points(&self) -> &[Point3<f32>] {
        &self.points
    }

    /// True when pixel index `i` (`u + v * width`) has a point. False when out of range.
    pub fn is_valid(&self, i: usize) -> bool {
        self.points.get(i).is_some_and(|p| p.z > 0.0)
    }

    /// The point at pixel `(u, v)`, or `None` when it has no depth or is outside the image.
    pub fn get(&self, u: u32, v: u32) -> Option<Point3<f32>> {
        if u >= self.width() || v >= self.height() {
            return None;
        }
        let p = self.points[u as usize + v as usize * self.width() as usize];
        (p.z > 0.0).then_some(p)
    }

    /// Number of pixels with depth.
    pub fn valid_count(&self) -> usize {
        self.points.iter().filter(|p| p.z > 0.0).count()
    }

    /// All pixels with depth.
    pub fn select_valid(&self) -> Selection {
        let indices: Vec<u32> = (0..self.points.len() as u32)
            .filter(|&i| self.points[i as usize].z > 0.0)
            .collect();
        Selection {
            mask_pixels: self.points.len(),
            indices,
        }
    }

    /// The valid points whose pixel satisfies `keep(index, point)`.
    pub fn select_where(&self, mut keep: impl FnMut(usize, &Point3<f32>) -> bool) -> Selection {
        let indices: Vec<u32> = (0..self.points.len())
            .filter(|&i| {
                let p = &self.points[i];
                p.z > 0.0 && keep(i, p)
            })
            .map(|i| i as u32)
            .collect();
        Selection {
            mask_pixels: self.points.len(),
            indices,
        }
    }

    /// Formula 2 of seed 1: the valid points under `mask`. Pixels without depth are counted in
    /// [`Selection::mask_pixels`] but not selected.
    ///
    /// Errors when the mask is for another frame size, its roi leaves the frame or its bit buffer
    /// does not match its roi.
    pub fn select_mask(&self, mask: &Mask) -> Result<Selection, GeometryError> {
        let (w, h) = (self.width(), self.height());
        if mask.frame_width != w || mask.frame_height != h {
            return Err(GeometryError::SizeMismatch {
                what: "mask frame",
                got_w: mask.frame_width,
                got_h: mask.frame_height,
                expected_w: w,
                expected_h: h,
            });
        }
        let r = mask.roi;
        if u64::from(r.x) + u64::from(r.w) > u64::from(w) || u64::from(r.y) + u64::from(r.h) > u64::from(h) {
            return Err(GeometryError::SizeMismatch {
                what: "mask roi (its far corner)",
                got_w: r.x.saturating_add(r.w),
                got_h: r.y.saturating_add(r.h),
                expected_w: w,
                expected_h: h,
            });
        }
        let expected = r.w as usize * r.h as usize;
        if mask.bits.len() != expected {
            return Err(GeometryError::BadLength {
                what: "mask bits",
                got: mask.bits.len(),
                expected,
            });
        }
        // Branch-free within a block of 8 pixels: every pixel's index is written at the end of
        // the kept ones, and kept only when its bit is set and it has depth (a mask's edge is
        // irregular: a branch per pixel would mispredict). Blocks with no bit set (about half a
        // mask's rectangle, in long stretches) are skipped without reading their points.
        let mut indices = vec![0u32; expected];
        let (mut kept, mut mask_pixels) = (0, 0);
        const BLOCK: usize = 8;
        for row in 0..r.h as usize {
            let bits = &mask.bits[row * r.w as usize..(row + 1) * r.w as usize];
            let base = (r.y as usize + row) * w as usize + r.x as usize;
            let points = &self.points[base..base + r.w as usize];
            let mut take = |col: usize, bits: &[bool], points: &[Point3<f32>]| {
                for (k, (&bit, p)) in bits.iter().zip(points).enumerate() {
                    indices[kept] = (base + col + k) as u32;
                    mask_pixels += usize::from(bit);
                    kept += usize::from(bit & (p.z > 0.0));
                }
            };
            let blocks = bits.chunks_exact(BLOCK).zip(points.chunks_exact(BLOCK));
            for (b, (block, pts)) in blocks.enumerate() {
                if block.iter().any(|&bit| bit) {
                    take(b * BLOCK, block, pts);
                }
            }
            let tail = bits.len() - bits.len() % BLOCK;
            take(tail, &bits[tail..], &points[tail..]);
        }
        indices.truncate(kept);
        Ok(Selection { indices, mask_pixels })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::PixelRect;

    fn intrinsics(w: u32, h: u32) -> Intrinsics {
        Intrinsics {
            width: w,
            height: h,
            fx: 600.0,
            fy: 610.0,
            cx: 3.5,
            cy: 2.25,
        }
    }

    #[test]
    fn deprojection_projects_back_to_its_pixel() {
        let k = intrinsics(7, 5);
        let data: Vec<u16> = (0..35)
            .map(|i| if i % 4 == 0 { 0 } else { 300 + 17 * i })
            .collect();
        let depth = DepthImage {
            width: 7,
            height: 5,
            data: data.clone(),
            scale_m: 0.001,
        };
        let cloud = OrganizedCloud::from_depth(&depth, &k).expect("valid test input");
        for v in 0..5u32 {
            for u in 0..7u32 {
                let i = (u + v * 7) as usize;
                match cloud.get(u, v) {
                    None => assert_eq!(data[i], 0),
                    Some(p) => {
                        assert!((p.z - f32::from(data[i]) * 0.001).abs() < 1e-6);
                        let pu = k.fx * f64::from(p.x) / f64::from(p.z) + k.cx;
                        let pv = k.fy * f64::from(p.y) / f64::from(p.z) + k.cy;
                        assert!((pu - f64::from(u)).abs() < 1e-4 && (pv - f64::from(v)).abs() < 1e-4);
                    }
                }
            }
        }
        assert_eq!(cloud.valid_count(), data.iter().filter(|&&d| d != 0).count());
    }

    #[test]
    fn deprojection_matches_the_per_pixel_formula_bit_for_bit() {
        // Full frame and a height that is not a multiple of the rows per task; depths with holes.
        for (w, h) in [(640u32, 480u32), (97, 45)] {
            let k = Intrinsics {
                width: w,
                height: h,
                fx: 615.3,
                fy: 614.9,
                cx: f64::from(w) / 2.0 - 0.37,
                cy: f64::from(h) / 2.0 + 0.21,
            };
            let mut rng = crate::geometry::plane::SplitMix64::new(3, 0);
            let data: Vec<u16> = (0..w * h)
                .map(|_| match rng.below(10) {
                    0 => 0,
                    _ => 200 + rng.below(4000) as u16,
                })
                .collect();
            let depth = DepthImage {
                width: w,
                height: h,
                data: data.clone(),
                scale_m: 0.000_25,
            };
            let cloud = OrganizedCloud::from_depth(&depth, &k).expect("valid test input");
            assert_eq!(cloud.points().len(), data.len());
            for v in 0..h {
                for u in 0..w {
                    let i = (u + v * w) as usize;
                    let z = f32::from(data[i]) * depth.scale_m;
                    let rx = ((f64::from(u) - k.cx) / k.fx) as f32;
                    let ry = ((f64::from(v) - k.cy) / k.fy) as f32;
                    let p = cloud.points()[i];
                    let bits = |x: f32, y: f32, z: f32| [x.to_bits(), y.to_bits(), z.to_bits()];
                    assert_eq!(bits(p.x, p.y, p.z), bits(z * rx, z * ry, z), "pixel ({u}, {v})");
                }
            }
        }
    }

    #[test]
    fn deprojection_rejects_mismatched_input() {
        let k = intrinsics(4, 3);
        let depth = DepthImage {
            width: 4,
            height: 2,
            data: vec![1; 8],
            scale_m: 0.001,
        };
        assert!(matches!(
            OrganizedCloud::from_depth(&depth, &k),
            Err(GeometryError::SizeMismatch { .. })
        ));
        let depth = DepthImage {
            width: 4,
            height: 3,
            data: vec![1; 11],
            scale_m: 0.001,
        };
        assert!(matches!(
            OrganizedCloud::from_depth(&depth, &k),
            Err(GeometryError::BadLength { .. })
        ));
        let depth = DepthImage {
            width: 4,
            height: 3,
            data: vec![1; 12],
            scale_m: f32::NAN,
        };
        assert!(matches!(
            OrganizedCloud::from_depth(&depth, &k),
            Err(GeometryError::BadParameter { .. })
        ));
    }

    #[test]
    fn mask_selection_equals_the_per_pixel_formula_on_random_masks() {
        // Masks of runs (set and clear stretches of random lengths, so blocks of 8 are empty,
        // full and mixed) over rectangles of every width mod 8, on depth with random holes.
        let mut rng = crate::geometry::plane::SplitMix64::new(17, 0);
        let (w, h) = (70u32, 50u32);
        let k = intrinsics(w, h);
        for trial in 0..40 {
            let data: Vec<u16> = (0..w * h)
                .map(|_| if rng.next_u64().is_multiple_of(5) { 0 } else { 700 })
                .collect();
            let depth = DepthImage {
                width: w,
                height: h,
                data,
                scale_m: 0.001,
            };
            let cloud = OrganizedCloud::from_depth(&depth, &k).expect("valid test input");
            let (x0, y0) = ((rng.next_u64() % 20) as u32, (rng.next_u64() % 20) as u32);
            let (rw, rh) = (1 + (trial % 45) as u32, 1 + (rng.next_u64() % 30) as u32);
            let mut full = vec![false; (w * h) as usize];
            let mut on = rng.next_u64().is_multiple_of(2);
            let mut left = 0;
            for v in y0..y0 + rh {
                for u in x0..x0 + rw {
                    if left == 0 {
                        on = !on;
                        left = 1 + rng.next_u64() % 20;
                    }
                    left -= 1;
                    full[(u + v * w) as usize] = on;
                }
            }
            let mask = Mask::from_full(w, h, &full).expect("valid test input");
            let sel = cloud.select_mask(&mask).expect("fits");
            let truth: Vec<u32> = (0..w * h)
                .filter(|&i| full[i as usize] && cloud.is_valid(i as usize))
                .collect();
            assert_eq!(sel.indices, truth, "trial {trial}");
            assert_eq!(
                sel.mask_pixels,
                full.iter().filter(|&&b| b).count(),
                "trial {trial}"
            );
        }
    }

    #[test]
    fn mask_selection_is_formula_2() {
        let k = intrinsics(6, 4);
        let data: Vec<u16> = (0..24).map(|i| if i == 9 { 0 } else { 500 }).collect();
        let depth = DepthImage {
            width: 6,
            height: 4,
            data,
            scale_m: 0.001,
        };
        let cloud = OrganizedCloud::from_depth(&depth, &k).expect("valid test input");
        let full: Vec<bool> = (0..24).map(|i| [2, 3, 8, 9, 10, 15].contains(&i)).collect();
        let mask = Mask::from_full(6, 4, &full).expect("valid test input");
        let sel = cloud.select_mask(&mask).expect("valid test input");
        assert_eq!(sel.indices, vec![2, 3, 8, 10, 15]);
        assert_eq!(sel.mask_pixels, 6);
        assert_eq!(sel.points(&cloud)[1], cloud.points()[3]);
        let empty = Mask::from_full(6, 4, &[false; 24]).expect("valid test input");
        assert_eq!(cloud.select_mask(&empty).expect("fits"), Selection::default());

        let mut bad = mask.clone();
        bad.roi = PixelRect {
            x: 5,
            y: 0,
            w: 4,
            h: 1,
        };
        bad.bits = vec![true; 4];
        assert!(cloud.select_mask(&bad).is_err());
        let mut bad = mask;
        bad.bits.pop();
        assert!(cloud.select_mask(&bad).is_err());
    }
}
