//! Dense matrix products `C ← α·op(A)·op(B) + β·C` on row-major slices, over faer.

use crate::float::sealed::{Sealed, Token};
use crate::Float;
use faer::Par;

/// A read-only row-major matrix view: element (i, j) of the stored matrix is
/// `data[i * stride + j]`, optionally used transposed ([`View::t`]).
///
/// `rows()`/`cols()` report the shape of the matrix *as used* (after the transpose flag).
///
/// Invariant (relied on by the SIMD kernels): `stride ≥ cols` and `data` holds at least
/// `(rows − 1)·stride + cols` elements when `rows, cols > 0`. Established by
/// [`View::with_stride`]; the fields are private to this module and never change afterwards
/// ([`View::t`] only flips the transpose flag).
#[derive(Debug, Clone, Copy)]
pub struct View<'a, T> {
    data: &'a [T],
    rows: usize,
    cols: usize,
    stride: usize,
    trans: bool,
}

impl<'a, T: Float> View<'a, T> {
    /// A contiguous row-major `rows × cols` matrix (`stride = cols`).
    ///
    /// # Panics
    /// If `data.len() < rows * cols`.
    #[track_caller]
    pub fn new(data: &'a [T], rows: usize, cols: usize) -> Self {
        Self::with_stride(data, rows, cols, cols)
    }

    /// A row-major `rows × cols` matrix whose rows start `stride` elements apart (e.g. a block of
    /// columns of a wider matrix).
    ///
    /// # Panics
    /// If `stride < cols`, `data` is too short to hold the last row, or the element count
    /// overflows `usize`.
    #[track_caller]
    pub fn with_stride(data: &'a [T], rows: usize, cols: usize, stride: usize) -> Self {
        assert!(stride >= cols, "View: stride {stride} < cols {cols}");
        let need = required_len("View", rows, cols, stride);
        assert!(
            data.len() >= need,
            "View: {rows}x{cols} (stride {stride}) needs {need} elements, slice has {}",
            data.len()
        );
        Self {
            data,
            rows,
            cols,
            stride,
            trans: false,
        }
    }

    /// The transpose (no copy: flips a flag).
    pub fn t(self) -> Self {
        Self {
            trans: !self.trans,
            ..self
        }
    }

    /// Number of rows of the matrix as used.
    pub fn rows(&self) -> usize {
        if self.trans {
            self.cols
        } else {
            self.rows
        }
    }

    /// Number of columns of the matrix as used.
    pub fn cols(&self) -> usize {
        if self.trans {
            self.rows
        } else {
            self.cols
        }
    }

    /// Whether the view is used transposed.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn is_transposed(&self) -> bool {
        self.trans
    }

    /// Distance between the starts of two stored rows.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn stride(&self) -> usize {
        self.stride
    }

    /// The stored elements.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn data(&self) -> &'a [T] {
        self.data
    }

    fn faer(&self) -> faer::MatRef<'a, T> {
        let m = faer::MatRef::from_row_major_slice_with_stride(
            &self.data[..required_len("View", self.rows, self.cols, self.stride)],
            self.rows,
            self.cols,
            self.stride.max(1),
        );
        if self.trans {
            m.transpose()
        } else {
            m
        }
    }
}

/// A mutable row-major matrix view: element (i, j) is `data[i * stride + j]`.
///
/// Invariant as for [`View`], established by [`ViewMut::with_stride`].
#[derive(Debug)]
pub struct ViewMut<'a, T> {
    data: &'a mut [T],
    rows: usize,
    cols: usize,
    stride: usize,
}

impl<'a, T: Float> ViewMut<'a, T> {
    /// A contiguous row-major `rows × cols` matrix.
    ///
    /// # Panics
    /// If `data.len() < rows * cols`.
    #[track_caller]
    pub fn new(data: &'a mut [T], rows: usize, cols: usize) -> Self {
        Self::with_stride(data, rows, cols, cols)
    }

    /// A row-major `rows × cols` matrix whose rows start `stride` elements apart.
    ///
    /// # Panics
    /// If `stride < cols`, `data` is too short to hold the last row, or the element count
    /// overflows `usize`.
    #[track_caller]
    pub fn with_stride(data: &'a mut [T], rows: usize, cols: usize, stride: usize) -> Self {
        assert!(stride >= cols, "ViewMut: stride {stride} < cols {cols}");
        let need = required_len("ViewMut", rows, cols, stride);
        assert!(
            data.len() >= need,
            "ViewMut: {rows}x{cols} (stride {stride}) needs {need} elements, slice has {}",
            data.len()
        );
        Self {
            data,
            rows,
            cols,
            stride,
        }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Distance between the starts of two rows.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn stride(&self) -> usize {
        self.stride
    }

    /// The elements, from (0, 0) on.
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn into_data(self) -> &'a mut [T] {
        self.data
    }

