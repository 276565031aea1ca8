//! AVX2 + FMA kernels of the sampling passes' dense layers and active lists.
//!
//! Each kernel computes what the portable loop beside its caller computes,
//! value for value and in the same order (every product is one fused
//! multiply-add, as `f32::mul_add` is), so the samples' bits do not depend
//! on which runs; the tests below compare them bit for bit.

use std::arch::x86_64::{
    __m256, __m256i, _mm256_add_epi32, _mm256_and_ps, _mm256_castps_si256, _mm256_castsi256_ps,
    _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_loadu_si256, _mm256_mul_ps, _mm256_permute2x128_si256,
    _mm256_permutevar8x32_epi32, _mm256_set1_epi32, _mm256_set1_ps, _mm256_setr_epi32,
    _mm256_setzero_ps, _mm256_sllv_epi32, _mm256_srai_epi32, _mm256_storeu_ps, _mm256_storeu_si256,
    _mm256_unpackhi_epi32, _mm256_unpacklo_epi32,
};

/// Whether a `(u32, f32)` is the unit's 4 bytes, then the value's (Rust does
/// not promise a tuple's layout; [`store_selected`] writes pairs as bytes and
/// its callers run it only where this holds).
pub(in crate::policy::network) const PAIR_IS_UNIT_THEN_VALUE: bool =
    std::mem::size_of::<(u32, f32)>() == 8
        && std::mem::offset_of!((u32, f32), 0) == 0
        && std::mem::offset_of!((u32, f32), 1) == 4;

/// For each byte, the lanes of its set bits, ascending, then zeros: the
/// permutation that packs those lanes to the front.
pub(in crate::policy::network) fn compress_table() -> &'static [[u32; 8]; 256] {
    static TABLE: std::sync::OnceLock<[[u32; 8]; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut table = [[0; 8]; 256];
        for (byte, lanes) in table.iter_mut().enumerate() {
            let mut n = 0;
            for bit in 0..8 {
                if (byte >> bit) & 1 == 1 {
                    lanes[n] = bit as u32;
                    n += 1;
                }
            }
        }
        table
    })
}

/// Appends the lanes of `values` whose bit is set in `bits` as `(first + lane,
/// value)` pairs at `out + count`, ascending, and returns the new count. It
/// stores 8 pairs, whatever `bits` says (no branch depends on them): entries
/// past the new count are scratch.
///
/// # Safety
///
/// The CPU must support AVX2, [`PAIR_IS_UNIT_THEN_VALUE`] must hold, and
/// `out + count .. out + count + 8` must be valid for writes.
#[target_feature(enable = "avx2")]
#[inline]
pub(in crate::policy::network) unsafe fn store_selected(
    table: &[[u32; 8]; 256],
    out: *mut (u32, f32),
    count: usize,
    first: u32,
    values: __m256,
    bits: u8,
) -> usize {
    // SAFETY: the table's entry is 8 lanes of 4 bytes.
    let perm = unsafe { _mm256_loadu_si256(table[usize::from(bits)].as_ptr().cast()) };
    let units = _mm256_add_epi32(
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        _mm256_set1_epi32(first as i32),
    );
    let units = _mm256_permutevar8x32_epi32(units, perm);
    let values = _mm256_permutevar8x32_epi32(_mm256_castps_si256(values), perm);
    // (unit, value) pairs: 0..4 in the low halves, 4..8 in the high ones.
    let (lo, hi) = (
        _mm256_unpacklo_epi32(units, values),
        _mm256_unpackhi_epi32(units, values),
    );
    // SAFETY: the caller vouches for the 8 entries from `count`; an entry is
    // 8 bytes, so two 32-byte stores write them, in the pairs' layout.
    unsafe {
        let at = out.add(count).cast::<__m256i>();
        _mm256_storeu_si256(at, _mm256_permute2x128_si256::<0x20>(lo, hi));
        _mm256_storeu_si256(at.add(1), _mm256_permute2x128_si256::<0x31>(lo, hi));
    }
    count + bits.count_ones() as usize
}

