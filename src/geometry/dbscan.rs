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
//! # The stencil
//! Rather than scanning each point's own window, the search tests pixel pairs by **offset**: let
//! `cu, cv` be the largest window half-sizes over the selection (capped at 8 pixels). Every
//! offset `(du, dv)` of the forward half of the `(2 cu + 1) x (2 cv + 1)` box (after the centre in
//! row-major order) is swept over each row at once, `a` pixel against `a + (du, dv)`, as one
//! contiguous run of coordinates (structure of arrays, NaN where nothing is selected, so no test
//! passes there), clipped to the columns where both rows have selected pixels. Each pair at a
//! box offset is thus tested exactly once, whatever the windows; a pair within ε further apart
//! lies in both points' windows (the bound above), so both are "wide" (window beyond the box) and
//! each wide point tests the part of its own window outside the box on its own. The distance
//! test is the exact f32 expression of the definitions, so the sweeps can vectorise without
//! changing any result; they are compiled twice, for the baseline and for AVX2 (chosen at run
//! time; no FMA, which would change the rounding).
//! 1. counts: each run adds its hits to both pixels of the pair (two arrays, so the run's two
//!    sides never alias); a point is core when `1 +` its count reaches μ;
//! 2. clusters: the same sweep, clipped to columns where either side can be core, marks pairs of
//!    core neighbours, which are united in a union-find whose roots are the lowest index of their
//!    set, and keeps for each non-core pixel its nearest core partner on each side of the offset
//!    (smallest squared distance, then lowest index); the two sides are merged at the end.
//!
//! Both sweeps run on rayon's pool in bands of 16 rows (grids of 16 384 pixels or more): a band
//! writes counts and candidates of its own rows and of the `cv` rows below, so the even bands run
//! together, then the odd ones; the union-find is lock-free (a link only ever goes from a root to
//! a lower index, by compare-and-swap). Memory is a few arrays over the selection's bounding
//! rectangle: no neighbour lists. The result depends neither on the thread count nor on the
//! order of work.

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

    /// [`Self::union`], skipped at once when both have the same parent (most pairs met are
    /// already in one set).
    #[inline(always)]
    fn union_quick(&self, a: u32, b: u32) {
        if self.0[a as usize].load(Ordering::Relaxed) != self.0[b as usize].load(Ordering::Relaxed) {
            self.union(a, b);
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
    // `t > 0`, so the cast truncates to the floor; it saturates past u32, where the window covers
    // any image anyway.
    Some(((fu * t) as u32, (fv * t) as u32))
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

/// Largest stencil half-size (columns or rows): a point whose window is wider is searched on its
/// own beyond the stencil (see [`Grid`]).
const CAP: usize = 8;

/// The selection laid out on its bounding rectangle (`w` x `h`, row-major, so buffer order is
/// selection order): coordinates (NaN where not selected, so no distance test passes there), the
/// selection index of each pixel, each row's span of selected columns, and the stencil.
///
/// The stencil is the forward half of a `(2 cu + 1) x (2 cv + 1)` pixel box (offsets after the
/// centre in row-major order), with `cu, cv` the largest window half-sizes of the points, capped at
/// [`CAP`]. Every pair of points at a stencil offset is tested once, whatever their windows.
/// A pair at an offset outside the box lies inside both windows only if both are wider than the
/// box: such "wide" points are searched on their own over the part of their window outside the box.
struct Grid {
    w: usize,
    h: usize,
    cu: usize,
    cv: usize,
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    /// Selection index of each pixel, `u32::MAX` where none.
    index: Vec<u32>,
    /// Buffer index of each selected point.
    at: Vec<u32>,
    /// Per row, the selected columns lie in `lo..hi` (`lo >= hi`: none).
    spans: Vec<(usize, usize)>,
    /// Stencil offsets `(column offset, row offset)`, row offset increasing.
    offsets: Vec<(isize, usize)>,
    /// Wide points: buffer index and window `[c0, c1, r0, r1]`.
    wide: Vec<(usize, [usize; 4])>,
}

impl Grid {
    #[inline(always)]
    fn new(cloud: &OrganizedCloud, sel: &Selection, eps: &Eps) -> Self {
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
        let (w, h) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
        let col_factor: Vec<f64> = (x0..=x1).map(|u| axis_factor(k.fx, k.cx, u)).collect();
        let row_factor: Vec<f64> = (y0..=y1).map(|v| axis_factor(k.fy, k.cy, v)).collect();
        let mut g = Self {
            w,
            h,
            cu: 0,
            cv: 0,
            xs: vec![f32::NAN; w * h],
            ys: vec![f32::NAN; w * h],
            zs: vec![f32::NAN; w * h],
            index: vec![u32::MAX; w * h],
            at: Vec::with_capacity(sel.len()),
            spans: vec![(usize::MAX, 0); h],
            offsets: Vec::new(),
            wide: Vec::new(),
        };
        let pts = cloud.points();
        let mut radii = Vec::with_capacity(sel.len());
        for (s, &i) in sel.indices.iter().enumerate() {
            let (c, r) = ((i % width - x0) as usize, (i / width - y0) as usize);
            let l = c + r * w;
            let p = pts[i as usize];
            (g.xs[l], g.ys[l], g.zs[l]) = (p.x, p.y, p.z);
            g.index[l] = s as u32;
            g.at.push(l as u32);
            let span = &mut g.spans[r];
            *span = (span.0.min(c), span.1.max(c + 1));
            let radius = radius_from_factors(col_factor[c], row_factor[r], p.z, eps.reach(p.z));
            if let Some((ru, rv)) = radius {
                g.cu = g.cu.max(ru as usize);
                g.cv = g.cv.max(rv as usize);
            }
            radii.push(radius);
        }
        // The box half-size `c` (at most the largest radius: offsets past it meet no pair; and
        // past the rectangle) that minimises the estimated work: every stencil offset sweeps the
        // selected row spans; a wide point is searched on its own (scalar, about `WIDE_COST`
        // times a vector lane per pixel) over its window.
        const WIDE_COST: usize = 16;
        let mut wide_area = [0usize; CAP + 2];
        for radius in &radii {
            let (bucket, area) = match *radius {
                Some((ru, rv)) => {
                    let (ru, rv) = (ru as usize, rv as usize);
                    (ru.max(rv).min(CAP + 1), ((2 * ru + 1) * (2 * rv + 1)).min(w * h))
                }
                None => (CAP + 1, w * h),
            };
            wide_area[bucket] += area;
        }
        let swept: usize = g.spans.iter().map(|&(lo, hi)| hi.saturating_sub(lo)).sum();
        let (max_u, max_v) = (g.cu.min(w - 1), g.cv.min(h - 1));
        let best = (0..=CAP)
            .map(|c| {
                let (cu, cv) = (c.min(max_u), c.min(max_v));
                let offsets = cu + cv * (2 * cu + 1);
                let wide: usize = wide_area[c + 1..].iter().sum();
                (offsets * swept + WIDE_COST * wide, c)
            })
            .min()
            .map_or(0, |(_, c)| c);
        g.cu = best.min(max_u);
        g.cv = best.min(max_v);
        for (&l, radius) in g.at.iter().zip(&radii) {
            let (c, r) = (l as usize % w, l as usize / w);
            let win = match *radius {
                Some((ru, rv)) if ru as usize <= g.cu && rv as usize <= g.cv => continue,
                Some((ru, rv)) => [
                    c.saturating_sub(ru as usize),
                    c.saturating_add(ru as usize).min(w - 1),
                    r.saturating_sub(rv as usize),
                    r.saturating_add(rv as usize).min(h - 1),
                ],
                None => [0, w - 1, 0, h - 1],
            };
            g.wide.push((l as usize, win));
        }
        let (cu, cv) = (g.cu as isize, g.cv);
        g.offsets = (1..=cu)
            .map(|du| (du, 0))
            .chain((1..=cv).flat_map(|dv| (-cu..=cu).map(move |du| (du, dv))))
            .collect();
        g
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
        let a = r * self.w + start as usize;
        let delta = (dv * self.w) as isize + du;
        Some((a, delta as usize, (end - start) as usize))
    }

    /// The pixels of a wide point's window outside the stencil box, as buffer indices.
    fn far_window(&self, l: usize, win: [usize; 4]) -> impl Iterator<Item = usize> + '_ {
        let (c, r) = (l % self.w, l / self.w);
        let [c0, c1, r0, r1] = win;
        (r0..=r1).flat_map(move |row| {
            (c0..=c1)
                .filter(move |&col| col.abs_diff(c) > self.cu || row.abs_diff(r) > self.cv)
                .map(move |col| row * self.w + col)
        })
    }

    #[inline(always)]
    fn d2(&self, a: usize, b: usize) -> f32 {
        let (dx, dy, dz) = (
            self.xs[a] - self.xs[b],
            self.ys[a] - self.ys[b],
            self.zs[a] - self.zs[b],
        );
        dx * dx + dy * dy + dz * dz
    }
}

/// Neighbour counts (without the point itself) of the pixels of a stencil run: `fa` gets the hits
/// of the `a` pixels, `fb` those of their partners.
#[inline(always)]
fn count_run<E: PairEps>(g: &Grid, eps: E, a: usize, b: usize, fa: &mut [u32], fb: &mut [u32]) {
    let n = fa.len();
    let (ax, ay, az) = (&g.xs[a..a + n], &g.ys[a..a + n], &g.zs[a..a + n]);
    let (bx, by, bz) = (&g.xs[b..b + n], &g.ys[b..b + n], &g.zs[b..b + n]);
    let fb = &mut fb[..n];
    for i in 0..n {
        let (dx, dy, dz) = (ax[i] - bx[i], ay[i] - by[i], az[i] - bz[i]);
        let d2 = dx * dx + dy * dy + dz * dz;
        let hit = u32::from(d2 <= eps.eps2(az[i], bz[i]));
        fa[i] += hit;
        fb[i] += hit;
    }
}

/// Nearest-core candidates `(squared distance, buffer index)` of one side of a stencil run.
struct Best<'a> {
    d2: &'a mut [f32],
    at: &'a mut [u32],
}

