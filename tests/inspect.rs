//! End-to-end tests of `pcm inspect` on files written by `pcm_log::Logger`: summary, JSON
//! lines, CSV, plots, bad input, and a writer killed with SIGKILL.

use assert_cmd::Command;
use pcm_log::{
    CommandMsg, Compression, EpisodeMsg, Logger, LoggerOptions, PositionMsg, PositionSource,
};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;

fn pcm() -> Command {
    Command::cargo_bin("pcm").expect("the pcm binary is built for integration tests")
}

/// A complete log: 100 commands and positions at 100 Hz, 2 episodes.
fn sample(dir: &Path, compression: Compression) -> PathBuf {
    let path = dir.join(format!("sample-{compression:?}.mcap"));
    let mut log = Logger::create(
        &path,
        LoggerOptions::default().with_compression(compression),
    )
    .expect("create");
    for k in 0..100u64 {
        let t = k * 10_000_000;
        let p = k as f64;
        log.command(
            t,
            &CommandMsg::filtered([p, 0., 0., 0., 0., f64::NAN], [p, 0., 0., 0., 0., 0.]),
        )
        .unwrap();
        log.position(
            t,
            &PositionMsg::new([p, 2.0 * p, 800.0], PositionSource::Twin),
        )
        .unwrap();
        if k % 50 == 49 {
            log.episode(
                t,
                &EpisodeMsg {
                    episode: k / 50,
                    task: None,
                    steps: 50,
                    ret: -p,
                    final_distance_mm: None,
                    final_error_mm: None,
                },
            )
            .unwrap();
        }
    }
    log.finish().unwrap();
    path
}

fn stdout_of(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn summary_lists_channels_counts_rates_and_status() {
    let dir = tempfile::tempdir().unwrap();
    for c in [Compression::None, Compression::Zstd, Compression::Lz4] {
        let path = sample(dir.path(), c);
        let text = stdout_of(pcm().arg("inspect").arg(&path));
        assert!(text.contains("status:    complete"), "{text}");
        let line = text
            .lines()
            .find(|l| l.starts_with("/pcm/command"))
            .expect(&text);
        assert!(
            line.contains("pcm.Command") && line.contains(" 100 ") && line.contains("100.00"),
            "{line}"
        );
        let json: Value =
            serde_json::from_str(&stdout_of(pcm().arg("inspect").arg(&path).arg("--json")))
                .unwrap();
        assert_eq!(json["status"]["status"], "complete");
        assert_eq!(json["messages"], 202);
        assert_eq!(json["channels"].as_array().unwrap().len(), 3);
        assert!((json["duration_s"].as_f64().unwrap() - 0.99).abs() < 1e-12);
    }
}

#[test]
fn topic_dump_csv_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let path = sample(dir.path(), Compression::Zstd);
    let lines = stdout_of(
        pcm()
            .arg("inspect")
            .arg(&path)
            .args(["--topic", "/pcm/command"]),
    );
    let msgs: Vec<Value> = lines
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(msgs.len(), 100);
    assert_eq!(msgs[3]["message"]["requested_kpa"][0], 3.0);
    assert_eq!(msgs[3]["message"]["requested_kpa"][5], "NaN");
    assert_eq!(msgs[3]["log_time"], 30_000_000);

    let csv =
        stdout_of(
            pcm()
                .arg("inspect")
                .arg(&path)
                .args(["--topic", "/pcm/position", "--csv"]),
        );
    let mut rows = csv.lines();
    assert_eq!(rows.next().unwrap(), "log_time_ns,t_s,source,valid,x,y,z");
    let rows: Vec<&str> = rows.collect();
    assert_eq!(rows.len(), 100);
    assert_eq!(rows[2], "20000000,0.020000000,twin,true,2.0,4.0,800.0");

    let out = dir.path().join("pos.csv");
    pcm()
        .arg("inspect")
        .arg(&path)
        .args(["--topic", "/pcm/position", "--csv", "-o"])
        .arg(&out)
        .assert()
        .success();
    assert_eq!(std::fs::read_to_string(&out).unwrap(), csv);

    for ext in ["svg", "png"] {
        let fig = dir.path().join(format!("fig.{ext}"));
        pcm()
            .arg("inspect")
            .arg(&path)
            .args(["--plot", "/pcm/position.x,/pcm/command.applied_kpa", "-o"])
            .arg(&fig)
            .assert()
            .success();
        let bytes = std::fs::read(&fig).unwrap();
        if ext == "png" {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        } else {
            assert!(String::from_utf8(bytes).unwrap().contains("<svg"));
        }
    }
}

