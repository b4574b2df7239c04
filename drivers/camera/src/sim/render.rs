//! Exact ray casting of a [`Scene`] through a pinhole camera: depth, instance labels, colour.
//!
//! Pixel `(u, v)` (integer column and row) is the ray through the optical-frame direction
//! `((u - cx) / fx, (v - cy) / fy, 1)`, so deprojecting the rendered depth at `(u, v)` with the
//! usual `x = z (u - cx) / fx` gives back the exact surface point. The ray parameter along this
//! direction is the optical-frame z, which is what the depth image stores. Each object is tested
//! only for pixels inside the screen rectangle of its projected bounding box; every pixel
//! records the nearest hit over the objects and the ground plane.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use super::scene::{LitterClass, Scene, SceneObject};
use super::shapes::Shape;
use crate::Intrinsics;

/// Light direction (towards the light) in the base frame, before normalising.
const LIGHT_DIR: [f64; 3] = [0.35, 0.2, 1.0];
const AMBIENT: f64 = 0.35;
/// Colour of pixels that see neither ground nor object (a camera tilted above the horizon).
const SKY_RGB: [u8; 3] = [200, 215, 235];

/// The exact picture of a scene: what every pixel sees, before sensor noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Render {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Optical-frame z of the first surface each pixel's ray hits, metres; 0 where it hits none.
    pub depth_m: Vec<f32>,
    /// Id of the object each pixel sees; 0 for the ground or nothing.
    pub labels: Vec<u16>,
    /// RGB8 colour image, `width * height * 3` bytes.
    pub color: Vec<u8>,
    /// Per scene object (same order as `Scene::objects`): pixels whose ray hits the object,
    /// other objects ignored.
    pub projected_pixels: Vec<u32>,
    /// Per scene object: pixels where the object is the nearest surface.
    pub visible_pixels: Vec<u32>,
    /// Per scene object: true when its projected bounding box is cut by the image border or
    /// reaches behind the camera.
    pub truncated: Vec<bool>,
}

/// An object ready for casting: base-to-object transform and its screen rectangle.
struct Prepared<'a> {
    object: &'a SceneObject,
    object_from_base_rot: Matrix3<f64>,
    base_from_object_rot: Matrix3<f64>,
    position_in_base: Vector3<f64>,
    /// Inclusive pixel rectangle `[u0, u1] x [v0, v1]`, or `None` when off screen.
    rect: Option<[u32; 4]>,
    truncated: bool,
    tint: f64,
}

/// Renders the scene seen by a camera at `base_from_camera` (optical frame: x right, y down,
/// z forward) with the given intrinsics. `texture_seed` picks the ground texture.
///
/// A camera below the ground sees the ground's underside as nothing (its rays reach the plane
/// from below and are not counted as hits); config validation refuses such poses.
pub fn render(
    scene: &Scene,
    intrinsics: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
    texture_seed: u64,
) -> Render {
    let (w, h) = (intrinsics.width, intrinsics.height);
    let n = w as usize * h as usize;
    let camera_from_base = base_from_camera.inverse();
    let prepared: Vec<Prepared<'_>> = scene
        .objects
        .iter()
        .map(|o| prepare(o, &camera_from_base, intrinsics))
        .collect();
    let r_bc = base_from_camera.rotation.to_rotation_matrix().into_inner();
    let origin = base_from_camera.translation.vector;
    let light = Vector3::from(LIGHT_DIR).normalize();

    let mut out = Render {
        width: w,
        height: h,
        depth_m: vec![0.0; n],
        labels: vec![0; n],
        color: vec![0; n * 3],
        projected_pixels: vec![0; prepared.len()],
        visible_pixels: vec![0; prepared.len()],
        truncated: prepared.iter().map(|p| p.truncated).collect(),
    };
    let mut row_objects: Vec<usize> = Vec::with_capacity(prepared.len());
    for v in 0..h {
        row_objects.clear();
        row_objects.extend(
            prepared
                .iter()
                .enumerate()
                .filter(|(_, p)| p.rect.is_some_and(|r| v >= r[2] && v <= r[3]))
                .map(|(i, _)| i),
        );
        let y = (v as f64 - intrinsics.cy) / intrinsics.fy;
        for u in 0..w {
            let x = (u as f64 - intrinsics.cx) / intrinsics.fx;
            let dir = r_bc * Vector3::new(x, y, 1.0);
            let index = v as usize * w as usize + u as usize;
            // Ground: the plane z = ground_z_m, seen from above.
            let mut best_t = f64::INFINITY;
            if dir.z < 0.0 && origin.z > scene.ground_z_m {
                best_t = (scene.ground_z_m - origin.z) / dir.z;
            }
            let mut best: Option<(usize, Vector3<f64>, Point3<f64>)> = None;
            for &i in &row_objects {
                let p = &prepared[i];
                let Some(r) = p.rect else { continue };
                if u < r[0] || u > r[1] {
                    continue;
                }
                let o_local = Point3::from(p.object_from_base_rot * (origin - p.position_in_base));
                let d_local = p.object_from_base_rot * dir;
                if let Some(hit) = p.object.shape.intersect(&p.object.size_m, &o_local, &d_local) {
                    out.projected_pixels[i] += 1;
                    if hit.t < best_t {
                        best_t = hit.t;
                        best = Some((i, hit.normal, o_local + d_local * hit.t));
                    }
                }
            }
            let rgb = if !best_t.is_finite() {
                SKY_RGB
            } else if let Some((i, normal_local, point_local)) = best {
                let p = &prepared[i];
                out.visible_pixels[i] += 1;
                out.labels[index] = p.object.id as u16;
                let normal = p.base_from_object_rot * normal_local;
                let shade = AMBIENT + (1.0 - AMBIENT) * normal.dot(&light).max(0.0);
                let base = object_albedo(p.object, &point_local);
                scale_rgb(base, shade * p.tint)
            } else {
                let hit = origin + dir * best_t;
                let shade = AMBIENT + (1.0 - AMBIENT) * light.z;
                scale_rgb(ground_albedo(hit.x, hit.y, texture_seed), shade)
            };
            if best_t.is_finite() {
                out.depth_m[index] = best_t as f32;
            }
            out.color[index * 3..index * 3 + 3].copy_from_slice(&rgb);
        }
    }
    out
}

