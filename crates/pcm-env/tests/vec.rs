//! The vectorised environment equals B single environments step by step, in every autoreset mode.

mod fake;

use fake::FakeArm;
use pcm_core::{BatchDynamics, Dynamics};
use pcm_env::{
    Autoreset, EnvConfig, EnvError, ObsMode, ParBatch, ReachEnv, Task, VecEnv, VecStep,
    PAPER_TASK_1, PAPER_TASK_2, VEC_PAR_ARMS,
};
use pcm_twin::Twin;

fn tasks(n: usize) -> Vec<Task> {
    (0..n)
        .map(|i| Task::new([10.0 * i as f64 - 30.0, 5.0 * i as f64, 700.0 + i as f64]))
        .collect()
}

fn action(b: usize, t: usize) -> [f64; 6] {
    // Deterministic, varied, partly outside [−1, 1] so clipping is exercised.
    std::array::from_fn(|k| (((b * 7 + t * 3 + k * 5) % 11) as f64 - 5.0) / 3.5)
}

/// Run a VecEnv and B single envs side by side for `steps` steps and compare every output.
fn compare<D, B>(single: D, batch: B, mode: Autoreset, obs_mode: ObsMode, steps: usize)
where
    D: Dynamics + Clone,
    B: BatchDynamics,
{
    compare_par(single, batch, mode, obs_mode, steps, VEC_PAR_ARMS);
}

/// [`compare`] with the VecEnv's per-arm loops split into ranges of `par_arms` arms.
fn compare_par<D, B>(
    single: D,
    batch: B,
    mode: Autoreset,
    obs_mode: ObsMode,
    steps: usize,
    par_arms: usize,
) where
    D: Dynamics + Clone,
    B: BatchDynamics,
{
    let n = batch.len();
    let cfg = EnvConfig {
        obs_mode,
        ..EnvConfig::default()
    };
    let tasks = tasks(n);
    let mut venv = VecEnv::new(batch, cfg, &tasks).unwrap();
    venv.set_autoreset(mode);
    venv.set_par_arms(par_arms);
    let mut singles: Vec<ReachEnv<D>> = tasks
        .iter()
        .map(|t| ReachEnv::new(single.clone(), cfg, *t).unwrap())
        .collect();
    let d = venv.obs_dim();
    let mut obs = vec![0.0; n * d];
    venv.reset_all(Some(100), &mut obs).unwrap();
    let mut done = vec![false; n];
    for (b, e) in singles.iter_mut().enumerate() {
        let (o, _) = e.reset(Some(100 + b as u64), None).unwrap();
        assert_eq!(&obs[b * d..(b + 1) * d], &o[..]);
    }
    let mut out = venv.output();
    let mut resets = 0;
    for t in 0..steps {
        let actions: Vec<[f64; 6]> = (0..n).map(|b| action(b, t)).collect();
        venv.step(actions.as_flattened(), &mut out).unwrap();
        for (b, e) in singles.iter_mut().enumerate() {
            let row = &out.obs[b * d..(b + 1) * d];
            if mode == Autoreset::NextStep && done[b] {
                let (o, info) = e.reset(None, None).unwrap();
                assert!(out.autoreset[b]);
                assert_eq!(row, &o[..]);
                assert_eq!(out.rewards[b], 0.0);
                assert!(!out.truncated[b]);
                assert_eq!(out.info[b], info);
                done[b] = false;
                resets += 1;
                continue;
            }
            let s = e.step(&actions[b]).unwrap();
            assert_eq!(out.rewards[b], s.reward, "arm {b} step {t}");
            assert_eq!(out.truncated[b], s.truncated);
            assert!(!out.terminated[b]);
            if mode == Autoreset::SameStep && s.truncated {
                assert!(out.autoreset[b]);
                assert_eq!(&out.final_obs[b * d..(b + 1) * d], &s.obs[..]);
                assert_eq!(out.final_info[b], s.info);
                let (o, info) = e.reset(None, None).unwrap();
                assert_eq!(row, &o[..]);
                assert_eq!(out.info[b], info);
                resets += 1;
            } else {
                assert!(!out.autoreset[b]);
                assert_eq!(row, &s.obs[..], "arm {b} step {t}");
                assert_eq!(out.info[b], s.info);
                done[b] = s.truncated;
            }
        }
        if mode == Autoreset::Disabled && singles[0].is_done() {
            for (b, e) in singles.iter_mut().enumerate() {
                let (o, _) = e.reset(Some(7 * b as u64), None).unwrap();
                let (vo, _) = venv.reset_arm(b, Some(7 * b as u64), None).unwrap();
                assert_eq!(o, vo);
            }
            resets += n;
        }
    }
    assert!(resets >= n, "the run must cross an episode boundary");
    for (b, e) in singles.iter().enumerate() {
        assert_eq!(venv.positions()[b], e.position());
        assert_eq!(venv.commands()[b], e.command());
        assert_eq!(venv.episode_seeds()[b], e.episode_seed());
    }
}

