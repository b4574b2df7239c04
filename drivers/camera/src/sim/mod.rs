//! The simulated camera: a D415-like RGB-D camera looking at a [`Scene`] of litter on the ground.
//!
//! This is the daemon's default camera and the ground truth for perception tests. Each frame
//! is an exact ray-cast render of the shared [`SimWorld`] (see [`render`]) through a pinhole
//! camera at `base_from_camera`, with D415-like depth noise on top (see [`noise`]), and comes
//! with a [`GroundTruth`]: the instance label image and, per object, its pose, size, class and
//! how much of it is visible.
//!
//! The scene is built at start-up from a seed and an object count, or from an explicit object
//! list in [`SimConfig`], and stays as it is unless someone changes it through the world
//! handle ([`SimCamera::world`]); the camera re-renders only when the scene changed and draws
//! fresh noise for every frame.
//!
//! # Config
//!
//! [`SimConfig`] is serde with `deny_unknown_fields`; every field has a default. In TOML:
//!
//! ```toml
//! seed = 1
//! object_count = 8              # random objects when `objects` is absent
//! ground_z_m = 0.0              # base frame, z up
//! base_from_camera = [0.45, 0.15, 0.7, 2.8798, 0.0, 0.0]   # UR pose vector of the optical frame
//! fps = 30.0
//! realtime = true               # capture() waits for each frame's time
//! min_gap_m = 0.02              # 0: generated objects may touch
//! view_margin_px = 10
//! # cluster_radius_m = 0.15     # gather generated objects round the first
//! intrinsics = { width = 640, height = 480, fx = 615.0, fy = 615.0, cx = 320.0, cy = 240.0 }
//! [noise]                       # see `NoiseConfig`; enabled = false gives exact depth
//! enabled = true
//! [[objects]]                   # optional explicit scene
//! class = "bottle"              # can | flattened_can | bottle | box | crumpled
//! x_m = 0.45
//! y_m = 0.0
//! yaw_rad = 0.3
//! size_m = [0.065, 0.065, 0.23] # optional, random in the class range otherwise
//! rest = "on_side"              # optional: upright | on_side
//! ```
//!
//! # Example
//!
//! ```
//! use pickcell_camera::Camera;
//! use pickcell_camera::sim::{SimCamera, SimConfig};
//!
//! let config = SimConfig { realtime: false, object_count: 3, ..SimConfig::default() };
//! let camera = SimCamera::new(&config)?;
//! let (frame, truth) = camera.capture_with_truth()?;
//! assert_eq!(frame.seq, 0);
//! assert_eq!(truth.objects.len(), 3);
//! // Take the first object away: the next frame no longer shows it.
//! let id = truth.objects[0].id;
//! camera.world().lock().unwrap().remove_object(id);
//! let (_, truth) = camera.capture_with_truth()?;
//! assert!(truth.labels.iter().all(|&label| u32::from(label) != id));
//! # Ok::<(), pickcell_camera::CameraError>(())
//! ```

pub mod noise;
pub mod render;
pub mod scene;
pub mod shapes;

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use std::f64::consts::TAU;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use noise::{DEPTH_SCALE_M, NoiseConfig};
pub use render::Render;
pub use scene::{LitterClass, Rest, Scene, SceneError, SceneObject, SimWorld, resting_pose, shared_world};
pub use shapes::{LocalHit, Shape};

use crate::{Camera, CameraError, CameraStats, ColorImage, DepthImage, Frame, Intrinsics};
use scene::Footprint;

/// The pose `[x, y, z, rx, ry, rz]` of a UR pose vector (metres, rotation vector in radians)
/// as an isometry.
pub fn pose_from_vector(pose: [f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5])),
    )
}

/// The UR pose vector `[x, y, z, rx, ry, rz]` of an isometry (rotation angle in `0..=π`).
pub fn pose_to_vector(pose: &Isometry3<f64>) -> [f64; 6] {
    let t = pose.translation.vector;
    let r = pose.rotation.scaled_axis();
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// D415 colour stream at 640×480.
pub const D415_COLOR_640X480: Intrinsics = Intrinsics {
    width: 640,
    height: 480,
    fx: 615.0,
    fy: 615.0,
    cx: 320.0,
    cy: 240.0,
};

/// One object of an explicit scene in [`SimConfig::objects`], resting on the ground.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Litter class; it sets the shape (see [`scene::random_object`]).
    pub class: LitterClass,
    /// Bounding box extents along the object axes, metres; random in the class's range when
    /// left out. Cylinders and bottles: diameters x, y and length z.
    #[serde(default)]
    pub size_m: Option<[f64; 3]>,
    /// Position of the object's centre on the ground, base frame x, metres.
    pub x_m: f64,
    /// Position of the object's centre on the ground, base frame y, metres.
    pub y_m: f64,
    /// Rotation about the base z axis, radians.
    #[serde(default)]
    pub yaw_rad: f64,
    /// How it rests; the class's usual way when left out (cans and bottles lie on their side).
    #[serde(default)]
    pub rest: Option<Rest>,
}

