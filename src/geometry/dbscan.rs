//! DBSCAN (seed 1's interfering-point removal) on organized clouds, and a brute-force reference.
//!
//! # Definitions (both implementations follow them exactly)
//! - Points `p`, `q` are **neighbours** when `|p - q|² <= ε(p, q)²`, computed in f32 as
//!   `dx·dx + dy·dy + dz·dz` (in that order) with `d = p - q`. [`Eps::Fixed`] uses one ε;
//!   [`Eps::RangeAdaptive`] uses `ε = max(ε0, slope · max(z_p, z_q))`: the larger depth of the
//!   pair keeps the relation symmetric. A point is its own neighbour.
//! - A point is **core** when it has at least `min_points` (μ) neighbours, itself included.
//! - **Clusters** are the connected components of core points under the neighbour relation.
//! - A non-core point with at least one core neighbour is a **border** point of the cluster of
//!   its nearest core neighbour (smallest squared distance; on a tie, the core point with the
//!   lowest index). This rule is order-independent, unlike the classic expansion order.
//!   Every other point is noise.
//! - Clusters are numbered `0, 1, ...` in increasing order of their lowest-index core point, so
//!   two runs on the same points give identical labels, not only identical partitions.
//!
//! # The organized search
//! [`dbscan_organized`] works on a [`Selection`] of an [`OrganizedCloud`]: a neighbour `q` of
//! `p` can only lie in a pixel window around `p`'s pixel, and only selected pixels are visited.
//! The window half-sizes come from this bound (see [`window_radius`]):
//!
//! Let `p = (X, Y, Z)` at pixel `u = fx X / Z + cx` and `q = p + δ` with `|δ| <= R`, `Z > R`.
//! Then `u_q - u_p = fx (Z δx - X δz) / (Z (Z + δz))`. By Cauchy-Schwarz,
//! `|Z δx - X δz| <= sqrt(Z² + X²) · sqrt(δx² + δz²) <= sqrt(Z² + X²) · R`, and
//! `Z (Z + δz) >= Z (Z - R) > 0`. Hence
//! `|u_q - u_p| <= fx · R · sqrt(1 + ((u_p - cx) / fx)²) / (Z - R)`, and since pixel offsets are
//! integers, the floor of that bound is a window half-width that misses nothing. The same holds
//! for rows with `fy, cy`. When `Z <= R` the whole selection's bounding rectangle is searched.
//!
//! Both offsets together obey a tighter, elliptical bound: with `M = [[Z, 0, -X], [0, Z, -Y]]`,
//! `(Δu / fx, Δv / fy) = M δ / (Z (Z + δz))`, and `M Mᵀ` has the eigenvalues `Z²` and `|p|²`, so
//! `(Δu / fx)² + (Δv / fy)² <= (R · |p| / (Z (Z - R)))²`. The stencil (below) uses it to cut the
//! box's corners.
//!
//! `R` is the largest distance a neighbour of `p` can have: `ε` for a fixed ε; for the adaptive ε,
//! a neighbour `q` has `z_q <= Z + d` and `d <= max(ε0, slope · z_q)`, so either `d <= ε0` or
//! `d <= slope (Z + d)`, i.e. `d <= slope · Z / (1 - slope)` (`slope < 1`; otherwise the whole
//! rectangle is searched). `R` is then inflated by a relative `1e-4` plus `1e-5 m` plus `1e-6 Z`,
//! which covers the f32 rounding of the deprojected points and of the distance test (a few ulps,
//! below `1e-6` relative) so that the real-number argument above holds for the f32 test.
//!
//! # The stencil
//! Rather than scanning each point's own window, the search tests pixel pairs by **offset**: let
//! `c` be a box half-size (at most 7 pixels, and at most 64 offsets for the AVX-512 sweeps, 128
//! for the others), chosen by an estimate of the work, and `S` the largest elliptical bound of
//! the points whose windows fit the `(2 c + 1)²` box. The stencil is the offsets of that box
//! within the ellipse `(du / fx)² + (dv / fy)² <= S²`; its forward half (after the centre in
//! row-major order) is tested for each pixel `a` against `a + (du, dv)`. Each pair at a stencil
//! offset is thus tested exactly once, whatever the windows. A pair within ε at another offset
//! lies in both points' windows and ellipses (the bounds above), so both points have windows
//! beyond the box (any point whose window fits has its ellipse within `S`): they are "wide", and
//! each wide point tests the part of its own window outside the stencil on its own.
//!
//! The grid stores depths only (NaN where nothing is selected, so no test passes there): a point
//! is `(z · ray_x[u], z · ray_y[v], z)`, exactly as [`OrganizedCloud::from_depth`] computes it.
//! The distance test is the exact f32 expression of the definitions, so the sweeps vectorise
//! without changing any result. They are compiled for the baseline (offset-major: one offset
//! swept along a row at a time), and written for AVX2 and AVX-512 (chunk-major, 8 or 16 pixels
//! of a row against every offset, see the `avx2` and `avx512` modules); the widest the CPU has is
//! chosen at run time. No FMA, which would change the rounding.
//! 1. hits and counts: every tested pair sets the bit of its offset in the **hit word** of its
//!    first pixel (64 bits per word, one or two words per pixel) and is counted for both pixels; a
//!    point's neighbours are `1 +` its count, and it is core when they reach μ;
//! 2. runs and clusters: a row's consecutive core pixels whose offset-(1, 0) bit is set form a
//!    **run** (connected by definition). Two runs are united when some pixel of one has a hit bit
//!    whose partner lies in the other (one masked word test per pixel, as a stencil row's offsets
//!    are consecutive bits), skipped when they are already in one set: the union-find works on
//!    runs (hundreds to a few thousand), and no distance is computed again;
//! 3. border points: a non-core point belongs to the cluster of its nearest core neighbour
//!    (smallest squared distance, then lowest index). The portable and AVX-512 sweeps find that
//!    neighbour by distance; the AVX2 sweep first compares the clusters of the core neighbours
//!    (final after pass 2) and computes distances only for a point whose core neighbours lie in
//!    several clusters, as the nearest one's cluster is the only one otherwise.
//!
//! The sweeps run on rayon's pool in bands of 16 rows (grids of 16 384 pixels or more): a band
//! writes hit words of its own rows and counts and candidates of its own rows (and, in the
//! portable sweeps, of the `cv` rows below), so the even bands run together, then the odd ones;
//! the union-find is lock-free (a link only ever goes from a root to a lower index, by
//! compare-and-swap). Memory is a few arrays over the selection's bounding rectangle (about 30
//! bytes a pixel, kept per thread for the next call): no neighbour lists. The result depends
//! neither on the thread count nor on the order of work.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use nalgebra::Point3;
use pickcell_camera::Intrinsics;
use rayon::prelude::*;

use super::{GeometryError, OrganizedCloud, Selection};

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;

/// The neighbourhood radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Eps {
    /// One radius, metres (seed 1: 3.5 mm).
    Fixed {
        /// The radius, metres.
        eps_m: f32,
    },
    /// `ε(z) = max(min_m, slope · z)` with `z` the larger depth of the pair, metres. The point
    /// spacing of a depth camera grows as `z / f`, so `slope = k / f` keeps about `k` pixel
    /// spacings in the radius at every range; see [`Eps::adaptive_pixels`].
    RangeAdaptive {
        /// Smallest radius, metres.
        min_m: f32,
        /// Metres of radius per metre of depth (must be below 1).
        slope: f32,
    },
}

impl Eps {
    /// `ε(z) = max(min_m, k · z / f)` with `f = min(fx, fy)`: at least `k` pixel spacings.
    pub fn adaptive_pixels(min_m: f32, k: f32, intrinsics: &Intrinsics) -> Self {
        Self::RangeAdaptive {
            min_m,
            slope: (f64::from(k) / intrinsics.fx.min(intrinsics.fy)) as f32,
        }
    }

    fn validate(&self) -> Result<(), GeometryError> {
        match *self {
            Self::Fixed { eps_m } => super::positive("eps_m", f64::from(eps_m)),
            Self::RangeAdaptive { min_m, slope } => {
                super::positive("min_m", f64::from(min_m))?;
                if !(slope.is_finite() && (0.0..1.0).contains(&slope)) {
                    return Err(GeometryError::BadParameter {
                        name: "slope",
                        value: f64::from(slope),
                        why: "must be finite, >= 0 and < 1",
                    });
                }
                Ok(())
            }
        }
    }

    /// The squared radius for a pair at depths `za`, `zb` (symmetric in them).
    #[inline(always)]
    fn pair_eps2(&self, za: f32, zb: f32) -> f32 {
        match *self {
            Self::Fixed { eps_m } => eps_m * eps_m,
            Self::RangeAdaptive { min_m, slope } => {
                let z = if zb > za { zb } else { za };
                let s = slope * z;
                let e = if s > min_m { s } else { min_m };
                e * e
            }
        }
    }

    /// Largest distance a neighbour of a point at depth `z` can have (before the rounding margin).
    fn reach(&self, z: f32) -> f64 {
        match *self {
            Self::Fixed { eps_m } => f64::from(eps_m),
            Self::RangeAdaptive { min_m, slope } => {
                let s = f64::from(slope);
                f64::from(min_m).max(s * f64::from(z) / (1.0 - s))
            }
        }
    }
}

/// Parameters of DBSCAN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DbscanParams {
    /// Neighbourhood radius.
    pub eps: Eps,
    /// μ: a point is core with at least this many neighbours, itself included.
    pub min_points: usize,
}

impl DbscanParams {
    /// Seed 1's choice: ε = 3.5 mm, μ = 30.
    pub const SEED: Self = Self {
        eps: Eps::Fixed { eps_m: 0.0035 },
        min_points: 30,
    };
}

/// A DBSCAN result, one entry per input point (selection order for [`dbscan_organized`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dbscan {
    /// Cluster of each point, or [`Dbscan::NOISE`].
    pub labels: Vec<u32>,
    /// Whether each point is core.
    pub is_core: Vec<bool>,
    /// Number of points (core and border) in each cluster.
    pub cluster_sizes: Vec<usize>,
}

impl Dbscan {
    /// Label of a point in no cluster.
    pub const NOISE: u32 = u32::MAX;

    /// The cluster with the most points (lowest label on a tie), `None` when all is noise.
    pub fn largest_cluster(&self) -> Option<u32> {
        let mut best: Option<(usize, u32)> = None;
        for (c, &n) in self.cluster_sizes.iter().enumerate() {
            if best.is_none_or(|(m, _)| n > m) {
                best = Some((n, c as u32));
            }
        }
        best.map(|(_, c)| c)
    }

