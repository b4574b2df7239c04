//! Voxel-grid down-sampling: one point per occupied voxel, the centroid of the points in it.
//!
//! Voxel `(i, j, k)` is the half-open cube `[i·leaf, (i+1)·leaf) x ...` in the input's frame
//! (the grid is anchored at the origin, so the result does not depend on which points are
//! present elsewhere). Output order is the order in which voxels are first met in the input, so
//! the result is deterministic. Non-finite points are dropped. (Voxel indices are computed as
//! `floor(c / leaf)` in f64 up to about 1e-9 of a leaf at the faces.)

use nalgebra::{Point3, Vector3};

use super::GeometryError;

/// Voxel indices are kept in 21 bits each (so a key fits a u64): the grid spans
/// `±2^20` leaves from the origin; points beyond are dropped.
const AXIS_BITS: u32 = 21;
const AXIS_HALF: i64 = 1 << (AXIS_BITS - 1);

/// Down-samples `points` to the centroid of each occupied voxel of edge `leaf_m` metres.
///
/// Errors when `leaf_m` is not finite and positive. Points more than `2^20` leaves from the
/// origin on any axis (about 5 km at 5 mm) and non-finite points are dropped.
///
/// ```
/// use pickcell::geometry::{Point3, voxel_down_sample};
/// let pts = [Point3::new(0.001, 0.0, 1.0), Point3::new(0.003, 0.0, 1.0), Point3::new(0.012, 0.0, 1.0)];
/// let out = voxel_down_sample(&pts, 0.005).unwrap();
/// assert_eq!(out.len(), 2);
/// assert!((out[0].x - 0.002).abs() < 1e-6);
/// ```
pub fn voxel_down_sample(points: &[Point3<f32>], leaf_m: f32) -> Result<Vec<Point3<f32>>, GeometryError> {
    super::positive("leaf_m", f64::from(leaf_m))?;
    let inv = 1.0 / f64::from(leaf_m);
    // Open addressing, linear probing, Fibonacci hashing on the top bits. The table grows with
    // the voxels (kept at most half full), not with the points, so it stays in cache.
    let mut bits = 10u32;
    let mut slots: Vec<u32> = vec![u32::MAX; 1 << bits];
    let mut keys: Vec<u64> = Vec::new();
    let mut sums: Vec<(Vector3<f64>, u32)> = Vec::new();
    let slot_of = |key: u64, bits: u32| (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> (64 - bits)) as usize;
    // Consecutive points of an organized cloud mostly share a voxel: remember the last one.
    let mut last: Option<(u64, usize)> = None;
    for p in points {
        let Some(key) = voxel_key(p, inv) else {
            continue;
        };
        if let Some((k, v)) = last
            && k == key
        {
            let acc = &mut sums[v];
            acc.0 += p.coords.cast::<f64>();
            acc.1 += 1;
            continue;
        }
        let mask = (1usize << bits) - 1;
        let mut h = slot_of(key, bits);
        loop {
            let s = slots[h];
            if s == u32::MAX {
                slots[h] = keys.len() as u32;
                last = Some((key, keys.len()));
                keys.push(key);
                sums.push((p.coords.cast::<f64>(), 1));
                if keys.len() * 2 > slots.len() {
                    bits += 1;
                    slots = vec![u32::MAX; 1 << bits];
                    let mask = (1usize << bits) - 1;
                    for (v, &k) in keys.iter().enumerate() {
                        let mut h = slot_of(k, bits);
                        while slots[h] != u32::MAX {
                            h = (h + 1) & mask;
                        }
                        slots[h] = v as u32;
                    }
                }
                break;
            }
            if keys[s as usize] == key {
                last = Some((key, s as usize));
                let acc = &mut sums[s as usize];
                acc.0 += p.coords.cast::<f64>();
                acc.1 += 1;
                break;
            }
            h = (h + 1) & mask;
        }
    }
    Ok(sums
        .into_iter()
        .map(|(sum, n)| Point3::from((sum / f64::from(n)).cast::<f32>()))
        .collect())
}

fn voxel_key(p: &Point3<f32>, inv_leaf: f64) -> Option<u64> {
    let mut key = 0u64;
    for c in [p.x, p.y, p.z] {
        // Shifted to be non-negative, where truncation is floor: `floor(t) + AXIS_HALF`.
        let t = f64::from(c) * inv_leaf + AXIS_HALF as f64;
        // NaN fails the comparison too.
        if !(t >= 0.0 && t < (2 * AXIS_HALF) as f64) {
            return None;
        }
        key = (key << AXIS_BITS) | t as u64;
    }
    Some(key)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::geometry::plane::SplitMix64;

    #[test]
    fn voxel_centroids_match_a_brute_force_grouping() {
        let mut rng = SplitMix64::new(7, 0);
        let mut unit = move || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        let pts: Vec<Point3<f32>> = (0..5000)
            .map(|_| Point3::new(unit() * 0.2 - 0.1, unit() * 0.2 - 0.1, 0.5 + unit() * 0.1))
            .chain([Point3::new(f32::NAN, 0.0, 1.0)])
            .collect();
        let leaf = 0.01f32;
        let out = voxel_down_sample(&pts, leaf).expect("valid test input");
        let mut groups: BTreeMap<(i64, i64, i64), Vec<Point3<f32>>> = BTreeMap::new();
        for p in pts.iter().filter(|p| p.x.is_finite()) {
            let k = |c: f32| (f64::from(c) / f64::from(leaf)).floor() as i64;
            groups.entry((k(p.x), k(p.y), k(p.z))).or_default().push(*p);
        }
        assert_eq!(out.len(), groups.len());
        for q in &out {
            let k = |c: f32| (f64::from(c) / f64::from(leaf)).floor() as i64;
            // Centroids stay inside their voxel (convexity), so they find their group.
            let g = &groups[&(k(q.x), k(q.y), k(q.z))];
            let c = g.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / g.len() as f32;
            assert!((c - q.coords).norm() < 1e-6);
        }
        assert!(voxel_down_sample(&pts, 0.0).is_err());
        assert!(voxel_down_sample(&[], 0.01).expect("valid test input").is_empty());
    }
}