/// The list of [`list_active`](super::list_active): the inputs set in
/// `nonzero` and in `kept` (every input without a mask), ascending, as
/// `(input, value · scale)`, at the start of `active`; returns their number.
///
/// # Safety
///
/// The CPU must support AVX2 and [`PAIR_IS_UNIT_THEN_VALUE`] must hold.
#[target_feature(enable = "avx2")]
pub(in crate::policy::network) unsafe fn list_active(
    values: &[f32],
    nonzero: &[u64],
    kept: Option<&[u64]>,
    scale: f32,
    active: &mut [(u32, f32)],
) -> usize {
    let (chunks, tail) = values.as_chunks::<8>();
    assert!(active.len() >= 8 * chunks.len() + 8 && nonzero.len() * 64 >= values.len());
    assert!(kept.is_none_or(|k| k.len() >= nonzero.len()));
    let out = active.as_mut_ptr();
    let table = compress_table();
    let factor = _mm256_set1_ps(scale);
    let mut count = 0;
    // 64 units, 8 chunks, per word of bits.
    for (w, group) in chunks.chunks(8).enumerate() {
        let word = nonzero[w] & kept.map_or(u64::MAX, |k| k[w]);
        for (j, v8) in group.iter().enumerate() {
            // SAFETY: `v8` is 8 floats; `count` is at most the units before
            // this chunk, so the 8 entries from it lie below
            // `8 · chunks.len() + 8` (asserted above).
            count = unsafe {
                let v = _mm256_mul_ps(_mm256_loadu_ps(v8.as_ptr()), factor);
                store_selected(
                    table,
                    out,
                    count,
                    (64 * w + 8 * j) as u32,
                    v,
                    (word >> (8 * j)) as u8,
                )
            };
        }
    }
    for (j, &v) in tail.iter().enumerate() {
        let i = 8 * chunks.len() + j;
        let bit = |w: &[u64]| (w[i / 64] >> (i % 64)) & 1 == 1;
        if bit(nonzero) && kept.is_none_or(bit) {
            active[count] = (i as u32, v * scale);
            count += 1;
        }
    }
    count
}

/// The lane masks of the 8 bits of `byte`: lane `j` all ones where bit `j` is set.
#[target_feature(enable = "avx2")]
#[inline]
fn lanes_of(byte: u8) -> __m256i {
    // Bit `j` to the sign bit of lane `j`, then spread over the lane.
    let shifted = _mm256_sllv_epi32(
        _mm256_set1_epi32(i32::from(byte)),
        _mm256_setr_epi32(31, 30, 29, 28, 27, 26, 25, 24),
    );
    _mm256_srai_epi32::<31>(shifted)
}

/// `out[k] = bias[k] + dot(masked, rows[k])` for every row of `rows`
/// (`out.len()` rows of `values.len()` weights), with `masked` the values
/// times `scale` where `kept` has the unit's bit, else `0.0`: the masked
/// values stay in registers, and each output is summed as the portable `dot`
/// sums it (16 lanes over the chunks of 16, then the lanes in order, then
/// the tail's chain). Rows go 4 at a time.
///
/// # Safety
///
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
pub(in crate::policy::network) unsafe fn masked_dots(
    values: &[f32],
    kept: &[u64],
    scale: f32,
    rows: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let n = values.len();
    assert!(rows.len() >= out.len() * n && bias.len() >= out.len() && kept.len() * 64 >= n);
    for (g, out) in out.chunks_mut(4).enumerate() {
        let (rows, bias) = (&rows[4 * g * n..], &bias[4 * g..]);
        // SAFETY (all four): the CPU support is the caller's; the lengths
        // were checked above.
        unsafe {
            match out.len() {
                1 => masked_dots_of::<1>(values, kept, scale, rows, bias, out),
                2 => masked_dots_of::<2>(values, kept, scale, rows, bias, out),
                3 => masked_dots_of::<3>(values, kept, scale, rows, bias, out),
                _ => masked_dots_of::<4>(values, kept, scale, rows, bias, out),
            }
        }
    }
}

