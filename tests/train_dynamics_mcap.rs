//! End-to-end tests of `pcm train-dynamics --data FILE.mcap`: a babbling run's MCAP log is a
//! training set as it is, and gives the same dataset as the CSV of the same run.

use assert_cmd::Command;
use pcm_data::mcap::{is_mcap, read, McapOptions};
use pcm_data::Dataset;
use std::path::Path;

fn pcm(dir: &Path) -> Command {
    let mut cmd = Command::cargo_bin("pcm").unwrap();
    cmd.current_dir(dir);
    cmd
}

/// Run and expect success; (stdout as JSON, stderr).
fn ok_json(cmd: &mut Command) -> (serde_json::Value, String) {
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stderr}");
    (serde_json::from_slice(&out.stdout).unwrap(), stderr)
}

/// Run and expect a clean failure (no panic); stderr.
fn err_of(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

/// A tiny network so that one epoch takes no time.
fn tiny_config(d: &Path) {
    std::fs::write(d.join("td.toml"), "[train]\nhidden = 8\nbatch_size = 16\n").unwrap();
}

fn train(d: &Path, data: &str, out: &str) -> Command {
    let mut cmd = pcm(d);
    cmd.args(["train-dynamics", "--data", data, "--out", out])
        .args([
            "--epochs",
            "1",
            "--threads",
            "1",
            "--config",
            "td.toml",
            "--json",
        ]);
    cmd
}

fn eval(d: &Path, model: &str, data: &str) -> (serde_json::Value, String) {
    ok_json(pcm(d).args([
        "train-dynamics",
        "--eval",
        model,
        "--data",
        data,
        "--threads",
        "1",
        "--json",
    ]))
}

fn close(a: &serde_json::Value, b: &serde_json::Value, what: &str) {
    let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
    // The CSV rounds pressures to 1e-3 kPa and positions to 1e-4 mm; the log keeps full f64.
    assert!(
        (a - b).abs() <= 1e-5 * a.abs().max(b.abs()).max(1.0),
        "{what}: {a} vs {b}"
    );
}

#[test]
fn babble_log_trains_and_evaluates_like_the_csv() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    tiny_config(d);
    pcm(d)
        .args([
            "babble",
            "--samples",
            "600",
            "--seed",
            "2",
            "--out",
            "x.csv",
        ])
        .assert()
        .success();
    let (trained, stderr) = ok_json(&mut train(d, "x.mcap", "m"));
    assert!(
        stderr.contains("x.mcap: 600 rows from 600 /pcm/command and 600 valid /pcm/position"),
        "{stderr}"
    );
    assert!(!stderr.contains("warning"), "{stderr}");
    let windows = trained["train"]["windows"].as_u64().unwrap()
        + trained["validation"]["windows"].as_u64().unwrap();
    assert!(windows > 500, "{trained}");
    assert!(d.join("m/surrogate.safetensors").is_file());

    // The same model on the log and on the CSV of the same run: the same windows and metrics
    // (up to the CSV's rounding).
    let (a, _) = eval(d, "m", "x.mcap");
    let (b, _) = eval(d, "m", "x.csv");
    let (ma, mb) = (&a["metrics"], &b["metrics"]);
    assert_eq!(ma["windows"], mb["windows"]);
    assert_eq!(ma["windows"].as_u64().unwrap(), 600 - 4);
    for key in ["rmse_norm", "rmse_mm", "r2"] {
        close(&ma[key], &mb[key], key);
    }
    close(
        &ma["rollout"]["rmse_mm"],
        &mb["rollout"]["rmse_mm"],
        "rollout",
    );

    // The training log never replaces the data.
    let before = std::fs::read(d.join("x.mcap")).unwrap();
    let e = err_of(train(d, "x.mcap", "m3").args(["--log", "./x.mcap"]));
    assert!(e.contains("would overwrite the data x.mcap"), "{e}");
    assert_eq!(std::fs::read(d.join("x.mcap")).unwrap(), before);

    // The training run's own log has no commands: not a dataset.
    let e = err_of(
        train(d, "m/train-dynamics.mcap", "m2")
            .arg("--log")
            .arg("l.mcap"),
    );
    assert!(
        e.contains("m/train-dynamics.mcap: no /pcm/command channel")
            && e.contains("/train/metrics"),
        "{e}"
    );
    assert!(!d.join("m2").exists() && !d.join("l.mcap").exists());
}

