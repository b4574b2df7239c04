//! The band sweeps of the organized DBSCAN written for AVX2, for stencils of at most 64 offsets
//! (one hit word per pixel): the 8-lane counterpart of the `avx512` module, chunk-major in the
//! same way. A chunk is 8 consecutive pixels of a row, whose coordinates, hit words, core flags,
//! counts and candidates stay in registers while every stencil offset is tested against it.
//!
//! Each chunk writes only its own 8 pixels, and what the portable sweeps add to a partner these
//! gather from the partner's side, once pass 1 has set every hit word:
//! - [`count_band`] sets the hit words (forward offsets) and counts them;
//! - [`count_backward`] adds each pixel's hits from the pixels behind it (the bit of offset `k`
//!   in the word of the pixel `delta_k` before);
//! - [`offer_band`] finds for each non-core pixel a core neighbour of its cluster (the nearest
//!   when they are in several) among the pixels ahead (its own hit word) and behind (their
//!   words).
//!
//! They compute exactly what the portable sweeps compute: the same f32 expression for the squared
//! distance and the radius (no FMA, `max` in the order of [`super::Eps`]), the same hit bits,
//! counts and nearest-core keys. The tests of the parent module run every instruction set
//! against the brute force.
//!
//! # Memory
//! Buffers have [`super::TAIL`] spare elements past the grid and [`super::PAD`] columns either
//! side of the rectangle. A chunk starts inside a row's selected span, so its 8 lanes end at most
//! 7 columns past the span, inside the row's right padding: loads and stores never leave the row,
//! and the lanes past the span hold no point (NaN depth), so they hit nothing, count nothing and
//! get no candidate. Partners lie at most [`super::CAP`] columns to either side, inside the
//! padding too.

use std::arch::x86_64::*;

use super::{Grid, OfferInputs, PairEps};

/// Lanes per chunk.
const LANES: usize = 8;

/// The squared pair radius of 8 lanes, as [`PairEps::eps2`] computes it lane by lane.
#[inline(always)]
unsafe fn eps2_x8<E: PairEps>(eps: E, za: __m256, zb: __m256) -> __m256 {
    // SAFETY (all intrinsics here): the callers are compiled with AVX2.
    unsafe {
        match eps.lanes() {
            (e2, None) => _mm256_set1_ps(e2),
            (min_m, Some(slope)) => {
                // `z = if zb > za { zb } else { za }`: `max_ps(za, zb)` returns `zb` unless
                // `za > zb` (and `zb` on NaN, where no distance test passes anyway).
                let z = _mm256_max_ps(za, zb);
                let s = _mm256_mul_ps(_mm256_set1_ps(slope), z);
                // `e = if s > min_m { s } else { min_m }`.
                let e = _mm256_max_ps(s, _mm256_set1_ps(min_m));
                _mm256_mul_ps(e, e)
            }
        }
    }
}

/// `dx·dx + dy·dy + dz·dz` in that order, `d = a - b`, 8 lanes.
#[inline(always)]
unsafe fn dist2_x8(a: (__m256, __m256, __m256), b: (__m256, __m256, __m256)) -> __m256 {
    // SAFETY: as above.
    unsafe {
        let (dx, dy, dz) = (
            _mm256_sub_ps(a.0, b.0),
            _mm256_sub_ps(a.1, b.1),
            _mm256_sub_ps(a.2, b.2),
        );
        _mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(dx, dx), _mm256_mul_ps(dy, dy)),
            _mm256_mul_ps(dz, dz),
        )
    }
}

/// Coordinates of the 8 pixels from column `col` of row `row`: `(z · rx, z · ry, z)`, as the
/// grid's rays give them.
#[inline(always)]
unsafe fn coords_x8(g: &Grid, row: usize, col: usize) -> (__m256, __m256, __m256) {
    let at = row * g.stride + col;
    debug_assert!(at + LANES <= g.zs.len() && col + LANES <= g.rx.len());
    // SAFETY: inside the buffers (module docs); AVX2 as above.
    unsafe {
        let z = _mm256_loadu_ps(g.zs.as_ptr().add(at));
        let rx = _mm256_loadu_ps(g.rx.as_ptr().add(col));
        (
            _mm256_mul_ps(z, rx),
            _mm256_mul_ps(z, _mm256_set1_ps(g.ry[row])),
            z,
        )
    }
}