#[test]
fn user_errors_are_clear_and_nonzero() {
    let dir = tempfile::tempdir().unwrap();
    let path = sample(dir.path(), Compression::Zstd);
    let fail = |args: &[&str]| {
        let out = pcm().arg("inspect").arg(&path).args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} succeeded");
        String::from_utf8(out.stderr).unwrap()
    };
    let e = fail(&["--topic", "/nope"]);
    assert!(
        e.contains("no topic \"/nope\"") && e.contains("/pcm/command"),
        "{e}"
    );
    let e = fail(&["--plot", "/pcm/position.w", "-o", "x.png"]);
    assert!(e.contains("no numeric field \"w\""), "{e}");
    let e = fail(&["--plot", "position.x", "-o", "x.png"]);
    assert!(e.contains("TOPIC.FIELD"), "{e}");
    let e = fail(&["--plot", "/pcm/position.x", "-o", "x.jpg"]);
    assert!(e.contains(".png or .svg"), "{e}");
}

/// Empty, random, truncated-header and corrupted files: a clear error and a non-zero exit,
/// never a panic.
#[test]
fn bad_files_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(sample(dir.path(), Compression::Zstd)).unwrap();
    let mut random = vec![0u8; 4096];
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for b in random.iter_mut() {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        *b = x as u8;
    }
    let mut random_after_magic = good[..8].to_vec();
    random_after_magic.extend_from_slice(&random);
    // Flip a byte in the middle of the first chunk's compressed data.
    let mut corrupt = good.clone();
    let chunk = find_chunk(&good);
    let len = u64::from_le_bytes(good[chunk + 1..chunk + 9].try_into().unwrap()) as usize;
    corrupt[chunk + 9 + len / 2 + 20] ^= 0xff;
    let mut bad_length = good.clone();
    bad_length[chunk + 9 + 16] ^= 0x10; // uncompressed size
    let cases: [(&str, Vec<u8>, &str); 6] = [
        ("empty", Vec::new(), "empty"),
        ("random", random, "not an MCAP file"),
        ("random_after_magic", random_after_magic, "corrupt"),
        (
            "truncated_header",
            good[..14].to_vec(),
            "truncated MCAP header",
        ),
        ("corrupt_chunk", corrupt, "corrupt chunk"),
        ("bad_chunk_length", bad_length, "corrupt chunk"),
    ];
    for (name, bytes, expect) in cases {
        let path = dir.path().join(format!("{name}.mcap"));
        std::fs::write(&path, bytes).unwrap();
        let out = pcm().arg("inspect").arg(&path).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: exit 0");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(
            err.contains("error:") && err.contains(expect),
            "{name}: {err}"
        );
        assert!(err.contains(&*path.display().to_string()), "{name}: {err}");
    }
}