/// [`masked_dots`] of `A` rows: a constant count, so that the `2A` lane
/// accumulators are registers.
///
/// # Safety
///
/// The CPU must support AVX2 and FMA; `out` holds `A` values, `rows`
/// `A · values.len()`, `bias` at least `A`, and `kept` a bit per value.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn masked_dots_of<const A: usize>(
    values: &[f32],
    kept: &[u64],
    scale: f32,
    rows: &[f32],
    bias: &[f32],
    out: &mut [f32],
) {
    let n = values.len();
    let masked_at = |i: usize| {
        if (kept[i / 64] >> (i % 64)) & 1 == 1 {
            values[i] * scale
        } else {
            0.0
        }
    };
    let factor = _mm256_set1_ps(scale);
    // lanes[k][h]: lanes 8h .. 8h + 8 of output k's 16.
    let mut lanes = [[_mm256_setzero_ps(); 2]; A];
    let chunks = n / 16;
    for c in 0..chunks {
        let bits = (kept[c / 4] >> (16 * (c % 4))) as u16;
        for h in 0..2 {
            let at = 16 * c + 8 * h;
            // SAFETY: `c < n / 16`, so values `at .. at + 8` exist, and so do
            // weights `k · n + at ..` of every row `k < A`.
            unsafe {
                let v = _mm256_mul_ps(_mm256_loadu_ps(values.as_ptr().add(at)), factor);
                let keep = lanes_of((bits >> (8 * h)) as u8);
                let m = _mm256_and_ps(v, _mm256_castsi256_ps(keep));
                for (k, lanes) in lanes.iter_mut().enumerate() {
                    let w = _mm256_loadu_ps(rows.as_ptr().add(k * n + at));
                    lanes[h] = _mm256_fmadd_ps(m, w, lanes[h]);
                }
            }
        }
    }
    for (k, (o, lanes)) in out.iter_mut().zip(&lanes).enumerate() {
        let mut sums = [0.0f32; 16];
        // SAFETY: `sums` holds 16 floats.
        unsafe {
            _mm256_storeu_ps(sums.as_mut_ptr(), lanes[0]);
            _mm256_storeu_ps(sums.as_mut_ptr().add(8), lanes[1]);
        }
        let mut tail = 0.0f32;
        for i in 16 * chunks..n {
            tail = masked_at(i).mul_add(rows[k * n + i], tail);
        }
        *o = bias[k] + (sums.iter().sum::<f32>() + tail);
    }
}

/// One row's sums over two 32-wide weight blocks (64 outputs) at once, the
/// blocks back to back in `blocks` (rows `0..n` and `n..2n`), in place:
/// `acc[32b..32b + 32] += Σ_{(i, v) ∈ list} v · block_b[i]`, the inputs in order, one
/// fused multiply-add per product. Eight accumulators stay in registers and
/// give eight independent FMA chains; each input costs one broadcast for
/// eight multiply-adds.
///
/// # Safety
///
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(in crate::policy::network) unsafe fn accumulate_64(
    acc: &mut [f32; 64],
    list: &[(u32, f32)],
    blocks: &[[f32; 32]],
) {
    let rows = blocks.len() / 2;
    let first = &blocks[..rows];
    // SAFETY (every load and store below): each pointer is the start of the
    // 64 accumulators plus `8k` (`k < 8`), or of a `[f32; 32]` weight row (`i`
    // of the first block or `rows + i` of the second, `i < rows`) plus 0, 8,
    // 16 or 24, so each 8-lane access stays inside them.
    let load = |p: *const f32, k: usize| unsafe { _mm256_loadu_ps(p.add(8 * k)) };
    let mut x: [__m256; 8] = std::array::from_fn(|k| load(acc.as_ptr(), k));
    for &(i, v) in list {
        let a = first[i as usize].as_ptr();
        // SAFETY: row `rows + i` exists since row `i` of `first` does.
        let b = unsafe { a.add(32 * rows) };
        let v = _mm256_set1_ps(v);
        for k in 0..4 {
            x[k] = _mm256_fmadd_ps(v, load(a, k), x[k]);
            x[4 + k] = _mm256_fmadd_ps(v, load(b, k), x[4 + k]);
        }
    }
    for (k, x) in x.iter().enumerate() {
        // SAFETY: as above.
        unsafe { _mm256_storeu_ps(acc.as_mut_ptr().add(8 * k), *x) };
    }
}