/// Configuration of the simulated camera and its scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of the scene generator, the object shapes and the depth noise.
    pub seed: u64,
    /// Number of random objects when `objects` is not given.
    pub object_count: usize,
    /// Height of the ground plane in the base frame, metres.
    pub ground_z_m: f64,
    /// Camera optical frame (x right, y down, z forward) in the base frame, as a UR pose
    /// vector `[x, y, z, rx, ry, rz]` (metres, rotation vector in radians).
    pub base_from_camera: [f64; 6],
    /// Pinhole intrinsics of the colour image, which the depth is registered to.
    pub intrinsics: Intrinsics,
    /// Depth noise model.
    pub noise: NoiseConfig,
    /// Frame rate: frame `seq` has device time `seq / fps`, seconds.
    pub fps: f64,
    /// When true, `capture` blocks until the frame's time has come (since the camera was
    /// built), like a real camera; when false it returns at once (tests, batch runs).
    pub realtime: bool,
    /// Least gap between the footprints of generated objects, metres (0 lets them touch).
    pub min_gap_m: f64,
    /// Generated objects keep their projected bounding box this many pixels inside the image.
    pub view_margin_px: u32,
    /// When set, generated objects gather in one cluster: every object's centre lies within
    /// this radius (metres, on the ground) of the first object's centre, which is placed in
    /// the middle half of the image. With `min_gap_m = 0`
    /// this gives touching clutter; objects still never interpenetrate.
    pub cluster_radius_m: Option<f64>,
    /// An explicit scene instead of `object_count` random objects.
    pub objects: Option<Vec<ObjectSpec>>,
}

/// Tilt of the default camera away from straight down, radians (15°).
const DEFAULT_TILT_RAD: f64 = 15.0 * std::f64::consts::PI / 180.0;

impl Default for SimConfig {
    /// A camera 0.7 m above the ground at `(0.45, 0.15)`, looking down and tilted 15° towards
    /// base -y, eight random objects, D415 noise, 30 fps in real time.
    fn default() -> Self {
        Self {
            seed: 1,
            object_count: 8,
            ground_z_m: 0.0,
            base_from_camera: [0.45, 0.15, 0.7, std::f64::consts::PI - DEFAULT_TILT_RAD, 0.0, 0.0],
            intrinsics: D415_COLOR_640X480,
            noise: NoiseConfig::default(),
            fps: 30.0,
            realtime: true,
            min_gap_m: 0.02,
            view_margin_px: 10,
            cluster_radius_m: None,
            objects: None,
        }
    }
}

/// Most objects a generated scene may ask for.
const MAX_GENERATED_OBJECTS: usize = 200;
/// Placement attempts per draw of a generated object.
const PLACEMENT_ATTEMPTS: usize = 200;
/// Draws (class and size) per generated object before generation gives up.
const OBJECT_DRAWS: usize = 8;

