//! Oriented bounding boxes: the PCA box and a minimal-volume refinement of it.
//!
//! [`Obb::pca`] takes the eigenvectors of the points' covariance as axes and fits the extents to
//! the points. [`Obb::min_volume`] starts from it and, for each of the box's three axes in turn,
//! keeps that axis, projects the points on the plane of the other two and replaces those two by
//! the minimum-area rectangle of the projection (found exactly: one side of that rectangle lies on
//! an edge of the 2D convex hull). The smallest box found becomes the new frame, and the rounds
//! repeat until none shrinks the volume (or, between boxes of the same volume to rounding, such
//! as flat ones, the surface) by more than 1e-6 (at most 4 rounds). A round skips the axis the
//! previous one kept when that rectangle was the only minimal one: keeping it again would give
//! the same box. Above 4096 points the search runs on a deterministic subset (every k-th point
//! plus the extremes along 13 directions of the PCA frame); the final box is then fitted to all
//! points with the axes found, and the PCA box is returned instead if it is not larger. So the
//! result always contains every point and is never larger than the PCA box.
//!
//! Each projection's hull is found by quickhull on the points left after dropping those clearly
//! inside the hull of the vertices of earlier projections' hulls (of a sample, in the first
//! round): those vertices are input points, so the hull is the same as on all the points, and
//! from the second round on only a few percent of the points reach quickhull.
//!
//! # Axis convention
//! Box axes are the columns of `rotation`, sorted by extent, longest first. Signs are fixed so
//! that `axis0 · x̂ >= 0` and `axis1 · ŷ >= 0` (camera x right and y down when the points are in
//! the camera frame) and `axis2 = axis0 × axis1` (right-handed). The description depends only
//! on the box, not on point order, so a still scene keeps its axes from frame to frame, except
//! where two extents are nearly equal or an axis is nearly perpendicular to its reference: there
//! any convention must jump, and the box itself stays the same.

use std::borrow::Cow;

use nalgebra::{Matrix3, Point2, Point3, Rotation3, SymmetricEigen, Vector2, Vector3};

/// Most refinement rounds of [`Obb::min_volume`].
const MAX_ROUNDS: usize = 4;
/// Most points the axis search of [`Obb::min_volume`] looks at (see [`search_subset`]).
const SEARCH_POINTS: usize = 4096;
/// A round must shrink the volume by at least this fraction to be taken (and to go on).
const MIN_GAIN: f64 = 1e-6;

/// An oriented box in the points' frame: `center + rotation · (s ⊙ extents / 2)` for
/// `s ∈ [-1, 1]³`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Centre of the box, metres.
    pub center: Point3<f32>,
    /// Columns are the box axes (see the module docs for their order and signs).
    pub rotation: Rotation3<f32>,
    /// Full edge lengths along the axes, metres, `extents.x >= extents.y >= extents.z`.
    pub extents: Vector3<f32>,
}

/// True when a box of extents `a` beats one of extents `b`: clearly smaller volume, or the same
/// volume (to rounding, 1e-12) and clearly smaller surface, which decides between flat boxes
/// (all of volume 0) and between equally small rectangles of another shape.
fn better(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
    let (va, vb) = (volume(a), volume(b));
    let surface = |e: &Vector3<f64>| e.x * e.y + e.y * e.z + e.z * e.x;
    va < vb * (1.0 - MIN_GAIN) || (va <= vb * (1.0 + 1e-12) && surface(a) < surface(b) * (1.0 - MIN_GAIN))
}

/// Volume of a box of extents `e`.
fn volume(e: &Vector3<f64>) -> f64 {
    e.x * e.y * e.z
}

/// Centre and extents of the box with axes `axes` (columns, orthonormal) around `points`.
fn fit_to_axes(
    points: impl IntoIterator<Item = Vector3<f64>>,
    axes: &Matrix3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let at = axes.transpose();
    for p in points {
        let q = at * p;
        // Plain compares (the coordinates are finite): `f64::min` spends instructions on NaN.
        for j in 0..3 {
            lo[j] = if q[j] < lo[j] { q[j] } else { lo[j] };
            hi[j] = if q[j] > hi[j] { q[j] } else { hi[j] };
        }
    }
    let (lo, hi) = (Vector3::from(lo), Vector3::from(hi));
    (axes * ((lo + hi) * 0.5), hi - lo)
}

/// [`fit_to_axes`] on f32 points.
fn fit_f32_to_axes(points: &[Point3<f32>], axes: &Matrix3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    fit_to_axes(points.iter().map(|p| p.coords.cast::<f64>()), axes)
}

/// Cross product of `a - o` and `b - o`: positive when `o, a, b` turn left.
fn cross(o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    (a - o).perp(&(b - o))
}

/// Convex hull of 2D points: counter-clockwise from the lowest of the leftmost points, no
/// collinear vertices (a point exactly on an edge is not a vertex). Fewer than three points come
/// back as given; identical points as one.
///
/// From [`FILTER_FROM`] points on, the points clearly inside the hull of a sample are dropped
/// first ([`outside_sample_hull`]); that sample hull's vertices are input points, so nothing
/// dropped is a vertex or lies on an edge, and the hull is the same as without the filter.
fn convex_hull(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    if points.len() >= FILTER_FROM
        && let Some(rest) = outside_sample_hull(points)
    {
        return quickhull(&rest);
    }
    quickhull(points)
}

/// Fewest points [`convex_hull`] and [`projected_hull`] filter: below it quickhull alone is as
/// fast.
const FILTER_FROM: usize = 512;
/// Points in the sample of [`outside_sample_hull`], about.
const SAMPLE: usize = 256;
/// Columns of [`InnerBands`].
const COLUMNS: usize = 64;

/// A table that tells, in two compares, that a point is clearly inside a convex polygon (the
/// hull of some of the input points, so clearly inside the hull of them all).
///
/// The polygon's x range is cut into [`COLUMNS`] columns, and each column keeps a band
/// `lo < y < hi` that lies inside the polygon over the column and its two neighbours (the lower
/// chain is convex and the upper one concave, so their bounds over a column are at its ends).
/// A point is inside when it is in its column's band by a margin of 1e-9 of the polygon's size,
/// far above the rounding of the table; the two columns at each end hold no band.
struct InnerBands {
    x0: f64,
    scale: f64,
    band: [(f64, f64); COLUMNS],
}