/// Two rows' sums over one 32-wide weight block, accumulators in registers:
/// `acc_x += Σ_{(i, v) ∈ x} v · weights[i]`, each row's inputs in order, one
/// fused multiply-add per product (so the bits of the portable FMA loop).
///
/// # Safety
///
/// The CPU must support AVX2 and FMA.
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(in crate::policy::network) unsafe fn accumulate_pair_32(
    acc_a: &mut [f32; 32],
    acc_b: &mut [f32; 32],
    a: &[(u32, f32)],
    b: &[(u32, f32)],
    weights: &[[f32; 32]],
) {
    // SAFETY (every load and store below): each pointer is the start of a
    // `[f32; 32]` (an accumulator or a weight row) plus 0, 8, 16 or 24, so
    // each 8-lane unaligned access stays inside those 32 floats.
    let load4 = |p: *const f32| -> [__m256; 4] {
        unsafe {
            [
                _mm256_loadu_ps(p),
                _mm256_loadu_ps(p.add(8)),
                _mm256_loadu_ps(p.add(16)),
                _mm256_loadu_ps(p.add(24)),
            ]
        }
    };
    let mut x = load4(acc_a.as_ptr());
    let mut y = load4(acc_b.as_ptr());
    let common = a.len().min(b.len());
    for (&(ia, va), &(ib, vb)) in a[..common].iter().zip(&b[..common]) {
        let (wa, wb) = (weights[ia as usize].as_ptr(), weights[ib as usize].as_ptr());
        let (va, vb) = (_mm256_set1_ps(va), _mm256_set1_ps(vb));
        for k in 0..4 {
            unsafe {
                x[k] = _mm256_fmadd_ps(va, _mm256_loadu_ps(wa.add(8 * k)), x[k]);
                y[k] = _mm256_fmadd_ps(vb, _mm256_loadu_ps(wb.add(8 * k)), y[k]);
            }
        }
    }
    for (acc, list) in [(&mut x, &a[common..]), (&mut y, &b[common..])] {
        for &(i, v) in list {
            let (w, v) = (weights[i as usize].as_ptr(), _mm256_set1_ps(v));
            for (k, acc) in acc.iter_mut().enumerate() {
                unsafe { *acc = _mm256_fmadd_ps(v, _mm256_loadu_ps(w.add(8 * k)), *acc) };
            }
        }
    }
    for k in 0..4 {
        unsafe {
            _mm256_storeu_ps(acc_a.as_mut_ptr().add(8 * k), x[k]);
            _mm256_storeu_ps(acc_b.as_mut_ptr().add(8 * k), y[k]);
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::*;
    use crate::rng::rng_from_seed;

    fn avx2_fma() -> bool {
        std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && PAIR_IS_UNIT_THEN_VALUE
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    fn random_values(rng: &mut crate::rng::UailRng, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| match rng.random_range(0..6) {
                0 => 0.0,
                1 => -0.0,
                2 => -rng.random_range(0.0..1.0f32),
                3 => f32::NAN,
                _ => rng.random_range(0.0..3.0),
            })
            .collect()
    }

    #[test]
    fn lists_and_masks_equal_the_portable_loops_bit_for_bit() {
        if !avx2_fma() {
            return;
        }
        let mut rng = rng_from_seed(9);
        for n in [1, 7, 8, 64, 100, 128, 203] {
            let values = random_values(&mut rng, n);
            let words = n.div_ceil(64);
            let mut nonzero = Vec::new();
            super::super::nonzero_bits(&values, &mut nonzero);
            let kept: Vec<u64> = (0..words).map(|_| rng.random()).collect();
            for (mask, scale) in [(Some(&kept[..]), 2.0f32), (None, 1.0)] {
                let mut portable = vec![(0, 0.0); n + 8];
                let count = super::super::list_active_portable(
                    &values,
                    &nonzero,
                    mask,
                    scale,
                    &mut portable,
                );
                let mut vector = vec![(0, 0.0); n + 8];
                // SAFETY: AVX2 and the layout were checked above.
                let m = unsafe { list_active(&values, &nonzero, mask, scale, &mut vector) };
                assert_eq!(count, m, "{n} values");
                for (a, b) in portable[..count].iter().zip(&vector[..count]) {
                    assert_eq!((a.0, a.1.to_bits()), (b.0, b.1.to_bits()), "{n} values");
                }
            }
            let rows: Vec<f32> = (0..6 * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let bias = [0.5, -0.25, 0.0, 1.0, -2.0, 0.125];
            let mut masked = Vec::new();
            super::super::apply_mask(&values, Some((&kept, 0.5)), &mut masked);
            for actions in 1..=6 {
                let portable: Vec<f32> = (0..actions)
                    .map(|k| bias[k] + super::super::dot::<true>(&masked, &rows[k * n..][..n]))
                    .collect();
                let mut vector = vec![7.0; actions];
                // SAFETY: AVX2 and FMA were checked above.
                unsafe { masked_dots(&values, &kept, 0.5, &rows, &bias, &mut vector) };
                assert_eq!(
                    bits(&portable),
                    bits(&vector),
                    "{n} values, {actions} outputs"
                );
            }
        }
    }

    #[test]
    fn wide_and_paired_sums_equal_the_portable_loop_bit_for_bit() {
        if !avx2_fma() {
            return;
        }
        let mut rng = rng_from_seed(4);
        let rows = 150;
        let block = |rng: &mut crate::rng::UailRng| -> Vec<[f32; 32]> {
            (0..rows)
                .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
                .collect()
        };
        let (w0, w1) = (block(&mut rng), block(&mut rng));
        let both: Vec<[f32; 32]> = w0.iter().chain(&w1).copied().collect();
        let list = |rng: &mut crate::rng::UailRng, p: f64| -> Vec<(u32, f32)> {
            let mut list = Vec::new();
            for i in 0..rows as u32 {
                if rng.random_bool(p) {
                    list.push((i, rng.random_range(-2.0..2.0)));
                }
            }
            list
        };
        for p in [0.0, 0.1, 0.5, 1.0] {
            let (a, b) = (list(&mut rng, p), list(&mut rng, p * 0.7));
            let start: [[f32; 32]; 2] =
                std::array::from_fn(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)));
            let portable = |acc: &[f32; 32], list: &[(u32, f32)], w: &[[f32; 32]]| {
                let mut acc = *acc;
                for &(i, v) in list {
                    for (o, &w) in acc.iter_mut().zip(&w[i as usize]) {
                        *o = v.mul_add(w, *o);
                    }
                }
                acc
            };
            let mut wide: [f32; 64] = std::array::from_fn(|k| start[k / 32][k % 32]);
            // SAFETY: AVX2 and FMA were checked above.
            unsafe { accumulate_64(&mut wide, &a, &both) };
            assert_eq!(bits(&wide[..32]), bits(&portable(&start[0], &a, &w0)));
            assert_eq!(bits(&wide[32..]), bits(&portable(&start[1], &a, &w1)));
            let [mut x, mut y] = start;
            // SAFETY: as above.
            unsafe { accumulate_pair_32(&mut x, &mut y, &a, &b, &w0) };
            assert_eq!(bits(&x), bits(&portable(&start[0], &a, &w0)));
            assert_eq!(bits(&y), bits(&portable(&start[1], &b, &w0)));
        }
    }
}
