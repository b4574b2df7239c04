//! Overlay pictures: what `pickcell locate --overlay OUT.png` writes.
//!
//! [`render_overlay`] draws, over a copy of a frame's colour image, for each [`OverlayItem`]:
//! its mask tinted in a colour of its own ([`instance_color`]) with a solid outline, a label
//! (`#id class score`, and `REJECTED: reason` on a second line) in a small built-in bitmap font
//! ([`font`]), the 12 edges of its oriented box projected with the camera intrinsics, and its
//! grasp frame as two arrows (approach blue, closing green; an arrow along the line of sight is
//! a circle, with a cross when it points away from the camera). Lines have a black halo so they
//! read over any picture. Rejected items are drawn grey with red dashed box edges and a red
//! label, so that they read apart from accepted ones at a glance. Labels are moved off each
//! other.
//!
//! Every 3D line is clipped to the half-space in front of the camera (`z >= NEAR_Z_M`) and then
//! to the image, so points behind the camera or far outside never panic or wrap around.
//! [`write_png`] writes the result as an 8-bit RGB PNG.

pub mod font;

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use pickcell_camera::{ColorImage, Intrinsics};

use crate::perception::{Detection, Mask};

/// Lines closer to the camera than this (m, along the optical axis) are clipped away.
pub const NEAR_Z_M: f64 = 0.01;

/// Corner pairs joined by the 12 edges of a box whose corners follow the order of
/// [`obb_corners`]: corners that differ in exactly one index bit.
pub const OBB_EDGES: [(usize, usize); 12] = [
    (0, 1),
    (2, 3),
    (4, 5),
    (6, 7),
    (0, 2),
    (1, 3),
    (4, 6),
    (5, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
];

/// Errors from writing overlay pictures.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum OverlayError {
    /// The file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The image could not be encoded (wrong buffer size, encoder failure).
    #[error("{path}: {what}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        what: String,
    },
}

/// A grasp frame to draw: an origin and two axes in the camera's optical frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspMarker {
    /// Where the tool centre point closes, camera frame, metres.
    pub origin_in_camera: Point3<f64>,
    /// Direction the gripper moves in along its approach (need not be unit), camera frame.
    pub approach_in_camera: Vector3<f64>,
    /// Direction in which the fingers close (need not be unit), camera frame.
    pub closing_in_camera: Vector3<f64>,
    /// Length of each drawn arrow, metres.
    pub length_m: f64,
}

/// One thing to draw: an instance with its label and, when known, its box and grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlayItem {
    /// Identifier shown as `#id`; also picks the instance's colour.
    pub id: u32,
    /// Class name shown in the label.
    pub class_name: String,
    /// Score shown in the label with two decimals.
    pub score: f32,
    /// The instance's pixels, tinted; skipped when its frame size differs from the image.
    pub mask: Option<Mask>,
    /// Why the item was rejected; `None` for an accepted item.
    pub rejection: Option<String>,
    /// The 8 corners of its oriented box in the camera frame (m), in the order of
    /// [`obb_corners`]: corner `i` lies on the `+` side of box axis `k` when bit `k` of `i` is
    /// set and on the `-` side otherwise.
    pub obb_corners_in_camera: Option<[Point3<f64>; 8]>,
    /// Its grasp frame.
    pub grasp: Option<GraspMarker>,
}

impl OverlayItem {
    /// An accepted item with the class, score and mask of a detection, no box and no grasp.
    pub fn from_detection(id: u32, detection: &Detection) -> Self {
        Self {
            id,
            class_name: detection.class_name.clone(),
            score: detection.score,
            mask: Some(detection.mask.clone()),
            rejection: None,
            obb_corners_in_camera: None,
            grasp: None,
        }
    }

    /// The label text, one string per line: `#id class score`, then `REJECTED: reason` for a
    /// rejected item.
    pub fn label_lines(&self) -> Vec<String> {
        let mut lines = vec![format!("#{} {} {:.2}", self.id, self.class_name, self.score)];
        if let Some(reason) = &self.rejection {
            lines.push(format!("REJECTED: {reason}"));
        }
        lines
    }
}