impl InnerBands {
    /// The table of a hull from [`quickhull`] (counter-clockwise from the leftmost vertex), or
    /// `None` when it has no area.
    fn new(hull: &[Point2<f64>]) -> Option<Self> {
        let m = hull.len();
        if m < 3 {
            return None;
        }
        // The lower chain runs to the rightmost vertex, the upper one back.
        let right = (0..m).max_by(|&i, &j| hull[i].x.total_cmp(&hull[j].x))?;
        let (x0, x1) = (hull[0].x, hull[right].x);
        let size = hull.iter().fold(0.0f64, |s, p| s.max(p.x.abs()).max(p.y.abs()));
        // Also refuses NaN.
        if (x1 - x0).partial_cmp(&(1e-9 * size)) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let margin = 1e-9 * size;
        let width = (x1 - x0) / COLUMNS as f64;
        let upper: Vec<Point2<f64>> = hull[right..].iter().chain(&hull[..1]).rev().copied().collect();
        // A chain's y at the inner column edges x0 + k * width, k = 1..COLUMNS - 1 (x increasing).
        let at_edges = |chain: &[Point2<f64>]| {
            let mut ys = [0.0; COLUMNS + 1];
            let mut e = 0;
            for (k, y) in ys.iter_mut().enumerate().take(COLUMNS).skip(1) {
                let x = x0 + k as f64 * width;
                while e + 2 < chain.len() && chain[e + 1].x < x {
                    e += 1;
                }
                let (a, b) = (chain[e], chain[e + 1]);
                *y = if b.x > a.x {
                    a.y + (x - a.x) / (b.x - a.x) * (b.y - a.y)
                } else {
                    a.y.max(b.y)
                };
            }
            ys
        };
        let (lo_edge, hi_edge) = (at_edges(&hull[..=right]), at_edges(&upper));
        // Column c spans edges c..=c+1; its band holds over columns c-1..=c+1 (edges c-1..=c+2),
        // which covers a point put in a neighbouring column by the rounding of its index.
        let mut band = [(f64::INFINITY, f64::NEG_INFINITY); COLUMNS];
        for (c, b) in band.iter_mut().enumerate().take(COLUMNS - 2).skip(2) {
            let lo = lo_edge[c - 1..=c + 2]
                .iter()
                .fold(f64::NEG_INFINITY, |a, &y| a.max(y));
            let hi = hi_edge[c - 1..=c + 2]
                .iter()
                .fold(f64::INFINITY, |a, &y| a.min(y));
            *b = (lo + margin, hi - margin);
        }
        Some(Self {
            x0,
            scale: 1.0 / width,
            band,
        })
    }

    /// True when `p` is clearly inside the polygon. Out-of-range and NaN columns land in an end
    /// column, which holds no band.
    fn inside(&self, p: &Point2<f64>) -> bool {
        let c = (((p.x - self.x0) * self.scale) as isize).clamp(0, COLUMNS as isize - 1) as usize;
        let (lo, hi) = self.band[c];
        (lo < p.y) & (p.y < hi)
    }
}

/// The points not clearly inside the hull of an evenly spaced sample of them ([`InnerBands`]),
/// or `None` when that hull has no area.
fn outside_sample_hull(points: &[Point2<f64>]) -> Option<Vec<Point2<f64>>> {
    let sample: Vec<Point2<f64>> = points.iter().step_by(points.len() / SAMPLE).copied().collect();
    let bands = InnerBands::new(&quickhull(&sample))?;
    Some(points.iter().filter(|p| !bands.inside(p)).copied().collect())
}

/// The hull of the plane points `(xs[i], ys[i])`, as [`convex_hull`] gives it.
///
/// From [`FILTER_FROM`] points on, the points of `seeds` and `pool` (indices) are hulled first,
/// and the points clearly inside that hull ([`InnerBands`]) are dropped. The hull's vertices join
/// `pool` (`in_pool` marks them): the vertices of one projection's hull are near the hull of the
/// next, so later projections drop nearly every point. `work` is a buffer.
fn projected_hull(
    (xs, ys): (&[f64], &[f64]),
    seeds: &[u32],
    pool: &mut Vec<u32>,
    in_pool: &mut [bool],
    work: &mut Vec<(Point2<f64>, u32)>,
) -> Vec<Point2<f64>> {
    let at = |i: usize| (Point2::new(xs[i], ys[i]), i as u32);
    work.clear();
    let mut filtered = false;
    if xs.len() >= FILTER_FROM {
        work.extend(seeds.iter().chain(pool.iter()).map(|&i| at(i as usize)));
        let inner: Vec<Point2<f64>> = quickhull(work).iter().map(|v| v.0).collect();
        work.clear();
        if let Some(bands) = InnerBands::new(&inner) {
            for (i, (&x, &y)) in xs.iter().zip(ys).enumerate() {
                let p = Point2::new(x, y);
                if !bands.inside(&p) {
                    work.push((p, i as u32));
                }
            }
            filtered = true;
        }
    }
    if !filtered {
        work.extend((0..xs.len()).map(at));
    }
    let hull = quickhull(work);
    for &(_, i) in &hull {
        if !std::mem::replace(&mut in_pool[i as usize], true) {
            pool.push(i);
        }
    }
    hull.iter().map(|v| v.0).collect()
}

/// The coordinates `q · axes.column(j)` of `points`, axis by axis, into `coords` (reused).
fn coordinates(points: &[Vector3<f64>], axes: &Matrix3<f64>, coords: &mut [Vec<f64>; 3]) {
    for (j, c) in coords.iter_mut().enumerate() {
        let axis = axes.column(j).into_owned();
        c.clear();
        c.extend(points.iter().map(|q| q.dot(&axis)));
    }
}

/// A point for [`quickhull`]: a point of the plane, or one with its index.
trait Planar: Copy {
    fn xy(&self) -> Point2<f64>;
}

impl Planar for Point2<f64> {
    fn xy(&self) -> Point2<f64> {
        *self
    }
}

impl Planar for (Point2<f64>, u32) {
    fn xy(&self) -> Point2<f64> {
        self.0
    }
}

