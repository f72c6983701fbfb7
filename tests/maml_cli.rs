//! End-to-end tests of `pcm meta-train`, `pcm adapt` and `pcm demo`.

use assert_cmd::Command;
use std::path::Path;
use std::time::{Duration, Instant};

/// A small, fast configuration (tiny network, few tasks, toy budget).
const SMALL: &str = r#"
meta_batch = 3
trajectories = 4
hidden = [16, 16]
checkpoint_every = 2
reachable_only = false
cg_iters = 5
"#;

fn pcm() -> Command {
    Command::cargo_bin("pcm").unwrap()
}

/// Run `cmd`, expect failure, and expect `needle` in its stderr.
fn fails_with(cmd: &mut Command, needle: &str) {
    let out = cmd.assert().failure().get_output().stderr.clone();
    let text = String::from_utf8_lossy(&out);
    assert!(text.contains(needle), "stderr lacks {needle:?}: {text}");
}

fn write_config(dir: &Path, text: &str) -> std::path::PathBuf {
    let p = dir.join("small.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn checkpoint_iteration(dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(dir.join("policy.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    v["iteration"].as_u64()
}

fn train(out: &Path, cfg: &Path, iterations: u64) {
    pcm()
        .args([
            "meta-train",
            "--dynamics",
            "twin",
            "--quiet",
            "--iterations",
        ])
        .arg(iterations.to_string())
        .arg("--out")
        .arg(out)
        .arg("--config")
        .arg(cfg)
        .assert()
        .success();
}

#[test]
fn sigkill_and_resume_equals_the_uninterrupted_run() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_config(tmp.path(), SMALL);
    let killed = tmp.path().join("killed");
    // Start a long run and SIGKILL it once a checkpoint exists.
    let bin = assert_cmd::cargo::cargo_bin("pcm");
    let mut child = std::process::Command::new(bin)
        .args([
            "meta-train",
            "--dynamics",
            "twin",
            "--quiet",
            "--iterations",
            "100000",
        ])
        .arg("--out")
        .arg(&killed)
        .arg("--config")
        .arg(&cfg)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while checkpoint_iteration(&killed).is_none_or(|i| i < 2) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint written"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let k = checkpoint_iteration(&killed).unwrap();
    assert!(k >= 2 && k.is_multiple_of(2), "checkpoint at iteration {k}");
    // Resume to k + 2, and compare with an uninterrupted run to k + 2.
    pcm()
        .args([
            "meta-train",
            "--dynamics",
            "twin",
            "--quiet",
            "--resume",
            "--iterations",
        ])
        .arg((k + 2).to_string())
        .arg("--out")
        .arg(&killed)
        .assert()
        .success();
    let straight = tmp.path().join("straight");
    train(&straight, &cfg, k + 2);
    let a = std::fs::read(killed.join("policy.safetensors")).unwrap();
    let b = std::fs::read(straight.join("policy.safetensors")).unwrap();
    assert_eq!(checkpoint_iteration(&killed), Some(k + 2));
    assert!(a == b, "resumed run differs from the uninterrupted one");
    // A fresh run into an existing checkpoint directory is refused (nothing is overwritten).
    fails_with(
        pcm()
            .args([
                "meta-train",
                "--dynamics",
                "twin",
                "--quiet",
                "--iterations",
                "1",
            ])
            .arg("--out")
            .arg(&straight),
        "--resume",
    );
    assert_eq!(
        std::fs::read(straight.join("policy.safetensors")).unwrap(),
        b
    );
}