/// How overlays are drawn. [`Default`] suits 640x480 frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverlayStyle {
    /// Font magnification (1 = 5x7 pixel glyphs).
    pub text_scale: u32,
    /// Line width in pixels for box edges, arrows and outlines.
    pub line_px: u32,
    /// Weight of the instance colour when tinting mask pixels, `0..=1`.
    pub mask_alpha: f32,
    /// Whether labels are drawn.
    pub draw_labels: bool,
}

impl Default for OverlayStyle {
    fn default() -> Self {
        Self {
            text_scale: 2,
            line_px: 2,
            mask_alpha: 0.45,
            draw_labels: true,
        }
    }
}

/// Corners of a box with centre `center`, unit axes `axes` (columns) and half extents
/// `half_extents` along them, all in one frame: corner `i` is
/// `center + Σ_k s_k * half_extents[k] * axes.column(k)` with `s_k = +1` when bit `k` of `i` is
/// set, else `-1`. So corner 0 is the all-minus corner and corner 7 the all-plus one; the edges
/// are [`OBB_EDGES`].
pub fn obb_corners(
    center: &Point3<f64>,
    axes: &nalgebra::Matrix3<f64>,
    half_extents: &Vector3<f64>,
) -> [Point3<f64>; 8] {
    std::array::from_fn(|i| {
        let mut p = *center;
        for k in 0..3 {
            let sign = if (i >> k) & 1 == 1 { 1.0 } else { -1.0 };
            p += axes.column(k) * (sign * half_extents[k]);
        }
        p
    })
}

/// The corners of a geometry [`Obb`](crate::geometry::Obb) (f32, camera frame) as f64, in the
/// same order as [`obb_corners`] (both put corner `i` on the `+` side of axis `k` when bit `k`
/// of `i` is set), ready for [`OverlayItem::obb_corners_in_camera`].
pub fn corners_of_obb(obb: &crate::geometry::Obb) -> [Point3<f64>; 8] {
    obb.corners().map(|c| c.cast::<f64>())
}

/// Projects a camera-frame point (m) to pixel coordinates `(u, v)` with the pinhole model;
/// `None` when the point is closer than [`NEAR_Z_M`] along the optical axis or not finite.
/// Pixel centres are at integer coordinates.
///
/// ```
/// use nalgebra::Point3;
/// use pickcell::overlay::project_to_pixel;
/// use pickcell_camera::Intrinsics;
/// let k = Intrinsics { width: 640, height: 480, fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 };
/// assert_eq!(project_to_pixel(&k, &Point3::new(0.1, -0.1, 1.0)), Some((370.0, 190.0)));
/// assert_eq!(project_to_pixel(&k, &Point3::new(0.1, 0.0, -1.0)), None);
/// ```
pub fn project_to_pixel(intrinsics: &Intrinsics, point_in_camera: &Point3<f64>) -> Option<(f64, f64)> {
    let p = point_in_camera;
    if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) || p.z < NEAR_Z_M {
        return None;
    }
    Some((
        intrinsics.fx * p.x / p.z + intrinsics.cx,
        intrinsics.fy * p.y / p.z + intrinsics.cy,
    ))
}

