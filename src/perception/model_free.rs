//! A model-free segmenter: objects are what stands on the support plane, split where the
//! surface breaks.
//!
//! Per frame ([`ModelFreeSegmenter::segment`]):
//! 1. Deproject the depth image into an organized cloud ([`OrganizedCloud`]) and keep the points
//!    whose range lies in `min_depth_m..=max_depth_m`.
//! 2. Find the support plane: seeded RANSAC ([`segment_plane`]) on a voxel-down-sampled copy of
//!    every second pixel of every second row (`voxel_m`), inlier band `plane_distance_m`. The plane must hold at least
//!    `min_plane_fraction` of the voxels, else the frame has no support plane and is refused.
//!    With `support_normal_in_camera` set (the table's normal seen from the camera, known in a
//!    calibrated cell), only a plane facing that way within `support_normal_tol_rad` is taken:
//!    larger planes facing elsewhere (a tote's walls) are passed over.
//! 3. Object candidates are the pixels whose point lies on the camera's side of the plane, higher
//!    than `min_height_m` and no higher than `max_height_m`.
//! 4. Candidate pixels are joined to their 4 image neighbours unless the depth jumps by more than
//!    `depth_jump_ratio` times the nearer depth, or the surface normals on the two sides of the
//!    edge differ by more than `normal_break_rad` at a concave edge. The normals are taken
//!    `normal_step_px` pixels away on each side (central differences over candidates), so they
//!    are not blurred by the edge itself; convex edges (the rim between a box's top and its side)
//!    never break, concave ones (where one object meets another, or a wall) do. Where the two
//!    normals agree but the surfaces are offset along them by more than `depth_jump_ratio`
//!    times the depth (a step seen at a grazing angle, spread over a few pixels), the edge
//!    breaks too.
//! 5. Connected components of that graph; components under `min_points` pixels are fragments,
//!    which are given to the large component they touch without a depth jump (breadth first)
//!    and otherwise dropped. Two components are merged when they are the outside and the
//!    inside of one vessel seen over its rim ([`ModelFreeConfig::rim_merge_fraction`]).
//!    Components over `max_points` pixels, or whose axis-aligned 3D extent (diagonal, m) is
//!    outside `min_extent_m..=max_extent_m`, are dropped.
//!
//! Known limits: two boxes side by side with flush front faces show no break between those
//! faces and stay one object; a bowl whose inner floor lies within `min_height_m` of the table
//! can come out as two objects (its outer wall and its inner wall); flat objects lying on each
//! other (a tote) split only where their heights differ by more than the depth-jump threshold.
//!
//! Every object is class 0, `"object"`. Its score is the share of its outline (pixel edges to
//! pixels outside it, image border not counted) that is a clean separation: a depth jump,
//! missing depth, or a pixel that is not a candidate (the plane, too high, out of range). An
//! object standing free scores 1.0; one that touches another along a normal break only scores
//! lower in proportion to how much of its outline is shared.

use std::collections::VecDeque;

use nalgebra::{Point3, Vector3};
use pickcell_camera::Frame;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::mask_file::{LabelImage, bbox_of, masks_from_labels};
use super::{Detection, Detector, PerceptionError};
use crate::geometry::{OrganizedCloud, Plane, RansacParams, segment_plane, voxel_down_sample};

/// Class name of every model-free detection.
pub const OBJECT_CLASS: &str = "object";

