//! The crash-safe MCAP writer: [`Logger`].
//!
//! Chunked writing (optionally compressed), a chunk finished and flushed to the OS on every
//! [`Logger::flush`], on every episode summary, and at least every
//! [`LoggerOptions::flush_interval`] (checked in each log call), so a process killed at any
//! moment leaves a file whose every flushed chunk is recoverable ([`crate::reader`]).
//! [`Logger::finish`] writes the summary and footer; it is idempotent and also runs on drop.

use crate::channels::{
    ChannelId, CommandMsg, Direction, EpisodeMsg, LogMessage, MetricsMsg, PositionMsg, PressureMsg,
    RawFrameMsg, SafetyMsg, TargetMsg, MESSAGE_ENCODING, SCHEMA_ENCODING,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Errors of the writer.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created.
    #[error("cannot create MCAP log {path}: {cause}")]
    Create {
        /// The log file.
        path: PathBuf,
        /// The OS error (in the message, not chained, so `{:#}` does not repeat it).
        cause: std::io::Error,
    },
    /// The MCAP layer failed (I/O error while writing, compression failure, …).
    #[error("writing MCAP log {path} failed: {cause}")]
    Mcap {
        /// The log file.
        path: PathBuf,
        /// The mcap crate's error (in the message, not chained).
        cause: mcap::McapError,
    },
    /// A message could not be serialised to JSON.
    #[error("cannot encode a {topic} message for {path}: {cause}")]
    Encode {
        /// The log file.
        path: PathBuf,
        /// The channel.
        topic: &'static str,
        /// serde_json's error (in the message, not chained).
        cause: serde_json::Error,
    },
    /// A write after [`Logger::finish`].
    #[error("MCAP log {path} is already finished; nothing more can be written to it")]
    Finished {
        /// The log file.
        path: PathBuf,
    },
    /// An invalid option.
    #[error("invalid logger option {field} = {value}: {expected}")]
    Option {
        /// The option.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        expected: &'static str,
    },
}

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Compression {
    /// No compression (cheapest per message).
    None,
    /// Zstandard (the default: best ratio, cheap at level 0 = zstd's default 3).
    #[default]
    Zstd,
    /// LZ4 frame (fastest compression).
    Lz4,
}

/// Options of [`Logger::create`].
#[derive(Debug, Clone)]
pub struct LoggerOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Compression level; 0 = the codec's default.
    pub compression_level: u32,
    /// zstd worker threads; 0 = compress on the calling thread (the default; no threads are
    /// spawned, as a real-time loop wants). The mcap crate's own default is one per CPU.
    pub compression_threads: u32,
    /// Target uncompressed chunk size in bytes (a chunk also ends on every flush).
    pub chunk_size: u64,
    /// Longest time between two flushes while messages are being logged (SPEC §9: ≤ 1 s).
    /// Checked in each log call, so an idle logger does not flush by itself.
    pub flush_interval: Duration,
    /// Key/value pairs written as an MCAP metadata record named `"pcm"` at the start of the
    /// file (e.g. `command`, `seed`, `config`). The crate version is added as `pcm_log_version`.
    pub metadata: BTreeMap<String, String>,
}

impl Default for LoggerOptions {
    fn default() -> Self {
        LoggerOptions {
            compression: Compression::Zstd,
            compression_level: 0,
            compression_threads: 0,
            chunk_size: 1024 * 1024,
            flush_interval: Duration::from_secs(1),
            metadata: BTreeMap::new(),
        }
    }
}

impl LoggerOptions {
    /// Options for a hard real-time loop: LZ4 on the calling thread (see
    /// `bench/results/mcap.md` for the measured cost per message).
    pub fn realtime() -> Self {
        LoggerOptions {
            compression: Compression::Lz4,
            ..LoggerOptions::default()
        }
    }

    /// Add one metadata entry (builder style).
    pub fn with_metadata(mut self, key: &str, value: impl Into<String>) -> Self {
        self.metadata.insert(key.to_owned(), value.into());
        self
    }

    /// Set the compression (builder style).
    pub fn with_compression(mut self, compression: Compression) -> Self {
        self.compression = compression;
        self
    }
}

/// What a finished log contains.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogStats {
    /// The file.
    pub path: PathBuf,
    /// Messages written.
    pub messages: u64,
    /// Messages whose log time was raised to keep log times non-decreasing.
    pub clamped_times: u64,
    /// Flushes (finished chunks) so far.
    pub flushes: u64,
}

/// Convert seconds (e.g. simulated time) to nanoseconds for a log time. Negative values and NaN
/// give 0, values past `u64::MAX` ns (≈ 584 years) saturate.
pub fn secs_to_ns(t_s: f64) -> u64 {
    // `as` saturates and maps NaN to 0.
    (t_s * 1e9).round() as u64
}

