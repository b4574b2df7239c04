//! Localization of detections: from a frame and its instance masks to oriented boxes in the
//! camera and robot base frames and a top-down grasp per instance, or the reason there is none.
//!
//! The seed-1 pipeline runs in [`crate::geometry::localize`] (deprojection, mask selection,
//! DBSCAN keeping the largest cluster, OBB, camera frame). On top of it this module
//!
//! - optionally finds the support plane (ground, table, tote floor) with RANSAC on the points
//!   outside every mask, and fits each object whose lowest kept point is within a contact
//!   distance of it with a box that stands on the plane ([`crate::geometry::support`]): a camera
//!   sees only the top and the near sides of an object lying on the ground, so the free box of
//!   the visible points is too flat and, for round objects, tilted;
//! - maps every box into the robot base frame through `base_from_camera`;
//! - plans a top-down grasp on it ([`crate::grasp`]).
//!
//! Ranking the candidates is the sequencer's job: every instance is reported, grasp or not.

use nalgebra::{Isometry3, Point3, Rotation3, UnitQuaternion, Vector3};
use pickcell_camera::{Frame, Intrinsics};
use serde::{Deserialize, Serialize};

use crate::geometry::localize::{BoxFit, InstanceLocalization, LocalizeParams, localize_instances};
use crate::geometry::support::box_on_plane;
use crate::geometry::{DbscanParams, Eps, GeometryError, Obb, OrganizedCloud, Plane, RansacParams};
use crate::grasp::{BoxInBase, Grasp, GraspConfig, Rejection, plan_top_down_grasp};
use crate::perception::Detection;
use crate::problems::Problems;

/// DBSCAN radius as config writes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EpsConfig {
    /// One radius for every range (seed 1: 3.5 mm).
    Fixed {
        /// Radius, metres.
        eps_m: f64,
    },
    /// `ε(z) = max(min_m, pixels · z / f)`: at least `pixels` point spacings at every range.
    Adaptive {
        /// Smallest radius, metres.
        min_m: f64,
        /// Point spacings the radius spans.
        pixels: f64,
    },
}

/// Which box fits the kept points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoxFitConfig {
    /// The PCA box.
    Pca,
    /// The minimal-volume refinement (never larger than the PCA box).
    MinVolume,
}

/// `[localization]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalizationConfig {
    /// DBSCAN radius.
    pub eps: EpsConfig,
    /// DBSCAN μ: points within ε (itself included) that make a core point.
    pub min_points: usize,
    /// Box fit.
    pub box_fit: BoxFitConfig,
    /// Find the support plane and fit objects resting on it with boxes standing on it.
    pub rest_on_support: bool,
    /// RANSAC inlier distance of the support plane, metres.
    pub support_distance_m: f64,
    /// Voxel leaf for the support-plane search, metres.
    pub support_voxel_m: f64,
    /// An object rests on the plane when its lowest kept point is at most this high above it, metres.
    pub support_contact_m: f64,
}

impl LocalizationConfig {
    /// Records every problem with its key under `key`.
    pub fn validate(&self, p: &mut Problems, key: &str) {
        match self.eps {
            EpsConfig::Fixed { eps_m } => p.positive(&format!("{key}.eps.eps_m"), eps_m),
            EpsConfig::Adaptive { min_m, pixels } => {
                p.positive(&format!("{key}.eps.min_m"), min_m);
                p.positive(&format!("{key}.eps.pixels"), pixels);
            }
        }
        p.check(self.min_points >= 1, &format!("{key}.min_points"), || {
            "must be at least 1".into()
        });
        p.positive(&format!("{key}.support_distance_m"), self.support_distance_m);
        p.positive(&format!("{key}.support_voxel_m"), self.support_voxel_m);
        p.positive(&format!("{key}.support_contact_m"), self.support_contact_m);
    }

    /// The geometry parameters for a camera with these intrinsics.
    pub fn params(&self, intrinsics: &Intrinsics) -> LocalizeParams {
        let eps = match self.eps {
            EpsConfig::Fixed { eps_m } => Eps::Fixed { eps_m: eps_m as f32 },
            EpsConfig::Adaptive { min_m, pixels } => {
                Eps::adaptive_pixels(min_m as f32, pixels as f32, intrinsics)
            }
        };
        LocalizeParams {
            dbscan: DbscanParams {
                eps,
                min_points: self.min_points,
            },
            box_fit: match self.box_fit {
                BoxFitConfig::Pca => BoxFit::Pca,
                BoxFitConfig::MinVolume => BoxFit::MinVolume,
            },
        }
    }
}

/// An oriented box as reported: centre, axes (columns of the rotation), full extents.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoxReport {
    /// Centre, metres.
    pub center_m: [f64; 3],
    /// The three unit box axes.
    pub axes: [[f64; 3]; 3],
    /// Full edge lengths along the axes, metres.
    pub extents_m: [f64; 3],
    /// The rotation as a rotation vector (radians), for UR-style tools.
    pub rotation_vector: [f64; 3],
}