#[test]
fn vec_env_equals_single_envs_on_a_fake_backend_in_every_mode() {
    for mode in [
        Autoreset::Disabled,
        Autoreset::NextStep,
        Autoreset::SameStep,
    ] {
        for obs_mode in [ObsMode::Pressures, ObsMode::Goal] {
            let arm = FakeArm::new(0.5);
            compare(arm.clone(), ParBatch::new(arm, 5), mode, obs_mode, 25);
        }
    }
}

#[test]
fn vec_env_equals_single_envs_on_the_twin_with_parallel_batches() {
    // 70 arms > one parallel chunk, so the rayon path runs.
    let twin = Twin::default();
    compare(
        twin.clone(),
        ParBatch::new(twin.clone(), 70),
        Autoreset::NextStep,
        ObsMode::PressuresPosition,
        12,
    );
    compare(
        twin.clone(),
        ParBatch::new(twin, 3),
        Autoreset::SameStep,
        ObsMode::Pressures,
        12,
    );
}

#[test]
fn lock_step_rollouts_fill_caller_buffers_and_stop_at_the_horizon() {
    let twin = Twin::default();
    let tasks = [PAPER_TASK_1, PAPER_TASK_2];
    let mut venv =
        VecEnv::new(ParBatch::new(twin.clone(), 2), EnvConfig::default(), &tasks).unwrap();
    let mut single = ReachEnv::new(twin, EnvConfig::default(), PAPER_TASK_2).unwrap();
    let mut obs = vec![0.0; 12];
    let mut rewards = vec![0.0; 2];
    venv.reset_all(Some(9), &mut obs).unwrap();
    single.reset(Some(10), None).unwrap();
    let actions = [
        [0.2, 0.0, 0.0, 0.4, 0.0, 0.1],
        [0.0, 0.3, 0.0, 0.0, 0.6, 0.0],
    ];
    for _ in 0..10 {
        venv.step_into(actions.as_flattened(), &mut obs, &mut rewards)
            .unwrap();
        let s = single.step(&actions[1]).unwrap();
        assert_eq!(rewards[1], s.reward);
        assert_eq!(&obs[6..], &s.obs[..]);
    }
    assert!(venv.is_done(0) && venv.is_done(1));
    let err = venv
        .step_into(actions.as_flattened(), &mut obs, &mut rewards)
        .unwrap_err();
    assert!(matches!(err, EnvError::EpisodeOver { arm: Some(0), .. }));
}

#[test]
fn bad_batches_are_errors_that_change_nothing() {
    let arm = FakeArm::new(0.0);
    let mut venv = VecEnv::new(
        ParBatch::new(arm.clone(), 3),
        EnvConfig::default(),
        &tasks(3),
    )
    .unwrap();
    let mut out = venv.output();
    assert!(matches!(
        venv.step(&[0.0; 18], &mut out),
        Err(EnvError::NotReset { arm: Some(0) })
    ));
    let mut obs = vec![0.0; 18];
    venv.reset_all(Some(0), &mut obs).unwrap();
    assert!(matches!(
        venv.step(&[0.0; 17], &mut out),
        Err(EnvError::Length {
            expected: 18,
            got: 17,
            ..
        })
    ));
    let mut a = [0.1; 18];
    a[14] = f64::NAN;
    let err = venv.step(&a, &mut out).unwrap_err();
    assert!(
        matches!(err, EnvError::NonFiniteAction { arm: Some(2), .. }),
        "{err}"
    );
    assert!(err.to_string().contains("arm 2"));
    assert_eq!(venv.commands(), &[[0.0; 6]; 3]);
    assert!((0..3).all(|b| venv.t(b) == 0));
    assert!(venv.reset_all(Some(0), &mut [0.0; 5]).is_err());
    assert!(matches!(
        venv.set_task(3, PAPER_TASK_1),
        Err(EnvError::ArmIndex { index: 3, len: 3 })
    ));
    assert!(venv.set_tasks(&tasks(2)).is_err());
    assert!(VecEnv::new(ParBatch::new(arm, 2), EnvConfig::default(), &tasks(3)).is_err());
    venv.step(&[0.1; 18], &mut out).unwrap();
    assert!((0..3).all(|b| venv.t(b) == 1));
}

