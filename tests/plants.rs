//! Plants (SPEC §13): a twin described by a TOML file, named `twin:FILE.toml` where dynamics are
//! named and served by `pcm run-hw emulate --twin FILE.toml`.

use assert_cmd::Command;
use pcm_core::{Dynamics, Position, Pressures};
use pcm_hw::config::HwConfig;
use pcm_hw::device::Device;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn arms() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("arms")
}

#[test]
fn adapt_names_the_plant_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    for (text, field) in [
        ("bending_stiffness_nm2 = 0.0\n", "bending_stiffness_nm2"),
        ("muscle_gian = 0.9\n", "muscle_gian"),
    ] {
        std::fs::write(&bad, text).unwrap();
        let out = Command::cargo_bin("pcm")
            .unwrap()
            .current_dir(dir.path())
            .args(["adapt", "--init", "random", "--target", "0,80,740"])
            .args(["--dynamics", "twin:bad.toml", "--updates", "1"])
            .timeout(Duration::from_secs(60))
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("bad.toml") && err.contains(field), "{err}");
    }
}

/// `run-hw control --twin` judges the target on the plant that models the arm, before the policy
/// or the device is touched: (0, −200, 700) is reachable on the default twin, not on the stiff arm.
#[test]
fn run_hw_control_judges_reachability_on_the_given_plant() {
    let run = |twin: Option<PathBuf>| {
        let mut cmd = Command::cargo_bin("pcm").unwrap();
        cmd.args(["run-hw", "control", "--policy", "/no/such/policy"])
            .args(["--target", "0,-200,700"]);
        if let Some(t) = twin {
            cmd.arg("--twin").arg(t);
        }
        let out = cmd.timeout(Duration::from_secs(60)).output().unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let err = run(Some(arms().join("stiff.toml")));
    assert!(err.contains("not statically reachable"), "{err}");
    let err = run(None);
    assert!(
        !err.contains("not statically reachable") && err.contains("/no/such/policy"),
        "{err}"
    );
}

fn hw_toml(port: u16) -> String {
    format!(
        r#"
[limits]
max_kpa = [450.0, 450.0, 450.0, 450.0, 450.0, 450.0]
slew_kpa_per_cycle = 100.0

[watchdog]
tracker_stale_ms = 200
command_deadline_periods = 10
readback_tolerance_kpa = 400.0

[tracker]
bind = "127.0.0.1:{port}"

[control]
period_ms = 20.0
settle_periods = 2
"#
    )
}

/// The tip of a twin from `plant` (served as the emulator would: 20 ms period) after holding
/// `p` from rest for `n` periods, noise off.
fn held(plant: &pcm_twin::TwinConfig, hw: &HwConfig, p: &Pressures, n: usize) -> Position {
    let cfg = pcm_twin::TwinConfig {
        noise_mm: 0.0,
        ..plant.clone()
    };
    let mut twin = pcm_emu::twin_for_plant(hw, &cfg).unwrap();
    twin.reset(&[0.0; 6], 0).unwrap();
    for _ in 0..n {
        twin.step(p).unwrap();
    }
    twin.true_tip()
}

fn dist(a: &Position, b: &Position) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn the_emulator_serves_the_given_plant() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let text = hw_toml(port);
    std::fs::write(d.join("hw.toml"), &text).unwrap();

    // A plant whose control period contradicts the hardware config's is refused.
    std::fs::write(d.join("slow.toml"), "dt_s = 0.05\n").unwrap();
    let out = Command::cargo_bin("pcm")
        .unwrap()
        .current_dir(d)
        .args([
            "run-hw",
            "emulate",
            "--config",
            "hw.toml",
            "--twin",
            "slow.toml",
        ])
        .args(["--duration-s", "1", "--log", "e.mcap"])
        .timeout(Duration::from_secs(30))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("slow.toml") && err.contains("dt_s"), "{err}");

    let stiff = arms().join("stiff.toml");
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("pcm"))
        .current_dir(d)
        .args(["run-hw", "emulate", "--config", "hw.toml", "--twin"])
        .arg(&stiff)
        .args(["--duration-s", "60", "--log", "emu.mcap"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    struct Kill(std::process::Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut reader = BufReader::new(child.stdout.take().unwrap());
    let _child = Kill(child);
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    let pty = line
        .strip_prefix("pty: ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .trim()
        .to_owned();

    let mut hw = HwConfig::from_toml_str(&text, "hw.toml").unwrap();
    hw.serial.port = pty;
    let mut dev = Device::open(&hw, None).unwrap();
    dev.configure().unwrap();
    let start = Instant::now();
    while let Err(e) = dev.arm() {
        assert!(start.elapsed() < Duration::from_secs(10), "cannot arm: {e}");
        std::thread::sleep(Duration::from_millis(20));
        let _ = dev.cycle(None);
    }
    // Bend both sections towards +y and hold 2.4 s (lag, hysteresis and mechanics settle).
    let p: Pressures = [300.0, 0.0, 0.0, 300.0, 0.0, 0.0];
    let mut tips = Vec::new();
    for i in 0..120 {
        dev.pace();
        let r = dev.cycle(Some(&p));
        assert!(r.new_fault.is_none(), "{:?}", r.new_fault);
        if i >= 100 {
            tips.push(r.position.expect("a fresh tracker position"));
        }
    }
    drop(dev.close());
    let n = tips.len() as f64;
    let emu: Position = [0, 1, 2].map(|k| tips.iter().map(|t| t[k]).sum::<f64>() / n);

    let plant = pcm_twin::TwinConfig::load(&stiff).unwrap();
    let expected = held(&plant, &hw, &p, 200);
    let nominal = held(&pcm_twin::TwinConfig::default(), &hw, &p, 200);
    // Noise 0.5 mm per axis, averaged over 20 frames; the tracker datagram lags a period.
    assert!(
        dist(&emu, &expected) < 2.0,
        "emulated {emu:?}, the plant's twin {expected:?}"
    );
    assert!(
        dist(&emu, &nominal) > 30.0,
        "emulated {emu:?}, the default twin {nominal:?}"
    );
}

/// `pcm babble --twin FILE` babbles on the plant (W1's first step): its dataset is the plant's
/// babbling, row for row, not the default twin's; a plant given twice is an error.
#[test]
fn babble_runs_on_the_plant_it_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let stiff = arms().join("stiff.toml");
    let babble = |out: &str, twin: Option<&Path>| {
        let mut cmd = Command::cargo_bin("pcm").unwrap();
        cmd.current_dir(d).args([
            "babble",
            "--out",
            out,
            "--samples",
            "300",
            "--seed",
            "4",
            "--json",
        ]);
        if let Some(t) = twin {
            cmd.arg("--twin").arg(t);
        }
        cmd.timeout(Duration::from_secs(60)).assert().success();
        pcm_data::Dataset::read_csv(&d.join(out)).unwrap()
    };
    let on_plant = babble("stiff.csv", Some(&stiff));
    let on_default = babble("default.csv", None);
    // The same commands (the babbling sequence depends on the seed only) ...
    assert_eq!(on_plant.u, on_default.u);
    // ... and the plant's positions: the library's babbling on the TOML twin, within the CSV's
    // rounding, and measurably not the default twin's.
    let mut twin = pcm_twin::Twin::new(pcm_twin::TwinConfig::load(&stiff).unwrap()).unwrap();
    let cfg = pcm_twin::babble::BabbleConfig {
        samples: 300,
        ..Default::default()
    };
    let truth = pcm_twin::babble::babble(&mut twin, &cfg, 4, |_| {}).unwrap();
    let gap = |a: &pcm_data::Dataset, b: &pcm_data::Dataset| {
        a.x.iter()
            .zip(&b.x)
            .flat_map(|(p, q)| p.iter().zip(q).map(|(u, v)| (u - v).abs()))
            .fold(0.0f64, f64::max)
    };
    assert!(gap(&on_plant, &truth) < 1e-3, "{}", gap(&on_plant, &truth));
    assert!(
        gap(&on_plant, &on_default) > 10.0,
        "{}",
        gap(&on_plant, &on_default)
    );

    std::fs::write(d.join("b.toml"), "[twin]\nnoise_mm = 0.0\n").unwrap();
    let out = Command::cargo_bin("pcm")
        .unwrap()
        .current_dir(d)
        .args([
            "babble",
            "--out",
            "x.csv",
            "--samples",
            "50",
            "--config",
            "b.toml",
        ])
        .arg("--twin")
        .arg(&stiff)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("give one"));
}