    /// Indices (into the input) of the points of cluster `c`.
    pub fn members(&self, c: u32) -> impl Iterator<Item = usize> + '_ {
        self.labels
            .iter()
            .enumerate()
            .filter(move |(_, l)| **l == c)
            .map(|(i, _)| i)
    }

    /// Seed 1's interfering-point removal rate when only the largest cluster is kept:
    /// `(points - largest) / points`; 0 for no points, 1 when everything is noise.
    pub fn removal_rate(&self) -> f32 {
        let n = self.labels.len();
        if n == 0 {
            return 0.0;
        }
        let kept = self
            .largest_cluster()
            .map_or(0, |c| self.cluster_sizes[c as usize]);
        (n - kept) as f32 / n as f32
    }
}

#[inline(always)]
fn dist2(a: &Point3<f32>, b: &Point3<f32>) -> f32 {
    let (dx, dy, dz) = (a.x - b.x, a.y - b.y, a.z - b.z);
    dx * dx + dy * dy + dz * dz
}

fn validate(params: &DbscanParams) -> Result<(), GeometryError> {
    params.eps.validate()?;
    if params.min_points == 0 {
        return Err(GeometryError::BadParameter {
            name: "min_points",
            value: 0.0,
            why: "must be at least 1",
        });
    }
    Ok(())
}

/// Union-find over point indices whose root is always the lowest index of its set, safe to use
/// from several threads: a link only ever goes from a root to a lower index (by compare-and-swap
/// on the root), so there are no cycles and the final root of a set is its lowest index,
/// whatever the order of the unions.
struct MinRootSets(Vec<AtomicU32>);

impl MinRootSets {
    fn new(n: usize) -> Self {
        Self((0..n as u32).map(AtomicU32::new).collect())
    }

    fn find(&self, mut i: u32) -> u32 {
        loop {
            let p = self.0[i as usize].load(Ordering::Acquire);
            if p == i {
                return i;
            }
            let g = self.0[p as usize].load(Ordering::Acquire);
            if g != p {
                // Path halving. `i` is not a root, and only roots are ever linked, so the only
                // other writers of `i` are halvings too, each storing an ancestor of `i`:
                // whichever store wins, the parent stays an ancestor. No compare-and-swap needed.
                self.0[i as usize].store(g, Ordering::Release);
            }
            i = g;
        }
    }

    fn union(&self, a: u32, b: u32) {
        loop {
            let (ra, rb) = (self.find(a), self.find(b));
            if ra == rb {
                return;
            }
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            if self.0[hi as usize]
                .compare_exchange(hi, lo, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
            {
                return;
            }
        }
    }
}

/// Nearest-core candidates of the non-core points: `(squared distance bits << 32) | core index`,
/// kept by atomic minimum (the organized search offers once per point, the brute force once per
/// pair). Squared distances are finite and non-negative, so their bit patterns
/// order like the numbers and the minimum is the lexicographic `(distance, index)` minimum,
/// independent of discovery order.
struct NearestCore(Vec<AtomicU64>);

impl NearestCore {
    fn new(n: usize) -> Self {
        Self((0..n).map(|_| AtomicU64::new(u64::MAX)).collect())
    }

    fn offer(&self, point: u32, d2: f32, core: u32) {
        let key = (u64::from(d2.to_bits()) << 32) | u64::from(core);
        let slot = &self.0[point as usize];
        if key < slot.load(Ordering::Relaxed) {
            slot.fetch_min(key, Ordering::AcqRel);
        }
    }
}

/// Labels from core flags, the core union-find and the border candidates.
fn finish(is_core: Vec<bool>, sets: MinRootSets, nearest: NearestCore) -> Dbscan {
    let n = is_core.len();
    let mut labels = vec![Dbscan::NOISE; n];
    let mut cluster_sizes = Vec::new();
    // Roots are the lowest index of their set, so meeting roots in index order numbers the
    // clusters by their lowest core point.
    for i in 0..n {
        if is_core[i] {
            let r = sets.find(i as u32) as usize;
            if r == i {
                labels[i] = cluster_sizes.len() as u32;
                cluster_sizes.push(0);
            } else {
                labels[i] = labels[r];
            }
        }
    }
    for i in 0..n {
        if !is_core[i] {
            let key = nearest.0[i].load(Ordering::Acquire);
            if key != u64::MAX {
                labels[i] = labels[(key & 0xFFFF_FFFF) as usize];
            }
        }
        if labels[i] != Dbscan::NOISE {
            cluster_sizes[labels[i] as usize] += 1;
        }
    }
    Dbscan {
        labels,
        is_core,
        cluster_sizes,
    }
}

/// Brute-force DBSCAN, O(n²): the reference for [`dbscan_organized`], same rules (see the module
/// docs). Points may be in any frame; the adaptive ε reads their `z`. Non-finite points are
/// nobody's neighbour, not even their own, so they are noise.
pub fn dbscan_brute_force(points: &[Point3<f32>], params: &DbscanParams) -> Result<Dbscan, GeometryError> {
    validate(params)?;
    let n = points.len();
    let eps = params.eps;
    let near = |i: usize, j: usize| -> Option<f32> {
        let d2 = dist2(&points[i], &points[j]);
        (d2 <= eps.pair_eps2(points[i].z, points[j].z)).then_some(d2)
    };
    let is_core: Vec<bool> = (0..n)
        .into_par_iter()
        .map(|i| (0..n).filter(|&j| near(i, j).is_some()).count() >= params.min_points)
        .collect();
    let sets = MinRootSets::new(n);
    let nearest = NearestCore::new(n);
    for i in 0..n {
        for j in i + 1..n {
            if !(is_core[i] || is_core[j]) {
                continue;
            }
            if let Some(d2) = near(i, j) {
                match (is_core[i], is_core[j]) {
                    (true, true) => sets.union(i as u32, j as u32),
                    (true, false) => nearest.offer(j as u32, d2, i as u32),
                    _ => nearest.offer(i as u32, d2, j as u32),
                }
            }
        }
    }
    Ok(finish(is_core, sets, nearest))
}

/// Half-widths `(columns, rows)` of the pixel window around pixel `(u, v)` at depth `z` that
/// holds every point within `reach_m` of the point there (see the module docs for the proof),
/// or `None` when the bound does not apply (`z` not beyond the reach) and the caller must search
/// everything.
pub fn window_radius(intrinsics: &Intrinsics, u: u32, v: u32, z: f32, reach_m: f64) -> Option<(u32, u32)> {
    radius_from_factors(
        axis_factor(intrinsics.fx, intrinsics.cx, u),
        axis_factor(intrinsics.fy, intrinsics.cy, v),
        z,
        reach_m,
    )
}

/// `f · sqrt(1 + ((pixel - c) / f)²)`: the part of the window bound that depends on the column
/// (with `fx, cx`) or the row (with `fy, cy`) only.
fn axis_factor(f: f64, c: f64, pixel: u32) -> f64 {
    let a = (f64::from(pixel) - c) / f;
    f * (1.0 + a * a).sqrt()
}

/// [`window_radius`] from the column and row factors of [`axis_factor`].
#[inline(always)]
fn radius_from_factors(fu: f64, fv: f64, z: f32, reach_m: f64) -> Option<(u32, u32)> {
    window_scale(z, reach_m).map(|t| radius_from_scale(fu, fv, t))
}

/// The part of the window bound that depends on the depth: `r / (z - r)` with `r` the reach
/// plus the rounding margin of the module docs, `None` when `z` is not beyond `r`.
#[inline(always)]
fn window_scale(z: f32, reach_m: f64) -> Option<f64> {
    let (t, bounded) = window_scale_parts(z, reach_m);
    bounded.then_some(t)
}

/// [`window_scale`] as `(r / (z - r), whether z > r)`, without a branch: the value means nothing
/// when the flag is false.
#[inline(always)]
fn window_scale_parts(z: f32, reach_m: f64) -> (f64, bool) {
    let z = f64::from(z);
    // The rounding margin of the module docs.
    let r = reach_m * (1.0 + 1e-4) + 1e-5 + 1e-6 * z;
    (r / (z - r), z > r)
}

/// Window half-widths from the axis factors and [`window_scale`] `t`.
#[inline(always)]
fn radius_from_scale(fu: f64, fv: f64, t: f64) -> (u32, u32) {
    // `t > 0`, so the cast truncates to the floor; it saturates past u32, where the window covers
    // any image anyway.
    ((fu * t) as u32, (fv * t) as u32)
}

/// The pair radius as a monomorphised kernel (so the inner loops vectorise); each computes exactly
/// what [`Eps::pair_eps2`] computes.
trait PairEps: Copy + Send + Sync {
    fn eps2(self, za: f32, zb: f32) -> f32;
    /// `(ε², None)` for a fixed radius, `(min_m, Some(slope))` for the adaptive one.
    fn lanes(self) -> (f32, Option<f32>);
}

#[derive(Clone, Copy)]
struct FixedEps2(f32);

impl PairEps for FixedEps2 {
    #[inline(always)]
    fn eps2(self, _: f32, _: f32) -> f32 {
        self.0
    }
    #[inline(always)]
    fn lanes(self) -> (f32, Option<f32>) {
        (self.0, None)
    }
}

#[derive(Clone, Copy)]
struct AdaptiveEps {
    min_m: f32,
    slope: f32,
}

impl PairEps for AdaptiveEps {
    #[inline(always)]
    fn eps2(self, za: f32, zb: f32) -> f32 {
        Eps::RangeAdaptive {
            min_m: self.min_m,
            slope: self.slope,
        }
        .pair_eps2(za, zb)
    }
    #[inline(always)]
    fn lanes(self) -> (f32, Option<f32>) {
        (self.min_m, Some(self.slope))
    }
}

/// Largest stencil half-size (columns or rows): a point whose window is wider is searched on its
/// own beyond the stencil (see [`Grid`]). At `c = 7` the forward half of the box has
/// `7 + 7 · 15 = 112` offsets: two words of hit bits per pixel.
const CAP: usize = 7;
/// Buffer columns of padding on each side of the rectangle: a run's partners lie at most `CAP`
/// columns beyond it, and the link pass also reads the column before each run and its partners.
const PAD: usize = CAP + 1;
/// Hit bits per word of [`Grid::words`].
const WORD: usize = 64;
/// Spare elements past the grid in every buffer, so that 16-lane loads at any pixel and its
/// partners stay inside the allocation.
const TAIL: usize = 32;

/// The stencil: pixel offsets `(du, dv)` with `|du| <= cu`, `|dv| <= cv` and
/// `(du / fx)² + (dv / fy)² <= s2` (the ellipse bound of the module docs), except `(0, 0)`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Stencil {
    cu: usize,
    cv: usize,
    s2: f64,
    fx: f64,
    fy: f64,
}

