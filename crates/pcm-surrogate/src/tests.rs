//! Tests of the surrogate beyond the LSTM kernels: training, files, dynamics, bad inputs.

use super::*;
use pcm_core::{BatchDynamics, Dynamics};
use pcm_data::Dataset;
use pcm_twin::babble::{babble, BabbleConfig};
use pcm_twin::Twin;
use std::path::Path;

fn twin_data(samples: usize, seed: u64) -> Dataset {
    let mut twin = Twin::default();
    let cfg = BabbleConfig {
        samples,
        ..BabbleConfig::default()
    };
    babble(&mut twin, &cfg, seed, |_| {}).unwrap()
}

fn tiny_config(variant: Variant) -> TrainConfig {
    TrainConfig {
        variant,
        hidden: 12,
        epochs: 25,
        batch_size: 16,
        lr: 1e-2,
        lr_decay_every: 10,
        threads: 2,
        ..TrainConfig::default()
    }
}

/// RMSE (mm) of predicting "no motion", x_{k+1} = x_k, on the validation block.
fn persistence_rmse_mm(ds: &Dataset, frac: f64) -> f64 {
    let (_, val) = ds.split(frac);
    let n = val.len() - 1;
    let s: f64 = (0..n)
        .map(|k| {
            (0..3)
                .map(|a| (val.x[k + 1][a] - val.x[k][a]).powi(2))
                .sum::<f64>()
        })
        .sum();
    (s / (3 * n) as f64).sqrt()
}

#[test]
fn small_training_run_beats_persistence_and_generalises() {
    let ds = twin_data(1500, 3);
    for variant in [Variant::Narx, Variant::Pressures] {
        let cfg = tiny_config(variant);
        let mut seen = 0;
        let out = train(&ds, &cfg, |r| {
            seen += 1;
            assert!(r.val_rmse_mm.is_finite());
            true
        })
        .unwrap();
        assert_eq!(seen, cfg.epochs);
        assert!(!out.stopped_early);
        let base = persistence_rmse_mm(&ds, cfg.train_fraction);
        let v = &out.val_metrics;
        // Only NARX sees x_k, so only NARX can be asked to beat "no motion".
        assert!(
            variant == Variant::Pressures || v.rmse_mm < 0.6 * base,
            "{variant}: validation RMSE {:.2} mm vs persistence {base:.2} mm",
            v.rmse_mm
        );
        let r2_min = if variant == Variant::Narx { 0.95 } else { 0.8 };
        assert!(v.r2 > r2_min, "{variant}: R² {}", v.r2);
        eprintln!(
            "{variant}: val {:.2} mm, R² {:.4}, persistence {base:.2} mm",
            v.rmse_mm, v.r2
        );
        // Loss went down.
        assert!(out.epochs.last().unwrap().train_loss < 0.8 * out.epochs[0].train_loss);
        // The recorded metrics match a fresh evaluation.
        let (_, val) = ds.split(cfg.train_fraction);
        let m = evaluate(&out.model, &val, &EvalOptions::default()).unwrap();
        assert!((m.rmse_mm - v.rmse_mm).abs() < 1e-9);
        let r = m.rollout.unwrap();
        assert_eq!(r.horizon, 10);
        assert!(r.rollouts > 10 && r.final_mean_mm.is_finite());
    }
}