/// The lanes (bit `i` for lane `i`) that hold a point.
#[inline(always)]
unsafe fn points_x8(z: __m256) -> u8 {
    // SAFETY: AVX2.
    unsafe { _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_ORD_Q>(z, z)) as u8 }
}

/// The 8 hit words from buffer index `at`, as two halves of 4.
#[inline(always)]
unsafe fn words_x8(bits: &[u64], at: usize) -> (__m256i, __m256i) {
    debug_assert!(at + LANES <= bits.len());
    // SAFETY: `at + 8 <= len` (the tail); AVX2.
    unsafe {
        let p = bits.as_ptr().add(at).cast::<__m256i>();
        (_mm256_loadu_si256(p), _mm256_loadu_si256(p.add(1)))
    }
}

/// The lanes whose hit word has bit `k`.
#[inline(always)]
unsafe fn test_bit_x8((lo, hi): (__m256i, __m256i), k: usize) -> u8 {
    // SAFETY: AVX2.
    unsafe {
        let bit = _mm256_set1_epi64x(1i64 << k);
        let lo = _mm256_cmpeq_epi64(_mm256_and_si256(lo, bit), bit);
        let hi = _mm256_cmpeq_epi64(_mm256_and_si256(hi, bit), bit);
        (_mm256_movemask_pd(_mm256_castsi256_pd(lo)) | (_mm256_movemask_pd(_mm256_castsi256_pd(hi)) << 4))
            as u8
    }
}

/// The lanes of the 8 core flags (0 or 1) from buffer index `at`.
#[inline(always)]
unsafe fn core_x8(core: &[u8], at: usize) -> u8 {
    debug_assert!(at + LANES <= core.len());
    // SAFETY: `at + 8 <= len` (the tail); AVX2.
    unsafe {
        let v = _mm_loadl_epi64(core.as_ptr().add(at).cast());
        // Bit 0 of each flag to bit 7, which `movemask` reads.
        _mm_movemask_epi8(_mm_slli_epi16::<7>(v)) as u8
    }
}

/// A lane mask vector (all ones in the 32-bit lanes of the bits of `m`).
#[inline(always)]
unsafe fn lane_mask(m: u8) -> __m256i {
    // SAFETY: AVX2.
    unsafe {
        let bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(i32::from(m)), bits), bits)
    }
}

/// The 8 u64 values `lo[i] | hi[i] << 32` of two 8 x u32 vectors, as two halves of 4 in lane
/// order.
#[inline(always)]
unsafe fn join_x8(lo: __m256i, hi: __m256i) -> (__m256i, __m256i) {
    // SAFETY: AVX2.
    unsafe {
        // In 128-bit halves: [0, 1 | 4, 5] and [2, 3 | 6, 7].
        let (a, b) = (_mm256_unpacklo_epi32(lo, hi), _mm256_unpackhi_epi32(lo, hi));
        (
            _mm256_permute2x128_si256::<0x20>(a, b),
            _mm256_permute2x128_si256::<0x31>(a, b),
        )
    }
}

/// The nearest core candidates of a chunk's 8 lanes: squared distance and buffer index, kept
/// lane by lane as [`super::offer_key`] keeps its keys (smaller distance, then lower index).
struct Nearest {
    d2: __m256,
    at: __m256i,
}

impl Nearest {
    #[inline(always)]
    unsafe fn new() -> Self {
        // SAFETY: AVX2.
        unsafe {
            Self {
                d2: _mm256_set1_ps(f32::INFINITY),
                // Buffer indices are below `i32::MAX` (a grid is far smaller), so signed
                // comparisons order them.
                at: _mm256_set1_epi32(i32::MAX),
            }
        }
    }

