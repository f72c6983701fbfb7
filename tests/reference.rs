//! `pcm reference`: the model-based reference controller of Table 2 (IK through a model, then
//! Jacobian feedback on the plant), end to end through the binary.

use assert_cmd::Command;
use std::time::Duration;

fn pcm(dir: &std::path::Path) -> Command {
    let mut c = Command::cargo_bin("pcm").unwrap();
    c.current_dir(dir).timeout(Duration::from_secs(120));
    c
}

#[test]
fn json_summary_on_the_twin_reaches_task_1_and_writes_its_log() {
    let dir = tempfile::tempdir().unwrap();
    let out = pcm(dir.path())
        .args(["reference", "--target", "0,80,740", "--model", "twin"])
        .args(["--dynamics", "twin", "--json", "--feedback", "3"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["method"], "reference");
    assert_eq!(v["interaction_steps"], 40);
    assert_eq!(v["episodes"], 4);
    let curve = v["curve"].as_array().unwrap();
    assert_eq!(curve.len(), 4);
    let max_abs = v["max_abs_error_mm"].as_f64().unwrap();
    let eucl = v["euclidean_error_mm"].as_f64().unwrap();
    let e: Vec<f64> = v["final_error_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(e.len(), 3);
    let m = e.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!((m - max_abs).abs() < 1e-12 && max_abs <= eucl);
    // The twin's camera noise (σ = 0.5 mm per axis) is in the measured error.
    assert!(max_abs < 2.5, "{v}");
    assert!(v["wall_s"].as_f64().unwrap() > 0.0);
    assert!(dir.path().join("reference.mcap").exists());
}

#[test]
fn bad_arguments_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    for (args, needle) in [
        (vec!["--target", "0,80"], "three numbers"),
        (vec!["--target", "0,0,2000"], "not statically reachable"),
        (
            vec!["--target", "0,80,740", "--model", "/no/such/model"],
            "/no/such/model",
        ),
        (vec!["--target", "0,80,740", "--gain", "5"], "gain"),
    ] {
        let out = pcm(dir.path())
            .arg("reference")
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