#[test]
fn training_is_deterministic_for_a_seed_and_thread_count_independent() {
    let ds = twin_data(300, 4);
    // Both losses, one hidden size below two parts of the split pass (H = 12: one part
    // whatever the pool) and one above (H = 64: two parts on two threads, one on one), whose
    // gradient also spans two of the parallel gradient passes' parts.
    for (loss, hidden) in [
        (LossKind::Mse, 12),
        (LossKind::Mse, 64),
        (LossKind::Rmse, 64),
    ] {
        let cfg = TrainConfig {
            epochs: 2,
            hidden,
            loss,
            ..tiny_config(Variant::Narx)
        };
        let a = train(&ds, &cfg, |_| true).unwrap();
        let b = train(
            &ds,
            &TrainConfig {
                threads: 1,
                ..cfg.clone()
            },
            |_| true,
        )
        .unwrap();
        let spans_two_parts = a.model.lstm.params.len() > train::PART;
        assert_eq!(
            spans_two_parts,
            hidden == 64,
            "the gradient should span two parts at H = 64"
        );
        for (x, y) in a.model.lstm.params.iter().zip(&b.model.lstm.params) {
            assert!(
                (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                "{loss:?} H {hidden}: {x} vs {y}"
            );
        }
        let again = train(&ds, &cfg, |_| true).unwrap();
        assert_eq!(
            a.model.lstm.params, again.model.lstm.params,
            "{loss:?} H {hidden}"
        );
        let c = train(&ds, &TrainConfig { seed: 9, ..cfg }, |_| true).unwrap();
        assert_ne!(a.model.lstm.params, c.model.lstm.params);
    }
}

#[test]
fn set_predictions_are_single_window_predictions_whatever_the_pool() {
    // More than one batch of 256 windows, so the batches spread over the pool.
    let ds = twin_data(700, 8);
    let (variant, target) = (Variant::Narx, Target::Delta);
    let norm = Normalisation::fit(&ds, variant, target).unwrap();
    let set = WindowSet::<f32>::build("set", &ds, variant, target, &norm).unwrap();
    assert!(set.len() > 2 * 256);
    let shape = lstm::LstmShape {
        input: variant.input_size(),
        hidden: 16,
        output: 3,
        steps: WINDOW,
    };
    let model = lstm::Lstm::<f32>::init(
        shape,
        &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3),
    );
    let pool = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
    };
    let one = pool(1).install(|| metrics::predict_set(&model, &norm, target, &set));
    let two = pool(2).install(|| metrics::predict_set(&model, &norm, target, &set));
    assert_eq!(one, two, "the predictions depend on the number of threads");
    let per = WINDOW * shape.input;
    let mut ws = lstm::Workspace::new(&shape, 1, false);
    let mut out = [0.0f32; 3];
    assert_eq!(one.len(), set.len());
    for (w, p) in one.iter().enumerate() {
        model.forward(&set.inputs[w * per..(w + 1) * per], 1, &mut ws, &mut out);
        let q = norm.output_to_position(target, &out, &set.current[w]);
        for a in 0..3 {
            assert!(
                (p[a] - q[a]).abs() <= 1e-6 * (1.0 + q[a].abs()),
                "window {w}: {p:?} vs {q:?}"
            );
        }
    }
}

#[test]
fn callback_can_stop_training_early() {
    let ds = twin_data(300, 5);
    let out = train(&ds, &tiny_config(Variant::Narx), |r| r.epoch < 2).unwrap();
    assert_eq!(out.epochs.len(), 2);
    assert!(out.stopped_early);
}

#[test]
fn divergent_learning_rate_stops_with_a_clear_error() {
    let ds = twin_data(300, 6);
    let cfg = TrainConfig {
        lr: 1e38,
        max_grad_norm: 0.0,
        ..tiny_config(Variant::Narx)
    };
    let err = train(&ds, &cfg, |_| true).unwrap_err();
    assert!(matches!(err, SurrogateError::NonFiniteLoss { .. }), "{err}");
    assert!(err.to_string().contains("non-finite"), "{err}");
}

