//! The batched twin equals B scalar twins stepped alone, bit for bit: random commands with the
//! extremes 0 and p_max and values outside [0, p_max], resets at random pressures, NaN and ±∞
//! rejected as the scalar twin rejects them, batch sizes around the lane width; on every
//! instruction-set path of the batch (the AVX-512 and AVX2 builds of its step where the CPU has
//! them, and the baseline build).

use pcm_core::{BatchDynamics, Dynamics};
use pcm_num::{with_kernel_path, KernelPath};
use pcm_twin::{Twin, TwinBatch, TwinConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn pressure(rng: &mut ChaCha8Rng, p_max: f64) -> f64 {
    match rng.gen_range(0..6) {
        0 => 0.0,
        1 => p_max,
        2 => rng.gen_range(-100.0..0.0),
        3 => rng.gen_range(p_max..p_max + 100.0),
        _ => rng.gen_range(0.0..p_max),
    }
}

fn bits(p: &[f64; 3]) -> [u64; 3] {
    p.map(f64::to_bits)
}

/// [`compare_on_path`] on every kernel path (`Auto`: AVX-512 where the CPU has it; `Avx2`;
/// `Fallback`: the baseline build); the scalar twins never depend on the path.
fn compare(cfg: TwinConfig, n: usize, steps: usize, seed: u64) {
    for path in [KernelPath::Auto, KernelPath::Avx2, KernelPath::Fallback] {
        with_kernel_path(path, || compare_on_path(cfg.clone(), n, steps, seed));
    }
}

fn compare_on_path(cfg: TwinConfig, n: usize, steps: usize, seed: u64) {
    let path = pcm_num::kernel_path();
    let p_max = cfg.p_max_kpa;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut batch = TwinBatch::new(cfg.clone(), n).unwrap();
    let mut singles = vec![Twin::new(cfg).unwrap(); n];
    assert_eq!(batch.len(), n);
    // Half the arms start from a reset at random pressures, the rest as built.
    for (b, s) in singles.iter_mut().enumerate() {
        if b % 2 == 0 {
            let p: [f64; 6] = std::array::from_fn(|_| pressure(&mut rng, p_max));
            let want = s.reset(&p, 1000 + b as u64).unwrap();
            let got = batch.reset_arm(b, &p, 1000 + b as u64).unwrap();
            assert_eq!(bits(&got), bits(&want), "reset of arm {b}");
        }
    }
    let mut pos = vec![[0.0; 3]; n];
    for t in 0..steps {
        let mut cmds: Vec<[f64; 6]> = (0..n)
            .map(|_| std::array::from_fn(|_| pressure(&mut rng, p_max)))
            .collect();
        if t % 17 == 5 {
            // A non-finite command: the batch rejects it as the scalar twin does, steps nothing.
            let b = rng.gen_range(0..n);
            let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][t % 3];
            cmds[b][rng.gen_range(0..6)] = bad;
            let want = singles[b].clone().step(&cmds[b]).unwrap_err().to_string();
            let got = batch.step_all(&cmds, &mut pos).unwrap_err().to_string();
            assert_eq!(got, want);
            cmds[b] = [0.0; 6];
        }
        batch.step_all(&cmds, &mut pos).unwrap();
        for (b, s) in singles.iter_mut().enumerate() {
            let want = s.step(&cmds[b]).unwrap();
            assert_eq!(
                bits(&pos[b]),
                bits(&want),
                "{path}: n {n}, step {t}, arm {b}"
            );
            assert_eq!(
                batch.pressures(b).unwrap().map(f64::to_bits),
                s.pressures().map(f64::to_bits)
            );
            assert_eq!(bits(&batch.true_tip(b).unwrap()), bits(&s.true_tip()));
        }
        if t % 10 == 9 {
            let b = rng.gen_range(0..n);
            let p: [f64; 6] = std::array::from_fn(|_| pressure(&mut rng, p_max));
            let seed = rng.gen();
            let want = singles[b].reset(&p, seed).unwrap();
            let got = batch.reset_arm(b, &p, seed).unwrap();
            assert_eq!(bits(&got), bits(&want));
        }
    }
    assert!(batch.reset_arm(n, &[0.0; 6], 0).is_err());
    assert!(batch.reset_arm(0, &[f64::NAN; 6], 0).is_err());
    assert!(batch.step_all(&vec![[0.0; 6]; n + 1], &mut pos).is_err());
}

#[test]
fn batch_equals_scalar_twins_bit_for_bit() {
    for (i, n) in [1, 7, 8, 9, 64].into_iter().enumerate() {
        compare(TwinConfig::default(), n, 50, i as u64);
    }
}

