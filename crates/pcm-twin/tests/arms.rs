//! Every shipped lab arm (`arms/*.toml`) loads, validates, says what it is in a comment on its
//! first line, and stays inside SPEC §3's task-to-task variation ranges (as arms/README.md
//! states them): stiffness ±30 %, lags (delay and time constants) and hysteresis ½×–2×, muscle
//! gain ±30 %, every other field the default.

use pcm_twin::{Twin, TwinConfig};
use std::path::PathBuf;

#[test]
fn shipped_arms_load_and_stay_inside_the_variation_ranges() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../arms");
    let mut arms: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    arms.sort();
    assert!(arms.len() >= 3, "{arms:?}");
    let d = TwinConfig::default();
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    for path in &arms {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(path).unwrap();
        assert!(
            text.starts_with("# "),
            "{name}: no comment on the first line"
        );
        assert!(
            readme.contains(&name),
            "arms/README.md does not describe {name}"
        );
        let c = TwinConfig::load(path).unwrap_or_else(|e| panic!("{e}"));
        Twin::new(c.clone()).unwrap();
        assert_ne!(c, d, "{name} is the default twin");
        let within = |field: &str, v: f64, dv: f64, lo: f64, hi: f64| {
            assert!(
                v >= lo * dv - 1e-12 && v <= hi * dv + 1e-12,
                "{name}: {field} = {v} is outside [{lo}, {hi}] × {dv}"
            );
        };
        within(
            "bending_stiffness_nm2",
            c.bending_stiffness_nm2,
            d.bending_stiffness_nm2,
            0.7,
            1.3,
        );
        within(
            "axial_stiffness_n_per_m",
            c.axial_stiffness_n_per_m,
            d.axial_stiffness_n_per_m,
            0.7,
            1.3,
        );
        within("muscle_gain", c.muscle_gain, d.muscle_gain, 0.7, 1.3);
        within("delay_s", c.delay_s, d.delay_s, 0.5, 2.0);
        within("tau_fill_s", c.tau_fill_s, d.tau_fill_s, 0.5, 2.0);
        within("tau_exhaust_s", c.tau_exhaust_s, d.tau_exhaust_s, 0.5, 2.0);
        within(
            "hysteresis_kpa",
            c.hysteresis_kpa,
            d.hysteresis_kpa,
            0.5,
            2.0,
        );
        within(
            "hysteresis_width_kpa",
            c.hysteresis_width_kpa,
            d.hysteresis_width_kpa,
            0.5,
            2.0,
        );
        let rest = TwinConfig {
            bending_stiffness_nm2: d.bending_stiffness_nm2,
            axial_stiffness_n_per_m: d.axial_stiffness_n_per_m,
            muscle_gain: d.muscle_gain,
            delay_s: d.delay_s,
            tau_fill_s: d.tau_fill_s,
            tau_exhaust_s: d.tau_exhaust_s,
            hysteresis_kpa: d.hysteresis_kpa,
            hysteresis_width_kpa: d.hysteresis_width_kpa,
            ..c
        };
        assert_eq!(
            rest, d,
            "{name} changes a field outside the variation knobs"
        );
    }
}
