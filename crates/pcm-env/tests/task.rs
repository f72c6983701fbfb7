//! Tasks and the task distribution: reachability, seeding, the paper's tasks.

use pcm_env::{EnvError, Task, TaskDistribution, HARDWARE_TASK, PAPER_TASK_1, PAPER_TASK_2};
use pcm_twin::ik::is_reachable;
use pcm_twin::TwinConfig;

#[test]
fn the_paper_tasks_are_named_and_reachable() {
    assert_eq!(PAPER_TASK_1.target, [0.0, 80.0, 740.0]);
    assert_eq!(PAPER_TASK_2.target, [22.0, -166.0, 736.0]);
    assert_eq!(HARDWARE_TASK.target, [40.0, 80.0, 740.0]);
    let dist = TaskDistribution::default();
    let twin = TwinConfig::default();
    for t in [PAPER_TASK_1, PAPER_TASK_2, HARDWARE_TASK] {
        assert!(dist.contains(&t.target));
        assert!(dist.is_reachable(&twin, &t.target), "{t:?}");
    }
}

#[test]
fn every_sampled_task_is_reachable_and_in_the_box() {
    let dist = TaskDistribution::default();
    let twin = TwinConfig::default();
    let tasks = dist.sample(&twin, 6, 2026).unwrap();
    assert_eq!(tasks.len(), 6);
    for t in &tasks {
        assert!(dist.contains(&t.target), "{t:?}");
        assert!(is_reachable(&twin, &t.target, 0.5), "{t:?}");
    }
    // Not all the same point.
    assert!(tasks.windows(2).all(|w| w[0] != w[1]));
}

#[test]
fn sampling_is_deterministic_per_seed_and_prefix_stable() {
    let dist = TaskDistribution::default();
    let ok = |p: &[f64; 3]| p[0] + p[1] > 0.0; // a cheap stand-in workspace: half the box
    let a = dist.sample_filtered(10, 5, ok).unwrap();
    let b = dist.sample_filtered(10, 5, ok).unwrap();
    let c = dist.sample_filtered(10, 6, ok).unwrap();
    let prefix = dist.sample_filtered(3, 5, ok).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    assert_eq!(&a[..3], &prefix[..]);
    assert!(a.iter().all(|t| ok(&t.target) && dist.contains(&t.target)));
    // The streaming form uses the caller's generator.
    use rand::SeedableRng;
    let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    assert_eq!(
        dist.sample_one(&mut r1, ok).unwrap(),
        dist.sample_one(&mut r2, ok).unwrap()
    );
}

#[test]
fn an_unreachable_box_is_an_error_not_a_hang() {
    let dist = TaskDistribution {
        max_draws_per_task: 20,
        ..TaskDistribution::default()
    };
    let err = dist.sample_filtered(2, 0, |_| false).unwrap_err();
    assert!(
        matches!(err, EnvError::NoReachableTask { attempts: 40 }),
        "{err}"
    );
    let bad = TaskDistribution {
        z_mm: [830.0, 630.0],
        ..TaskDistribution::default()
    };
    let err = bad.sample_filtered(1, 0, |_| true).unwrap_err();
    assert!(err.to_string().contains("z_mm"), "{err}");
    assert!(serde_json::from_str::<TaskDistribution>(r#"{"x": [0, 1]}"#).is_err());
    let d: TaskDistribution = serde_json::from_str(r#"{"z_mm": [650, 800]}"#).unwrap();
    assert_eq!(d.z_mm, [650.0, 800.0]);
    assert_eq!(d.x_mm, [-200.0, 200.0]);
    let t: Task = serde_json::from_str(r#"{"target": [1, 2, 3]}"#).unwrap();
    assert_eq!(t, Task::new([1.0, 2.0, 3.0]));
}

#[test]
fn unreachable_targets_are_refused_with_the_nearest_reachable_point() {
    let twin = TwinConfig::default();
    let tol = pcm_twin::ik::REACH_TOLERANCE_MM;
    for task in [PAPER_TASK_1, PAPER_TASK_2, HARDWARE_TASK] {
        task.check_reachable(&twin, tol).unwrap();
    }
    // Beside the workspace (far out in x), and above the rest pose (the tip is highest at rest).
    for target in [[400.0, 0.0, 700.0], [0.0, 0.0, 900.0]] {
        match Task::new(target).check_reachable(&twin, tol) {
            Err(EnvError::Unreachable {
                target: t,
                nearest,
                distance_mm,
                tolerance_mm,
            }) => {
                assert_eq!((t, tolerance_mm), (target, tol));
                let d = (0..3)
                    .map(|a| (nearest[a] - target[a]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(
                    (d - distance_mm).abs() < 1e-9 && d > 50.0,
                    "{d} vs {distance_mm}"
                );
                // The nearest point is itself reachable, and nothing reachable is much closer:
                // a few steps from it toward the target leave the workspace.
                Task::new(nearest).check_reachable(&twin, tol).unwrap();
                let toward = |f: f64| {
                    let mut p = nearest;
                    for a in 0..3 {
                        p[a] += f * (target[a] - nearest[a]);
                    }
                    p
                };
                assert!(Task::new(toward(0.2)).check_reachable(&twin, tol).is_err());
                let msg = EnvError::Unreachable {
                    target,
                    nearest,
                    distance_mm,
                    tolerance_mm,
                }
                .to_string();
                assert!(msg.contains("nearest reachable point") && msg.contains("mm away"));
            }
            other => panic!("{target:?}: expected Unreachable, got {other:?}"),
        }
    }
    assert!(matches!(
        Task::new([f64::NAN, 0.0, 700.0]).check_reachable(&twin, tol),
        Err(EnvError::NonFiniteTarget(_))
    ));
}
