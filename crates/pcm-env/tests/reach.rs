//! The single environment: reward, spaces, clipping, horizon, seeding, errors (SPEC §6).

mod fake;

use fake::FakeArm;
use pcm_core::Dynamics;
use pcm_env::{
    normalize_position, reward, EnvConfig, EnvError, ObsMode, ReachEnv, RewardKind, Task,
    PAPER_TASK_1,
};
use pcm_twin::{Twin, TwinConfig};

fn env(noise: f64, mode: ObsMode) -> ReachEnv<FakeArm> {
    let cfg = EnvConfig {
        obs_mode: mode,
        ..EnvConfig::default()
    };
    ReachEnv::new(FakeArm::new(noise), cfg, PAPER_TASK_1).unwrap()
}

#[test]
fn reward_is_minus_squared_distance_over_100_mm_squared() {
    assert_eq!(
        reward(&[3.0, 4.0, 0.0], &[0.0, 0.0, 0.0], 100.0),
        -25.0 / 10_000.0
    );
    assert_eq!(reward(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0], 100.0), 0.0);
    assert_eq!(reward(&[0.0, 0.0, 930.0], &[0.0, 0.0, 830.0], 100.0), -1.0);
    // The z term counts (the paper's eq. 18 repeated y).
    assert_eq!(reward(&[0.0, 0.0, 10.0], &[0.0, 0.0, 0.0], 100.0), -0.01);

    // Inside an episode: the reward of each step is that of the measured position it reports.
    let mut e = env(0.5, ObsMode::Pressures);
    e.reset(Some(1), None).unwrap();
    let s = e.step(&[0.5, 0.0, 0.2, 0.0, 0.9, 0.1]).unwrap();
    let d = s.info.distance_mm;
    assert!((s.reward + d * d / 10_000.0).abs() < 1e-12);
    let err = s.info.error_mm;
    for ((e, x), t) in err.iter().zip(s.info.position).zip(PAPER_TASK_1.target) {
        assert_eq!(*e, x - t);
    }
    assert_eq!(s.info.target, PAPER_TASK_1.target);
    assert!(!s.terminated);
}

