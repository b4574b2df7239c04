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
//! `R` is the largest distance a neighbour of `p` can have: `ε` for a fixed ε; for the adaptive ε,
//! a neighbour `q` has `z_q <= Z + d` and `d <= max(ε0, slope · z_q)`, so either `d <= ε0` or
//! `d <= slope (Z + d)`, i.e. `d <= slope · Z / (1 - slope)` (`slope < 1`; otherwise the whole
//! rectangle is searched). `R` is then inflated by a relative `1e-4` plus `1e-5 m` plus `1e-6 Z`,
//! which covers the f32 rounding of the deprojected points and of the distance test (a few ulps,
//! below `1e-6` relative) so that the real-number argument above holds for the f32 test.
//!
//! Memory is bounded by the selection's bounding rectangle (a few arrays of it) and the
//! selection itself: no neighbour lists are stored. Both passes run in parallel (rayon):
//! 1. core flags: each point counts its neighbours, centre row first, and stops at μ;
//! 2. clusters: each core point unites with the core neighbours in the forward half of its window
//!    (each core pair is met once, from its lower index) in a lock-free union-find whose roots
//!    are always the lowest index of their set; each non-core point looks for its nearest core
//!    neighbour over its whole window.
//!
//! The result depends neither on the thread count nor on the order of work.
//! Rows are read in fixed-width runs over a NaN-padded copy of the selection, so the loops
//! vectorise; pixels of a run beyond the window are tested too, which the bound above makes
//! harmless (none of them can pass).

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use nalgebra::Point3;
use pickcell_camera::Intrinsics;
use rayon::prelude::*;

use super::{GeometryError, OrganizedCloud, Selection};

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
    let z = f64::from(z);
    // The rounding margin of the module docs.
    let r = reach_m * (1.0 + 1e-4) + 1e-5 + 1e-6 * z;
    if z.partial_cmp(&r) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let t = r / (z - r);
    // Past u32 the window covers any image anyway.
    Some((
        (fu * t).floor().min(f64::from(u32::MAX)) as u32,
        (fv * t).floor().min(f64::from(u32::MAX)) as u32,
    ))
}

/// The pair radius as a monomorphised kernel (so the inner loops vectorise); each computes exactly
/// what [`Eps::pair_eps2`] computes.
trait PairEps: Copy + Send + Sync {
    fn eps2(self, za: f32, zb: f32) -> f32;
}

#[derive(Clone, Copy)]
struct FixedEps2(f32);

impl PairEps for FixedEps2 {
    #[inline(always)]
    fn eps2(self, _: f32, _: f32) -> f32 {
        self.0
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
}

/// The selection laid out on its bounding rectangle: coordinates (NaN where not selected, so no
/// distance test passes there), core flags and the selection index of each pixel.
struct Patch {
    w: usize,
    h: usize,
    /// Row stride: `w + RUN`, so that a run of `RUN` pixels starting inside a row never leaves
    /// the buffer; the padding is NaN and never passes a distance test.
    stride: usize,
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    index: Vec<u32>,
    /// Local pixel `(column, row)` of each selected point.
    at: Vec<(u32, u32)>,
    /// [`axis_factor`] of each local column and row.
    col_factor: Vec<f64>,
    row_factor: Vec<f64>,
}

impl Patch {
    fn new(cloud: &OrganizedCloud, sel: &Selection) -> Self {
        let width = cloud.width();
        let k = cloud.intrinsics();
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for &i in &sel.indices {
            let (u, v) = (i % width, i / width);
            x0 = x0.min(u);
            x1 = x1.max(u);
            y0 = y0.min(v);
            y1 = y1.max(v);
        }
        if sel.indices.is_empty() {
            (x0, y0, x1, y1) = (0, 0, 0, 0);
        }
        let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
        let stride = w + RUN;
        let mut patch = Self {
            w,
            h,
            stride,
            xs: vec![f32::NAN; stride * h],
            ys: vec![f32::NAN; stride * h],
            zs: vec![f32::NAN; stride * h],
            index: vec![u32::MAX; stride * h],
            at: Vec::with_capacity(sel.len()),
            col_factor: (x0..x0 + w as u32).map(|u| axis_factor(k.fx, k.cx, u)).collect(),
            row_factor: (y0..y0 + h as u32).map(|v| axis_factor(k.fy, k.cy, v)).collect(),
        };
        let pts = cloud.points();
        for (k, &i) in sel.indices.iter().enumerate() {
            let (lu, lv) = (i % width - x0, i / width - y0);
            let l = lu as usize + lv as usize * stride;
            let p = pts[i as usize];
            patch.xs[l] = p.x;
            patch.ys[l] = p.y;
            patch.zs[l] = p.z;
            patch.index[l] = k as u32;
            patch.at.push((lu, lv));
        }
        patch
    }