#[test]
fn gradient_clipping_checks_finiteness_and_survives_an_overflowing_norm() {
    use crate::train::clip_scale;
    let sq = |g: &[f32]| pcm_num::sum_sq(g) as f64;
    // Below the limit: s = 1; above: s takes the norm to the limit.
    let g = [0.3f32, -0.4];
    assert_eq!(clip_scale(sq(&g), &g, 1.0), Some(1.0));
    let g = [3.0f32, -4.0];
    let s = clip_scale(sq(&g), &g, 1.0).unwrap();
    assert!((s - 0.2).abs() < 1e-7, "{s}");
    // Finite entries whose f32 Σg² overflows (40 000 · 10⁴⁰): the norm 2·10²² is taken in f64,
    // so the gradient is scaled to the limit, not to zero, and is not an error.
    let g = vec![1e20f32; 40_000];
    assert!(!sq(&g).is_finite());
    let s = clip_scale(sq(&g), &g, 1.0).unwrap() as f64;
    let norm: f64 = g
        .iter()
        .map(|&v| s * v as f64 * s * v as f64)
        .sum::<f64>()
        .sqrt();
    assert!((norm - 1.0).abs() < 1e-5, "norm after clipping {norm}");
    assert_eq!(
        clip_scale(sq(&g), &g, 0.0),
        Some(1.0),
        "no clipping: overflow alone is no error"
    );
    // A NaN or an infinity anywhere (here in the last of several parts) is, with or without
    // clipping.
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        for max_norm in [0.0, 1.0] {
            let mut g = vec![0.1f32; 40_000];
            g[39_999] = bad;
            assert_eq!(
                clip_scale(sq(&g), &g, max_norm),
                None,
                "{bad} with max_norm {max_norm}"
            );
        }
    }
}

#[test]
fn too_few_rows_and_non_finite_data_are_errors() {
    let ds = twin_data(300, 7);
    let short = ds.slice(0..MIN_ROWS - 1);
    let m = SurrogateModel::untrained(Variant::Narx, 4, 0);
    let e = evaluate(&m, &short, &EvalOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            SurrogateError::TooFewRows {
                rows: 4,
                needed: 5,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("4 rows, at least 5"), "{e}");
    // A validation block shorter than one window.
    let cfg = TrainConfig {
        train_fraction: 0.99,
        ..tiny_config(Variant::Narx)
    };
    let e = train(&ds, &cfg, |_| true).unwrap_err();
    assert!(e.to_string().contains("validation block"), "{e}");
    let mut bad = ds.slice(0..50);
    bad.x[20][1] = f64::NAN;
    let e = evaluate(&m, &bad, &EvalOptions::default()).unwrap_err();
    assert!(
        matches!(e, SurrogateError::NonFiniteData { row: 20, .. }),
        "{e}"
    );
}

#[test]
fn config_validation_and_toml() {
    let bad = |f: fn(&mut TrainConfig), field: &str| {
        let mut c = TrainConfig::default();
        f(&mut c);
        let e = c.validate().unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
    };
    bad(|c| c.lr = f64::NAN, "lr");
    bad(|c| c.epochs = 0, "epochs");
    bad(|c| c.batch_size = 0, "batch_size");
    bad(|c| c.train_fraction = 1.0, "train_fraction");
    bad(
        |c| {
            c.variant = Variant::Pressures;
            c.target = Some(Target::Delta);
        },
        "target",
    );
    let c: TrainConfig = toml::from_str("epochs = 3\nvariant = \"pressures\"").unwrap();
    assert_eq!(
        (c.epochs, c.variant, c.hidden),
        (3, Variant::Pressures, 200)
    );
    assert!(toml::from_str::<TrainConfig>("epoch = 3").is_err());
    let p = TrainConfig::preset(Preset::Paper);
    assert_eq!(
        (p.lr, p.lr_decay, p.lr_decay_every, p.batch_size, p.epochs),
        (0.1, 0.5, 5, 32, 30)
    );
    assert_eq!(p.loss, LossKind::Rmse);
    assert_eq!("narx".parse::<Variant>(), Ok(Variant::Narx));
    assert!("lstm".parse::<Variant>().is_err());
    assert_eq!("paper".parse::<Preset>(), Ok(Preset::Paper));
}

fn saved_model(dir: &Path) -> SurrogateModel {
    let mut m = SurrogateModel::untrained(Variant::Narx, 6, 11);
    m.meta.normalisation.input_std[2] = 3.0;
    io::save(&m, dir).unwrap();
    m
}

#[test]
fn a_model_saves_to_the_same_bytes_every_time() {
    // The weights file's header lists its metadata in sorted order, whatever order the
    // HashMap handed to safetensors had (a fresh random order per map: eight saves of two keys
    // agree by chance once in 128).
    let m = SurrogateModel::untrained(Variant::Narx, 6, 11);
    let files: Vec<Vec<u8>> = (0..8)
        .map(|_| {
            let dir = tempfile::tempdir().unwrap();
            io::save(&m, dir.path()).unwrap();
            assert!(io::load(dir.path()).is_ok());
            std::fs::read(dir.path().join(io::WEIGHTS_FILE)).unwrap()
        })
        .collect();
    assert!(files.iter().all(|f| f == &files[0]));
    let n = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
    assert_eq!(n % 8, 0);
    let header = std::str::from_utf8(&files[0][8..8 + n]).unwrap();
    assert!(
        header.starts_with(r#"{"__metadata__":{"format":"pt","pcm_format":"#),
        "{header}"
    );
}

#[test]
fn save_load_round_trip_reproduces_predictions() {
    let dir = tempfile::tempdir().unwrap();
    let m = saved_model(dir.path());
    let back = io::load(dir.path()).unwrap();
    assert_eq!(back.meta, m.meta);
    for (a, b) in back.lstm.params.iter().zip(&m.lstm.params) {
        assert!((a - b).abs() <= 1e-7 * (1.0 + b.abs()), "{a} vs {b}");
    }
    let mut s1 = Surrogate::new(m);
    let mut s2 = Surrogate::load(dir.path()).unwrap();
    for k in 0..5 {
        let u = [k as f64 * 40.0; 6];
        let (a, b) = (s1.step(&u).unwrap(), s2.step(&u).unwrap());
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-4, "{a:?} vs {b:?}");
        }
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join(JSON_FILE)).unwrap())
            .unwrap();
    assert_eq!(
        json["architecture"]["tensors"]["weight_hh_l0"],
        serde_json::json!([24, 6])
    );
    assert_eq!(json["architecture"]["gate_order"], "ifgo");
    assert_eq!(json["units"]["position"], "mm");
    assert_eq!(json["variant"], "narx");
}