/// Links and border candidates of a stencil run: `links[i]` is set when both pixels are core
/// neighbours; a non-core pixel whose partner is a core neighbour keeps the nearer candidate
/// (ties to the lower buffer index).
#[inline(always)]
fn link_run<E: PairEps>(
    g: &Grid,
    eps: E,
    core: &[u32],
    (a, b): (usize, usize),
    best_a: Best<'_>,
    best_b: Best<'_>,
    links: &mut [u8],
) {
    let n = links.len();
    let (ax, ay, az) = (&g.xs[a..a + n], &g.ys[a..a + n], &g.zs[a..a + n]);
    let (bx, by, bz) = (&g.xs[b..b + n], &g.ys[b..b + n], &g.zs[b..b + n]);
    let (ca, cb) = (&core[a..a + n], &core[b..b + n]);
    let (ad, aj) = (&mut best_a.d2[..n], &mut best_a.at[..n]);
    let (bd, bj) = (&mut best_b.d2[..n], &mut best_b.at[..n]);
    for i in 0..n {
        let (dx, dy, dz) = (ax[i] - bx[i], ay[i] - by[i], az[i] - bz[i]);
        let d2 = dx * dx + dy * dy + dz * dz;
        let hit = d2 <= eps.eps2(az[i], bz[i]);
        let (ka, kb) = (ca[i] != 0, cb[i] != 0);
        links[i] = u8::from(hit & ka & kb);
        let (ja, jb) = ((b + i) as u32, (a + i) as u32);
        let up_a = hit & kb & !ka & ((d2 < ad[i]) | ((d2 == ad[i]) & (ja < aj[i])));
        ad[i] = if up_a { d2 } else { ad[i] };
        aj[i] = if up_a { ja } else { aj[i] };
        let up_b = hit & ka & !kb & ((d2 < bd[i]) | ((d2 == bd[i]) & (jb < bj[i])));
        bd[i] = if up_b { d2 } else { bd[i] };
        bj[i] = if up_b { jb } else { bj[i] };
    }
}

