//! End-to-end tests of `pcm babble`, driving the real binary in a temporary directory.

use assert_cmd::Command;
use std::path::Path;

fn pcm(dir: &Path) -> Command {
    let mut cmd = Command::cargo_bin("pcm").unwrap();
    cmd.current_dir(dir);
    cmd
}

fn stderr_of(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(!out.status.success(), "expected failure");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn same_seed_gives_a_byte_identical_dataset_and_another_seed_differs() {
    let dir = tempfile::tempdir().unwrap();
    for (name, seed) in [("a.csv", "3"), ("b.csv", "3"), ("c.csv", "4")] {
        pcm(dir.path())
            .args(["babble", "--samples", "400", "--seed", seed, "--out", name])
            .assert()
            .success();
    }
    let read = |n: &str| std::fs::read(dir.path().join(n)).unwrap();
    assert_eq!(read("a.csv"), read("b.csv"));
    assert_ne!(read("a.csv"), read("c.csv"));
    let text = String::from_utf8(read("a.csv")).unwrap();
    assert!(text.starts_with("t,u11,u12,u13,u21,u22,u23,x,y,z\n"));
    assert_eq!(text.lines().count(), 401);
    assert!(dir.path().join("a.mcap").is_file());
}

#[test]
fn summary_reports_coverage_as_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = pcm(dir.path())
        .args(["babble", "--samples", "2000", "--out", "d.csv", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["samples"], 2000);
    let min_z = v["coverage"]["min"][2].as_f64().unwrap();
    let max_z = v["coverage"]["max"][2].as_f64().unwrap();
    assert!(max_z - min_z > 100.0, "{v}");
    assert!(v["coverage"]["box_share"].as_f64().unwrap() > 0.05);
}

#[test]
fn bad_input_is_a_clear_error_and_leaves_no_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("unknown.toml"), "[twin]\nbogus_key = 1\n").unwrap();
    std::fs::write(d.join("range.toml"), "[twin]\np_max_kpa = -3\n").unwrap();
    let cases: [(&[&str], &str); 5] = [
        (
            &["--samples", "0"],
            "--samples must be a positive number of samples, got 0",
        ),
        (&["--samples", "-5"], "got -5"),
        (&["--config", "unknown.toml"], "bogus_key"),
        (&["--config", "range.toml"], "p_max_kpa = -3"),
        (&["--out", "missing-dir/x.csv"], "missing-dir"),
    ];
    for (extra, expected) in cases {
        let mut cmd = pcm(d);
        cmd.arg("babble");
        if !extra.contains(&"--samples") {
            cmd.args(["--samples", "50"]);
        }
        if !extra.contains(&"--out") {
            cmd.args(["--out", "x.csv"]);
        }
        cmd.args(extra);
        let err = stderr_of(&mut cmd);
        assert!(err.contains(expected), "{extra:?}: {err}");
    }
    // Nothing was written by any of the failures.
    assert!(!d.join("x.csv").exists());
    assert!(!d.join("x.mcap").exists());
    // An existing dataset survives a failing run.
    std::fs::write(d.join("keep.csv"), "old").unwrap();
    let err = stderr_of(pcm(d).args(["babble", "--samples", "0", "--out", "keep.csv"]));
    assert!(err.contains("positive"));
    assert_eq!(std::fs::read(d.join("keep.csv")).unwrap(), b"old");
}

#[test]
fn every_subcommand_has_help() {
    let dir = tempfile::tempdir().unwrap();
    for sub in [
        "babble",
        "train-dynamics",
        "meta-train",
        "adapt",
        "run-hw",
        "inspect",
        "demo",
    ] {
        let out = pcm(dir.path()).args([sub, "--help"]).output().unwrap();
        assert!(out.status.success(), "{sub} --help");
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Usage"),
            "{sub}"
        );
    }
    let out = pcm(dir.path()).arg("--help").output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    for sub in [
        "babble",
        "train-dynamics",
        "meta-train",
        "adapt",
        "run-hw",
        "inspect",
        "demo",
    ] {
        assert!(text.contains(sub), "pcm --help lists {sub}");
    }
}
