//! Litter-like solids in their own object frame and exact ray casting against them.
//!
//! Every shape is described in the object frame: the origin is the centre of the object's
//! bounding box and the box spans `[-size/2, size/2]` on each axis, `size` being
//! [`crate::sim::SceneObject::size_m`]. A shape is a union of convex pieces (one for boxes,
//! cylinders and prisms, three for a bottle), so the first point where a ray from outside
//! enters the shape is the nearest entry point over its pieces. Each piece is intersected
//! analytically: planes for boxes and prisms, a quadric (cylinder or cone with an elliptic
//! section) clipped by two cap planes for round pieces.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Rays are accepted from this parameter on, so a ray that starts on a surface does not hit it
/// again at `t = 0`.
const T_MIN: f64 = 1e-9;

/// The geometry of a scene object, in its object frame, scaled by the object's size.
///
/// The variants hold only proportions; the absolute dimensions are the object's `size_m`, so
/// resizing an object never makes its shape inconsistent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
#[non_exhaustive]
pub enum Shape {
    /// A box filling the bounding box.
    Box,
    /// A cylinder along the object z axis with an elliptic section: diameters `size.x` and
    /// `size.y`, length `size.z`. A can has `size.x == size.y`; a flattened can has a small
    /// `size.y`.
    Cylinder,
    /// A convex polygon in the object xy plane extruded along z over `size.z`.
    Prism {
        /// Counter-clockwise convex polygon, as fractions of `size.x` and `size.y`
        /// (every coordinate in `-0.5..=0.5`), at least three vertices.
        polygon: Vec<[f64; 2]>,
    },
    /// A bottle along the object z axis: a body cylinder from `-size.z/2`, then a conical
    /// shoulder, then a neck cylinder up to `+size.z/2`. Body diameters `size.x`, `size.y`.
    Bottle {
        /// Neck diameter over body diameter, in `(0, 1]`.
        neck_ratio: f64,
        /// Shoulder length over total length, `> 0`.
        shoulder_fraction: f64,
        /// Neck length over total length, `> 0`; shoulder plus neck `< 1`.
        neck_fraction: f64,
    },
}

/// Where a ray enters a shape, in the object frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalHit {
    /// Ray parameter: the hit is at `origin + t * dir`.
    pub t: f64,
    /// Outward unit surface normal at the hit, object frame.
    pub normal: Vector3<f64>,
}

impl Shape {
    /// Checks the shape's proportions against the object size; says what is wrong.
    pub fn validate(&self, size_m: &Vector3<f64>) -> Result<(), String> {
        for (axis, value) in ["x", "y", "z"].iter().zip(size_m.iter()) {
            if !value.is_finite() || *value <= 0.0 {
                return Err(format!("size_m.{axis} = {value} is not a finite positive length"));
            }
        }
        match self {
            Shape::Box | Shape::Cylinder => Ok(()),
            Shape::Prism { polygon } => validate_polygon(polygon),
            Shape::Bottle {
                neck_ratio,
                shoulder_fraction,
                neck_fraction,
            } => {
                if !(neck_ratio.is_finite() && *neck_ratio > 0.0 && *neck_ratio <= 1.0) {
                    return Err(format!("bottle neck_ratio = {neck_ratio} is not in (0, 1]"));
                }
                for (name, v) in [
                    ("shoulder_fraction", shoulder_fraction),
                    ("neck_fraction", neck_fraction),
                ] {
                    if !(v.is_finite() && *v > 0.0) {
                        return Err(format!("bottle {name} = {v} is not positive"));
                    }
                }
                if shoulder_fraction + neck_fraction >= 1.0 {
                    return Err(format!(
                        "bottle shoulder_fraction + neck_fraction = {} leaves no body",
                        shoulder_fraction + neck_fraction
                    ));
                }
                Ok(())
            }
        }
    }

    /// The first point where the ray `origin + t * dir` (`t > 0`, object frame, `dir` need
    /// not be unit) enters the solid, or `None` when it misses. A ray that starts inside the
    /// solid reports only an entry into another of its pieces, if any.
    pub fn intersect(
        &self,
        size_m: &Vector3<f64>,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
    ) -> Option<LocalHit> {
        Caster::new(self, size_m).entry(origin, dir)
    }