/// Sets `d`, `j` to the candidate `(d2, at)` when it is nearer (ties to the lower index).
#[inline(always)]
fn offer(d: &mut f32, j: &mut u32, d2: f32, at: u32) {
    if d2 < *d || (d2 == *d && at < *j) {
        (*d, *j) = (d2, at);
    }
}

/// Rows per band of the parallel sweeps (at least the stencil's row reach, see [`regions`]).
const BAND_ROWS: usize = 16;
/// Grids with fewer pixels are swept on the calling thread.
const PARALLEL_PIXELS: usize = 16_384;

/// The bands of rows `[first, end)` of a grid and, per phase, the buffer regions they write:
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

/// Pass 1 over rows `[first, end)`: `fwd` and `bwd` hold the rows from `first` on.
#[inline(always)]
fn count_band<E: PairEps>(g: &Grid, eps: E, (first, end): (usize, usize), fwd: &mut [u32], bwd: &mut [u32]) {
    let base = first * g.w;
    for r in first..end {
        for &off in &g.offsets {
            if let Some((a, delta, n)) = g.run(r, off) {
                let (la, lb) = (a - base, a - base + delta);
                count_run(g, eps, a, a + delta, &mut fwd[la..la + n], &mut bwd[lb..lb + n]);
            }
        }
    }
}

