//! The simulated world: litter objects lying on a ground plane, in the robot base frame.
//!
//! [`Scene`] is plain data that both the simulated camera and (in round 2) the simulated arm
//! hold through a [`SimWorld`] handle: when the gripper takes an object away, the next frame no
//! longer shows it. The world frame is the robot base frame: z up, the ground is the plane
//! `z = ground_z_m`. This module also draws random litter objects ([`random_object`]) and
//! their resting poses ([`resting_pose`]); [`crate::sim::SimConfig::build_scene`] places them
//! in the camera's view.

use std::sync::{Arc, Mutex};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::shapes::Shape;

/// What kind of litter an object is. The renderer colours by class; the ground truth reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum LitterClass {
    /// A drinks can (66 mm × 122 mm), lying or standing.
    Can,
    /// A can squashed flat: an elliptic cylinder lying on its flat side.
    FlattenedCan,
    /// A plastic bottle (65 mm × 200–250 mm): body, shoulder, neck.
    Bottle,
    /// A carton or box (edges 50–200 mm) lying on its largest face.
    Box,
    /// Crumpled paper or foil: an irregular convex prism.
    Crumpled,
}

impl LitterClass {
    /// Every class, in a fixed order (the generator draws from this list).
    pub const ALL: [LitterClass; 5] = [
        LitterClass::Can,
        LitterClass::FlattenedCan,
        LitterClass::Bottle,
        LitterClass::Box,
        LitterClass::Crumpled,
    ];

    /// The class name as it appears in config and logs (`"can"`, `"flattened_can"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            LitterClass::Can => "can",
            LitterClass::FlattenedCan => "flattened_can",
            LitterClass::Bottle => "bottle",
            LitterClass::Box => "box",
            LitterClass::Crumpled => "crumpled",
        }
    }
}

/// One object of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    /// Instance id, `1..=65535` (the label image stores it as u16; 0 is the ground).
    pub id: u32,
    /// Litter class.
    pub class: LitterClass,
    /// Geometry in the object frame (see [`Shape`]).
    pub shape: Shape,
    /// Pose of the object frame (centre of its bounding box) in the base frame.
    pub base_from_object: Isometry3<f64>,
    /// Full extents of the bounding box along the object's x, y, z axes, metres.
    pub size_m: Vector3<f64>,
}

impl SceneObject {
    /// The eight corners of the bounding box, base frame.
    pub fn corners_in_base(&self) -> [Point3<f64>; 8] {
        let h = self.size_m * 0.5;
        let mut out = [Point3::origin(); 8];
        for (i, c) in out.iter_mut().enumerate() {
            let local = Point3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            );
            *c = self.base_from_object * local;
        }
        out
    }

    /// True when the base-frame point lies inside the object (or on its surface).
    pub fn contains_point_in_base(&self, point_in_base: &Point3<f64>) -> bool {
        let local = self.base_from_object.inverse_transform_point(point_in_base);
        self.shape.contains(&self.size_m, &local)
    }
}

/// The simulated world: a ground plane and the objects on it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scene {
    /// Height of the ground plane in the base frame, metres.
    pub ground_z_m: f64,
    /// The objects, in no particular order; ids are unique. Edit through [`Scene::add_object`]
    /// and [`Scene::insert`] to have ids, shapes and poses checked: the renderer draws what is
    /// here as it is (an id above 65535 would alias in the u16 label image).
    pub objects: Vec<SceneObject>,
}

/// Errors from editing a [`Scene`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// Every id the label image can hold is taken.
    #[error("scene already holds {count} objects, the most a u16 label image can tell apart")]
    Full {
        /// Objects in the scene.
        count: usize,
    },
    /// The object's shape or size is unusable.
    #[error("object {id}: {what}")]
    BadObject {
        /// The object id.
        id: u32,
        /// What is wrong.
        what: String,
    },
    /// Another object already has this id.
    #[error("object id {id} is already in the scene")]
    DuplicateId {
        /// The id.
        id: u32,
    },
}

impl Scene {
    /// An empty scene with the ground at `ground_z_m`.
    pub fn new(ground_z_m: f64) -> Self {
        Self {
            ground_z_m,
            objects: Vec::new(),
        }
    }

