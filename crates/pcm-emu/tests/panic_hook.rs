//! A panic in another thread sends an armed device to the safe state (through the panic hook).
//! Its own test binary, because the hook's flag is process-wide.

use pcm_emu::{twin_for, Emulator};
use pcm_hw::config::HwConfig;
use pcm_hw::device::Device;
use pcm_hw::supervisor::{FaultKind, SafetyState};
use pcm_hw::tracker::UdpTracker;
use pcm_hw::transport::open_serial;
use std::time::Duration;

#[test]
fn a_panic_elsewhere_vents_the_arm() {
    let mut cfg = HwConfig::default();
    cfg.control.period_ms = 20.0;
    cfg.bus.request_timeout_ms = 30;
    cfg.bus.retries = 2;
    let tracker = UdpTracker::bind("127.0.0.1:0", cfg.tracker.format).unwrap();
    let twin = twin_for(&cfg).unwrap();
    let emu = Emulator::start(&cfg, twin, 1, Some(tracker.local_addr().unwrap())).unwrap();
    cfg.serial.port = emu.port_path().to_owned();
    let mut dev = Device::with_transport(&cfg, open_serial(&cfg.serial).unwrap(), tracker, None);
    dev.configure().unwrap();
    let mut tries = 0;
    while dev.arm().is_err() {
        tries += 1;
        assert!(tries < 100);
        std::thread::sleep(Duration::from_millis(20));
    }
    pcm_hw::stop::install_panic_hook();
    for _ in 0..4 {
        dev.pace();
        assert_eq!(dev.cycle(Some(&[200.0; 6])).state, SafetyState::Armed);
    }
    assert_ne!(emu.setpoint_registers(&cfg), [0; 6]);
    let worker = std::thread::spawn(|| panic!("a worker thread failed"));
    assert!(worker.join().is_err());
    assert!(pcm_hw::stop::panicked());
    dev.pace();
    let rep = dev.cycle(Some(&[200.0; 6]));
    assert_eq!(rep.new_fault.unwrap().kind, FaultKind::Panic);
    assert_eq!(emu.setpoint_registers(&cfg), [0; 6]);
    assert!(dev
        .safety_history()
        .iter()
        .any(|m| m.reason.contains("verified by read-back")));
}