#[test]
fn bad_configs_and_incompatible_checkpoints_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let unknown = write_config(tmp.path(), "meta_batch = 2\nmeta_bacth = 3\n");
    fails_with(
        pcm()
            .args(["meta-train", "--iterations", "1", "--out"])
            .arg(tmp.path().join("a"))
            .arg("--config")
            .arg(&unknown),
        "meta_bacth",
    );
    let zero = write_config(tmp.path(), "meta_batch = 0\n");
    fails_with(
        pcm()
            .args(["meta-train", "--iterations", "1", "--out"])
            .arg(tmp.path().join("b"))
            .arg("--config")
            .arg(&zero),
        "meta_batch",
    );
    // Not a policy file.
    let junk = tmp.path().join("junk");
    std::fs::create_dir_all(&junk).unwrap();
    std::fs::write(junk.join("policy.safetensors"), b"garbage").unwrap();
    fails_with(
        pcm()
            .args(["adapt", "--target", "0,80,740", "--init"])
            .arg(&junk),
        "policy.safetensors",
    );
    fails_with(
        pcm().args(["meta-train", "--resume", "--out"]).arg(&junk),
        "not a safetensors",
    );
    // A checkpoint whose configuration names another architecture than its weights.
    let cfg = write_config(tmp.path(), SMALL);
    let run = tmp.path().join("run");
    train(&run, &cfg, 1);
    let path = run.join("policy.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    let pat = b"hidden\\\":[16,16]";
    let hits: Vec<usize> = (0..bytes.len() - pat.len())
        .filter(|&i| &bytes[i..i + pat.len()] == pat)
        .collect();
    assert_eq!(
        hits.len(),
        2,
        "architecture and config both in the metadata"
    );
    let last = hits[1] + pat.len() - 2;
    bytes[last] = b'7'; // config hidden [16,17]
    std::fs::write(&path, &bytes).unwrap();
    fails_with(
        pcm()
            .args(["meta-train", "--resume", "--iterations", "2", "--out"])
            .arg(&run),
        "does not match",
    );
    // Bad targets.
    fails_with(
        pcm().args(["adapt", "--init", "random", "--target", "0,nan,740"]),
        "not a finite number",
    );
}

#[test]
fn adapt_prints_the_metrics_as_json_and_writes_its_log() {
    let tmp = tempfile::tempdir().unwrap();
    let out = pcm()
        .current_dir(tmp.path())
        .args([
            "adapt",
            "--init",
            "random",
            "--target",
            "0,80,740",
            "--updates",
            "3",
            "--json",
        ])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(v["records"].as_array().unwrap().len(), 4);
    assert_eq!(v["target"], serde_json::json!([0.0, 80.0, 740.0]));
    let e: Vec<f64> = v["final_error_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let max = e.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!((v["max_abs_error_mm"].as_f64().unwrap() - max).abs() < 1e-9);
    for key in [
        "updates_to_3mm",
        "updates_to_plateau",
        "euclidean_error_mm",
        "wall_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key}");
    }
    assert!(
        std::fs::metadata(tmp.path().join("adapt.mcap"))
            .unwrap()
            .len()
            > 100
    );
}

/// The nearest reachable point and its distance, as `pcm adapt` prints them for an unreachable
/// target (`(x, y, z) mm, D mm away`).
fn nearest_of(stderr: &str) -> ([f64; 3], f64) {
    let tail = stderr
        .split("nearest reachable point is (")
        .nth(1)
        .unwrap_or_else(|| panic!("no nearest point in {stderr}"));
    let (xyz, rest) = tail.split_once(") mm, ").unwrap();
    let p: Vec<f64> = xyz.split(", ").map(|v| v.parse().unwrap()).collect();
    let d: f64 = rest.split_once(" mm away").unwrap().0.parse().unwrap();
    ([p[0], p[1], p[2]], d)
}

#[test]
fn adapt_refuses_an_unreachable_target_with_the_nearest_reachable_point() {
    let tmp = tempfile::tempdir().unwrap();
    // Far above the arm's reach along its axis: the rest pose (0, 0, 830) is as high as it gets.
    let target = [0.0, 0.0, 900.0];
    let out = pcm()
        .current_dir(tmp.path())
        .args([
            "adapt",
            "--init",
            "random",
            "--target",
            "0,0,900",
            "--updates",
            "1",
        ])
        .assert()
        .failure()
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("not statically reachable") && err.contains("--allow-unreachable"),
        "{err}"
    );
    let (nearest, d) = nearest_of(&err);
    // The nearest point is the rest pose's height at best, and the distance is that gap.
    assert!(
        nearest[2] <= 830.1 && (target[2] - nearest[2] - d).abs() < 0.2,
        "{err}"
    );
    assert!(
        !tmp.path().join("adapt.mcap").exists(),
        "refused before any work"
    );

    // Explicitly allowed, it runs and says so.
    let out = pcm()
        .current_dir(tmp.path())
        .args([
            "adapt",
            "--init",
            "random",
            "--target",
            "0,0,900",
            "--updates",
            "1",
            "--allow-unreachable",
            "--json",
        ])
        .assert()
        .success()
        .get_output()
        .clone();
    assert!(String::from_utf8_lossy(&out.stderr).contains("running anyway"));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["target"], serde_json::json!(target));
}