/// Parameters of the model-free segmenter. Lengths in metres, angles in radians.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelFreeConfig {
    /// Nearest range used, m.
    pub min_depth_m: f32,
    /// Farthest range used, m.
    pub max_depth_m: f32,
    /// Voxel edge of the cloud RANSAC runs on, m.
    pub voxel_m: f32,
    /// RANSAC inlier band around the support plane, m.
    pub plane_distance_m: f32,
    /// Most RANSAC hypotheses.
    pub ransac_iterations: usize,
    /// Seed of RANSAC's sampling (same seed, same frame, same answer).
    pub ransac_seed: u64,
    /// Least share of the voxels the support plane must hold, `0..1`.
    pub min_plane_fraction: f32,
    /// When set, the support plane's normal (camera frame, any length, either sign) must lie
    /// within `support_normal_tol_rad` of this; larger planes facing elsewhere (the walls of a
    /// tote) are passed over. In a cell this is the table's normal seen from the camera, from
    /// the hand-eye calibration. `None`: the largest plane is the support.
    pub support_normal_in_camera: Option<[f32; 3]>,
    /// Angle tolerance for `support_normal_in_camera`, rad.
    pub support_normal_tol_rad: f32,
    /// A point is an object candidate when it is at least this far above the plane, m.
    pub min_height_m: f32,
    /// ... and no more than this far above it, m.
    pub max_height_m: f32,
    /// Neighbours are joined while their depth differs by at most this times the nearer depth.
    pub depth_jump_ratio: f32,
    /// Neighbours are split at a concave edge whose normals differ by more than this, rad.
    pub normal_break_rad: f32,
    /// Pixel step of the central differences that give normals (and of their offset from an
    /// edge when comparing across it).
    pub normal_step_px: u32,
    /// Two components are merged as the outside and the inside of one vessel seen over its rim
    /// (a mug, a bowl) when at least this share of one's outline runs along the other (within
    /// a few pixels: the rim itself often has no depth), one lies behind the other along
    /// nearly all of that stretch, and both reach the same height above the plane (the rim),
    /// within `rim_height_tol_m`. `0..=1`; 1 turns merging off in practice.
    pub rim_merge_fraction: f32,
    /// Height tolerance of the rim merge, m: boxes of different heights, one seen behind the
    /// other, differ by more than this at their tops and stay apart.
    pub rim_height_tol_m: f32,
    /// Least pixel count of an object; smaller pieces are fragments.
    pub min_points: usize,
    /// Largest pixel count of an object.
    pub max_points: usize,
    /// Least diagonal of an object's axis-aligned 3D box, m.
    pub min_extent_m: f32,
    /// Largest diagonal of an object's axis-aligned 3D box, m.
    pub max_extent_m: f32,
}

impl Default for ModelFreeConfig {
    fn default() -> Self {
        Self {
            min_depth_m: 0.1,
            max_depth_m: 3.0,
            voxel_m: 0.01,
            plane_distance_m: 0.01,
            ransac_iterations: 500,
            ransac_seed: 0,
            min_plane_fraction: 0.1,
            support_normal_in_camera: None,
            support_normal_tol_rad: 0.5,
            min_height_m: 0.012,
            max_height_m: 0.6,
            depth_jump_ratio: 0.02,
            normal_break_rad: 0.6,
            normal_step_px: 3,
            rim_merge_fraction: 0.1,
            rim_height_tol_m: 0.015,
            min_points: 300,
            max_points: 150_000,
            min_extent_m: 0.02,
            max_extent_m: 0.6,
        }
    }
}