impl Stencil {
    /// Whether the offset `(±du, ±dv)` is in the stencil (or the centre).
    #[inline(always)]
    fn holds(&self, du: usize, dv: usize) -> bool {
        let (a, b) = (du as f64 / self.fx, dv as f64 / self.fy);
        du <= self.cu && dv <= self.cv && a * a + b * b <= self.s2
    }

    /// The forward half, row offset increasing, then column offset: `(1, 0)` first when held.
    fn offsets(&self) -> Vec<(isize, usize)> {
        let cu = self.cu as isize;
        (1..=cu)
            .map(|du| (du, 0))
            .chain((1..=self.cv).flat_map(|dv| (-cu..=cu).map(move |du| (du, dv))))
            .filter(|&(du, dv)| self.holds(du.unsigned_abs(), dv))
            .collect()
    }
}

/// The selection laid out on its bounding rectangle (`w` x `h` pixels) in buffers of `stride`
/// columns (the rectangle with [`PAD`] columns either side, row-major, so buffer order is
/// selection order): coordinates (NaN where not selected, so no distance test passes there), the
/// buffer index of each selected point, each row's span of selected columns, and the stencil.
///
/// The stencil is the forward half of a `(2 cu + 1) x (2 cv + 1)` pixel box (offsets after the
/// centre in row-major order), with `cu, cv` the largest window half-sizes of the points, capped at
/// [`CAP`]. Every pair of points at a stencil offset is tested once, whatever their windows.
/// A pair at an offset outside the box lies inside both windows only if both are wider than the
/// box: such "wide" points are searched on their own over the part of their window outside the box.
struct Grid {
    w: usize,
    h: usize,
    stride: usize,
    cu: usize,
    cv: usize,
    /// Depth of each pixel, NaN where not selected (so no distance test passes there).
    zs: Vec<f32>,
    /// Ray of each buffer column and row: a point is `(z · rx[column], z · ry[row], z)`, exactly
    /// as [`OrganizedCloud::from_depth`] deprojects it, so only depths are stored.
    rx: Vec<f32>,
    ry: Vec<f32>,
    /// Buffer index of each selected point, in selection order (so increasing).
    at: Vec<u32>,
    /// The points of row `r` are `at[row_at[r]..row_at[r + 1]]`.
    row_at: Vec<usize>,
    /// Per row, the selected pixels lie in buffer columns `lo..hi` (`(0, 0)`: none).
    spans: Vec<(usize, usize)>,
    /// The stencil, and its forward offsets `(column offset, row offset)`, row offset increasing.
    stencil: Stencil,
    offsets: Vec<(isize, usize)>,
    /// Whether the first offset is `(1, 0)`, whose hit bit (bit 0) joins a run.
    row_bit: bool,
    /// Words of hit bits per pixel: one bit per stencil offset, at least one word.
    words: usize,
    /// Wide points: buffer index and window `[c0, c1, r0, r1]` in buffer columns and rows.
    wide: Vec<(usize, [usize; 4])>,
    /// Whether every selected point has a depth (`z > 0`); nothing else may run when not.
    depths_valid: bool,
}

impl Grid {
    /// The grid of `sel`, its depths written into `zs` (a reused buffer, resized here).
    #[inline(always)]
    fn new(cloud: &OrganizedCloud, sel: &Selection, eps: &Eps, max_offsets: usize, zs: Vec<f32>) -> Self {
        let width = cloud.width();
        let k = cloud.intrinsics();
        // Selection indices increase: each row's points are one slice of them, found by binary
        // search (no division per point), and a row's first and last points bound its columns.
        let idx = &sel.indices;
        let (first, last) = (idx[0], idx[idx.len() - 1]);
        let mut row_slices = Vec::with_capacity((last / width - first / width + 1) as usize);
        let (mut x0, mut x1) = (u32::MAX, 0);
        let mut from = 0;
        for v in first / width..=last / width {
            let to = from + idx[from..].partition_point(|&i| i < (v + 1) * width);
            if to > from {
                x0 = x0.min(idx[from] - v * width);
                x1 = x1.max(idx[to - 1] - v * width);
            }
            row_slices.push((from, to));
            from = to;
        }
        let (first, last) = (sel.indices[0], sel.indices[sel.len() - 1]);
        let (y0, y1) = (first / width, last / width);
        let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
        let stride = PAD + w + PAD;
        let col_factor: Vec<f64> = (x0..=x1).map(|u| axis_factor(k.fx, k.cx, u)).collect();
        let row_factor: Vec<f64> = (y0..=y1).map(|v| axis_factor(k.fy, k.cy, v)).collect();
        // The rays of `OrganizedCloud::from_depth` (checked below in debug builds).
        let mut rx = vec![0.0f32; stride + TAIL];
        for (col, ray) in rx[PAD..PAD + w].iter_mut().enumerate() {
            *ray = ((f64::from(x0 + col as u32) - k.cx) / k.fx) as f32;
        }
        let ry: Vec<f32> = (y0..=y1).map(|v| ((f64::from(v) - k.cy) / k.fy) as f32).collect();
        let mut zs = zs;
        zs.clear();
        zs.resize(stride * h + TAIL, f32::NAN);
        let mut g = Self {
            w,
            h,
            stride,
            cu: 0,
            cv: 0,
            zs,
            rx,
            ry,
            at: vec![0; sel.len()],
            row_at: vec![0; h + 1],
            spans: vec![(usize::MAX, 0); h],
            stencil: Stencil::default(),
            offsets: Vec::new(),
            row_bit: false,
            words: 1,
            wide: Vec::new(),
            depths_valid: true,
        };
        // Checked here, where the points are read anyway (`dbscan_organized` checks the indices).
        let mut bad_depth = false;
        let pts = cloud.points();
        // Per point only its bucket: the larger window half-size, capped at `CAP + 1`
        // (`NO_BOUND` without a bound). The exact windows are worked out for wide points only.
        let mut buckets: Vec<u8> = vec![0; sel.len()];
        let mut ellipse = [0.0f64; CAP + 2];
        let (mut max_pu, mut max_pv) = (0.0f64, 0.0f64);
        // `|p| / z` of the ellipse bound is at most this per row (largest column ray): an upper
        // bound keeps the stencil valid and saves a square root per point.
        let ray2 = |ray: f32| f64::from(ray) * f64::from(ray);
        let max_rx2 = ray2(g.rx[PAD]).max(ray2(g.rx[PAD + w - 1]));
        let row_norm: Vec<f64> = g.ry.iter().map(|&ry| (1.0 + max_rx2 + ray2(ry)).sqrt()).collect();
        // Points per bucket, and the bucket's largest ellipse bound: summed and kept for a run
        // of points of one bucket (the usual case) and folded in when the bucket changes, so
        // the loop carries no dependency through memory.
        // `in_bucket[CAP + 2]` counts the points without a bound (`NO_BOUND`).
        let mut in_bucket = [0usize; CAP + 3];
        let larger = |a: f64, b: f64| if a > b { a } else { b };
        // (bucket, points, largest ellipse bound) of the current run.
        let mut run = (0usize, 0usize, 0.0f64);
        let fold = |(bucket, n, e): (usize, usize, f64),
                    in_bucket: &mut [usize; CAP + 3],
                    ellipse: &mut [f64; CAP + 2]| {
            if bucket == usize::from(NO_BOUND) {
                in_bucket[CAP + 2] += n;
            } else {
                in_bucket[bucket] += n;
                ellipse[bucket] = larger(ellipse[bucket], e);
            }
        };
        let top = (CAP + 1) as f64;
        for (r, &(from, to)) in row_slices.iter().enumerate() {
            if from == to {
                continue;
            }
            let v = y0 + r as u32;
            let row_start = (v * width + x0) as usize;
            let buffer_row = r * stride + PAD;
            let (rf, rn) = (row_factor[r], row_norm[r]);
            // Written in place (sized above): no capacity test per point.
            let outputs = g.at[from..to].iter_mut().zip(&mut buckets[from..to]);
            for (&i, (at, bucket_of)) in idx[from..to].iter().zip(outputs) {
                let c = i as usize - row_start;
                let l = buffer_row + c;
                let p = pts[i as usize];
                let has_depth = p.z > 0.0;
                bad_depth |= !has_depth;
                g.zs[l] = p.z;
                debug_assert!(
                    !has_depth
                        || (p.z * g.rx[PAD + c]).to_bits() == p.x.to_bits()
                            && (p.z * g.ry[r]).to_bits() == p.y.to_bits(),
                    "the grid's rays must deproject exactly like the cloud"
                );
                *at = l as u32;
                // Branch-free (depths change from pixel to pixel in no pattern a branch
                // predictor learns): `bucket` and `e` are only used where `bounded`.
                // One division a point: cheaper than a cache of scales by depth (measured).
                let (t, bounded) = window_scale_parts(p.z, eps.reach(p.z));
                // The floors of these are the window half-sizes (`radius_from_scale`). Plain
                // comparisons (the values are finite and positive where used): `f64::max`
                // spends instructions on NaN.
                let (pu, pv) = (col_factor[c] * t, rf * t);
                max_pu = if bounded && pu > max_pu { pu } else { max_pu };
                max_pv = if bounded && pv > max_pv { pv } else { max_pv };
                let m = larger(pu, pv);
                let capped = if bounded && m < top { m } else { top };
                // SAFETY: `capped` is finite and in `[0, CAP + 1]` (`m` is finite where
                // `bounded`), so the conversion is exact; `as` would add saturation checks.
                let floor = unsafe { capped.to_int_unchecked::<u32>() } as usize;
                let bucket = if bounded { floor } else { usize::from(NO_BOUND) };
                let e = t * rn;
                if bucket != run.0 {
                    fold(run, &mut in_bucket, &mut ellipse);
                    run = (bucket, 0, 0.0);
                }
                run = (run.0, run.1 + 1, larger(run.2, e));
                *bucket_of = bucket as u8;
            }
            g.row_at[r + 1] = to;
            let (lo, hi) = (idx[from] as usize - row_start, idx[to - 1] as usize - row_start);
            g.spans[r] = (PAD + lo, PAD + hi + 1);
        }
        fold(run, &mut in_bucket, &mut ellipse);
        g.depths_valid = !bad_depth;
        // Floors of the largest products: the largest half-sizes (the cast saturates).
        (g.cu, g.cv) = (max_pu as usize, max_pv as usize);
        for r in 1..=h {
            g.row_at[r] = g.row_at[r].max(g.row_at[r - 1]);
        }
        for span in &mut g.spans {
            if span.0 >= span.1 {
                *span = (0, 0);
            }
        }
        // The box half-size `c` (at most the largest radius: offsets past it meet no pair; and
        // past the rectangle) that minimises the estimated work: every stencil offset sweeps the
        // selected row spans twice; a wide point is searched on its own (scalar, about
        // `WIDE_COST` times a vector lane per pixel) over its window. Points whose box fits
        // `c` also have their ellipse in the largest of theirs, which cuts the box's corners.
        const WIDE_COST: usize = 16;
        // Wide work per bucket, from the bucket's square window (an estimate); the last bucket
        // holds the points past `CAP` and those without a bound, which search everything.
        let mut wide_area = [0usize; CAP + 2];
        for (b, (area, &n)) in wide_area.iter_mut().zip(&in_bucket).enumerate() {
            *area = n * ((2 * b + 1) * (2 * b + 1)).min(w * h);
        }
        wide_area[CAP + 1] += in_bucket[CAP + 2] * w * h;
        for b in 1..ellipse.len() {
            ellipse[b] = ellipse[b].max(ellipse[b - 1]);
        }
        let swept: usize = g.spans.iter().map(|&(lo, hi)| hi - lo).sum();
        let (max_u, max_v) = (g.cu.min(w - 1), g.cv.min(h - 1));
        let best = (0..=CAP)
            .filter_map(|c| {
                let stencil = Stencil {
                    cu: c.min(max_u),
                    cv: c.min(max_v),
                    s2: ellipse[c] * ellipse[c],
                    fx: k.fx,
                    fy: k.fy,
                };
                let offsets = stencil.offsets().len();
                let wide: usize = wide_area[c + 1..].iter().sum();
                (offsets <= max_offsets).then_some((offsets * swept + WIDE_COST * wide, c))
            })
            .min()
            .map_or(0, |(_, c)| c);
        g.stencil = Stencil {
            cu: best.min(max_u),
            cv: best.min(max_v),
            s2: ellipse[best] * ellipse[best],
            fx: k.fx,
            fy: k.fy,
        };
        (g.cu, g.cv) = (g.stencil.cu, g.stencil.cv);
        let mut row = 0;
        // The buckets past `best` (and the unbounded points) are the wide points: none, usually.
        let any_wide = in_bucket[best + 1..].iter().any(|&n| n > 0);
        let points = if any_wide { g.at.len() } else { 0 };
        for (&l, &b) in g.at[..points].iter().zip(&buckets) {
            if b != NO_BOUND && usize::from(b) <= best {
                continue;
            }
            while l as usize >= (row + 1) * stride {
                row += 1;
            }
            let (c, r) = (l as usize - row * stride, row);
            let radius = window_scale(g.zs[l as usize], eps.reach(g.zs[l as usize]))
                .map(|t| radius_from_scale(col_factor[c - PAD], row_factor[r], t));
            let win = match radius {
                Some((ru, rv)) => [
                    c.saturating_sub(ru as usize).max(PAD),
                    c.saturating_add(ru as usize).min(PAD + w - 1),
                    r.saturating_sub(rv as usize),
                    r.saturating_add(rv as usize).min(h - 1),
                ],
                None => [PAD, PAD + w - 1, 0, h - 1],
            };
            g.wide.push((l as usize, win));
        }
        g.offsets = g.stencil.offsets();
        g.row_bit = g.offsets.first() == Some(&(1, 0));
        g.words = g.offsets.len().div_ceil(WORD).max(1);
        g
    }