/// Build a safetensors file from (name, shape, values) entries.
fn write_tensors(path: &Path, entries: &[(&str, Vec<usize>, Vec<f32>)]) {
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = Vec::new();
    drop(views);
    let bytes: Vec<Vec<u8>> = entries
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = entries
        .iter()
        .zip(&bytes)
        .map(|((n, s, _), b)| {
            (
                n.to_string(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)
                    .unwrap(),
            )
        })
        .collect();
    let data = safetensors::serialize(views, None).unwrap();
    std::fs::write(path, data).unwrap();
}

fn torch_entries(input: usize, hidden: usize) -> Vec<(&'static str, Vec<usize>, Vec<f32>)> {
    let g = 4 * hidden;
    vec![
        ("weight_ih_l0", vec![g, input], vec![0.01; g * input]),
        ("weight_hh_l0", vec![g, hidden], vec![0.02; g * hidden]),
        ("bias_ih_l0", vec![g], vec![0.1; g]),
        ("bias_hh_l0", vec![g], vec![0.2; g]),
        ("fc.weight", vec![3, hidden], vec![0.5; 3 * hidden]),
        ("fc.bias", vec![3], vec![1.0, 2.0, 3.0]),
    ]
}

#[test]
fn bad_weight_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    saved_model(d);
    let wpath = d.join(WEIGHTS_FILE);
    let good = std::fs::read(&wpath).unwrap();

    // Truncated.
    std::fs::write(&wpath, &good[..good.len() / 2]).unwrap();
    let e = io::load(d).unwrap_err();
    assert!(matches!(e, SurrogateError::SafeTensors { .. }), "{e}");
    assert!(e.to_string().contains("truncated"), "{e}");
    std::fs::write(&wpath, &good[..3]).unwrap();
    assert!(matches!(
        io::load(d).unwrap_err(),
        SurrogateError::SafeTensors { .. }
    ));

    // Wrong shapes: weights of a 5-unit LSTM under metadata of 6 units.
    write_tensors(&wpath, &torch_entries(9, 5));
    let e = io::load(d).unwrap_err();
    assert!(
        matches!(&e, SurrogateError::Shape { tensor, expected, .. } if tensor == "weight_ih_l0" && expected == &vec![24, 9]),
        "{e}"
    );
    assert!(e.to_string().contains("expected [24, 9]"), "{e}");

    // Another architecture: a second layer.
    let mut two = torch_entries(9, 6);
    two.push(("weight_ih_l1", vec![24, 6], vec![0.0; 144]));
    write_tensors(&wpath, &two);
    let e = io::load(d).unwrap_err();
    assert!(
        e.to_string().contains("unexpected tensor `weight_ih_l1`"),
        "{e}"
    );

    // A missing tensor.
    let mut miss = torch_entries(9, 6);
    miss.retain(|(n, _, _)| *n != "fc.bias");
    write_tensors(&wpath, &miss);
    let e = io::load(d).unwrap_err();
    assert!(
        matches!(&e, SurrogateError::MissingTensor { tensor, .. } if tensor == "fc.bias"),
        "{e}"
    );

    // NaN in a tensor.
    let mut nan = torch_entries(9, 6);
    nan[1].2[5] = f32::NAN;
    write_tensors(&wpath, &nan);
    let e = io::load(d).unwrap_err();
    assert!(
        e.to_string().contains("weight_hh_l0") && e.to_string().contains("NaN"),
        "{e}"
    );

    // PyTorch-style separate biases load and are summed.
    write_tensors(&wpath, &torch_entries(9, 6));
    let m = io::load(d).unwrap();
    let s = m.lstm.shape;
    assert!((m.lstm.params[s.off_b()] - 0.3).abs() < 1e-6);
    assert_eq!(&m.lstm.params[s.off_c()..], &[1.0, 2.0, 3.0]);

    // Metadata: another architecture, missing file, broken JSON.
    let jpath = d.join(JSON_FILE);
    let text = std::fs::read_to_string(&jpath).unwrap();
    let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
    j["architecture"]["num_layers"] = 2.into();
    j["architecture"]["kind"] = "gru".into();
    std::fs::write(&jpath, serde_json::to_string(&j).unwrap()).unwrap();
    let e = io::load(d).unwrap_err();
    assert!(
        e.to_string().contains("2 layers") && e.to_string().contains("gru"),
        "{e}"
    );
    std::fs::write(&jpath, &text[..text.len() / 2]).unwrap();
    assert!(matches!(
        io::load(d).unwrap_err(),
        SurrogateError::Json { .. }
    ));
    std::fs::remove_file(&jpath).unwrap();
    let e = io::load(d).unwrap_err();
    assert!(e.to_string().contains(JSON_FILE), "{e}");
}

