//! Small dense linear algebra over any [`Scalar`] (the D × D matrices of moment matching, D ≤ a
//! dozen): Cholesky factorisation A = L Lᵀ of a symmetric positive-definite matrix, solves and
//! determinants. Matrices are row-major `Vec`s.

use crate::error::PilcoError;
use crate::scalar::Scalar;

/// The Cholesky factor L (lower triangular, row-major d × d) of the symmetric matrix `a`, or
/// [`PilcoError::NotPositiveDefinite`] naming `what` when a pivot is not positive and finite.
pub fn cholesky<T: Scalar>(a: &[T], d: usize, what: &'static str) -> Result<Vec<T>, PilcoError> {
    let mut l = vec![T::cst(0.0); d * d];
    for i in 0..d {
        for j in 0..=i {
            let mut s = a[i * d + j];
            for k in 0..j {
                s = s - l[i * d + k] * l[j * d + k];
            }
            if i == j {
                let v = s.val();
                if !(v > 0.0 && v.is_finite()) {
                    return Err(PilcoError::NotPositiveDefinite { what, pivot: v });
                }
                l[i * d + i] = s.sqrt();
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
    }
    Ok(l)
}

/// Solve L Lᵀ x = b for one right-hand side, given the Cholesky factor L.
pub fn chol_solve<T: Scalar>(l: &[T], d: usize, b: &[T]) -> Vec<T> {
    let mut y = b.to_vec();
    for i in 0..d {
        let mut s = y[i];
        for k in 0..i {
            s = s - l[i * d + k] * y[k];
        }
        y[i] = s / l[i * d + i];
    }
    for i in (0..d).rev() {
        let mut s = y[i];
        for k in i + 1..d {
            s = s - l[k * d + i] * y[k];
        }
        y[i] = s / l[i * d + i];
    }
    y
}

/// det A = Π L_ii² from the Cholesky factor.
pub fn chol_det<T: Scalar>(l: &[T], d: usize) -> T {
    let mut p = T::cst(1.0);
    for i in 0..d {
        p = p * l[i * d + i] * l[i * d + i];
    }
    p
}

/// A⁻¹ from the Cholesky factor (d solves).
pub fn chol_inverse<T: Scalar>(l: &[T], d: usize) -> Vec<T> {
    let mut inv = vec![T::cst(0.0); d * d];
    for c in 0..d {
        let mut e = vec![T::cst(0.0); d];
        e[c] = T::cst(1.0);
        let x = chol_solve(l, d, &e);
        for r in 0..d {
            inv[r * d + c] = x[r];
        }
    }
    // Symmetrise: the inverse of a symmetric matrix is symmetric; rounding is not.
    for r in 0..d {
        for c in 0..r {
            let m = (inv[r * d + c] + inv[c * d + r]) * 0.5;
            inv[r * d + c] = m;
            inv[c * d + r] = m;
        }
    }
    inv
}

/// y = A x for a row-major r × c matrix A.
pub fn matvec<T: Scalar>(a: &[T], r: usize, c: usize, x: &[T]) -> Vec<T> {
    (0..r)
        .map(|i| {
            let mut s = T::cst(0.0);
            for k in 0..c {
                s += a[i * c + k] * x[k];
            }
            s
        })
        .collect()
}

/// x · y.
pub fn dot<T: Scalar>(x: &[T], y: &[T]) -> T {
    let mut s = T::cst(0.0);
    for (a, b) in x.iter().zip(y) {
        s += *a * *b;
    }
    s
}
