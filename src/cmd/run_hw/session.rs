//! Opening the device for a `run-hw` subcommand, `check` and `vent`.

use super::Common;
use anyhow::{bail, Context};
use pcm_hw::config::HwConfig;
use pcm_hw::device::Device;
use pcm_log::{Logger, LoggerOptions};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The hardware config of `common`: the file (or defaults) with the command-line overrides.
pub fn load_config(common: &Common) -> anyhow::Result<HwConfig> {
    let mut cfg = match &common.config {
        Some(p) => HwConfig::load(p)?,
        None => HwConfig::default(),
    };
    if let Some(p) = &common.port {
        cfg.serial.port = p.clone();
    }
    if let Some(t) = &common.tracker {
        cfg.tracker.bind = t.clone();
    }
    if let Some(ms) = common.period_ms {
        cfg.control.period_ms = ms;
    }
    cfg.validate().context("after the command-line overrides")?;
    Ok(cfg)
}

/// The log path of `common` for subcommand `name`.
pub fn log_path(common: &Common, name: &str) -> PathBuf {
    common
        .log
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("run-hw-{name}.mcap")))
}

/// Open the device with its MCAP log, the stop flag of SIGINT/SIGTERM/SIGHUP
/// ([`pcm_signal::install`]) and the panic hook installed. The caller holds
/// [`pcm_signal::hold_exit`] for as long as the device lives ([`super::run`] does).
pub fn open(common: &Common, name: &str) -> anyhow::Result<(HwConfig, Device, PathBuf)> {
    let cfg = load_config(common)?;
    let path = log_path(common, name);
    let cfg_text = toml::to_string(&cfg).unwrap_or_default();
    let log = Logger::create(
        &path,
        LoggerOptions::realtime()
            .with_metadata("command", format!("run-hw {name}"))
            .with_metadata("config", cfg_text),
    )
    .with_context(|| format!("cannot create the log {}", path.display()))?;
    pcm_hw::stop::install_panic_hook();
    let mut dev = Device::open(&cfg, Some(log))?;
    dev.set_interrupt_flag(pcm_signal::install()?);
    Ok((cfg, dev, path))
}

/// Configure and arm, waiting up to `wait` for the first healthy tracker frames. Never arms
/// after a stop signal: the device stays vented and this fails.
pub fn configure_and_arm(dev: &mut Device, wait: Duration) -> anyhow::Result<()> {
    dev.configure().context("configuring the device")?;
    let start = Instant::now();
    loop {
        if pcm_signal::stop_requested() {
            bail!("interrupted before arming; the arm stays vented");
        }
        match dev.arm() {
            Ok(()) => return Ok(()),
            Err(e) if start.elapsed() < wait => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
                let _ = dev.cycle(None);
            }
            Err(e) => bail!("{e}"),
        }
    }
}

/// Finish the device: disarm, vent, verify, finish the log.
pub fn finish(dev: Device) -> anyhow::Result<()> {
    if let Some(mut log) = dev.close() {
        log.finish()?;
    }
    Ok(())
}

/// Arguments of `pcm run-hw check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    #[command(flatten)]
    common: Common,
}

/// Arguments of `pcm run-hw vent`.
#[derive(Debug, clap::Args)]
pub struct VentArgs {
    #[command(flatten)]
    common: Common,
}

/// `pcm run-hw check`.
pub fn check(args: CheckArgs) -> anyhow::Result<()> {
    let (cfg, mut dev, path) = open(&args.common, "check")?;
    let report = dev.check();
    let stats = dev.bus_stats();
    if let Some(mut log) = dev.take_logger() {
        log.finish()?;
    }
    let r = report?;
    let summary = serde_json::json!({
        "port": cfg.serial.port,
        "setpoint_registers": r.setpoint_registers,
        "setpoints_kpa": r.setpoints_kpa,
        "pressures_kpa": r.pressures_kpa,
        "position_mm": r.position,
        "tracker": r.tracker,
        "round_trip_ms": r.round_trip.as_secs_f64() * 1e3,
        "requests": stats.requests,
        "log": path,
    });
    if args.common.json {
        println!("{summary}");
    } else {
        println!("port {}: ok ({} requests)", cfg.serial.port, stats.requests);
        println!("set-points (kPa): {:.1?}", r.setpoints_kpa);
        println!("pressures  (kPa): {:.1?}", r.pressures_kpa);
        match r.position {
            Some(p) => println!("tracker: {:.1?} mm", p),
            None => println!("tracker: {}", r.tracker),
        }
        println!(
            "sensor round trip: {:.2} ms",
            r.round_trip.as_secs_f64() * 1e3
        );
        println!("log: {}", path.display());
    }
    Ok(())
}

/// `pcm run-hw vent`.
pub fn vent(args: VentArgs) -> anyhow::Result<()> {
    let (cfg, mut dev, path) = open(&args.common, "vent")?;
    let r = dev.configure();
    let history: Vec<String> = dev
        .safety_history()
        .iter()
        .map(|m| m.reason.clone())
        .collect();
    finish(dev)?;
    r.context("venting")?;
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({"port": cfg.serial.port, "vented": true, "events": history, "log": path})
        );
    } else {
        println!(
            "vented and verified on {}; log {}",
            cfg.serial.port,
            path.display()
        );
    }
    Ok(())
}