#[test]
fn per_arm_tasks_drive_per_arm_rewards() {
    let arm = FakeArm::new(0.0);
    let mut venv = VecEnv::new(
        ParBatch::new(arm, 2),
        EnvConfig::default(),
        &[PAPER_TASK_1, PAPER_TASK_1],
    )
    .unwrap();
    venv.set_task(1, Task::new([0.0, 0.0, 830.0])).unwrap();
    let mut obs = vec![0.0; 12];
    let mut r = vec![0.0; 2];
    venv.reset_all(Some(0), &mut obs).unwrap();
    venv.step_into(&[0.0; 12], &mut obs, &mut r).unwrap();
    // Arm 1 sits exactly on its target (noise off, no pressure): reward 0.
    assert_eq!(r[1], 0.0);
    let e = [0.0 - 0.0, 0.0 - 80.0, 830.0 - 740.0];
    assert!((r[0] + (e[1] * e[1] + e[2] * e[2]) / 10_000.0).abs() < 1e-12);
    assert_eq!(venv.task(1).unwrap().target, [0.0, 0.0, 830.0]);
}

#[test]
fn vec_env_equals_single_envs_on_the_surrogate_batch() {
    use pcm_surrogate::{Surrogate, SurrogateModel, Variant};
    for variant in [Variant::Pressures, Variant::Narx] {
        let arm = Surrogate::new(SurrogateModel::untrained(variant, 8, 3));
        compare(
            arm.clone(),
            arm.batch(4),
            Autoreset::NextStep,
            ObsMode::PressuresPosition,
            12,
        );
    }
}

#[test]
fn vec_env_equals_single_envs_on_the_batched_twin() {
    // The backend that `DynamicsSource::batch` gives for the twin: 70 arms = 9 SIMD groups, so
    // the parallel path runs, and a partly filled last group.
    let twin = Twin::default();
    for (n, mode) in [(70, Autoreset::NextStep), (3, Autoreset::SameStep)] {
        compare(
            twin.clone(),
            pcm_twin::TwinBatch::new(twin.config().clone(), n).unwrap(),
            mode,
            ObsMode::PressuresPosition,
            12,
        );
    }
}

#[test]
fn parallel_per_arm_loops_equal_single_envs() {
    // Ranges of 5 and 8 arms (across and along the twin's SIMD groups), every mode; the
    // fake backend resets through the provided serial `reset_masked`, the batched twin through
    // its own, parallel one.
    for mode in [
        Autoreset::Disabled,
        Autoreset::NextStep,
        Autoreset::SameStep,
    ] {
        let arm = FakeArm::new(0.5);
        compare_par(
            arm.clone(),
            ParBatch::new(arm, 23),
            mode,
            ObsMode::Goal,
            25,
            5,
        );
        let twin = Twin::default();
        for par_arms in [5, 8] {
            compare_par(
                twin.clone(),
                pcm_twin::TwinBatch::new(twin.config().clone(), 43).unwrap(),
                mode,
                ObsMode::PressuresPosition,
                23,
                par_arms,
            );
        }
    }
}

/// Every output of a step, as bits (so −0.0 ≠ 0.0 and the comparison is exact).
fn step_bits(out: &VecStep) -> Vec<u64> {
    let mut v: Vec<u64> = out.obs.iter().map(|x| x.to_bits()).collect();
    v.extend(out.rewards.iter().map(|x| x.to_bits()));
    v.extend(out.final_obs.iter().map(|x| x.to_bits()));
    for flags in [&out.terminated, &out.truncated, &out.autoreset] {
        v.extend(flags.iter().map(|f| *f as u64));
    }
    for info in out.info.iter().chain(&out.final_info) {
        v.push(info.t as u64);
        v.push(info.distance_mm.to_bits());
        for x in info
            .position
            .iter()
            .chain(&info.target)
            .chain(&info.error_mm)
            .chain(&info.command_kpa)
        {
            v.push(x.to_bits());
        }
    }
    v
}

