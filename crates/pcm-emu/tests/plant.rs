//! `twin_for_plant`: the plant's physics with the hardware config's period and p_max.

use pcm_emu::{twin_for, twin_for_plant, PlantError};
use pcm_hw::config::HwConfig;
use pcm_twin::TwinConfig;

fn hw(period_ms: f64, p_max: f64) -> HwConfig {
    let text = format!(
        "[limits]\np_max_kpa = {p_max:?}\nmax_kpa = [{p_max:?}, {p_max:?}, {p_max:?}, {p_max:?}, {p_max:?}, {p_max:?}]\n\n[control]\nperiod_ms = {period_ms:?}\n"
    );
    HwConfig::from_toml_str(&text, "hw.toml").unwrap()
}

#[test]
fn the_plant_runs_with_the_hardware_period_and_limit() {
    let cfg = hw(20.0, 500.0);
    let d = twin_for_plant(&cfg, &TwinConfig::default()).unwrap();
    assert_eq!(d.config(), twin_for(&cfg).unwrap().config());
    let plant = TwinConfig {
        bending_stiffness_nm2: 6.5,
        tau_fill_s: 0.15,
        ..TwinConfig::default()
    };
    let t = twin_for_plant(&cfg, &plant).unwrap();
    let c = t.config();
    assert_eq!((c.dt_s, c.p_max_kpa), (0.02, 500.0));
    assert_eq!((c.bending_stiffness_nm2, c.tau_fill_s), (6.5, 0.15));
    assert!(c.delay_s < c.dt_s && c.substep_s <= c.dt_s);
    // Agreeing values are fine; contradicting ones are conflicts naming the field.
    let same = TwinConfig {
        dt_s: 0.02,
        p_max_kpa: 500.0,
        ..plant.clone()
    };
    assert!(twin_for_plant(&cfg, &same).is_ok());
    for (bad, field) in [
        (
            TwinConfig {
                dt_s: 0.05,
                ..plant.clone()
            },
            "dt_s",
        ),
        (
            TwinConfig {
                p_max_kpa: 400.0,
                ..plant.clone()
            },
            "p_max_kpa",
        ),
        (
            TwinConfig {
                delay_s: 0.03,
                ..plant.clone()
            },
            "delay_s",
        ),
    ] {
        match twin_for_plant(&cfg, &bad) {
            Err(e @ PlantError::Conflict { .. }) => assert!(e.to_string().contains(field), "{e}"),
            other => panic!("{field}: expected a conflict, got {other:?}"),
        }
    }
}