    /// True when `p` (object frame) is inside the solid or on its surface.
    pub fn contains(&self, size_m: &Vector3<f64>, p: &Point3<f64>) -> bool {
        let half = size_m * 0.5;
        match self {
            Shape::Box => p.x.abs() <= half.x && p.y.abs() <= half.y && p.z.abs() <= half.z,
            Shape::Cylinder => RoundPiece::cylinder(-half.z, half.z, 1.0).contains(&half, p),
            Shape::Prism { polygon } => {
                p.z.abs() <= half.z && prism_planes(polygon, &half).all(|(n, d)| n.x * p.x + n.y * p.y <= d)
            }
            Shape::Bottle { .. } => self
                .bottle_pieces(&half)
                .iter()
                .any(|piece| piece.contains(&half, p)),
        }
    }

    /// The convex pieces of a bottle in scaled coordinates (body radius 1).
    fn bottle_pieces(&self, half: &Vector3<f64>) -> [RoundPiece; 3] {
        let (rho, fs, fnk) = match self {
            Shape::Bottle {
                neck_ratio,
                shoulder_fraction,
                neck_fraction,
            } => (*neck_ratio, *shoulder_fraction, *neck_fraction),
            _ => (1.0, 0.0, 0.0),
        };
        let length = 2.0 * half.z;
        let z_body_top = half.z - length * (fs + fnk);
        let z_neck_bottom = half.z - length * fnk;
        [
            RoundPiece::cylinder(-half.z, z_body_top, 1.0),
            RoundPiece {
                z0: z_body_top,
                z1: z_neck_bottom,
                r0: 1.0,
                r1: rho,
            },
            RoundPiece::cylinder(z_neck_bottom, half.z, rho),
        ]
    }
}

fn validate_polygon(polygon: &[[f64; 2]]) -> Result<(), String> {
    if polygon.len() < 3 {
        return Err(format!(
            "prism polygon has {} vertices, needs at least 3",
            polygon.len()
        ));
    }
    for (i, v) in polygon.iter().enumerate() {
        if !v.iter().all(|c| c.is_finite() && c.abs() <= 0.5 + 1e-9) {
            return Err(format!("prism polygon vertex {i} = {v:?} is outside -0.5..=0.5"));
        }
    }
    let n = polygon.len();
    for i in 0..n {
        let (a, b, c) = (polygon[i], polygon[(i + 1) % n], polygon[(i + 2) % n]);
        let cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
        if cross <= 0.0 {
            return Err(format!(
                "prism polygon is not convex and counter-clockwise at vertex {}",
                (i + 1) % n
            ));
        }
    }
    Ok(())
}

/// Entry into the box `[-half, half]` by slab clipping.
fn box_entry(half: &Vector3<f64>, o: &Point3<f64>, d: &Vector3<f64>) -> Option<LocalHit> {
    let mut t_enter = f64::NEG_INFINITY;
    let mut t_exit = f64::INFINITY;
    let mut normal = Vector3::zeros();
    for axis in 0..3 {
        if d[axis] == 0.0 {
            if o[axis].abs() > half[axis] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[axis];
        let (mut t0, mut t1) = ((-half[axis] - o[axis]) * inv, (half[axis] - o[axis]) * inv);
        // The face entered first is the one facing against the ray.
        let mut sign = -1.0;
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
            sign = 1.0;
        }
        if t0 > t_enter {
            t_enter = t0;
            normal = Vector3::zeros();
            normal[axis] = sign;
        }
        t_exit = t_exit.min(t1);
    }
    (t_enter <= t_exit && t_enter > T_MIN).then_some(LocalHit { t: t_enter, normal })
}

/// The prism's side planes as (outward unit normal in xy, offset): inside is `n·p <= offset`.
fn prism_planes<'a>(
    polygon: &'a [[f64; 2]],
    half: &'a Vector3<f64>,
) -> impl Iterator<Item = (Vector3<f64>, f64)> + 'a {
    let n = polygon.len();
    (0..n).map(move |i| {
        let a = [polygon[i][0] * 2.0 * half.x, polygon[i][1] * 2.0 * half.y];
        let b = [
            polygon[(i + 1) % n][0] * 2.0 * half.x,
            polygon[(i + 1) % n][1] * 2.0 * half.y,
        ];
        let normal = Vector3::new(b[1] - a[1], a[0] - b[0], 0.0).normalize();
        (normal, normal.x * a[0] + normal.y * a[1])
    })
}