impl ModelFreeConfig {
    /// Every problem with the values, each naming its key; empty when the config is usable.
    pub fn problems(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut positive = |key: &str, v: f32| {
            if !(v.is_finite() && v > 0.0) {
                out.push(format!("{key} = {v}: must be finite and positive"));
            }
        };
        positive("min_depth_m", self.min_depth_m);
        positive("max_depth_m", self.max_depth_m);
        positive("voxel_m", self.voxel_m);
        positive("plane_distance_m", self.plane_distance_m);
        positive("min_height_m", self.min_height_m);
        positive("max_height_m", self.max_height_m);
        positive("depth_jump_ratio", self.depth_jump_ratio);
        positive("normal_break_rad", self.normal_break_rad);
        positive("support_normal_tol_rad", self.support_normal_tol_rad);
        positive("max_extent_m", self.max_extent_m);
        if let Some(n) = self.support_normal_in_camera {
            let len = Vector3::from(n).norm();
            if !(len.is_finite() && len > 0.0) {
                out.push(format!(
                    "support_normal_in_camera = {n:?}: must be a finite, non-zero vector"
                ));
            }
        }
        if !(self.min_extent_m.is_finite() && self.min_extent_m >= 0.0) {
            out.push(format!(
                "min_extent_m = {}: must be finite and >= 0",
                self.min_extent_m
            ));
        }
        if self.min_depth_m >= self.max_depth_m {
            out.push(format!(
                "min_depth_m = {} must be below max_depth_m = {}",
                self.min_depth_m, self.max_depth_m
            ));
        }
        if self.min_height_m >= self.max_height_m {
            out.push(format!(
                "min_height_m = {} must be below max_height_m = {}",
                self.min_height_m, self.max_height_m
            ));
        }
        if self.min_extent_m > self.max_extent_m {
            out.push(format!(
                "min_extent_m = {} must not exceed max_extent_m = {}",
                self.min_extent_m, self.max_extent_m
            ));
        }
        if self.normal_break_rad > std::f32::consts::PI {
            out.push(format!(
                "normal_break_rad = {}: must be at most pi",
                self.normal_break_rad
            ));
        }
        if !(self.min_plane_fraction.is_finite() && (0.0..1.0).contains(&self.min_plane_fraction)) {
            out.push(format!(
                "min_plane_fraction = {}: must be in 0..1",
                self.min_plane_fraction
            ));
        }
        if !(self.rim_merge_fraction.is_finite() && (0.0..=1.0).contains(&self.rim_merge_fraction)) {
            out.push(format!(
                "rim_merge_fraction = {}: must be in 0..=1",
                self.rim_merge_fraction
            ));
        }
        if !(self.rim_height_tol_m.is_finite() && self.rim_height_tol_m >= 0.0) {
            out.push(format!(
                "rim_height_tol_m = {}: must be finite and >= 0",
                self.rim_height_tol_m
            ));
        }
        if self.ransac_iterations == 0 {
            out.push("ransac_iterations = 0: must be at least 1".to_owned());
        }
        if self.normal_step_px == 0 || self.normal_step_px > 32 {
            out.push(format!(
                "normal_step_px = {}: must be in 1..=32",
                self.normal_step_px
            ));
        }
        if self.min_points == 0 {
            out.push("min_points = 0: must be at least 1".to_owned());
        }
        if self.min_points > self.max_points {
            out.push(format!(
                "min_points = {} must not exceed max_points = {}",
                self.min_points, self.max_points
            ));
        }
        out
    }

    /// `Ok` when [`Self::problems`] is empty, else a start-up error listing every problem.
    ///
    /// # Errors
    /// [`PerceptionError::Startup`] naming each bad key.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        let problems = self.problems();
        if problems.is_empty() {
            Ok(())
        } else {
            Err(PerceptionError::Startup(format!(
                "model_free: {}",
                problems.join("; ")
            )))
        }
    }
}

/// The result of one frame: the objects, and the support plane they stand on.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// The objects, largest first.
    pub detections: Vec<Detection>,
    /// The support plane in the camera frame; its normal points to the camera's side.
    pub plane: Plane,
    /// Share of the down-sampled cloud within `plane_distance_m` of the plane.
    pub plane_fraction: f32,
    /// Pixels that were object candidates (above the plane, within the height band).
    pub candidate_pixels: usize,
}

/// The model-free segmenter (see the module documentation for the method).
///
/// ```
/// use pickcell::perception::model_free::{ModelFreeConfig, ModelFreeSegmenter};
/// let segmenter = ModelFreeSegmenter::new(ModelFreeConfig::default()).unwrap();
/// assert_eq!(segmenter.config().min_points, 300);
/// ```
#[derive(Debug, Clone)]
pub struct ModelFreeSegmenter {
    config: ModelFreeConfig,
}

/// Why an edge between two neighbouring pixels is not joined.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Edge {
    /// Joined.
    Joined,
    /// A clean separation: depth jump, or a pixel that is not a candidate.
    Clean,
    /// A concave normal break (depth continuous).
    Normal,
}

const NONE: u32 = u32::MAX;

/// Most planes tried when looking for one that faces `support_normal_in_camera`.
const MAX_SUPPORT_ROUNDS: usize = 4;

/// The support plane is fitted to every this-many-th pixel of every this-many-th row.
const PLANE_SAMPLE_STRIDE: usize = 2;

/// How far (pixels) a component's outline looks for the neighbour that may enclose it.
const RIM_GAP_PX: isize = 6;

