//! Conjugate gradients for F x = b with F symmetric positive definite, given only products F·v.

use crate::MamlError;
use pcm_num::Float;

/// Result of [`conjugate_gradient`].
#[derive(Debug, Clone)]
pub struct CgResult<T> {
    /// The approximate solution x.
    pub x: Vec<T>,
    /// Iterations run.
    pub iterations: usize,
    /// Final residual norm ‖b − F x‖ (as tracked by the recursion).
    pub residual: f64,
    /// The final residual vector r = b − F x as tracked by the recursion
    /// r ← r − α F p: in exact arithmetic equal to b − F x, so xᵀF x = xᵀ(b − r) costs no
    /// further product.
    pub r: Vec<T>,
}

impl<T: Float> CgResult<T> {
    /// xᵀF x = xᵀ(b − r) from the right-hand side `b` and the tracked residual (exact in exact
    /// arithmetic, since r = b − Σ α_j F p_j = b − F x), accumulated in f64.
    pub fn curvature(&self, b: &[T]) -> f64 {
        self.x
            .iter()
            .zip(b)
            .zip(&self.r)
            .map(|((x, b), r)| x.to_f64() * (b.to_f64() - r.to_f64()))
            .sum()
    }
}

fn dot64<T: Float>(a: &[T], b: &[T]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x.to_f64() * y.to_f64()).sum()
}

/// Solve F x = b from x₀ = 0 by at most `iterations` CG steps, stopping early when the
/// residual norm falls below `tol`:
/// α = rᵀr / pᵀFp, x ← x + α p, r ← r − α F p, p ← r + (r'ᵀr'/rᵀr) p.
///
/// Errors when a product is non-finite or the curvature pᵀFp is not positive (F not SPD along p);
/// the caller then rejects the step.
pub fn conjugate_gradient<T: Float, F>(
    mut fvp: F,
    b: &[T],
    iterations: usize,
    tol: f64,
) -> Result<CgResult<T>, MamlError>
where
    F: FnMut(&[T]) -> Result<Vec<T>, MamlError>,
{
    let mut x = vec![T::ZERO; b.len()];
    let mut r = b.to_vec();
    let mut p = b.to_vec();
    let mut rr = dot64(&r, &r);
    if !rr.is_finite() {
        return Err(MamlError::NonFinite("CG right-hand side".into()));
    }
    let mut it = 0;
    while it < iterations && rr.sqrt() > tol {
        let fp = fvp(&p)?;
        let pfp = dot64(&p, &fp);
        if !pfp.is_finite() {
            return Err(MamlError::NonFinite(format!(
                "CG curvature at iteration {it}"
            )));
        }
        if pfp <= 0.0 {
            return Err(MamlError::NonFinite(format!(
                "CG: non-positive curvature pᵀFp = {pfp:e} at iteration {it}"
            )));
        }
        let alpha = rr / pfp;
        let a = T::from_f64(alpha);
        for i in 0..x.len() {
            x[i] += a * p[i];
            r[i] -= a * fp[i];
        }
        let rr_new = dot64(&r, &r);
        let beta = T::from_f64(rr_new / rr);
        for i in 0..p.len() {
            p[i] = r[i] + beta * p[i];
        }
        rr = rr_new;
        it += 1;
    }
    Ok(CgResult {
        x,
        iterations: it,
        residual: rr.sqrt(),
        r,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn solves_a_random_spd_system() {
        let n = 12;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let m: Vec<f64> = (0..n * n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        // A = MᵀM + 0.5 I
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>()
                    + if i == j { 0.5 } else { 0.0 };
            }
        }
        let b: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mul = |v: &[f64]| -> Result<Vec<f64>, MamlError> {
            Ok((0..n)
                .map(|i| (0..n).map(|j| a[i * n + j] * v[j]).sum())
                .collect())
        };
        let res = conjugate_gradient(mul, &b, 3 * n, 1e-12).unwrap();
        let ax = mul(&res.x).unwrap();
        let err = ax
            .iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-8, "residual {err}");
        assert!(res.residual < 1e-8);
    }

    #[test]
    fn the_tracked_residual_gives_the_curvature_of_a_partial_solve() {
        // Few iterations on an ill-conditioned system: x is far from the solution, r far
        // from 0, and xᵀ(b − r) must still be xᵀA x computed with a fresh product.
        let n = 40;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let m: Vec<f64> = (0..n * n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] = (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>()
                    + if i == j { 1e-3 * (1 + i) as f64 } else { 0.0 };
            }
        }
        let b: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mul = |v: &[f64]| -> Result<Vec<f64>, MamlError> {
            Ok((0..n)
                .map(|i| (0..n).map(|j| a[i * n + j] * v[j]).sum())
                .collect())
        };
        for iters in [1, 3, 7] {
            let res = conjugate_gradient(mul, &b, iters, 0.0).unwrap();
            assert_eq!(res.iterations, iters);
            let ax = mul(&res.x).unwrap();
            let direct: f64 = res.x.iter().zip(&ax).map(|(x, y)| x * y).sum();
            let tracked = res.curvature(&b);
            assert!(res.residual > 1e-3, "{iters} iterations already converged");
            assert!(
                (tracked - direct).abs() <= 1e-10 * direct.abs(),
                "{iters} iterations: tracked {tracked} vs direct {direct}"
            );
            for (r, (bi, y)) in res.r.iter().zip(b.iter().zip(&ax)) {
                assert!((r - (bi - y)).abs() < 1e-10, "tracked residual off");
            }
        }
    }

    #[test]
    fn indefinite_or_non_finite_products_are_errors() {
        let b = vec![1.0, 1.0];
        let neg = |v: &[f64]| -> Result<Vec<f64>, MamlError> { Ok(vec![-v[0], -v[1]]) };
        assert!(conjugate_gradient(neg, &b, 5, 1e-10).is_err());
        let nan = |v: &[f64]| -> Result<Vec<f64>, MamlError> { Ok(vec![f64::NAN, v[1]]) };
        assert!(conjugate_gradient(nan, &b, 5, 1e-10).is_err());
    }
}