    /// Pixels in the buffers.
    fn size(&self) -> usize {
        self.stride * self.h
    }

    /// For row `r` and stencil offset `(du, dv)`: the buffer index of the first `a` pixel, the
    /// buffer offset to its partner `b = a + delta`, and the run length, clipped to the columns
    /// where both rows have selected pixels; `None` when there are none.
    #[inline(always)]
    fn run(&self, r: usize, (du, dv): (isize, usize)) -> Option<(usize, usize, usize)> {
        if r + dv >= self.h {
            return None;
        }
        let ((lo, hi), (lo2, hi2)) = (self.spans[r], self.spans[r + dv]);
        let start = (lo as isize).max(lo2 as isize - du);
        let end = (hi as isize).min(hi2 as isize - du);
        if start >= end {
            return None;
        }
        let a = r * self.stride + start as usize;
        let delta = (dv * self.stride) as isize + du;
        Some((a, delta as usize, (end - start) as usize))
    }

    /// The pixels of a wide point's window outside the stencil box, as buffer indices.
    fn far_window(&self, l: usize, win: [usize; 4]) -> impl Iterator<Item = usize> + '_ {
        let (c, r) = (l % self.stride, l / self.stride);
        let [c0, c1, r0, r1] = win;
        (r0..=r1).flat_map(move |row| {
            (c0..=c1)
                .filter(move |&col| !self.stencil.holds(col.abs_diff(c), row.abs_diff(r)))
                .map(move |col| row * self.stride + col)
        })
    }

    /// The point at buffer index `l` (NaN where none).
    #[inline(always)]
    fn point(&self, l: usize) -> (f32, f32, f32) {
        let z = self.zs[l];
        (z * self.rx[l % self.stride], z * self.ry[l / self.stride], z)
    }

    #[inline(always)]
    fn d2(&self, a: usize, b: usize) -> f32 {
        let (pa, pb) = (self.point(a), self.point(b));
        let (dx, dy, dz) = (pa.0 - pb.0, pa.1 - pb.1, pa.2 - pb.2);
        dx * dx + dy * dy + dz * dz
    }
}

/// Pass 1 on one stencil run `a..a + n` against `b..b + n`: sets `bit` in the hit word of each `a`
/// pixel whose partner is a neighbour (`bits` starts at the word of pixel `a`, `words` apart) and
/// counts the hit for the partner (`counts` starts at pixel `b`).
#[inline(always)]
fn count_run<E: PairEps>(
    g: &Grid,
    eps: E,
    (a, b, n): (usize, usize, usize),
    bit: u64,
    bits: &mut [u64],
    words: usize,
    counts: &mut [u32],
) {
    let (az, bz) = (&g.zs[a..a + n], &g.zs[b..b + n]);
    let (rxa, rxb) = (&g.rx[a % g.stride..][..n], &g.rx[b % g.stride..][..n]);
    let (rya, ryb) = (g.ry[a / g.stride], g.ry[b / g.stride]);
    let counts = &mut counts[..n];
    if words == 1 {
        let bits = &mut bits[..n];
        for i in 0..n {
            let (ax, ay, bx, by) = (az[i] * rxa[i], az[i] * rya, bz[i] * rxb[i], bz[i] * ryb);
            let (dx, dy, dz) = (ax - bx, ay - by, az[i] - bz[i]);
            let hit = dx * dx + dy * dy + dz * dz <= eps.eps2(az[i], bz[i]);
            bits[i] |= if hit { bit } else { 0 };
            counts[i] += u32::from(hit);
        }
    } else {
        for i in 0..n {
            let (ax, ay, bx, by) = (az[i] * rxa[i], az[i] * rya, bz[i] * rxb[i], bz[i] * ryb);
            let (dx, dy, dz) = (ax - bx, ay - by, az[i] - bz[i]);
            let hit = dx * dx + dy * dy + dz * dz <= eps.eps2(az[i], bz[i]);
            bits[i * words] |= if hit { bit } else { 0 };
            counts[i] += u32::from(hit);
        }
    }
}

/// Pass 1 over rows `[first, end)`: hit bits of the band's pixels (`bits` holds rows `first..end`)
/// and partner counts (`counts` holds the rows from `first` on).
#[inline(always)]
fn count_band<E: PairEps>(
    g: &Grid,
    eps: E,
    (first, end): (usize, usize),
    bits: &mut [u64],
    counts: &mut [u32],
) {
    let base = first * g.stride;
    for r in first..end {
        for (k, &off) in g.offsets.iter().enumerate() {
            if let Some((a, delta, n)) = g.run(r, off) {
                let (la, lb) = (a - base, a - base + delta);
                let (word, bit) = (k / WORD, 1u64 << (k % WORD));
                count_run(
                    g,
                    eps,
                    (a, a + delta, n),
                    bit,
                    &mut bits[la * g.words + word..],
                    g.words,
                    &mut counts[lb..],
                );
            }
        }
    }
}

/// The read-only inputs of the offer sweep (pass 3).
struct OfferInputs<'a> {
    g: &'a Grid,
    /// Hit bits of pass 1, [`Grid::words`] per pixel.
    bits: &'a [u64],
    /// 1 where the pixel is a core point.
    core: &'a [u8],
    /// Per row, the core pixels lie in buffer columns `lo..hi` (`lo >= hi`: none).
    core_spans: &'a [(usize, usize)],
    /// Per row, `near_words` words of one bit per buffer column: set where a core pixel lies in
    /// the stencil box around the pixel (a superset of the pixels with a core neighbour there).
    near: &'a [u64],
    near_words: usize,
    /// Per core pixel, its cluster's representative (the root run of its set); `NO_RUN` elsewhere.
    reps: &'a [u32],
}

impl OfferInputs<'_> {
    /// The `near` bits of the 8 pixels from column `c` of row `r` (bit `i` for `c + i`).
    #[inline(always)]
    fn near_x8(&self, r: usize, c: usize) -> u8 {
        let row = &self.near[r * self.near_words..(r + 1) * self.near_words];
        let (w, s) = (c / 64, c % 64);
        ((u128::from(row[w]) | (u128::from(row[w + 1]) << 64)) >> s) as u8
    }
}

/// Sets bits `from..to` of a bit row (`to` at most its length in bits).
fn set_bits(row: &mut [u64], from: usize, to: usize) {
    let mut i = from;
    while i < to {
        let (w, s) = (i / 64, i % 64);
        let n = (to - i).min(64 - s);
        row[w] |= (u64::MAX >> (64 - n)) << s;
        i += n;
    }
}

/// What the offer sweep does for one lane of a stencil run (bits of [`offer_codes`]).
const OFFER_TO_A: u8 = 1;
const OFFER_TO_B: u8 = 2;