/// [`convex_hull`] by quickhull, on every point.
fn quickhull<T: Planar>(points: &[T]) -> Vec<T> {
    if points.len() < 3 {
        return points.to_vec();
    }
    let lex = |a: &Point2<f64>, b: &Point2<f64>| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y));
    let (mut first, mut last) = (points[0], points[0]);
    for p in points {
        if lex(&p.xy(), &first.xy()).is_lt() {
            first = *p;
        }
        if lex(&p.xy(), &last.xy()).is_gt() {
            last = *p;
        }
    }
    let (f, l) = (first.xy(), last.xy());
    if f == l {
        return vec![first];
    }
    // The points below the line first -> last (the lower chain, visited first) from the front
    // of `work`, those above it from the back; the ones on it are not vertices.
    let n = points.len();
    let mut work: Vec<T> = vec![first; n];
    let (below, above) = split_right(points, &mut work, (f, l), (l, f));
    let mut hull = vec![first];
    // Pending work, last first: a chain from `a` to `b` over `work[range]` (the points strictly
    // right of a -> b), or a vertex to emit.
    enum Task<T> {
        Chain(Point2<f64>, Point2<f64>, usize, usize),
        Vertex(T),
    }
    let mut tasks = vec![
        Task::Chain(l, f, n - above, n),
        Task::Vertex(last),
        Task::Chain(f, l, 0, below),
    ];
    let mut scratch: Vec<T> = vec![first; n];
    while let Some(task) = tasks.pop() {
        let (a, b, start, end) = match task {
            Task::Vertex(v) => {
                hull.push(v);
                continue;
            }
            Task::Chain(_, _, start, end) if start == end => continue,
            Task::Chain(a, b, start, end) => (a, b, start, end),
        };
        // The point furthest right of a -> b is a vertex (on a tie the lexicographically lowest,
        // an end of the tied run, so no collinear vertex).
        let mut far = work[start];
        let mut far_cross = cross(&a, &b, &far.xy());
        for p in &work[start + 1..end] {
            let c = cross(&a, &b, &p.xy());
            if c < far_cross || (c == far_cross && lex(&p.xy(), &far.xy()).is_lt()) {
                (far, far_cross) = (*p, c);
            }
        }
        // Right of a -> far, right of far -> b; the points inside the triangle are dropped.
        let fxy = far.xy();
        let len = end - start;
        let (left, right) = split_right(&work[start..end], &mut scratch[..len], (a, fxy), (fxy, b));
        work[start..start + left].copy_from_slice(&scratch[..left]);
        work[start + left..start + left + right].copy_from_slice(&scratch[len - right..len]);
        tasks.push(Task::Chain(fxy, b, start + left, start + left + right));
        tasks.push(Task::Vertex(far));
        tasks.push(Task::Chain(a, fxy, start, start + left));
    }
    hull
}

/// Splits `points` into those strictly right of the line `first` (from `out`'s front) and those
/// strictly right of `second` but not of `first` (from `out`'s back); the counts of both. With no
/// branch on the side (which no predictor learns): every point is written at both ends, and an
/// end only moves on when the point is its.
fn split_right<T: Planar>(
    points: &[T],
    out: &mut [T],
    (a0, b0): (Point2<f64>, Point2<f64>),
    (a1, b1): (Point2<f64>, Point2<f64>),
) -> (usize, usize) {
    let n = out.len();
    debug_assert_eq!(points.len(), n);
    let (mut front, mut back) = (0, 0);
    for p in points {
        let q = p.xy();
        let is_first = cross(&a0, &b0, &q) < 0.0;
        let is_second = !is_first & (cross(&a1, &b1, &q) < 0.0);
        // `front + back` is below the points written so far, so both slots are free (or the
        // same one).
        out[front] = *p;
        out[n - 1 - back] = *p;
        front += usize::from(is_first);
        back += usize::from(is_second);
    }
    (front, back)
}

/// Minimum-area rectangle of 2D points: (unit direction of its first side, area). See
/// [`min_rectangle`].
pub(crate) fn min_area_rectangle(points: &[Point2<f64>]) -> Option<(Vector2<f64>, f64)> {
    min_rectangle(points).map(|r| (r.direction, r.along * r.across))
}

/// A rectangle around 2D points, from [`min_rectangle`].
#[derive(Debug, Clone, Copy)]
struct Rectangle {
    /// Unit direction of its first side.
    direction: Vector2<f64>,
    /// Its length along `direction`.
    along: f64,
    /// Its width across `direction`.
    across: f64,
    /// True when another hull edge gives a rectangle of the same area (to 1e-9) but another
    /// perimeter, which a different choice between equals could have returned.
    tied: bool,
}

/// Relative tolerance of [`Rectangle::tied`].
const TIE: f64 = 1e-9;

/// Minimum-area rectangle of 2D points.
///
/// Exact up to rounding: one side of a minimal rectangle lies on an edge of the convex hull, and
/// every hull edge is tried, the other sides found by rotating calipers (O(h) for h hull
/// vertices after the hull). The first edge wins on a tie. `None` when the points have fewer
/// than three hull vertices (fewer than three distinct points, or all on a line).
fn min_rectangle(points: &[Point2<f64>]) -> Option<Rectangle> {
    hull_rectangle(&convex_hull(points))
}