#[test]
fn single_and_batched_dynamics_agree() {
    let m = SurrogateModel::untrained(Variant::Narx, 8, 3);
    let mut single = Surrogate::new(m.clone());
    let mut batch = single.batch(3);
    assert_eq!(batch.len(), 3);
    let rest = single.reset(&[0.0; 6], 1).unwrap();
    assert_eq!(rest, [0.0, 0.0, 830.0]);
    for arm in 0..3 {
        assert_eq!(batch.reset_arm(arm, &[0.0; 6], 1).unwrap(), rest);
    }
    // A settled reset at other pressures is the same for both, and deterministic.
    let p = [100.0, 0.0, 50.0, 300.0, 0.0, 0.0];
    let a = single.reset(&p, 1).unwrap();
    assert_eq!(batch.reset_arm(1, &p, 2).unwrap(), a);
    assert_eq!(single.reset(&p, 5).unwrap(), a);
    single.reset(&[0.0; 6], 0).unwrap();
    batch.reset_arm(1, &[0.0; 6], 0).unwrap();
    let mut pos = [[0.0; 3]; 3];
    for k in 0..6 {
        let cmds = [
            [k as f64 * 30.0; 6],
            [600.0 - k as f64 * 50.0; 6],
            [k as f64 * 30.0; 6],
        ];
        batch.step_all(&cmds, &mut pos).unwrap();
        let s = single.step(&cmds[0]).unwrap();
        for i in 0..3 {
            assert!(
                (s[i] - pos[0][i]).abs() < 1e-4,
                "step {k}: {s:?} vs {:?}",
                pos[0]
            );
            assert_eq!(pos[0][i], pos[2][i]);
        }
        assert_eq!(batch.position(0).unwrap(), pos[0]);
    }
    // Commands are clamped to [0, p_max].
    let mut a = single.clone();
    let mut b = single.clone();
    assert_eq!(a.step(&[1e6; 6]).unwrap(), b.step(&[600.0; 6]).unwrap());
    assert_eq!(a.step(&[-5.0; 6]).unwrap(), b.step(&[0.0; 6]).unwrap());
}

