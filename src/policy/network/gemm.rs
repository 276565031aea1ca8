//! One checked entry point to a maintained single-precision matrix product.
//!
//! The hand-written training pass ([`FastTrainer`](super::fast_train)) and
//! the camera sampling pass multiply strided `f32` matrices. The product
//! itself is the `gemm` crate's (runtime dispatch to AVX-512, AVX2+FMA or
//! portable kernels), run on the calling thread so that results depend only
//! on the inputs and the machine's instruction set. This wrapper checks
//! every index the product touches against its slice before the `unsafe`
//! call.

/// A matrix view: `data[r * rs + c * cs]` is element `(r, c)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct View<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

impl<'a> View<'a> {
    /// A row-major `[rows, cols]` matrix.
    pub fn rows(data: &'a [f32], cols: usize) -> Self {
        View {
            data,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose of a row-major matrix with `cols` columns.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        View {
            data,
            rs: 1,
            cs: cols,
        }
    }
}

/// One past the largest index of a `rows × cols` matrix with strides `rs`, `cs`.
fn span(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * rs + (cols - 1) * cs + 1
    }
}

/// `c = a · b` (`accumulate`: `c += a · b`) for `a` `[m, k]`, `b` `[k, n]`
/// and a row-major `c` `[m, n]` with row stride `c_rs`.
///
/// # Panics
///
/// When a view is too short for its shape (a caller's bug: every caller
/// sizes its buffers from the same layout).
#[allow(clippy::too_many_arguments)]
pub(crate) fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: View<'_>,
    b: View<'_>,
    c: &mut [f32],
    c_rs: usize,
    accumulate: bool,
) {
    assert!(
        span(m, k, a.rs, a.cs) <= a.data.len(),
        "gemm: lhs too short"
    );
    assert!(
        span(k, n, b.rs, b.cs) <= b.data.len(),
        "gemm: rhs too short"
    );
    assert!(span(m, n, c_rs, 1) <= c.len(), "gemm: dst too short");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                c[r * c_rs..r * c_rs + n].fill(0.0);
            }
        }
        return;
    }
    let stride = |s: usize| isize::try_from(s).expect("stride fits isize");
    // SAFETY: the asserts above prove that every element `(r, c)` the product
    // reads (`a`: r < m, c < k; `b`: r < k, c < n) or writes (`c`: r < m,
    // c < n) lies inside its slice; `c` is a unique borrow, so it cannot
    // alias `a` or `b`; `Parallelism::None` keeps the work on this thread.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            stride(c_rs),
            accumulate,
            a.data.as_ptr(),
            stride(a.cs),
            stride(a.rs),
            b.data.as_ptr(),
            stride(b.cs),
            stride(b.rs),
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, k: usize, n: usize, a: View<'_>, b: View<'_>) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for r in 0..m {
            for j in 0..n {
                let mut s = 0.0f64;
                for i in 0..k {
                    s += f64::from(a.data[r * a.rs + i * a.cs])
                        * f64::from(b.data[i * b.rs + j * b.cs]);
                }
                c[r * n + j] = s as f32;
            }
        }
        c
    }

    #[test]
    fn strided_products_match_a_naive_loop() {
        let (m, k, n) = (7, 13, 33);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 17) % 7) as f32 * 0.25).collect();
        for (av, bv) in [
            (View::rows(&a, k), View::rows(&b, n)),
            (View::transposed(&a, m), View::transposed(&b, k)),
        ] {
            let expected = naive(m, k, n, av, bv);
            let mut c = vec![0.0f32; m * n];
            sgemm(m, k, n, av, bv, &mut c, n, false);
            for (x, y) in c.iter().zip(&expected) {
                assert!((x - y).abs() < 1e-4, "{x} vs {y}");
            }
            sgemm(m, k, n, av, bv, &mut c, n, true);
            for (x, y) in c.iter().zip(&expected) {
                assert!((x - 2.0 * y).abs() < 1e-3, "{x} vs 2 × {y}");
            }
        }
    }

    #[test]
    #[should_panic(expected = "rhs too short")]
    fn short_views_are_refused() {
        let a = vec![0.0f32; 6];
        let b = vec![0.0f32; 5];
        let mut c = vec![0.0f32; 4];
        sgemm(
            2,
            3,
            2,
            View::rows(&a, 3),
            View::rows(&b, 2),
            &mut c,
            2,
            false,
        );
    }
}