fn find_chunk(data: &[u8]) -> usize {
    let mut pos = 8;
    loop {
        let len = u64::from_le_bytes(data[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if data[pos] == 0x06 {
            return pos;
        }
        pos += 9 + len;
    }
}

const CHILD_ENV: &str = "PCM_INSPECT_TEST_CRASH_CHILD";

/// The writer side of the crash test: log forever, printing `flushed N` after each flush.
fn crash_child(path: &str) -> ! {
    let mut log = Logger::create(path, LoggerOptions::default()).expect("create");
    let mut k: u64 = 0;
    loop {
        let t = k * 1_000_000;
        log.command(t, &CommandMsg::unfiltered([k as f64; 6]))
            .expect("log");
        log.position(
            t,
            &PositionMsg::new([0.0, 0.0, k as f64], PositionSource::Twin),
        )
        .expect("log");
        k += 1;
        if k.is_multiple_of(250) {
            log.flush().expect("flush");
            println!("flushed {}", log.stats().messages);
        }
        if k.is_multiple_of(50) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
}

/// SIGKILL a writer mid-run: `pcm inspect` recovers at least every message written before the
/// last flush the writer reported, and says the file was cut off.
#[test]
fn sigkilled_writer_leaves_a_recoverable_file() {
    if let Ok(path) = std::env::var(CHILD_ENV) {
        crash_child(&path);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crash.mcap");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "sigkilled_writer_leaves_a_recoverable_file",
            "--nocapture",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut flushed = 0u64;
    for line in BufReader::new(stdout).lines() {
        let line = line.unwrap();
        if let Some(n) = line.strip_prefix("flushed ") {
            flushed = n.trim().parse().unwrap();
            if flushed >= 5000 {
                break;
            }
        }
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    assert!(flushed >= 5000, "the writer stopped early");

    let json: Value =
        serde_json::from_str(&stdout_of(pcm().arg("inspect").arg(&path).arg("--json"))).unwrap();
    assert_eq!(json["status"]["status"], "cut_off", "{json}");
    let recovered = json["messages"].as_u64().unwrap();
    assert!(
        recovered >= flushed,
        "recovered {recovered} < flushed {flushed}"
    );
    let text = stdout_of(pcm().arg("inspect").arg(&path));
    assert!(text.contains("CUT OFF at byte"), "{text}");
    // The recovered messages can be dumped, and --require-complete fails.
    let lines = stdout_of(
        pcm()
            .arg("inspect")
            .arg(&path)
            .args(["--topic", "/pcm/position"]),
    );
    assert!(lines.lines().count() as u64 >= flushed / 2);
    pcm()
        .arg("inspect")
        .arg(&path)
        .arg("--require-complete")
        .assert()
        .failure();
}

/// `pcm adapt` on the twin writes the arm's scene; `pcm inspect --scene` renders it at one time
/// and at a strip of times into non-empty PNGs, and refuses a bad `--at` clearly.
#[test]
fn scene_renders_to_png_and_bad_times_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let log = d.join("adapt.mcap");
    pcm()
        .args([
            "adapt",
            "--init",
            "random",
            "--target",
            "0,80,740",
            "--updates",
            "1",
        ])
        .arg("--log")
        .arg(&log)
        .assert()
        .success();
    let summary = stdout_of(pcm().arg("inspect").arg(&log));
    assert!(
        summary.contains("/scene") && summary.contains("foxglove.SceneUpdate"),
        "{summary}"
    );
    assert!(
        summary.contains("/tf") && summary.contains("foxglove.FrameTransform"),
        "{summary}"
    );
    for (name, at) in [
        ("last.png", None),
        ("one.png", Some("0.5")),
        ("strip.png", Some("0,0.3,0.6")),
    ] {
        let png = d.join(name);
        let mut cmd = pcm();
        cmd.arg("inspect")
            .arg(&log)
            .arg("--scene")
            .arg("-o")
            .arg(&png);
        if let Some(at) = at {
            cmd.args(["--at", at]);
        }
        cmd.assert().success();
        let bytes = std::fs::read(&png).unwrap();
        assert!(bytes.len() > 10_000, "{name}: {} bytes", bytes.len());
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name} is not a PNG");
    }
    // A strip is wider than one frame.
    let w = |name: &str| {
        let b = std::fs::read(d.join(name)).unwrap();
        u32::from_be_bytes([b[16], b[17], b[18], b[19]])
    };
    assert_eq!(w("strip.png"), 3 * w("one.png"));
    for (at, want) in [
        ("abc", "\"abc\" is not a time"),
        ("0.1,-1", "\"-1\" is not a time"),
        ("NaN", "\"NaN\" is not a time"),
        ("1e9", "after the log's end"),
    ] {
        let out = pcm()
            .arg("inspect")
            .arg(&log)
            .args(["--scene", "-o"])
            .arg(d.join("bad.png"))
            .args(["--at", at])
            .output()
            .unwrap();
        assert!(!out.status.success(), "--at {at} succeeded");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "--at {at}: {err}");
    }
    assert!(!d.join("bad.png").exists(), "a failed render left a file");
    // A log without a scene.
    let plain = sample(d, Compression::Zstd);
    let out = pcm()
        .arg("inspect")
        .arg(&plain)
        .args(["--scene", "-o"])
        .arg(d.join("none.png"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/scene"));
}
