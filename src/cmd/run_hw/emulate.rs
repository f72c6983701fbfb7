//! `pcm run-hw emulate`: the register map of a hardware config on a pseudo-terminal, backed by
//! the twin (or the plant of `--twin FILE.toml`), with the tip streamed as UDP tracker
//! datagrams and optional fault injection.

use super::session::{load_config, log_path};
use super::Common;
use anyhow::Context;
use pcm_emu::{twin_for_plant, Emulator, Faults};
use pcm_hw::rtu::ExceptionCode;
use pcm_log::{secs_to_ns, CommandMsg, Logger, LoggerOptions, SafetyKind, SafetyMsg};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `pcm run-hw emulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    common: Common,
    /// Send tracker datagrams to 127.0.0.1:P [default: the config's tracker.bind].
    #[arg(long, value_name = "P")]
    tracker_port: Option<u16>,
    /// The plant to serve: a TOML file of the twin's fields (e.g. arms/stiff.toml) [default: the
    /// default twin]. Its physics run with the hardware config's control period and p_max; a
    /// plant that sets `dt_s` or `p_max_kpa` to another value than the config's is an error.
    #[arg(long, value_name = "FILE.toml")]
    twin: Option<PathBuf>,
    /// Seed of the twin's camera noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after this many seconds [default: run until Ctrl-C].
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,
    /// Write every set-point frame received as a JSON line {"t_s":..,"registers":[..]} here.
    #[arg(long, value_name = "FILE.jsonl")]
    record: Option<PathBuf>,
    /// Turn the faults below on only after this many seconds.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    fault_after_s: f64,
    /// Fault: answer no request (silent link).
    #[arg(long)]
    drop: bool,
    /// Fault: delay every reply by this many ms.
    #[arg(long, value_name = "MS", default_value_t = 0)]
    delay_ms: u64,
    /// Fault: corrupt every reply (bad CRC).
    #[arg(long)]
    corrupt: bool,
    /// Fault: send every reply in two pieces.
    #[arg(long)]
    split: bool,
    /// Fault: answer every request with this Modbus exception code (1-4, ...).
    #[arg(long, value_name = "CODE")]
    exception: Option<u8>,
    /// Fault: repeat the last tracker datagram forever.
    #[arg(long)]
    frozen_tracker: bool,
    /// Fault: send no tracker datagrams.
    #[arg(long)]
    silent_tracker: bool,
    /// Fault: mark tracker frames invalid.
    #[arg(long)]
    invalid_tracker: bool,
    /// Fault: send NaN tracker coordinates marked valid.
    #[arg(long)]
    nan_tracker: bool,
    /// Fault: drift the reported x by this many mm/s (out of the workspace).
    #[arg(long, value_name = "MM_PER_S", default_value_t = 0.0)]
    drift_mm_per_s: f64,
    /// Fault: offset every pressure-sensor reading by this many kPa.
    #[arg(long, value_name = "KPA", default_value_t = 0.0)]
    pressure_offset_kpa: f64,
    /// Fault: close the pseudo-terminal (the port disappears).
    #[arg(long)]
    disconnect: bool,
}

impl Args {
    fn faults(&self) -> anyhow::Result<Faults> {
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(v)
            } else {
                anyhow::bail!("--{name} must be finite, got {v}")
            }
        };
        Ok(Faults {
            drop_replies: self.drop,
            delay: Duration::from_millis(self.delay_ms),
            corrupt: self.corrupt,
            split: self.split,
            exception: self.exception.map(ExceptionCode::from_byte),
            frozen_tracker: self.frozen_tracker,
            silent_tracker: self.silent_tracker,
            invalid_tracker: self.invalid_tracker,
            nan_tracker: self.nan_tracker,
            drift_mm_per_s: finite("drift-mm-per-s", self.drift_mm_per_s)?,
            pressure_offset_kpa: finite("pressure-offset-kpa", self.pressure_offset_kpa)?,
            disconnect: self.disconnect,
        })
    }
}

/// Run `pcm run-hw emulate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = load_config(&args.common)?;
    let faults = args.faults()?;
    if !(args.fault_after_s.is_finite() && args.fault_after_s >= 0.0) {
        anyhow::bail!("--fault-after-s must be ≥ 0, got {}", args.fault_after_s);
    }
    let target: Option<SocketAddr> = args
        .tracker_port
        .map(|p| SocketAddr::from(([127, 0, 0, 1], p)));
    let plant = match &args.twin {
        Some(p) => pcm_twin::TwinConfig::load(p)?,
        None => pcm_twin::TwinConfig::default(),
    };
    let twin = twin_for_plant(&cfg, &plant).with_context(|| match &args.twin {
        Some(p) => format!("the plant {} for the emulator", p.display()),
        None => "twin for the emulator".to_string(),
    })?;
    let path = log_path(&args.common, "emulate");
    let mut log = Logger::create(
        &path,
        LoggerOptions::realtime().with_metadata("command", "run-hw emulate"),
    )
    .with_context(|| format!("cannot create the log {}", path.display()))?;
    let stop = pcm_signal::install()?;
    // The log's scene: the emulated plant's static shape for the received set-points.
    let shape_model = twin.config().clone();
    let mut trail = pcm_log::Trail::default();
    let emu = Emulator::start(&cfg, twin, args.seed, target)?;
    let mut record = match &args.record {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => None,
    };
    {
        // One write, so a reader that stops after the first line cannot break the second.
        let banner = format!(
            "pty: {}\ntracker: udp -> {}\n",
            emu.port_path(),
            emu.tracker_target()
        );
        let mut out = std::io::stdout().lock();
        out.write_all(banner.as_bytes())?;
        out.flush()?;
    }
    let start = Instant::now();
    let mut injected = faults == Faults::default();
    let mut seen = 0;
    let sc = cfg.setpoints.scaling.clone();
    loop {
        std::thread::sleep(Duration::from_millis(20));
        let t = start.elapsed().as_secs_f64();
        if !injected && t >= args.fault_after_s {
            emu.set_faults(faults.clone());
            injected = true;
            log.safety(
                secs_to_ns(t),
                &SafetyMsg {
                    kind: SafetyKind::Info,
                    from: None,
                    to: "emulator".into(),
                    reason: format!("faults injected: {faults:?}"),
                },
            )?;
        }
        let frames = emu.received();
        for f in &frames[seen..] {
            let kpa = f.registers.map(|c| sc.decode(c));
            log.command(secs_to_ns(f.t_s), &CommandMsg::unfiltered(kpa))?;
            if (seen + 1).is_multiple_of(EMU_SCENE_EVERY) {
                let shape = shape_model.static_shape(&kpa, crate::cmd::scene::SCENE_POINTS);
                trail.push(shape.tip());
                crate::cmd::scene::log_shape(
                    &mut log,
                    secs_to_ns(f.t_s),
                    &shape,
                    None,
                    &trail,
                    EMU_SCENE_SHAPE,
                    EMU_SCENE_TRAIL,
                )?;
            }
            seen += 1;
            if let Some(w) = record.as_mut() {
                writeln!(
                    w,
                    "{}",
                    serde_json::json!({"t_s": f.t_s, "registers": f.registers})
                )?;
            }
        }
        debug_assert_eq!(seen, frames.len());
        if let Some(w) = record.as_mut() {
            w.flush()?;
        }
        let done = args.duration_s.is_some_and(|d| t >= d);
        if done || stop.load(std::sync::atomic::Ordering::SeqCst) {
            break;
        }
    }
    log.finish()?;
    if args.common.json {
        println!(
            "{}",
            serde_json::json!({"frames_received": seen, "watchdog_trips": emu.watchdog_trips(), "log": path})
        );
    } else {
        println!(
            "emulator stopped: {seen} set-point frames received, module watchdog fired {} time(s); log {}",
            emu.watchdog_trips(),
            path.display()
        );
    }
    Ok(())
}

/// Set-point frames per scene frame in the emulator's log (frames arrive at the control rate).
const EMU_SCENE_EVERY: usize = 5;
/// The `shape` metadata of the emulator's scene.
const EMU_SCENE_SHAPE: &str = "emulated plant's static model for the received set-points";
/// The `trail` metadata of the emulator's scene.
const EMU_SCENE_TRAIL: &str = "static-model tip of the received set-points";