/// [`min_rectangle`] of the points whose hull (from [`convex_hull`]) is `hull`.
fn hull_rectangle(hull: &[Point2<f64>]) -> Option<Rectangle> {
    let m = hull.len();
    if m < 3 {
        return None;
    }
    let next = |i: usize| if i + 1 == m { 0 } else { i + 1 };
    // Moves caliper `j` forward while the next vertex is further along `dir` (at most once round:
    // rounding cannot make it spin).
    let advance = |j: &mut usize, dir: &Vector2<f64>| {
        for _ in 0..m {
            if (hull[next(*j)] - hull[*j]).dot(dir) > 0.0 {
                *j = next(*j);
            } else {
                break;
            }
        }
    };
    // Calipers: furthest along the edge, furthest from it, furthest back along it. The hull is
    // counter-clockwise and convex, so each only moves forward as the edge turns.
    let (mut ahead, mut across, mut behind) = (1, 1, 1);
    let rectangles: Vec<Rectangle> = (0..m)
        .map(|i| {
            let e = hull[next(i)] - hull[i];
            let d = e / e.norm();
            let n = Vector2::new(-d.y, d.x);
            advance(&mut ahead, &d);
            if i == 0 {
                across = ahead;
            }
            advance(&mut across, &n);
            if i == 0 {
                behind = across;
            }
            advance(&mut behind, &-d);
            let (hi_d, lo_d) = (hull[ahead].coords.dot(&d), hull[behind].coords.dot(&d));
            let hi_n = hull[across].coords.dot(&n);
            let lo_n = hull[i].coords.dot(&n).min(hull[next(i)].coords.dot(&n));
            Rectangle {
                direction: d,
                along: hi_d - lo_d,
                across: hi_n - lo_n,
                tied: false,
            }
        })
        .collect();
    let area = |r: &Rectangle| r.along * r.across;
    let mut best = rectangles[0];
    for r in &rectangles[1..] {
        if area(r) < area(&best) {
            best = *r;
        }
    }
    let perimeter = |r: &Rectangle| r.along + r.across;
    best.tied = rectangles.iter().any(|r| {
        area(r) <= area(&best) * (1.0 + TIE)
            && (perimeter(r) - perimeter(&best)).abs() > TIE * perimeter(&best)
    });
    Some(best)
}

impl Obb {
    /// The PCA box: axes are the eigenvectors of the covariance (f64), extents and centre fitted
    /// to the points. `None` when there are no points or a coordinate is not finite.
    /// One point gives a box of zero extents at that point.
    pub fn pca(points: &[Point3<f32>]) -> Option<Self> {
        let axes = pca_axes(points)?;
        let (center, ext) = fit_f32_to_axes(points, &axes);
        Some(Self::canonical(center, axes, ext))
    }

    /// The minimal-volume refinement of the PCA box (module docs): never larger than
    /// [`Obb::pca`], always containing every point. `None` as for [`Obb::pca`].
    pub fn min_volume(points: &[Point3<f32>]) -> Option<Self> {
        let all = points;
        let pca = pca_axes(all)?;
        let (pca_center, pca_ext) = fit_f32_to_axes(all, &pca);
        let subset = search_subset(all, &pca);
        let points: Vec<Vector3<f64>> = subset.iter().map(|p| p.coords.cast::<f64>()).collect();
        let mut axes = pca;
        let (_, mut ext) = fit_to_axes(points.iter().copied(), &axes);
        // Hull candidates for the projections (see `projected_hull`): an even sample for the
        // first round, then the vertices of every hull found.
        let seeds: Vec<u32> = (0..points.len() as u32)
            .step_by((points.len() / SAMPLE).max(1))
            .collect();
        let (mut pool, mut in_pool) = (Vec::new(), vec![false; points.len()]);
        let mut work = Vec::with_capacity(points.len());
        // The points' coordinates along each axis of the round's frame: the planes of its
        // candidates are pairs of them.
        let mut coords: [Vec<f64>; 3] = Default::default();
        // The axis the last round's winner kept, when the other two bound the only minimal
        // rectangle of the projection on their plane: keeping it again gives the same box.
        let mut kept: Option<usize> = None;
        for round in 0..MAX_ROUNDS {
            // Every other axis of this round's frame is kept in turn; the best candidate wins,
            // the lowest `keep` on a tie.
            let base = axes;
            let mut best: Option<(Matrix3<f64>, Vector3<f64>, Option<usize>)> = None;
            coordinates(&points, &base, &mut coords);
            for keep in (0..3).filter(|&k| kept != Some(k)) {
                let (a, b) = ((keep + 1) % 3, (keep + 2) % 3);
                let (ua, ub) = (base.column(a).into_owned(), base.column(b).into_owned());
                let seeds: &[u32] = if round == 0 { &seeds } else { &[] };
                let hull = projected_hull(
                    (&coords[a], &coords[b]),
                    seeds,
                    &mut pool,
                    &mut in_pool,
                    &mut work,
                );
                let Some(rect) = hull_rectangle(&hull) else {
                    continue;
                };
                let d = rect.direction;
                let new_a = (ua * d.x + ub * d.y).normalize();
                let new_b = base.column(keep).cross(&new_a);
                let mut cand = base;
                cand.set_column(a, &new_a);
                cand.set_column(b, &new_b);
                // The rectangle bounds the points along the new axes (to rounding), and the
                // kept axis keeps its extent: no need to refit.
                let mut e = ext;
                (e[a], e[b]) = (rect.along, rect.across);
                if best.as_ref().is_none_or(|(_, b, _)| better(&e, b)) {
                    // Keeping this axis again would find the same rectangle, unless another
                    // one of the same area (and another shape) could come first.
                    best = Some((cand, e, (!rect.tied).then_some(keep)));
                }
            }
            match best {
                Some((cand, e, keep)) if better(&e, &ext) => (axes, ext, kept) = (cand, e, keep),
                _ => break,
            }
        }
        // The axes were chosen on the subset: fit the box to every point, and keep the PCA box
        // if that is not smaller (nor larger by the rounding `better` allows).
        let (center, ext) = fit_f32_to_axes(all, &axes);
        Some(if better(&ext, &pca_ext) && volume(&ext) <= volume(&pca_ext) {
            Self::canonical(center, axes, ext)
        } else {
            Self::canonical(pca_center, pca, pca_ext)
        })
    }

    /// Sorts the axes by extent (longest first), fixes their signs (module docs) and builds the box.
    pub(crate) fn canonical(center: Vector3<f64>, axes: Matrix3<f64>, ext: Vector3<f64>) -> Self {
        let mut order = [0usize, 1, 2];
        order.sort_by(|&i, &j| ext[j].total_cmp(&ext[i]));
        let mut a0 = axes.column(order[0]).into_owned();
        let mut a1 = axes.column(order[1]).into_owned();
        if a0.x < 0.0 {
            a0 = -a0;
        }
        if a1.y < 0.0 {
            a1 = -a1;
        }
        let a2 = a0.cross(&a1);
        let m = Matrix3::from_columns(&[a0, a1, a2]).cast::<f32>();
        Self {
            center: Point3::from(center.cast::<f32>()),
            rotation: Rotation3::from_matrix_unchecked(m),
            extents: Vector3::new(ext[order[0]], ext[order[1]], ext[order[2]]).cast::<f32>(),
        }
    }