    /// Offers the partners `at + lane` at squared distances `d2` to the lanes of `offer`.
    #[inline(always)]
    unsafe fn offer(&mut self, offer: u8, d2: __m256, at: usize) {
        // SAFETY: AVX2.
        unsafe {
            let idx = _mm256_add_epi32(
                _mm256_set1_epi32(at as i32),
                _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
            );
            let nearer = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LT_OQ>(d2, self.d2));
            let tie = _mm256_and_si256(
                _mm256_castps_si256(_mm256_cmp_ps::<_CMP_EQ_OQ>(d2, self.d2)),
                _mm256_cmpgt_epi32(self.at, idx),
            );
            let take = _mm256_and_si256(lane_mask(offer), _mm256_or_si256(nearer, tie));
            self.d2 = _mm256_blendv_ps(self.d2, d2, _mm256_castsi256_ps(take));
            self.at = _mm256_blendv_epi8(self.at, idx, take);
        }
    }

    /// The 8 lanes as keys `(d2 bits << 32) | index`, `u64::MAX` (no candidate) where none was
    /// offered.
    #[inline(always)]
    unsafe fn keys(&self) -> (__m256i, __m256i) {
        // SAFETY: AVX2.
        unsafe {
            let none = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_EQ_OQ>(
                self.d2,
                _mm256_set1_ps(f32::INFINITY),
            ));
            let (lo, hi) = join_x8(self.at, _mm256_castps_si256(self.d2));
            let (none_lo, none_hi) = join_x8(none, none);
            (_mm256_or_si256(lo, none_lo), _mm256_or_si256(hi, none_hi))
        }
    }
}

/// Pass 1 over rows `[first, end)`: the hit words of the band's pixels (`bits` holds the rows
/// from `first` on, one word per pixel) and their numbers of hits (`counts`, the same rows), which
/// [`count_backward`] completes with the hits from behind.
#[target_feature(enable = "avx2")]
pub(super) fn count_band<E: PairEps>(
    g: &Grid,
    eps: E,
    (first, end): (usize, usize),
    bits: &mut [u64],
    counts: &mut [u32],
) {
    debug_assert!(g.words == 1 && g.offsets.len() <= 64);
    let base = first * g.stride;
    let bits_at = bits.as_mut_ptr();
    let counts_at = counts.as_mut_ptr();
    // Offsets 0..32 set bits of the low halves of the words, the others of the high halves.
    let split = g.offsets.len().min(32);
    for r in first..end {
        let (lo, hi) = g.spans[r];
        for c in (lo..hi).step_by(LANES) {
            let a = r * g.stride + c;
            // SAFETY: every index is inside the buffers (module docs); AVX2 is on.
            unsafe {
                let (ax, ay, az) = coords_x8(g, r, c);
                if points_x8(az) == 0 {
                    continue;
                }
                let mut acc = [_mm256_setzero_si256(); 2];
                // Hits so far, lane by lane (a hit lane is all ones: minus one).
                let mut hits = _mm256_setzero_si256();
                for (half, range) in [(0, 0..split), (1, split..g.offsets.len())] {
                    // The bit of offset `k` in its half (`1 << (k % 32)`), doubled as `k` goes on.
                    let mut bit = _mm256_set1_epi32(1);
                    for k in range {
                        let (du, dv) = g.offsets[k];
                        if r + dv >= g.h {
                            break;
                        }
                        let (bx, by, bz) = coords_x8(g, r + dv, c.wrapping_add_signed(du));
                        let d2 = dist2_x8((ax, ay, az), (bx, by, bz));
                        let hit = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LE_OQ>(d2, eps2_x8(eps, az, bz)));
                        acc[half] = _mm256_or_si256(acc[half], _mm256_and_si256(hit, bit));
                        hits = _mm256_sub_epi32(hits, hit);
                        bit = _mm256_add_epi32(bit, bit);
                    }
                }
                let (w_lo, w_hi) = join_x8(acc[0], acc[1]);
                // The chunk's own pixels, in the band's rows.
                let p = bits_at.wrapping_add(a - base).cast::<__m256i>();
                _mm256_storeu_si256(p, w_lo);
                _mm256_storeu_si256(p.wrapping_add(1), w_hi);
                _mm256_storeu_si256(counts_at.wrapping_add(a - base).cast(), hits);
            }
        }
    }
}

