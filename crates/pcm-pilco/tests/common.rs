//! Shared test helpers: random GP models in f64.
#![allow(dead_code)]

use pcm_pilco::{GpModel, SeArd};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A model with `n` random inputs of dimension `d` in [−1, 1]^d, `e` smooth random targets and
/// random hyperparameters (length-scales 0.5–1.5, σ_f 0.5–1, σ_n 0.05).
pub fn random_model(n: usize, d: usize, e: usize, seed: u64) -> GpModel {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x: Vec<f64> = (0..n * d).map(|_| rng.gen_range(-1.0..1.0)).collect();
    let ys: Vec<Vec<f64>> = (0..e)
        .map(|a| {
            (0..n)
                .map(|i| {
                    let xi = &x[i * d..(i + 1) * d];
                    (xi.iter()
                        .enumerate()
                        .map(|(k, v)| v * (k + a + 1) as f64)
                        .sum::<f64>())
                    .sin()
                        * 0.3
                        + rng.gen_range(-0.02..0.02)
                })
                .collect()
        })
        .collect();
    let hyps: Vec<SeArd> = (0..e)
        .map(|_| SeArd {
            log_ell: (0..d).map(|_| rng.gen_range(0.5f64..1.5).ln()).collect(),
            log_sf: rng.gen_range(0.5f64..1.0).ln(),
            log_sn: 0.05f64.ln(),
        })
        .collect();
    GpModel::new(x, n, d, &ys, &hyps).expect("random model")
}