impl BoxReport {
    fn new(center: Point3<f64>, rotation: &Rotation3<f64>, extents: Vector3<f64>) -> Self {
        let m = rotation.matrix();
        let axis = |i: usize| [m[(0, i)], m[(1, i)], m[(2, i)]];
        Self {
            center_m: center.into(),
            axes: [axis(0), axis(1), axis(2)],
            extents_m: extents.into(),
            // Through the quaternion: robust to the rounding of an f32 rotation.
            rotation_vector: UnitQuaternion::from_matrix(rotation.matrix())
                .scaled_axis()
                .into(),
        }
    }

    /// The box's 8 corners in the overlay's order (bit k of the index: + side of axis k).
    pub fn corners(&self) -> [Point3<f64>; 8] {
        std::array::from_fn(|i| {
            let mut p = Vector3::from(self.center_m);
            for k in 0..3 {
                let sign = if i & (1 << k) != 0 { 0.5 } else { -0.5 };
                p += Vector3::from(self.axes[k]) * (sign * self.extents_m[k]);
            }
            Point3::from(p)
        })
    }
}

/// The support plane found in a frame, camera frame: `normal · p + offset = 0`, the normal
/// pointing towards the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SupportPlane {
    /// Unit normal, camera frame, towards the camera.
    pub normal: [f64; 3],
    /// Offset, metres.
    pub offset_m: f64,
    /// Inliers among the voxel-filtered points.
    pub inliers: usize,
}

/// Everything localization says about one instance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InstanceReport {
    /// Index of the detection in the frame, from 1.
    pub id: u32,
    /// Class name.
    pub class_name: String,
    /// Class index.
    pub class_id: u32,
    /// Detector score.
    pub score: f32,
    /// Pixels in the mask.
    pub mask_pixels: usize,
    /// Mask pixels with depth.
    pub points_in_mask: usize,
    /// Points kept (largest DBSCAN cluster).
    pub kept: usize,
    /// Interfering points removed.
    pub removed: usize,
    /// `removed / points_in_mask`.
    pub removal_rate: f32,
    /// Whether the box stands on the support plane (else it is the free box of the points).
    pub on_support: bool,
    /// Box in the camera frame.
    pub obb_in_camera: Option<BoxReport>,
    /// Box in the robot base frame.
    pub obb_in_base: Option<BoxReport>,
    /// The planned grasp, when there is one.
    pub grasp: Option<Grasp>,
    /// Why there is no grasp.
    pub rejection: Option<Rejection>,
}

/// The localization of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameReport {
    /// The frame's sequence number.
    pub seq: u64,
    /// The frame's device time, seconds.
    pub device_time_s: f64,
    /// Where the frame came from, for recordings.
    pub source: Option<String>,
    /// The support plane, when searched for and found.
    pub support_plane: Option<SupportPlane>,
    /// One entry per detection, in detection order.
    pub instances: Vec<InstanceReport>,
}

/// Localizes detections: the geometry parameters, the hand-eye transform and grasp planning.
#[derive(Debug, Clone)]
pub struct Localizer {
    config: LocalizationConfig,
    base_from_camera: Isometry3<f64>,
    grasp: GraspConfig,
}

impl Localizer {
    /// A localizer from validated config sections.
    pub fn new(config: LocalizationConfig, base_from_camera: Isometry3<f64>, grasp: GraspConfig) -> Self {
        Self {
            config,
            base_from_camera,
            grasp,
        }
    }

    /// The camera's pose in the base frame.
    pub fn base_from_camera(&self) -> &Isometry3<f64> {
        &self.base_from_camera
    }

    /// Localizes every detection of `frame`. Errors only for a frame that cannot be deprojected
    /// (the caller skips and counts it); an instance that fails is reported with its reason.
    pub fn localize(&self, frame: &Frame, detections: &[Detection]) -> Result<FrameReport, GeometryError> {
        let cloud = OrganizedCloud::from_depth(&frame.depth, &frame.intrinsics)?;
        let params = self.config.params(&frame.intrinsics);
        let masks: Vec<_> = detections.iter().map(|d| &d.mask).collect();
        let results = localize_instances(&cloud, &masks, &params);
        let support = if self.config.rest_on_support {
            self.support_plane(&cloud, detections)?
        } else {
            None
        };
        let instances = detections
            .iter()
            .zip(results)
            .enumerate()
            .map(|(i, (d, r))| self.instance_report(&cloud, i as u32 + 1, d, r, support.as_ref()))
            .collect();
        Ok(FrameReport {
            seq: frame.seq,
            device_time_s: frame.device_time.as_secs_f64(),
            source: frame.source.as_ref().map(|p| p.display().to_string()),
            support_plane: support.map(|p| SupportPlane {
                normal: p.0.normal.cast::<f64>().into(),
                offset_m: f64::from(p.0.offset),
                inliers: p.1,
            }),
            instances,
        })
    }