    /// Coordinates of selected point `k` and its local pixel index.
    #[inline(always)]
    fn point(&self, k: usize) -> ((f32, f32, f32), usize) {
        let (lu, lv) = self.at[k];
        let l = lu as usize + lv as usize * self.stride;
        ((self.xs[l], self.ys[l], self.zs[l]), l)
    }

    /// Columns `c0..=c1` and rows `r0..=r1` of the window of selected point `k`, clipped to the
    /// patch, as `[c0, c1, r0, r1]`.
    fn window(&self, eps: &Eps, k: usize) -> [usize; 4] {
        let (lu, lv) = self.at[k];
        let z = self.point(k).0.2;
        let (fu, fv) = (self.col_factor[lu as usize], self.row_factor[lv as usize]);
        match radius_from_factors(fu, fv, z, eps.reach(z)) {
            Some((ru, rv)) => [
                (lu as usize).saturating_sub(ru as usize),
                (lu as usize).saturating_add(ru as usize).min(self.w - 1),
                (lv as usize).saturating_sub(rv as usize),
                (lv as usize).saturating_add(rv as usize).min(self.h - 1),
            ],
            None => [0, self.w - 1, 0, self.h - 1],
        }
    }

    /// Hits of `p` (bit `i`: pixel `s + i`) among the `N <= RUN` pixels from local index `s`, which
    /// must start inside a row. Pixels past the window are tested too: by the window bound none
    /// of them can pass, so reading whole runs changes nothing and lets the loop vectorise.
    #[inline(always)]
    fn run_hits<const N: usize, E: PairEps>(&self, eps: E, p: (f32, f32, f32), s: usize) -> u32 {
        let (xs, ys, zs) = (&self.xs[s..s + N], &self.ys[s..s + N], &self.zs[s..s + N]);
        let mut bits = 0u32;
        for i in 0..N {
            let (dx, dy, dz) = (p.0 - xs[i], p.1 - ys[i], p.2 - zs[i]);
            let d2 = dx * dx + dy * dy + dz * dz;
            bits |= u32::from(d2 <= eps.eps2(p.2, zs[i])) << i;
        }
        bits
    }

    /// Hits among the pixels from local index `s` that are still in the window (`left` of
    /// them), with the shortest run that covers them, at most `RUN`.
    #[inline(always)]
    fn hits<E: PairEps>(&self, eps: E, p: (f32, f32, f32), s: usize, left: usize) -> u32 {
        if left <= SHORT_RUN {
            self.run_hits::<SHORT_RUN, E>(eps, p, s)
        } else if left <= MID_RUN {
            self.run_hits::<MID_RUN, E>(eps, p, s)
        } else {
            self.run_hits::<RUN, E>(eps, p, s)
        }
    }

