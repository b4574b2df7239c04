//! Plane segmentation: seeded RANSAC on point triples, then a least-squares refit on the inliers.
//!
//! A [`Plane`] is `normal · p + offset = 0` with a unit normal, oriented so that `offset >= 0`:
//! the normal points to the side of the plane where the camera origin lies, so one plane has one
//! representation and a still scene gives the same sign every frame.
//!
//! RANSAC runs its iterations in batches of [`BATCH`] in parallel (rayon); iteration `k` draws its
//! triple from its own generator seeded by `(seed, k)`, and the best hypothesis is the one with
//! the most inliers, ties going to the lowest `k`. The result therefore depends on the seed and
//! the input only, never on the thread count. After each batch the number of iterations still
//! needed is recomputed from the best inlier ratio so far (`log(1 - p) / log(1 - r^3)` with
//! `p = `[`RansacParams::confidence`]), capped by [`RansacParams::iterations`].

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::GeometryError;

/// RANSAC iterations evaluated together between two checks of the stopping rule.
pub const BATCH: usize = 64;

/// A plane `normal · p + offset = 0`, unit normal, `offset >= 0` (normal towards the origin side).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f32>,
    /// Offset: signed distance of the origin from the plane (>= 0).
    pub offset: f32,
}

impl Plane {
    /// Signed distance of `p` from the plane, metres; positive on the origin's side.
    pub fn signed_distance(&self, p: &Point3<f32>) -> f32 {
        self.normal.dot(&p.coords) + self.offset
    }

    /// The plane through `p` with normal `n` (any length), oriented so that `offset >= 0`.
    /// `None` when `n` is zero or not finite.
    pub fn from_point_normal(p: &Point3<f32>, n: &Vector3<f32>) -> Option<Self> {
        let len = n.norm();
        if !len.is_finite() || len <= f32::MIN_POSITIVE {
            return None;
        }
        let mut normal = n / len;
        let mut offset = -normal.dot(&p.coords);
        if offset < 0.0 {
            normal = -normal;
            offset = -offset;
        }
        Some(Self { normal, offset })
    }

    /// Least-squares plane of `points` (smallest eigenvector of their covariance through the
    /// centroid). `None` for fewer than 3 points or when they are collinear or not finite.
    pub fn fit(points: impl Iterator<Item = Point3<f32>> + Clone) -> Option<Self> {
        let (mut sum, mut n) = (Vector3::<f64>::zeros(), 0usize);
        for p in points.clone() {
            sum += p.coords.cast::<f64>();
            n += 1;
        }
        if n < 3 {
            return None;
        }
        let c = sum / n as f64;
        let mut cov = Matrix3::<f64>::zeros();
        for p in points {
            let d = p.coords.cast::<f64>() - c;
            cov += d * d.transpose();
        }
        let eig = SymmetricEigen::new(cov);
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        // Collinear (or coincident) points: the two smallest spreads are both ~0.
        if eig.eigenvalues[order[1]] <= 1e-12 * eig.eigenvalues[order[2]].max(f64::MIN_POSITIVE) {
            return None;
        }
        let normal = eig.eigenvectors.column(order[0]).into_owned().cast::<f32>();
        Self::from_point_normal(&Point3::from(c.cast::<f32>()), &normal)
    }
}

/// Parameters of [`segment_plane`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// A point is an inlier when `|distance| <= distance_threshold_m`, metres.
    pub distance_threshold_m: f32,
    /// Most hypotheses to try.
    pub iterations: usize,
    /// Stop early once a hypothesis this good has been seen that the chance of never drawing an
    /// all-inlier triple in the iterations run is below `1 - confidence`. `1.0` never stops early.
    pub confidence: f64,
    /// Seed of the sampling.
    pub seed: u64,
}

impl Default for RansacParams {
    /// 1 cm threshold, 1000 iterations, confidence 0.999999, seed 0.
    fn default() -> Self {
        Self {
            distance_threshold_m: 0.01,
            iterations: 1000,
            confidence: 0.999_999,
            seed: 0,
        }
    }
}

/// The result of [`segment_plane`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    /// The refit plane.
    pub plane: Plane,
    /// One flag per input point: within the threshold of the refit plane.
    pub inliers: Vec<bool>,
    /// Number of `true` flags in `inliers`.
    pub inlier_count: usize,
    /// RANSAC iterations actually run.
    pub iterations_run: usize,
}

/// A small, fast, seedable generator (SplitMix64); enough for drawing sample indices.
#[derive(Debug, Clone)]
pub(crate) struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator for stream `stream` of seed `seed`.
    pub(crate) fn new(seed: u64, stream: u64) -> Self {
        let mut g = Self(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        g.next_u64();
        g
    }

    /// The next 64 random bits.
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A number in `0..n` (`n > 0`), by multiply-shift (bias below 2^-32 for our sizes).
    pub(crate) fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }
}

fn count_inliers(points: &[Point3<f32>], plane: &Plane, threshold: f32) -> usize {
    points
        .iter()
        .filter(|p| plane.signed_distance(p).abs() <= threshold)
        .count()
}

