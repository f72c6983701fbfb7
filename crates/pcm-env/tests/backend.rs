//! Choosing the backend by name: the twin, a saved surrogate, and the errors of a bad directory.

use pcm_env::{DynamicsSource, EnvConfig, EnvError, ReachEnv, VecEnv, PAPER_TASK_1};
use pcm_surrogate::{Surrogate, SurrogateModel, Variant};
use pcm_twin::TwinConfig;

#[test]
fn twin_and_saved_surrogate_open_by_name_and_agree_single_vs_batched() {
    let twin = DynamicsSource::open("twin", TwinConfig::default()).unwrap();
    assert_eq!(twin.describe(), "twin");
    assert!(twin.surrogate_dir().is_none());

    let dir = tempfile::tempdir().unwrap();
    Surrogate::new(SurrogateModel::untrained(Variant::Narx, 8, 2))
        .save(dir.path())
        .unwrap();
    let name = dir.path().to_str().unwrap();
    let sur = DynamicsSource::open(name, TwinConfig::default()).unwrap();
    assert_eq!(sur.surrogate_dir(), Some(dir.path()));
    assert!(sur.describe().starts_with("surrogate "));

    for src in [twin, sur] {
        let cfg = EnvConfig::default();
        let mut single = ReachEnv::new(src.arm().unwrap(), cfg, PAPER_TASK_1).unwrap();
        let mut venv = VecEnv::new(src.batch(2).unwrap(), cfg, &[PAPER_TASK_1; 2]).unwrap();
        let mut obs = vec![0.0; 12];
        let mut rewards = vec![0.0; 2];
        venv.reset_all(Some(4), &mut obs).unwrap();
        single.reset(Some(5), None).unwrap();
        for t in 0..10 {
            let a = [0.3, 0.1 * t as f64, 0.0, 0.5, -0.2, 0.0];
            let s = single.step(&a).unwrap();
            venv.step_into(&[a, a].concat(), &mut obs, &mut rewards)
                .unwrap();
            assert_eq!(rewards[1], s.reward, "{} step {t}", src.describe());
            assert_eq!(&obs[6..], &s.obs[..]);
        }
    }
}

#[test]
fn bad_backends_are_named_errors() {
    let err = DynamicsSource::open("/no/such/model", TwinConfig::default()).unwrap_err();
    assert!(matches!(err, EnvError::Surrogate(_)), "{err}");
    assert!(err.to_string().contains("/no/such/model"), "{err}");
    let bad = TwinConfig {
        noise_mm: -1.0,
        ..TwinConfig::default()
    };
    let err = DynamicsSource::open("twin", bad).unwrap_err();
    assert!(err.to_string().contains("noise_mm"), "{err}");
}

#[test]
fn plants_open_from_toml_files() {
    let dir = tempfile::tempdir().unwrap();
    let plant = dir.path().join("stiff.toml");
    std::fs::write(&plant, "# stiffer\nbending_stiffness_nm2 = 6.5\n").unwrap();
    let name = format!("twin:{}", plant.display());
    let src = DynamicsSource::open(&name, TwinConfig::default()).unwrap();
    assert_eq!(src.workspace().bending_stiffness_nm2, 6.5);
    assert_eq!(src.describe(), name);
    assert!(src.surrogate_dir().is_none());
    src.arm().unwrap();
    src.batch(2).unwrap();

    let missing = dir.path().join("nope.toml");
    let err = DynamicsSource::open(
        &format!("twin:{}", missing.display()),
        TwinConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(err, EnvError::TwinFile(_)), "{err}");
    assert!(err.to_string().contains("nope.toml"), "{err}");

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "tau_fill_s = -1\n").unwrap();
    let err = DynamicsSource::open(&format!("twin:{}", bad.display()), TwinConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad.toml") && err.contains("tau_fill_s"),
        "{err}"
    );
}
