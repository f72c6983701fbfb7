//! Round-trip latency and control-loop jitter over a pseudo-terminal against the emulated device
//! (the twin behind `Emulator`), at 10 Hz and 100 Hz.
//!
//! `cargo bench -p pcm-emu --bench pty` (custom harness: prints medians and tails; set
//! `PCM_HW_BENCH_SECONDS` to change the run length per rate, default 10 s).
//!
//! - Round trip: one 0x04 read of the six sensor registers (request out, reply decoded).
//! - Jitter: |(s_k − s_{k−1}) − T| for the start times s_k of consecutive cycles paced by
//!   `Device::pace` (a late cycle restarts the schedule, so this is the per-period error).
//! - Cycle time: one full `Device::cycle` (set-point write, sensor read, tracker poll, log).

use pcm_emu::{twin_for, Emulator};
use pcm_hw::client::ModbusClient;
use pcm_hw::config::HwConfig;
use pcm_hw::device::Device;
use pcm_hw::supervisor::SafetyState;
use pcm_hw::tracker::UdpTracker;
use pcm_hw::transport::open_serial;
use std::time::{Duration, Instant};

fn quantiles(mut v: Vec<f64>) -> (f64, f64, f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.9), q(0.99), *v.last().unwrap_or(&f64::NAN))
}

fn setup(period_ms: f64) -> (HwConfig, Emulator, UdpTracker) {
    let mut cfg = HwConfig::default();
    cfg.control.period_ms = period_ms;
    // Long enough that a starved emulator thread on a loaded machine is not a link fault.
    cfg.bus.request_timeout_ms = 50;
    cfg.bus.retries = 2;
    cfg.watchdog.tracker_stale_ms = 1000;
    // The twin's valves lag their set-points by ~0.1 s: allow 1 s of disagreement at any rate.
    cfg.watchdog.readback_periods = (1000.0 / period_ms) as u32;
    let tracker = UdpTracker::bind("127.0.0.1:0", cfg.tracker.format).expect("tracker socket");
    let twin = twin_for(&cfg).expect("twin");
    let emu = Emulator::start(&cfg, twin, 0, Some(tracker.local_addr().expect("addr")))
        .expect("emulator");
    cfg.serial.port = emu.port_path().to_owned();
    (cfg, emu, tracker)
}

fn round_trip(n: usize) {
    let (cfg, _emu, _tracker) = setup(10.0);
    let port = open_serial(&cfg.serial).expect("open pty");
    let mut client = ModbusClient::new(port, Duration::from_millis(50), 0, Duration::ZERO);
    let mut t = Vec::with_capacity(n);
    let mut failed = 0;
    for _ in 0..n {
        let t0 = Instant::now();
        match client.read_input(1, 0, 6) {
            Ok(_) => t.push(t0.elapsed().as_secs_f64() * 1e6),
            Err(_) => failed += 1,
        }
    }
    let (m, p90, p99, max) = quantiles(t);
    println!("round trip 0x04 x6 over pty: n={n} median {m:.0} us, p90 {p90:.0} us, p99 {p99:.0} us, max {max:.0} us; {failed} timed out (50 ms)");
}

fn control_loop(hz: f64, seconds: f64) {
    let period_ms = 1e3 / hz;
    let (cfg, _emu, tracker) = setup(period_ms);
    let port = open_serial(&cfg.serial).expect("open pty");
    let mut dev = Device::with_transport(&cfg, port, tracker, None);
    if let Err(e) = dev.configure() {
        println!("{hz:>5} Hz loop: cannot configure: {e}");
        return;
    }
    let start = Instant::now();
    while let Err(e) = dev.arm() {
        if start.elapsed() > Duration::from_secs(3) {
            println!("{hz:>5} Hz loop: cannot arm: {e}");
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let n = (seconds * hz) as usize;
    let mut starts = Vec::with_capacity(n);
    let mut cycle = Vec::with_capacity(n);
    for k in 0..n {
        dev.pace();
        let t0 = Instant::now();
        starts.push(t0);
        let cmd = [100.0 + 50.0 * (k as f64 * 0.05).sin(); 6];
        let r = dev.cycle(Some(&cmd));
        cycle.push(t0.elapsed().as_secs_f64() * 1e6);
        if r.state != SafetyState::Armed {
            println!(
                "{hz:>5} Hz loop: faulted after {k} cycles: {:?}",
                r.new_fault
            );
            break;
        }
    }
    let period = 1e6 / hz;
    let jitter: Vec<f64> = starts
        .windows(2)
        .map(|w| (w[1].duration_since(w[0]).as_secs_f64() * 1e6 - period).abs())
        .collect();
    let overruns = cycle.iter().filter(|c| **c > period).count();
    let n = cycle.len();
    let (jm, j90, j99, jmax) = quantiles(jitter);
    let (cm, c90, c99, cmax) = quantiles(cycle);
    println!(
        "{hz:>5} Hz loop, {n} cycles: |jitter| median {jm:.0} us, p90 {j90:.0}, p99 {j99:.0}, max {jmax:.0} us; \
         cycle time median {cm:.0} us, p90 {c90:.0}, p99 {c99:.0}, max {cmax:.0} us; {overruns} overruns"
    );
    dev.disarm();
}

fn main() {
    // `cargo test --benches` runs this with `--bench`-less args; keep it short there.
    let quick = std::env::args().any(|a| a == "--test");
    let seconds: f64 = std::env::var("PCM_HW_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if quick { 0.3 } else { 10.0 });
    round_trip(if quick { 20 } else { 2000 });
    control_loop(10.0, seconds.max(0.5));
    control_loop(100.0, seconds);
}