/// Finds the dominant plane of `points` (any frame, metres) by RANSAC, then refits it by least
/// squares on its inliers and flags the points within the threshold of the refit plane.
///
/// Returns `Ok(None)` when there are fewer than 3 points or no non-degenerate triple was drawn.
/// Non-finite points never count as inliers. Errors on a non-positive threshold or a confidence
/// outside `0..=1`.
///
/// ```
/// use pickcell::geometry::{Point3, RansacParams, segment_plane};
/// let mut pts: Vec<Point3<f32>> = (0..100)
///     .map(|i| Point3::new((i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01, 1.0))
///     .collect();
/// pts.push(Point3::new(0.0, 0.0, 0.5));
/// let fit = segment_plane(&pts, &RansacParams::default()).unwrap().unwrap();
/// assert_eq!(fit.inlier_count, 100);
/// assert!((fit.plane.normal.z + 1.0).abs() < 1e-5 && (fit.plane.offset - 1.0).abs() < 1e-5);
/// ```
pub fn segment_plane(
    points: &[Point3<f32>],
    params: &RansacParams,
) -> Result<Option<PlaneFit>, GeometryError> {
    super::positive("distance_threshold_m", f64::from(params.distance_threshold_m))?;
    if !(0.0..=1.0).contains(&params.confidence) {
        return Err(GeometryError::BadParameter {
            name: "confidence",
            value: params.confidence,
            why: "must be in 0..=1",
        });
    }
    let n = points.len();
    if n < 3 {
        return Ok(None);
    }
    let t = params.distance_threshold_m;
    let mut best: Option<(usize, Plane)> = None;
    let mut needed = params.iterations;
    let mut done = 0;
    while done < needed {
        let batch_end = (done + BATCH).min(needed);
        let found = (done..batch_end)
            .into_par_iter()
            .filter_map(|k| {
                let mut rng = SplitMix64::new(params.seed, k as u64);
                let a = points[rng.below(n)];
                let b = points[rng.below(n)];
                let c = points[rng.below(n)];
                let plane = Plane::from_point_normal(&a, &(b - a).cross(&(c - a)))?;
                Some((count_inliers(points, &plane, t), k, plane))
            })
            .max_by(|x, y| x.0.cmp(&y.0).then(y.1.cmp(&x.1)));
        if let Some((count, _, plane)) = found
            && best.is_none_or(|(c, _)| count > c)
        {
            best = Some((count, plane));
        }
        done = batch_end;
        if let Some((count, _)) = best
            && params.confidence < 1.0
        {
            let ratio = count as f64 / n as f64;
            let p_good = ratio.powi(3);
            let required = if p_good >= 1.0 {
                0.0
            } else {
                (1.0 - params.confidence).ln() / (1.0 - p_good).ln()
            };
            if required.is_finite() {
                needed = needed.min(required.ceil().max(0.0) as usize);
            }
        }
    }
    let Some((_, hypothesis)) = best else {
        return Ok(None);
    };
    let inliers_of = |plane: &Plane| -> Vec<bool> {
        points
            .par_iter()
            .map(|p| plane.signed_distance(p).abs() <= t)
            .collect()
    };
    let first = inliers_of(&hypothesis);
    let refit =
        Plane::fit(points.iter().zip(&first).filter(|(_, f)| **f).map(|(p, _)| *p)).unwrap_or(hypothesis);
    let inliers = inliers_of(&refit);
    let inlier_count = inliers.iter().filter(|f| **f).count();
    Ok(Some(PlaneFit {
        plane: refit,
        inliers,
        inlier_count,
        iterations_run: done,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_scene(seed: u64) -> (Vec<Point3<f32>>, Vec<bool>, Plane) {
        let mut rng = SplitMix64::new(seed, 99);
        let mut unit = move || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        let normal = Vector3::new(0.2, -0.9, -0.4).normalize();
        let truth = Plane::from_point_normal(&Point3::new(0.0, 0.3, 0.8), &normal).expect("valid test input");
        let (e1, e2) = {
            let e1 = normal.cross(&Vector3::x()).normalize();
            (e1, normal.cross(&e1))
        };
        let on = Point3::new(0.0, 0.3, 0.8);
        let (mut pts, mut is_in) = (Vec::new(), Vec::new());
        for _ in 0..3000 {
            let (s, r, noise) = (unit() - 0.5, unit() - 0.5, (unit() - 0.5) * 0.004);
            pts.push(on + e1 * s + e2 * r + normal * noise);
            is_in.push(true);
        }
        for _ in 0..1500 {
            // Off-plane clutter, at least 3 cm away on the camera side.
            let (s, r, h) = (unit() - 0.5, unit() - 0.5, 0.03 + unit() * 0.2);
            pts.push(on + e1 * s + e2 * r + truth.normal * h);
            is_in.push(false);
        }
        (pts, is_in, truth)
    }

    #[test]
    fn ransac_recovers_a_noisy_plane_and_its_inliers() {
        let (pts, truth_in, truth) = plane_scene(1);
        let params = RansacParams {
            distance_threshold_m: 0.005,
            ..RansacParams::default()
        };
        let fit = segment_plane(&pts, &params)
            .expect("valid input")
            .expect("a plane");
        assert!(fit.plane.normal.dot(&truth.normal) > 0.9999, "{:?}", fit.plane);
        assert!((fit.plane.offset - truth.offset).abs() < 1e-3);
        assert_eq!(fit.inliers, truth_in);
        assert!(fit.iterations_run < params.iterations, "early stop expected");
        // Same seed, same answer.
        assert_eq!(
            segment_plane(&pts, &params)
                .expect("valid input")
                .expect("a plane"),
            fit
        );
    }

    #[test]
    fn ransac_degenerate_input_gives_none_or_error() {
        let params = RansacParams::default();
        assert_eq!(
            segment_plane(&[Point3::origin(); 2], &params).expect("valid test input"),
            None
        );
        let line: Vec<_> = (0..50).map(|i| Point3::new(i as f32, 0.0, 0.0)).collect();
        assert_eq!(segment_plane(&line, &params).expect("valid test input"), None);
        let bad = RansacParams {
            distance_threshold_m: 0.0,
            ..params
        };
        assert!(segment_plane(&line, &bad).is_err());
    }
}