impl ModelFreeSegmenter {
    /// A segmenter with a validated config.
    ///
    /// # Errors
    /// [`PerceptionError::Startup`] listing every bad key of `config`.
    pub fn new(config: ModelFreeConfig) -> Result<Self, PerceptionError> {
        config.validate()?;
        Ok(Self { config })
    }

    /// The config in use.
    pub fn config(&self) -> &ModelFreeConfig {
        &self.config
    }

    /// Segments one frame.
    ///
    /// # Errors
    /// [`PerceptionError::BadFrame`] when the frame is inconsistent, has too few points with
    /// depth in range, or no support plane holds `min_plane_fraction` of the cloud. A plane with
    /// nothing on it is not an error: it gives an empty list.
    pub fn segment(&self, frame: &Frame) -> Result<Segmentation, PerceptionError> {
        let c = &self.config;
        let bad = |what: String| PerceptionError::BadFrame { seq: frame.seq, what };
        frame.validate().map_err(bad)?;
        let cloud = OrganizedCloud::from_depth(&frame.depth, &frame.intrinsics)
            .map_err(|e| bad(format!("cannot deproject: {e}")))?;
        let (w, h) = (cloud.width() as usize, cloud.height() as usize);
        let pts = cloud.points();
        let in_range = |p: &Point3<f32>| p.z >= c.min_depth_m && p.z <= c.max_depth_m;
        // The plane is found on every PLANE_SAMPLE_STRIDE-th pixel of every such row: the voxel
        // filter thins the cloud to one point per voxel anyway.
        let valid: Vec<Point3<f32>> = pts
            .chunks(w)
            .step_by(PLANE_SAMPLE_STRIDE)
            .flat_map(|row| row.iter().step_by(PLANE_SAMPLE_STRIDE))
            .filter(|p| in_range(p))
            .copied()
            .collect();
        if valid.len() < 3 {
            return Err(bad(format!(
                "{} of the pixels sampled for the plane have depth in {}..={} m; nothing to segment",
                valid.len(),
                c.min_depth_m,
                c.max_depth_m
            )));
        }
        let voxels = voxel_down_sample(&valid, c.voxel_m).map_err(|e| bad(e.to_string()))?;
        let params = RansacParams {
            distance_threshold_m: c.plane_distance_m,
            iterations: c.ransac_iterations,
            confidence: 0.999_99,
            seed: c.ransac_seed,
        };
        let (plane, plane_fraction) = self.support_plane(&voxels, &params).map_err(bad)?;

        // 3. Candidates.
        let candidate: Vec<bool> = pts
            .iter()
            .map(|p| {
                if !in_range(p) {
                    return false;
                }
                let height = plane.signed_distance(p);
                height >= c.min_height_m && height <= c.max_height_m
            })
            .collect();
        let candidate_pixels = candidate.iter().filter(|x| **x).count();

        // 4. Normals and edges.
        let normals = candidate_normals(pts, &candidate, w, h, c);
        let (right, down) = classify_edges(pts, &candidate, &normals, w, h, c);

        // 5. Components, fragments, filters.
        let mut labels = components(&candidate, &right, &down, w, h);
        let sizes = label_sizes(&labels);
        absorb_fragments(&mut labels, &sizes, &right, &down, w, h, c.min_points);
        merge_rims(&mut labels, pts, &plane, w, h, c);
        let sizes = label_sizes(&labels);
        let mut extents =
            vec![(Vector3::repeat(f32::INFINITY), Vector3::repeat(f32::NEG_INFINITY)); sizes.len()];
        for (i, &l) in labels.iter().enumerate() {
            if l != NONE {
                let e = &mut extents[l as usize];
                e.0 = e.0.inf(&pts[i].coords);
                e.1 = e.1.sup(&pts[i].coords);
            }
        }
        let mut kept: Vec<u32> = (0..sizes.len() as u32)
            .filter(|&l| {
                let n = sizes[l as usize];
                let (lo, hi) = extents[l as usize];
                let diagonal = (hi - lo).norm();
                n >= c.min_points
                    && n <= c.max_points
                    && diagonal >= c.min_extent_m
                    && diagonal <= c.max_extent_m
            })
            .collect();
        kept.sort_by_key(|&l| std::cmp::Reverse(sizes[l as usize]));
        kept.truncate(usize::from(u16::MAX));
        let mut new_label = vec![0u16; sizes.len()];
        for (k, &l) in kept.iter().enumerate() {
            new_label[l as usize] = (k + 1) as u16;
        }
        let image = LabelImage {
            width: w as u32,
            height: h as u32,
            labels: labels
                .iter()
                .map(|&l| if l == NONE { 0 } else { new_label[l as usize] })
                .collect(),
        };
        let scores = outline_scores(&image, &right, &down, kept.len());
        let detections = masks_from_labels(&image)
            .into_iter()
            .map(|(label, mask)| Detection {
                class_id: 0,
                class_name: OBJECT_CLASS.to_owned(),
                score: scores[usize::from(label)],
                bbox: bbox_of(&mask),
                mask,
            })
            .collect();
        Ok(Segmentation {
            detections,
            plane,
            plane_fraction,
            candidate_pixels,
        })
    }
}

