//! Exact ray casting of a [`Scene`] through a pinhole camera: depth, instance labels, colour.
//!
//! Pixel `(u, v)` (integer column and row) is the ray through the optical-frame direction
//! `((u - cx) / fx, (v - cy) / fy, 1)`, so deprojecting the rendered depth at `(u, v)` with the
//! usual `x = z (u - cx) / fx` gives back the exact surface point. The ray parameter along this
//! direction is the optical-frame z, which is what the depth image stores. Each object is tested
//! only for pixels inside the screen rectangle of its projected bounding box; every pixel
//! records the nearest hit over the objects and the ground plane. The textured ground alone
//! ([`Background`]) depends only on the camera, so it is rendered once and the objects are cast
//! over it. Bands of rows render in parallel (rayon); the result does not depend on the number
//! of threads.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use rayon::prelude::*;

use super::scene::{LitterClass, Scene, SceneObject};
use super::shapes::{Caster, Shape};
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
    /// Rotates optical-frame ray directions into the object frame.
    object_from_camera_rot: Matrix3<f64>,
    base_from_object_rot: Matrix3<f64>,
    /// The camera centre in the object frame: every ray of this object starts here.
    origin_local: Point3<f64>,
    /// Inclusive pixel rectangle `[u0, u1] x [v0, v1]`, or `None` when off screen.
    rect: Option<[u32; 4]>,
    truncated: bool,
    tint: f64,
    caster: Caster,
}

/// The ground alone as a camera sees it: depth and textured colour of every pixel. It depends
/// only on the camera and the ground height, so a camera that does not move computes it once
/// and renders every scene change on top of it ([`render_on`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Background {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Height of the ground plane in the base frame, metres.
    pub ground_z_m: f64,
    /// Optical-frame z of the ground, metres; 0 where the ray misses it.
    pub depth_m: Vec<f32>,
    /// RGB8 colour of the ground (sky colour where the ray misses it).
    pub color: Vec<u8>,
}

/// Renders the ground plane `z = ground_z_m` (base frame) with its texture.
///
/// A camera below the ground sees nothing: rays reaching the plane from below are not hits
/// (config validation refuses such poses).
pub fn background(
    intrinsics: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
    ground_z_m: f64,
    texture_seed: u64,
) -> Background {
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let k = intrinsics;
    let r_bc = base_from_camera.rotation.to_rotation_matrix().into_inner();
    let origin = base_from_camera.translation.vector;
    let light = Vector3::from(LIGHT_DIR).normalize();
    let shade = AMBIENT + (1.0 - AMBIENT) * light.z;
    let mut depth_m = vec![0.0f32; w * h];
    let mut color = vec![0u8; w * h * 3];
    depth_m
        .par_chunks_mut(w)
        .zip(color.par_chunks_mut(w * 3))
        .enumerate()
        .for_each(|(v, (depth, color))| {
            let y = (v as f64 - k.cy) / k.fy;
            for u in 0..w {
                let dir = r_bc * Vector3::new((u as f64 - k.cx) / k.fx, y, 1.0);
                let rgb = if dir.z < 0.0 && origin.z > ground_z_m {
                    let t = (ground_z_m - origin.z) / dir.z;
                    depth[u] = t as f32;
                    let hit = origin + dir * t;
                    scale_rgb(ground_albedo(hit.x, hit.y, texture_seed), shade)
                } else {
                    SKY_RGB
                };
                color[u * 3..u * 3 + 3].copy_from_slice(&rgb);
            }
        });
    Background {
        width: intrinsics.width,
        height: intrinsics.height,
        ground_z_m,
        depth_m,
        color,
    }
}

/// Renders the scene seen by a camera at `base_from_camera` (optical frame: x right, y down,
/// z forward) with the given intrinsics. `texture_seed` picks the ground texture. The same as
/// [`render_on`] over a fresh [`background`].
pub fn render(
    scene: &Scene,
    intrinsics: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
    texture_seed: u64,
) -> Render {
    let ground = background(intrinsics, base_from_camera, scene.ground_z_m, texture_seed);
    render_on(&ground, scene, intrinsics, base_from_camera)
}