#[test]
fn run_hw_refuses_an_unreachable_target_before_touching_the_arm() {
    let tmp = tempfile::tempdir().unwrap();
    for sub in ["control", "finetune"] {
        let mut cmd = pcm();
        cmd.current_dir(tmp.path()).args([
            "run-hw",
            sub,
            "--policy",
            "no-such-policy",
            "--target",
            "0,0,900",
            "--port",
            "/dev/no-such-port",
        ]);
        if sub == "finetune" {
            cmd.args(["--out", "tuned"]);
        }
        // Neither the policy nor the port is looked at: the target is refused first.
        fails_with(&mut cmd, "not statically reachable");
    }
}

#[test]
fn demo_writes_the_run_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("demo");
    pcm()
        .args([
            "demo",
            "--train-on",
            "twin",
            "--iterations",
            "2",
            "--updates",
            "2",
            "--held-out",
            "2",
            "--quiet",
            "--out",
        ])
        .arg(&dir)
        .assert()
        .success();
    for f in [
        "summary.md",
        "summary.json",
        "fig_return_task1.svg",
        "fig_error_task1.svg",
        "adapt-task2-random.mcap",
        "meta/policy.safetensors",
        "babble.csv",
    ] {
        assert!(dir.join(f).exists(), "missing {f}");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["rows"].as_array().unwrap().len(), 4);
    let svg = std::fs::read_to_string(dir.join("fig_return_task1.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("MAML init"));
    let md = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    assert!(md.contains("| task1 (0, 80, 740) | maml |"), "{md}");
    assert_eq!(s["held_out"]["targets_mm"].as_array().unwrap().len(), 2);
    for stem in [
        "fig_adaptation",
        "fig_meta_training",
        "fig_return_task1",
        "fig_return_task2",
        "fig_error_task1",
        "fig_error_task2",
        "fig_arm_task1",
        "fig_arm_task2",
    ] {
        let svg = std::fs::read_to_string(dir.join(format!("{stem}.svg"))).unwrap();
        assert!(svg.contains("<svg"), "{stem}");
        let coloured = coloured_pixels(&dir.join(format!("{stem}.png")));
        assert!(
            coloured > 300,
            "{stem}.png: {coloured} coloured pixels in the plot area"
        );
    }
    for stem in ["fig_adaptation", "fig_return_task1", "fig_error_task2"] {
        let svg = std::fs::read_to_string(dir.join(format!("{stem}.svg"))).unwrap();
        assert!(
            svg.contains("MAML") && svg.contains("random"),
            "{stem}.svg legend"
        );
    }
    let svg = std::fs::read_to_string(dir.join("fig_arm_task1.svg")).unwrap();
    assert!(svg.contains("before adaptation") && svg.contains("target"));
}

/// Pixels inside the central 70 % × 70 % of a PNG (the plot areas) that are clearly coloured
/// (not white, grey or black: the mesh, frame and text are all grey levels), i.e. data.
fn coloured_pixels(path: &Path) -> usize {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    assert!(ch >= 3, "{}: {:?}", path.display(), info.color_type);
    let (w, h) = (info.width as usize, info.height as usize);
    let mut n = 0;
    // The plot areas, without the outer margin (titles and axis labels are black or grey,
    // which do not count; a series may lie near a plot area's edge, inside the 5 % pad).
    for y in h * 5 / 100..h * 95 / 100 {
        for x in w * 5 / 100..w * 95 / 100 {
            let p = &buf[(y * w + x) * ch..(y * w + x) * ch + 3];
            let (lo, hi) = (p.iter().min().unwrap(), p.iter().max().unwrap());
            if hi - lo > 40 {
                n += 1;
            }
        }
    }
    n
}