impl ModelFreeSegmenter {
    /// The support plane among `voxels` and the share of them it holds: the largest plane, or
    /// with `support_normal_in_camera` set, the largest one facing that way (planes facing
    /// elsewhere are taken out with their inliers and the search goes on, at most
    /// [`MAX_SUPPORT_ROUNDS`] times). Errors say why there is none.
    fn support_plane(&self, voxels: &[Point3<f32>], params: &RansacParams) -> Result<(Plane, f32), String> {
        let c = &self.config;
        let least = (c.min_plane_fraction * voxels.len() as f32).ceil() as usize;
        let mut rest = voxels.to_vec();
        let mut refused = 0;
        for _ in 0..MAX_SUPPORT_ROUNDS {
            let Some(fit) = segment_plane(&rest, params).map_err(|e| e.to_string())? else {
                break;
            };
            if fit.inlier_count < least {
                return Err(format!(
                    "no support plane: the best plane{} holds {:.1} % of the cloud, min_plane_fraction is {:.1} %",
                    if refused > 0 {
                        " facing support_normal_in_camera"
                    } else {
                        ""
                    },
                    fit.inlier_count as f32 / voxels.len() as f32 * 100.0,
                    c.min_plane_fraction * 100.0
                ));
            }
            let facing = match c.support_normal_in_camera {
                None => true,
                Some(e) => {
                    let e = Vector3::from(e);
                    let cos = (fit.plane.normal.dot(&e) / e.norm()).abs();
                    cos >= c.support_normal_tol_rad.cos()
                }
            };
            if facing {
                return Ok((fit.plane, fit.inlier_count as f32 / voxels.len() as f32));
            }
            refused += 1;
            rest = rest
                .iter()
                .zip(&fit.inliers)
                .filter(|(_, inlier)| !**inlier)
                .map(|(p, _)| *p)
                .collect();
        }
        Err(format!(
            "no support plane in {} voxels ({refused} planes refused as not facing support_normal_in_camera)",
            voxels.len()
        ))
    }
}

impl Detector for ModelFreeSegmenter {
    fn name(&self) -> &str {
        "model_free"
    }

    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        self.segment(frame).map(|s| s.detections)
    }
}

/// Whether two depths are continuous: `|za - zb| <= ratio * min(za, zb) * steps`.
fn continuous(za: f32, zb: f32, ratio: f32, steps: f32) -> bool {
    (za - zb).abs() <= ratio * za.min(zb) * steps
}