/// Nanoseconds since the Unix epoch now (0 if the clock is before 1970).
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// An MCAP log being written. See the crate docs for an example.
///
/// Log times (`t_ns`) are whatever clock the caller uses, in ns — simulated time
/// ([`secs_to_ns`]) or wall time ([`Logger::now_ns`]). Within one file they are kept
/// non-decreasing: a message stamped earlier than the previous one gets the previous log time
/// (its own stamp is kept as the MCAP `publish_time`), and [`LogStats::clamped_times`] counts it.
pub struct Logger {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channel_ids: [Option<u16>; ChannelId::ALL.len()],
    sequences: [u32; ChannelId::ALL.len()],
    last_time: u64,
    stats: LogStats,
    flush_interval: Duration,
    last_flush: Instant,
    unflushed: u64,
    start: Instant,
    start_unix_ns: u64,
    buf: Vec<u8>,
}

impl std::fmt::Debug for Logger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Logger")
            .field("path", &self.path)
            .field("finished", &self.writer.is_none())
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Logger {
    /// Create (or truncate) the MCAP file at `path` and write its header and metadata.
    pub fn create(path: impl AsRef<Path>, options: LoggerOptions) -> Result<Logger, LogError> {
        let path = path.as_ref().to_path_buf();
        if options.chunk_size == 0 {
            return Err(LogError::Option {
                field: "chunk_size",
                value: "0".into(),
                expected: "a positive number of bytes",
            });
        }
        let file = File::create(&path).map_err(|cause| LogError::Create {
            path: path.clone(),
            cause,
        })?;
        let compression = match options.compression {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let library = format!(
            "pcm-log/{} {}",
            env!("CARGO_PKG_VERSION"),
            mcap::LIBRARY_IDENTIFIER
        );
        let mcap_err = |cause| LogError::Mcap {
            path: path.clone(),
            cause,
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(compression)
            .compression_level(options.compression_level)
            .compression_threads(options.compression_threads)
            .chunk_size(Some(options.chunk_size))
            .library(library)
            .create(BufWriter::with_capacity(64 * 1024, file))
            .map_err(mcap_err)?;
        let mut metadata = options.metadata.clone();
        metadata.insert(
            "pcm_log_version".to_owned(),
            env!("CARGO_PKG_VERSION").to_owned(),
        );
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "pcm".to_owned(),
                metadata,
            })
            .map_err(mcap_err)?;
        writer.flush().map_err(mcap_err)?;
        Ok(Logger {
            stats: LogStats {
                path: path.clone(),
                messages: 0,
                clamped_times: 0,
                flushes: 0,
            },
            path,
            writer: Some(writer),
            channel_ids: [None; ChannelId::ALL.len()],
            sequences: [0; ChannelId::ALL.len()],
            last_time: 0,
            flush_interval: options.flush_interval,
            last_flush: Instant::now(),
            unflushed: 0,
            start: Instant::now(),
            start_unix_ns: unix_now_ns(),
            buf: Vec::with_capacity(512),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Wall-clock log time now: the Unix time at [`Logger::create`] plus the monotonic time
    /// elapsed since (so it never goes backwards when the system clock is adjusted).
    pub fn now_ns(&self) -> u64 {
        let elapsed = u64::try_from(self.start.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.start_unix_ns.saturating_add(elapsed)
    }

    /// Counts so far.
    pub fn stats(&self) -> &LogStats {
        &self.stats
    }

    /// Whether [`Logger::finish`] has run.
    pub fn is_finished(&self) -> bool {
        self.writer.is_none()
    }

    fn mcap_err(&self, cause: mcap::McapError) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            cause,
        }
    }

    fn channel_id(&mut self, channel: ChannelId) -> Result<u16, LogError> {
        if let Some(id) = self.channel_ids[channel.index()] {
            return Ok(id);
        }
        let path = self.path.clone();
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| LogError::Finished { path: path.clone() })?;
        let schema = channel.schema().to_string();
        let mcap_err = |cause| LogError::Mcap {
            path: path.clone(),
            cause,
        };
        let schema_id = writer
            .add_schema(channel.schema_name(), SCHEMA_ENCODING, schema.as_bytes())
            .map_err(mcap_err)?;
        let id = writer
            .add_channel(
                schema_id,
                channel.topic(),
                MESSAGE_ENCODING,
                &BTreeMap::new(),
            )
            .map_err(mcap_err)?;
        self.channel_ids[channel.index()] = Some(id);
        Ok(id)
    }

    /// Write one message of any pcm channel at log time `t_ns`.
    pub fn log<M: LogMessage>(&mut self, t_ns: u64, msg: &M) -> Result<(), LogError> {
        if self.writer.is_none() {
            return Err(LogError::Finished {
                path: self.path.clone(),
            });
        }
        let channel = M::CHANNEL;
        let channel_id = self.channel_id(channel)?;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).map_err(|cause| LogError::Encode {
            path: self.path.clone(),
            topic: channel.topic(),
            cause,
        })?;
        let log_time = if t_ns < self.last_time {
            self.stats.clamped_times += 1;
            self.last_time
        } else {
            t_ns
        };
        self.last_time = log_time;
        let seq = &mut self.sequences[channel.index()];
        let sequence = *seq;
        *seq = seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time: t_ns,
        };
        let result = match self.writer.as_mut() {
            Some(w) => w.write_to_known_channel(&header, &self.buf),
            None => Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))?;
        self.stats.messages += 1;
        self.unflushed += 1;
        if self.last_flush.elapsed() >= self.flush_interval {
            self.flush()?;
        }
        Ok(())
    }

    /// `/pcm/command`: set-points before and after the safety filter.
    pub fn command(&mut self, t_ns: u64, msg: &CommandMsg) -> Result<(), LogError> {
        self.log(t_ns, msg)
    }

    /// `/pcm/pressure`: measured pressures (kPa).
    pub fn pressure(&mut self, t_ns: u64, measured_kpa: [f64; 6]) -> Result<(), LogError> {
        self.log(t_ns, &PressureMsg { measured_kpa })
    }

    /// `/pcm/position`: a tip position (mm).
    pub fn position(&mut self, t_ns: u64, msg: &PositionMsg) -> Result<(), LogError> {
        self.log(t_ns, msg)
    }

    /// `/pcm/target`: the target (mm).
    pub fn target(&mut self, t_ns: u64, msg: &TargetMsg) -> Result<(), LogError> {
        self.log(t_ns, msg)
    }

    /// `/pcm/safety`: a state change or fault. Flushes, so the record survives a crash that
    /// the fault may announce.
    pub fn safety(&mut self, t_ns: u64, msg: &SafetyMsg) -> Result<(), LogError> {
        self.log(t_ns, msg)?;
        self.flush()
    }

    /// `/pcm/episode`: an episode summary. Flushes (SPEC §9: a flush at least every episode).
    pub fn episode(&mut self, t_ns: u64, msg: &EpisodeMsg) -> Result<(), LogError> {
        self.log(t_ns, msg)?;
        self.flush()
    }

    /// `/train/metrics`: named metrics of iteration/epoch `iteration` from `source`
    /// (e.g. `"train-dynamics"`). Flushes (one call per iteration/epoch).
    pub fn metrics(
        &mut self,
        t_ns: u64,
        source: &str,
        iteration: u64,
        metrics: &[(&str, f64)],
    ) -> Result<(), LogError> {
        self.log(t_ns, &MetricsMsg::new(source, iteration, metrics))?;
        self.flush()
    }

    /// `/hw/raw`: one raw serial frame.
    pub fn raw_frame(
        &mut self,
        t_ns: u64,
        direction: Direction,
        bytes: &[u8],
    ) -> Result<(), LogError> {
        self.log(t_ns, &RawFrameMsg::new(direction, bytes))
    }

    /// Finish the current chunk and hand everything to the OS, so it survives a crash of this
    /// process (not a power loss: there is no fsync). A no-op after [`Logger::finish`] and when
    /// nothing was logged since the last flush.
    pub fn flush(&mut self) -> Result<(), LogError> {
        self.last_flush = Instant::now();
        if self.unflushed == 0 {
            return Ok(());
        }
        let result = match self.writer.as_mut() {
            Some(w) => w.flush(),
            None => return Ok(()),
        };
        result.map_err(|e| self.mcap_err(e))?;
        self.unflushed = 0;
        self.stats.flushes += 1;
        Ok(())
    }

    /// Write the summary section and footer and close the file. Idempotent: later calls (and
    /// the drop) return the same stats without touching the file.
    pub fn finish(&mut self) -> Result<LogStats, LogError> {
        let Some(mut writer) = self.writer.take() else {
            return Ok(self.stats.clone());
        };
        writer.finish().map_err(|e| self.mcap_err(e))?;
        let mut inner = writer.into_inner();
        std::io::Write::flush(&mut inner).map_err(|e| self.mcap_err(e.into()))?;
        self.stats.flushes += 1;
        Ok(self.stats.clone())
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        if let Err(e) = self.finish() {
            // Nothing to return the error to; do not lose it silently.
            eprintln!("warning: {e}");
        }
    }
}