/// After every band's [`count_band`], over rows `[first, end)`: adds each pixel's hits from the
/// pixels behind it to its count (`counts` holds the rows from `first` on).
#[target_feature(enable = "avx2")]
pub(super) fn count_backward(g: &Grid, (first, end): (usize, usize), bits: &[u64], counts: &mut [u32]) {
    let base = first * g.stride;
    let counts_at = counts.as_mut_ptr();
    for r in first..end {
        let (lo, hi) = g.spans[r];
        for c in (lo..hi).step_by(LANES) {
            let a = r * g.stride + c;
            // SAFETY: as in `count_band`; partners behind lie at or after buffer index 1.
            unsafe {
                let one = _mm256_set1_epi64x(1);
                let (mut n_lo, mut n_hi) = (_mm256_setzero_si256(), _mm256_setzero_si256());
                for (k, &(du, dv)) in g.offsets.iter().enumerate() {
                    if dv > r {
                        break;
                    }
                    let p = (a - dv * g.stride).wrapping_add_signed(-du);
                    let (w_lo, w_hi) = words_x8(bits, p);
                    let shift = _mm_cvtsi32_si128(k as i32);
                    n_lo = _mm256_add_epi64(n_lo, _mm256_and_si256(_mm256_srl_epi64(w_lo, shift), one));
                    n_hi = _mm256_add_epi64(n_hi, _mm256_and_si256(_mm256_srl_epi64(w_hi, shift), one));
                }
                // Counts are far below 2^32: the low halves, in lane order.
                let both = _mm256_or_si256(n_lo, _mm256_slli_epi64::<32>(n_hi));
                let count = _mm256_permutevar8x32_epi32(both, _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7));
                let at = counts_at.wrapping_add(a - base).cast::<__m256i>();
                _mm256_storeu_si256(at, _mm256_add_epi32(_mm256_loadu_si256(at), count));
            }
        }
    }
}

/// Pass 3 over rows `[first, end)`, as [`super::offer_band`] (`cand` holds the rows from `first`
/// on; only the band's own rows are written), after pass 2 has made the clusters final: a
/// non-core pixel whose core neighbours all lie in one cluster (the usual case) belongs to it
/// whichever is nearest, so it is given that cluster's representative run (a key
/// `CLUSTER_KEY | run`, see [`super::CLUSTER_KEY`]), found without a distance: the smallest and
/// largest representative among its hit partners agree. Only a pixel with core neighbours in
/// several clusters gets its nearest by the distances (squared distance and index, as
/// [`super::offer_key`] keeps them). No branch per offset: every lane of every offset is folded.
#[target_feature(enable = "avx2")]
pub(super) fn offer_band(x: &OfferInputs<'_>, (first, end): (usize, usize), cand: &mut [u64]) {
    let g = x.g;
    let base = first * g.stride;
    let cand_at = cand.as_mut_ptr();
    for r in first..end {
        let (lo, hi) = g.spans[r];
        // Offsets are sorted by row offset: those whose partner row is inside the grid.
        let ahead = g.offsets.partition_point(|&(_, dv)| r + dv < g.h);
        let behind = g.offsets.partition_point(|&(_, dv)| dv <= r);
        for c in (lo..hi).step_by(LANES) {
            let a = r * g.stride + c;
            // SAFETY: as in `count_band`.
            unsafe {
                let pa = coords_x8(g, r, c);
                // Non-core points of the chunk with a core pixel in their stencil box.
                let open = !core_x8(x.core, a) & points_x8(pa.2) & x.near_x8(r, c);
                if open == 0 {
                    continue;
                }
                let own = words_x8(x.bits, a);
                // Per lane, over the hit partners: the largest `rep + 1` (0 for a partner that is
                // not core, as `NO_RUN + 1` wraps to 0), and the smallest `rep + 1 - 1` (which
                // wraps to `u32::MAX` for a partner that is not core).
                let one = _mm256_set1_epi32(1);
                let (mut most, mut least) = (_mm256_setzero_si256(), _mm256_set1_epi32(-1));
                for (k, &(du, dv)) in g.offsets[..ahead].iter().enumerate() {
                    let b = (a + dv * g.stride).wrapping_add_signed(du);
                    let rep1 = _mm256_add_epi32(load_x8(x.reps, b), one);
                    let v = _mm256_and_si256(rep1, bit_lanes_x8(own, k));
                    most = _mm256_max_epu32(most, v);
                    least = _mm256_min_epu32(least, _mm256_sub_epi32(v, one));
                }
                for (k, &(du, dv)) in g.offsets[..behind].iter().enumerate() {
                    let p = (a - dv * g.stride).wrapping_add_signed(-du);
                    let rep1 = _mm256_add_epi32(load_x8(x.reps, p), one);
                    let v = _mm256_and_si256(rep1, bit_lanes_x8(words_x8(x.bits, p), k));
                    most = _mm256_max_epu32(most, v);
                    least = _mm256_min_epu32(least, _mm256_sub_epi32(v, one));
                }
                // One cluster: the key `CLUSTER_KEY | rep`; no core neighbour: `u64::MAX`.
                let rep = _mm256_sub_epi32(most, one);
                let none = _mm256_cmpeq_epi32(most, _mm256_setzero_si256());
                let flag = _mm256_set1_epi32((super::CLUSTER_KEY >> 32) as i32);
                let (k_lo, k_hi) = join_x8(rep, flag);
                let (n_lo, n_hi) = join_x8(none, none);
                let mut keys = (_mm256_or_si256(k_lo, n_lo), _mm256_or_si256(k_hi, n_hi));
                // Several clusters: a core neighbour whose representative is not the largest.
                let same = _mm256_or_si256(none, _mm256_cmpeq_epi32(rep, least));
                let several = !(_mm256_movemask_ps(_mm256_castsi256_ps(same)) as u8) & open;
                if several != 0 {
                    let near = nearest_x8(x, (r, c), pa, own, several).keys();
                    let (m_lo, m_hi) = join_x8(lane_mask(several), lane_mask(several));
                    keys = (
                        _mm256_blendv_epi8(keys.0, near.0, m_lo),
                        _mm256_blendv_epi8(keys.1, near.1, m_hi),
                    );
                }
                // The chunk's own pixels: nothing else writes them in this pass.
                let p = cand_at.wrapping_add(a - base).cast::<__m256i>();
                _mm256_storeu_si256(p, keys.0);
                _mm256_storeu_si256(p.wrapping_add(1), keys.1);
            }
        }
    }
}