/// Unit normals (facing the camera) of candidate pixels from central differences over
/// candidate neighbours `normal_step_px` away, falling back to one-sided differences; NaN where
/// no difference is available along one of the two image axes.
fn candidate_normals(
    pts: &[Point3<f32>],
    candidate: &[bool],
    w: usize,
    h: usize,
    c: &ModelFreeConfig,
) -> Vec<Vector3<f32>> {
    let s = c.normal_step_px as usize;
    let nan = Vector3::repeat(f32::NAN);
    let mut normals = vec![nan; w * h];
    let ratio = c.depth_jump_ratio;
    // A neighbour is usable when it is a candidate whose depth is continuous with the centre.
    let usable = |i: usize, j: usize| candidate[j] && continuous(pts[i].z, pts[j].z, ratio, s as f32);
    let tangent = |i: usize, back: Option<usize>, ahead: Option<usize>| -> Option<Vector3<f32>> {
        let back = back.filter(|&j| usable(i, j));
        let ahead = ahead.filter(|&j| usable(i, j));
        match (back, ahead) {
            (Some(b), Some(a)) => Some(pts[a] - pts[b]),
            (None, Some(a)) => Some(pts[a] - pts[i]),
            (Some(b), None) => Some(pts[i] - pts[b]),
            (None, None) => None,
        }
    };
    normals.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        for (u, out) in row.iter_mut().enumerate() {
            let i = v * w + u;
            if !candidate[i] {
                continue;
            }
            let tx = tangent(i, (u >= s).then(|| i - s), (u + s < w).then(|| i + s));
            let ty = tangent(i, (v >= s).then(|| i - s * w), (v + s < h).then(|| i + s * w));
            if let (Some(tx), Some(ty)) = (tx, ty) {
                let n = tx.cross(&ty);
                let len = n.norm();
                if len > 0.0 && len.is_finite() {
                    let n = n / len;
                    *out = if n.dot(&pts[i].coords) > 0.0 { -n } else { n };
                }
            }
        }
    });
    normals
}

/// Classifies the edge from each pixel to its right (`right[i]`) and lower (`down[i]`)
/// neighbour. Edges off the image are [`Edge::Clean`].
fn classify_edges(
    pts: &[Point3<f32>],
    candidate: &[bool],
    normals: &[Vector3<f32>],
    w: usize,
    h: usize,
    c: &ModelFreeConfig,
) -> (Vec<Edge>, Vec<Edge>) {
    let s = c.normal_step_px as usize;
    let cos_break = c.normal_break_rad.cos();
    let ratio = c.depth_jump_ratio;
    // A probe is usable for pixel `i` when it is a candidate with a normal and its depth is
    // continuous with `i`'s over the step.
    let usable = |p: usize, i: usize| {
        candidate[p] && !normals[p].x.is_nan() && continuous(pts[p].z, pts[i].z, ratio, s as f32)
    };
    // The edge i–j (j the right or lower neighbour of i); `probe_a` is s pixels before i and
    // `probe_b` s pixels beyond j on the same axis, when inside the image. Where those probes
    // are unusable the normals of i and j themselves are compared.
    let edge = |i: usize, j: usize, probe_a: Option<usize>, probe_b: Option<usize>| -> Edge {
        if !(candidate[i] && candidate[j] && continuous(pts[i].z, pts[j].z, ratio, 1.0)) {
            return Edge::Clean;
        }
        let (a, b) = match (probe_a, probe_b) {
            (Some(a), Some(b)) if usable(a, i) && usable(b, j) => (a, b),
            _ if !normals[i].x.is_nan() && !normals[j].x.is_nan() => (i, j),
            _ => return Edge::Joined,
        };
        let (na, nb) = (normals[a], normals[b]);
        let d = pts[b] - pts[a];
        if na.dot(&nb) < cos_break {
            // A crease: split where it is concave (objects meet), keep convex rims.
            let concave = (na - nb).dot(&-d) < 0.0;
            return if concave { Edge::Normal } else { Edge::Joined };
        }
        // Parallel surfaces: split where one is offset from the other's tangent plane (a step
        // seen at a grazing angle, spread over a few pixels without a single large jump).
        let offset = d.dot(&na).abs().max(d.dot(&nb).abs());
        if offset > ratio * pts[a].z.min(pts[b].z) {
            Edge::Normal
        } else {
            Edge::Joined
        }
    };
    let mut right = vec![Edge::Clean; w * h];
    let mut down = vec![Edge::Clean; w * h];
    right
        .par_chunks_mut(w)
        .zip(down.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, (right_row, down_row))| {
            for u in 0..w {
                let i = v * w + u;
                if !candidate[i] {
                    continue;
                }
                if u + 1 < w {
                    let a = (u >= s).then(|| i - s);
                    let b = (u + 1 + s < w).then(|| i + 1 + s);
                    right_row[u] = edge(i, i + 1, a, b);
                }
                if v + 1 < h {
                    let a = (v >= s).then(|| i - s * w);
                    let b = (v + 1 + s < h).then(|| i + (1 + s) * w);
                    down_row[u] = edge(i, i + w, a, b);
                }
            }
        });
    (right, down)
}