/// The read-only inputs of pass 2.
struct LinkInputs<'a> {
    g: &'a Grid,
    core: &'a [u32],
    core_spans: &'a [(usize, usize)],
    sets: &'a MinRootSets,
}

/// Pass 2 over rows `[first, end)`: the candidate arrays hold the rows from `first` on.
#[inline(always)]
fn link_band<E: PairEps>(
    x: &LinkInputs<'_>,
    eps: E,
    (first, end): (usize, usize),
    (ad, aj): (&mut [f32], &mut [u32]),
    (bd, bj): (&mut [f32], &mut [u32]),
) {
    let (g, base) = (x.g, first * x.g.w);
    let mut links = vec![0u8; g.w + 8];
    for r in first..end {
        for &off in &g.offsets {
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
            let c = (a % g.w) as isize;
            let (from, to) = (hull.0.max(c), hull.1.min(c + n as isize));
            if from >= to {
                continue;
            }
            let (a, n) = (a + (from - c) as usize, (to - from) as usize);
            let b = a + delta;
            let (la, lb) = (a - base, b - base);
            let best_a = Best {
                d2: &mut ad[la..la + n],
                at: &mut aj[la..la + n],
            };
            let best_b = Best {
                d2: &mut bd[lb..lb + n],
                at: &mut bj[lb..lb + n],
            };
            link_run(g, eps, x.core, (a, b), best_a, best_b, &mut links[..n]);
            // Eight link bytes (0 or 1) at a time: the multiply gathers their low bits into the
            // top byte.
            // `links` has 8 spare bytes, cleared here, so that every chunk is whole.
            links[n..n + 8].fill(0);
            for (chunk, bytes) in links[..n.div_ceil(8) * 8].chunks_exact(8).enumerate() {
                let mut w8 = [0u8; 8];
                w8.copy_from_slice(bytes);
                let mut bits = u64::from_le_bytes(w8).wrapping_mul(0x0102_0408_1020_4080) >> 56;
                while bits != 0 {
                    let i = 8 * chunk + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    x.sets.union_quick((a + i) as u32, (b + i) as u32);
                }
            }
        }
    }
}

/// The band sweeps compiled for one instruction set.
trait Kernels: Copy + Send + Sync {
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), fwd: &mut [u32], bwd: &mut [u32]);
    fn link<E: PairEps>(
        self,
        x: &LinkInputs<'_>,
        eps: E,
        rows: (usize, usize),
        a: (&mut [f32], &mut [u32]),
        b: (&mut [f32], &mut [u32]),
    );
}

/// The baseline instruction set.
#[derive(Clone, Copy)]
struct Baseline;

impl Kernels for Baseline {
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), fwd: &mut [u32], bwd: &mut [u32]) {
        count_band(g, eps, rows, fwd, bwd)
    }
    fn link<E: PairEps>(
        self,
        x: &LinkInputs<'_>,
        eps: E,
        rows: (usize, usize),
        a: (&mut [f32], &mut [u32]),
        b: (&mut [f32], &mut [u32]),
    ) {
        link_band(x, eps, rows, a, b)
    }
}