fn prepare<'a>(object: &'a SceneObject, camera_from_base: &Isometry3<f64>, k: &Intrinsics) -> Prepared<'a> {
    let base_from_object_rot = object.base_from_object.rotation.to_rotation_matrix().into_inner();
    let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let mut behind = false;
    for corner in object.corners_in_base() {
        let c = camera_from_base * corner;
        if c.z <= 1e-6 {
            behind = true;
            break;
        }
        let (u, v) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
        u_lo = u_lo.min(u);
        u_hi = u_hi.max(u);
        v_lo = v_lo.min(v);
        v_hi = v_hi.max(v);
    }
    let (w, h) = (k.width as f64, k.height as f64);
    let (rect, truncated) = if behind {
        // The projection is unbounded: test every pixel.
        (Some([0, k.width - 1, 0, k.height - 1]), true)
    } else if u_hi < 0.0 || v_hi < 0.0 || u_lo > w - 1.0 || v_lo > h - 1.0 {
        (None, true)
    } else {
        let truncated = u_lo < 0.0 || v_lo < 0.0 || u_hi > w - 1.0 || v_hi > h - 1.0;
        let clamp_u = |x: f64| x.clamp(0.0, w - 1.0) as u32;
        let clamp_v = |x: f64| x.clamp(0.0, h - 1.0) as u32;
        (
            Some([
                clamp_u(u_lo.floor()),
                clamp_u(u_hi.ceil()),
                clamp_v(v_lo.floor()),
                clamp_v(v_hi.ceil()),
            ]),
            truncated,
        )
    };
    Prepared {
        object,
        object_from_base_rot: base_from_object_rot.transpose(),
        base_from_object_rot,
        position_in_base: object.base_from_object.translation.vector,
        rect,
        truncated,
        tint: 0.85 + 0.3 * unit_hash(object.id as u64, 0x5eed),
    }
}

/// Base colour of a point on an object (object frame), before shading.
fn object_albedo(object: &SceneObject, p: &Point3<f64>) -> [u8; 3] {
    let half_len = object.size_m.z * 0.5;
    let along = if half_len > 0.0 { p.z / half_len } else { 0.0 };
    match (object.class, &object.shape) {
        // Aluminium rims on the last 8 % of each end, printed colour between.
        (LitterClass::Can, _) if along.abs() > 0.84 => [185, 188, 192],
        (LitterClass::Can, _) => [196, 28, 36],
        (LitterClass::FlattenedCan, _) if along.abs() > 0.84 => [175, 178, 182],
        (LitterClass::FlattenedCan, _) => [38, 84, 168],
        // A white label round the middle of the body, green plastic elsewhere, a blue cap.
        (LitterClass::Bottle, _) if along > 0.94 => [30, 70, 190],
        (LitterClass::Bottle, _) if (-0.6..-0.1).contains(&along) => [235, 235, 228],
        (LitterClass::Bottle, _) => [110, 178, 140],
        (LitterClass::Box, Shape::Box) if p.z > 0.0 && p.x.abs() < object.size_m.x * 0.3 => [205, 170, 120],
        (LitterClass::Box, _) => [168, 122, 74],
        (LitterClass::Crumpled, _) => [226, 222, 208],
    }
}

/// Ground colour at a base-frame point: soil-grey with two octaves of value noise and darker
/// patches, so the ground is textured rather than flat.
fn ground_albedo(x: f64, y: f64, seed: u64) -> [u8; 3] {
    let coarse = value_noise(x / 0.15, y / 0.15, seed);
    let fine = value_noise(x / 0.012, y / 0.012, seed ^ 0x9e37_79b9);
    let grain = value_noise(x / 0.003, y / 0.003, seed ^ 0x7f4a_7c15);
    let f = 0.65 + 0.35 * coarse + 0.25 * (fine - 0.5) + 0.15 * (grain - 0.5);
    scale_rgb([120, 112, 98], f)
}

fn scale_rgb(rgb: [u8; 3], f: f64) -> [u8; 3] {
    rgb.map(|c| (c as f64 * f).round().clamp(0.0, 255.0) as u8)
}

/// Smooth value noise in `[0, 1]` on the unit integer lattice.
fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xf, yf) = (x.floor(), y.floor());
    let (ix, iy) = (xf as i64, yf as i64);
    let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (smooth(x - xf), smooth(y - yf));
    let corner = |dx: i64, dy: i64| {
        let key = ((ix + dx) as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ ((iy + dy) as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
        unit_hash(key, seed)
    };
    let top = corner(0, 0) + (corner(1, 0) - corner(0, 0)) * sx;
    let bottom = corner(0, 1) + (corner(1, 1) - corner(0, 1)) * sx;
    top + (bottom - top) * sy
}

/// A hash of `(key, seed)` mapped to `[0, 1)` (splitmix64 finaliser).
fn unit_hash(key: u64, seed: u64) -> f64 {
    let mut z = key ^ seed.wrapping_mul(0xd6e8_feb8_6659_fd93);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}