/// Offer codes of a stencil run `a..a + n` against `b..b + n` at hit bit `shift` of word `word`:
/// [`OFFER_TO_A`] where `a` is not core and its partner is a core neighbour, [`OFFER_TO_B`] the
/// other way round.
#[inline(always)]
fn offer_codes(x: &OfferInputs<'_>, (a, b): (usize, usize), (word, shift): (usize, usize), code: &mut [u8]) {
    let n = code.len();
    let words = x.g.words;
    let (ka, kb) = (&x.core[a..a + n], &x.core[b..b + n]);
    if words == 1 {
        let h = &x.bits[a..a + n];
        for i in 0..n {
            let hit = ((h[i] >> shift) & 1) as u8;
            code[i] = ((hit & !ka[i] & kb[i]) * OFFER_TO_A) | ((hit & ka[i] & !kb[i]) * OFFER_TO_B);
        }
    } else {
        for i in 0..n {
            let hit = ((x.bits[(a + i) * words + word] >> shift) & 1) as u8;
            code[i] = ((hit & !ka[i] & kb[i]) * OFFER_TO_A) | ((hit & ka[i] & !kb[i]) * OFFER_TO_B);
        }
    }
}

/// Keeps in `slot` the nearer core candidate: keys are `(squared distance bits << 32) | buffer
/// index`, so the minimum is the nearest, ties to the lower index (squared distances are finite
/// and non-negative, so their bits order like the numbers).
#[inline(always)]
fn offer_key(slot: &mut u64, d2: f32, core_at: usize) {
    let key = (u64::from(d2.to_bits()) << 32) | core_at as u64;
    if key < *slot {
        *slot = key;
    }
}

/// Rows per band of the parallel sweeps (at least the stencil's row reach, see [`regions`]).
const BAND_ROWS: usize = 16;
/// Grids with fewer pixels are swept on the calling thread.
const PARALLEL_PIXELS: usize = 16_384;

/// The bands of rows of a grid and, per phase, the buffer regions they write:
/// band `k` sweeps rows `[k B, (k + 1) B)` and writes rows up to `cv` further down, so bands of the
/// same parity (`B >= cv`) write disjoint regions and can run at the same time.
fn regions(h: usize, cv: usize, parallel: bool) -> [Vec<(usize, usize, usize)>; 2] {
    let b = if parallel { BAND_ROWS.max(cv) } else { h.max(1) };
    let mut out = [Vec::new(), Vec::new()];
    for k in 0..h.div_ceil(b) {
        let (first, end) = (k * b, ((k + 1) * b).min(h));
        out[k % 2].push((first, end, (end + cv).min(h)));
    }
    out
}

/// Disjoint mutable row regions `[first, last)` (increasing) of a `w`-wide buffer.
fn carve<T>(mut buf: &mut [T], w: usize, rows: impl Iterator<Item = (usize, usize)>) -> Vec<&mut [T]> {
    let (mut at, mut out) = (0, Vec::new());
    for (first, last) in rows {
        let (_, tail) = std::mem::take(&mut buf).split_at_mut((first - at) * w);
        let (region, rest) = tail.split_at_mut((last - first) * w);
        out.push(region);
        (buf, at) = (rest, last);
    }
    out
}

/// Pass 3 over rows `[first, end)`: the nearest core candidate of each non-core pixel (`cand`
/// holds the rows from `first` on).
#[inline(always)]
fn offer_band(x: &OfferInputs<'_>, (first, end): (usize, usize), cand: &mut [u64]) {
    let (g, base) = (x.g, first * x.g.stride);
    let mut code = vec![0u8; g.w + 8];
    for r in first..end {
        for (k, &off) in g.offsets.iter().enumerate() {
            let Some((a, delta, n)) = g.run(r, off) else {
                continue;
            };
            // Only pairs with a core point matter: clip the run to the columns where the `a`
            // pixel or its partner can be core.
            let (du, dv) = off;
            let span = |(lo, hi): (usize, usize), shift: isize| {
                (lo < hi).then_some((lo as isize - shift, hi as isize - shift))
            };
            let hull = match (span(x.core_spans[r], 0), span(x.core_spans[r + dv], du)) {
                (Some((l1, h1)), Some((l2, h2))) => (l1.min(l2), h1.max(h2)),
                (Some(s), None) | (None, Some(s)) => s,
                (None, None) => continue,
            };
            let c = (a % g.stride) as isize;
            let (from, to) = (hull.0.max(c), hull.1.min(c + n as isize));
            if from >= to {
                continue;
            }
            let (a, n) = (a + (from - c) as usize, (to - from) as usize);
            let b = a + delta;
            offer_codes(x, (a, b), (k / WORD, k % WORD), &mut code[..n]);
            // `code` has 8 spare bytes, cleared here, so that every chunk is whole.
            code[n..n + 8].fill(0);
            for (chunk, bytes) in code[..n.div_ceil(8) * 8].chunks_exact(8).enumerate() {
                let mut w8 = [0u8; 8];
                w8.copy_from_slice(bytes);
                let mut lanes = u64::from_le_bytes(w8);
                while lanes != 0 {
                    let byte = lanes.trailing_zeros() as usize / 8;
                    let what = (lanes >> (8 * byte)) as u8;
                    lanes &= !(0xFF << (8 * byte));
                    let (la, lb) = (a + 8 * chunk + byte, b + 8 * chunk + byte);
                    let d2 = g.d2(la, lb);
                    if what & OFFER_TO_A != 0 {
                        offer_key(&mut cand[la - base], d2, lb);
                    } else {
                        offer_key(&mut cand[lb - base], d2, la);
                    }
                }
            }
        }
    }
}

/// The nearest core neighbour of pixel `l` among its stencil partners (ahead: its own hit bits;
/// behind: the bits of the pixels before it), as a key of [`offer_key`] (`u64::MAX`: none).
fn stencil_nearest(g: &Grid, bits: &[u64], core: &[u8], l: usize) -> u64 {
    let mut key = u64::MAX;
    let row = l / g.stride;
    for (k, &(du, dv)) in g.offsets.iter().enumerate() {
        let bit = |at: usize| (bits[at * g.words + k / WORD] >> (k % WORD)) & 1 != 0;
        let delta = dv * g.stride;
        let ahead = (l + delta).wrapping_add_signed(du);
        if row + dv < g.h && bit(l) && core[ahead] != 0 {
            offer_key(&mut key, g.d2(l, ahead), ahead);
        }
        if dv <= row {
            let behind = (l - delta).wrapping_add_signed(-du);
            if bit(behind) && core[behind] != 0 {
                offer_key(&mut key, g.d2(l, behind), behind);
            }
        }
    }
    key
}

/// A run: a row's maximal segment `lo..hi` (buffer columns) of core pixels, each within ε of the
/// next (bit 0, offset (1, 0)).
/// Fields are u32 (grids are far smaller) to keep the per-point store small.
#[derive(Clone, Copy)]
struct Run {
    row: u32,
    lo: u32,
    hi: u32,
}

/// Pass 2: unites every two runs that hold a pair of neighbours (which are then both core).
/// Runs rather than pixels: for a run `A` and each stencil row `dv`, the runs `B` of row
/// `row + dv` within reach of `A`'s columns are looked at, skipped when already in `A`'s set, and
/// otherwise `A`'s pixels are tested (one masked word test each: a stencil row's offsets are
/// consecutive bits, `du` increasing) until one has a hit bit whose partner lies in `B`. Every
/// neighbour pair of two core pixels is such a hit (the stencil's pairs; the wide points' others
/// are united on their own), so the sets are the clusters. `runs` is in buffer order and
/// `row_runs[r]..row_runs[r + 1]` are row `r`'s.
fn link_runs(g: &Grid, bits: &[u64], runs: &[Run], row_runs: &[usize], sets: &MinRootSets) {
    // Per stencil row: `dv`, the bit of its first offset, and its column offsets `du_lo..=du_hi`.
    let mut rows: Vec<(usize, usize, isize, isize)> = Vec::new();
    for (k, &(du, dv)) in g.offsets.iter().enumerate() {
        match rows.last_mut() {
            Some(last) if last.0 == dv => {
                debug_assert!(du == last.3 + 1, "a stencil row's offsets are consecutive");
                last.3 = du;
            }
            _ => rows.push((dv, k, du, du)),
        }
    }
    let words = g.words;
    let word = |l: usize| -> u128 {
        let lo = u128::from(bits[l * words]);
        if words == 2 {
            lo | (u128::from(bits[l * words + 1]) << 64)
        } else {
            lo
        }
    };
    for r in 0..g.h {
        let row_a = row_runs[r]..row_runs[r + 1];
        if row_a.is_empty() {
            continue;
        }
        for &(dv, k0, du_lo, du_hi) in &rows {
            let r2 = r + dv;
            if r2 >= g.h {
                break;
            }
            let row_b = row_runs[r2]..row_runs[r2 + 1];
            // The runs of a row are in column order, so the first run of row `r2` within reach
            // only moves forward as `A` does.
            let mut first = row_b.start;
            for ia in row_a.clone() {
                let a_run = runs[ia];
                // Partner columns of `A`'s pixels at this row offset.
                let (reach_lo, reach_hi) = (a_run.lo as isize + du_lo, a_run.hi as isize - 1 + du_hi);
                while first < row_b.end && runs[first].hi as isize <= reach_lo {
                    first += 1;
                }
                for (ib, &b_run) in runs.iter().enumerate().take(row_b.end).skip(first) {
                    if b_run.lo as isize > reach_hi {
                        break;
                    }
                    if sets.find(ia as u32) == sets.find(ib as u32) {
                        continue;
                    }
                    let (b_lo, b_hi) = (b_run.lo as isize, b_run.hi as isize - 1);
                    let from = (a_run.lo as isize).max(b_lo - du_hi);
                    let to = (a_run.hi as isize - 1).min(b_hi - du_lo);
                    let base = r * g.stride;
                    let linked = (from..=to).any(|col| {
                        let (lo, hi) = ((b_lo - col).max(du_lo), (b_hi - col).min(du_hi));
                        let shift = k0 as isize + (lo - du_lo);
                        let mask = ((1u128 << (hi - lo + 1)) - 1) << shift;
                        word(base + col as usize) & mask != 0
                    });
                    if linked {
                        sets.union(ia as u32, ib as u32);
                    }
                }
            }
        }
    }
}

/// The band sweeps compiled for one instruction set.
trait Kernels: Copy + Send + Sync {
    /// Pass 1: the hit words of the band's rows (`bits` holds them) and, unless
    /// [`Kernels::count_backward`] does it, each hit counted for the partner (`counts` holds the
    /// rows from the band's first on).
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), bits: &mut [u64], counts: &mut [u32]);
    /// After every band's `count`: each pixel's hits from the pixels behind it, for the kernels
    /// whose `count` leaves them (`counts` holds the band's rows on); `false` for the others.
    fn count_backward(self, g: &Grid, rows: (usize, usize), bits: &[u64], counts: &mut [u32]);
    /// Whether [`Kernels::count_backward`] is needed (else `count` counts for the partners).
    const COUNTS_BACKWARD: bool;
    /// Whether the counts hold each pixel's forward hits too (else they are the bits of its
    /// hit words).
    const COUNTS_FORWARD: bool = false;
    /// Whether [`Kernels::offer`] reads [`OfferInputs::near`] (else it is left empty).
    const READS_NEAR: bool = false;
    /// Pass 3 (see [`offer_band`]).
    fn offer(self, x: &OfferInputs<'_>, rows: (usize, usize), cand: &mut [u64]);
}

