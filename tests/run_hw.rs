//! End-to-end tests of `pcm run-hw` against `pcm run-hw emulate`, over a real pseudo-terminal
//! and loopback UDP: check, babble (a training set for `pcm train-dynamics`), control with a
//! policy file, a fault
//! through the binary, and stop signals (Ctrl-C, SIGTERM, SIGHUP, one or two). The emulator's record of every set-point frame it received is
//! checked independently: nothing outside [min, max], no change beyond the slew limit (the safe
//! frame excepted).

use assert_cmd::Command;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const MAX_KPA: f64 = 450.0;
const SLEW_KPA: f64 = 40.0;

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A hardware config for fast tests: 20 ms period, short timeouts, a free tracker port.
fn write_config(dir: &Path) -> PathBuf {
    let port = free_udp_port();
    let text = format!(
        r#"
[bus]
request_timeout_ms = 30
retries = 2

[limits]
max_kpa = [{MAX_KPA}, {MAX_KPA}, {MAX_KPA}, {MAX_KPA}, {MAX_KPA}, {MAX_KPA}]
slew_kpa_per_cycle = {SLEW_KPA}

[watchdog]
tracker_stale_ms = 200
# These tests run the CLI (debug builds, several emulators at once on 2 cores); the command
# deadline's timing is the fault matrix's job (crates/pcm-hw/tests), so leave room here for a
# descheduled process between arming and its first command.
command_deadline_periods = 10
readback_tolerance_kpa = 400.0

[module_watchdog]
timeout_ms = 200

[tracker]
bind = "127.0.0.1:{port}"

[control]
period_ms = 20.0
settle_periods = 2
"#
    );
    let path = dir.join("hw.toml");
    std::fs::write(&path, text).unwrap();
    path
}

struct Emu {
    child: Child,
    /// Kept open: the emulator prints its summary here when it stops.
    _stdout: BufReader<std::process::ChildStdout>,
    pty: String,
    record: PathBuf,
}

impl Drop for Emu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn pcm_bin() -> PathBuf {
    assert_cmd::cargo::cargo_bin("pcm")
}