/// Renders the scene's objects over a ground already rendered for this camera (same
/// intrinsics and pose; the caller keeps them together). Only the pixels inside objects'
/// screen rectangles are cast. A background of another size or ground height is not used:
/// a fresh one is rendered (with texture seed 0).
pub fn render_on(
    ground: &Background,
    scene: &Scene,
    intrinsics: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
) -> Render {
    let (w, h) = (intrinsics.width, intrinsics.height);
    if ground.width != w || ground.height != h || ground.ground_z_m != scene.ground_z_m {
        tracing::warn!("sim render: background does not fit the camera or scene, rendering a new one");
        return render(scene, intrinsics, base_from_camera, 0);
    }
    let n = w as usize * h as usize;
    let camera_from_base = base_from_camera.inverse();
    let prepared: Vec<Prepared<'_>> = scene
        .objects
        .iter()
        .map(|o| prepare(o, base_from_camera, &camera_from_base, intrinsics))
        .collect();
    let mut out = Render {
        width: w,
        height: h,
        depth_m: ground.depth_m.clone(),
        labels: vec![0; n],
        color: ground.color.clone(),
        projected_pixels: vec![0; prepared.len()],
        visible_pixels: vec![0; prepared.len()],
        truncated: prepared.iter().map(|p| p.truncated).collect(),
    };
    let ctx = Context {
        prepared: &prepared,
        intrinsics,
        light: Vector3::from(LIGHT_DIR).normalize(),
    };
    // Bands of rows are independent: render them in parallel and add up the per-object counts.
    let wu = w as usize;
    let counts = out
        .depth_m
        .par_chunks_mut(BAND_ROWS * wu)
        .zip(out.labels.par_chunks_mut(BAND_ROWS * wu))
        .zip(out.color.par_chunks_mut(BAND_ROWS * wu * 3))
        .enumerate()
        .map(|(band, ((depth, labels), color))| {
            let mut counts = vec![(0u32, 0u32); prepared.len()];
            let v0 = (band * BAND_ROWS) as u32;
            for (row, v) in (v0..v0 + (depth.len() / wu) as u32).enumerate() {
                let span = row * wu..(row + 1) * wu;
                ctx.render_row(
                    v,
                    &mut depth[span.clone()],
                    &mut labels[span.clone()],
                    &mut color[span.start * 3..span.end * 3],
                    &mut counts,
                );
            }
            counts
        })
        .reduce(
            || vec![(0u32, 0u32); prepared.len()],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| {
                    x.0 += y.0;
                    x.1 += y.1;
                });
                a
            },
        );
    for (i, (projected, visible)) in counts.into_iter().enumerate() {
        out.projected_pixels[i] = projected;
        out.visible_pixels[i] = visible;
    }
    out
}

/// Rows rendered by one parallel task.
const BAND_ROWS: usize = 16;

/// Everything a row needs, shared by the parallel tasks.
struct Context<'a> {
    prepared: &'a [Prepared<'a>],
    intrinsics: &'a Intrinsics,
    light: Vector3<f64>,
}

impl Context<'_> {
    /// Casts the pixels of row `v` inside object rectangles over the ground already in the row
    /// buffers; `counts[i]` gains object i's (projected, visible) pixels of the row.
    fn render_row(
        &self,
        v: u32,
        depth: &mut [f32],
        labels: &mut [u16],
        color: &mut [u8],
        counts: &mut [(u32, u32)],
    ) {
        let k = self.intrinsics;
        let row_objects: Vec<(usize, [u32; 4])> = self
            .prepared
            .iter()
            .enumerate()
            .filter_map(|(i, p)| p.rect.filter(|r| v >= r[2] && v <= r[3]).map(|r| (i, r)))
            .collect();
        let (Some(u_lo), Some(u_hi)) = (
            row_objects.iter().map(|(_, r)| r[0]).min(),
            row_objects.iter().map(|(_, r)| r[1]).max(),
        ) else {
            return;
        };
        let y = (v as f64 - k.cy) / k.fy;
        for u in u_lo..=u_hi {
            let d_cam = Vector3::new((u as f64 - k.cx) / k.fx, y, 1.0);
            let index = u as usize;
            let ground_z = depth[index];
            let mut best_t = if ground_z > 0.0 {
                ground_z as f64
            } else {
                f64::INFINITY
            };
            let mut best: Option<(usize, Vector3<f64>, Point3<f64>)> = None;
            for &(i, r) in &row_objects {
                if u < r[0] || u > r[1] {
                    continue;
                }
                let p = &self.prepared[i];
                let d_local = p.object_from_camera_rot * d_cam;
                if let Some(hit) = p.caster.entry(&p.origin_local, &d_local) {
                    counts[i].0 += 1;
                    if hit.t < best_t {
                        best_t = hit.t;
                        best = Some((i, hit.normal, p.origin_local + d_local * hit.t));
                    }
                }
            }
            if let Some((i, normal_local, point_local)) = best {
                let p = &self.prepared[i];
                counts[i].1 += 1;
                labels[index] = p.object.id as u16;
                let normal = p.base_from_object_rot * normal_local;
                let shade = AMBIENT + (1.0 - AMBIENT) * normal.dot(&self.light).max(0.0);
                let rgb = scale_rgb(object_albedo(p.object, &point_local), shade * p.tint);
                depth[index] = best_t as f32;
                color[index * 3..index * 3 + 3].copy_from_slice(&rgb);
            }
        }
    }
}