    /// Sets every element of the matrix (not the gaps between rows) to `v`.
    pub(crate) fn fill(self, v: T) {
        let (rows, cols, stride) = (self.rows, self.cols, self.stride);
        if rows == 0 || cols == 0 {
            return;
        }
        for r in 0..rows {
            self.data[r * stride..r * stride + cols].fill(v);
        }
    }
}

/// Elements a `rows × cols` row-major matrix with the given row stride spans.
///
/// # Panics
/// If the count overflows `usize` (so a huge `stride` cannot wrap around to a small length).
#[track_caller]
fn required_len(what: &str, rows: usize, cols: usize, stride: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(cols))
            .unwrap_or_else(|| panic!("{what}: {rows}x{cols} (stride {stride}) overflows usize"))
    }
}

/// General matrix product `C ← α·op(A)·op(B) + β·C` (BLAS `gemm` semantics).
///
/// `op(A)` is `m × k`, `op(B)` is `k × n`, `C` is `m × n`; transposes are expressed with
/// [`View::t`]. As in BLAS, when `β = 0` the previous contents of `C` are not read (NaNs in `C`
/// do not propagate). `par` is faer's parallelism (`Par::Seq` for the small products inside
/// networks, whose parallelism is better placed one level up).
///
/// ```
/// use pcm_num::{gemm, Par, View, ViewMut};
/// let a = [1.0f64, 2.0, 3.0, 4.0]; // [[1, 2], [3, 4]]
/// let b = [1.0f64, 0.0, 1.0, 1.0]; // [[1, 0], [1, 1]]
/// let mut c = [0.0f64; 4];
/// // C = A · Bᵀ = [[1, 3], [3, 7]]
/// gemm(1.0, View::new(&a, 2, 2), View::new(&b, 2, 2).t(), 0.0, ViewMut::new(&mut c, 2, 2), Par::Seq);
/// assert_eq!(c, [1.0, 3.0, 3.0, 7.0]);
/// ```
///
/// # Panics
/// If the shapes are incompatible (`op(A).cols() != op(B).rows()`, or `C` is not
/// `op(A).rows() × op(B).cols()`).
#[track_caller]
pub fn gemm<T: Float>(
    alpha: T,
    a: View<'_, T>,
    b: View<'_, T>,
    beta: T,
    c: ViewMut<'_, T>,
    par: Par,
) {
    let (m, k) = (a.rows(), a.cols());
    let (kb, n) = (b.rows(), b.cols());
    assert!(
        k == kb && c.rows == m && c.cols == n,
        "gemm: shape mismatch: op(A) {m}x{k}, op(B) {kb}x{n}, C {}x{} (need op(A) m×k, op(B) k×n, C m×n)",
        c.rows,
        c.cols
    );
    if m == 0 || n == 0 {
        return;
    }
    let need = required_len("ViewMut", c.rows, c.cols, c.stride);
    let data = &mut c.data[..need];
    if beta != T::ONE && beta != T::ZERO {
        for r in 0..m {
            for v in &mut data[r * c.stride..r * c.stride + n] {
                *v *= beta;
            }
        }
    }
    if k == 0 {
        if beta == T::ZERO {
            for r in 0..m {
                data[r * c.stride..r * c.stride + n].fill(T::ZERO);
            }
        }
        return;
    }
    // Built as the transpose of a column-major view: faer 0.24.4's
    // `MatMut::from_row_major_slice_with_stride_mut` swaps the strides (lays the data out
    // column-major), which would write outside the block.
    let dst = faer::MatMut::from_column_major_slice_with_stride_mut(data, n, m, c.stride.max(1))
        .transpose_mut();
    <T as Sealed>::faer_matmul(
        Token::new(),
        dst,
        beta != T::ZERO,
        a.faer(),
        b.faer(),
        alpha,
        par,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(
        alpha: f64,
        a: &[f64],
        (ar, ac, ta): (usize, usize, bool),
        b: &[f64],
        (br, bc, tb): (usize, usize, bool),
        beta: f64,
        c: &mut [f64],
    ) {
        let (m, k) = if ta { (ac, ar) } else { (ar, ac) };
        let n = if tb { br } else { bc };
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0;
                for l in 0..k {
                    let av = if ta { a[l * ac + i] } else { a[i * ac + l] };
                    let bv = if tb { b[j * bc + l] } else { b[l * bc + j] };
                    s += av * bv;
                }
                c[i * n + j] = alpha * s + beta * c[i * n + j];
            }
        }
    }

    fn fill(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 33) as f64 / (1u64 << 31) as f64) - 0.5
            })
            .collect()
    }

    #[test]
    fn matches_naive_for_all_transposes_and_betas() {
        let (m, n, k) = (5, 7, 3);
        for ta in [false, true] {
            for tb in [false, true] {
                for beta in [0.0, 1.0, -0.5] {
                    let a = fill(m * k, 1);
                    let b = fill(k * n, 2);
                    let c0 = fill(m * n, 3);
                    let (ar, ac) = if ta { (k, m) } else { (m, k) };
                    let (br, bc) = if tb { (n, k) } else { (k, n) };
                    let mut want = c0.clone();
                    naive(1.5, &a, (ar, ac, ta), &b, (br, bc, tb), beta, &mut want);
                    let mut got = c0.clone();
                    let va = View::new(&a, ar, ac);
                    let vb = View::new(&b, br, bc);
                    gemm(
                        1.5,
                        if ta { va.t() } else { va },
                        if tb { vb.t() } else { vb },
                        beta,
                        ViewMut::new(&mut got, m, n),
                        Par::Seq,
                    );
                    for (g, w) in got.iter().zip(&want) {
                        assert!(
                            (g - w).abs() < 1e-12,
                            "ta={ta} tb={tb} beta={beta}: {g} vs {w}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn strided_blocks_and_beta_zero_ignores_nan() {
        // A is the left 2 columns of a 3x4 matrix; C is the right 2 columns of a 3x5 buffer.
        let a = fill(12, 4);
        let b = fill(4, 5); // 2x2
        let mut c = [f64::NAN; 15];
        gemm(
            1.0,
            View::with_stride(&a, 3, 2, 4),
            View::new(&b, 2, 2),
            0.0,
            ViewMut::with_stride(&mut c[3..], 3, 2, 5),
            Par::Seq,
        );
        for i in 0..3 {
            for j in 0..2 {
                let want = a[i * 4] * b[j] + a[i * 4 + 1] * b[2 + j];
                assert!((c[3 + i * 5 + j] - want).abs() < 1e-14);
            }
            assert!(c[i * 5].is_nan(), "outside the block untouched");
        }
    }

    #[test]
    fn f32_agrees_with_f64() {
        let a = fill(6 * 4, 7);
        let b = fill(4 * 3, 8);
        let mut c64 = vec![0.0; 18];
        gemm(
            1.0,
            View::new(&a, 6, 4),
            View::new(&b, 4, 3),
            0.0,
            ViewMut::new(&mut c64, 6, 3),
            Par::Seq,
        );
        let a32: Vec<f32> = a.iter().map(|&v| v as f32).collect();
        let b32: Vec<f32> = b.iter().map(|&v| v as f32).collect();
        let mut c32 = vec![0.0f32; 18];
        gemm(
            1.0,
            View::new(&a32, 6, 4),
            View::new(&b32, 4, 3),
            0.0,
            ViewMut::new(&mut c32, 6, 3),
            Par::Seq,
        );
        for (x, y) in c32.iter().zip(&c64) {
            assert!((*x as f64 - y).abs() < 1e-6);
        }
    }

    #[test]
    fn empty_inner_dimension_scales_c() {
        let a: [f64; 0] = [];
        let mut c = [2.0, 4.0];
        gemm(
            1.0,
            View::new(&a, 2, 0),
            View::new(&a, 0, 1),
            0.5,
            ViewMut::new(&mut c, 2, 1),
            Par::Seq,
        );
        assert_eq!(c, [1.0, 2.0]);
    }

    #[test]
    #[should_panic(expected = "gemm: shape mismatch")]
    fn shape_mismatch_panics_with_message() {
        let a = [0.0f64; 6];
        let mut c = [0.0f64; 4];
        gemm(
            1.0,
            View::new(&a, 2, 3),
            View::new(&a, 2, 3),
            0.0,
            ViewMut::new(&mut c, 2, 2),
            Par::Seq,
        );
    }
}
