//! The band sweeps of the organized DBSCAN written for AVX-512 (F, BW, VL, DQ), for stencils of
//! at most 64 offsets (one hit word per pixel). They are chunk-major rather than offset-major: a
//! chunk is 16 consecutive pixels of a row, whose coordinates, hit words, core flags, counts and
//! candidates stay in registers while every stencil offset is tested against it; comparisons
//! give lane masks directly.
//!
//! Each chunk writes only its own lanes, so nothing is read back soon after a masked store (which
//! the store buffer cannot forward). What the portable sweeps add to a partner, these gather from
//! the partner's side instead, once pass 1 has set every hit word:
//! - [`count_band`] sets the hit words (forward offsets);
//! - [`count_backward`] counts each pixel's hits from the pixels behind it (the bit of offset `k`
//!   in the word of the pixel `delta_k` before);
//! - [`offer_band`] keeps for each non-core pixel its nearest core neighbour among the pixels
//!   ahead (its own hit word) and behind (their words).
//!
//! They compute exactly what the portable sweeps compute: the same f32 expression for the squared
//! distance and the radius (no FMA, `max` in the order of [`super::Eps`]), the same hit bits,
//! counts and nearest-core keys. The tests of the parent module run every instruction set
//! against the brute force.
//!
//! # Memory
//! Buffers have [`super::TAIL`] spare elements past the grid and [`super::PAD`] columns either
//! side of the rectangle, so a chunk's 16 lanes and its partners' stay inside the allocation.
//! Lanes past a row's selected span are masked off for every load and store that could leave the
//! band's rows; stores go to the chunk's own lanes only.

use std::arch::x86_64::*;

use super::{Grid, OfferInputs, PairEps};

/// The lanes of a chunk at column `c` of a row whose selected span ends at `hi`.
#[inline(always)]
fn lanes_before(c: usize, hi: usize) -> u16 {
    if hi - c >= 16 {
        u16::MAX
    } else {
        (1u16 << (hi - c)) - 1
    }
}

/// The squared pair radius of 16 lanes, as [`PairEps::eps2`] computes it lane by lane.
#[inline(always)]
unsafe fn eps2_x16<E: PairEps>(eps: E, za: __m512, zb: __m512) -> __m512 {
    // SAFETY (all intrinsics here): the callers are compiled with AVX-512F.
    unsafe {
        match eps.lanes() {
            (e2, None) => _mm512_set1_ps(e2),
            (min_m, Some(slope)) => {
                // `z = if zb > za { zb } else { za }`: `max_ps(za, zb)` returns `zb` unless
                // `za > zb` (and `zb` on NaN, where no distance test passes anyway).
                let z = _mm512_max_ps(za, zb);
                let s = _mm512_mul_ps(_mm512_set1_ps(slope), z);
                // `e = if s > min_m { s } else { min_m }`.
                let e = _mm512_max_ps(s, _mm512_set1_ps(min_m));
                _mm512_mul_ps(e, e)
            }
        }
    }
}

/// `dx·dx + dy·dy + dz·dz` in that order, `d = a - b`, 16 lanes.
#[inline(always)]
unsafe fn dist2_x16(a: (__m512, __m512, __m512), b: (__m512, __m512, __m512)) -> __m512 {
    // SAFETY: as above.
    unsafe {
        let (dx, dy, dz) = (
            _mm512_sub_ps(a.0, b.0),
            _mm512_sub_ps(a.1, b.1),
            _mm512_sub_ps(a.2, b.2),
        );
        _mm512_add_ps(
            _mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)),
            _mm512_mul_ps(dz, dz),
        )
    }
}

/// Coordinates of the 16 pixels from column `col` of row `row` (all lanes; the buffers have a
/// tail): `(z · rx, z · ry, z)`, as the grid's rays give them.
#[inline(always)]
unsafe fn coords_x16(g: &Grid, row: usize, col: usize) -> (__m512, __m512, __m512) {
    let at = row * g.stride + col;
    debug_assert!(at + 16 <= g.zs.len() && col + 16 <= g.rx.len());
    // SAFETY: inside the buffers (the tails, module docs); AVX-512F as above.
    unsafe {
        let z = _mm512_loadu_ps(g.zs.as_ptr().add(at));
        let rx = _mm512_loadu_ps(g.rx.as_ptr().add(col));
        (
            _mm512_mul_ps(z, rx),
            _mm512_mul_ps(z, _mm512_set1_ps(g.ry[row])),
            z,
        )
    }
}

/// The 16 hit words from buffer index `at` (lanes not in `valid` read as 0), as two halves.
#[inline(always)]
unsafe fn words_x16(bits: &[u64], at: usize, valid: u16) -> (__m512i, __m512i) {
    debug_assert!(at + 16 <= bits.len());
    // SAFETY: `at + 16 <= len` (the tail); AVX-512F.
    unsafe {
        let p = bits.as_ptr().add(at).cast::<i64>();
        (
            _mm512_maskz_loadu_epi64(valid as u8, p),
            _mm512_maskz_loadu_epi64((valid >> 8) as u8, p.add(8)),
        )
    }
}