#[test]
fn bad_and_cut_off_logs_are_clear_errors_or_warnings() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    tiny_config(d);
    pcm(d)
        .args([
            "babble",
            "--samples",
            "8000",
            "--seed",
            "3",
            "--out",
            "big.csv",
        ])
        .assert()
        .success();
    let bytes = std::fs::read(d.join("big.mcap")).unwrap();
    std::fs::copy(d.join("big.csv"), d.join("renamed.mcap")).unwrap();
    std::fs::write(d.join("empty.mcap"), "").unwrap();
    std::fs::write(d.join("stub.mcap"), &bytes[..5]).unwrap();
    std::fs::write(d.join("head.mcap"), &bytes[..bytes.len() / 10]).unwrap();
    let cases: [(&str, &str); 5] = [
        ("renamed.mcap", "renamed.mcap is not an MCAP file"),
        ("empty.mcap", "empty.mcap is empty"),
        ("stub.mcap", "stub.mcap"),
        ("head.mcap", "the file was cut off at byte"),
        ("missing.mcap", "missing.mcap"),
    ];
    for (file, expected) in cases {
        let e = err_of(&mut train(d, file, "out"));
        assert!(e.contains(expected), "{file}: {e}");
    }
    assert!(!d.join("out").exists());

    // Cut off by a crash after some chunks: the rows up to the cut, with a warning.
    std::fs::write(d.join("cut.mcap"), &bytes[..bytes.len() * 7 / 10]).unwrap();
    let (v, stderr) = ok_json(&mut train(d, "cut.mcap", "m"));
    assert!(
        stderr.contains("warning: cut.mcap was cut off at byte"),
        "{stderr}"
    );
    let windows =
        v["train"]["windows"].as_u64().unwrap() + v["validation"]["windows"].as_u64().unwrap();
    assert!(windows > 1000 && windows < 8000 - 4, "{windows}");
}

fn ulps(a: f64, b: f64) -> u64 {
    (a.to_bits() as i64).abs_diff(b.to_bits() as i64)
}

#[test]
fn babble_log_gives_the_babble_csv_row_for_row() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    pcm(d)
        .args([
            "babble",
            "--samples",
            "300",
            "--seed",
            "11",
            "--out",
            "b.csv",
            "--json",
        ])
        .assert()
        .success();
    let (csv, mcap) = (d.join("b.csv"), d.join("b.mcap"));
    // Held to the twin's dt (the default 0.1 s) and a surrogate window.
    let options = McapOptions::default()
        .with_min_rows(pcm_surrogate::MIN_ROWS)
        .with_dt(pcm_twin::TwinConfig::default().dt_s);
    let read = read(&mcap, &options).unwrap();
    assert!(read.notices().is_empty(), "{:?}", read.notices());
    assert_eq!((read.commands, read.positions), (300, 300));
    let ds = &read.dataset;
    // Written with the CSV's fixed decimals, the MCAP dataset is the CSV, byte for byte.
    let mut text = Vec::new();
    ds.write_to(&mut text).unwrap();
    assert_eq!(
        String::from_utf8(text).unwrap(),
        std::fs::read_to_string(&csv).unwrap()
    );
    // In full precision it is the babbling itself (JSON round trip: ≤ 1 ulp).
    let mut twin = pcm_twin::Twin::new(Default::default()).unwrap();
    let cfg = pcm_twin::babble::BabbleConfig {
        samples: 300,
        ..Default::default()
    };
    let truth = pcm_twin::babble::babble(&mut twin, &cfg, 11, |_| {}).unwrap();
    assert_eq!(ds.len(), truth.len());
    for k in 0..ds.len() {
        assert!(ulps(ds.t[k], truth.t[k]) <= 1, "row {k}");
        for (a, b) in ds.u[k].iter().zip(&truth.u[k]) {
            assert!(ulps(*a, *b) <= 1, "row {k}: u {a} vs {b}");
        }
        for (a, b) in ds.x[k].iter().zip(&truth.x[k]) {
            assert!(ulps(*a, *b) <= 1, "row {k}: x {a} vs {b}");
        }
    }
    // And the CSV reader agrees with it within the CSV's rounding.
    let from_csv = Dataset::read_csv(&csv).unwrap();
    assert_eq!(from_csv.len(), ds.len());
    for k in 0..ds.len() {
        assert!((from_csv.t[k] - ds.t[k]).abs() <= 5e-5);
        for i in 0..6 {
            assert!((from_csv.u[k][i] - ds.u[k][i]).abs() <= 5e-4 + 1e-9);
        }
        for a in 0..3 {
            assert!((from_csv.x[k][a] - ds.x[k][a]).abs() <= 5e-5 + 1e-9);
        }
    }
    assert!(is_mcap(&mcap) && !is_mcap(&csv));
}