    /// Number of neighbours of `p` among local columns `c0..=c1` of `row`.
    #[inline(always)]
    fn count_row<E: PairEps>(&self, eps: E, p: (f32, f32, f32), row: usize, c0: usize, c1: usize) -> usize {
        let mut n = 0;
        let mut col = c0;
        while col <= c1 {
            n += self
                .hits(eps, p, row * self.stride + col, c1 + 1 - col)
                .count_ones() as usize;
            col += RUN;
        }
        n
    }
}

/// Pixels tested together in the cluster pass before the hits are walked.
const RUN: usize = 16;
/// A shorter run for narrow windows (most windows at seed 1's ε are 7 pixels wide).
const SHORT_RUN: usize = 8;
/// A middle run for windows 9 to 12 pixels wide.
const MID_RUN: usize = 12;

/// Whether the window `[c0, c1, r0, r1]` is small enough for a [`NeighbourBits`] mask.
#[inline(always)]
fn fits_mask(w: &[usize; 4]) -> bool {
    let (cols, rows) = (w[1] - w[0] + 1, w[3] - w[2] + 1);
    cols <= SHORT_RUN.max(RUN) && cols * rows <= 128
}

/// The neighbours of a non-core point as bits of its window (`bit = row offset · columns +
/// column offset`), kept from the core pass so that the cluster pass need not test distances
/// again. Meaningful only for non-core points whose window [`fits_mask`].
type NeighbourBits = u128;

fn core_flags<E: PairEps>(
    patch: &Patch,
    windows: &[[u32; 4]],
    eps: E,
    mu: usize,
) -> (Vec<bool>, Vec<NeighbourBits>) {
    // Centre row first, then outwards, stopping once μ is reached.
    (0..patch.at.len())
        .into_par_iter()
        .with_min_len(256)
        .map(|k| {
            let win = windows[k].map(|x| x as usize);
            let [c0, c1, r0, r1] = win;
            let (p, _) = patch.point(k);
            let lv = patch.at[k].1 as usize;
            if fits_mask(&win) {
                // One run per row; lanes past the window never hit (window bound).
                let cols = c1 - c0 + 1;
                let mut mask: NeighbourBits = 0;
                let mut count = 0;
                let mut row_bits = |row: usize| {
                    let s = row * patch.stride + c0;
                    let bits = patch.hits(eps, p, s, cols);
                    // Lanes past the window never hit (window bound); masked anyway so that a row's
                    // bits cannot spill into the next row's.
                    let bits = bits & (u32::MAX >> (32 - cols));
                    mask |= NeighbourBits::from(bits) << ((row - r0) * cols);
                    bits.count_ones() as usize
                };
                count += row_bits(lv);
                let mut d = 1;
                while count < mu && (lv >= r0 + d || lv + d <= r1) {
                    if lv >= r0 + d {
                        count += row_bits(lv - d);
                    }
                    if lv + d <= r1 {
                        count += row_bits(lv + d);
                    }
                    d += 1;
                }
                (count >= mu, mask)
            } else {
                let run = |row: usize| patch.count_row(eps, p, row, c0, c1);
                let mut count = run(lv);
                let mut d = 1;
                while count < mu && (lv >= r0 + d || lv + d <= r1) {
                    if lv >= r0 + d {
                        count += run(lv - d);
                    }
                    if lv + d <= r1 {
                        count += run(lv + d);
                    }
                    d += 1;
                }
                (count >= mu, 0)
            }
        })
        .unzip()
}

fn link<E: PairEps>(
    patch: &Patch,
    windows: &[[u32; 4]],
    eps: E,
    is_core: &[bool],
    neighbours: &[NeighbourBits],
    sets: &MinRootSets,
    nearest: &NearestCore,
) {
    // Core flags on the patch grid (one byte each), so that runs without a core pixel are skipped
    // before any distance is computed: only core neighbours matter from here on.
    let mut core_grid = vec![0u8; patch.stride * patch.h];
    for (k, &c) in is_core.iter().enumerate() {
        core_grid[patch.point(k).1] = u8::from(c);
    }
    // Bit i set when pixel s + i is core, for the RUN pixels from s (8 bytes at a time: the
    // multiply gathers the low bit of each byte into the top byte).
    let core_bits = |s: usize| {
        let mut bits = 0u32;
        for half in 0..RUN / 8 {
            let mut b = [0u8; 8];
            b.copy_from_slice(&core_grid[s + 8 * half..s + 8 * half + 8]);
            let x = u64::from_le_bytes(b);
            bits |= ((x.wrapping_mul(0x0102_0408_1020_4080) >> 56) as u32) << (8 * half);
        }
        bits
    };
    let hits = |p, s: usize, c1: usize, col: usize| patch.hits(eps, p, s, c1 + 1 - col);
    (0..patch.at.len())
        .into_par_iter()
        .with_min_len(256)
        .for_each(|k| {
            let [c0, c1, r0, r1] = windows[k].map(|x| x as usize);
            let (p, _) = patch.point(k);
            let (lu, lv) = (patch.at[k].0 as usize, patch.at[k].1 as usize);
            if is_core[k] {
                // Core: unions with the core neighbours in the forward half-window (each core
                // pair is met once, from its lower index). The root of k's set so far saves the
                // union when a neighbour is already there.
                let mut root_k = sets.find(k as u32);
                for row in lv..=r1 {
                    let mut col = if row == lv { lu + 1 } else { c0 };
                    while col <= c1 {
                        let s = row * patch.stride + col;
                        let cores = core_bits(s);
                        let mut bits = if cores == 0 {
                            0
                        } else {
                            hits(p, s, c1, col) & cores
                        };
                        while bits != 0 {
                            let j = patch.index[s + bits.trailing_zeros() as usize];
                            bits &= bits - 1;
                            if sets.find(j) != root_k {
                                sets.union(k as u32, j);
                                root_k = sets.find(k as u32);
                            }
                        }
                        col += RUN;
                    }
                }
            } else {
                // Not core: the nearest core neighbour over the whole window, ties to the lowest
                // index; from the neighbour bits of the core pass when the window fits them.
                let mut best: Option<(f32, u32)> = None;
                let mut consider = |i: usize| {
                    let (dx, dy, dz) = (p.0 - patch.xs[i], p.1 - patch.ys[i], p.2 - patch.zs[i]);
                    let d2 = dx * dx + dy * dy + dz * dz;
                    let j = patch.index[i];
                    if best.is_none_or(|(bd, bj)| d2 < bd || (d2 == bd && j < bj)) {
                        best = Some((d2, j));
                    }
                };
                let win = [c0, c1, r0, r1];
                if fits_mask(&win) {
                    let cols = c1 - c0 + 1;
                    let row_mask: NeighbourBits = (1 << cols) - 1;
                    let (mut rest, mut row) = (neighbours[k], r0);
                    while rest != 0 {
                        let mut bits = (rest & row_mask) as u32;
                        while bits != 0 {
                            let i = row * patch.stride + c0 + bits.trailing_zeros() as usize;
                            bits &= bits - 1;
                            if core_grid[i] != 0 {
                                consider(i);
                            }
                        }
                        rest >>= cols;
                        row += 1;
                    }
                }
                for row in r0..=r1 {
                    if fits_mask(&win) {
                        break;
                    }
                    let mut col = c0;
                    while col <= c1 {
                        let s = row * patch.stride + col;
                        let cores = core_bits(s);
                        let mut bits = if cores == 0 {
                            0
                        } else {
                            hits(p, s, c1, col) & cores
                        };
                        while bits != 0 {
                            let i = s + bits.trailing_zeros() as usize;
                            bits &= bits - 1;
                            consider(i);
                        }
                        col += RUN;
                    }
                }
                if let Some((d2, j)) = best {
                    nearest.offer(k as u32, d2, j);
                }
            }
        });
}

/// DBSCAN on the points of `sel` (a selection of `cloud`), searching only the pixel window that
/// holds every possible neighbour. Returns one entry per selected point, in selection order;
/// the result is identical to [`dbscan_brute_force`] on `sel.points(cloud)`. Both passes run
/// on rayon's pool; the result does not depend on the thread count.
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
    if let Some(&bad) = sel.indices.iter().find(|&&i| !cloud.is_valid(i as usize)) {
        return Err(GeometryError::BadLength {
            what: "selection (an index is out of range or has no depth)",
            got: bad as usize,
            expected: n_max,
        });
    }
    if sel.indices.windows(2).any(|w| w[0] >= w[1]) {
        return Err(GeometryError::BadParameter {
            name: "selection indices",
            value: f64::NAN,
            why: "must be strictly increasing",
        });
    }
    if n == 0 {
        return Ok(Dbscan {
            labels: Vec::new(),
            is_core: Vec::new(),
            cluster_sizes: Vec::new(),
        });
    }
    let patch = Patch::new(cloud, sel);
    let eps = params.eps;
    let mu = params.min_points;
    let windows: Vec<[u32; 4]> = (0..n)
        .into_par_iter()
        .with_min_len(1024)
        .map(|k| patch.window(&eps, k).map(|x| x as u32))
        .collect();
    let (is_core, neighbours) = match eps {
        Eps::Fixed { eps_m } => core_flags(&patch, &windows, FixedEps2(eps_m * eps_m), mu),
        Eps::RangeAdaptive { min_m, slope } => core_flags(&patch, &windows, AdaptiveEps { min_m, slope }, mu),
    };
    // Forward half-windows: every neighbour pair is met once, from its lower index (selection
    // order is pixel order).
    let sets = MinRootSets::new(n);
    let nearest = NearestCore::new(n);
    match eps {
        Eps::Fixed { eps_m } => link(
            &patch,
            &windows,
            FixedEps2(eps_m * eps_m),
            &is_core,
            &neighbours,
            &sets,
            &nearest,
        ),
        Eps::RangeAdaptive { min_m, slope } => link(
            &patch,
            &windows,
            AdaptiveEps { min_m, slope },
            &is_core,
            &neighbours,
            &sets,
            &nearest,
        ),
    }
    Ok(finish(is_core, sets, nearest))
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
        }
    }

    #[test]
    fn random_scenes_exercise_cores_borders_and_several_clusters() {
        // Guard against the equality test passing on trivial results.
        let (mut borders, mut multi, mut noise) = (0, 0, 0);
        for seed in 0..24u64 {
            let cloud = random_cloud(seed, 48 + (seed as u32 % 5) * 7, 40 + (seed as u32 % 3) * 5);
            let mut rng = SplitMix64::new(seed, 2);
            let keep_ratio = 0.5 + 0.5 * unit(&mut rng);
            let sel = cloud.select_where(|_, _| unit(&mut rng) < keep_ratio);
            let params = random_params(&mut rng, cloud.intrinsics());
            let r = dbscan_organized(&cloud, &sel, &params).expect("valid test input");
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
            borders > 100 && multi > 3 && noise > 100,
            "{borders} {multi} {noise}"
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