/// Equal bit patterns; on a difference, report the first one and how many (not the whole
/// vectors).
fn assert_same(got: &[u64], want: &[u64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let diff: Vec<usize> = (0..got.len()).filter(|&i| got[i] != want[i]).collect();
    if let Some(&i) = diff.first() {
        panic!(
            "{what}: {} of {} values differ, the first at {i}: {:#x} vs {:#x}",
            diff.len(),
            got.len(),
            got[i],
            want[i]
        );
    }
}

#[test]
fn large_batches_step_the_same_bits_serial_and_parallel() {
    // B = 300 batched twins (38 groups, the last partly filled), per-arm targets, stepped with
    // the per-arm loops on one thread (`usize::MAX`), in ranges of the default size and in
    // ranges of 7 arms; every output compared bit for bit, in every autoreset mode, across
    // three episode boundaries, with one arm's task changed mid-episode and arms reset by hand
    // at staggered times, so ranges hold ending and running episodes side by side.
    let n = 300;
    let twin = Twin::default();
    let cfg = EnvConfig {
        obs_mode: ObsMode::PressuresPosition,
        ..EnvConfig::default()
    };
    for mode in [
        Autoreset::Disabled,
        Autoreset::NextStep,
        Autoreset::SameStep,
    ] {
        let mut envs: Vec<VecEnv<pcm_twin::TwinBatch>> = [usize::MAX, VEC_PAR_ARMS, 7]
            .into_iter()
            .map(|par_arms| {
                let batch = pcm_twin::TwinBatch::new(twin.config().clone(), n).unwrap();
                let mut env = VecEnv::new(batch, cfg, &tasks(n)).unwrap();
                env.set_autoreset(mode);
                env.set_par_arms(par_arms);
                env
            })
            .collect();
        assert!(n > envs[1].par_arms(), "the default must split B = {n}");
        let mut outs: Vec<VecStep> = envs.iter().map(|e| e.output()).collect();
        let d = envs[0].obs_dim();
        let mut obs = vec![0.0f64; n * d];
        let mut rewards = vec![0.0f64; n];
        let mut first = Vec::new();
        for (k, env) in envs.iter_mut().enumerate() {
            env.reset_all(Some(11), &mut obs).unwrap();
            let mut rollout_obs = Vec::new();
            if mode == Autoreset::Disabled {
                // The lean rollout form too, for two steps from the same state.
                let actions: Vec<[f64; 6]> = (0..n).map(|b| action(b, 99)).collect();
                let mut probe = env.clone();
                probe
                    .step_into(actions.as_flattened(), &mut obs, &mut rewards)
                    .unwrap();
                rollout_obs.extend(obs.iter().chain(&rewards).map(|x| x.to_bits()));
            }
            if k == 0 {
                first = rollout_obs;
            } else {
                assert_same(&rollout_obs, &first, &format!("step_into, ranges #{k}"));
            }
        }
        let mut resets = 0;
        for t in 0..40 {
            let actions: Vec<[f64; 6]> = (0..n).map(|b| action(b, t)).collect();
            let mut bits = Vec::new();
            for (k, (env, out)) in envs.iter_mut().zip(&mut outs).enumerate() {
                if t == 4 {
                    env.set_task(17, PAPER_TASK_2).unwrap();
                }
                // Stagger the episodes: every third arm restarts at step 3 (at pressures of its
                // own), every fifth at step 6.
                if t == 3 {
                    for b in (0..n).filter(|b| b % 3 == 0) {
                        let p = [40.0 * (b % 7) as f64; 6];
                        env.reset_arm(b, Some(500 + b as u64), Some(&p)).unwrap();
                    }
                }
                if t == 6 {
                    for b in (0..n).filter(|b| b % 5 == 0) {
                        env.reset_arm(b, None, None).unwrap();
                    }
                }
                if mode == Autoreset::Disabled {
                    for b in 0..n {
                        if env.is_done(b) {
                            env.reset_arm(b, None, None).unwrap();
                            resets += usize::from(k == 0);
                        }
                    }
                }
                env.step(actions.as_flattened(), out).unwrap();
                let got = step_bits(out);
                if k == 0 {
                    resets += out.autoreset.iter().filter(|a| **a).count();
                    bits = got;
                } else {
                    assert_same(&got, &bits, &format!("{mode:?} step {t}, ranges #{k}"));
                }
            }
        }
        assert!(resets >= 3 * n, "{mode:?}: only {resets} resets");
        for env in &envs[1..] {
            assert_eq!(env.positions(), envs[0].positions());
            assert_eq!(env.commands(), envs[0].commands());
            assert_eq!(env.episode_seeds(), envs[0].episode_seeds());
            assert_eq!(env.targets(), envs[0].targets());
        }
    }
}
