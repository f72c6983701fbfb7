//! MCAP logging for pcm: channel and schema definitions, crash-safe writer, reader and recovery
//! (SPEC §9).
//!
//! # Writing (every command that runs the arm, the twin or a training loop)
//!
//! ```no_run
//! use pcm_log::{
//!     secs_to_ns, CommandMsg, EpisodeMsg, Logger, LoggerOptions, PositionMsg, PositionSource,
//!     SafetyKind, SafetyMsg, TargetMsg, Direction,
//! };
//!
//! # fn main() -> Result<(), pcm_log::LogError> {
//! // zstd, no compression threads, flush ≥ every 1 s; `LoggerOptions::realtime()` for 1 kHz loops.
//! let opts = LoggerOptions::default().with_metadata("command", "babble").with_metadata("seed", "7");
//! let mut log = Logger::create("run.mcap", opts)?;
//! let stop = std::sync::atomic::AtomicBool::new(false); // the binary's: `pcm_signal::install()?`
//!
//! let t = secs_to_ns(0.1); // simulated time; or `log.now_ns()` for wall time
//! log.target(t, &TargetMsg::new([0.0, 80.0, 740.0]))?;
//! log.command(t, &CommandMsg::unfiltered([100.0; 6]))?;                 // twin: no filter
//! log.command(t, &CommandMsg::filtered([700.0; 6], [600.0; 6]))?;       // hw: before/after
//! log.pressure(t, [99.0; 6])?;
//! log.position(t, &PositionMsg::new([1.0, 2.0, 800.0], PositionSource::Twin))?;
//! log.safety(t, &SafetyMsg { kind: SafetyKind::StateChange, from: Some("vented".into()),
//!                            to: "armed".into(), reason: "user armed".into() })?; // flushes
//! log.raw_frame(t, Direction::Tx, &[0x01, 0x10, 0x00])?;
//! log.metrics(t, "train-dynamics", 3, &[("train_rmse", 0.02), ("val_rmse", f64::NAN)])?; // flushes
//! log.episode(t, &EpisodeMsg { episode: 0, task: Some(1), steps: 10, ret: -0.3,
//!                              final_distance_mm: Some(2.1), final_error_mm: None })?; // flushes
//! log.flush()?; // explicit flush whenever you like (finishes the chunk)
//! if stop.load(std::sync::atomic::Ordering::Relaxed) { /* leave the loop */ }
//! let stats = log.finish()?; // idempotent; drop also finishes
//! println!("{} messages", stats.messages);
//! # Ok(()) }
//! ```
//!
//! - Log times are ns, any clock (simulated: [`secs_to_ns`]; wall: [`Logger::now_ns`]); they
//!   are kept non-decreasing per file (an earlier stamp is raised to the previous log time and
//!   kept as `publish_time`).
//! - `f64` fields are never written as `null`: NaN/±∞ become the strings `"NaN"`, `"Infinity"`,
//!   `"-Infinity"`, which the schemas allow ([`float`]).
//! - Channels, topics, schema names and JSON Schemas live in [`channels`]; the generic
//!   [`Logger::log`] takes any [`LogMessage`].
//! - The arm's Foxglove 3D scene (`/scene`, `/tf`; [`Logger::arm_scene`]) is in [`foxglove`].
//!
//! # Reading (also cut-off files)
//!
//! ```no_run
//! # fn main() -> Result<(), pcm_log::ReadError> {
//! let file = pcm_log::LogFile::open("run.mcap")?;   // bad magic/header/footer: typed error
//! let summary = file.summary()?;                     // counts, rates, time range, cut off?
//! if let pcm_log::FileStatus::CutOff { at_byte, .. } = summary.status {
//!     eprintln!("cut off at byte {at_byte}");
//! }
//! for msg in file.messages() {
//!     let msg = msg?;                                // corrupted chunk: typed error
//!     println!("{} {} {}", msg.log_time, msg.topic(), msg.text()?);
//! }
//! # Ok(()) }
//! ```

#![forbid(unsafe_code)]

pub mod channels;
pub mod export;
pub mod float;
pub mod foxglove;
pub mod reader;
mod wire;
pub mod writer;

pub use channels::{
    ChannelId, CommandMsg, Direction, EpisodeMsg, LogMessage, MetricsMsg, PositionMsg,
    PositionSource, PressureMsg, RawFrameMsg, SafetyKind, SafetyMsg, TargetMsg,
};
pub use foxglove::{ArmScene, FrameTransform, SceneUpdate, Trail};
pub use reader::{
    ChannelSummary, FileStatus, LogFile, LogSummary, ReadError, ReadOptions, RecordedMessage,
};
pub use writer::{secs_to_ns, unix_now_ns, Compression, LogError, LogStats, Logger, LoggerOptions};