#[test]
fn bad_dynamics_calls_are_errors_and_leave_the_state() {
    let m = SurrogateModel::untrained(Variant::Pressures, 4, 3);
    let mut s = Surrogate::new(m);
    let before = s.clone();
    let e = s.step(&[1.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(matches!(e, pcm_core::DynamicsError::NonFinite { .. }));
    assert_eq!(s.position(), before.position());
    assert!(s.reset(&[f64::INFINITY; 6], 0).is_err());
    let mut b = s.batch(2);
    let mut pos = [[0.0; 3]; 2];
    assert!(matches!(
        b.step_all(&[[0.0; 6]], &mut pos).unwrap_err(),
        pcm_core::DynamicsError::BatchSize {
            expected: 2,
            got: 1
        }
    ));
    assert!(matches!(
        b.reset_arm(2, &[0.0; 6], 0).unwrap_err(),
        pcm_core::DynamicsError::ArmIndex { index: 2, len: 2 }
    ));
    let p0 = b.position(1).unwrap();
    assert!(b.step_all(&[[0.0; 6], [f64::NAN; 6]], &mut pos).is_err());
    assert_eq!(b.position(1).unwrap(), p0);
    assert_eq!(b.dt(), 0.1);
    assert_eq!(b.p_max(), 600.0);
}

#[test]
fn large_batches_split_across_threads_agree_with_single_arms() {
    let m = SurrogateModel::untrained(Variant::Narx, 8, 4);
    let single = Surrogate::new(m);
    let n = 70;
    let mut batch = single.batch(n);
    let mut arms: Vec<Surrogate> = (0..n).map(|_| single.clone()).collect();
    let mut pos = vec![[0.0; 3]; n];
    for k in 0..3 {
        let cmds: Vec<[f64; 6]> = (0..n)
            .map(|i| [((i * 7 + k * 13) % 600) as f64; 6])
            .collect();
        batch.step_all(&cmds, &mut pos).unwrap();
        for (i, arm) in arms.iter_mut().enumerate() {
            let s = arm.step(&cmds[i]).unwrap();
            for a in 0..3 {
                assert!(
                    (s[a] - pos[i][a]).abs() < 1e-4,
                    "arm {i} step {k}: {s:?} vs {:?}",
                    pos[i]
                );
            }
        }
    }
}