/// The baseline instruction set.
#[derive(Clone, Copy)]
struct Baseline;

impl Kernels for Baseline {
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), bits: &mut [u64], counts: &mut [u32]) {
        count_band(g, eps, rows, bits, counts)
    }
    fn count_backward(self, _: &Grid, _: (usize, usize), _: &[u64], _: &mut [u32]) {}
    const COUNTS_BACKWARD: bool = false;
    fn offer(self, x: &OfferInputs<'_>, rows: (usize, usize), cand: &mut [u64]) {
        offer_band(x, rows, cand)
    }
}

/// An x86-64 instruction set beyond the baseline, only constructed after a run-time check.
/// No FMA: the distances stay bit-identical to the brute force.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx2(());

#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx512(());

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    fn detect() -> Option<Self> {
        std::arch::is_x86_feature_detected!("avx2").then_some(Self(()))
    }
}

#[cfg(target_arch = "x86_64")]
impl Avx512 {
    fn detect() -> Option<Self> {
        (std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx512dq"))
        .then_some(Self(()))
    }
}

#[cfg(target_arch = "x86_64")]
impl Kernels for Avx2 {
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), bits: &mut [u64], counts: &mut [u32]) {
        // SAFETY: `Avx2` exists only where the CPU has AVX2 (`detect`).
        unsafe { avx2::count_band(g, eps, rows, bits, counts) }
    }
    fn count_backward(self, g: &Grid, rows: (usize, usize), bits: &[u64], counts: &mut [u32]) {
        // SAFETY: as above.
        unsafe { avx2::count_backward(g, rows, bits, counts) }
    }
    const COUNTS_BACKWARD: bool = true;
    // Without POPCNT in the baseline target, counting in the sweep is cheaper than popcounts.
    const COUNTS_FORWARD: bool = true;
    const READS_NEAR: bool = true;
    fn offer(self, x: &OfferInputs<'_>, rows: (usize, usize), cand: &mut [u64]) {
        // SAFETY: as above.
        unsafe { avx2::offer_band(x, rows, cand) }
    }
}

#[cfg(target_arch = "x86_64")]
impl Kernels for Avx512 {
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), bits: &mut [u64], _: &mut [u32]) {
        // SAFETY: `Avx512` exists only where the CPU has these features (`detect`).
        unsafe { avx512::count_band(g, eps, rows, bits) }
    }
    fn count_backward(self, g: &Grid, rows: (usize, usize), bits: &[u64], counts: &mut [u32]) {
        // SAFETY: as above.
        unsafe { avx512::count_backward(g, rows, bits, counts) }
    }
    const COUNTS_BACKWARD: bool = true;
    fn offer(self, x: &OfferInputs<'_>, rows: (usize, usize), cand: &mut [u64]) {
        // SAFETY: as above.
        unsafe { avx512::offer_band(x, rows, cand) }
    }
}

/// Buffers of earlier runs on this thread, reused so that large grids neither allocate nor fault
/// in fresh pages on every call (they stay in cache between the frames of a stream). A run takes
/// them out and puts them back after; a run nested on the same thread (rayon's work stealing)
/// finds none and allocates its own. They hold at most the largest grid a thread has seen: about
/// 30 bytes per pixel of its rectangle.
#[derive(Default)]
struct Scratch {
    zs: Vec<f32>,
    bits: Vec<u64>,
    counts: Vec<u32>,
    core: Vec<u8>,
    cand: Vec<u64>,
    runs: Vec<Run>,
    near: Vec<u64>,
}

thread_local! {
    static SCRATCH: std::cell::Cell<Scratch> = std::cell::Cell::new(Scratch::default());
}

/// `buf` as `n` copies of `fill`, reusing its allocation.
fn refill<T: Copy>(buf: &mut Vec<T>, n: usize, fill: T) -> &mut [T] {
    buf.clear();
    buf.resize(n, fill);
    buf
}

/// `buf` with at least `n` elements, its old values kept (`fill` only for new ones): for a buffer
/// whose every element is written before it is read.
fn sized<T: Copy>(buf: &mut Vec<T>, n: usize, fill: T) -> &mut [T] {
    if buf.len() < n {
        buf.resize(n, fill);
    }
    &mut buf[..n]
}

/// The bucket of a point whose window has no bound (`z` not beyond the reach).
const NO_BOUND: u8 = u8::MAX;

/// Marks a run that is no core pixel's.
const NO_RUN: u32 = u32::MAX;

/// A candidate key `CLUSTER_KEY | run`: the pixel belongs to the cluster of representative run
/// `run` (the only cluster among its core neighbours), rather than a nearest-core key
/// `(squared distance bits << 32) | buffer index`, whose bit 63 is clear (the distance is not
/// negative).
const CLUSTER_KEY: u64 = 1 << 63;

/// The whole organized DBSCAN on a grid, with the band sweeps of `kernels`.
fn run_grid<E: PairEps, K: Kernels>(
    g: &Grid,
    eps: E,
    mu: usize,
    kernels: K,
    bands: bool,
    scratch: &mut Scratch,
) -> Dbscan {
    let size = g.size();
    let phases = regions(g.h, g.cv, bands || size >= PARALLEL_PIXELS);
    // Pass 1: hit bits of each pixel's forward partners, and counts from its backward ones.
    let bits = refill(&mut scratch.bits, (size + TAIL) * g.words, 0);
    let counts = refill(&mut scratch.counts, size + TAIL, 0);
    for phase in &phases {
        let bw = carve(bits, g.stride * g.words, phase.iter().map(|&(f, e, _)| (f, e)));
        let cw = carve(counts, g.stride, phase.iter().map(|&(f, _, l)| (f, l)));
        phase
            .par_iter()
            .zip(bw)
            .zip(cw)
            .for_each(|((&(f, e, _), bw), cw)| kernels.count(g, eps, (f, e), bw, cw));
    }
    if K::COUNTS_BACKWARD {
        // Every band at once: each writes its own rows only, and reads hit words only.
        let mut bands: Vec<(usize, usize)> = phases.iter().flatten().map(|&(f, e, _)| (f, e)).collect();
        bands.sort_unstable();
        let cw = carve(&mut *counts, g.stride, bands.iter().copied());
        bands
            .par_iter()
            .zip(cw)
            .for_each(|(&rows, cw)| kernels.count_backward(g, rows, bits, cw));
    }
    for &(l, win) in &g.wide {
        let far = g
            .far_window(l, win)
            .filter(|&q| g.d2(l, q) <= eps.eps2(g.zs[l], g.zs[q]))
            .count();
        counts[l] += far as u32;
    }
    let bits: &[u64] = bits;
    let core = refill(&mut scratch.core, size + TAIL, 0);
    // Per row, the core columns lie in `lo..hi` (`lo >= hi`: none).
    let mut core_spans = vec![(usize::MAX, 0); g.h];
    // Runs: maximal row segments of core pixels whose horizontal neighbours are within ε (bit 0
    // is the offset (1, 0)). They are connected, so the union-find works on runs, not pixels.
    // Each pixel's run replaces its count (read first); the pixel before is done by then.
    let runs = counts;
    let mut run_count = 0u32;
    // Each run's row and columns, by run (at most one run per point; the last slot takes the
    // writes of non-core points), and the first run of each row.
    let run_list = sized(&mut scratch.runs, g.at.len() + 1, Run { row: 0, lo: 0, hi: 0 });
    let spare = g.at.len();
    let mut row_runs = vec![0usize; g.h + 1];
    // Branch-free (about half the points of a real mask are core, in no pattern a branch
    // predictor learns); the previous pixel's flag, run and run start stay in registers.
    for (r, span) in core_spans.iter_mut().enumerate() {
        row_runs[r] = run_count as usize;
        let row_start = r * g.stride;
        let (mut lo, mut hi) = (usize::MAX, 0);
        let (mut prev_l, mut prev_core, mut prev_run, mut start) = (usize::MAX, false, NO_RUN, 0);
        for &l in &g.at[g.row_at[r]..g.row_at[r + 1]] {
            let l = l as usize;
            let forward: u32 = if K::COUNTS_FORWARD {
                0
            } else if g.words == 1 {
                bits[l].count_ones()
            } else {
                bits[2 * l].count_ones() + bits[2 * l + 1].count_ones()
            };
            let is_core = 1 + (runs[l] + forward) as usize >= mu;
            core[l] = u8::from(is_core);
            let c = l - row_start;
            lo = lo.min(if is_core { c } else { usize::MAX });
            hi = hi.max(if is_core { c + 1 } else { 0 });
            // Joins the run of the pixel before when that one is core and within ε (bit 0).
            let joined = g.row_bit & (prev_l == l - 1) & prev_core & (bits[(l - 1) * g.words] & 1 != 0);
            let run = if joined { prev_run } else { run_count };
            start = if joined { start } else { c };
            run_count += u32::from(is_core & !joined);
            let run = if is_core { run } else { NO_RUN };
            runs[l] = run;
            run_list[if is_core { run as usize } else { spare }] = Run {
                row: r as u32,
                lo: start as u32,
                hi: (c + 1) as u32,
            };
            (prev_l, prev_core, prev_run) = (l, is_core, run);
        }
        *span = (lo, hi);
    }
    row_runs[g.h] = run_count as usize;
    // Pass 2: links between the runs of core neighbours, then those of the wide core points
    // beyond the stencil. The clusters are final after it.
    let sets = MinRootSets::new(run_count as usize);
    link_runs(g, bits, &run_list[..run_count as usize], &row_runs, &sets);
    for &(l, win) in &g.wide {
        if core[l] == 0 {
            continue;
        }
        for q in g.far_window(l, win) {
            if core[q] != 0 && g.d2(l, q) <= eps.eps2(g.zs[l], g.zs[q]) {
                sets.union(runs[l], runs[q]);
            }
        }
    }
    // Each core pixel's run becomes its cluster's representative (the root run).
    for (id, run) in run_list[..run_count as usize].iter().enumerate() {
        let at = run.row as usize * g.stride;
        runs[at + run.lo as usize..at + run.hi as usize].fill(sets.find(id as u32));
    }
    let runs: &[u32] = runs;
    // Pass 3: the nearest core neighbour of the others, for the pixels with a core pixel in their
    // stencil box (`near`: the runs dilated by the box, one bit per pixel, for the sweeps that
    // read it).
    let core: &[u8] = core;
    let near_words = g.stride.div_ceil(64) + 1;
    let near = refill(
        &mut scratch.near,
        if K::READS_NEAR { g.h * near_words } else { 0 },
        0,
    );
    for run in run_list[..run_count as usize].iter().filter(|_| K::READS_NEAR) {
        let (lo, hi, row) = (run.lo as usize, run.hi as usize, run.row as usize);
        let (from, to) = (lo.saturating_sub(g.cu), (hi + g.cu).min(g.stride));
        for row in row.saturating_sub(g.cv)..(row + g.cv + 1).min(g.h) {
            set_bits(&mut near[row * near_words..(row + 1) * near_words], from, to);
        }
    }
    let near: &[u64] = near;
    let cand = refill(&mut scratch.cand, size + TAIL, u64::MAX);
    if run_count > 0 {
        let x = OfferInputs {
            g,
            bits,
            core,
            core_spans: &core_spans,
            near,
            near_words,
            reps: runs,
        };
        for phase in &phases {
            let cw = carve(&mut *cand, g.stride, phase.iter().map(|&(f, _, l)| (f, l)));
            phase
                .par_iter()
                .zip(cw)
                .for_each(|(&(f, e, _), cw)| kernels.offer(&x, (f, e), cw));
        }
    }
    // The wide non-core points: their nearest core neighbour in the stencil (pass 3 may have
    // kept any core neighbour of the cluster instead), then beyond it.
    for &(l, win) in &g.wide {
        if core[l] != 0 {
            continue;
        }
        cand[l] = stencil_nearest(g, bits, core, l);
        for q in g.far_window(l, win) {
            if core[q] == 0 {
                continue;
            }
            let d2 = g.d2(l, q);
            if d2 <= eps.eps2(g.zs[l], g.zs[q]) {
                offer_key(&mut cand[l], d2, q);
            }
        }
    }
    // Labels: clusters are numbered as their first core point is met in selection order, which
    // is buffer order.
    let n = g.at.len();
    let mut labels = vec![Dbscan::NOISE; n];
    let mut is_core = vec![false; n];
    let mut cluster_sizes = Vec::new();
    // Runs are numbered by their first pixel, and a set's root is its lowest run: meeting runs in
    // order numbers clusters by their first core point, and a root is met before its other runs.
    // `run_label[run + 1]` is the cluster of a run, `run_label[0]` (for `NO_RUN + 1`) is noise.
    let mut run_label = vec![Dbscan::NOISE; run_count as usize + 1];
    for run in 0..run_count as usize {
        let root = sets.find(run as u32) as usize;
        if root == run {
            run_label[run + 1] = cluster_sizes.len() as u32;
            cluster_sizes.push(0);
        } else {
            run_label[run + 1] = run_label[root + 1];
        }
    }
    // Branch-free too: a point takes the run of its own pixel when core, of its candidate when
    // it has one, else `NO_RUN` (its own pixel's, as it is not core).
    for (k, &l) in g.at.iter().enumerate() {
        let l = l as usize;
        let is = core[l] != 0;
        let key = cand[l];
        let j = if is || key == u64::MAX {
            l
        } else {
            (key & 0xFFFF_FFFF) as usize
        };
        // A cluster key names the representative run itself.
        let run = if !is && key != u64::MAX && key & CLUSTER_KEY != 0 {
            (key & 0xFFFF_FFFF) as u32
        } else {
            runs[j]
        };
        is_core[k] = is;
        labels[k] = run_label[run.wrapping_add(1) as usize];
    }
    // Sizes by counting labels shifted by one (noise in slot 0), in four interleaved tables so
    // that consecutive equal labels do not wait on each other's increments.
    let mut tables = vec![[0usize; 4]; cluster_sizes.len() + 1];
    let mut quads = labels.chunks_exact(4);
    for q in &mut quads {
        for (lane, &label) in q.iter().enumerate() {
            tables[label.wrapping_add(1) as usize][lane] += 1;
        }
    }
    for &label in quads.remainder() {
        tables[label.wrapping_add(1) as usize][0] += 1;
    }
    for (size, t) in cluster_sizes.iter_mut().zip(&tables[1..]) {
        *size = t.iter().sum();
    }
    Dbscan {
        labels,
        is_core,
        cluster_sizes,
    }
}

