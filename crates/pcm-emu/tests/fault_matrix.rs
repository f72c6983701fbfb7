//! The fault matrix (SPEC §10, issue acceptance): the driver against the emulated device over a
//! real pseudo-terminal, one test per fault. For each: the safe state within the fault's
//! detection time plus at most 2 control periods, the emulated valves vented (read from the
//! emulator's registers), the fault and its reason in the MCAP log, and — from the frames the
//! emulator received — no set-point outside [min, max] and no change beyond the slew limit
//! (the safe frame itself excepted: the valves go to it at once).

use pcm_core::Dynamics;
use pcm_emu::{twin_for, Emulator, Faults, SetpointFrame};
use pcm_hw::config::{HwConfig, RegisterKind, WriteFunction};
use pcm_hw::device::Device;
use pcm_hw::rtu::ExceptionCode;
use pcm_hw::supervisor::{FaultKind, SafetyState};
use pcm_hw::tracker::UdpTracker;
use pcm_hw::transport::open_serial;
use pcm_log::{LogFile, Logger, LoggerOptions};
use std::path::PathBuf;
use std::time::Duration;

const PERIOD_MS: f64 = 20.0;

fn test_config() -> HwConfig {
    let mut c = HwConfig::default();
    c.control.period_ms = PERIOD_MS;
    c.control.settle_periods = 3;
    // Generous for a loaded 2-core machine; fault budgets below count cycles, not time.
    c.bus.request_timeout_ms = 50;
    c.bus.retries = 2;
    c.limits.min_kpa = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    c.limits.max_kpa = [400.0, 450.0, 500.0, 400.0, 450.0, 500.0];
    c.limits.slew_kpa_per_cycle = 25.0;
    c.watchdog.command_deadline_periods = 3;
    c.watchdog.tracker_stale_ms = 250;
    c.watchdog.readback_tolerance_kpa = 200.0;
    c.watchdog.readback_periods = 3;
    c.watchdog.workspace_min_mm = [-60.0, -60.0, 600.0];
    c.watchdog.workspace_max_mm = [60.0, 60.0, 900.0];
    c.module_watchdog.timeout_ms = 150;
    c.validate().unwrap();
    c
}

/// The tests share two cores with everything else: run one rig at a time so the emulator's
/// thread gets the CPU when it must answer.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

struct Rig {
    _one_at_a_time: std::sync::MutexGuard<'static, ()>,
    cfg: HwConfig,
    emu: Emulator,
    dev: Device,
    log_path: PathBuf,
    _dir: tempfile::TempDir,
}

fn period() -> Duration {
    Duration::from_secs_f64(PERIOD_MS / 1e3)
}

fn rig(mut cfg: HwConfig) -> Rig {
    let guard = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let tracker = UdpTracker::bind("127.0.0.1:0", cfg.tracker.format).unwrap();
    let twin = twin_for(&cfg).unwrap();
    let emu = Emulator::start(&cfg, twin, 1, Some(tracker.local_addr().unwrap())).unwrap();
    cfg.serial.port = emu.port_path().to_owned();
    let port = open_serial(&cfg.serial).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let log_path = dir.path().join("run.mcap");
    let log = Logger::create(&log_path, LoggerOptions::realtime()).unwrap();
    let mut dev = Device::with_transport(&cfg, port, tracker, Some(log));
    dev.configure().unwrap();
    // Arm as soon as the first tracker frames are in.
    let mut tries = 0;
    while let Err(e) = dev.arm() {
        tries += 1;
        assert!(tries < 50, "cannot arm: {e}");
        std::thread::sleep(period());
    }
    Rig {
        _one_at_a_time: guard,
        cfg,
        emu,
        dev,
        log_path,
        _dir: dir,
    }
}

/// Run `n` normal cycles towards 150 kPa on every channel (slew-limited), none faulting.
fn run_normal(r: &mut Rig, n: usize) {
    for _ in 0..n {
        r.dev.pace();
        let rep = r.dev.cycle(Some(&[150.0; 6]));
        assert_eq!(rep.state, SafetyState::Armed, "{rep:?}");
    }
}

/// Cycles (with `cmd`) until a fault latches; returns how many it took.
fn cycles_to_fault(r: &mut Rig, max: usize, cmd: Option<[f64; 6]>) -> usize {
    for k in 1..=max {
        r.dev.pace();
        let rep = r.dev.cycle(cmd.as_ref());
        if let SafetyState::Faulted(_) = rep.state {
            assert!(rep.new_fault.is_some());
            // The frame the device reports is the safe frame.
            assert_eq!(rep.applied, r.cfg.limits.safe_kpa);
            return k;
        }
    }
    panic!("no fault within {max} cycles: {:?}", r.dev.state());
}