impl SimConfig {
    /// Checks every field and cross-field rule; the error lists every problem, each naming its
    /// key under `sim.`.
    pub fn validate(&self) -> Result<(), CameraError> {
        let mut problems = Vec::new();
        if let Err(what) = self.intrinsics.validate() {
            problems.push(format!("sim.intrinsics: {what}"));
        }
        for (i, v) in self.base_from_camera.iter().enumerate() {
            if !v.is_finite() {
                problems.push(format!("sim.base_from_camera[{i}] = {v} is not finite"));
            }
        }
        if !self.ground_z_m.is_finite() {
            problems.push(format!("sim.ground_z_m = {} is not finite", self.ground_z_m));
        } else if self.base_from_camera[2].is_finite() && self.base_from_camera[2] <= self.ground_z_m {
            problems.push(format!(
                "sim.base_from_camera[2] = {} m puts the camera at or below the ground (ground_z_m = {})",
                self.base_from_camera[2], self.ground_z_m
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            problems.push(format!("sim.fps = {} must be finite and positive", self.fps));
        }
        if !(self.min_gap_m.is_finite() && self.min_gap_m >= 0.0) {
            problems.push(format!(
                "sim.min_gap_m = {} must be finite and not negative",
                self.min_gap_m
            ));
        }
        if let Some(r) = self.cluster_radius_m
            && !(r.is_finite() && r > 0.0)
        {
            problems.push(format!("sim.cluster_radius_m = {r} must be finite and positive"));
        }
        if self.objects.is_none() && self.object_count > MAX_GENERATED_OBJECTS {
            problems.push(format!(
                "sim.object_count = {} is more than {MAX_GENERATED_OBJECTS}",
                self.object_count
            ));
        }
        let margin = self.view_margin_px as u64 * 2;
        if margin >= self.intrinsics.width as u64 || margin >= self.intrinsics.height as u64 {
            problems.push(format!(
                "sim.view_margin_px = {} leaves no room in a {}x{} image",
                self.view_margin_px, self.intrinsics.width, self.intrinsics.height
            ));
        }
        problems.extend(self.noise.validate("sim.noise"));
        for (i, spec) in self.objects.iter().flatten().enumerate() {
            let key = format!("sim.objects[{i}]");
            for (name, v) in [("x_m", spec.x_m), ("y_m", spec.y_m), ("yaw_rad", spec.yaw_rad)] {
                if !v.is_finite() {
                    problems.push(format!("{key}.{name} = {v} is not finite"));
                }
            }
            for (axis, v) in spec.size_m.iter().flatten().enumerate() {
                if !(v.is_finite() && *v > 0.0 && *v <= 2.0) {
                    problems.push(format!("{key}.size_m[{axis}] = {v} must be in (0, 2] m"));
                }
            }
        }
        if self.objects.as_ref().is_some_and(|o| o.len() > u16::MAX as usize) {
            problems.push("sim.objects has more entries than a u16 label image can tell apart".into());
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(CameraError::Config(problems.join("; ")))
        }
    }

    /// The camera pose as an isometry (optical frame in base frame).
    pub fn base_from_camera_pose(&self) -> Isometry3<f64> {
        pose_from_vector(self.base_from_camera)
    }

    /// Builds the configured scene: the explicit `objects`, or `object_count` random objects
    /// from `seed`, each resting on the ground fully inside the view (its bounding box at
    /// least `view_margin_px` inside the image) and at least `min_gap_m` from the others.
    ///
    /// Errors when the config is invalid or the objects do not fit.
    pub fn build_scene(&self) -> Result<Scene, CameraError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut scene = Scene::new(self.ground_z_m);
        if let Some(specs) = &self.objects {
            for (i, spec) in specs.iter().enumerate() {
                let (shape, random_size, default_rest) = scene::random_object(&mut rng, spec.class);
                let size = spec.size_m.map(Vector3::from).unwrap_or(random_size);
                let rest = spec.rest.unwrap_or(default_rest);
                let pose = resting_pose(rest, &size, spec.x_m, spec.y_m, spec.yaw_rad, self.ground_z_m);
                scene
                    .add_object(spec.class, shape, pose, size)
                    .map_err(|e| CameraError::Config(format!("sim.objects[{i}]: {e}")))?;
            }
            return Ok(scene);
        }
        let base_from_camera = self.base_from_camera_pose();
        let camera_from_base = base_from_camera.inverse();
        let k = &self.intrinsics;
        let m = self.view_margin_px as f64;
        let mut footprints: Vec<Footprint> = Vec::new();
        let mut cluster_centre: Option<Vector2<f64>> = None;
        for n in 0..self.object_count {
            let mut placed = false;
            // An object too large for the free space left is drawn again (new class and size).
            'draws: for _ in 0..OBJECT_DRAWS {
                let class = LitterClass::ALL[rng.random_range(0..LitterClass::ALL.len())];
                let (shape, size, rest) = scene::random_object(&mut rng, class);
                for _ in 0..PLACEMENT_ATTEMPTS {
                    let yaw = rng.random_range(0.0..std::f64::consts::TAU);
                    let ground = match (self.cluster_radius_m, cluster_centre) {
                        (Some(radius), Some(centre)) => {
                            // Uniform over the disc around the first object.
                            let (r, a) = (radius * rng.random::<f64>().sqrt(), rng.random_range(0.0..TAU));
                            centre + Vector2::new(r * a.cos(), r * a.sin())
                        }
                        (cluster, _) => {
                            // A cluster's first object goes in the middle half of the image, so
                            // the cluster round it stays in view.
                            let (mu, mv) = match cluster {
                                Some(_) => (k.width as f64 * 0.25, k.height as f64 * 0.25),
                                None => (m, m),
                            };
                            let u = rng.random_range(mu..k.width as f64 - mu);
                            let v = rng.random_range(mv..k.height as f64 - mv);
                            let dir = base_from_camera.rotation
                                * Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
                            let origin = base_from_camera.translation.vector;
                            if dir.z >= 0.0 {
                                continue;
                            }
                            (origin + dir * ((self.ground_z_m - origin.z) / dir.z)).xy()
                        }
                    };
                    let object = SceneObject {
                        id: n as u32 + 1,
                        class,
                        shape: shape.clone(),
                        base_from_object: resting_pose(rest, &size, ground.x, ground.y, yaw, self.ground_z_m),
                        size_m: size,
                    };
                    let in_view = object.corners_in_base().iter().all(|c| {
                        let c = camera_from_base * c;
                        let (pu, pv) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
                        c.z > 0.0
                            && pu >= m
                            && pv >= m
                            && pu <= k.width as f64 - 1.0 - m
                            && pv <= k.height as f64 - 1.0 - m
                    });
                    let footprint = Footprint::of(&object);
                    if !in_view || footprints.iter().any(|f| f.overlaps(&footprint, self.min_gap_m)) {
                        continue;
                    }
                    footprints.push(footprint);
                    cluster_centre.get_or_insert(ground);
                    scene
                        .insert(object)
                        .map_err(|e| CameraError::Config(format!("sim: generated object {}: {e}", n + 1)))?;
                    placed = true;
                    break 'draws;
                }
            }
            if !placed {
                return Err(CameraError::Config(format!(
                    "sim.object_count = {}: only {n} objects fit in the view {} m apart; \
                     lower object_count or min_gap_m, raise cluster_radius_m or the camera",
                    self.object_count, self.min_gap_m
                )));
            }
        }
        Ok(scene)
    }
}