    /// The dominant plane of the points outside every object mask, normal towards the camera.
    /// Masks that cover more than a quarter of the frame (a `dining table`, the floor) are
    /// surfaces, not objects, and stay in the search.
    fn support_plane(
        &self,
        cloud: &OrganizedCloud,
        detections: &[Detection],
    ) -> Result<Option<(Plane, usize)>, GeometryError> {
        let w = cloud.width();
        let frame_pixels = w as usize * cloud.height() as usize;
        // One pass over each object mask's pixels, then one flag lookup per frame pixel.
        let mut masked = vec![false; frame_pixels];
        for d in detections.iter().filter(|d| d.mask.count() * 4 <= frame_pixels) {
            for (x, y) in d.mask.pixels() {
                if let Some(flag) = masked.get_mut(y as usize * w as usize + x as usize) {
                    *flag = true;
                }
            }
        }
        let outside = cloud.select_where(|i, _| !masked[i]);
        let points = outside.points(cloud);
        let reduced = crate::geometry::voxel_down_sample(&points, self.config.support_voxel_m as f32)?;
        let params = RansacParams {
            distance_threshold_m: self.config.support_distance_m as f32,
            ..RansacParams::default()
        };
        Ok(crate::geometry::segment_plane(&reduced, &params)?.map(|fit| {
            let mut plane = fit.plane;
            // Towards the camera (the origin): the origin's signed distance is the offset.
            if plane.offset < 0.0 {
                plane.normal = -plane.normal;
                plane.offset = -plane.offset;
            }
            (plane, fit.inlier_count)
        }))
    }

    fn instance_report(
        &self,
        cloud: &OrganizedCloud,
        id: u32,
        d: &Detection,
        result: Result<InstanceLocalization, GeometryError>,
        support: Option<&(Plane, usize)>,
    ) -> InstanceReport {
        let mut report = InstanceReport {
            id,
            class_name: d.class_name.clone(),
            class_id: d.class_id,
            score: d.score,
            mask_pixels: d.mask.count(),
            points_in_mask: 0,
            kept: 0,
            removed: 0,
            removal_rate: 0.0,
            on_support: false,
            obb_in_camera: None,
            obb_in_base: None,
            grasp: None,
            rejection: None,
        };
        let loc = match result {
            Ok(loc) => loc,
            Err(e) => {
                report.rejection = Some(Rejection::Degenerate { what: e.to_string() });
                return report;
            }
        };
        report.points_in_mask = loc.points_in_mask;
        report.kept = loc.kept;
        report.removed = loc.removed;
        report.removal_rate = loc.removal_rate;
        let Some(obb) = loc.obb else {
            report.rejection = Some(Rejection::TooFewPoints {
                points: loc.kept,
                min_points: self.grasp.min_points,
            });
            return report;
        };
        let (obb, on_support) = self.choose_box(cloud, &loc, &obb, support);
        report.on_support = on_support;
        let center: Point3<f64> = obb.center.cast();
        let rotation: Rotation3<f64> = obb.rotation.cast();
        let extents: Vector3<f64> = obb.extents.cast();
        report.obb_in_camera = Some(BoxReport::new(center, &rotation, extents));
        let center_in_base = self.base_from_camera * center;
        let rotation_in_base = self.base_from_camera.rotation.to_rotation_matrix() * rotation;
        report.obb_in_base = Some(BoxReport::new(center_in_base, &rotation_in_base, extents));
        let in_base = BoxInBase {
            center: center_in_base,
            rotation: rotation_in_base,
            extents,
        };
        match plan_top_down_grasp(&in_base, loc.kept, &self.grasp) {
            Ok(g) => report.grasp = Some(g),
            Err(r) => report.rejection = Some(r),
        }
        report
    }

    /// The box to report: the one standing on the support plane when the kept points reach
    /// down to it, else the free box of the points. `on_support` says which.
    fn choose_box(
        &self,
        cloud: &OrganizedCloud,
        loc: &InstanceLocalization,
        free: &Obb,
        support: Option<&(Plane, usize)>,
    ) -> (Obb, bool) {
        let Some((plane, _)) = support else {
            return (*free, false);
        };
        let points: Vec<Point3<f32>> = loc
            .kept_pixels
            .iter()
            .map(|&i| cloud.points()[i as usize])
            .collect();
        let lowest = points
            .iter()
            .map(|p| plane.signed_distance(p))
            .fold(f32::INFINITY, f32::min);
        if !(lowest.is_finite() && f64::from(lowest) <= self.config.support_contact_m) {
            return (*free, false);
        }
        match box_on_plane(&points, plane) {
            Some(b) => (b, true),
            None => (*free, false),
        }
    }
}