    /// The smallest id in `1..=65535` that no object uses.
    pub fn next_free_id(&self) -> Option<u32> {
        let mut used: Vec<u32> = self.objects.iter().map(|o| o.id).collect();
        used.sort_unstable();
        let mut candidate = 1u32;
        for id in used {
            if id == candidate {
                candidate += 1;
            } else if id > candidate {
                break;
            }
        }
        (candidate <= u16::MAX as u32).then_some(candidate)
    }

    /// Adds an object under a fresh id and returns the id.
    pub fn add_object(
        &mut self,
        class: LitterClass,
        shape: Shape,
        base_from_object: Isometry3<f64>,
        size_m: Vector3<f64>,
    ) -> Result<u32, SceneError> {
        let id = self.next_free_id().ok_or(SceneError::Full {
            count: self.objects.len(),
        })?;
        self.insert(SceneObject {
            id,
            class,
            shape,
            base_from_object,
            size_m,
        })?;
        Ok(id)
    }

    /// Adds an object with the id it carries (1..=65535, not yet used).
    pub fn insert(&mut self, object: SceneObject) -> Result<(), SceneError> {
        if object.id == 0 || object.id > u16::MAX as u32 {
            return Err(SceneError::BadObject {
                id: object.id,
                what: "id must be in 1..=65535".into(),
            });
        }
        if self.object(object.id).is_some() {
            return Err(SceneError::DuplicateId { id: object.id });
        }
        object
            .shape
            .validate(&object.size_m)
            .map_err(|what| SceneError::BadObject { id: object.id, what })?;
        let pose_ok = object
            .base_from_object
            .translation
            .vector
            .iter()
            .all(|v| v.is_finite())
            && object
                .base_from_object
                .rotation
                .coords
                .iter()
                .all(|v| v.is_finite());
        if !pose_ok {
            return Err(SceneError::BadObject {
                id: object.id,
                what: "base_from_object is not finite".into(),
            });
        }
        self.objects.push(object);
        Ok(())
    }

    /// Removes the object with this id and returns it (`None` when there is none).
    pub fn remove_object(&mut self, id: u32) -> Option<SceneObject> {
        let index = self.objects.iter().position(|o| o.id == id)?;
        Some(self.objects.remove(index))
    }

    /// The object with this id.
    pub fn object(&self, id: u32) -> Option<&SceneObject> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// Moves an object; false when there is no object with this id.
    pub fn set_object_pose(&mut self, id: u32, base_from_object: Isometry3<f64>) -> bool {
        match self.objects.iter_mut().find(|o| o.id == id) {
            Some(o) => {
                o.base_from_object = base_from_object;
                true
            }
            None => false,
        }
    }

    /// The objects containing a base-frame point (for a simulated gripper deciding what it
    /// closed on).
    pub fn objects_containing(&self, point_in_base: &Point3<f64>) -> Vec<u32> {
        self.objects
            .iter()
            .filter(|o| o.contains_point_in_base(point_in_base))
            .map(|o| o.id)
            .collect()
    }
}

/// The world shared by the simulated camera and the simulated arm.
///
/// A `std::sync::Mutex`, not an async one: every holder keeps the lock only for a short copy
/// or edit of the scene (the camera clones the scene and renders outside the lock), and no
/// holder awaits while holding it.
pub type SimWorld = Arc<Mutex<Scene>>;

/// Wraps a scene in a new shared handle.
pub fn shared_world(scene: Scene) -> SimWorld {
    Arc::new(Mutex::new(scene))
}

/// How a generated object rests on the ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rest {
    /// Object z axis up (boxes, prisms, standing cans and bottles).
    Upright,
    /// Object z axis horizontal, object y axis up (lying cans and bottles, flattened cans).
    OnSide,
}

/// The pose of an object resting on the ground at `(x, y)` with the given yaw about the
/// base z axis: its bounding box bottom touches the plane `z = ground_z_m`.
pub fn resting_pose(
    rest: Rest,
    size_m: &Vector3<f64>,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
    ground_z_m: f64,
) -> Isometry3<f64> {
    let (tilt, half_height) = match rest {
        Rest::Upright => (UnitQuaternion::identity(), size_m.z * 0.5),
        // Rx(90°) turns object y to base z and object z to base -y.
        Rest::OnSide => (
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
            size_m.y * 0.5,
        ),
    };
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
    Isometry3::from_parts(Translation3::new(x_m, y_m, ground_z_m + half_height), yaw * tilt)
}