/// The 4-neighbours of pixel `i` with the edge to each.
fn neighbours(i: usize, w: usize, h: usize, right: &[Edge], down: &[Edge]) -> [(Option<usize>, Edge); 4] {
    let (u, v) = (i % w, i / w);
    [
        ((u + 1 < w).then(|| i + 1), right[i]),
        (
            (u > 0).then(|| i - 1),
            if u > 0 { right[i - 1] } else { Edge::Clean },
        ),
        ((v + 1 < h).then(|| i + w), down[i]),
        (
            (v > 0).then(|| i - w),
            if v > 0 { down[i - w] } else { Edge::Clean },
        ),
    ]
}

/// Connected components over [`Edge::Joined`] edges; `NONE` for non-candidates.
fn components(candidate: &[bool], right: &[Edge], down: &[Edge], w: usize, h: usize) -> Vec<u32> {
    let mut labels = vec![NONE; w * h];
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !candidate[start] || labels[start] != NONE {
            continue;
        }
        labels[start] = next;
        stack.push(start);
        while let Some(i) = stack.pop() {
            for (j, e) in neighbours(i, w, h, right, down) {
                if let Some(j) = j
                    && e == Edge::Joined
                    && labels[j] == NONE
                {
                    labels[j] = next;
                    stack.push(j);
                }
            }
        }
        next += 1;
    }
    labels
}

fn label_sizes(labels: &[u32]) -> Vec<usize> {
    let top = labels
        .iter()
        .filter(|&&l| l != NONE)
        .max()
        .map_or(0, |&l| l as usize + 1);
    let mut sizes = vec![0usize; top];
    for &l in labels.iter().filter(|&&l| l != NONE) {
        sizes[l as usize] += 1;
    }
    sizes
}

/// Gives pixels of components under `min_points` to the large component they reach without a
/// depth jump (breadth first from all large components at once); the rest stay as they are
/// and are dropped later by size.
fn absorb_fragments(
    labels: &mut [u32],
    sizes: &[usize],
    right: &[Edge],
    down: &[Edge],
    w: usize,
    h: usize,
    min_points: usize,
) {
    let is_fragment = |l: u32| l != NONE && sizes[l as usize] < min_points;
    let mut queue: VecDeque<usize> = (0..labels.len())
        .filter(|&i| labels[i] != NONE && !is_fragment(labels[i]))
        .filter(|&i| {
            neighbours(i, w, h, right, down)
                .iter()
                .any(|(j, e)| j.is_some_and(|j| *e == Edge::Normal && is_fragment(labels[j])))
        })
        .collect();
    // A relabelled pixel no longer has a fragment's label, so it is never taken twice.
    while let Some(i) = queue.pop_front() {
        for (j, e) in neighbours(i, w, h, right, down) {
            if let Some(j) = j
                && e != Edge::Clean
                && is_fragment(labels[j])
            {
                labels[j] = labels[i];
                queue.push_back(j);
            }
        }
    }
}