/// Independent check of what the emulator received: counts for [min, max] and the slew bound
/// computed here from the config, not with the driver's code.
fn check_frames(cfg: &HwConfig, frames: &[SetpointFrame]) {
    let sc = &cfg.setpoints.scaling;
    let cpk = (f64::from(sc.counts_at_full) - f64::from(sc.counts_at_zero)) / sc.full_kpa;
    let safe: Vec<u16> = cfg
        .limits
        .safe_kpa
        .iter()
        .map(|p| (f64::from(sc.counts_at_zero) + p * cpk).round() as u16)
        .collect();
    assert!(frames.len() > 3, "too few frames: {}", frames.len());
    let mut prev: Vec<u16> = safe.clone();
    for f in frames {
        if f.registers[..] != safe[..] {
            for (i, (&c, &q)) in f.registers.iter().zip(&prev).enumerate() {
                let kpa = (f64::from(c) - f64::from(sc.counts_at_zero)) / cpk;
                assert!(
                    kpa >= cfg.limits.min_kpa[i] - 1e-9 && kpa <= cfg.limits.max_kpa[i] + 1e-9,
                    "channel {i}: {kpa} kPa outside limits at t={}",
                    f.t_s
                );
                let prev_kpa = (f64::from(q) - f64::from(sc.counts_at_zero)) / cpk;
                assert!(
                    (kpa - prev_kpa).abs() <= cfg.limits.slew_kpa_per_cycle + 1e-9,
                    "channel {i}: step {prev_kpa} → {kpa} kPa beyond the slew limit at t={}",
                    f.t_s
                );
            }
        }
        prev = f.registers.to_vec();
    }
}