/// An instruction set for the band sweeps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tier {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Tier {
    /// The sets this CPU can run, widest first.
    fn available() -> Vec<Self> {
        let mut out = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if Avx512::detect().is_some() {
                out.push(Self::Avx512);
            }
            if Avx2::detect().is_some() {
                out.push(Self::Avx2);
            }
        }
        out.push(Self::Baseline);
        out
    }
}

/// How [`organized`] runs (tests force the paths a small input would not take).
#[derive(Clone, Copy, Default)]
struct Paths {
    /// This instruction set rather than the widest the CPU has (it must be available).
    tier: Option<Tier>,
    /// Bands of rows on rayon's pool even for a small grid.
    bands: bool,
}

/// [`run_grid`] with the widest instruction set this CPU has (or `paths.tier`).
fn run_grid_dispatch<E: PairEps>(
    cloud: &OrganizedCloud,
    sel: &Selection,
    params: &DbscanParams,
    eps: E,
    paths: Paths,
) -> Option<Dbscan> {
    let mut scratch = SCRATCH.with(std::cell::Cell::take);
    let tier = paths.tier.unwrap_or_else(|| Tier::available()[0]);
    let max_offsets = match tier {
        // The AVX-512 and AVX2 sweeps take one hit word per pixel.
        #[cfg(target_arch = "x86_64")]
        Tier::Avx512 | Tier::Avx2 => WORD,
        _ => 2 * WORD,
    };
    let g = Grid::new(
        cloud,
        sel,
        &params.eps,
        max_offsets,
        std::mem::take(&mut scratch.zs),
    );
    if !g.depths_valid {
        scratch.zs = g.zs;
        SCRATCH.with(|cell| cell.set(scratch));
        return None;
    }
    let (mu, bands) = (params.min_points, paths.bands);
    let s = &mut scratch;
    let out = match tier {
        // Both take one hit word per pixel (at most 64 offsets).
        #[cfg(target_arch = "x86_64")]
        Tier::Avx512 if g.words == 1 && Avx512::detect().is_some() => {
            run_grid(&g, eps, mu, Avx512(()), bands, s)
        }
        #[cfg(target_arch = "x86_64")]
        Tier::Avx2 | Tier::Avx512 if g.words == 1 && Avx2::detect().is_some() => {
            run_grid(&g, eps, mu, Avx2(()), bands, s)
        }
        _ => run_grid(&g, eps, mu, Baseline, bands, s),
    };
    scratch.zs = g.zs;
    SCRATCH.with(|cell| cell.set(scratch));
    Some(out)
}

/// DBSCAN on the points of `sel` (a selection of `cloud`), searching only the pixel window that
/// holds every possible neighbour. Returns one entry per selected point, in selection order;
/// the result is identical to [`dbscan_brute_force`] on `sel.points(cloud)`. Large selections
/// run on rayon's pool (see the module docs, "The stencil").
///
/// ```
/// use pickcell::geometry::{OrganizedCloud, dbscan::{DbscanParams, Eps, dbscan_organized}};
/// use pickcell_camera::{DepthImage, Intrinsics};
/// let k = Intrinsics { width: 20, height: 20, fx: 500.0, fy: 500.0, cx: 10.0, cy: 10.0 };
/// // A flat patch at 0.5 m (1 mm pixel spacing) with one far outlier.
/// let mut data = vec![500u16; 400];
/// data[0] = 900;
/// let depth = DepthImage { width: 20, height: 20, data, scale_m: 0.001 };
/// let cloud = OrganizedCloud::from_depth(&depth, &k).unwrap();
/// let params = DbscanParams { eps: Eps::Fixed { eps_m: 0.0025 }, min_points: 10 };
/// let result = dbscan_organized(&cloud, &cloud.select_valid(), &params).unwrap();
/// assert_eq!(result.cluster_sizes, vec![399]);
/// assert_eq!(result.labels[0], pickcell::geometry::Dbscan::NOISE);
/// ```
pub fn dbscan_organized(
    cloud: &OrganizedCloud,
    sel: &Selection,
    params: &DbscanParams,
) -> Result<Dbscan, GeometryError> {
    validate(params)?;
    let n = sel.len();
    let n_max = cloud.points().len();
    // One branch-free pass over the indices finds whether one is out of range or out of order;
    // the grid checks the depths as it reads them. Only then is the error worked out.
    let (mut wrong, mut next) = (false, 0usize);
    for &i in &sel.indices {
        let i = i as usize;
        wrong |= (i >= n_max) | (i < next);
        next = i + 1;
    }
    let refusal = || {
        if let Some(&bad) = sel.indices.iter().find(|&&i| !cloud.is_valid(i as usize)) {
            return GeometryError::BadLength {
                what: "selection (an index is out of range or has no depth)",
                got: bad as usize,
                expected: n_max,
            };
        }
        GeometryError::BadParameter {
            name: "selection indices",
            value: f64::NAN,
            why: "must be strictly increasing",
        }
    };
    if wrong {
        return Err(refusal());
    }
    if n == 0 {
        return Ok(Dbscan {
            labels: Vec::new(),
            is_core: Vec::new(),
            cluster_sizes: Vec::new(),
        });
    }
    organized(cloud, sel, params, Paths::default()).ok_or_else(refusal)
}

/// [`dbscan_organized`] after the indices are checked (in range, increasing, at least one);
/// `None` when a selected point has no depth.
fn organized(cloud: &OrganizedCloud, sel: &Selection, params: &DbscanParams, paths: Paths) -> Option<Dbscan> {
    match params.eps {
        Eps::Fixed { eps_m } => run_grid_dispatch(cloud, sel, params, FixedEps2(eps_m * eps_m), paths),
        Eps::RangeAdaptive { min_m, slope } => {
            run_grid_dispatch(cloud, sel, params, AdaptiveEps { min_m, slope }, paths)
        }
    }
}

#[cfg(test)]
mod tests {
    use pickcell_camera::DepthImage;

    use super::*;
    use crate::geometry::plane::SplitMix64;