/// Ready-made configurations for tests and demos.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum SimPreset {
    /// [`SimConfig::default`] with `realtime = false`.
    Default,
    /// Five objects (lying can, box, lying bottle, flattened can, crumpled prism), well apart
    /// and not occluding each other, seen by a camera 0.5 m above the ground tilted 40°, so
    /// their depths span about 0.45–0.95 m. For checking oriented boxes against truth.
    UnoccludedNearFar,
}

impl SimPreset {
    /// The configuration (noise on, `realtime = false`).
    pub fn config(self) -> SimConfig {
        match self {
            SimPreset::Default => SimConfig {
                realtime: false,
                ..SimConfig::default()
            },
            SimPreset::UnoccludedNearFar => {
                let tilt = 40.0f64.to_radians();
                let mut config = SimConfig {
                    seed: 7,
                    base_from_camera: [0.40, 0.40, 0.50, std::f64::consts::PI - tilt, 0.0, 0.0],
                    realtime: false,
                    ..SimConfig::default()
                };
                let pose = config.base_from_camera_pose();
                let k = config.intrinsics;
                // Ground points under chosen pixels: near the top rows the ground is near,
                // near the bottom rows it is far.
                let ground_at = |u: f64, v: f64| {
                    let d = pose.rotation * Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0);
                    let o = pose.translation.vector;
                    o + d * ((config.ground_z_m - o.z) / d.z)
                };
                let placements = [
                    (LitterClass::Can, [0.066, 0.066, 0.122], 160.0, 110.0, 0.3),
                    (LitterClass::Box, [0.14, 0.09, 0.06], 470.0, 120.0, -0.4),
                    (LitterClass::Bottle, [0.065, 0.065, 0.23], 320.0, 260.0, 1.2),
                    (LitterClass::FlattenedCan, [0.09, 0.02, 0.11], 150.0, 400.0, 0.8),
                    (LitterClass::Crumpled, [0.09, 0.07, 0.035], 490.0, 400.0, 0.0),
                ];
                config.objects = Some(
                    placements
                        .iter()
                        .map(|&(class, size_m, u, v, yaw_rad)| {
                            let g = ground_at(u, v);
                            ObjectSpec {
                                class,
                                size_m: Some(size_m),
                                x_m: g.x,
                                y_m: g.y,
                                yaw_rad,
                                rest: Some(if class == LitterClass::Box || class == LitterClass::Crumpled {
                                    Rest::Upright
                                } else {
                                    Rest::OnSide
                                }),
                            }
                        })
                        .collect(),
                );
                config
            }
        }
    }
}