    /// Volume, cubic metres.
    pub fn volume(&self) -> f32 {
        self.extents.x * self.extents.y * self.extents.z
    }

    /// The eight corners: bit `i` of the corner index picks the + side of axis `i`.
    pub fn corners(&self) -> [Point3<f32>; 8] {
        let h = self.extents * 0.5;
        std::array::from_fn(|k| {
            let s = Vector3::new(
                if k & 1 != 0 { h.x } else { -h.x },
                if k & 2 != 0 { h.y } else { -h.y },
                if k & 4 != 0 { h.z } else { -h.z },
            );
            self.center + self.rotation * s
        })
    }

    /// True when `p` is inside the box grown by `tolerance_m` on every side.
    pub fn contains(&self, p: &Point3<f32>, tolerance_m: f32) -> bool {
        let q = self.rotation.inverse_transform_vector(&(p - self.center));
        let h = self.extents * 0.5;
        (0..3).all(|i| q[i].abs() <= h[i] + tolerance_m)
    }

    /// Unit axis `i` (0 longest, 2 shortest) as a vector.
    pub fn axis(&self, i: usize) -> Vector3<f32> {
        self.rotation.matrix().column(i).into_owned()
    }
}

/// The points the axis search of [`Obb::min_volume`] runs on: all of them up to
/// [`SEARCH_POINTS`], else every `⌈n / SEARCH_POINTS⌉`-th point plus the extreme points along 13
/// directions of the PCA frame (its axes, face diagonals and body diagonals, both ways), which
/// hold the corners of a box-like cloud.
fn search_subset<'a>(points: &'a [Point3<f32>], axes: &Matrix3<f64>) -> Cow<'a, [Point3<f32>]> {
    if points.len() <= SEARCH_POINTS {
        return Cow::Borrowed(points);
    }
    let stride = points.len().div_ceil(SEARCH_POINTS);
    let mut out: Vec<Point3<f32>> = points.iter().step_by(stride).copied().collect();
    // Each point's coordinates (a, b, c) in the PCA frame once; the 13 directions' projections
    // are then sums: a, b, c, a ± b, a ± c, b ± c, a + b ± c, a - b ± c.
    const DIRS: usize = 13;
    // Indices as f64 (exact below 2^53) so that values and indices move together, lane by lane,
    // with no branch: the compiler keeps the 26 extremes in vector registers.
    let (mut lo, mut lo_at) = ([f64::INFINITY; DIRS], [0.0f64; DIRS]);
    let (mut hi, mut hi_at) = ([f64::NEG_INFINITY; DIRS], [0.0f64; DIRS]);
    let at = axes.transpose();
    for (n, p) in points.iter().enumerate() {
        let q = at * p.coords.cast::<f64>();
        let (a, b, c) = (q.x, q.y, q.z);
        let (ab, a_b) = (a + b, a - b);
        let t = [
            a,
            b,
            c,
            ab,
            a_b,
            a + c,
            a - c,
            b + c,
            b - c,
            ab + c,
            ab - c,
            a_b + c,
            a_b - c,
        ];
        let nf = n as f64;
        // The first point wins a tie, as the comparisons are strict.
        for m in 0..DIRS {
            let below = t[m] < lo[m];
            lo[m] = if below { t[m] } else { lo[m] };
            lo_at[m] = if below { nf } else { lo_at[m] };
            let above = t[m] > hi[m];
            hi[m] = if above { t[m] } else { hi[m] };
            hi_at[m] = if above { nf } else { hi_at[m] };
        }
    }
    out.extend(lo_at.iter().chain(&hi_at).map(|&n| points[n as usize]));
    Cow::Owned(out)
}