fn prepare<'a>(
    object: &'a SceneObject,
    base_from_camera: &Isometry3<f64>,
    camera_from_base: &Isometry3<f64>,
    k: &Intrinsics,
) -> Prepared<'a> {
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
    let object_from_camera = object.base_from_object.inverse() * base_from_camera;
    Prepared {
        object,
        object_from_camera_rot: object_from_camera.rotation.to_rotation_matrix().into_inner(),
        base_from_object_rot,
        origin_local: Point3::from(object_from_camera.translation.vector),
        rect,
        truncated,
        tint: 0.85 + 0.3 * unit_hash(object.id as u64, 0x5eed),
        caster: Caster::new(&object.shape, &object.size_m),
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

/// Ground colour at a base-frame point: soil-grey with three octaves of value noise (15 cm
/// patches, 12 mm mottling, 3 mm grain), so the ground is textured rather than flat.
fn ground_albedo(x: f64, y: f64, seed: u64) -> [u8; 3] {
    let seed = (seed ^ (seed >> 32)) as u32;
    let coarse = value_noise(x / 0.15, y / 0.15, seed);
    let fine = value_noise(x / 0.012, y / 0.012, seed ^ 0x9e37_79b9);
    let grain = value_noise(x / 0.003, y / 0.003, seed ^ 0x7f4a_7c15);
    let f = 0.65 + 0.35 * coarse + 0.25 * (fine - 0.5) + 0.15 * (grain - 0.5);
    scale_rgb([120, 112, 98], f)
}

fn scale_rgb(rgb: [u8; 3], f: f64) -> [u8; 3] {
    // `as u8` saturates (NaN to 0), and adding 0.5 before truncating rounds the positive values.
    rgb.map(|c| (c as f64 * f + 0.5) as u8)
}

/// Smooth value noise in `[0, 1]` on the unit integer lattice.
fn value_noise(x: f64, y: f64, seed: u32) -> f64 {
    // Floor by truncation (baseline x86-64 has no floor instruction; this is hot).
    let floor = |v: f64| {
        let t = v as i64;
        t - i64::from((t as f64) > v)
    };
    let (fx, fy) = (floor(x), floor(y));
    let (xf, yf) = (fx as f64, fy as f64);
    // Wrapping to 32 bits repeats the pattern every 2^32 cells: far beyond any scene.
    let (ix, iy) = (fx as u32, fy as u32);
    let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (smooth(x - xf), smooth(y - yf));
    let corner = |dx: u32, dy: u32| lattice_hash(ix.wrapping_add(dx), iy.wrapping_add(dy), seed);
    let (c00, c10, c01, c11) = (corner(0, 0), corner(1, 0), corner(0, 1), corner(1, 1));
    let top = c00 + (c10 - c00) * sx;
    let bottom = c01 + (c11 - c01) * sx;
    top + (bottom - top) * sy
}

/// A cheap 32-bit hash of a lattice point mapped to `[0, 1)` (multiply–xorshift mixing).
fn lattice_hash(x: u32, y: u32, seed: u32) -> f64 {
    let mut h = x.wrapping_mul(0x27d4_eb2d) ^ y.wrapping_mul(0x1656_67b1) ^ seed;
    h ^= h >> 15;
    h = h.wrapping_mul(0x2c1b_3c6d);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297a_2d39);
    h ^= h >> 15;
    h as f64 * (1.0 / 4_294_967_296.0)
}

/// A hash of `(key, seed)` mapped to `[0, 1)` (splitmix64 finaliser).
fn unit_hash(key: u64, seed: u64) -> f64 {
    let mut z = key ^ seed.wrapping_mul(0xd6e8_feb8_6659_fd93);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}
