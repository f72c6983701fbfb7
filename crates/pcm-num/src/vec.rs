//! Small vector kernels over [`Float`] slices.

use crate::Float;

/// Dot product Σᵢ xᵢ yᵢ over the common length (eight partial sums, so it vectorises).
///
/// # Panics
/// If the lengths differ.
#[track_caller]
pub fn dot<T: Float>(x: &[T], y: &[T]) -> T {
    assert_eq!(x.len(), y.len(), "dot: lengths differ");
    let mut acc = [T::ZERO; 8];
    let xc = x.chunks_exact(8);
    let yc = y.chunks_exact(8);
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (a, b) in xc.zip(yc) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut s = T::ZERO;
    for (a, b) in xr.iter().zip(yr) {
        s += *a * *b;
    }
    acc.iter().fold(s, |s, &a| s + a)
}

/// `y ← y + α·x`.
///
/// # Panics
/// If the lengths differ.
#[track_caller]
pub fn axpy<T: Float>(alpha: T, x: &[T], y: &mut [T]) {
    assert_eq!(x.len(), y.len(), "axpy: lengths differ");
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// `x ← α·x`.
pub fn scale<T: Float>(alpha: T, x: &mut [T]) {
    for v in x {
        *v *= alpha;
    }
}

/// Σᵢ xᵢ² (the squared Euclidean norm).
pub fn sum_sq<T: Float>(x: &[T]) -> T {
    dot(x, x)
}

/// True when no element is NaN or ±inf.
pub fn all_finite<T: Float>(x: &[T]) -> bool {
    x.iter().all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_match_loops() {
        let x: Vec<f64> = (0..19).map(|i| i as f64 * 0.5 - 3.0).collect();
        let y: Vec<f64> = (0..19).map(|i| (i * i) as f64 * 0.1).collect();
        let want: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
        assert!((dot(&x, &y) - want).abs() < 1e-12);
        let mut z = y.clone();
        axpy(2.0, &x, &mut z);
        for i in 0..19 {
            assert_eq!(z[i], y[i] + 2.0 * x[i]);
        }
        scale(0.5, &mut z);
        assert_eq!(z[3], 0.5 * (y[3] + 2.0 * x[3]));
        assert!((sum_sq(&x) - x.iter().map(|a| a * a).sum::<f64>()).abs() < 1e-12);
        assert!(all_finite(&x));
        assert!(!all_finite(&[1.0, f64::NAN]));
        assert!(!all_finite(&[f32::INFINITY]));
    }
}
