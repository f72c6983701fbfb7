//! Training benchmark of the LSTM surrogate: babble the default 21,000 samples on the twin, train
//! with a preset, print per-epoch progress, the wall time, one-step metrics, and 10-step
//! rollout errors on held-out babbling and on policy-like trajectories against the twin.
//!
//! `cargo bench -p pcm-surrogate --bench surrogate_train` with, optionally,
//! `PCM_PRESET=paper|default`, `PCM_VARIANT=narx|pressures`, `PCM_EPOCHS=N`, `PCM_THREADS=N`,
//! `PCM_SAMPLES=N`, `PCM_LR=x`, `PCM_SEED=N`, `PCM_MIX=f` (replace the last fraction f of the
//! babbling by policy-like excitation: rest, then random increments; see below).

use pcm_data::{Dataset, Sample};
use pcm_surrogate::{
    evaluate, policy_like_rollouts, train, EvalOptions, Preset, TrainConfig, Variant,
};
use pcm_twin::babble::{babble, BabbleConfig};
use pcm_twin::{Twin, TwinConfig};
use std::time::Instant;

fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// Continue `ds` up to `samples` rows with policy-like excitation on the same twin (no reset,
/// so the rows stay one continuous trajectory): blocks of 20 periods at zero pressure (the arm
/// vents and settles) followed by 10 random increments of up to ±100 kPa per muscle.
fn policy_like_excitation(twin: &mut Twin, ds: &mut Dataset, samples: usize, seed: u64) {
    use pcm_core::Dynamics;
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let dt = twin.dt();
    // The twin has already applied the last babbling command: its tip is the next row's x.
    let mut x = twin.true_tip();
    let mut u = *ds.u.last().expect("babble rows");
    while ds.len() < samples {
        for k in 0..30 {
            if ds.len() == samples {
                break;
            }
            if k < 20 {
                u = [0.0; 6];
            } else {
                for v in &mut u {
                    *v = (*v + rng.gen_range(-100.0..=100.0)).clamp(0.0, 600.0);
                }
            }
            ds.push(Sample {
                t: ds.len() as f64 * dt,
                u,
                x,
            });
            x = twin.step(&u).expect("step");
        }
    }
}

fn main() {
    let preset: Preset = env("PCM_PRESET").unwrap_or(Preset::Default);
    let mut cfg = TrainConfig::preset(preset);
    if let Some(v) = env::<Variant>("PCM_VARIANT") {
        cfg.variant = v;
    }
    if let Some(e) = env("PCM_EPOCHS") {
        cfg.epochs = e;
    }
    if let Some(t) = env("PCM_THREADS") {
        cfg.threads = t;
    }
    if let Some(lr) = env("PCM_LR") {
        cfg.lr = lr;
    }
    if let Some(s) = env("PCM_SEED") {
        cfg.seed = s;
    }
    let samples = env("PCM_SAMPLES").unwrap_or(21_000);
    let t0 = Instant::now();
    let mut twin = Twin::default();
    let bcfg = BabbleConfig {
        samples,
        ..BabbleConfig::default()
    };
    let mix: f64 = env("PCM_MIX").unwrap_or(0.0);
    let bcfg = BabbleConfig {
        samples: ((samples as f64) * (1.0 - mix)).round() as usize,
        ..bcfg
    };
    let mut ds = babble(&mut twin, &bcfg, 1, |_| {}).expect("babble");
    if mix > 0.0 {
        policy_like_excitation(&mut twin, &mut ds, samples, 11);
    }
    println!(
        "babbled {} samples in {:.2} s",
        ds.len(),
        t0.elapsed().as_secs_f64()
    );
    println!("config: {}", serde_json::to_string(&cfg).unwrap());
    let out = train(&ds, &cfg, |r| {
        println!(
            "epoch {:2}/{} lr {:.2e} loss {:.5} train_rmse {:.4} val_rmse {:.4} norm {:.3} mm  [{:.1} s]",
            r.epoch, r.epochs, r.lr, r.train_loss, r.train_rmse, r.val_rmse_norm, r.val_rmse_mm, r.elapsed_s
        );
        true
    })
    .expect("train");
    println!("train wall time {:.2} s", out.train_seconds);
    println!(
        "train: {}",
        serde_json::to_string(&out.train_metrics).unwrap()
    );
    let (_, val) = ds.split(cfg.train_fraction);
    let vm = evaluate(&out.model, &val, &EvalOptions::default()).expect("eval");
    println!("validation: {}", serde_json::to_string(&vm).unwrap());
    let clean = Twin::new(TwinConfig {
        noise_mm: 0.0,
        ..TwinConfig::default()
    })
    .expect("twin");
    let mut ws = out.model.workspace(1);
    let mut t2 = clean.clone();
    use pcm_core::Dynamics;
    let rest = t2.reset(&[0.0; 6], 0).expect("reset");
    println!(
        "settled at zero pressure: surrogate {:?}, twin {:?}",
        out.model.settle(&[0.0; 6], &mut ws),
        rest
    );
    let pl = policy_like_rollouts(&out.model, &clean, 200, 10, 100.0, 7).expect("rollouts");
    println!("policy-like: {}", serde_json::to_string(&pl).unwrap());
}
