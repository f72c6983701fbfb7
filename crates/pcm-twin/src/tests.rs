//! Calibration, stability, lag, hysteresis and determinism of the twin (SPEC §3).

use super::*;
use crate::ik::{solve_ik, IkOptions, REACH_TOLERANCE_MM};
use rand::Rng;

fn quiet() -> TwinConfig {
    TwinConfig {
        noise_mm: 0.0,
        ..TwinConfig::default()
    }
}

fn dist(a: &Position, b: &Position) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn tip_at_rest_is_at_0_0_830() {
    let mut twin = Twin::new(quiet()).unwrap();
    let tip = twin.reset(&[0.0; 6], 1).unwrap();
    assert!(dist(&tip, &[0.0, 0.0, 830.0]) < 0.1, "{tip:?}");
    assert!(dist(&quiet().static_tip(&[0.0; 6]), &[0.0, 0.0, 830.0]) < 0.1);
    // Zero commands keep it there.
    for _ in 0..20 {
        let tip = twin.step(&[0.0; 6]).unwrap();
        assert!(dist(&tip, &[0.0, 0.0, 830.0]) < 0.1);
    }
}

#[test]
fn z_span_is_at_least_150_mm() {
    let cfg = quiet();
    let low = cfg.static_tip(&[cfg.p_max_kpa; 6]);
    let high = cfg.static_tip(&[0.0; 6]);
    assert!(
        high[2] - low[2] >= 150.0,
        "z from {} to {}",
        low[2],
        high[2]
    );
    // The spec's ballpark for all muscles at p_max: z ≈ 653 mm.
    assert!((low[2] - 653.0).abs() < 15.0, "{low:?}");
}

#[test]
fn lateral_reach_is_at_least_180_mm_along_both_axes() {
    let cfg = quiet();
    let opts = IkOptions {
        restarts: 4,
        ..IkOptions::default()
    };
    for dir in [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]] {
        let reached = (0..16).any(|k| {
            let target = [180.0 * dir[0], 180.0 * dir[1], 640.0 + 10.0 * k as f64];
            solve_ik(&cfg, &target, &opts).error_mm <= REACH_TOLERANCE_MM
        });
        assert!(reached, "no z in 640..790 mm reaches 180 mm along {dir:?}");
    }
}

#[test]
fn random_commands_never_blow_up_or_leave_the_pressure_range() {
    let mut twin = Twin::default();
    twin.reset(&[0.0; 6], 7).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let p_max = twin.p_max();
    for n in 0..100_000 {
        let cmd: Pressures = match n % 4 {
            // 0 ↔ p_max steps on every muscle.
            0 => [if (n / 4) % 2 == 0 { p_max } else { 0.0 }; 6],
            // Extremes per muscle, including far outside the range (clamped).
            1 => std::array::from_fn(|_| [0.0, p_max, -1e9, 1e9][rng.gen_range(0..4)]),
            _ => std::array::from_fn(|_| rng.gen_range(0.0..=p_max)),
        };
        let tip = twin.step(&cmd).unwrap();
        assert!(tip.iter().all(|v| v.is_finite()), "step {n}: {tip:?}");
        assert!(
            twin.pressures().iter().all(|p| (0.0..=p_max).contains(p)),
            "step {n}"
        );
        assert!(twin.sections().iter().flatten().all(|v| v.is_finite()));
    }
}

#[test]
fn non_finite_commands_are_rejected_and_change_nothing() {
    let mut twin = Twin::default();
    twin.reset(&[100.0; 6], 1).unwrap();
    let before = twin.true_tip();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut cmd = [100.0; 6];
        cmd[3] = bad;
        assert!(matches!(
            twin.step(&cmd),
            Err(DynamicsError::NonFinite { .. })
        ));
        assert!(twin.reset(&cmd, 0).is_err());
    }
    assert_eq!(twin.true_tip(), before);
}