/// What the simulator knows about one object in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectTruth {
    /// Instance id (the value of its pixels in the label image).
    pub id: u32,
    /// Litter class.
    pub class: LitterClass,
    /// Geometry in the object frame.
    pub shape: Shape,
    /// Bounding box extents along the object axes, metres.
    pub size_m: Vector3<f64>,
    /// Object frame (bounding box centre) in the base frame.
    pub base_from_object: Isometry3<f64>,
    /// Object frame in the camera optical frame.
    pub camera_from_object: Isometry3<f64>,
    /// Pixels where this object is the nearest surface (its pixels in the label image).
    pub visible_pixels: u32,
    /// Pixels whose ray hits this object, other objects ignored (inside the image only).
    pub projected_pixels: u32,
    /// `1 - visible / projected`: the share hidden by other objects; 1 when the object
    /// projects to no pixel at all.
    pub occlusion_fraction: f64,
    /// True when its projected bounding box is cut by the image border (part of it may be
    /// outside the view) or reaches behind the camera.
    pub truncated: bool,
}

/// The exact content of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Sequence number of the frame it belongs to.
    pub seq: u64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Instance labels, row-major: 0 for ground or nothing, else the object id. Exact: the
    /// depth image's noise holes do not change it.
    pub labels: Vec<u16>,
    /// Exact optical-frame depth before noise and quantisation, metres (0: no surface).
    pub depth_exact_m: Vec<f32>,
    /// Camera optical frame in the base frame.
    pub base_from_camera: Isometry3<f64>,
    /// Height of the ground plane, base frame, metres.
    pub ground_z_m: f64,
    /// Every object of the scene, in scene order, whether in view or not.
    pub objects: Vec<ObjectTruth>,
}

impl ObjectTruth {
    /// The eight corners of the object's bounding box (its true oriented box), camera optical
    /// frame, metres.
    pub fn corners_in_camera(&self) -> [Point3<f64>; 8] {
        let h = self.size_m * 0.5;
        std::array::from_fn(|i| {
            let local = Point3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            );
            self.camera_from_object * local
        })
    }
}

impl GroundTruth {
    /// A full-frame flag image (`width * height`, row-major) of the pixels where the object
    /// with this id is visible; all false for an unknown id. Feed it to a mask type such as
    /// the perception crate's `Mask::from_full`.
    pub fn mask_of(&self, id: u32) -> Vec<bool> {
        self.labels.iter().map(|&l| u32::from(l) == id).collect()
    }

    /// The truth about the object with this id.
    pub fn object(&self, id: u32) -> Option<&ObjectTruth> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// The label of pixel `(u, v)`; `None` outside the image.
    pub fn label_at(&self, u: u32, v: u32) -> Option<u16> {
        (u < self.width && v < self.height)
            .then(|| self.labels[v as usize * self.width as usize + u as usize])
    }
}

/// What the camera keeps between frames.
#[derive(Debug, Default)]
struct State {
    next_seq: u64,
    /// The last scene rendered and its picture; re-rendered when the world differs.
    cache: Option<(Scene, Arc<Render>)>,
    /// The ground as this camera sees it, for the last ground height rendered.
    background: Option<render::Background>,
    stats: CameraStats,
}

/// The simulated RGB-D camera. See the [module documentation](self).
#[derive(Debug)]
pub struct SimCamera {
    config: SimConfig,
    base_from_camera: Isometry3<f64>,
    world: SimWorld,
    /// Held while a frame is rendered and its noise drawn (milliseconds), not while `capture`
    /// waits for the frame time; `stats()` takes it briefly.
    state: Mutex<State>,
    started: Instant,
}

impl SimCamera {
    /// A camera looking at a new world built from the config ([`SimConfig::build_scene`]).
    pub fn new(config: &SimConfig) -> Result<Self, CameraError> {
        let scene = config.build_scene()?;
        Self::with_world(config, shared_world(scene))
    }