/// Entry into the extruded convex polygon by Cyrus–Beck clipping against its side planes
/// (outward unit normal, offset) and its two caps.
fn prism_entry(
    planes: &[(Vector3<f64>, f64)],
    half_z: f64,
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<LocalHit> {
    let caps = [
        (Vector3::new(0.0, 0.0, 1.0), half_z),
        (Vector3::new(0.0, 0.0, -1.0), half_z),
    ];
    let mut t_enter = f64::NEG_INFINITY;
    let mut t_exit = f64::INFINITY;
    let mut normal = Vector3::zeros();
    for &(n, offset) in planes.iter().chain(caps.iter()) {
        let denom = n.dot(d);
        let dist = offset - n.dot(&o.coords);
        if denom == 0.0 {
            if dist < 0.0 {
                return None;
            }
            continue;
        }
        let t = dist / denom;
        if denom < 0.0 {
            if t > t_enter {
                t_enter = t;
                normal = n;
            }
        } else {
            t_exit = t_exit.min(t);
        }
        if t_enter > t_exit {
            return None;
        }
    }
    (t_enter > T_MIN).then_some(LocalHit { t: t_enter, normal })
}

/// A shape prepared for casting many rays: sizes and planes worked out once. The renderer
/// keeps one per object; [`Shape::intersect`] builds one per call.
#[derive(Debug, Clone)]
pub(crate) struct Caster {
    half: Vector3<f64>,
    kind: CasterKind,
}

#[derive(Debug, Clone)]
enum CasterKind {
    Box,
    Round { pieces: [RoundPiece; 3], count: usize },
    Prism { planes: Vec<(Vector3<f64>, f64)> },
}

impl Caster {
    pub(crate) fn new(shape: &Shape, size_m: &Vector3<f64>) -> Self {
        let half = size_m * 0.5;
        let kind = match shape {
            Shape::Box => CasterKind::Box,
            Shape::Cylinder => {
                let piece = RoundPiece::cylinder(-half.z, half.z, 1.0);
                CasterKind::Round {
                    pieces: [piece; 3],
                    count: 1,
                }
            }
            Shape::Bottle { .. } => CasterKind::Round {
                pieces: shape.bottle_pieces(&half),
                count: 3,
            },
            Shape::Prism { polygon } => CasterKind::Prism {
                planes: prism_planes(polygon, &half).collect(),
            },
        };
        Self { half, kind }
    }

    /// See [`Shape::intersect`].
    pub(crate) fn entry(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<LocalHit> {
        match &self.kind {
            CasterKind::Box => box_entry(&self.half, o, d),
            CasterKind::Round { pieces, count } => {
                // The bounding box rejects most rays of a screen rectangle cheaply.
                if *count > 1 && !ray_meets_box(&self.half, o, d) {
                    return None;
                }
                pieces[..*count]
                    .iter()
                    .filter_map(|p| p.entry(&self.half, o, d))
                    .min_by(|a, b| a.t.total_cmp(&b.t))
            }
            CasterKind::Prism { planes } => prism_entry(planes, self.half.z, o, d),
        }
    }
}

/// True when the ray (`t > 0`) meets the box `[-half, half]` (slab test, no normal).
fn ray_meets_box(half: &Vector3<f64>, o: &Point3<f64>, d: &Vector3<f64>) -> bool {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for axis in 0..3 {
        if d[axis] == 0.0 {
            if o[axis].abs() > half[axis] {
                return false;
            }
            continue;
        }
        let inv = 1.0 / d[axis];
        let (a, b) = ((-half[axis] - o[axis]) * inv, (half[axis] - o[axis]) * inv);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    t0 <= t1
}

/// A convex round piece along z: in coordinates scaled by `(1/half.x, 1/half.y, 1)` its
/// section at height z is a circle of radius `r(z)`, linear from `r0` at `z0` to `r1` at `z1`
/// (a cylinder when they are equal, a cone frustum otherwise), with flat caps.
#[derive(Debug, Clone, Copy)]
struct RoundPiece {
    z0: f64,
    z1: f64,
    r0: f64,
    r1: f64,
}

impl RoundPiece {
    fn cylinder(z0: f64, z1: f64, r: f64) -> Self {
        Self { z0, z1, r0: r, r1: r }
    }

    /// `r(z) = k z + m`.
    fn slope(&self) -> (f64, f64) {
        let k = (self.r1 - self.r0) / (self.z1 - self.z0);
        (k, self.r0 - k * self.z0)
    }

    fn contains(&self, half: &Vector3<f64>, p: &Point3<f64>) -> bool {
        if p.z < self.z0 || p.z > self.z1 {
            return false;
        }
        let (k, m) = self.slope();
        let r = k * p.z + m;
        let (x, y) = (p.x / half.x, p.y / half.y);
        x * x + y * y <= r * r
    }

    fn entry(&self, half: &Vector3<f64>, o: &Point3<f64>, d: &Vector3<f64>) -> Option<LocalHit> {
        let (k, m) = self.slope();
        let (ox, oy, dx, dy) = (o.x / half.x, o.y / half.y, d.x / half.x, d.y / half.y);
        let mut best: Option<LocalHit> = None;
        let mut offer = |t: f64, normal: Vector3<f64>| {
            if t > T_MIN && best.is_none_or(|b| t < b.t) {
                best = Some(LocalHit { t, normal });
            }
        };
        // Lateral surface: x² + y² = (k z + m)² in scaled coordinates.
        let w = k * o.z + m;
        let wd = k * d.z;
        let a = dx * dx + dy * dy - wd * wd;
        let b = 2.0 * (ox * dx + oy * dy - w * wd);
        let c = ox * ox + oy * oy - w * w;
        let mut roots = [f64::NAN; 2];
        if a.abs() > 1e-300 {
            let disc = b * b - 4.0 * a * c;
            if disc >= 0.0 {
                let sq = disc.sqrt();
                // Numerically stable roots.
                let q = -0.5 * (b + b.signum() * sq);
                roots = [q / a, if q != 0.0 { c / q } else { -b / (2.0 * a) }];
            }
        } else if b != 0.0 {
            roots[0] = -c / b;
        }
        for t in roots.into_iter().filter(|t| t.is_finite()) {
            let z = o.z + t * d.z;
            if z < self.z0 || z > self.z1 {
                continue;
            }
            let (x, y) = (ox + t * dx, oy + t * dy);
            let r = k * z + m;
            // Gradient of x²/hx² + y²/hy² - r(z)² in object coordinates (halved).
            let grad = Vector3::new(x / half.x, y / half.y, -r * k);
            if grad.dot(d) < 0.0 {
                offer(t, grad.normalize());
            }
        }
        // Caps, entered against their outward normals.
        for (z_cap, r_cap, nz) in [(self.z0, self.r0, -1.0), (self.z1, self.r1, 1.0)] {
            if d.z * nz >= 0.0 {
                continue;
            }
            let t = (z_cap - o.z) / d.z;
            let (x, y) = (ox + t * dx, oy + t * dy);
            if x * x + y * y <= r_cap * r_cap {
                offer(t, Vector3::new(0.0, 0.0, nz));
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_face_normal_faces_the_ray() {
        let size = Vector3::new(0.2, 0.1, 0.05);
        let hit = Shape::Box
            .intersect(&size, &Point3::new(0.0, 0.0, 1.0), &Vector3::new(0.0, 0.0, -1.0))
            .expect("hits the top face");
        assert!((hit.t - 0.975).abs() < 1e-12);
        assert_eq!(hit.normal, Vector3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn cylinder_side_hit_from_x() {
        let size = Vector3::new(0.066, 0.066, 0.122);
        let hit = Shape::Cylinder
            .intersect(&size, &Point3::new(1.0, 0.0, 0.0), &Vector3::new(-2.0, 0.0, 0.0))
            .expect("hits the side");
        assert!((hit.t - (1.0 - 0.033) / 2.0).abs() < 1e-12);
        assert!((hit.normal - Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn polygon_must_be_convex_ccw() {
        let size = Vector3::new(0.1, 0.1, 0.02);
        let cw = Shape::Prism {
            polygon: vec![[0.0, 0.5], [0.5, -0.5], [-0.5, -0.5]],
        };
        assert!(cw.validate(&size).is_err());
        let ccw = Shape::Prism {
            polygon: vec![[-0.5, -0.5], [0.5, -0.5], [0.0, 0.5]],
        };
        assert!(ccw.validate(&size).is_ok());
    }
}