/// Merges the outside and the inside of a vessel seen over its rim (see
/// [`ModelFreeConfig::rim_merge_fraction`]). One round over the components as they are, merges
/// joined with a union-find.
fn merge_rims(
    labels: &mut [u32],
    pts: &[Point3<f32>],
    plane: &Plane,
    w: usize,
    h: usize,
    c: &ModelFreeConfig,
) {
    let sizes = label_sizes(labels);
    let n = sizes.len();
    if n < 2 {
        return;
    }
    // Per component: outline steps (a pixel and a direction whose neighbour is not in it,
    // image border excluded) and its top (95th percentile height above the plane). Per ordered
    // pair (a, b): the steps of a's outline that reach b within `RIM_GAP_PX` pixels, and how
    // many of those have a's pixel behind b's.
    let mut outline = vec![0usize; n];
    let mut heights: Vec<Vec<f32>> = vec![Vec::new(); n];
    let mut shared: std::collections::HashMap<(u32, u32), (usize, usize)> = Default::default();
    // Fragments are left out (they are dropped later) and looked through like missing depth.
    let big = |l: u32| l != NONE && sizes[l as usize] >= c.min_points;
    if (0..n as u32).filter(|&l| big(l)).count() < 2 {
        return;
    }
    for i in 0..w * h {
        let a = labels[i];
        if !big(a) {
            continue;
        }
        heights[a as usize].push(plane.signed_distance(&pts[i]));
        let (u, v) = ((i % w) as isize, (i / w) as isize);
        for (du, dv) in [(1isize, 0isize), (-1, 0), (0, 1), (0, -1)] {
            let at = |k: isize| -> Option<usize> {
                let (x, y) = (u + du * k, v + dv * k);
                (x >= 0 && y >= 0 && x < w as isize && y < h as isize).then(|| y as usize * w + x as usize)
            };
            match at(1) {
                Some(j) if labels[j] != a => {}
                _ => continue,
            }
            outline[a as usize] += 1;
            let hit = (1..=RIM_GAP_PX).map_while(at).find(|&j| big(labels[j]));
            if let Some(j) = hit
                && labels[j] != a
            {
                let e = shared.entry((a, labels[j])).or_default();
                e.0 += 1;
                e.1 += usize::from(pts[i].z > pts[j].z);
            }
        }
    }
    let top: Vec<f32> = heights
        .iter_mut()
        .map(|hs| {
            if hs.is_empty() {
                return f32::NEG_INFINITY;
            }
            let k = (hs.len() - 1) * 95 / 100;
            *hs.select_nth_unstable_by(k, f32::total_cmp).1
        })
        .collect();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn root(parent: &mut [u32], mut l: u32) -> u32 {
        while parent[l as usize] != l {
            parent[l as usize] = parent[parent[l as usize] as usize];
            l = parent[l as usize];
        }
        l
    }
    for (&(a, b), &(count_ab, behind_ab)) in &shared {
        if a > b {
            continue;
        }
        let (count_ba, behind_ba) = shared.get(&(b, a)).copied().unwrap_or((0, 0));
        let share = |count: usize, of: u32| count as f32 / outline[of as usize].max(1) as f32;
        if share(count_ab, a).max(share(count_ba, b)) < c.rim_merge_fraction {
            continue;
        }
        let total = count_ab + count_ba;
        let a_behind = behind_ab + (count_ba - behind_ba);
        let (back, front) = if 10 * a_behind >= 9 * total {
            (a, b)
        } else if 10 * a_behind <= total {
            (b, a)
        } else {
            continue;
        };
        if (top[back as usize] - top[front as usize]).abs() <= c.rim_height_tol_m {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent[ra.max(rb) as usize] = ra.min(rb);
        }
    }
    let roots: Vec<u32> = (0..n as u32).map(|l| root(&mut parent, l)).collect();
    for l in labels.iter_mut().filter(|l| **l != NONE) {
        *l = roots[*l as usize];
    }
}

/// Per final label (index = label, 0 unused): share of the outline that is a clean separation.
fn outline_scores(image: &LabelImage, right: &[Edge], down: &[Edge], count: usize) -> Vec<f32> {
    let (w, h) = (image.width as usize, image.height as usize);
    let mut clean = vec![0usize; count + 1];
    let mut total = vec![0usize; count + 1];
    for (i, &l) in image.labels.iter().enumerate() {
        if l == 0 {
            continue;
        }
        for (j, e) in neighbours(i, w, h, right, down) {
            let Some(j) = j else { continue };
            if image.labels[j] == l {
                continue;
            }
            total[usize::from(l)] += 1;
            if e == Edge::Clean {
                clean[usize::from(l)] += 1;
            }
        }
    }
    clean
        .iter()
        .zip(&total)
        .map(|(&c, &t)| if t == 0 { 1.0 } else { c as f32 / t as f32 })
        .collect()
}