/// Eigenvectors of the covariance as orthonormal, right-handed columns.
fn pca_axes(points: &[Point3<f32>]) -> Option<Matrix3<f64>> {
    if points.is_empty() {
        return None;
    }
    let mut sum = Vector3::<f64>::zeros();
    for p in points {
        sum += p.coords.cast::<f64>();
    }
    // A sum of finite f32 values cannot overflow an f64: it is finite exactly when they all are.
    if !sum.iter().all(|v| v.is_finite()) {
        return None;
    }
    let n = points.len() as f64;
    let c = sum / n;
    // The six distinct entries of the sum of outer products d dᵀ.
    let (mut xx, mut xy, mut xz, mut yy, mut yz, mut zz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let d = p.coords.cast::<f64>() - c;
        xx += d.x * d.x;
        xy += d.x * d.y;
        xz += d.x * d.z;
        yy += d.y * d.y;
        yz += d.y * d.z;
        zz += d.z * d.z;
    }
    let cov = Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz);
    let eig = SymmetricEigen::new(cov / n);
    let mut axes = eig.eigenvectors;
    // Re-orthonormalise (eigen solvers return orthogonal vectors to rounding) and make it a rotation.
    let a0 = axes.column(0).normalize();
    let a1 = (axes.column(1) - a0 * a0.dot(&axes.column(1))).normalize();
    let a2 = a0.cross(&a1);
    axes = Matrix3::from_columns(&[a0, a1, a2]);
    axes.iter().all(|v| v.is_finite()).then_some(axes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::plane::SplitMix64;

    fn unit(rng: &mut SplitMix64) -> f32 {
        (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    fn random_rotation(rng: &mut SplitMix64) -> Rotation3<f32> {
        let axis = Vector3::new(unit(rng) - 0.5, unit(rng) - 0.5, unit(rng) - 0.5);
        Rotation3::from_scaled_axis(axis.normalize() * (unit(rng) * std::f32::consts::PI))
    }

    /// Points on the faces of a box (with its corners), random pose.
    fn box_points(rng: &mut SplitMix64, ext: Vector3<f32>, n: usize) -> (Vec<Point3<f32>>, Obb) {
        let rot = random_rotation(rng);
        let center = Point3::new(unit(rng) - 0.5, unit(rng) - 0.5, 0.5 + unit(rng));
        let truth = Obb {
            center,
            rotation: rot,
            extents: ext,
        };
        let mut pts: Vec<Point3<f32>> = truth.corners().to_vec();
        for _ in 0..n {
            let face = (rng.next_u64() % 6) as usize;
            let mut s = Vector3::new(
                unit(rng) * 2.0 - 1.0,
                unit(rng) * 2.0 - 1.0,
                unit(rng) * 2.0 - 1.0,
            );
            s[face / 2] = if face.is_multiple_of(2) { -1.0 } else { 1.0 };
            pts.push(center + rot * s.component_mul(&(ext * 0.5)));
        }
        (pts, truth)
    }

    #[test]
    fn min_volume_recovers_a_posed_box() {
        let mut rng = SplitMix64::new(5, 0);
        for trial in 0..20 {
            let ext = Vector3::new(0.2 + 0.1 * unit(&mut rng), 0.12, 0.03 + 0.05 * unit(&mut rng));
            let (pts, truth) = box_points(&mut rng, ext, 3000);
            let b = Obb::min_volume(&pts).expect("box");
            // Tolerances: 0.1 mm on centre and extents, 1e-3 on axis directions (up to sign).
            assert!((b.center - truth.center).norm() < 1e-4, "trial {trial}");
            assert!(
                (b.extents - truth.extents).norm() < 1e-4,
                "trial {trial}: {:?}",
                b.extents
            );
            for i in 0..3 {
                let t = truth.rotation.matrix().column(i).into_owned();
                assert!(b.axis(i).dot(&t).abs() > 1.0 - 1e-3, "trial {trial} axis {i}");
            }
            let pca = Obb::pca(&pts).expect("box");
            assert!(b.volume() <= pca.volume() * (1.0 + 1e-5));
            assert!(pts.iter().all(|p| b.contains(p, 1e-5) && pca.contains(p, 1e-5)));
        }
    }

    #[test]
    fn min_volume_beats_a_misled_pca_and_contains_everything() {
        // A flat box whose points crowd along a diagonal band: PCA tilts, the refinement does not.
        let mut rng = SplitMix64::new(9, 0);
        let mut improved = 0;
        for _ in 0..10 {
            let ext = Vector3::new(0.2, 0.15, 0.02);
            let (mut pts, truth) = box_points(&mut rng, ext, 200);
            for _ in 0..3000 {
                let t = unit(&mut rng) * 2.0 - 1.0;
                let s = Vector3::new(
                    t,
                    t * 0.9 + (unit(&mut rng) - 0.5) * 0.1,
                    unit(&mut rng) * 2.0 - 1.0,
                );
                pts.push(truth.center + truth.rotation * s.component_mul(&(ext * 0.5)));
            }
            let (pca, min) = (Obb::pca(&pts).expect("box"), Obb::min_volume(&pts).expect("box"));
            assert!(min.volume() <= pca.volume() * (1.0 + 1e-6));
            assert!(
                (min.volume() - truth.volume()).abs() < 1e-3 * truth.volume() + 1e-9,
                "{} {} {}",
                min.volume(),
                truth.volume(),
                pca.volume()
            );
            assert!(pts.iter().all(|p| min.contains(p, 1e-5)));
            improved += usize::from(min.volume() < 0.95 * pca.volume());
        }
        assert!(improved >= 8, "PCA should be visibly worse here ({improved}/10)");
    }

    #[test]
    fn axes_are_canonical_under_shuffles_and_small_noise() {
        let mut rng = SplitMix64::new(11, 0);
        let (pts, _) = box_points(&mut rng, Vector3::new(0.25, 0.1, 0.05), 2000);
        let reference = Obb::min_volume(&pts).expect("box");
        let r = reference.rotation.matrix();
        assert!(r.column(0).x >= 0.0 && r.column(1).y >= 0.0);
        assert!((r.determinant() - 1.0).abs() < 1e-4);
        assert!(reference.extents.x >= reference.extents.y && reference.extents.y >= reference.extents.z);
        for trial in 0..10u64 {
            let mut shuffled = pts.clone();
            let mut r2 = SplitMix64::new(trial, 3);
            for i in (1..shuffled.len()).rev() {
                shuffled.swap(i, r2.below(i + 1));
            }
            for p in &mut shuffled {
                *p += Vector3::new(unit(&mut r2) - 0.5, unit(&mut r2) - 0.5, unit(&mut r2) - 0.5) * 2e-4;
            }
            for b in [
                Obb::min_volume(&shuffled).expect("box"),
                Obb::pca(&shuffled).expect("box"),
            ] {
                for i in 0..3 {
                    assert!(
                        b.axis(i).dot(&reference.axis(i)) > 0.99,
                        "trial {trial} axis {i} flipped"
                    );
                }
                assert!((b.center - reference.center).norm() < 1e-3);
            }
        }
    }

    #[test]
    fn corners_volume_and_degenerate_input() {
        let b = Obb {
            center: Point3::new(1.0, 2.0, 3.0),
            rotation: Rotation3::from_euler_angles(0.3, -0.2, 1.0),
            extents: Vector3::new(0.4, 0.2, 0.1),
        };
        assert!((b.volume() - 0.008).abs() < 1e-7);
        let refit = Obb::min_volume(&b.corners()).expect("box");
        assert!((refit.volume() - b.volume()).abs() < 1e-6);
        assert!(b.corners().iter().all(|c| b.contains(c, 1e-6)));
        assert!(!b.contains(&Point3::new(1.0, 2.0, 3.2), 0.0));
        assert!(Obb::pca(&[]).is_none());
        assert!(Obb::min_volume(&[Point3::new(f32::NAN, 0.0, 0.0)]).is_none());
        let (inf, ninf) = (f32::INFINITY, f32::NEG_INFINITY);
        assert!(Obb::pca(&[Point3::new(0.1, 0.2, 0.3), Point3::new(0.0, inf, 0.0)]).is_none());
        assert!(Obb::min_volume(&[Point3::new(inf, 0.0, 0.0), Point3::new(ninf, 0.0, 0.0)]).is_none());
        let one = Obb::min_volume(&[Point3::new(0.1, 0.2, 0.3)]).expect("box");
        assert_eq!(one.volume(), 0.0);
        let line: Vec<_> = (0..10).map(|i| Point3::new(i as f32 * 0.01, 0.0, 1.0)).collect();
        let l = Obb::min_volume(&line).expect("box");
        assert!((l.extents.x - 0.09).abs() < 1e-6 && l.extents.y < 1e-6);
    }

    /// Seeded 2D point sets of the shapes the hull and rectangle code meet: clouds in rotated
    /// rectangles (near the frame's scale: 0.5 m off the origin, a few cm wide), disks, rings
    /// (many hull vertices), small sets, grids (collinear points, exact ties), duplicates.
    fn planar_sets() -> Vec<Vec<Point2<f64>>> {
        let mut rng = SplitMix64::new(21, 0);
        let mut u = move || f64::from(unit(&mut rng));
        let mut sets = Vec::new();
        for trial in 0..200 {
            let n = [3, 4, 5, 8, 20, 100, 1000][trial % 7];
            let (cx, cy) = (0.5 * u() - 0.25, 0.5 + 0.1 * u());
            let (w, h) = (0.01 + 0.2 * u(), 0.001 + 0.1 * u());
            let angle = u() * std::f64::consts::TAU;
            let (s, c) = angle.sin_cos();
            let shape = trial % 4;
            let pts = (0..n)
                .map(|_| {
                    let (a, b) = match shape {
                        0 => (u() - 0.5, u() - 0.5),
                        1 | 2 => {
                            let t = u() * std::f64::consts::TAU;
                            let r = if shape == 1 { u().sqrt() } else { 1.0 };
                            (0.5 * r * t.cos(), 0.5 * r * t.sin())
                        }
                        _ => ((u() * 6.0).floor() / 5.0 - 0.5, (u() * 4.0).floor() / 3.0 - 0.5),
                    };
                    let (a, b) = (a * w, b * h);
                    Point2::new(cx + c * a - s * b, cy + s * a + c * b)
                })
                .collect::<Vec<_>>();
            sets.push(pts);
        }
        // Duplicates, a line, a square's corners, too few points.
        let sq = [
            (0.0, 0.0),
            (1.0, 0.0),
            (1.0, 1.0),
            (0.0, 1.0),
            (0.5, 0.5),
            (1.0, 0.0),
        ];
        sets.push(sq.iter().map(|&(x, y)| Point2::new(x, y)).collect());
        sets.push((0..10).map(|i| Point2::new(0.1 * f64::from(i), 0.5)).collect());
        sets.push(vec![Point2::new(0.3, 0.2); 5]);
        sets.push(vec![Point2::new(0.3, 0.2), Point2::new(0.1, 0.0)]);
        sets
    }

    /// Monotone chain on every point, without the octagon filter.
    fn hull_brute_force(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
        let mut sorted = points.to_vec();
        sorted.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        sorted.dedup();
        if sorted.len() < 3 {
            return sorted;
        }
        let mut hull: Vec<Point2<f64>> = Vec::new();
        for pass in 0..2 {
            let start = hull.len();
            let order: Vec<Point2<f64>> = if pass == 0 {
                sorted.clone()
            } else {
                sorted.iter().rev().copied().collect()
            };
            for p in &order {
                while hull.len() >= start + 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0
                {
                    hull.pop();
                }
                hull.push(*p);
            }
            hull.pop();
        }
        hull
    }

    /// Every hull edge against every point: (direction of the smallest rectangle, its area).
    fn min_area_rectangle_brute_force(points: &[Point2<f64>]) -> Option<(Vector2<f64>, f64)> {
        let hull = hull_brute_force(points);
        if hull.len() < 3 {
            return None;
        }
        (0..hull.len())
            .map(|i| {
                let d = (hull[(i + 1) % hull.len()] - hull[i]).normalize();
                (d, rectangle_area(points, &d))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Extent of `points` along unit `dir`.
    fn span(points: &[Point2<f64>], dir: &Vector2<f64>) -> f64 {
        let t = points.iter().map(|p| p.coords.dot(dir));
        t.clone().fold(f64::NEG_INFINITY, f64::max) - t.fold(f64::INFINITY, f64::min)
    }

    /// Area of the rectangle around `points` with a side along unit `d`.
    fn rectangle_area(points: &[Point2<f64>], d: &Vector2<f64>) -> f64 {
        span(points, d) * span(points, &Vector2::new(-d.y, d.x))
    }

    #[test]
    fn convex_hull_matches_the_unfiltered_monotone_chain() {
        for (k, pts) in planar_sets().iter().enumerate() {
            let (fast, slow) = (convex_hull(pts), hull_brute_force(pts));
            // Below three vertices (no area) the filter may drop the coincident rest.
            if slow.len() < 3 {
                assert!(fast.len() < 3, "set {k}");
            } else {
                assert_eq!(fast, slow, "set {k}");
            }
        }
    }

    #[test]
    fn projected_hulls_with_a_growing_pool_match_the_unfiltered_monotone_chain() {
        // Seeded clouds of the shapes min_volume meets (box surfaces, solid blobs, thin noisy
        // shells, a plane), projected on a sequence of random planes as the rounds do: the hull
        // from the pooled filter is the hull of all projections, vertex for vertex.
        let mut rng = SplitMix64::new(33, 0);
        for trial in 0..24 {
            let n = [600, 2000, 5000][trial % 3];
            let pts: Vec<Vector3<f64>> = match trial % 4 {
                0 => box_points(&mut rng, Vector3::new(0.2, 0.1, 0.03), n).0,
                1 => (0..n)
                    .map(|_| Point3::new(unit(&mut rng), unit(&mut rng), unit(&mut rng)) * 0.1)
                    .collect(),
                2 => (0..n)
                    .map(|_| {
                        let t = unit(&mut rng) * std::f32::consts::PI;
                        let r = 0.033 + 0.001 * unit(&mut rng);
                        Point3::new(r * t.cos(), r * t.sin() + 0.5, 0.1 * unit(&mut rng))
                    })
                    .collect(),
                _ => (0..n)
                    .map(|_| Point3::new(unit(&mut rng) * 0.1, unit(&mut rng) * 0.05, 0.6))
                    .collect(),
            }
            .iter()
            .map(|p| p.coords.cast::<f64>())
            .collect();
            let seeds: Vec<u32> = (0..pts.len() as u32).step_by(pts.len() / SAMPLE).collect();
            let (mut pool, mut in_pool, mut work) = (Vec::new(), vec![false; pts.len()], Vec::new());
            for plane in 0..9 {
                let frame = random_rotation(&mut rng).matrix().cast::<f64>();
                let (ua, ub) = (frame.column(0).into_owned(), frame.column(1).into_owned());
                let seeds: &[u32] = if plane < 3 { &seeds } else { &[] };
                let xs: Vec<f64> = pts.iter().map(|q| q.dot(&ua)).collect();
                let ys: Vec<f64> = pts.iter().map(|q| q.dot(&ub)).collect();
                let fast = projected_hull((&xs, &ys), seeds, &mut pool, &mut in_pool, &mut work);
                let all: Vec<Point2<f64>> = pts.iter().map(|q| Point2::new(q.dot(&ua), q.dot(&ub))).collect();
                let slow = hull_brute_force(&all);
                if slow.len() < 3 {
                    assert!(fast.len() < 3, "trial {trial} plane {plane}");
                } else {
                    assert_eq!(fast, slow, "trial {trial} plane {plane}");
                }
                // The filter ran and dropped points, on the solid shapes at least (a shell seen
                // edge-on is a thin arc: all of it lies near its hull).
                if trial % 4 < 2 {
                    assert!(
                        work.len() < pts.len() / 2,
                        "trial {trial} plane {plane}: {}",
                        work.len()
                    );
                }
            }
        }
    }

    #[test]
    fn min_area_rectangle_matches_every_hull_edge_brute_force() {
        // Tolerance: 1e-12 of the area (rounding in the projections), plus 1e-18 m² for sets
        // that are nearly flat.
        for (k, pts) in planar_sets().iter().enumerate() {
            let (fast, slow) = (min_area_rectangle(pts), min_area_rectangle_brute_force(pts));
            assert_eq!(fast.is_some(), slow.is_some(), "set {k}");
            let (Some((d, area)), Some((_, truth))) = (fast, slow) else {
                continue;
            };
            let tol = 1e-12 * truth + 1e-18;
            assert!((area - truth).abs() <= tol, "set {k}: {area} vs {truth}");
            // The direction returned gives that area on all the points, and the sides are the
            // points' extents along and across it (to 1e-12 of the set's size).
            assert!((d.norm() - 1.0).abs() < 1e-12, "set {k}");
            assert!((rectangle_area(pts, &d) - truth).abs() <= tol, "set {k}");
            let Rectangle { along, across, .. } = min_rectangle(pts).expect("as above");
            let n = Vector2::new(-d.y, d.x);
            let size = span(pts, &Vector2::x()) + span(pts, &Vector2::y());
            assert!((along - span(pts, &d)).abs() <= 1e-12 * size, "set {k}");
            assert!((across - span(pts, &n)).abs() <= 1e-12 * size, "set {k}");
        }
    }

    #[test]
    fn min_rectangle_flags_equal_areas_of_another_shape() {
        let pts = |v: &[(f64, f64)]| v.iter().map(|&(x, y)| Point2::new(x, y)).collect::<Vec<_>>();
        // Every side of an acute triangle gives a rectangle of twice its area, each of its own shape.
        let triangle = min_rectangle(&pts(&[(0.0, 0.0), (0.3, 0.05), (0.12, 0.2)])).expect("a triangle");
        assert!(triangle.tied);
        // A rectangle's opposite sides give the same rectangle: no tie.
        let rectangle = pts(&[(0.0, 0.0), (0.3, 0.1), (0.25, 0.25), (-0.05, 0.15), (0.1, 0.1)]);
        let r = min_rectangle(&rectangle).expect("a rectangle");
        assert!(!r.tied, "{r:?}");
        assert!((r.along * r.across - 0.3f64.hypot(0.1) * 0.05f64.hypot(0.15)).abs() < 1e-12);
    }

    /// Five-point sets whose projections have several minimal rectangles of different shapes,
    /// with the volume the refinement reached before the candidate skip and the rectangle-based
    /// extents (found by comparing with that version on seeded random sets).
    fn tied_sets() -> [([[f32; 3]; 5], f32); 3] {
        [
            (
                [
                    [-0.08610637, 0.031506833, 0.65486246],
                    [-0.08313864, -0.010699228, 0.667757],
                    [-0.088645875, 0.019088427, 0.6586262],
                    [-0.082369424, 0.04581576, 0.6601431],
                    [-0.08438509, 0.03850156, 0.65627414],
                ],
                1.1733738e-6,
            ),
            (
                [
                    [0.26858866, -0.23029783, 0.86864096],
                    [0.25655767, -0.17602582, 0.88041663],
                    [0.2588345, -0.20363013, 0.8786272],
                    [0.24215762, -0.1833805, 0.883874],
                    [0.27638516, -0.17229503, 0.87154114],
                ],
                6.4599762e-6,
            ),
            (
                [
                    [-0.2922647, 0.11735294, 0.9678931],
                    [-0.2901235, 0.09412606, 0.98415154],
                    [-0.3383405, 0.09171309, 0.97497666],
                    [-0.3173611, 0.09010621, 0.98072034],
                    [-0.27539006, 0.05280536, 1.015165],
                ],
                4.0550793e-7,
            ),
        ]
    }

    #[test]
    fn tied_minimal_rectangles_neither_stop_nor_skip_the_search() {
        // Regressions: skipping the kept axis after a tied rectangle, and telling equal volumes
        // apart by their rounding, both stopped these searches at a box up to 1.5% larger.
        for (k, (raw, volume)) in tied_sets().iter().enumerate() {
            let pts: Vec<Point3<f32>> = raw.iter().map(|&[x, y, z]| Point3::new(x, y, z)).collect();
            let b = Obb::min_volume(&pts).expect("box");
            assert!(
                b.volume() <= volume * (1.0 + 1e-5),
                "set {k}: {} vs {volume}",
                b.volume()
            );
            assert!(pts.iter().all(|p| b.contains(p, 1e-6)), "set {k}");
        }
    }
}