/// The lanes whose hit word has bit `k`.
#[inline(always)]
unsafe fn test_bit_x16((lo, hi): (__m512i, __m512i), k: usize) -> u16 {
    // SAFETY: AVX-512F.
    unsafe {
        let bit = _mm512_set1_epi64(1i64 << k);
        u16::from(_mm512_test_epi64_mask(lo, bit)) | (u16::from(_mm512_test_epi64_mask(hi, bit)) << 8)
    }
}

/// The lanes of the 16 core flags from buffer index `at`.
#[inline(always)]
unsafe fn core_x16(core: &[u8], at: usize) -> u16 {
    debug_assert!(at + 16 <= core.len());
    // SAFETY: `at + 16 <= len` (the tail); AVX-512BW and VL.
    unsafe {
        let v = _mm_loadu_si128(core.as_ptr().add(at).cast());
        _mm_test_epi8_mask(v, v)
    }
}

/// The nearest core candidates of a chunk's 16 lanes: squared distance and buffer index, kept
/// lane by lane as [`super::offer_key`] keeps its keys (smaller distance, then lower index).
struct Nearest {
    d2: __m512,
    at: __m512i,
}

impl Nearest {
    #[inline(always)]
    unsafe fn new() -> Self {
        // SAFETY: AVX-512F.
        unsafe {
            Self {
                d2: _mm512_set1_ps(f32::INFINITY),
                at: _mm512_set1_epi32(-1),
            }
        }
    }

    /// Offers the partners `at + lane` at squared distances `d2` to the lanes of `offer`.
    #[inline(always)]
    unsafe fn offer(&mut self, offer: u16, d2: __m512, at: usize) {
        // SAFETY: AVX-512F.
        unsafe {
            let idx = _mm512_add_epi32(
                _mm512_set1_epi32(at as i32),
                _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0),
            );
            let nearer = _mm512_cmp_ps_mask(d2, self.d2, _CMP_LT_OQ);
            let tie = _mm512_cmp_ps_mask(d2, self.d2, _CMP_EQ_OQ) & _mm512_cmplt_epu32_mask(idx, self.at);
            let take = offer & (nearer | tie);
            self.d2 = _mm512_mask_mov_ps(self.d2, take, d2);
            self.at = _mm512_mask_mov_epi32(self.at, take, idx);
        }
    }

    /// Stores the lanes of `lanes` that have a candidate as keys `(d2 bits << 32) | index` at `p`.
    #[inline(always)]
    unsafe fn store(&self, p: *mut i64, lanes: u16) {
        // SAFETY: AVX-512F; the caller owns those lanes at `p`.
        unsafe {
            let some = lanes & _mm512_cmp_ps_mask(self.d2, _mm512_set1_ps(f32::INFINITY), _CMP_LT_OQ);
            if some == 0 {
                return;
            }
            let d2 = _mm512_castps_si512(self.d2);
            let lo = _mm512_or_si512(
                _mm512_slli_epi64::<32>(_mm512_cvtepu32_epi64(_mm512_castsi512_si256(d2))),
                _mm512_cvtepu32_epi64(_mm512_castsi512_si256(self.at)),
            );
            let hi = _mm512_or_si512(
                _mm512_slli_epi64::<32>(_mm512_cvtepu32_epi64(_mm512_extracti64x4_epi64::<1>(d2))),
                _mm512_cvtepu32_epi64(_mm512_extracti64x4_epi64::<1>(self.at)),
            );
            _mm512_mask_storeu_epi64(p, some as u8, lo);
            _mm512_mask_storeu_epi64(p.wrapping_add(8), (some >> 8) as u8, hi);
        }
    }
}