/// The emulated valves are at the safe values, allowing for the module watchdog when the link
/// itself is broken.
fn assert_vented(r: &Rig, via_module_watchdog: bool) {
    let safe = r
        .cfg
        .limits
        .safe_kpa
        .map(|p| r.cfg.setpoints.scaling.encode(p));
    if via_module_watchdog {
        // The module's own watchdog (the emulator's timer thread) vents after its timeout. On
        // a loaded machine that thread can be descheduled, so poll for it with a generous
        // deadline instead of sleeping a fixed time: what is asserted is that it vents.
        let timeout = Duration::from_millis(u64::from(r.cfg.module_watchdog.timeout_ms));
        let deadline = std::time::Instant::now() + timeout + Duration::from_secs(3);
        while r.emu.setpoint_registers(&r.cfg) != safe && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    assert_eq!(r.emu.setpoint_registers(&r.cfg), safe, "valves not vented");
}

/// Finish the log and find the fault with `kind` and a reason in `/pcm/safety`; `/hw/raw` and
/// `/pcm/command` must hold frames too.
fn assert_logged(r: &mut Rig, kind: FaultKind) {
    let mut log = r.dev.take_logger().unwrap();
    log.finish().unwrap();
    let file = LogFile::open(&r.log_path).unwrap();
    let mut faults = Vec::new();
    let (mut raw, mut commands) = (0, 0);
    for m in file.messages() {
        let m = m.unwrap();
        match m.topic() {
            "/pcm/safety" => {
                let v = m.json().unwrap();
                if v["kind"] == "fault" {
                    faults.push(v["reason"].as_str().unwrap().to_owned());
                }
            }
            "/hw/raw" => raw += 1,
            "/pcm/command" => commands += 1,
            _ => {}
        }
    }
    assert!(raw > 0 && commands > 0, "raw {raw}, commands {commands}");
    assert!(
        faults
            .iter()
            .any(|f| f.starts_with(kind.name()) && f.len() > kind.name().len() + 5),
        "no {} fault with a reason in {faults:?}",
        kind.name()
    );
}

fn fault_kind(r: &Rig) -> FaultKind {
    match r.dev.state() {
        SafetyState::Faulted(f) => f.kind,
        other => panic!("not faulted: {other:?}"),
    }
}

/// The whole check for a fault injected through the emulator.
fn injected(faults: Faults, budget: usize, kind: FaultKind, via_module_watchdog: bool) {
    let mut r = rig(test_config());
    run_normal(&mut r, 8);
    r.emu.set_faults(faults);
    let n = cycles_to_fault(&mut r, budget, Some([150.0; 6]));
    assert!(n <= budget, "took {n} cycles");
    assert_eq!(fault_kind(&r), kind);
    assert_vented(&r, via_module_watchdog);
    // Nothing re-arms by itself: later cycles keep sending the safe frame.
    r.emu.set_faults(Faults::default());
    std::thread::sleep(period() * 2);
    let rep = r.dev.cycle(Some(&[150.0; 6]));
    assert!(matches!(rep.state, SafetyState::Faulted(_)));
    assert_logged(&mut r, kind);
    check_frames(&r.cfg, &r.emu.received());
}

#[test]
fn normal_operation_follows_commands_inside_the_limits() {
    let mut r = rig(test_config());
    run_normal(&mut r, 12);
    let regs = r.emu.setpoint_registers(&r.cfg);
    // 150 kPa reached after 7 cycles of at most 25 kPa.
    assert_eq!(regs, [2500; 6]);
    let rep = r.dev.cycle(Some(&[1e9; 6]));
    // One slew step: ⌊25 kPa · 10000/600⌋ = 416 counts.
    assert_eq!(rep.registers, [2916; 6]);
    assert!(rep.applied.iter().all(|p| (p - 174.96).abs() < 1e-9));
    assert!(rep.pressures.is_some() && rep.position.is_some());
    r.dev.disarm();
    assert_eq!(r.emu.setpoint_registers(&r.cfg), [0; 6]);
    check_frames(&r.cfg, &r.emu.received());
    assert!(r.dev.bus_stats().requests > 20);
}

#[test]
fn link_silent() {
    let f = Faults {
        drop_replies: true,
        ..Faults::default()
    };
    injected(f, 2, FaultKind::Link, true);
}

#[test]
fn reply_corrupted() {
    let f = Faults {
        corrupt: true,
        ..Faults::default()
    };
    injected(f, 2, FaultKind::Link, false);
}

#[test]
fn exception_reply() {
    let f = Faults {
        exception: Some(ExceptionCode::ServerDeviceFailure),
        ..Faults::default()
    };
    injected(f, 2, FaultKind::Exception, true);
}

#[test]
fn port_gone() {
    let f = Faults {
        disconnect: true,
        ..Faults::default()
    };
    injected(f, 3, FaultKind::Link, true);
}

#[test]
fn tracker_stale() {
    let f = Faults {
        silent_tracker: true,
        ..Faults::default()
    };
    // Detection after 250 ms = 12.5 periods, then ≤ 2 periods.
    injected(f, 13 + 2, FaultKind::TrackerStale, false);
}

#[test]
fn tracker_frozen() {
    let f = Faults {
        frozen_tracker: true,
        ..Faults::default()
    };
    injected(f, 13 + 2, FaultKind::TrackerStale, false);
}

#[test]
fn tracker_invalid() {
    let f = Faults {
        invalid_tracker: true,
        ..Faults::default()
    };
    injected(f, 2, FaultKind::TrackerInvalid, false);
}

#[test]
fn tracker_nan() {
    let f = Faults {
        nan_tracker: true,
        ..Faults::default()
    };
    injected(f, 2, FaultKind::TrackerInvalid, false);
}

#[test]
fn position_outside_the_workspace() {
    let f = Faults {
        drift_mm_per_s: 4000.0,
        ..Faults::default()
    };
    // 80 mm per period: out of the ±60 mm box after one or two tracker frames.
    injected(f, 2 + 2, FaultKind::Workspace, false);
}

#[test]
fn pressure_readback_mismatch() {
    let f = Faults {
        pressure_offset_kpa: 400.0,
        ..Faults::default()
    };
    // Detection after 3 periods of disagreement (plus the sensor's one-period lag), then ≤ 2.
    injected(f, 4 + 2, FaultKind::PressureMismatch, false);
}

#[test]
fn non_finite_commands_from_the_policy() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut r = rig(test_config());
        run_normal(&mut r, 5);
        let n = cycles_to_fault(&mut r, 1, Some([100.0, bad, 100.0, 100.0, 100.0, 100.0]));
        assert_eq!(n, 1);
        assert_eq!(fault_kind(&r), FaultKind::NonFiniteCommand);
        assert_vented(&r, false);
        assert_logged(&mut r, FaultKind::NonFiniteCommand);
        check_frames(&r.cfg, &r.emu.received());
    }
}