/// A distinct, saturated colour for instance `id` (hues spread by the golden ratio).
pub fn instance_color(id: u32) -> [u8; 3] {
    let hue = (f64::from(id) * 0.618_033_988_749_895 + 0.13).fract() * 6.0;
    let (s, v) = (0.85, 1.0);
    let sector = hue.floor();
    let f = hue - sector;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match sector as u32 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

const REJECT_RED: [u8; 3] = [230, 20, 20];
const REJECT_GREY: [u8; 3] = [170, 170, 170];
const APPROACH_BLUE: [u8; 3] = [30, 110, 255];
const CLOSING_GREEN: [u8; 3] = [20, 230, 60];
const WHITE: [u8; 3] = [255, 255, 255];
const HALO: [u8; 3] = [0, 0, 0];

/// Draws `items` over a copy of `color` with the default [`OverlayStyle`].
///
/// `intrinsics` projects box corners and grasp frames (camera frame, metres); they should be the
/// colour camera's. An image whose buffer does not match its size is replaced by a black one of
/// that size. See the module documentation for what is drawn.
///
/// ```
/// use nalgebra::{Matrix3, Point3, Vector3};
/// use pickcell::overlay::{OverlayItem, instance_color, obb_corners, render_overlay};
/// use pickcell_camera::{ColorImage, Intrinsics};
/// let k = Intrinsics { width: 640, height: 480, fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 };
/// let black = ColorImage { width: 640, height: 480, data: vec![0; 640 * 480 * 3] };
/// let cube = obb_corners(&Point3::new(0.0, 0.0, 1.1), &Matrix3::identity(), &Vector3::repeat(0.1));
/// let item = OverlayItem {
///     id: 1,
///     class_name: "can".into(),
///     score: 0.9,
///     mask: None,
///     rejection: None,
///     obb_corners_in_camera: Some(cube),
///     grasp: None,
/// };
/// let picture = render_overlay(&black, &k, &[item]);
/// // The near face's left edge is the line u = 320 - 500 * 0.1 / 1.0 = 270.
/// let at = |x: usize, y: usize| &picture.data[(y * 640 + x) * 3..(y * 640 + x) * 3 + 3];
/// assert_eq!(at(270, 240), instance_color(1));
/// ```
pub fn render_overlay(color: &ColorImage, intrinsics: &Intrinsics, items: &[OverlayItem]) -> ColorImage {
    render_overlay_with(color, intrinsics, items, &OverlayStyle::default())
}

/// [`render_overlay`] with an explicit style.
pub fn render_overlay_with(
    color: &ColorImage,
    intrinsics: &Intrinsics,
    items: &[OverlayItem],
    style: &OverlayStyle,
) -> ColorImage {
    let mut canvas = Canvas::from_image(color);
    let project_ok = intrinsics.validate().is_ok();
    if !project_ok
        && items
            .iter()
            .any(|i| i.obb_corners_in_camera.is_some() || i.grasp.is_some())
    {
        tracing::warn!("overlay: intrinsics are not valid, boxes and grasps are not drawn");
    }
    let line_px = style.line_px.max(1);
    // Masks first, then lines, then labels on top, so that text is never covered.
    for item in items {
        if let Some(mask) = &item.mask {
            if (mask.frame_width, mask.frame_height) == (canvas.width, canvas.height) {
                canvas.tint_mask(mask, item_color(item), style.mask_alpha, item.rejection.is_some());
            } else {
                tracing::warn!(
                    id = item.id,
                    "overlay: mask is for a {}x{} frame, image is {}x{}; not drawn",
                    mask.frame_width,
                    mask.frame_height,
                    canvas.width,
                    canvas.height
                );
            }
        }
    }
    if project_ok {
        for item in items {
            let rejected = item.rejection.is_some();
            // Each item's lines go down twice: a black halo one pixel wider on each side, then
            // the colour, so that they read on any picture and over the tinted masks.
            for halo in [true, false] {
                let width = if halo { line_px + 2 } else { line_px };
                if let Some(corners) = &item.obb_corners_in_camera {
                    let color = match (halo, rejected) {
                        (true, _) => HALO,
                        (false, true) => REJECT_RED,
                        (false, false) => item_color(item),
                    };
                    for (a, b) in OBB_EDGES {
                        canvas.line_3d(intrinsics, &corners[a], &corners[b], color, width, rejected);
                    }
                }
                if let Some(grasp) = &item.grasp {
                    canvas.grasp(intrinsics, grasp, width, rejected, halo);
                }
            }
        }
    }
    if style.draw_labels {
        let scale = style.text_scale.max(1);
        let mut placed: Vec<LabelBox> = Vec::new();
        for item in items {
            if let Some(anchor) = label_anchor(item, intrinsics, project_ok) {
                let lines = item.label_lines();
                let size = label_size(&lines, scale);
                let at = place_label(anchor, size, (canvas.width, canvas.height), &placed);
                canvas.label(&at, &lines, item, scale);
                placed.push(at);
            }
        }
    }
    canvas.into_image()
}

/// Writes an RGB8 image as a PNG file.
///
/// # Errors
/// [`OverlayError::Io`] when the file cannot be created or written, [`OverlayError::Encode`]
/// when the buffer does not match the image size or encoding fails; both name `path`.
pub fn write_png(path: &Path, image: &ColorImage) -> Result<(), OverlayError> {
    let expected = image.width as usize * image.height as usize * 3;
    if image.data.len() != expected || image.width == 0 || image.height == 0 {
        return Err(OverlayError::Encode {
            path: path.to_path_buf(),
            what: format!(
                "image is {}x{} with {} bytes, expected {expected} (and a non-empty size)",
                image.width,
                image.height,
                image.data.len()
            ),
        });
    }
    let file = std::fs::File::create(path).map_err(|source| OverlayError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let encode_error = |e: png::EncodingError| match e {
        png::EncodingError::IoError(source) => OverlayError::Io {
            path: path.to_path_buf(),
            source,
        },
        other => OverlayError::Encode {
            path: path.to_path_buf(),
            what: other.to_string(),
        },
    };
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(encode_error)?;
    writer.write_image_data(&image.data).map_err(encode_error)?;
    writer.finish().map_err(encode_error)
}

fn item_color(item: &OverlayItem) -> [u8; 3] {
    if item.rejection.is_some() {
        REJECT_GREY
    } else {
        instance_color(item.id)
    }
}

/// Where an item's label goes: the top-left of its mask, else of its projected box, else its
/// projected grasp origin.
fn label_anchor(item: &OverlayItem, intrinsics: &Intrinsics, project_ok: bool) -> Option<(i64, i64)> {
    if let Some(mask) = item.mask.as_ref().filter(|m| m.roi.w > 0 && m.roi.h > 0) {
        return Some((i64::from(mask.roi.x), i64::from(mask.roi.y)));
    }
    if !project_ok {
        return None;
    }
    if let Some(corners) = &item.obb_corners_in_camera {
        let projected: Vec<(f64, f64)> = corners
            .iter()
            .filter_map(|c| project_to_pixel(intrinsics, c))
            .collect();
        if !projected.is_empty() {
            let u = projected.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
            let v = projected.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
            return Some((clamp_to_i64(u), clamp_to_i64(v)));
        }
    }
    let grasp = item.grasp.as_ref()?;
    project_to_pixel(intrinsics, &grasp.origin_in_camera).map(|(u, v)| (clamp_to_i64(u), clamp_to_i64(v)))
}

fn clamp_to_i64(x: f64) -> i64 {
    x.clamp(-1.0e9, 1.0e9).round() as i64
}

/// Clips the 2D segment `a`–`b` to the box `[x0, x1] x [y0, y1]` (Liang–Barsky); `None` when
/// nothing is left.
fn clip_segment_2d(
    a: (f64, f64),
    b: (f64, f64),
    (x0, y0, x1, y1): (f64, f64, f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - x0), (dx, x1 - a.0), (-dy, a.1 - y0), (dy, y1 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some(((a.0 + t0 * dx, a.1 + t0 * dy), (a.0 + t1 * dx, a.1 + t1 * dy)))
}

/// Clips the 3D segment `a`–`b` to `z >= NEAR_Z_M`; `None` when it lies wholly behind.
fn clip_near(a: &Point3<f64>, b: &Point3<f64>) -> Option<(Point3<f64>, Point3<f64>)> {
    let finite = |p: &Point3<f64>| p.iter().all(|c| c.is_finite());
    if !finite(a) || !finite(b) {
        return None;
    }
    match (a.z >= NEAR_Z_M, b.z >= NEAR_Z_M) {
        (true, true) => Some((*a, *b)),
        (false, false) => None,
        (a_in, _) => {
            let t = (NEAR_Z_M - a.z) / (b.z - a.z);
            let cut = a + (b - a) * t;
            let cut = Point3::new(cut.x, cut.y, NEAR_Z_M);
            Some(if a_in { (*a, cut) } else { (cut, *b) })
        }
    }
}

/// A mutable RGB8 picture with the drawing primitives the overlay needs. Every write is
/// bounds-checked, so callers may pass any coordinates.
struct Canvas {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl Canvas {
    fn from_image(image: &ColorImage) -> Self {
        let n = image.width as usize * image.height as usize * 3;
        let data = if image.data.len() == n {
            image.data.clone()
        } else {
            tracing::warn!(
                "overlay: colour image is {}x{} with {} bytes; drawing on black",
                image.width,
                image.height,
                image.data.len()
            );
            vec![0; n]
        };
        Self {
            width: image.width,
            height: image.height,
            data,
        }
    }

    fn into_image(self) -> ColorImage {
        ColorImage {
            width: self.width,
            height: self.height,
            data: self.data,
        }
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        (x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height))
            .then(|| (y as usize * self.width as usize + x as usize) * 3)
    }

    fn set(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if let Some(i) = self.index(x, y) {
            self.data[i..i + 3].copy_from_slice(&color);
        }
    }

    fn blend(&mut self, x: i64, y: i64, color: [u8; 3], alpha: f32) {
        if let Some(i) = self.index(x, y) {
            for (c, &target) in self.data[i..i + 3].iter_mut().zip(&color) {
                *c = (f32::from(*c) * (1.0 - alpha) + f32::from(target) * alpha).round() as u8;
            }
        }
    }

    /// A filled square of side `size` centred on `(x, y)`.
    fn dot(&mut self, x: i64, y: i64, size: u32, color: [u8; 3]) {
        let lo = -(i64::from(size) - 1) / 2;
        for dy in lo..lo + i64::from(size) {
            for dx in lo..lo + i64::from(size) {
                self.set(x + dx, y + dy, color);
            }
        }
    }

    fn tint_mask(&mut self, mask: &Mask, color: [u8; 3], alpha: f32, rejected: bool) {
        let alpha = alpha.clamp(0.0, 1.0);
        for (x, y) in mask.pixels() {
            let (x, y) = (i64::from(x), i64::from(y));
            if rejected && let Some(i) = self.index(x, y) {
                // Grey the picture under a rejected mask so it reads as "not this one".
                let px = &mut self.data[i..i + 3];
                let luma = (0.299 * f32::from(px[0]) + 0.587 * f32::from(px[1]) + 0.114 * f32::from(px[2]))
                    .round() as u8;
                px.copy_from_slice(&[luma; 3]);
            }
            self.blend(x, y, color, alpha);
        }
        // Outline: mask pixels with a 4-neighbour outside the mask.
        let outline = if rejected { REJECT_RED } else { color };
        for (x, y) in mask.pixels() {
            let edge = x == 0
                || y == 0
                || !mask.contains(x - 1, y)
                || !mask.contains(x + 1, y)
                || !mask.contains(x, y - 1)
                || !mask.contains(x, y + 1);
            if edge {
                self.set(i64::from(x), i64::from(y), outline);
            }
        }
    }

    /// A 2D line from `a` to `b` (pixel coordinates, any values), `width` pixels wide, dashed
    /// (6 on, 4 off) when asked.
    fn line_2d(&mut self, a: (f64, f64), b: (f64, f64), color: [u8; 3], width: u32, dashed: bool) {
        let margin = f64::from(width);
        let bounds = (
            -margin,
            -margin,
            f64::from(self.width) - 1.0 + margin,
            f64::from(self.height) - 1.0 + margin,
        );
        let Some((a, b)) = clip_segment_2d(a, b, bounds) else {
            return;
        };
        let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as i64;
        for s in 0..=steps {
            if dashed && s % 10 >= 6 {
                continue;
            }
            let t = if steps == 0 { 0.0 } else { s as f64 / steps as f64 };
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            self.dot(x.round() as i64, y.round() as i64, width, color);
        }
    }

    /// A camera-frame segment, clipped in front of the camera, projected and drawn.
    fn line_3d(
        &mut self,
        intrinsics: &Intrinsics,
        a: &Point3<f64>,
        b: &Point3<f64>,
        color: [u8; 3],
        width: u32,
        dashed: bool,
    ) {
        let Some((a, b)) = clip_near(a, b) else {
            return;
        };
        if let (Some(pa), Some(pb)) = (project_to_pixel(intrinsics, &a), project_to_pixel(intrinsics, &b)) {
            self.line_2d(pa, pb, color, width, dashed);
        }
    }

    /// An arrow from `from` along `direction` (camera frame) of `length_m`, head drawn in the
    /// image; when the arrow points (almost) along the line of sight, a circle with a cross
    /// (away from the camera) or a centre dot (towards it).
    fn arrow_3d(
        &mut self,
        intrinsics: &Intrinsics,
        (from, direction, length_m): (&Point3<f64>, &Vector3<f64>, f64),
        color: [u8; 3],
        width: u32,
        dashed: bool,
    ) {
        let norm = direction.norm();
        if !(norm.is_finite() && norm > 0.0 && length_m.is_finite() && length_m > 0.0) {
            return;
        }
        let tip = from + direction * (length_m / norm);
        let Some((a, b)) = clip_near(from, &tip) else {
            return;
        };
        let (Some(pa), Some(pb)) = (project_to_pixel(intrinsics, &a), project_to_pixel(intrinsics, &b))
        else {
            return;
        };
        let (dx, dy) = (pb.0 - pa.0, pb.1 - pa.1);
        let len_px = (dx * dx + dy * dy).sqrt();
        if len_px < 6.0 {
            let (cx, cy) = (pa.0, pa.1);
            let r = 7.0;
            for k in 0..32 {
                let (t0, t1) = (
                    f64::from(k) / 32.0 * std::f64::consts::TAU,
                    f64::from(k + 1) / 32.0 * std::f64::consts::TAU,
                );
                self.line_2d(
                    (cx + r * t0.cos(), cy + r * t0.sin()),
                    (cx + r * t1.cos(), cy + r * t1.sin()),
                    color,
                    width,
                    false,
                );
            }
            if direction.z > 0.0 {
                let d = r * std::f64::consts::FRAC_1_SQRT_2;
                self.line_2d((cx - d, cy - d), (cx + d, cy + d), color, width, false);
                self.line_2d((cx - d, cy + d), (cx + d, cy - d), color, width, false);
            } else {
                self.dot(cx.round() as i64, cy.round() as i64, width + 2, color);
            }
            return;
        }
        self.line_2d(pa, pb, color, width, dashed);
        let (ux, uy) = (dx / len_px, dy / len_px);
        let head = (len_px * 0.3).min(12.0);
        for side in [-1.0, 1.0] {
            // Rotate the backwards direction by ±28°.
            let (c, s) = (0.883, 0.469 * side);
            let (bx, by) = (-ux * c - -uy * s, -ux * s + -uy * c);
            self.line_2d(pb, (pb.0 + bx * head, pb.1 + by * head), color, width, false);
        }
    }

    fn grasp(
        &mut self,
        intrinsics: &Intrinsics,
        grasp: &GraspMarker,
        width: u32,
        rejected: bool,
        halo: bool,
    ) {
        let (approach, closing) = match (halo, rejected) {
            (true, _) => (HALO, HALO),
            (false, true) => (REJECT_RED, REJECT_GREY),
            (false, false) => (APPROACH_BLUE, CLOSING_GREEN),
        };
        let o = grasp.origin_in_camera;
        let closing_arrow = (&o, &grasp.closing_in_camera, grasp.length_m);
        self.arrow_3d(intrinsics, closing_arrow, closing, width, rejected);
        let approach_arrow = (&o, &grasp.approach_in_camera, grasp.length_m);
        self.arrow_3d(intrinsics, approach_arrow, approach, width, rejected);
        if let Some((u, v)) = project_to_pixel(intrinsics, &o) {
            let (size, color) = if halo {
                (width + 3, HALO)
            } else {
                (width + 1, WHITE)
            };
            self.dot(clamp_to_i64(u), clamp_to_i64(v), size, color);
        }
    }

    /// Draws `text` with its top-left at `(x, y)`, `scale` pixels per font cell.
    fn text(&mut self, x: i64, y: i64, text: &str, color: [u8; 3], scale: u32) {
        let s = i64::from(scale);
        for (k, c) in text.chars().enumerate() {
            let left = x + k as i64 * i64::from(font::ADVANCE_X) * s;
            for row in 0..font::GLYPH_H {
                for col in 0..font::GLYPH_W {
                    if font::glyph_pixel(c, col, row) {
                        for dy in 0..s {
                            for dx in 0..s {
                                self.set(left + i64::from(col) * s + dx, y + i64::from(row) * s + dy, color);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Draws the label box `at` holding `lines`.
    fn label(&mut self, at: &LabelBox, lines: &[String], item: &OverlayItem, scale: u32) {
        let LabelBox { left, top, w, h } = *at;
        let rejected = item.rejection.is_some();
        let background = if rejected { [110, 0, 0] } else { [20, 20, 20] };
        for yy in top..top + h {
            for xx in left..left + w {
                self.blend(xx, yy, background, 0.8);
            }
        }
        // A stripe in the item's colour down the left side ties the label to its mask.
        let stripe = if rejected {
            REJECT_RED
        } else {
            instance_color(item.id)
        };
        for yy in top..top + h {
            for xx in left..left + i64::from(scale) {
                self.set(xx, yy, stripe);
            }
        }
        let pad = i64::from(2 * scale);
        for (k, line) in lines.iter().enumerate() {
            let ty = top + pad + k as i64 * i64::from(font::ADVANCE_Y * scale);
            let color = if k > 0 && rejected { [255, 200, 200] } else { WHITE };
            self.text(left + pad, ty, line, color, scale);
        }
    }
}

/// A label's rectangle in pixels: columns `left..left + w`, rows `top..top + h`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct LabelBox {
    left: i64,
    top: i64,
    w: i64,
    h: i64,
}

impl LabelBox {
    fn overlaps(&self, other: &Self) -> bool {
        self.left < other.left + other.w
            && other.left < self.left + self.w
            && self.top < other.top + other.h
            && other.top < self.top + self.h
    }
}

/// Where a label of `size` anchored at `(x, y)` goes: just above the anchor when there is room,
/// else at it, else stepping down (then up) one label height at a time until it overlaps no
/// label placed before; always shifted to lie inside the image when it fits. When every try
/// overlaps, the first one is used.
fn place_label(
    (x, y): (i64, i64),
    (w, h): (i64, i64),
    (img_w, img_h): (u32, u32),
    placed: &[LabelBox],
) -> LabelBox {
    let (img_w, img_h) = (i64::from(img_w), i64::from(img_h));
    let left = x.clamp(0, (img_w - w).max(0));
    let first = if y - h >= 0 { y - h } else { y };
    let tries = std::iter::once(first)
        .chain(std::iter::once(y))
        .chain((1..=8).map(|k| y + k * h))
        .chain((1..=8).map(|k| first - k * h));
    let boxes: Vec<LabelBox> = tries
        .map(|top| LabelBox {
            left,
            top: top.clamp(0, (img_h - h).max(0)),
            w,
            h,
        })
        .collect();
    boxes
        .iter()
        .find(|b| placed.iter().all(|p| !p.overlaps(b)))
        .copied()
        .unwrap_or(boxes[0])
}

/// Width and height in pixels of the label box for `lines` at `scale`.
fn label_size(lines: &[String], scale: u32) -> (i64, i64) {
    let s = i64::from(scale);
    let chars = lines.iter().map(|l| l.chars().count()).max().unwrap_or(0) as i64;
    let pad = 2 * s;
    let w = chars * i64::from(font::ADVANCE_X) * s - s + 2 * pad;
    let h = lines.len() as i64 * i64::from(font::ADVANCE_Y) * s - 2 * s + 2 * pad;
    (w.max(0), h.max(0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn liang_barsky_keeps_inside_parts_only() {
        let bounds = (0.0, 0.0, 10.0, 10.0);
        assert_eq!(
            clip_segment_2d((-5.0, 5.0), (15.0, 5.0), bounds),
            Some(((0.0, 5.0), (10.0, 5.0)))
        );
        assert_eq!(clip_segment_2d((-5.0, -5.0), (-1.0, 20.0), bounds), None);
        assert_eq!(
            clip_segment_2d((2.0, 3.0), (4.0, 5.0), bounds),
            Some(((2.0, 3.0), (4.0, 5.0)))
        );
        // Huge coordinates from points just in front of the camera still clip to finite ends.
        let (a, b) = clip_segment_2d((-1.0e12, 5.0), (1.0e12, 5.0), bounds).expect("crosses the box");
        assert!((a.0 - 0.0).abs() < 1e-3 && (b.0 - 10.0).abs() < 1e-3);
    }

    #[test]
    fn near_clipping_cuts_at_the_near_plane() {
        let a = Point3::new(0.0, 0.0, -1.0);
        let b = Point3::new(1.0, 0.0, 1.0);
        let (ca, cb) = clip_near(&a, &b).expect("b is in front");
        assert!((ca.z - NEAR_Z_M).abs() < 1e-12);
        assert!((ca.x - (1.0 + NEAR_Z_M) / 2.0).abs() < 1e-12);
        assert_eq!(cb, b);
        assert!(clip_near(&a, &Point3::new(0.0, 0.0, -0.5)).is_none());
        assert!(clip_near(&Point3::new(f64::NAN, 0.0, 1.0), &b).is_none());
    }

    #[test]
    fn instance_colours_differ_between_neighbouring_ids() {
        for id in 0..32 {
            let (a, b) = (instance_color(id), instance_color(id + 1));
            let diff: i32 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
                .sum();
            assert!(diff > 80, "ids {id} and {} look alike: {a:?} {b:?}", id + 1);
        }
    }
}