/// AVX2 (8-wide runs), only constructed after a run-time check. No FMA: the distances stay
/// bit-identical to the brute force.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx2(());

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    fn detect() -> Option<Self> {
        std::arch::is_x86_feature_detected!("avx2").then_some(Self(()))
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn count_band_avx2<E: PairEps>(g: &Grid, eps: E, rows: (usize, usize), fwd: &mut [u32], bwd: &mut [u32]) {
    count_band(g, eps, rows, fwd, bwd)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn link_band_avx2<E: PairEps>(
    x: &LinkInputs<'_>,
    eps: E,
    rows: (usize, usize),
    a: (&mut [f32], &mut [u32]),
    b: (&mut [f32], &mut [u32]),
) {
    link_band(x, eps, rows, a, b)
}

#[cfg(target_arch = "x86_64")]
impl Kernels for Avx2 {
    fn count<E: PairEps>(self, g: &Grid, eps: E, rows: (usize, usize), fwd: &mut [u32], bwd: &mut [u32]) {
        // SAFETY: `Avx2` exists only where the CPU has AVX2 (`Avx2::detect`).
        unsafe { count_band_avx2(g, eps, rows, fwd, bwd) }
    }
    fn link<E: PairEps>(
        self,
        x: &LinkInputs<'_>,
        eps: E,
        rows: (usize, usize),
        a: (&mut [f32], &mut [u32]),
        b: (&mut [f32], &mut [u32]),
    ) {
        // SAFETY: as above.
        unsafe { link_band_avx2(x, eps, rows, a, b) }
    }
}

/// The whole organized DBSCAN on a grid, with the band sweeps of `kernels`.
fn run_grid<E: PairEps, K: Kernels>(g: &Grid, eps: E, mu: usize, kernels: K, bands: bool) -> Dbscan {
    let size = g.w * g.h;
    let phases = regions(g.h, g.cv, bands || size >= PARALLEL_PIXELS);
    // Pass 1: neighbour counts.
    let (mut fwd, mut bwd) = (vec![0u32; size], vec![0u32; size]);
    for phase in &phases {
        let fw = carve(&mut fwd, g.w, phase.iter().map(|&(f, _, l)| (f, l)));
        let bw = carve(&mut bwd, g.w, phase.iter().map(|&(f, _, l)| (f, l)));
        phase
            .par_iter()
            .zip(fw)
            .zip(bw)
            .for_each(|((&(f, e, _), fw), bw)| kernels.count(g, eps, (f, e), fw, bw));
    }
    for &(l, win) in &g.wide {
        let far = g
            .far_window(l, win)
            .filter(|&q| g.d2(l, q) <= eps.eps2(g.zs[l], g.zs[q]))
            .count();
        fwd[l] += far as u32;
    }
    let mut core = vec![0u32; size];
    // Per row, the core columns lie in `lo..hi` (`lo >= hi`: none).
    let mut core_spans = vec![(usize::MAX, 0); g.h];
    for &l in &g.at {
        let l = l as usize;
        if 1 + fwd[l] as usize + bwd[l] as usize >= mu {
            core[l] = 1;
            let (c, span) = (l % g.w, &mut core_spans[l / g.w]);
            *span = (span.0.min(c), span.1.max(c + 1));
        }
    }
    drop((fwd, bwd));
    // Pass 2: links between core neighbours, nearest core neighbour of the others.
    let sets = MinRootSets::new(size);
    let (mut ad, mut aj) = (vec![f32::INFINITY; size], vec![u32::MAX; size]);
    let (mut bd, mut bj) = (vec![f32::INFINITY; size], vec![u32::MAX; size]);
    {
        let x = LinkInputs {
            g,
            core: &core,
            core_spans: &core_spans,
            sets: &sets,
        };
        for phase in &phases {
            let rows = || phase.iter().map(|&(f, _, l)| (f, l));
            let (ad, aj) = (carve(&mut ad, g.w, rows()), carve(&mut aj, g.w, rows()));
            let (bd, bj) = (carve(&mut bd, g.w, rows()), carve(&mut bj, g.w, rows()));
            phase
                .par_iter()
                .zip(ad.into_par_iter().zip(aj))
                .zip(bd.into_par_iter().zip(bj))
                .for_each(|((&(f, e, _), a), b)| kernels.link(&x, eps, (f, e), a, b));
        }
    }
    for &(l, win) in &g.wide {
        for q in g.far_window(l, win) {
            if core[q] == 0 {
                continue;
            }
            let d2 = g.d2(l, q);
            if d2 <= eps.eps2(g.zs[l], g.zs[q]) {
                if core[l] != 0 {
                    sets.union(l as u32, q as u32);
                } else {
                    offer(&mut ad[l], &mut aj[l], d2, q as u32);
                }
            }
        }
    }
    // Labels: roots are the lowest buffer index of their set, and buffer order is selection
    // order, so meeting roots in order numbers clusters by their lowest core point.
    let n = g.at.len();
    let mut labels = vec![Dbscan::NOISE; n];
    let mut is_core = vec![false; n];
    let mut cluster_sizes = Vec::new();
    for (k, &l) in g.at.iter().enumerate() {
        if core[l as usize] != 0 {
            is_core[k] = true;
            let root = sets.find(l);
            labels[k] = if root == l {
                cluster_sizes.push(0);
                (cluster_sizes.len() - 1) as u32
            } else {
                labels[g.index[root as usize] as usize]
            };
        }
    }
    for (k, &l) in g.at.iter().enumerate() {
        let l = l as usize;
        if core[l] == 0 {
            let (mut d, mut j) = (ad[l], aj[l]);
            offer(&mut d, &mut j, bd[l], bj[l]);
            if j != u32::MAX {
                labels[k] = labels[g.index[j as usize] as usize];
            }
        }
        if labels[k] != Dbscan::NOISE {
            cluster_sizes[labels[k] as usize] += 1;
        }
    }
    Dbscan {
        labels,
        is_core,
        cluster_sizes,
    }
}

/// How [`organized`] runs (tests force the paths a small input would not take).
#[derive(Clone, Copy, Default)]
struct Paths {
    /// The baseline instruction set even where AVX2 is there.
    baseline: bool,
    /// Bands of rows on rayon's pool even for a small grid.
    bands: bool,
}

/// [`run_grid`] with the widest instruction set this CPU has (unless `paths.baseline`).
fn run_grid_dispatch<E: PairEps>(
    cloud: &OrganizedCloud,
    sel: &Selection,
    params: &DbscanParams,
    eps: E,
    paths: Paths,
) -> Dbscan {
    let g = Grid::new(cloud, sel, &params.eps);
    #[cfg(target_arch = "x86_64")]
    if let Some(k) = Avx2::detect().filter(|_| !paths.baseline) {
        return run_grid(&g, eps, params.min_points, k, paths.bands);
    }
    run_grid(&g, eps, params.min_points, Baseline, paths.bands)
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
    Ok(organized(cloud, sel, params, Paths::default()))
}

/// [`dbscan_organized`] after validation.
fn organized(cloud: &OrganizedCloud, sel: &Selection, params: &DbscanParams, paths: Paths) -> Dbscan {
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
            // The other builds and schedules of the kernels too (the default is AVX2 where the
            // CPU has it, and one band for grids this small).
            for baseline in [false, true] {
                let paths = Paths {
                    baseline,
                    bands: true,
                };
                assert_eq!(
                    organized(&cloud, &sel, &params, paths),
                    slow,
                    "bands, seed {seed}"
                );
            }
            let paths = Paths {
                baseline: true,
                bands: false,
            };
            assert_eq!(
                organized(&cloud, &sel, &params, paths),
                slow,
                "baseline, seed {seed}"
            );
        }
    }

    #[test]
    fn random_scenes_exercise_cores_borders_and_several_clusters() {
        // Guard against the equality test passing on trivial results.
        // Guard too that points wider than the stencil (searched on their own) occur.
        let (mut borders, mut multi, mut noise, mut wide) = (0, 0, 0, 0);
        for seed in 0..24u64 {
            let cloud = random_cloud(seed, 48 + (seed as u32 % 5) * 7, 40 + (seed as u32 % 3) * 5);
            let mut rng = SplitMix64::new(seed, 2);
            let keep_ratio = 0.5 + 0.5 * unit(&mut rng);
            let sel = cloud.select_where(|_, _| unit(&mut rng) < keep_ratio);
            let params = random_params(&mut rng, cloud.intrinsics());
            let r = dbscan_organized(&cloud, &sel, &params).expect("valid test input");
            wide += usize::from(!Grid::new(&cloud, &sel, &params.eps).wide.is_empty());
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