    fn unit(rng: &mut SplitMix64) -> f64 {
        (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A random scene: tilted planes (some near grazing), blobs, holes, far and near outliers.
    fn random_cloud(seed: u64, w: u32, h: u32) -> OrganizedCloud {
        let mut rng = SplitMix64::new(seed, 1);
        let k = Intrinsics {
            width: w,
            height: h,
            fx: 400.0 + 300.0 * unit(&mut rng),
            fy: 400.0 + 300.0 * unit(&mut rng),
            cx: f64::from(w) * (0.3 + 0.4 * unit(&mut rng)),
            cy: f64::from(h) * (0.3 + 0.4 * unit(&mut rng)),
        };
        let (z0, gu, gv) = (
            0.3 + 0.5 * unit(&mut rng),
            0.02 * (unit(&mut rng) - 0.5),
            0.02 * (unit(&mut rng) - 0.5),
        );
        let mut data = vec![0u16; (w * h) as usize];
        for v in 0..h {
            for u in 0..w {
                let i = (u + v * w) as usize;
                let r = unit(&mut rng);
                let mut z = z0 + gu * f64::from(u) + gv * f64::from(v);
                if u > w / 2 {
                    z += 0.004; // a step
                }
                z += 0.0008 * (unit(&mut rng) - 0.5);
                if r < 0.1 {
                    continue; // hole
                } else if r < 0.13 {
                    z = 0.2 + 2.0 * unit(&mut rng); // outlier anywhere in range
                }
                data[i] = (z.max(0.01) / 0.0001) as u16;
            }
        }
        let depth = DepthImage {
            width: w,
            height: h,
            data,
            scale_m: 0.0001,
        };
        OrganizedCloud::from_depth(&depth, &k).expect("valid test input")
    }

    fn random_params(rng: &mut SplitMix64, k: &Intrinsics) -> DbscanParams {
        let eps = if unit(rng) < 0.5 {
            Eps::Fixed {
                eps_m: (0.001 + 0.008 * unit(rng)) as f32,
            }
        } else {
            Eps::adaptive_pixels(
                (0.001 + 0.004 * unit(rng)) as f32,
                (1.0 + 6.0 * unit(rng)) as f32,
                k,
            )
        };
        DbscanParams {
            eps,
            min_points: 1 + (unit(rng) * 40.0) as usize,
        }
    }

    #[test]
    fn organized_equals_brute_force_on_seeded_random_scenes() {
        for seed in 0..24u64 {
            let cloud = random_cloud(seed, 48 + (seed as u32 % 5) * 7, 40 + (seed as u32 % 3) * 5);
            let mut rng = SplitMix64::new(seed, 2);
            let keep_ratio = 0.5 + 0.5 * unit(&mut rng);
            let sel = cloud.select_where(|_, _| unit(&mut rng) < keep_ratio);
            let params = random_params(&mut rng, cloud.intrinsics());
            let fast = dbscan_organized(&cloud, &sel, &params).expect("valid test input");
            let slow = dbscan_brute_force(&sel.points(&cloud), &params).expect("valid test input");
            assert_eq!(fast, slow, "seed {seed}, {params:?}");
            // Every instruction set this CPU has, with and without bands (grids this small run
            // on one band by default).
            for tier in Tier::available() {
                for bands in [false, true] {
                    let paths = Paths {
                        tier: Some(tier),
                        bands,
                    };
                    assert_eq!(
                        organized(&cloud, &sel, &params, paths).as_ref(),
                        Some(&slow),
                        "{tier:?}, bands {bands}, seed {seed}"
                    );
                }
            }
        }
    }

    #[test]
    fn random_scenes_exercise_cores_borders_and_several_clusters() {
        // Guard against the equality test passing on trivial results.
        // Guard too that points wider than the stencil (searched on their own) occur.
        // And stencils of two hit words (the portable sweeps only), and AVX-512 stencils (one
        // word) with wide points.
        let (mut borders, mut multi, mut noise, mut wide) = (0, 0, 0, 0);
        let (mut two_words, mut one_word_stencils) = (0, 0);
        for seed in 0..24u64 {
            let cloud = random_cloud(seed, 48 + (seed as u32 % 5) * 7, 40 + (seed as u32 % 3) * 5);
            let mut rng = SplitMix64::new(seed, 2);
            let keep_ratio = 0.5 + 0.5 * unit(&mut rng);
            let sel = cloud.select_where(|_, _| unit(&mut rng) < keep_ratio);
            let params = random_params(&mut rng, cloud.intrinsics());
            let r = dbscan_organized(&cloud, &sel, &params).expect("valid test input");
            let g = Grid::new(&cloud, &sel, &params.eps, 2 * WORD, Vec::new());
            wide += usize::from(!g.wide.is_empty());
            two_words += usize::from(g.words == 2);
            #[cfg(target_arch = "x86_64")]
            {
                let g = Grid::new(&cloud, &sel, &params.eps, WORD, Vec::new());
                one_word_stencils += usize::from(g.offsets.len() > 8 && !g.wide.is_empty());
            }
            borders += r
                .labels
                .iter()
                .zip(&r.is_core)
                .filter(|(l, c)| !**c && **l != Dbscan::NOISE)
                .count();
            multi += usize::from(r.cluster_sizes.len() > 1);
            noise += r.labels.iter().filter(|l| **l == Dbscan::NOISE).count();
        }
        assert!(
            borders > 100 && multi > 3 && noise > 100 && wide > 3,
            "{borders} {multi} {noise} {wide}"
        );
        assert!(
            two_words > 2 && one_word_stencils > 2,
            "{two_words} {one_word_stencils}"
        );
    }

    #[test]
    fn window_bound_holds_for_every_pair_within_reach() {
        // Every pixel pair of steep, grazing and corner geometry: if the points are within R,
        // the offset is inside the window of each of them.
        for seed in 0..6u64 {
            let cloud = random_cloud(100 + seed, 64, 48);
            let k = *cloud.intrinsics();
            let reach = 0.004 + 0.004 * seed as f64;
            let sel = cloud.select_valid();
            let pts = sel.points(&cloud);
            let mut pairs = 0;
            for (a, &ia) in sel.indices.iter().enumerate() {
                let (ua, va) = (ia % 64, ia / 64);
                let win = window_radius(&k, ua, va, pts[a].z, reach);
                for (b, &ib) in sel.indices.iter().enumerate() {
                    if f64::from(dist2(&pts[a], &pts[b])).sqrt() > reach {
                        continue;
                    }
                    pairs += 1;
                    let (ub, vb) = (ib % 64, ib / 64);
                    if let Some((ru, rv)) = win {
                        assert!(ua.abs_diff(ub) <= ru && va.abs_diff(vb) <= rv, "seed {seed}");
                    }
                    if let Some(t) = window_scale(pts[a].z, reach) {
                        let (ax, ay) = (f64::from(pts[a].x / pts[a].z), f64::from(pts[a].y / pts[a].z));
                        let s = t * (1.0 + ax * ax + ay * ay).sqrt();
                        let du = (f64::from(ua) - f64::from(ub)) / k.fx;
                        let dv = (f64::from(va) - f64::from(vb)) / k.fy;
                        assert!(du * du + dv * dv <= s * s, "seed {seed}: ellipse");
                    }
                }
            }
            assert!(pairs > 3 * sel.len(), "{pairs}");
        }
    }

    #[test]
    fn a_point_counts_itself_and_bad_parameters_are_refused() {
        let pts = [Point3::new(0.0f32, 0.0, 1.0), Point3::new(0.1, 0.0, 1.0)];
        let one = DbscanParams {
            eps: Eps::Fixed { eps_m: 0.01 },
            min_points: 1,
        };
        let r = dbscan_brute_force(&pts, &one).expect("valid test input");
        assert_eq!(r.cluster_sizes, vec![1, 1]);
        let two = DbscanParams { min_points: 2, ..one };
        let r = dbscan_brute_force(&pts, &two).expect("valid test input");
        assert!(r.cluster_sizes.is_empty() && r.removal_rate() == 1.0);
        assert!(dbscan_brute_force(&pts, &DbscanParams { min_points: 0, ..one }).is_err());
        let bad = DbscanParams {
            eps: Eps::RangeAdaptive {
                min_m: 0.001,
                slope: 1.5,
            },
            min_points: 3,
        };
        assert!(dbscan_brute_force(&pts, &bad).is_err());
    }

    #[test]
    fn bad_selections_are_refused_with_the_reason() {
        let cloud = random_cloud(7, 40, 30);
        let valid = cloud.select_valid();
        let params = DbscanParams::SEED;
        assert!(dbscan_organized(&cloud, &valid, &params).is_ok());
        let with = |indices: Vec<u32>| Selection {
            indices,
            mask_pixels: 0,
        };
        // Out of range, and a pixel without depth.
        let far = with(vec![valid.indices[0], 40 * 30]);
        assert!(matches!(
            dbscan_organized(&cloud, &far, &params),
            Err(GeometryError::BadLength { got: 1200, .. })
        ));
        let hole = (0..40 * 30u32)
            .find(|&i| !cloud.is_valid(i as usize))
            .expect("the scene has holes");
        // Alone, and among valid points in order (the grid finds it as it reads the depths).
        let mut among: Vec<u32> = valid.indices.iter().copied().filter(|&i| i < hole).collect();
        among.push(hole);
        among.extend(valid.indices.iter().copied().filter(|&i| i > hole));
        for holed in [with(vec![hole]), with(among)] {
            assert!(matches!(
                dbscan_organized(&cloud, &holed, &params),
                Err(GeometryError::BadLength { got, .. }) if got == hole as usize
            ));
        }
        // Repeated, and out of order.
        for indices in [
            vec![valid.indices[0], valid.indices[0]],
            vec![valid.indices[1], valid.indices[0]],
        ] {
            assert!(matches!(
                dbscan_organized(&cloud, &with(indices), &params),
                Err(GeometryError::BadParameter {
                    name: "selection indices",
                    ..
                })
            ));
        }
    }

    #[test]
    fn border_points_go_to_the_nearest_core() {
        // Two collinear runs of cores with one point in the gap, 5 mm from the left run's end
        // and 4.5 mm from the right one's: both are within ε, the right one is nearer.
        let mut pts: Vec<Point3<f32>> = Vec::new();
        for i in 0..11 {
            pts.push(Point3::new(-0.001 * i as f32, 0.0, 1.0));
            pts.push(Point3::new(0.0095 + 0.001 * i as f32, 0.0, 1.0));
        }
        pts.push(Point3::new(0.005, 0.0, 1.0));
        let params = DbscanParams {
            eps: Eps::Fixed { eps_m: 0.0051 },
            min_points: 5,
        };
        let r = dbscan_brute_force(&pts, &params).expect("valid test input");
        assert_eq!(r.cluster_sizes.len(), 2);
        assert!(!r.is_core[22]);
        assert_eq!(r.labels[22], r.labels[1]);
        assert_ne!(r.labels[22], r.labels[0]);
    }
}