/// The footprint of a resting object on the ground: centre, unit axes and half extents of the
/// rectangle under its bounding box.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Footprint {
    centre: Vector2<f64>,
    axes: [Vector2<f64>; 2],
    half: [f64; 2],
}

impl Footprint {
    /// The footprint of an object whose pose tilts it only by a multiple of 90° about a
    /// horizontal axis (every pose [`resting_pose`] makes); general poses get the footprint of
    /// their projected bounding box corners' bounding rectangle in the yaw frame.
    pub(crate) fn of(object: &SceneObject) -> Self {
        let corners = object.corners_in_base();
        let r = object.base_from_object.rotation.to_rotation_matrix();
        // The object axis whose base image is most vertical is "up"; the other two span the
        // footprint.
        let up = (0..3)
            .max_by(|&a, &b| r[(2, a)].abs().total_cmp(&r[(2, b)].abs()))
            .unwrap_or(2);
        let mut axes = [Vector2::x(), Vector2::y()];
        for (k, i) in (0..3).filter(|&i| i != up).enumerate() {
            let a = Vector2::new(r[(0, i)], r[(1, i)]);
            if a.norm() > 1e-12 {
                axes[k] = a.normalize();
            }
        }
        let centre = object.base_from_object.translation.vector.xy();
        let mut half = [0.0f64; 2];
        for c in &corners {
            let rel = c.coords.xy() - centre;
            for j in 0..2 {
                half[j] = half[j].max(rel.dot(&axes[j]).abs());
            }
        }
        Self { centre, axes, half }
    }

    /// True when the two rectangles, each grown by `gap_m / 2`, overlap (separating axis test).
    pub(crate) fn overlaps(&self, other: &Footprint, gap_m: f64) -> bool {
        let g = gap_m * 0.5;
        let d = other.centre - self.centre;
        for axis in self.axes.iter().chain(other.axes.iter()) {
            let extent = |f: &Footprint| {
                (0..2)
                    .map(|j| (f.half[j] + g) * f.axes[j].dot(axis).abs())
                    .sum::<f64>()
            };
            if d.dot(axis).abs() > extent(self) + extent(other) {
                return false;
            }
        }
        true
    }
}

/// A new object of a class with random size and shape in realistic litter ranges, resting at
/// the origin (the caller moves it). Sizes, metres:
/// - can: 0.066 × 0.122 (±3 %), lying on its side 70 % of the time;
/// - flattened can: 0.075–0.100 wide, 0.012–0.030 thick, 0.095–0.122 long;
/// - bottle: 0.060–0.075 diameter, 0.200–0.250 long, lying 90 %;
/// - box: edges 0.050–0.200, on its largest face;
/// - crumpled: 0.040–0.120 across, 0.015–0.050 high, 5–9 sided convex polygon.
pub fn random_object<R: Rng>(rng: &mut R, class: LitterClass) -> (Shape, Vector3<f64>, Rest) {
    match class {
        LitterClass::Can => {
            let d = 0.066 * rng.random_range(0.97..1.03);
            let l = 0.122 * rng.random_range(0.97..1.03);
            let rest = if rng.random_bool(0.7) {
                Rest::OnSide
            } else {
                Rest::Upright
            };
            (Shape::Cylinder, Vector3::new(d, d, l), rest)
        }
        LitterClass::FlattenedCan => {
            let w = rng.random_range(0.075..0.100);
            let t = rng.random_range(0.012..0.030);
            let l = rng.random_range(0.095..0.122);
            (Shape::Cylinder, Vector3::new(w, t, l), Rest::OnSide)
        }
        LitterClass::Bottle => {
            let d = rng.random_range(0.060..0.075);
            let l = rng.random_range(0.200..0.250);
            let shape = Shape::Bottle {
                neck_ratio: rng.random_range(0.38..0.45),
                shoulder_fraction: rng.random_range(0.15..0.25),
                neck_fraction: rng.random_range(0.10..0.15),
            };
            let rest = if rng.random_bool(0.9) {
                Rest::OnSide
            } else {
                Rest::Upright
            };
            (shape, Vector3::new(d, d, l), rest)
        }
        LitterClass::Box => {
            let mut e: [f64; 3] = [
                rng.random_range(0.05..0.20),
                rng.random_range(0.05..0.20),
                rng.random_range(0.05..0.20),
            ];
            e.sort_by(|a, b| b.total_cmp(a));
            (Shape::Box, Vector3::new(e[0], e[1], e[2]), Rest::Upright)
        }
        LitterClass::Crumpled => {
            let sides = rng.random_range(5..=9);
            let polygon = random_convex_polygon(rng, sides);
            let size = Vector3::new(
                rng.random_range(0.04..0.12),
                rng.random_range(0.04..0.12),
                rng.random_range(0.015..0.05),
            );
            (Shape::Prism { polygon }, size, Rest::Upright)
        }
    }
}

