//! Bad input gets a typed error, a singular Gram matrix gets jitter, nothing panics.

use pcm_pilco::{GpModel, PilcoConfig, PilcoError, SeArd};

fn hyp(d: usize, log_sn: f64) -> SeArd {
    SeArd {
        log_ell: vec![0.0; d],
        log_sf: 0.0,
        log_sn,
    }
}

#[test]
fn duplicated_inputs_without_noise_are_factorised_with_jitter() {
    // Four copies of one point and σ_n = e^−20: K_f is rank one, K needs the jitter.
    let x = vec![0.5, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5, -0.5];
    let y = vec![vec![1.0, 1.0, 1.0, 1.0]];
    let m = GpModel::new(x, 4, 2, &y, &[hyp(2, -20.0)]).unwrap();
    let (mean, var) = m.predict_point(&[0.5, -0.5])[0];
    assert!((mean - 1.0).abs() < 1e-3, "mean {mean}");
    assert!(var.is_finite() && var >= 0.0);
}

#[test]
fn non_finite_or_misshapen_data_is_a_typed_error() {
    let y = vec![vec![1.0, f64::NAN]];
    let e = GpModel::new(vec![0.0, 1.0], 2, 1, &y, &[hyp(1, -2.0)]).unwrap_err();
    assert!(matches!(e, PilcoError::Data(_)), "{e}");
    let e = GpModel::new(
        vec![0.0, 1.0, 2.0],
        2,
        1,
        &[vec![1.0, 2.0]],
        &[hyp(1, -2.0)],
    )
    .unwrap_err();
    assert!(matches!(e, PilcoError::Data(_)), "{e}");
    let e = GpModel::new(vec![0.0, 1.0], 2, 1, &[vec![1.0, 2.0]], &[hyp(3, -2.0)]).unwrap_err();
    assert!(matches!(e, PilcoError::Data(_)), "{e}");
}

#[test]
fn bad_settings_are_refused_by_name() {
    for (cfg, field) in [
        (
            PilcoConfig {
                cost_width_mm: f64::NAN,
                ..Default::default()
            },
            "cost_width_mm",
        ),
        (
            PilcoConfig {
                state_scale_mm: 0.0,
                ..Default::default()
            },
            "state_scale_mm",
        ),
        (
            PilcoConfig {
                episodes: 0,
                ..Default::default()
            },
            "episodes",
        ),
        (
            PilcoConfig {
                random_episodes: 0,
                ..Default::default()
            },
            "random_episodes",
        ),
        (
            PilcoConfig {
                max_points: 5,
                ..Default::default()
            },
            "max_points",
        ),
    ] {
        let e = cfg.validate().unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
    }
}