/// Pass 1 over rows `[first, end)`: the hit words of the band's pixels (`bits` holds the rows
/// from `first` on). One word per pixel.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq")]
pub(super) fn count_band<E: PairEps>(g: &Grid, eps: E, (first, end): (usize, usize), bits: &mut [u64]) {
    debug_assert!(g.words == 1);
    let base = first * g.stride;
    let bits_at = bits.as_mut_ptr().cast::<i64>();
    let nan = _mm512_set1_ps(f32::NAN);
    for r in first..end {
        let (lo, hi) = g.spans[r];
        for c in (lo..hi).step_by(16) {
            let valid = lanes_before(c, hi);
            let a = r * g.stride + c;
            // SAFETY: every index is inside the buffers (module docs); AVX-512 is on.
            unsafe {
                let (ax, ay, az) = coords_x16(g, r, c);
                let az = _mm512_mask_mov_ps(nan, valid, az);
                // Lanes with a point: the others never hit (NaN).
                let selected = _mm512_cmp_ps_mask(az, az, _CMP_ORD_Q);
                if selected == 0 {
                    continue;
                }
                let (mut lo_acc, mut hi_acc) = (_mm512_setzero_si512(), _mm512_setzero_si512());
                for (k, &(du, dv)) in g.offsets.iter().enumerate() {
                    if r + dv >= g.h {
                        break;
                    }
                    let (bx, by, bz) = coords_x16(g, r + dv, c.wrapping_add_signed(du));
                    let d2 = dist2_x16((ax, ay, az), (bx, by, bz));
                    let hit = _mm512_mask_cmp_ps_mask(selected, d2, eps2_x16(eps, az, bz), _CMP_LE_OQ);
                    let bit = _mm512_set1_epi64(1i64 << k);
                    lo_acc = _mm512_mask_or_epi64(lo_acc, hit as u8, lo_acc, bit);
                    hi_acc = _mm512_mask_or_epi64(hi_acc, (hit >> 8) as u8, hi_acc, bit);
                }
                // The chunk's own lanes, in the band's rows.
                let p = bits_at.wrapping_add(a - base);
                _mm512_mask_storeu_epi64(p, valid as u8, lo_acc);
                _mm512_mask_storeu_epi64(p.wrapping_add(8), (valid >> 8) as u8, hi_acc);
            }
        }
    }
}

/// After every band's [`count_band`], over rows `[first, end)`: each pixel's hits from the pixels
/// behind it (`counts` holds the rows from `first` on).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq")]
pub(super) fn count_backward(g: &Grid, (first, end): (usize, usize), bits: &[u64], counts: &mut [u32]) {
    let base = first * g.stride;
    let counts_at = counts.as_mut_ptr().cast::<i32>();
    let one = _mm512_set1_epi32(1);
    for r in first..end {
        let (lo, hi) = g.spans[r];
        for c in (lo..hi).step_by(16) {
            let valid = lanes_before(c, hi);
            let a = r * g.stride + c;
            // SAFETY: as in `count_band`; partners behind lie at or after buffer index 1.
            unsafe {
                let mut count = _mm512_setzero_si512();
                for (k, &(du, dv)) in g.offsets.iter().enumerate() {
                    if dv > r {
                        break;
                    }
                    let p = (a - dv * g.stride).wrapping_add_signed(-du);
                    let hit = test_bit_x16(words_x16(bits, p, u16::MAX), k) & valid;
                    count = _mm512_mask_add_epi32(count, hit, count, one);
                }
                _mm512_mask_storeu_epi32(counts_at.wrapping_add(a - base), valid, count);
            }
        }
    }
}

/// Pass 3 over rows `[first, end)`, as [`super::offer_band`] (`cand` holds the rows from `first`
/// on; only the band's own rows are written).
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq")]
pub(super) fn offer_band(x: &OfferInputs<'_>, (first, end): (usize, usize), cand: &mut [u64]) {
    let g = x.g;
    let base = first * g.stride;
    let cand_at = cand.as_mut_ptr().cast::<i64>();
    for r in first..end {
        let (lo, hi) = g.spans[r];
        for c in (lo..hi).step_by(16) {
            let valid = lanes_before(c, hi);
            let a = r * g.stride + c;
            // SAFETY: as in `count_band`.
            unsafe {
                let pa = coords_x16(g, r, c);
                // Non-core points of the chunk: they look for their nearest core neighbour.
                let open = valid & !core_x16(x.core, a) & _mm512_cmp_ps_mask(pa.2, pa.2, _CMP_ORD_Q);
                if open == 0 {
                    continue;
                }
                let own = words_x16(x.bits, a, valid);
                let mut nearest = Nearest::new();
                // Ahead: the partner `b = a + delta`.
                for (k, &(du, dv)) in g.offsets.iter().enumerate() {
                    if r + dv >= g.h {
                        break;
                    }
                    let b = (a + dv * g.stride).wrapping_add_signed(du);
                    let to_a = test_bit_x16(own, k) & open & core_x16(x.core, b);
                    if to_a != 0 {
                        let d2 = dist2_x16(pa, coords_x16(g, r + dv, c.wrapping_add_signed(du)));
                        nearest.offer(to_a, d2, b);
                    }
                }
                // Behind: the pixel `p = a - delta`, whose word has bit `k` when it hits.
                for (k, &(du, dv)) in g.offsets.iter().enumerate() {
                    if dv > r {
                        break;
                    }
                    let p = (a - dv * g.stride).wrapping_add_signed(-du);
                    let to_a = test_bit_x16(words_x16(x.bits, p, u16::MAX), k) & open & core_x16(x.core, p);
                    if to_a != 0 {
                        let d2 = dist2_x16(pa, coords_x16(g, r - dv, c.wrapping_add_signed(-du)));
                        nearest.offer(to_a, d2, p);
                    }
                }
                // The chunk's own lanes: nothing else writes them in this pass.
                nearest.store(cand_at.wrapping_add(a - base), valid);
            }
        }
    }
}