/// The 8 u32 values from index `at`.
#[inline(always)]
unsafe fn load_x8(v: &[u32], at: usize) -> __m256i {
    debug_assert!(at + LANES <= v.len());
    // SAFETY: `at + 8 <= len` (the tail); AVX2.
    unsafe { _mm256_loadu_si256(v.as_ptr().add(at).cast()) }
}

/// All ones in the 32-bit lanes whose hit word has bit `k`, zero in the others.
#[inline(always)]
unsafe fn bit_lanes_x8((lo, hi): (__m256i, __m256i), k: usize) -> __m256i {
    // SAFETY: AVX2.
    unsafe {
        let bit = _mm256_set1_epi64x(1i64 << k);
        let (lo, hi) = (
            _mm256_cmpeq_epi64(_mm256_and_si256(lo, bit), bit),
            _mm256_cmpeq_epi64(_mm256_and_si256(hi, bit), bit),
        );
        // 32-bit lanes [0, 4, 1, 5, 2, 6, 3, 7] (both halves of a 64-bit mask are equal), then in
        // lane order.
        let mixed = _mm256_blend_epi32::<0b1010_1010>(lo, hi);
        _mm256_permutevar8x32_epi32(mixed, _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7))
    }
}

/// The nearest core neighbour of the lanes of `open` of the chunk at row `r`, column `c` (points
/// `pa`, hit words `own`), by squared distance and index.
#[inline(always)]
unsafe fn nearest_x8(
    x: &OfferInputs<'_>,
    (r, c): (usize, usize),
    pa: (__m256, __m256, __m256),
    own: (__m256i, __m256i),
    open: u8,
) -> Nearest {
    let g = x.g;
    let a = r * g.stride + c;
    // SAFETY: as in `count_band`.
    unsafe {
        let mut nearest = Nearest::new();
        for (k, &(du, dv)) in g.offsets.iter().enumerate() {
            if r + dv >= g.h {
                break;
            }
            let b = (a + dv * g.stride).wrapping_add_signed(du);
            let to_a = test_bit_x8(own, k) & open & core_x8(x.core, b);
            if to_a != 0 {
                let d2 = dist2_x8(pa, coords_x8(g, r + dv, c.wrapping_add_signed(du)));
                nearest.offer(to_a, d2, b);
            }
        }
        for (k, &(du, dv)) in g.offsets.iter().enumerate() {
            if dv > r {
                break;
            }
            let p = (a - dv * g.stride).wrapping_add_signed(-du);
            let to_a = test_bit_x8(words_x8(x.bits, p), k) & open & core_x8(x.core, p);
            if to_a != 0 {
                let d2 = dist2_x8(pa, coords_x8(g, r - dv, c.wrapping_add_signed(-du)));
                nearest.offer(to_a, d2, p);
            }
        }
        nearest
    }
}