#[test]
fn batch_equals_scalar_twins_on_other_plants() {
    let plants = [
        // No delay, instant fill, a play operator of zero width, no noise.
        TwinConfig {
            delay_s: 0.0,
            tau_fill_s: 0.0,
            hysteresis_kpa: 0.0,
            hysteresis_width_kpa: 0.0,
            noise_mm: 0.0,
            ..TwinConfig::default()
        },
        // Soft, strong and slow: large bends, another substep count.
        TwinConfig {
            bending_stiffness_nm2: 1.0,
            muscle_gain: 3.0,
            substep_s: 0.007,
            tau_exhaust_s: 0.5,
            p_max_kpa: 800.0,
            ..TwinConfig::default()
        },
    ];
    for (i, cfg) in plants.into_iter().enumerate() {
        for n in [9, 64] {
            compare(cfg.clone(), n, 50, 100 + i as u64);
        }
    }
}

#[test]
fn batch_of_a_stepped_twin_continues_it() {
    let mut twin = Twin::default();
    twin.reset(&[100.0, 0.0, 300.0, 0.0, 600.0, 50.0], 7)
        .unwrap();
    twin.step(&[600.0, 0.0, 0.0, 200.0, 0.0, 0.0]).unwrap();
    let mut batch = TwinBatch::from_twin(&twin, 3);
    let mut pos = [[0.0; 3]; 3];
    let cmd = [[50.0, 500.0, 0.0, 0.0, 0.0, 600.0]; 3];
    batch.step_all(&cmd, &mut pos).unwrap();
    let want = twin.step(&cmd[0]).unwrap();
    for p in pos {
        assert_eq!(bits(&p), bits(&want));
    }
}

#[test]
fn masked_resets_equal_scalar_twins_reset_alone() {
    // 70 arms = 9 groups: the groups reset in parallel; a random mask, random pressures (some
    // outside [0, p_max]), then a few steps so the reset generators and states are used.
    let cfg = TwinConfig::default();
    let p_max = cfg.p_max_kpa;
    let n = 70;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut batch = TwinBatch::new(cfg.clone(), n).unwrap();
    let mut singles = vec![Twin::new(cfg).unwrap(); n];
    let mut pos = vec![[0.0; 3]; n];
    let cmds: Vec<[f64; 6]> = (0..n).map(|b| [50.0 + b as f64; 6]).collect();
    for (b, s) in singles.iter_mut().enumerate() {
        pos[b] = s.step(&cmds[b]).unwrap();
    }
    let mut got = vec![[0.0; 3]; n];
    batch.step_all(&cmds, &mut got).unwrap();
    let mask: Vec<bool> = (0..n).map(|_| rng.gen_bool(0.6)).collect();
    let pressures: Vec<[f64; 6]> = (0..n)
        .map(|_| std::array::from_fn(|_| pressure(&mut rng, p_max)))
        .collect();
    let seeds: Vec<u64> = (0..n).map(|b| 77 * b as u64 + 3).collect();

    // A non-finite pressure of a masked arm is rejected before any arm is reset; an unmasked
    // arm's is ignored.
    let mut bad = pressures.clone();
    let first = mask.iter().position(|m| *m).unwrap();
    let last = mask.iter().rposition(|m| *m).unwrap();
    bad[last][2] = f64::NAN;
    let unmasked = mask.iter().position(|m| !*m).unwrap();
    bad[unmasked][0] = f64::INFINITY;
    let before = got.clone();
    assert!(batch.reset_masked(&mask, &bad, &seeds, &mut got).is_err());
    assert_eq!(got, before);
    assert_eq!(batch.pressures(first), Some(singles[first].pressures()));
    assert!(batch
        .reset_masked(&mask[1..], &pressures, &seeds, &mut got)
        .is_err());

    batch
        .reset_masked(&mask, &pressures, &seeds, &mut got)
        .unwrap();
    for b in 0..n {
        if mask[b] {
            pos[b] = singles[b].reset(&pressures[b], seeds[b]).unwrap();
        }
        assert_eq!(bits(&got[b]), bits(&pos[b]), "arm {b} after the resets");
    }
    for t in 0..3 {
        let cmds: Vec<[f64; 6]> = (0..n).map(|b| [10.0 * (b + t) as f64; 6]).collect();
        batch.step_all(&cmds, &mut got).unwrap();
        for b in 0..n {
            let want = singles[b].step(&cmds[b]).unwrap();
            assert_eq!(bits(&got[b]), bits(&want), "arm {b} step {t}");
            assert_eq!(batch.pressures(b), Some(singles[b].pressures()));
        }
    }
}
