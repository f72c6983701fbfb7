//! Write a sample pcm MCAP log with every channel (used by the Python schema test and the
//! crash tests).
//!
//! ```text
//! cargo run -p pcm-log --example sample_log -- OUT.mcap [none|zstd|lz4] [STEPS] [--forever]
//! ```
//!
//! With `--forever` it keeps writing (1 kHz pressures and positions, simulated time) and prints
//! `flushed N` after each flush, N the messages written so far, until it is killed.

use pcm_log::{
    secs_to_ns, CommandMsg, Compression, Direction, EpisodeMsg, Logger, LoggerOptions, PositionMsg,
    PositionSource, SafetyKind, SafetyMsg, TargetMsg,
};
use std::io::Write;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(out) = args.first() else {
        return Err("usage: sample_log OUT.mcap [none|zstd|lz4] [STEPS] [--forever]".into());
    };
    let compression = match args.get(1).map(String::as_str) {
        None | Some("zstd") => Compression::Zstd,
        Some("none") => Compression::None,
        Some("lz4") => Compression::Lz4,
        Some(other) => return Err(format!("unknown compression {other:?}").into()),
    };
    let steps: u64 = match args.get(2) {
        Some(s) => s.parse().map_err(|e| format!("STEPS {s:?}: {e}"))?,
        None => 200,
    };
    let forever = args.iter().any(|a| a == "--forever");
    let opts = LoggerOptions::default()
        .with_compression(compression)
        .with_metadata("command", "sample_log");
    let mut log = Logger::create(out, opts)?;
    log.safety(
        0,
        &SafetyMsg {
            kind: SafetyKind::StateChange,
            from: Some("vented".into()),
            to: "armed".into(),
            reason: "sample".into(),
        },
    )?;
    let stdout = std::io::stdout();
    let mut k: u64 = 0;
    while forever || k < steps {
        let t = secs_to_ns(k as f64 * 1e-3);
        let s = (k as f64 * 0.01).sin();
        let p = [300.0 + 200.0 * s, 100.0, 0.0, 600.0, 50.0, f64::NAN];
        let applied = [p[0], p[1], p[2], p[3], p[4], 0.0];
        log.command(t, &CommandMsg::filtered(p, applied))?;
        log.pressure(t, applied)?;
        log.position(
            t,
            &PositionMsg::new([10.0 * s, -5.0 * s, 800.0 + s], PositionSource::Twin),
        )?;
        log.raw_frame(t, Direction::Tx, &[0x01, 0x10, (k & 0xff) as u8])?;
        if k % 100 == 99 {
            log.target(t, &TargetMsg::new([0.0, 80.0, 740.0]))?;
            log.metrics(
                t,
                "sample",
                k / 100,
                &[("loss", 1.0 / (k as f64)), ("inf", f64::INFINITY)],
            )?;
            log.episode(
                t,
                &EpisodeMsg {
                    episode: k / 100,
                    task: Some(1),
                    steps: 100,
                    ret: -s.abs(),
                    final_distance_mm: Some(s.abs()),
                    final_error_mm: Some([s, -s, f64::NEG_INFINITY]),
                },
            )?;
            if forever {
                let mut o = stdout.lock();
                writeln!(o, "flushed {}", log.stats().messages)?;
                o.flush()?;
            }
        }
        k += 1;
    }
    let stats = log.finish()?;
    println!("wrote {} messages to {out}", stats.messages);
    Ok(())
}