#[test]
fn command_deadline_missed() {
    let mut r = rig(test_config());
    run_normal(&mut r, 5);
    // The policy stalls: cycles run without new commands.
    let n = cycles_to_fault(&mut r, 3 + 2, None);
    assert!(n <= 5);
    assert_eq!(fault_kind(&r), FaultKind::CommandDeadline);
    assert_vented(&r, false);
    assert_logged(&mut r, FaultKind::CommandDeadline);
    check_frames(&r.cfg, &r.emu.received());
}

#[test]
fn drop_while_armed_vents() {
    let mut r = rig(test_config());
    run_normal(&mut r, 5);
    let emu_regs_before = r.emu.setpoint_registers(&r.cfg);
    assert_ne!(emu_regs_before, [0; 6]);
    let Rig {
        cfg,
        emu,
        dev,
        _one_at_a_time,
        ..
    } = r;
    drop(dev);
    assert_eq!(emu.setpoint_registers(&cfg), [0; 6]);
}

#[test]
fn arming_needs_configuration_and_a_healthy_tracker() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut cfg = test_config();
    let tracker = UdpTracker::bind("127.0.0.1:0", cfg.tracker.format).unwrap();
    let twin = twin_for(&cfg).unwrap();
    // The tracker stream goes elsewhere: no frames reach the device.
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let emu = Emulator::start(&cfg, twin, 1, Some(sink.local_addr().unwrap())).unwrap();
    cfg.serial.port = emu.port_path().to_owned();
    let port = open_serial(&cfg.serial).unwrap();
    let mut dev = Device::with_transport(&cfg, port, tracker, None);
    assert!(dev
        .arm()
        .unwrap_err()
        .to_string()
        .contains("not configured"));
    dev.configure().unwrap();
    assert!(dev.arm().unwrap_err().to_string().contains("tracker"));
    assert!(dev.step(&[0.0; 6]).is_err());
}

#[test]
fn single_register_writes_and_holding_sensors_work_too() {
    let mut cfg = test_config();
    cfg.setpoints.write = WriteFunction::WriteSingle;
    cfg.sensors.kind = RegisterKind::Holding;
    cfg.sensors.start_register = 0x0200;
    let mut r = rig(cfg);
    run_normal(&mut r, 3);
    assert_eq!(r.emu.setpoint_registers(&r.cfg), [3 * 416; 6]);
    // Through the Dynamics interface.
    let pos = r.dev.step(&[50.0; 6]).unwrap();
    assert!(pos.iter().all(|v| v.is_finite()));
    assert!((r.dev.dt() - 0.02).abs() < 1e-12);
}

#[test]
fn a_policy_that_hangs_is_caught_by_the_keeper() {
    let mut r = rig(test_config());
    run_normal(&mut r, 5);
    let Rig {
        cfg,
        emu,
        dev,
        log_path,
        _dir,
        _one_at_a_time,
    } = r;
    let mut w = pcm_hw::watched::Watched::new(dev).unwrap();
    for _ in 0..3 {
        w.step(&[150.0; 6]).unwrap();
    }
    assert_ne!(emu.setpoint_registers(&cfg), [0; 6]);
    // The caller hangs: no step for 8 periods. The keeper trips the deadline (3 periods) and vents.
    std::thread::sleep(period() * 8);
    match w.state() {
        SafetyState::Faulted(f) => assert_eq!(f.kind, FaultKind::CommandDeadline),
        other => panic!("not faulted: {other:?}"),
    }
    assert_eq!(emu.setpoint_registers(&cfg), [0; 6]);
    assert!(w.step(&[150.0; 6]).is_err());
    let mut dev = w.into_inner().unwrap();
    let mut log = dev.take_logger().unwrap();
    log.finish().unwrap();
    let file = LogFile::open(&log_path).unwrap();
    assert!(file.messages().filter_map(|m| m.ok()).any(|m| {
        m.topic() == "/pcm/safety"
            && m.json().unwrap()["reason"]
                .as_str()
                .unwrap()
                .starts_with("command_deadline")
    }));
    check_frames(&cfg, &emu.received());
}

#[test]
fn the_emulator_twin_follows_any_control_period() {
    for ms in [5.0, 10.0, 100.0] {
        let mut cfg = HwConfig::default();
        cfg.control.period_ms = ms;
        let twin = twin_for(&cfg).unwrap();
        assert!((twin.dt() - ms / 1e3).abs() < 1e-12);
    }
}