    /// A camera looking at an existing world (shared with a simulated arm). The config's
    /// scene fields (`objects`, `object_count`, `ground_z_m`) are not used.
    pub fn with_world(config: &SimConfig, world: SimWorld) -> Result<Self, CameraError> {
        config.validate()?;
        let ground_z_m = world.lock().unwrap_or_else(|p| p.into_inner()).ground_z_m;
        if config.base_from_camera[2] <= ground_z_m {
            return Err(CameraError::Config(format!(
                "sim.base_from_camera[2] = {} m puts the camera at or below the shared world's ground ({ground_z_m} m)",
                config.base_from_camera[2]
            )));
        }
        Ok(Self {
            config: config.clone(),
            base_from_camera: config.base_from_camera_pose(),
            world,
            state: Mutex::new(State::default()),
            started: Instant::now(),
        })
    }

    /// The shared world this camera renders; lock it briefly to add, move or remove objects.
    pub fn world(&self) -> SimWorld {
        Arc::clone(&self.world)
    }

    /// The camera optical frame in the base frame.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        self.base_from_camera
    }

    /// The configuration the camera was built with.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The next frame and the exact truth about it.
    pub fn capture_with_truth(&self) -> Result<(Frame, GroundTruth), CameraError> {
        let (frame, scene, picture) = self.next_frame();
        let truth = self.truth(frame.seq, &scene, &picture);
        Ok((frame, truth))
    }

    fn state(&self) -> MutexGuard<'_, State> {
        // A panic elsewhere cannot leave the plain counters and cache half-written in a way
        // that matters: keep going with them.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn next_frame(&self) -> (Frame, Scene, Arc<Render>) {
        let seq = {
            let mut state = self.state();
            state.next_seq += 1;
            state.next_seq - 1
        };
        let device_time = Duration::from_secs_f64(seq as f64 / self.config.fps);
        if self.config.realtime {
            // Not holding the state lock, so `stats()` answers while capture waits.
            let due = self.started + device_time;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        let mut state = self.state();
        let scene = self.world.lock().unwrap_or_else(|p| p.into_inner()).clone();
        let picture = match &state.cache {
            Some((cached, picture)) if *cached == scene => Arc::clone(picture),
            _ => {
                let k = &self.config.intrinsics;
                let ground = match state.background.take() {
                    Some(ground) if ground.ground_z_m == scene.ground_z_m => ground,
                    _ => render::background(k, &self.base_from_camera, scene.ground_z_m, self.config.seed),
                };
                let picture = Arc::new(render::render_on(&ground, &scene, k, &self.base_from_camera));
                state.background = Some(ground);
                tracing::debug!(
                    seq,
                    objects = scene.objects.len(),
                    "sim camera rendered the scene"
                );
                state.cache = Some((scene.clone(), Arc::clone(&picture)));
                picture
            }
        };
        let k = self.config.intrinsics;
        let depth = noise::apply(
            &self.config.noise,
            &picture.depth_m,
            k.width,
            k.height,
            k.fx,
            self.config.seed,
            seq,
        );
        state.stats.delivered += 1;
        let frame = Frame {
            seq,
            device_time,
            color: ColorImage {
                width: k.width,
                height: k.height,
                data: picture.color.clone(),
            },
            depth: DepthImage {
                width: k.width,
                height: k.height,
                data: depth,
                scale_m: DEPTH_SCALE_M,
            },
            intrinsics: k,
            source: None,
        };
        (frame, scene, picture)
    }

    fn truth(&self, seq: u64, scene: &Scene, picture: &Render) -> GroundTruth {
        let camera_from_base = self.base_from_camera.inverse();
        let objects = scene
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let (visible, projected) = (picture.visible_pixels[i], picture.projected_pixels[i]);
                ObjectTruth {
                    id: o.id,
                    class: o.class,
                    shape: o.shape.clone(),
                    size_m: o.size_m,
                    base_from_object: o.base_from_object,
                    camera_from_object: camera_from_base * o.base_from_object,
                    visible_pixels: visible,
                    projected_pixels: projected,
                    occlusion_fraction: if projected == 0 {
                        1.0
                    } else {
                        1.0 - visible as f64 / projected as f64
                    },
                    truncated: picture.truncated[i],
                }
            })
            .collect();
        GroundTruth {
            seq,
            width: picture.width,
            height: picture.height,
            labels: picture.labels.clone(),
            depth_exact_m: picture.depth_m.clone(),
            base_from_camera: self.base_from_camera,
            ground_z_m: scene.ground_z_m,
            objects,
        }
    }
}

impl Camera for SimCamera {
    fn capture(&self) -> Result<Frame, CameraError> {
        Ok(self.next_frame().0)
    }

    fn intrinsics(&self) -> Intrinsics {
        self.config.intrinsics
    }

    fn stats(&self) -> CameraStats {
        self.state().stats
    }
}