#[test]
fn pressure_step_settles_with_the_configured_delay_and_time_constants() {
    let cfg = TwinConfig {
        dt_s: 0.02,
        substep_s: 0.002,
        delay_s: 0.01,
        noise_mm: 0.0,
        ..TwinConfig::default()
    };
    let mut twin = Twin::new(cfg.clone()).unwrap();
    twin.reset(&[0.0; 6], 0).unwrap();
    let mut cmd = [0.0; 6];
    cmd[0] = 300.0;
    for k in 1..=50 {
        twin.step(&cmd).unwrap();
        let t = k as f64 * cfg.dt_s - cfg.delay_s;
        let expected = 300.0 * (1.0 - (-t / cfg.tau_fill_s).exp());
        assert!(
            (twin.pressures()[0] - expected).abs() < 1e-9,
            "fill at step {k}"
        );
        assert_eq!(twin.pressures()[1], 0.0);
    }
    // During the delay the valve still fills towards 300 kPa, then it exhausts.
    let p1 = 300.0 + (twin.pressures()[0] - 300.0) * (-cfg.delay_s / cfg.tau_fill_s).exp();
    for k in 1..=50 {
        twin.step(&[0.0; 6]).unwrap();
        let t = k as f64 * cfg.dt_s - cfg.delay_s;
        let expected = p1 * (-t / cfg.tau_exhaust_s).exp();
        assert!(
            (twin.pressures()[0] - expected).abs() < 1e-9,
            "exhaust at step {k}"
        );
    }
}

#[test]
fn the_tip_settles_on_the_static_equilibrium() {
    let cfg = TwinConfig {
        hysteresis_kpa: 0.0,
        ..quiet()
    };
    let mut twin = Twin::new(cfg.clone()).unwrap();
    twin.reset(&[0.0; 6], 0).unwrap();
    let cmd = [450.0, 0.0, 120.0, 0.0, 300.0, 600.0];
    let mut tip = [0.0; 3];
    for _ in 0..40 {
        tip = twin.step(&cmd).unwrap();
    }
    let target = cfg.static_tip(&cmd);
    assert!(dist(&tip, &target) < 0.01, "{tip:?} vs {target:?}");
    // Halfway through the lag (one fill time constant) it is clearly not there yet.
    twin.reset(&[0.0; 6], 0).unwrap();
    let early = twin.step(&cmd).unwrap();
    assert!(dist(&early, &target) > 20.0);
}

/// Tip z on a slow common-mode ramp 0 → p_max → 0, sampled at the same pressures up and down.
fn ramp_loop(cfg: TwinConfig) -> Vec<(f64, f64, f64)> {
    let mut twin = Twin::new(cfg).unwrap();
    twin.reset(&[0.0; 6], 0).unwrap();
    let levels: Vec<f64> = (0..=60).map(|k| 10.0 * k as f64).collect();
    let mut settle = |p: f64| {
        for _ in 0..30 {
            twin.step(&[p; 6]).unwrap();
        }
        twin.true_tip()[2]
    };
    let up: Vec<f64> = levels.iter().map(|&p| settle(p)).collect();
    let down: Vec<f64> = levels.iter().rev().map(|&p| settle(p)).collect();
    levels
        .iter()
        .zip(up)
        .zip(down.into_iter().rev())
        .map(|((&p, u), d)| (p, u, d))
        .collect()
}

#[test]
fn hysteresis_opens_a_loop_of_a_few_millimetres() {
    let width = |cfg: TwinConfig| {
        ramp_loop(cfg)
            .iter()
            .map(|(_, u, d)| (u - d).abs())
            .fold(0.0, f64::max)
    };
    let w = width(quiet());
    eprintln!("common-mode loop width {w} mm");
    assert!(w > 0.5 && w < 10.0, "loop width {w} mm");
    // Without hysteresis the two branches coincide.
    let flat = width(TwinConfig {
        hysteresis_kpa: 0.0,
        ..quiet()
    });
    assert!(flat < 1e-3, "{flat}");
}