fn start_emulator(dir: &Path, cfg: &Path, extra: &[&str]) -> Emu {
    let record = dir.join(format!("rec-{}.jsonl", extra.len()));
    let mut child = std::process::Command::new(pcm_bin())
        .current_dir(dir)
        .args(["run-hw", "emulate", "--config"])
        .arg(cfg)
        .arg("--record")
        .arg(&record)
        .args(["--duration-s", "60", "--log", "emu.mcap"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut line = String::new();
    let mut reader = BufReader::new(stdout);
    reader.read_line(&mut line).unwrap();
    let pty = line
        .strip_prefix("pty: ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .trim()
        .to_owned();
    Emu {
        child,
        _stdout: reader,
        pty,
        record,
    }
}

fn run_hw(dir: &Path, cfg: &Path, emu: &Emu, args: &[&str]) -> Command {
    let mut cmd = Command::cargo_bin("pcm").unwrap();
    cmd.current_dir(dir)
        .arg("run-hw")
        .args(args)
        .arg("--config")
        .arg(cfg)
        .args(["--port", &emu.pty])
        .timeout(Duration::from_secs(60));
    cmd
}

/// The emulator's record, checked against the limits written in the config above.
fn check_record(path: &Path) -> Vec<[u16; 6]> {
    // counts = kPa · 10000/600 (the default scaling).
    let cpk = 10_000.0 / 600.0;
    let text = std::fs::read_to_string(path).unwrap();
    let mut frames = Vec::new();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let regs: Vec<u16> = v["registers"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_u64().unwrap() as u16)
            .collect();
        frames.push(<[u16; 6]>::try_from(regs).unwrap());
    }
    let mut prev = [0u16; 6];
    for f in &frames {
        if *f != [0; 6] {
            for i in 0..6 {
                let kpa = f64::from(f[i]) / cpk;
                let step = (f64::from(f[i]) - f64::from(prev[i])).abs() / cpk;
                assert!(kpa <= MAX_KPA + 1e-9, "channel {i} at {kpa} kPa");
                assert!(step <= SLEW_KPA + 1e-9, "channel {i} stepped {step} kPa");
            }
        }
        prev = *f;
    }
    frames
}

fn safety_reasons(log: &Path) -> Vec<(String, String)> {
    let file = pcm_log::LogFile::open(log).unwrap();
    file.messages()
        .filter_map(|m| m.ok())
        .filter(|m| m.topic() == "/pcm/safety")
        .map(|m| {
            let v = m.json().unwrap();
            (
                v["kind"].as_str().unwrap().to_owned(),
                v["reason"].as_str().unwrap().to_owned(),
            )
        })
        .collect()
}

fn wait_for_frames(record: &Path, n: usize) {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        let count = std::fs::read_to_string(record).map_or(0, |t| t.lines().count());
        if count >= n {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Wait (up to 5 s) until the emulator has written a vent frame as the last record line.
fn wait_for_vented(record: &Path) {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        let text = std::fs::read_to_string(record).unwrap_or_default();
        if text
            .lines()
            .last()
            .is_some_and(|l| l.contains("[0,0,0,0,0,0]"))
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A small policy saved as pcm-maml writes policies (into `dir/policy`) whose mean action is
/// +0.3 on every channel whatever it observes: +30 kPa a step (Δu_max 100 kPa), so every
/// episode pressurises the arm from its first step. (A fresh policy observing zero pressures
/// would command nothing, and the limit checks would check nothing.)
fn save_pressurising_policy(dir: &Path) -> pcm_maml::GaussianMlp<f32> {
    let arch = pcm_maml::Arch {
        obs_dim: 6,
        hidden: vec![8],
        act_dim: 6,
    };
    let mut pol = pcm_maml::GaussianMlp::<f32>::init(arch.clone(), -1.0, 5).unwrap();
    for (name, off, shape) in pol.blocks() {
        let n: usize = shape.iter().product();
        let v = match name.as_str() {
            "layers.1.weight" => 0.0,
            "layers.1.bias" => 0.3,
            _ => continue,
        };
        pol.params_mut()[off..off + n].fill(v);
    }
    let meta = pcm_maml::checkpoint::PolicyMeta::new(arch, 0, 5, serde_json::Value::Null);
    pcm_maml::checkpoint::save(&dir.join("policy"), &pol, &meta).unwrap();
    pol
}

#[test]
fn check_babble_and_control_against_the_emulator() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = write_config(d);
    let emu = start_emulator(d, &cfg, &[]);

    let out = run_hw(d, &cfg, &emu, &["check", "--json", "--log", "check.mcap"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["setpoints_kpa"].as_array().unwrap().len(), 6);
    assert_eq!(v["pressures_kpa"][0].as_f64().unwrap(), 0.0);
    assert!(v["position_mm"][2].as_f64().unwrap() > 800.0);

    run_hw(
        d,
        &cfg,
        &emu,
        &[
            "babble",
            "--samples",
            "120",
            "--seed",
            "3",
            "--out",
            "b.csv",
            "--log",
            "b.mcap",
        ],
    )
    .assert()
    .success();
    let ds = pcm_data::Dataset::read_csv(&d.join("b.csv")).unwrap();
    assert_eq!(ds.len(), 120);
    assert!(ds.u.iter().flatten().all(|p| (0.0..=MAX_KPA).contains(p)));
    assert!(ds.x.iter().flatten().all(|v| v.is_finite()));
    let log = pcm_log::LogFile::open(d.join("b.mcap")).unwrap();
    let summary = log.summary().unwrap();
    for topic in [
        "/pcm/command",
        "/pcm/pressure",
        "/pcm/position",
        "/hw/raw",
        "/pcm/safety",
    ] {
        assert!(
            summary.channel(topic).is_some_and(|c| c.messages > 0),
            "{topic} missing in the babble log"
        );
    }

    // The hardware babble log is a training set as it is.
    std::fs::write(d.join("td.toml"), "[train]\nhidden = 8\nbatch_size = 16\n").unwrap();
    let train = |data: &str, model: &str| -> serde_json::Value {
        let out = Command::cargo_bin("pcm")
            .unwrap()
            .current_dir(d)
            .args(["train-dynamics", "--data", data, "--out", model])
            // The emulator's 20 ms loop shares two cores with the rest of the suite: a late
            // cycle is the machine's, not the log reader's, and pcm-data's tests check the
            // uniformity rule itself. Only a pause beyond 20 periods fails here.
            .args(["--max-dt-deviation", "20"])
            .args([
                "--epochs",
                "1",
                "--threads",
                "1",
                "--config",
                "td.toml",
                "--json",
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(d.join(model).join("surrogate.safetensors").exists());
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let v = train("b.csv", "model");
    assert!(v["train"]["windows"].as_u64().unwrap() > 50);

    // So is its MCAP log (what a lab keeps): at least the CSV's rows, from the logged commands
    // after the safety filter and the tracker's positions.
    let w = train("b.mcap", "model-mcap");
    assert!(
        w["train"]["windows"].as_u64().unwrap() >= v["train"]["windows"].as_u64().unwrap(),
        "{w} vs {v}"
    );

    let pol = save_pressurising_policy(d);
    wait_for_vented(&emu.record); // the babbling run has ended and its frames are all recorded
    let before_control = check_record(&emu.record).len();
    let out = run_hw(
        d,
        &cfg,
        &emu,
        &[
            "control", "--policy", "policy", "--target", "0,80,740", "--json", "--log", "c.mcap",
        ],
    )
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["episodes"][0]["final_distance_mm"]
        .as_f64()
        .unwrap()
        .is_finite());
    assert!(v["stopped"].is_null());
    // The episode pressurised every muscle (so the limit and slew checks saw real commands).
    wait_for_vented(&emu.record);
    let control_frames = check_record(&emu.record);
    assert!(
        control_frames[before_control..]
            .iter()
            .any(|f| f.iter().all(|&c| c > 0)),
        "the control episode never pressurised the arm"
    );

    // Fine-tuning on the (emulated) arm: trajectories one after another, one update.
    let out = run_hw(
        d,
        &cfg,
        &emu,
        &[
            "finetune",
            "--method",
            "reinforce",
            "--policy",
            "policy",
            "--target",
            "0,80,740",
            "--out",
            "ft",
            "--updates",
            "1",
            "--trajectories",
            "3",
            "--json",
            "--log",
            "f.mcap",
        ],
    )
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["updates"].as_array().unwrap().len(), 2);
    // 3 trajectories and an evaluation per update, every one an `/episode` in the log.
    assert_eq!(v["episodes"], 8);
    let (tuned, _) = pcm_maml::checkpoint::load(&d.join("ft")).unwrap();
    assert_ne!(tuned.params(), pol.params());
    // The same update as `pcm adapt`, converge and stay: the best evaluated policy comes back,
    // with the exploration schedule's log-std of its update.
    let returned = v["returned_update"].as_u64().unwrap() as usize;
    let errs: Vec<f64> = v["updates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| {
            let e = &u["final_error_mm"];
            (0..3)
                .map(|k| e[k].as_f64().unwrap().abs())
                .fold(0.0, f64::max)
        })
        .collect();
    assert!(
        errs.iter().all(|&e| errs[returned] <= e),
        "{errs:?}, returned {returned}"
    );
    let want = pcm_maml::AdaptConfig::default().log_std_at(returned) as f32;
    let ls = &tuned.params()[tuned.log_std_offset()..];
    assert!(
        ls.iter().all(|&l| (l - want).abs() < 1e-6),
        "{ls:?} vs {want}"
    );

    // Both logs carry the arm's scene: the twin's static shape for the applied set-points every
    // control period, the measured tip's trail and the target, in metres.
    for log in ["c.mcap", "f.mcap"] {
        let file = pcm_log::LogFile::open(d.join(log)).unwrap();
        let mut scenes = 0;
        for m in file.messages() {
            let m = m.unwrap();
            if m.topic() != "/scene" {
                continue;
            }
            let u: pcm_log::SceneUpdate = serde_json::from_value(m.json().unwrap()).unwrap();
            let s2 = u.entity("section2").unwrap();
            assert_eq!(
                s2.meta("shape"),
                Some("twin static model for the applied pressures")
            );
            let tip = s2.lines[0].points.last().unwrap();
            assert!(tip.z > 0.5 && tip.z < 0.9, "{log}: tip {tip:?}");
            let target = &u.entity("target").unwrap().spheres[0].pose.position;
            assert!((target.y - 0.08).abs() < 1e-9, "{log}: {target:?}");
            scenes += 1;
        }
        assert!(scenes >= 10, "{log}: {scenes} scenes");
    }
    // The emulator's log (still being written: read up to its last flush) draws the plant's
    // static shape for the set-points it received.
    let emu_log = pcm_log::LogFile::open(d.join("emu.mcap")).unwrap();
    let emu_scenes = emu_log
        .messages()
        .map_while(Result::ok)
        .filter(|m| m.topic() == "/scene")
        .map(|m| serde_json::from_value::<pcm_log::SceneUpdate>(m.json().unwrap()).unwrap())
        .filter(|u| {
            u.entity("section1")
                .and_then(|e| e.meta("shape"))
                .is_some_and(|s| s.starts_with("emulated plant's static model"))
        })
        .count();
    assert!(emu_scenes >= 5, "{emu_scenes} scenes in the emulator's log");

    // Every run ended vented; nothing out of bounds was ever written.
    wait_for_vented(&emu.record);
    let frames = check_record(&emu.record);
    assert!(frames.len() > 120);
    assert_eq!(*frames.last().unwrap(), [0; 6]);
}

#[test]
fn a_silent_link_faults_vents_and_is_logged() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = write_config(d);
    let emu = start_emulator(d, &cfg, &["--fault-after-s", "1.0", "--drop"]);
    let out = run_hw(
        d,
        &cfg,
        &emu,
        &[
            "babble",
            "--samples",
            "2000",
            "--out",
            "b.csv",
            "--log",
            "b.mcap",
        ],
    )
    .output()
    .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("link") && err.contains("no valid reply"),
        "{err}"
    );
    assert!(!d.join("b.csv").exists());
    let reasons = safety_reasons(&d.join("b.mcap"));
    assert!(
        reasons
            .iter()
            .any(|(k, r)| k == "fault" && r.starts_with("link:")),
        "{reasons:?}"
    );
    check_record(&emu.record);
}

#[test]
fn ctrl_c_vents_and_is_logged() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = write_config(d);
    let emu = start_emulator(d, &cfg, &[]);
    let mut child = std::process::Command::new(pcm_bin())
        .current_dir(d)
        .args([
            "run-hw",
            "babble",
            "--samples",
            "5000",
            "--out",
            "b.csv",
            "--log",
            "b.mcap",
        ])
        .arg("--config")
        .arg(&cfg)
        .args(["--port", &emu.pty])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Let it babble for a while, then interrupt.
    wait_for_frames(&emu.record, 30);
    let status = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let start = Instant::now();
    let code = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "babble did not stop"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code.code(), Some(130), "128 + SIGINT");
    let reasons = safety_reasons(&d.join("b.mcap"));
    assert!(
        reasons
            .iter()
            .any(|(k, r)| k == "fault" && r.starts_with("interrupted")),
        "{reasons:?}"
    );
    assert!(
        reasons
            .iter()
            .any(|(_, r)| r.contains("verified by read-back")),
        "{reasons:?}"
    );
    wait_for_vented(&emu.record);
    let frames = check_record(&emu.record);
    assert_eq!(*frames.last().unwrap(), [0; 6]);
}

/// Run `pcm run-hw ARGS` in `dir`, expect failure, return stderr.
fn run_hw_fails(dir: &Path, args: &[&str]) -> String {
    let out = Command::cargo_bin("pcm")
        .unwrap()
        .current_dir(dir)
        .arg("run-hw")
        .args(args)
        .output()
        .unwrap();
    assert!(!out.status.success(), "{args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn bad_config_missing_port_and_bad_flags_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("bad.toml"), "[limits]\nslew_kpa_per_cycle = -1\n").unwrap();
    let err = run_hw_fails(d, &["check", "--config", "bad.toml"]);
    assert!(err.contains("limits.slew_kpa_per_cycle"), "{err}");
    let err = run_hw_fails(d, &["check", "--port", "/dev/nonexistent-pcm-port"]);
    assert!(err.contains("/dev/nonexistent-pcm-port"), "{err}");
    let err = run_hw_fails(d, &["control", "--policy", "nowhere", "--target", "0,80"]);
    assert!(err.contains("x,y,z"), "{err}");
    let err = run_hw_fails(d, &["check", "--period-ms", "0"]);
    assert!(err.contains("control.period_ms"), "{err}");
    let err = run_hw_fails(
        d,
        &["emulate", "--drift-mm-per-s", "NaN", "--duration-s", "1"],
    );
    assert!(err.contains("drift-mm-per-s"), "{err}");
}

// ---- Stop signals during an episode (SIGINT, SIGTERM, SIGHUP; pcm-signal) ----

/// The safe frame of [`write_config`] (its `limits.safe_kpa` are the defaults, all 0).
const SAFE: [u16; 6] = [0; 6];

/// Reply delay of the emulated module in these tests (ms): a slow module, so that venting and
/// verifying (two transactions, twice: after the fault and on close) takes well over the 30 ms
/// between two signals.
const SLOW_MODULE_MS: &str = "40";

/// [`write_config`] for a slow module ([`SLOW_MODULE_MS`]) with its own watchdog off: nothing
/// but pcm can vent the arm.
fn write_config_without_module_watchdog(dir: &Path) -> PathBuf {
    let path = write_config(dir);
    let text = std::fs::read_to_string(&path).unwrap();
    let changed = text
        .replace(
            "[module_watchdog]\n",
            "[module_watchdog]\nenabled = false\n",
        )
        .replace("request_timeout_ms = 30\n", "request_timeout_ms = 250\n");
    assert_eq!(changed.len(), text.len() + "enabled = false\n".len() + 1);
    std::fs::write(&path, changed).unwrap();
    path
}

/// The emulator's record once it stopped growing (the emulator writes it every 20 ms).
fn settled_record(record: &Path) -> Vec<[u16; 6]> {
    let start = Instant::now();
    let mut last = usize::MAX;
    loop {
        let n = std::fs::read_to_string(record).map_or(0, |t| t.len());
        if n == last || start.elapsed() > Duration::from_secs(10) {
            return check_record(record);
        }
        last = n;
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// What [`interrupt_control`] saw.
struct Stopped {
    status: std::process::ExitStatus,
    stderr: String,
    frames: Vec<[u16; 6]>,
    reasons: Vec<(String, String)>,
}

/// Run `pcm run-hw control` (many episodes, so it is still running when signalled) against an
/// emulator without a module watchdog; once the module has received a non-zero set-point frame,
/// send `signals` (`kill -s NAME`), 30 ms apart, and collect how it ended. Every wait has a
/// deadline; the process is killed (and the test fails) past it.
fn interrupt_control(signals: &[&str]) -> Stopped {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = write_config_without_module_watchdog(d);
    let emu = start_emulator(d, &cfg, &["--delay-ms", SLOW_MODULE_MS]);
    save_pressurising_policy(d);
    let err_path = d.join("control.stderr");
    let mut child = std::process::Command::new(pcm_bin())
        .current_dir(d)
        .args([
            "run-hw", "control", "--policy", "policy", "--target", "0,80,740",
        ])
        .args(["--episodes", "100000", "--log", "c.mcap", "--config"])
        .arg(&cfg)
        .args(["--port", &emu.pty])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    // Kills the child on every early return (a failed assertion included).
    struct KillOnDrop<'a>(&'a mut Child);
    impl Drop for KillOnDrop<'_> {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let guard = KillOnDrop(&mut child);
    let pid = guard.0.id().to_string();

    // An active episode: the module has been sent pressure (not only vent frames).
    let start = Instant::now();
    loop {
        let text = std::fs::read_to_string(&emu.record).unwrap_or_default();
        if text
            .lines()
            .any(|l| l.contains("\"registers\"") && !l.contains("[0,0,0,0,0,0]"))
        {
            break;
        }
        if let Some(s) = guard.0.try_wait().unwrap() {
            panic!(
                "control ended ({s}) before pressurising: {}",
                std::fs::read_to_string(&err_path).unwrap_or_default()
            );
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "no non-zero set-point frame within 30 s; record tail {:?}; stderr:\n{}",
            text.lines().rev().take(3).collect::<Vec<_>>(),
            std::fs::read_to_string(&err_path).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    for (i, sig) in signals.iter().enumerate() {
        if i > 0 {
            std::thread::sleep(Duration::from_millis(30));
        }
        // Not reaped yet, so the pid is still this process's (a zombie at worst).
        let ok = std::process::Command::new("kill")
            .args(["-s", sig, &pid])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -s {sig} {pid}");
    }
    let start = Instant::now();
    let status = loop {
        if let Some(s) = guard.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "control did not stop within 20 s of {signals:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    drop(guard);
    let stderr = std::fs::read_to_string(&err_path).unwrap();
    let frames = settled_record(&emu.record);
    let reasons = safety_reasons(&d.join("c.mcap"));
    Stopped {
        status,
        stderr,
        frames,
        reasons,
    }
}

/// The safety invariants after a stop by signal: the last frame the module received is the
/// safe one, the log records the interrupt and, after it, the vent verified by read-back (and
/// no unverified one), stderr names the first signal, and the exit status is 128 + its number.
fn assert_vented_and_verified(s: &Stopped, first: &str, code: i32) {
    assert!(
        s.frames.iter().any(|f| *f != SAFE),
        "never pressurised: {:?}",
        s.frames
    );
    assert_eq!(
        *s.frames.last().unwrap(),
        SAFE,
        "last frame the module received is not the safe one; stderr:\n{}",
        s.stderr
    );
    let at = s
        .reasons
        .iter()
        .position(|(k, r)| k == "fault" && r.starts_with("interrupted"))
        .unwrap_or_else(|| panic!("no interrupt fault logged: {:?}", s.reasons));
    assert!(
        s.reasons[at..]
            .iter()
            .any(|(_, r)| r.contains("verified by read-back")),
        "no verified vent after the interrupt: {:?}",
        s.reasons
    );
    assert!(
        !s.reasons.iter().any(|(_, r)| r.contains("NOT verified")),
        "{:?}",
        s.reasons
    );
    assert!(
        s.stderr
            .contains(&format!("stopped by {first} (exit status {code})")),
        "{}",
        s.stderr
    );
    assert_eq!(s.status.code(), Some(code), "stderr:\n{}", s.stderr);
}

/// Two signals 30 ms apart during an episode: every run vents, verifies and exits with 128 + the
/// first; and the second signal is deferred while the arm is vented, not obeyed. Whether it lands
/// in that window (the vent takes ≥ 4 slow transactions, ≥ 160 ms) depends on the scheduler, so
/// a run where it came after the exit is repeated (up to 3 runs), its invariants checked too.
fn assert_the_second_signal_waits_for_the_vent(signals: [&str; 2], first: &str, code: i32) {
    let second = format!("SIG{}", signals[1]);
    for run in 1..=3 {
        let s = interrupt_control(&signals);
        assert_vented_and_verified(&s, first, code);
        if s.stderr
            .contains(&format!("{second} again: the arm is being vented first"))
        {
            return;
        }
        eprintln!(
            "run {run}: {second} arrived after pcm had exited; again\n{}",
            s.stderr
        );
    }
    panic!("in 3 runs, {second} never arrived while the arm was being vented");
}

#[test]
fn two_sigints_during_an_episode_vent_verify_and_exit_130() {
    assert_the_second_signal_waits_for_the_vent(["INT", "INT"], "SIGINT", 130);
}

#[test]
fn two_sigterms_during_an_episode_vent_verify_and_exit_143() {
    assert_the_second_signal_waits_for_the_vent(["TERM", "TERM"], "SIGTERM", 143);
}

#[test]
fn sigint_then_sigterm_during_an_episode_vent_verify_and_exit_130() {
    assert_the_second_signal_waits_for_the_vent(["INT", "TERM"], "SIGINT", 130);
}

#[test]
fn a_sighup_during_an_episode_vents_verifies_and_exits_129() {
    let s = interrupt_control(&["HUP"]);
    assert_vented_and_verified(&s, "SIGHUP", 129);
}

/// The default fine-tuning method end to end on an emulated lab arm the policy never saw
/// (arms/stiff.toml: bending stiffness +30 %): a policy adapted on the default twin, then
/// target-shift rounds on the arm with the default twin as the model, interrupted by its budget
/// and resumed with a larger one. The arm's error fell, the resumed run continued the same
/// rounds, every episode and round is in the logs, and every frame the arm received stayed
/// within the limits.
#[test]
fn finetune_target_shift_on_a_stiff_arm_lowers_its_error_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let cfg = write_config(d);
    // Ten episodes with refits between them, next to the other emulator tests on 2 cores: give
    // a descheduled emulator longer to answer than the 30 ms of the signal tests.
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        text.replace("request_timeout_ms = 30", "request_timeout_ms = 150"),
    )
    .unwrap();
    let stiff = Path::new(env!("CARGO_MANIFEST_DIR")).join("arms/stiff.toml");
    let target = "0,80,740";
    let out = Command::cargo_bin("pcm")
        .unwrap()
        .current_dir(d)
        .args([
            "adapt",
            "--init",
            "random",
            "--dynamics",
            "twin",
            "--target",
            target,
        ])
        .args([
            "--updates",
            "30",
            "--json",
            "--log",
            "a.mcap",
            "--save",
            "policy",
        ])
        .timeout(Duration::from_secs(120))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let emu = start_emulator(d, &cfg, &["--twin", stiff.to_str().unwrap()]);
    let finetune = |extra: &[&str], log: &str| {
        let mut args = vec![
            "finetune",
            "--policy",
            "policy",
            "--surrogate",
            "twin",
            "--target",
            target,
            "--out",
            "ft",
            "--json",
            "--log",
            log,
        ];
        args.extend_from_slice(extra);
        let out = run_hw(d, &cfg, &emu, &args).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let first = finetune(&["--episodes", "3"], "f1.mcap");
    assert_eq!(first["method"], "target_shift");
    assert_eq!(first["episodes"], 3);
    assert!(d.join("ft/finetune-state.json").exists());
    let second = finetune(&["--resume", "--episodes", "10"], "f2.mcap");
    let rounds = second["rounds"].as_array().unwrap();
    assert!(rounds.len() > 3, "{second}");
    // The resumed run continued the first one's rounds.
    assert_eq!(&rounds[..3], first["rounds"].as_array().unwrap().as_slice());
    let err = |r: &serde_json::Value| r["max_abs_error_mm"].as_f64().unwrap();
    let start = err(&rounds[0]);
    let best = rounds.iter().map(err).fold(f64::INFINITY, f64::min);
    assert!(
        best < 0.5 * start && start > 3.0,
        "the arm's error fell from {start:.2} mm to only {best:.2} mm"
    );
    // The saved policy is the best round's.
    let b = second["best"]["round"].as_u64().unwrap() as usize;
    assert_eq!(err(&rounds[b]), best);
    let episodes_this_run = second["episodes_this_run"].as_u64().unwrap();
    assert_eq!(episodes_this_run, second["episodes"].as_u64().unwrap() - 3);
    let file = pcm_log::LogFile::open(d.join("f2.mcap")).unwrap();
    let (mut episodes, mut refits) = (0, 0);
    for m in file.messages() {
        let m = m.unwrap();
        match m.topic() {
            "/pcm/episode" => episodes += 1,
            "/train/metrics" => {
                let v = m.json().unwrap();
                if v.to_string().contains("target-shift") {
                    refits += 1;
                }
            }
            _ => {}
        }
    }
    assert_eq!(episodes as u64, episodes_this_run);
    assert_eq!(refits, rounds.len() - 3);
    wait_for_vented(&emu.record);
    check_record(&emu.record);
}