/// A random convex counter-clockwise polygon with `sides` vertices (fewer if the hull drops
/// some), scaled so it spans exactly `-0.5..=0.5` on both axes.
pub fn random_convex_polygon<R: Rng>(rng: &mut R, sides: usize) -> Vec<[f64; 2]> {
    let sides = sides.max(3);
    // A draw fails only when the points are nearly collinear; 64 failures in a row do not
    // happen in practice, and the fallback keeps the function total.
    for _ in 0..64 {
        let mut angles: Vec<f64> = (0..sides)
            .map(|_| rng.random_range(0.0..std::f64::consts::TAU))
            .collect();
        angles.sort_by(|a, b| a.total_cmp(b));
        let points: Vec<[f64; 2]> = angles
            .iter()
            .map(|a| {
                let r = rng.random_range(0.6..1.0);
                [r * a.cos(), r * a.sin()]
            })
            .collect();
        let hull = convex_hull(points);
        if hull.len() < 3 {
            continue;
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &hull {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if (0..2).any(|k| hi[k] - lo[k] < 0.2) {
            continue;
        }
        return hull
            .iter()
            .map(|p| {
                let f = |k: usize| ((p[k] - lo[k]) / (hi[k] - lo[k]) - 0.5).clamp(-0.5, 0.5);
                [f(0), f(1)]
            })
            .collect();
    }
    vec![[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]
}

/// Andrew's monotone chain: the strictly convex hull, counter-clockwise.
fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let cross =
        |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(points.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 1e-12 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ids_are_reused_smallest_first() {
        let mut scene = Scene::new(0.0);
        let pose = Isometry3::identity();
        let size = Vector3::new(0.1, 0.1, 0.1);
        let a = scene
            .add_object(LitterClass::Box, Shape::Box, pose, size)
            .expect("room");
        let b = scene
            .add_object(LitterClass::Box, Shape::Box, pose, size)
            .expect("room");
        assert_eq!((a, b), (1, 2));
        assert!(scene.remove_object(1).is_some());
        assert_eq!(scene.next_free_id(), Some(1));
        assert!(scene.remove_object(1).is_none());
    }

    #[test]
    fn random_polygons_are_valid_and_fill_the_unit_box() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let polygon = random_convex_polygon(&mut rng, 7);
            let shape = Shape::Prism {
                polygon: polygon.clone(),
            };
            assert!(
                shape.validate(&Vector3::new(0.1, 0.1, 0.02)).is_ok(),
                "{polygon:?}"
            );
            for k in 0..2 {
                let lo = polygon.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
                let hi = polygon.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max);
                assert!((lo + 0.5).abs() < 1e-12 && (hi - 0.5).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn resting_pose_touches_the_ground() {
        let size = Vector3::new(0.08, 0.02, 0.12);
        for rest in [Rest::Upright, Rest::OnSide] {
            let pose = resting_pose(rest, &size, 0.3, -0.1, 0.7, -0.05);
            let object = SceneObject {
                id: 1,
                class: LitterClass::FlattenedCan,
                shape: Shape::Cylinder,
                base_from_object: pose,
                size_m: size,
            };
            let min_z = object
                .corners_in_base()
                .iter()
                .map(|c| c.z)
                .fold(f64::INFINITY, f64::min);
            assert!((min_z + 0.05).abs() < 1e-12, "{rest:?}: {min_z}");
        }
    }
}
