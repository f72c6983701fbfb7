//! End-to-end tests of `pcm pilco`: the JSON the Table 2 script parses, the MCAP log, and bad
//! input refused with a message.

use assert_cmd::Command;

fn pcm() -> Command {
    Command::cargo_bin("pcm").unwrap()
}

#[test]
fn pilco_json_and_log_on_a_tiny_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("pilco.mcap");
    let out = pcm()
        .args([
            "pilco",
            "--target",
            "0,80,740",
            "--dynamics",
            "twin",
            "--random-episodes",
            "1",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--json",
            "--log",
        ])
        .arg(&log)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).expect("one JSON object on stdout");
    assert_eq!(v["method"], "pilco");
    assert_eq!(v["target_mm"], serde_json::json!([0.0, 80.0, 740.0]));
    assert_eq!(v["dynamics"], "twin");
    assert_eq!(v["interaction_steps"], 30);
    assert_eq!(v["episodes"], 3);
    assert!(v["wall_s"].as_f64().unwrap() > 0.0);
    let max_abs = v["max_abs_error_mm"].as_f64().unwrap();
    let eucl = v["euclidean_error_mm"].as_f64().unwrap();
    let fe: Vec<f64> = v["final_error_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(fe.len(), 3);
    let m = fe.iter().fold(0.0, |a: f64, e| a.max(e.abs()));
    assert!(
        (m - max_abs).abs() < 1e-9,
        "max abs {max_abs} vs final error {fe:?}"
    );
    assert!((fe.iter().map(|e| e * e).sum::<f64>().sqrt() - eucl).abs() < 1e-9);
    let curve = v["curve"].as_array().unwrap();
    assert_eq!(curve.len(), 2);
    for (k, r) in curve.iter().enumerate() {
        assert_eq!(r["episode"], k + 1);
        assert_eq!(r["interaction_steps"], 10 * (k + 2));
        for key in ["wall_s", "max_abs_error_mm", "euclidean_error_mm"] {
            assert!(r[key].as_f64().unwrap().is_finite(), "curve[{k}].{key}");
        }
    }
    assert_eq!(curve[1]["max_abs_error_mm"], v["max_abs_error_mm"]);
    // The log: complete, with the target, one metrics record and one episode per learned
    // episode, and H commands and positions each.
    let summary = pcm()
        .args(["inspect", "--json", "--require-complete"])
        .arg(&log)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let s = String::from_utf8_lossy(&summary);
    let count = |topic: &str| -> u64 {
        let v: serde_json::Value = serde_json::from_str(&s).unwrap();
        v["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
            .and_then(|c| c["messages"].as_u64())
            .unwrap_or(0)
    };
    assert_eq!(count("/pcm/target"), 1, "{s}");
    assert_eq!(count("/train/metrics"), 2, "{s}");
    assert_eq!(count("/pcm/episode"), 2, "{s}");
    assert_eq!(count("/pcm/command"), 20, "{s}");
    assert_eq!(count("/pcm/position"), 20, "{s}");
}

#[test]
fn pilco_refuses_bad_input_with_a_message() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("x.mcap");
    for (args, needle) in [
        (vec!["--target", "0,80"], "three numbers"),
        (vec!["--target", "0,nan,740"], "not a finite number"),
        (vec!["--target", "0,80,740", "--episodes", "0"], "episodes"),
        (
            vec!["--target", "0,80,740", "--cost-width-mm=-3"],
            "cost_width_mm",
        ),
        (
            vec!["--target", "0,80,740", "--cost-width-mm", "inf"],
            "cost_width_mm",
        ),
        (vec!["--target", "900,0,0"], "reachable"),
    ] {
        let out = pcm()
            .arg("pilco")
            .args(&args)
            .arg("--log")
            .arg(&log)
            .assert()
            .failure()
            .get_output()
            .stderr
            .clone();
        let text = String::from_utf8_lossy(&out);
        assert!(
            text.contains(needle),
            "{args:?}: stderr lacks {needle:?}: {text}"
        );
    }
}