#[test]
fn the_same_seed_gives_the_same_measurements_and_another_seed_differs() {
    let run = |seed| {
        let mut twin = Twin::default();
        let mut out = vec![twin.reset(&[50.0; 6], seed).unwrap()];
        for k in 0..50 {
            out.push(twin.step(&[(k * 10) as f64; 6]).unwrap());
        }
        out
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

#[test]
fn clone_copies_the_whole_state() {
    let mut a = Twin::default();
    a.reset(&[0.0; 6], 9).unwrap();
    for k in 0..7 {
        a.step(&[(k * 80) as f64, 0.0, 300.0, 10.0, 590.0, 0.0])
            .unwrap();
    }
    let mut b = a.clone();
    for _ in 0..5 {
        assert_eq!(a.step(&[200.0; 6]).unwrap(), b.step(&[200.0; 6]).unwrap());
    }
}

#[test]
fn bad_config_values_name_the_field() {
    let err = TwinConfig {
        p_max_kpa: -5.0,
        ..TwinConfig::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(err.field, "p_max_kpa");
    assert!(err.to_string().contains("p_max_kpa = -5"), "{err}");
    let err = TwinConfig {
        delay_s: 0.2,
        ..TwinConfig::default()
    }
    .validate()
    .unwrap_err();
    assert_eq!(err.field, "delay_s");
    assert!(Twin::new(TwinConfig {
        noise_mm: f64::NAN,
        ..TwinConfig::default()
    })
    .is_err());
    let unknown = toml::from_str::<TwinConfig>("p_max_kpa = 500\nbogus = 1\n").unwrap_err();
    assert!(unknown.to_string().contains("bogus"), "{unknown}");
}

#[test]
fn plant_files_name_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.toml");
    let err = TwinConfig::load(&missing).unwrap_err();
    assert!(matches!(err, TwinFileError::Read { .. }), "{err}");
    assert!(err.to_string().contains("missing.toml"), "{err}");
    assert_eq!(err.path(), missing);

    let bad_key = dir.path().join("bad-key.toml");
    std::fs::write(&bad_key, "bending_stiffness_nm2 = 6.0\nstiffnes = 1\n").unwrap();
    let err = TwinConfig::load(&bad_key).unwrap_err().to_string();
    assert!(
        err.contains("bad-key.toml") && err.contains("stiffnes"),
        "{err}"
    );

    let bad_type = dir.path().join("bad-type.toml");
    std::fs::write(&bad_type, "muscle_gain = \"strong\"\n").unwrap();
    let err = TwinConfig::load(&bad_type).unwrap_err().to_string();
    assert!(
        err.contains("bad-type.toml") && err.contains("muscle_gain"),
        "{err}"
    );

    let out_of_range = dir.path().join("range.toml");
    std::fs::write(&out_of_range, "# a plant\nmuscle_gain = 20\n").unwrap();
    let err = TwinConfig::load(&out_of_range).unwrap_err();
    match &err {
        TwinFileError::Invalid { error, .. } => assert_eq!(error.field, "muscle_gain"),
        other => panic!("expected Invalid, got {other}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("range.toml") && msg.contains("0 < muscle_gain < 10"),
        "{msg}"
    );

    // Any subset; the rest default.
    let cfg = TwinConfig::from_toml_str("bending_stiffness_nm2 = 6.5\n", "x.toml").unwrap();
    assert_eq!(
        cfg,
        TwinConfig {
            bending_stiffness_nm2: 6.5,
            ..TwinConfig::default()
        }
    );
    assert_eq!(
        TwinConfig::from_toml_str("", "empty.toml").unwrap(),
        TwinConfig::default()
    );
}

/// Every field has a bounded range: a huge or a negative value is refused, naming that field.
#[test]
fn every_field_has_a_bounded_range() {
    let table = toml::Table::try_from(TwinConfig::default()).unwrap();
    assert_eq!(table.len(), 19);
    for key in table.keys() {
        for v in [1e12, -1e12] {
            let text = format!("{key} = {v:e}\n");
            match TwinConfig::from_toml_str(&text, "p.toml") {
                Err(TwinFileError::Invalid { error, .. }) => {
                    assert_eq!(error.field, key.as_str(), "{text}")
                }
                other => panic!("{text}: expected an Invalid error, got {other:?}"),
            }
        }
    }
}