#[test]
fn distance_reward_option_is_minus_distance_over_scale() {
    assert_eq!(
        RewardKind::Distance.eval(&[3.0, 4.0, 0.0], &[0.0, 0.0, 0.0], 100.0),
        -5.0 / 100.0
    );
    assert_eq!(
        RewardKind::Squared.eval(&[3.0, 4.0, 0.0], &[0.0, 0.0, 0.0], 100.0),
        reward(&[3.0, 4.0, 0.0], &[0.0, 0.0, 0.0], 100.0)
    );
    let cfg = EnvConfig {
        reward: RewardKind::Distance,
        ..EnvConfig::default()
    };
    let mut e = ReachEnv::new(FakeArm::new(0.5), cfg, PAPER_TASK_1).unwrap();
    e.reset(Some(1), None).unwrap();
    let s = e.step(&[0.5, 0.0, 0.2, 0.0, 0.9, 0.1]).unwrap();
    assert!((s.reward + s.info.distance_mm / 100.0).abs() < 1e-12);
    // Config spelling; the paper's squared reward stays the default.
    let c: EnvConfig = serde_json::from_str(r#"{"reward": "distance"}"#).unwrap();
    assert_eq!(c.reward, RewardKind::Distance);
    assert_eq!(EnvConfig::default().reward, RewardKind::Squared);
    assert!(serde_json::from_str::<EnvConfig>(r#"{"reward": "cubic"}"#).is_err());
}

#[test]
fn observation_dimensions_and_normalisation_per_mode() {
    for (mode, dim) in [
        (ObsMode::Pressures, 6),
        (ObsMode::PressuresPosition, 9),
        (ObsMode::Goal, 12),
    ] {
        let mut e = env(0.0, mode);
        assert_eq!(e.obs_dim(), dim);
        let (obs, _) = e
            .reset(Some(0), Some(&[600.0, 300.0, 0.0, 60.0, 0.0, 0.0]))
            .unwrap();
        assert_eq!(obs.len(), dim);
        assert_eq!(&obs[..6], &[1.0, 0.5, 0.0, 0.1, 0.0, 0.0]);
        if dim >= 9 {
            let p = normalize_position(&e.position());
            assert_eq!(&obs[6..9], &p);
        }
        if dim == 12 {
            // (0, 80, 740): ((0 − 0)/200, (80 − 0)/200, (740 − 730)/200)
            assert_eq!(&obs[9..12], &[0.0, 0.4, 0.05]);
        }
        for (i, v) in obs.iter().enumerate() {
            let (lo, hi) = mode.bounds(i);
            assert!((lo..=hi).contains(v), "{mode:?}[{i}] = {v}");
        }
    }
    // Far positions are clipped to ±2.
    assert_eq!(
        normalize_position(&[1000.0, -1000.0, 730.0]),
        [2.0, -2.0, 0.0]
    );
}

#[test]
fn actions_are_clipped_scaled_and_pressures_clamped() {
    let mut e = env(0.0, ObsMode::Pressures);
    e.reset(Some(0), None).unwrap();
    // 0.37 → +37 kPa; 5 → clipped to 1 → +100; −3 → clipped to −1, clamped at 0.
    let s = e.step(&[0.37, 5.0, -3.0, 1.0, -0.25, 0.0]).unwrap();
    assert_eq!(s.info.command_kpa, [37.0, 100.0, 0.0, 100.0, 0.0, 0.0]);
    assert_eq!(
        e.dynamics().last_command,
        [37.0, 100.0, 0.0, 100.0, 0.0, 0.0]
    );
    assert_eq!(
        &s.obs[..],
        &[37.0 / 600.0, 100.0 / 600.0, 0.0, 100.0 / 600.0, 0.0, 0.0]
    );
    // Accumulate up to p_max and stay there.
    for _ in 0..8 {
        e.step(&[1.0, 1.0, 1.0, -1.0, 0.5, 0.0]).unwrap();
    }
    assert_eq!(e.command(), [600.0, 600.0, 600.0, 0.0, 400.0, 0.0]);
    assert!(e.observation().iter().all(|v| (0.0..=1.0).contains(v)));
    // Δu_max is configurable.
    let cfg = EnvConfig {
        delta_u_max_kpa: 25.0,
        ..EnvConfig::default()
    };
    let mut e = ReachEnv::new(FakeArm::new(0.0), cfg, PAPER_TASK_1).unwrap();
    e.reset(Some(0), Some(&[590.0, 10.0, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    let s = e.step(&[1.0, -1.0, 0.5, 0.0, 0.0, 0.0]).unwrap();
    assert_eq!(s.info.command_kpa, [600.0, 0.0, 12.5, 0.0, 0.0, 0.0]);
}

#[test]
fn episode_is_truncated_at_the_horizon_and_then_refuses_steps() {
    let mut e = env(0.5, ObsMode::Pressures);
    assert!(matches!(e.step(&[0.0; 6]), Err(EnvError::NotReset { .. })));
    let (_, info) = e.reset(Some(3), None).unwrap();
    assert_eq!(info.t, 0);
    for t in 1..=10 {
        let s = e.step(&[0.1; 6]).unwrap();
        assert_eq!(s.info.t, t);
        assert!(!s.terminated);
        assert_eq!(s.truncated, t == 10, "step {t}");
    }
    assert!(e.is_done());
    let err = e.step(&[0.1; 6]).unwrap_err();
    assert!(matches!(err, EnvError::EpisodeOver { horizon: 10, .. }));
    assert!(err.to_string().contains("reset"), "{err}");
    e.reset(None, None).unwrap();
    assert!(e.step(&[0.1; 6]).is_ok());
    // Another horizon.
    let cfg = EnvConfig {
        horizon: 3,
        ..EnvConfig::default()
    };
    let mut e = ReachEnv::new(FakeArm::new(0.0), cfg, PAPER_TASK_1).unwrap();
    e.reset(Some(0), None).unwrap();
    let flags: Vec<bool> = (0..3)
        .map(|_| e.step(&[0.0; 6]).unwrap().truncated)
        .collect();
    assert_eq!(flags, [false, false, true]);
}

fn episode<D: Dynamics>(e: &mut ReachEnv<D>, seed: Option<u64>) -> Vec<(Vec<f64>, f64, [f64; 3])> {
    e.reset(seed, None).unwrap();
    (0..10)
        .map(|t| {
            let a = [0.3, -0.2, 0.1 * t as f64, 0.5, 0.0, 0.7];
            let s = e.step(&a).unwrap();
            (s.obs.to_vec(), s.reward, s.info.position)
        })
        .collect()
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    let mut e = env(0.5, ObsMode::Goal);
    let a = episode(&mut e, Some(11));
    let b = episode(&mut e, Some(11));
    let c = episode(&mut e, Some(12));
    assert_eq!(a, b);
    assert_ne!(a, c);
    // Unseeded resets continue the stream deterministically.
    let a1 = episode(&mut e, Some(5));
    let a2 = episode(&mut e, None);
    let b1 = episode(&mut e, Some(5));
    let b2 = episode(&mut e, None);
    assert_eq!((a1, a2.clone()), (b1, b2));
    assert_ne!(a2, a);

    // On the twin, with its sensor noise.
    let cfg = EnvConfig {
        obs_mode: ObsMode::PressuresPosition,
        ..EnvConfig::default()
    };
    let mut t = ReachEnv::new(Twin::default(), cfg, PAPER_TASK_1).unwrap();
    let a = episode(&mut t, Some(99));
    let b = episode(&mut t, Some(99));
    let c = episode(&mut t, Some(100));
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn twin_episode_starts_at_rest_near_the_calibrated_tip() {
    let tw = Twin::new(TwinConfig {
        noise_mm: 0.0,
        ..TwinConfig::default()
    })
    .unwrap();
    let mut e = ReachEnv::new(tw, EnvConfig::default(), PAPER_TASK_1).unwrap();
    let (obs, info) = e.reset(Some(0), None).unwrap();
    assert!(obs.iter().all(|v| *v == 0.0));
    for (p, r) in info.position.iter().zip([0.0, 0.0, 830.0]) {
        assert!((p - r).abs() < 0.1, "{:?}", info.position);
    }
    // Pushing u11 (at 90°, +y side) and venting the rest bends the arm: the tip moves.
    let mut last = info.position;
    for _ in 0..10 {
        last = e
            .step(&[1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
            .unwrap()
            .info
            .position;
    }
    let moved = ((last[0]).powi(2) + (last[1]).powi(2)).sqrt();
    assert!(moved > 20.0, "{last:?}");
}

#[test]
fn non_finite_or_wrong_length_actions_are_errors_and_change_nothing() {
    let mut e = env(0.5, ObsMode::Pressures);
    e.reset(Some(1), None).unwrap();
    e.step(&[0.2; 6]).unwrap();
    let before = (e.command(), e.position(), e.t());
    for bad in [
        [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, f64::INFINITY],
        [0.0, f64::NEG_INFINITY, 0.0, 0.0, 0.0, 0.0],
    ] {
        let err = e.step(&bad).unwrap_err();
        assert!(matches!(err, EnvError::NonFiniteAction { arm: None, .. }));
        assert!(err.to_string().contains("non-finite action"), "{err}");
    }
    assert!(matches!(
        e.step(&[0.0; 5]),
        Err(EnvError::Length {
            expected: 6,
            got: 5,
            ..
        })
    ));
    assert_eq!((e.command(), e.position(), e.t()), before);
    assert!(e.step(&[0.2; 6]).is_ok());
}

#[test]
fn bad_initial_pressures_tasks_and_configs_are_rejected() {
    let mut e = env(0.0, ObsMode::Pressures);
    for bad in [
        [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 601.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0],
    ] {
        assert!(matches!(
            e.reset(Some(0), Some(&bad)),
            Err(EnvError::InitialPressures { .. })
        ));
    }
    assert!(e.set_task(Task::new([f64::NAN, 0.0, 700.0])).is_err());
    assert!(ReachEnv::new(
        FakeArm::new(0.0),
        EnvConfig::default(),
        Task::new([0.0, f64::INFINITY, 0.0])
    )
    .is_err());
    for cfg in [
        EnvConfig {
            horizon: 0,
            ..EnvConfig::default()
        },
        EnvConfig {
            delta_u_max_kpa: -1.0,
            ..EnvConfig::default()
        },
        EnvConfig {
            delta_u_max_kpa: f64::NAN,
            ..EnvConfig::default()
        },
        EnvConfig {
            reward_scale_mm: 0.0,
            ..EnvConfig::default()
        },
    ] {
        let err = ReachEnv::new(FakeArm::new(0.0), cfg, PAPER_TASK_1).unwrap_err();
        assert!(matches!(err, EnvError::Config { .. }), "{err}");
    }
}

#[test]
fn config_files_default_missing_fields_and_reject_unknown_ones() {
    let c: EnvConfig = serde_json::from_str(r#"{"horizon": 20, "obs_mode": "goal"}"#).unwrap();
    assert_eq!(c.horizon, 20);
    assert_eq!(c.obs_mode, ObsMode::Goal);
    assert_eq!(c.delta_u_max_kpa, 100.0);
    assert_eq!(c.reward_scale_mm, 100.0);
    assert!(serde_json::from_str::<EnvConfig>(r#"{"horizn": 20}"#).is_err());
    assert!(serde_json::from_str::<EnvConfig>(r#"{"obs_mode": "pixels"}"#).is_err());
    assert_eq!(
        ObsMode::from_name("pressures_position").unwrap(),
        ObsMode::PressuresPosition
    );
    let err = ObsMode::from_name("pixels").unwrap_err().to_string();
    assert!(err.contains("obs_mode") && err.contains("pixels"), "{err}");
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    /// Whatever finite actions come in, pressures stay in [0, p_max], observations in their
    /// bounds, and the reward matches the reported distance.
    #[test]
    fn any_finite_actions_keep_pressures_and_observations_in_range(
        actions in proptest::collection::vec(proptest::array::uniform6(-1e9f64..1e9), 10),
        seed in 0u64..1000,
    ) {
        let cfg = EnvConfig { obs_mode: ObsMode::Goal, ..EnvConfig::default() };
        let mut e = ReachEnv::new(Twin::default(), cfg, PAPER_TASK_1).unwrap();
        e.reset(Some(seed), None).unwrap();
        for a in &actions {
            let s = e.step(a).unwrap();
            proptest::prop_assert!(s.info.command_kpa.iter().all(|u| (0.0..=600.0).contains(u)));
            for (i, v) in s.obs.iter().enumerate() {
                let (lo, hi) = ObsMode::Goal.bounds(i);
                proptest::prop_assert!(v.is_finite() && (lo..=hi).contains(v));
            }
            let d = s.info.distance_mm;
            proptest::prop_assert!((s.reward + d * d / 1e4).abs() <= 1e-12 * (1.0 + d * d));
        }
    }
}
