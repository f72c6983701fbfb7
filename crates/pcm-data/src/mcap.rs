//! Babbling datasets from MCAP logs (SPEC §4, §9): the log of `pcm babble` or of
//! `pcm run-hw babble` is a training set as it is.
//!
//! # Pairing rule
//!
//! A dataset row k holds the command u_k sent at t_k and the position x_k measured at t_k
//! before u_k acts ([`crate`]). From a log:
//!
//! - every `/pcm/command` message is one row, at t = log_time / 10⁹ s, with
//!   u = `applied_kpa` (the set-points after the safety filter, as sent; the twin's log has
//!   `applied = requested`);
//! - its position is the one of the latest valid `/pcm/position` message with
//!   log_time ≤ the command's log_time (at equal log times the position counts as measured
//!   before the command, whatever the order in the file);
//! - commands logged before the first valid position are skipped (a note says how many);
//!   positions flagged `valid: false` are not measurements and are ignored (a warning says how
//!   many);
//! - in a file cut off by a crash, commands logged after the last recovered position are
//!   dropped too: the position measured with them may be what the cut lost (`pcm babble` logs
//!   the command of a sample before its position, and a chunk can end between the two).
//!
//! `pcm babble` logs the command and the position of each sample at the same log time, so its
//! log gives exactly the rows of the CSV it writes in the same run (in full f64 precision; the
//! CSV rounds to its fixed decimals). `pcm run-hw babble` logs each command when it is sent and
//! the tracker's position after it (only when it changed): the latest position before command
//! k is the one measured after command k − 1, which is the CSV's x_k. The log also holds the
//! settling commands of the reset before babbling, which the CSV leaves out; they are real
//! commands with their measured positions and stay in the dataset. Its t is the device's clock
//! (the log time, s since the device was opened), where the CSV counts k·dt from 0. Checked by
//! hand on the emulated device: the log's rows are the CSV's after two settling rows, within
//! the CSV's rounding.
//!
//! # Timing: no rows across a gap
//!
//! The surrogate reads consecutive rows as one command every dt, each held for one period,
//! with the position measured at its start. A pause between commands or a tracker that stopped
//! breaks that, and a window across it would teach the model dynamics that never happened. A
//! [`Dataset`] has no segments, so the reader does not pair across a gap: it is an error that
//! names the first offending log time, what was found and the bound ([`McapOptions`] relaxes
//! the bounds):
//!
//! - **uniform sampling** ([`McapDatasetError::NonUniform`]): every interval between
//!   consecutive rows lies within dt ± [`McapOptions::max_dt_deviation`]·dt, with dt the
//!   caller's [`McapOptions::dt_s`] or else the median interval;
//! - **position age** ([`McapDatasetError::StalePosition`]): `pcm run-hw babble` logs a
//!   position only when it changed (`pcm-hw`'s device loop), so an arm at rest under a held
//!   command logs nothing, and a quiet `/pcm/position` is no evidence of a stale tracker by
//!   itself. A row's position age is therefore counted from the first command, logged at or
//!   after its position, that differs from the command before it (the first command that
//!   drove the arm since its position was measured), and is 0 while the command has been held
//!   since then. A row whose age exceeds [`McapOptions::max_position_age_s`] is a stale
//!   pairing: the arm was driven for that long without a new position. (The age of the latest
//!   position message itself would not do: on the emulated device at a 20 ms period it reached
//!   1.8 periods on an idle machine and 5.4 on a loaded one, in healthy runs, where the age
//!   counted from the driving command stayed at 1 and 1.5 periods.)
//!
//! One exception, because dropping rows there cannot put a window across the gap: stale rows
//! at the end of the log (the tracker stopped and never came back, as before a
//! `TrackerStale` fault that ended a hardware run) are dropped with a warning, like the
//! commands after the cut of a cut-off file.
//!
//! Other checks, each a clear error naming the file, the channel and the problem: both channels
//! present and non-empty, JSON messages of the pcm schemas, finite applied pressures and valid
//! positions, command log times (hence t) strictly increasing and position log times
//! non-decreasing in file order, at least [`McapOptions::min_rows`] rows. A file cut off by a
//! crash gives the rows recovered up to the cut, with a warning.

use crate::{Dataset, Sample};
use pcm_log::channels::{MESSAGE_ENCODING, MUSCLES};
use pcm_log::{
    ChannelId, CommandMsg, FileStatus, LogFile, PositionMsg, ReadError, RecordedMessage,
};
use std::collections::BTreeSet;
use std::io::Read;
use std::path::Path;
use thiserror::Error;

/// The first bytes of every MCAP file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Default of [`McapOptions::max_dt_deviation`]: an interval between rows may be 50 % shorter
/// or longer than dt.
pub const DEFAULT_MAX_DT_DEVIATION: f64 = 0.5;

/// Default of [`McapOptions::max_position_age_s`], in control periods dt: three.
pub const DEFAULT_POSITION_AGE_PERIODS: f64 = 3.0;

/// How [`read`] checks the timing of a log, and how many rows it needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McapOptions {
    /// Fewest rows of the dataset ([`McapDatasetError::TooFewRows`] below). The reader knows no
    /// model: a caller that trains the surrogate passes `pcm_surrogate::MIN_ROWS` (one window of
    /// T + 1 rows and its target). Default 2, the fewest with an interval to check.
    pub min_rows: usize,
    /// The control period (s) the rows must be sampled at, where the caller knows it (a model's
    /// dt, a device's configured period). Default `None`: the median interval between rows,
    /// so a log at any steady rate passes and only the deviations from it count.
    pub dt_s: Option<f64>,
    /// Largest relative deviation of an interval between consecutive rows from dt: each must
    /// lie in [(1 − d)·dt, (1 + d)·dt] ([`McapDatasetError::NonUniform`] otherwise);
    /// `f64::INFINITY` switches the check off. Default [`DEFAULT_MAX_DT_DEVIATION`] (0.5):
    /// a pause (the test case is 2 s at dt = 0.1 s) is 20 times past it, while a device loop
    /// on a fixed schedule (`pcm-hw` paces on one, catching up after a late cycle) stays
    /// within it unless a cycle is more than half a period late, and then a command was held
    /// for 1.5 periods, which the surrogate would read as one. (On the emulated device at a
    /// 20 ms period the intervals stayed within ±27 % of dt while the `run_hw` tests ran
    /// beside it; three busy loops on the two cores pushed one to 5.5 periods, which is then
    /// an error: that run's commands were not one per dt.)
    pub max_dt_deviation: f64,
    /// Oldest a row's position may be (s), counted as in the module docs (from the first
    /// command that drove the arm since the position; 0 while the command is held), before
    /// the row is a stale pairing ([`McapDatasetError::StalePosition`]); `f64::INFINITY`
    /// switches the check off. Default `None`: [`DEFAULT_POSITION_AGE_PERIODS`] × dt (dt as
    /// for [`McapOptions::dt_s`]; with a single row and no `dt_s` there is no dt and no check).
    /// Three periods, about as strict as the device that recorded the log: `pcm-hw`'s watchdog
    /// faults when the tracker delivered no advancing frame (it ignores repeated timestamps)
    /// for `tracker_stale_ms`, 300 ms by default, three periods at the default 100 ms period.
    /// So the cycles in which the tracker's frame had not advanced yet, which a healthy run
    /// has, pass, while a tracker that stops for longer is caught. The twin's log has a
    /// position with every command (age 0).
    pub max_position_age_s: Option<f64>,
}

impl Default for McapOptions {
    fn default() -> Self {
        Self {
            min_rows: 2,
            dt_s: None,
            max_dt_deviation: DEFAULT_MAX_DT_DEVIATION,
            max_position_age_s: None,
        }
    }
}

impl McapOptions {
    /// The options with `min_rows` rows at least.
    pub fn with_min_rows(mut self, min_rows: usize) -> Self {
        self.min_rows = min_rows;
        self
    }

    /// The options with the control period `dt_s` (s).
    pub fn with_dt(mut self, dt_s: f64) -> Self {
        self.dt_s = Some(dt_s);
        self
    }

    /// The first option that is out of range: (field, value, what is allowed).
    fn invalid(&self) -> Option<(&'static str, String, &'static str)> {
        if self.min_rows == 0 {
            return Some(("min_rows", "0".into(), "at least 1"));
        }
        if let Some(dt) = self.dt_s {
            if !(dt.is_finite() && dt > 0.0) {
                return Some(("dt_s", dt.to_string(), "a finite number of seconds > 0"));
            }
        }
        if self.max_dt_deviation.is_nan() || self.max_dt_deviation < 0.0 {
            let v = self.max_dt_deviation.to_string();
            return Some(("max_dt_deviation", v, ">= 0 (inf: no check)"));
        }
        if let Some(a) = self.max_position_age_s {
            if a.is_nan() || a < 0.0 {
                return Some((
                    "max_position_age_s",
                    a.to_string(),
                    ">= 0 s (inf: no check)",
                ));
            }
        }
        None
    }
}

/// Why an MCAP log is not a dataset. Every message names the file, the channel where there is
/// one, and the problem; [`McapDatasetError::Log`] keeps the reader's error as its source.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum McapDatasetError {
    /// The file is not a readable MCAP log: missing, empty, not MCAP
    /// ([`ReadError::NotMcap`], [`ReadError::Empty`]), or corrupt before any cut.
    #[error("cannot read the MCAP log {file}")]
    Log {
        /// The file.
        file: String,
        /// The reader's error.
        #[source]
        source: ReadError,
    },
    /// An option of [`McapOptions`] is out of range.
    #[error("{file}: invalid option {field} = {value}: expected {expected}")]
    Options {
        /// The file.
        file: String,
        /// The option.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        expected: &'static str,
    },
    /// A dataset channel is not JSON-encoded.
    #[error("{file}: channel {topic} is encoded as {found:?}, expected {MESSAGE_ENCODING:?}")]
    Encoding {
        /// The file.
        file: String,
        /// The channel.
        topic: &'static str,
        /// Its message encoding.
        found: String,
    },
    /// A message is not JSON of the channel's pcm schema.
    #[error("{file}: {topic} {} is not a {schema} message: {cause}", at(.log_time_ns))]
    Message {
        /// The file.
        file: String,
        /// The channel.
        topic: &'static str,
        /// The message's log time (ns).
        log_time_ns: u64,
        /// The schema expected.
        schema: &'static str,
        /// serde_json's error (in the message, not chained, so `{:#}` does not repeat it).
        cause: serde_json::Error,
    },
    /// An applied pressure, or a coordinate of a position flagged valid, is not finite.
    #[error(
        "{file}: {topic} {}: {field} = {value} is not finite{}",
        at(.log_time_ns),
        if *.topic == ChannelId::Position.topic() { " (the message is flagged valid)" } else { "" }
    )]
    NonFinite {
        /// The file.
        file: String,
        /// The channel.
        topic: &'static str,
        /// The message's log time (ns).
        log_time_ns: u64,
        /// The field, e.g. `applied_kpa[4] (u22)` or `y`.
        field: String,
        /// Its value.
        value: f64,
    },
    /// Command log times do not increase, or position log times go back, in file order.
    #[error("{file}: {topic} {}: {}", at(.log_time_ns), order_problem(.topic, .previous_ns))]
    TimeOrder {
        /// The file.
        file: String,
        /// The channel.
        topic: &'static str,
        /// The message's log time (ns).
        log_time_ns: u64,
        /// The log time of the channel's previous message (ns).
        previous_ns: u64,
    },
    /// Two increasing command log times give the same t in seconds (f64), on a clock far from 0.
    #[error(
        "{file}: {} message at log time {log_time_ns} ns: t = {t_s} s does not increase \
         (previous {previous_s} s)",
        ChannelId::Command.topic()
    )]
    TimeResolution {
        /// The file.
        file: String,
        /// The command's log time (ns).
        log_time_ns: u64,
        /// Its t (s).
        t_s: f64,
        /// The previous row's t (s).
        previous_s: f64,
    },
    /// The log lacks a dataset channel (`topics` are the ones it has).
    #[error(
        "{file}: no {topic} channel (the log has {}){}; a dataset needs the log of `pcm babble` \
         or `pcm run-hw babble`, with {} and {}",
        has(.topics), cut_note(.cut_off_at), ChannelId::Command.topic(), ChannelId::Position.topic()
    )]
    MissingChannel {
        /// The file.
        file: String,
        /// The channel missing.
        topic: &'static str,
        /// The channels the log has.
        topics: Vec<String>,
        /// Where the file was cut off, if it was.
        cut_off_at: Option<u64>,
    },
    /// A dataset channel has no (valid) messages.
    #[error("{file}: channel {topic} has no messages{}{}", all_invalid(.invalid), cut_note(.cut_off_at))]
    NoMessages {
        /// The file.
        file: String,
        /// The channel.
        topic: &'static str,
        /// Messages of it flagged invalid.
        invalid: usize,
        /// Where the file was cut off, if it was.
        cut_off_at: Option<u64>,
    },
    /// No command is logged at or after the first valid position.
    #[error(
        "{file}: no {} message at or after the first {} (log time {first_position_ns} ns{}): \
         no rows{}",
        ChannelId::Command.topic(), ChannelId::Position.topic(),
        no_rows_detail(.dropped_after_cut, .last_command_ns), cut_note(.cut_off_at)
    )]
    NoRows {
        /// The file.
        file: String,
        /// Log time of the first valid position (ns).
        first_position_ns: u64,
        /// Log time of the last command kept (ns), if any.
        last_command_ns: Option<u64>,
        /// Commands dropped after the last position of a cut-off file.
        dropped_after_cut: usize,
        /// Where the file was cut off, if it was.
        cut_off_at: Option<u64>,
    },
    /// Fewer rows than [`McapOptions::min_rows`].
    #[error(
        "{file}: {rows} rows ({} messages paired with {}), at least {min_rows} needed{}{}",
        ChannelId::Command.topic(), ChannelId::Position.topic(), stale_note(.dropped_stale),
        cut_note(.cut_off_at)
    )]
    TooFewRows {
        /// The file.
        file: String,
        /// Rows found.
        rows: usize,
        /// Rows needed.
        min_rows: usize,
        /// Rows with a stale position dropped at the end of the log.
        dropped_stale: usize,
        /// Where the file was cut off, if it was.
        cut_off_at: Option<u64>,
    },
    /// An interval between consecutive commands is outside dt ± the tolerance: a pause, a late
    /// cycle, or a log at another rate than `dt_s`.
    #[error(
        "{file}: {} {}: {} s since the previous command (log time {previous_ns} ns), outside \
         dt = {} s ({}) ± {}% = [{}, {}] s; {outside} of {intervals} intervals are outside, \
         from {} to {} s (median {} s): a pause or an irregular loop, and windows across it \
         would not be one command per dt (relax max_dt_deviation, or give the log's dt_s)",
        ChannelId::Command.topic(), at(.log_time_ns),
        secs((*.log_time_ns - *.previous_ns) as f64 / 1e9), secs(*.dt_s),
        if *.dt_given { "given" } else { "the median interval" }, 100.0 * *.max_deviation,
        secs(*.dt_s * (1.0 - *.max_deviation)), secs(*.dt_s * (1.0 + *.max_deviation)),
        secs(*.min_s), secs(*.max_s), secs(*.median_s)
    )]
    NonUniform {
        /// The file.
        file: String,
        /// Log time of the first command after an offending interval (ns).
        log_time_ns: u64,
        /// Log time of the command before it (ns).
        previous_ns: u64,
        /// The dt checked against (s).
        dt_s: f64,
        /// Whether dt was given ([`McapOptions::dt_s`]) rather than the median interval.
        dt_given: bool,
        /// The relative tolerance ([`McapOptions::max_dt_deviation`]).
        max_deviation: f64,
        /// Intervals outside the tolerance.
        outside: usize,
        /// Intervals between rows.
        intervals: usize,
        /// Shortest interval (s).
        min_s: f64,
        /// Longest interval (s).
        max_s: f64,
        /// Median interval (s).
        median_s: f64,
    },
    /// A row would pair a command with a position older than the bound while the arm was
    /// driven: a tracker that stopped or lagged in the middle of the log.
    #[error(
        "{file}: {} {} would be paired with a stale {}: the latest one is from log time \
         {position_ns} ns and the commands changed from log time {driven_since_ns} ns on, {} s \
         without a new position (at most {} s allowed, max_position_age_s); {stale_rows} row(s) \
         are stale, the tracker stopped or lagged, and windows across the gap would mix \
         positions of another time",
        ChannelId::Command.topic(), at(.log_time_ns), ChannelId::Position.topic(),
        secs((*.log_time_ns - *.driven_since_ns) as f64 / 1e9), secs(*.max_age_s)
    )]
    StalePosition {
        /// The file.
        file: String,
        /// Log time of the first command with a stale position (ns).
        log_time_ns: u64,
        /// Log time of the position it would be paired with (ns).
        position_ns: u64,
        /// Log time of the first command that drove the arm after that position (ns).
        driven_since_ns: u64,
        /// The bound (s).
        max_age_s: f64,
        /// Rows with a stale position in the middle of the log.
        stale_rows: usize,
    },
}

/// A message's log time, as named in errors.
fn at(log_time_ns: &u64) -> String {
    format!(
        "message at log time {log_time_ns} ns (t = {} s)",
        *log_time_ns as f64 / 1e9
    )
}

/// Seconds for messages: to the ns, without trailing zeros (0.15, not 0.15000000000000002).
fn secs(s: f64) -> String {
    if !s.is_finite() {
        return s.to_string();
    }
    let text = format!("{s:.9}");
    text.trim_end_matches('0').trim_end_matches('.').to_owned()
}

fn order_problem(topic: &str, previous_ns: &u64) -> String {
    if topic == ChannelId::Command.topic() {
        format!(
            "t does not increase (previous command at {previous_ns} ns); one command per log \
             time is needed"
        )
    } else {
        format!(
            "earlier than the previous position ({previous_ns} ns); the log is not in time order"
        )
    }
}

fn has(topics: &[String]) -> String {
    if topics.is_empty() {
        "no channels".to_owned()
    } else {
        format!("only {}", topics.join(", "))
    }
}

fn cut_note(cut_off_at: &Option<u64>) -> String {
    cut_off_at.map_or(String::new(), |b| {
        format!(" (the file was cut off at byte {b})")
    })
}

fn stale_note(dropped_stale: &usize) -> String {
    match dropped_stale {
        0 => String::new(),
        n => format!(" (after dropping the last {n}, whose position is stale)"),
    }
}

fn all_invalid(invalid: &usize) -> String {
    match invalid {
        0 => String::new(),
        n => format!(" flagged valid (all {n} are invalid)"),
    }
}

fn no_rows_detail(dropped_after_cut: &usize, last_command_ns: &Option<u64>) -> String {
    match (dropped_after_cut, last_command_ns) {
        (0, Some(c)) => format!("; the last command is at {c} ns"),
        (n, _) => format!("; {n} command(s) after the last position dropped at the cut"),
    }
}

/// A dataset read from an MCAP log, with what was noticed on the way.
#[derive(Debug, Clone)]
pub struct McapDataset {
    /// The rows.
    pub dataset: Dataset,
    /// `/pcm/command` messages read.
    pub commands: usize,
    /// Valid `/pcm/position` messages read.
    pub positions: usize,
    /// Commands logged before the first valid position (not in the dataset).
    pub skipped_commands: usize,
    /// Commands after the last recovered position of a cut-off file (not in the dataset).
    pub dropped_after_cut: usize,
    /// Commands at the end of the log whose position is stale (not in the dataset): the tracker
    /// stopped before the log ended.
    pub dropped_stale: usize,
    /// Positions flagged invalid (ignored).
    pub invalid_positions: usize,
    /// Where and why the file was cut off, if it has no footer.
    pub cut_off: Option<(u64, String)>,
    /// The control period (s) the rows were checked against: [`McapOptions::dt_s`], or the
    /// median interval (`None` with a single row and no `dt_s`).
    pub dt_s: Option<f64>,
    /// The position age bound (s) applied ([`McapOptions::max_position_age_s`] or its default).
    pub max_position_age_s: Option<f64>,
    /// The file name used in messages.
    pub file: String,
}

impl McapDataset {
    /// One line on what was read: rows and the messages they came from.
    pub fn summary(&self) -> String {
        format!(
            "{}: {} rows from {} {} and {} valid {} messages{}",
            self.file,
            self.dataset.len(),
            self.commands,
            ChannelId::Command.topic(),
            self.positions,
            ChannelId::Position.topic(),
            self.dt_s
                .map_or(String::new(), |dt| format!(", one every {} s", secs(dt)))
        )
    }

    /// Lines for stderr (`warning: …` / `note: …`); empty for a clean, complete log.
    pub fn notices(&self) -> Vec<String> {
        let mut out = Vec::new();
        let rows = self.dataset.len();
        if let Some((at, reason)) = &self.cut_off {
            out.push(format!(
                "warning: {} was cut off at byte {at} ({reason}); using the {rows} rows \
                 recovered before the cut{}",
                self.file,
                match self.dropped_after_cut {
                    0 => String::new(),
                    n => format!(
                        " (dropped {n} /pcm/command message(s) logged after the last \
                         recovered /pcm/position)"
                    ),
                }
            ));
        }
        if self.dropped_stale > 0 {
            out.push(format!(
                "warning: {}: dropped the last {} /pcm/command message(s): the arm was driven \
                 for more than {} s without a new /pcm/position (the tracker stopped before the \
                 log ended); using the {rows} rows before",
                self.file,
                self.dropped_stale,
                secs(self.max_position_age_s.unwrap_or(f64::INFINITY))
            ));
        }
        if self.invalid_positions > 0 {
            out.push(format!(
                "warning: {}: ignored {} /pcm/position message(s) flagged invalid",
                self.file, self.invalid_positions
            ));
        }
        if self.skipped_commands > 0 {
            out.push(format!(
                "note: {}: skipped {} /pcm/command message(s) logged before the first \
                 /pcm/position",
                self.file, self.skipped_commands
            ));
        }
        out
    }
}

/// Whether the file at `path` starts with the MCAP magic (false if it cannot be read).
pub fn is_mcap(path: &Path) -> bool {
    let mut head = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok_and(|()| head == MCAP_MAGIC)
}

/// Read the babbling dataset in the MCAP log at `path` (see the module docs for the rule and
/// the checks).
pub fn read(path: &Path, options: &McapOptions) -> Result<McapDataset, McapDatasetError> {
    let file = LogFile::open(path).map_err(|source| McapDatasetError::Log {
        file: path.display().to_string(),
        source,
    })?;
    from_log(&file, options)
}

/// A row being built: the command's log time and pressures, its position's log time and value,
/// and its position age (ns; 0 when not driven since the position).
struct Row {
    t_ns: u64,
    u: [f64; 6],
    x: [f64; 3],
    position_ns: u64,
    driven_since_ns: Option<u64>,
}

impl Row {
    fn age_ns(&self) -> u64 {
        self.driven_since_ns.map_or(0, |d| self.t_ns - d)
    }
}

/// The dataset in an opened log (see the module docs for the rule and the checks).
pub fn from_log(file: &LogFile, options: &McapOptions) -> Result<McapDataset, McapDatasetError> {
    let name = file.name().to_owned();
    if let Some((field, value, expected)) = options.invalid() {
        return Err(McapDatasetError::Options {
            file: name,
            field,
            value,
            expected,
        });
    }
    let cmd_topic = ChannelId::Command.topic();
    let pos_topic = ChannelId::Position.topic();
    let mut commands: Vec<(u64, [f64; 6])> = Vec::new();
    let mut positions: Vec<(u64, [f64; 3])> = Vec::new();
    let mut invalid_positions = 0;
    let mut last_command: Option<u64> = None;
    let mut last_position: Option<u64> = None;
    let mut it = file.messages();
    let message_error = |msg: &RecordedMessage, topic, schema, cause| McapDatasetError::Message {
        file: name.clone(),
        topic,
        log_time_ns: msg.log_time,
        schema,
        cause,
    };
    for msg in &mut it {
        let msg = msg.map_err(|source| McapDatasetError::Log {
            file: name.clone(),
            source,
        })?;
        let topic = msg.topic();
        if topic != cmd_topic && topic != pos_topic {
            continue;
        }
        let topic = if topic == cmd_topic {
            cmd_topic
        } else {
            pos_topic
        };
        if msg.channel.message_encoding != MESSAGE_ENCODING {
            return Err(McapDatasetError::Encoding {
                file: name,
                topic,
                found: msg.channel.message_encoding.clone(),
            });
        }
        if topic == cmd_topic {
            let c: CommandMsg = serde_json::from_slice(&msg.data)
                .map_err(|e| message_error(&msg, cmd_topic, ChannelId::Command.schema_name(), e))?;
            if let Some(i) = c.applied_kpa.iter().position(|v| !v.is_finite()) {
                return Err(McapDatasetError::NonFinite {
                    file: name,
                    topic,
                    log_time_ns: msg.log_time,
                    field: format!("applied_kpa[{i}] ({})", MUSCLES[i]),
                    value: c.applied_kpa[i],
                });
            }
            if let Some(prev) = last_command {
                if msg.log_time <= prev {
                    return Err(McapDatasetError::TimeOrder {
                        file: name,
                        topic,
                        log_time_ns: msg.log_time,
                        previous_ns: prev,
                    });
                }
            }
            last_command = Some(msg.log_time);
            commands.push((msg.log_time, c.applied_kpa));
        } else {
            let p: PositionMsg = serde_json::from_slice(&msg.data).map_err(|e| {
                message_error(&msg, pos_topic, ChannelId::Position.schema_name(), e)
            })?;
            if !p.valid {
                invalid_positions += 1;
                continue;
            }
            for (axis, v) in [("x", p.x), ("y", p.y), ("z", p.z)] {
                if !v.is_finite() {
                    return Err(McapDatasetError::NonFinite {
                        file: name,
                        topic,
                        log_time_ns: msg.log_time,
                        field: axis.to_owned(),
                        value: v,
                    });
                }
            }
            if let Some(prev) = last_position {
                if msg.log_time < prev {
                    return Err(McapDatasetError::TimeOrder {
                        file: name,
                        topic,
                        log_time_ns: msg.log_time,
                        previous_ns: prev,
                    });
                }
            }
            last_position = Some(msg.log_time);
            positions.push((msg.log_time, [p.x, p.y, p.z]));
        }
    }
    let cut_off = match it.status() {
        Some(FileStatus::CutOff {
            at_byte, reason, ..
        }) => Some((at_byte, reason)),
        _ => None,
    };
    let cut_off_at = cut_off.as_ref().map(|(b, _)| *b);
    let topics: BTreeSet<&str> = it.channels().map(|c| c.topic.as_str()).collect();
    for topic in [cmd_topic, pos_topic] {
        if !topics.contains(topic) {
            return Err(McapDatasetError::MissingChannel {
                file: name,
                topic,
                topics: topics.iter().map(|t| t.to_string()).collect(),
                cut_off_at,
            });
        }
    }
    if commands.is_empty() || positions.is_empty() {
        let (topic, invalid) = if commands.is_empty() {
            (cmd_topic, 0)
        } else {
            (pos_topic, invalid_positions)
        };
        return Err(McapDatasetError::NoMessages {
            file: name,
            topic,
            invalid,
            cut_off_at,
        });
    }

    let mut dropped_after_cut = 0;
    if cut_off.is_some() {
        let last = positions[positions.len() - 1].0;
        while commands.last().is_some_and(|c| c.0 > last) {
            commands.pop();
            dropped_after_cut += 1;
        }
    }
    let rows = pair(&commands, &positions);
    let skipped_commands = commands.len() - rows.len();
    if rows.is_empty() {
        return Err(McapDatasetError::NoRows {
            file: name,
            first_position_ns: positions[0].0,
            last_command_ns: commands.last().map(|c| c.0),
            dropped_after_cut,
            cut_off_at,
        });
    }

    // dt: given, or the median interval between rows (in ns, as the log times are).
    let median_ns = {
        let mut intervals: Vec<u64> = rows.windows(2).map(|w| w[1].t_ns - w[0].t_ns).collect();
        let mid = intervals.len() / 2;
        (!intervals.is_empty()).then(|| *intervals.select_nth_unstable(mid).1 as f64)
    };
    let dt_ns = options.dt_s.map(|dt| dt * 1e9).or(median_ns);
    let max_age_ns = match options.max_position_age_s {
        Some(a) => Some(a * 1e9),
        None => dt_ns.map(|dt| DEFAULT_POSITION_AGE_PERIODS * dt),
    };
    let stale = |r: &Row| max_age_ns.is_some_and(|m| r.age_ns() as f64 > m);

    // Stale rows at the end cannot put a window across the gap: drop them.
    let kept = rows.len() - rows.iter().rev().take_while(|r| stale(r)).count();
    let dropped_stale = rows.len() - kept;
    let rows = &rows[..kept];
    if rows.len() < options.min_rows {
        return Err(McapDatasetError::TooFewRows {
            file: name,
            rows: rows.len(),
            min_rows: options.min_rows,
            dropped_stale,
            cut_off_at,
        });
    }

    if let Some(dt) = dt_ns {
        let d = options.max_dt_deviation;
        let off = |i: u64| (i as f64 - dt).abs() > d * dt;
        let pairs = rows.windows(2);
        if let Some(first) = pairs.clone().find(|w| off(w[1].t_ns - w[0].t_ns)) {
            let all: Vec<u64> = pairs.map(|w| w[1].t_ns - w[0].t_ns).collect();
            let s = |ns: u64| ns as f64 / 1e9;
            let mut sorted = all.clone();
            sorted.sort_unstable();
            return Err(McapDatasetError::NonUniform {
                file: name,
                log_time_ns: first[1].t_ns,
                previous_ns: first[0].t_ns,
                dt_s: dt / 1e9,
                dt_given: options.dt_s.is_some(),
                max_deviation: d,
                outside: all.iter().filter(|&&i| off(i)).count(),
                intervals: all.len(),
                min_s: s(sorted[0]),
                max_s: s(sorted[sorted.len() - 1]),
                median_s: s(sorted[(sorted.len() - 1) / 2]),
            });
        }
    }
    if let (Some(first), Some(m)) = (rows.iter().find(|r| stale(r)), max_age_ns) {
        return Err(McapDatasetError::StalePosition {
            file: name,
            log_time_ns: first.t_ns,
            position_ns: first.position_ns,
            driven_since_ns: first.driven_since_ns.unwrap_or(first.t_ns),
            max_age_s: m / 1e9,
            stale_rows: rows.iter().filter(|r| stale(r)).count(),
        });
    }

    let mut ds = Dataset::default();
    for r in rows {
        let t = r.t_ns as f64 / 1e9;
        // Log times increase (checked above), but two of them close together on a device
        // clock far from 0 can round to the same f64 second.
        if let Some(&prev) = ds.t.last() {
            if t <= prev {
                return Err(McapDatasetError::TimeResolution {
                    file: name,
                    log_time_ns: r.t_ns,
                    t_s: t,
                    previous_s: prev,
                });
            }
        }
        ds.push(Sample { t, u: r.u, x: r.x });
    }
    Ok(McapDataset {
        dataset: ds,
        commands: commands.len() + dropped_after_cut,
        positions: positions.len(),
        skipped_commands,
        dropped_after_cut,
        dropped_stale,
        invalid_positions,
        cut_off,
        dt_s: dt_ns.map(|dt| dt / 1e9),
        max_position_age_s: max_age_ns.map(|m| m / 1e9),
        file: name,
    })
}

/// Pair each command with the latest position at or before it, and note since when the arm
/// was driven without a new position (module docs). Commands before the first position give
/// no row.
fn pair(commands: &[(u64, [f64; 6])], positions: &[(u64, [f64; 3])]) -> Vec<Row> {
    let mut rows = Vec::with_capacity(commands.len());
    let mut next = 0;
    let mut latest: Option<(u64, [f64; 3])> = None;
    let mut driven_since: Option<u64> = None;
    let mut previous_u: Option<&[f64; 6]> = None;
    for (t_ns, u) in commands {
        while next < positions.len() && positions[next].0 <= *t_ns {
            latest = Some(positions[next]);
            driven_since = None;
            next += 1;
        }
        if let Some((position_ns, x)) = latest {
            rows.push(Row {
                t_ns: *t_ns,
                u: *u,
                x,
                position_ns,
                driven_since_ns: driven_since,
            });
            // This command acts after the position: a change drives the arm from now on.
            if driven_since.is_none() && previous_u != Some(u) {
                driven_since = Some(*t_ns);
            }
        }
        previous_u = Some(u);
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use pcm_log::{Logger, LoggerOptions, PositionSource};

    /// Rows of one surrogate window and its target (`pcm_surrogate::MIN_ROWS`, which this crate
    /// cannot name: the surrogate depends on it).
    const MIN_ROWS: usize = 5;

    fn opts() -> McapOptions {
        McapOptions::default().with_min_rows(MIN_ROWS)
    }

    /// A log with commands and positions at the given (ns) times; positions are
    /// `[t_ns as mm, 0, 800]`, commands `[t_ns as kPa; 6]`.
    fn write_log(path: &Path, cmds: &[u64], poss: &[u64]) {
        let mut log = Logger::create(path, LoggerOptions::default()).unwrap();
        let mut events: Vec<(u64, bool)> = cmds.iter().map(|&t| (t, true)).collect();
        events.extend(poss.iter().map(|&t| (t, false)));
        events.sort();
        for (t, is_cmd) in events {
            if is_cmd {
                let u = [t as f64 / 1e6; 6];
                log.command(t, &CommandMsg::filtered([700.0; 6], u))
                    .unwrap();
            } else {
                let p = PositionMsg::new([t as f64 / 1e6, 0.0, 800.0], PositionSource::Tracker);
                log.position(t, &p).unwrap();
            }
        }
        log.finish().unwrap();
    }

    #[test]
    fn hardware_style_log_pairs_each_command_with_the_position_before_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("hw.mcap");
        // Command k at 100k ms + 1 ms, its position read 5 ms after; the tracker repeats
        // itself (not logged) after command 3; a position at exactly a command's time counts.
        let cmds: Vec<u64> = (0..8).map(|k| k * 100_000_000 + 1_000_000).collect();
        let mut poss: Vec<u64> = (0..8)
            .filter(|&k| k != 3)
            .map(|k| k * 100_000_000 + 6_000_000)
            .collect();
        poss.push(cmds[7]);
        write_log(&path, &cmds, &poss);
        let r = read(&path, &opts()).unwrap();
        assert_eq!(r.skipped_commands, 1);
        assert_eq!(r.notices().len(), 1, "{:?}", r.notices());
        let ds = &r.dataset;
        assert_eq!(ds.len(), 7);
        for (row, k) in (1..8usize).enumerate() {
            assert_eq!(ds.t[row], cmds[k] as f64 / 1e9);
            // The applied (after-filter) pressures, not the request.
            assert_eq!(ds.u[row], [cmds[k] as f64 / 1e6; 6]);
            let expected = match k {
                4 => poss[2],
                7 => cmds[7],
                _ => (k as u64 - 1) * 100_000_000 + 6_000_000,
            };
            assert_eq!(ds.x[row][0], expected as f64 / 1e6, "row {row}");
        }
    }

    /// The error and its sources, as `{:#}` of an `anyhow::Error` prints them.
    fn chain(e: &dyn std::error::Error) -> String {
        let mut text = e.to_string();
        let mut source = e.source();
        while let Some(s) = source {
            text = format!("{text}: {s}");
            source = s.source();
        }
        text
    }

    fn err_of(path: &Path) -> String {
        chain(&read(path, &opts()).unwrap_err())
    }

    #[test]
    fn bad_logs_name_the_file_the_channel_and_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let p = |n: &str| d.join(n);
        std::fs::write(p("text.mcap"), "t,u11\n1,2\n").unwrap();
        assert!(err_of(&p("text.mcap")).contains("not an MCAP file"));
        std::fs::write(p("empty.mcap"), "").unwrap();
        assert!(err_of(&p("empty.mcap")).contains("empty"));

        let mut log = Logger::create(p("metrics.mcap"), LoggerOptions::default()).unwrap();
        log.metrics(0, "train-dynamics", 0, &[("loss", 1.0)])
            .unwrap();
        log.finish().unwrap();
        let e = err_of(&p("metrics.mcap"));
        assert!(
            e.contains("metrics.mcap")
                && e.contains("no /pcm/command channel")
                && e.contains("/train/metrics"),
            "{e}"
        );

        write_log(&p("nopos.mcap"), &[1, 2, 3, 4, 5, 6], &[]);
        let e = err_of(&p("nopos.mcap"));
        assert!(e.contains("no /pcm/position channel"), "{e}");

        write_log(&p("few.mcap"), &[1, 2, 3, 4, 5, 6], &[3]);
        let e = err_of(&p("few.mcap"));
        assert!(e.contains("4 rows") && e.contains("at least 5"), "{e}");

        write_log(&p("late.mcap"), &[1, 2, 3], &[10]);
        let e = err_of(&p("late.mcap"));
        assert!(e.contains("no rows"), "{e}");

        let mut log = Logger::create(p("nan.mcap"), LoggerOptions::default()).unwrap();
        log.position(
            0,
            &PositionMsg::new([0.0, 0.0, 830.0], PositionSource::Twin),
        )
        .unwrap();
        for k in 1..8u64 {
            let mut u = [1.0; 6];
            if k == 5 {
                u[4] = f64::NAN;
            }
            log.command(k, &CommandMsg::unfiltered(u)).unwrap();
        }
        log.finish().unwrap();
        let e = err_of(&p("nan.mcap"));
        assert!(
            e.contains("/pcm/command") && e.contains("u22") && e.contains("NaN"),
            "{e}"
        );

        let mut log = Logger::create(p("posnan.mcap"), LoggerOptions::default()).unwrap();
        let mut bad = PositionMsg::new([0.0, f64::INFINITY, 830.0], PositionSource::Tracker);
        log.position(0, &bad).unwrap();
        bad.valid = false;
        log.position(1, &bad).unwrap();
        log.finish().unwrap();
        let e = err_of(&p("posnan.mcap"));
        assert!(
            e.contains("/pcm/position") && e.contains("y = inf") && e.contains("log time 0"),
            "{e}"
        );

        // Two commands at one log time (the writer keeps log times non-decreasing).
        let mut log = Logger::create(p("dup.mcap"), LoggerOptions::default()).unwrap();
        log.position(
            0,
            &PositionMsg::new([0.0, 0.0, 830.0], PositionSource::Twin),
        )
        .unwrap();
        for t in [1, 2, 3, 3, 4, 5, 6] {
            log.command(t, &CommandMsg::unfiltered([1.0; 6])).unwrap();
        }
        log.finish().unwrap();
        let e = err_of(&p("dup.mcap"));
        assert!(
            e.contains("does not increase") && e.contains("log time 3"),
            "{e}"
        );
    }

    #[test]
    fn invalid_positions_are_ignored_with_a_warning() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("inv.mcap");
        let mut log = Logger::create(&path, LoggerOptions::default()).unwrap();
        for k in 0..10u64 {
            let mut p = PositionMsg::new([k as f64, 0.0, 800.0], PositionSource::Tracker);
            p.valid = k != 4;
            if !p.valid {
                p.x = f64::NAN;
            }
            log.position(k * 10, &p).unwrap();
            log.command(k * 10 + 1, &CommandMsg::unfiltered([1.0; 6]))
                .unwrap();
        }
        log.finish().unwrap();
        let r = read(&path, &opts()).unwrap();
        assert_eq!(r.invalid_positions, 1);
        assert_eq!(r.dataset.x[4][0], 3.0);
        assert!(
            r.notices()[0].contains("flagged invalid"),
            "{:?}",
            r.notices()
        );
    }

    #[test]
    fn a_cut_off_log_gives_the_rows_before_the_cut_and_never_panics() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("full.mcap");
        let mut log = Logger::create(&path, LoggerOptions::default()).unwrap();
        for k in 0..200u64 {
            let t = k * 100_000_000;
            log.command(t, &CommandMsg::unfiltered([k as f64; 6]))
                .unwrap();
            if k % 20 == 9 {
                // A chunk that ends between a sample's command and its position.
                log.flush().unwrap();
            }
            log.position(
                t,
                &PositionMsg::new([k as f64, 0.0, 800.0], PositionSource::Twin),
            )
            .unwrap();
            if k % 20 == 19 {
                log.flush().unwrap();
            }
        }
        log.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let full = read(&path, &opts()).unwrap().dataset;
        assert_eq!(full.len(), 200);
        let mut cut_ok = 0;
        let mut dropped = 0;
        for cut in (0..bytes.len()).step_by(97).chain([bytes.len() - 1]) {
            let f = LogFile::from_bytes("cut.mcap", bytes[..cut].to_vec(), Default::default());
            let Ok(f) = f else { continue };
            match from_log(&f, &opts()) {
                Ok(r) => {
                    cut_ok += 1;
                    assert!(r.cut_off.is_some());
                    assert!(r.notices()[0].contains("cut off at byte"));
                    let n = r.dataset.len();
                    assert!(n >= MIN_ROWS);
                    assert_eq!(r.dataset, full.slice(0..n), "cut at {cut}");
                    dropped += r.dropped_after_cut;
                }
                Err(e) => {
                    let e = chain(&e);
                    assert!(e.contains("cut.mcap"), "{e}");
                }
            }
        }
        assert!(cut_ok > 3, "{cut_ok} cuts gave data");
        assert!(
            dropped > 0,
            "no cut fell between a command and its position"
        );
    }

    const MS: u64 = 1_000_000;

    /// A log of commands `(log time ns, pressure)` and tracker positions at the given log times
    /// (x = the time in ms).
    fn write_events(path: &Path, cmds: &[(u64, f64)], poss: &[u64]) {
        let mut log = Logger::create(path, LoggerOptions::default()).unwrap();
        let mut events: Vec<(u64, bool, f64)> = cmds.iter().map(|&(t, u)| (t, true, u)).collect();
        events.extend(poss.iter().map(|&t| (t, false, 0.0)));
        events.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.cmp(&b.1)));
        for (t, is_cmd, u) in events {
            if is_cmd {
                log.command(t, &CommandMsg::filtered([u; 6], [u; 6]))
                    .unwrap();
            } else {
                let p = PositionMsg::new([t as f64 / 1e6, 0.0, 800.0], PositionSource::Tracker);
                log.position(t, &p).unwrap();
            }
        }
        log.finish().unwrap();
    }

    /// `n` babbling commands (each a new pressure) every 100 ms from `t0`, hardware style: a
    /// position at `t0`, and each command followed 5 ms later by its position.
    fn babbling(t0: u64, n: u64) -> (Vec<(u64, f64)>, Vec<u64>) {
        let cmds: Vec<(u64, f64)> = (0..n)
            .map(|k| (t0 + k * 100 * MS, (t0 / MS + k) as f64))
            .collect();
        let poss = std::iter::once(t0)
            .chain(cmds.iter().map(|c| c.0 + 5 * MS))
            .collect();
        (cmds, poss)
    }

    fn read_err(path: &Path, o: &McapOptions) -> (McapDatasetError, String) {
        let e = read(path, o).unwrap_err();
        let text = chain(&e);
        (e, text)
    }

    #[test]
    fn a_pause_between_commands_is_an_error_naming_its_log_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pause.mcap");
        // 30 commands at dt = 0.1 s, a 2 s pause, 30 more.
        let (mut cmds, mut poss) = babbling(0, 30);
        let (c2, p2) = babbling(2900 * MS + 2000 * MS, 30);
        cmds.extend(c2);
        poss.extend(p2);
        write_events(&path, &cmds, &poss);
        let (e, text) = read_err(&path, &opts());
        let McapDatasetError::NonUniform {
            log_time_ns,
            previous_ns,
            dt_s,
            dt_given,
            outside,
            intervals,
            ..
        } = e
        else {
            panic!("{text}")
        };
        assert_eq!((log_time_ns, previous_ns), (4900 * MS, 2900 * MS));
        assert!((dt_s - 0.1).abs() < 1e-12 && !dt_given);
        assert_eq!((outside, intervals), (1, 59));
        for part in [
            "pause.mcap",
            "/pcm/command",
            "log time 4900000000 ns",
            "2 s since the previous command",
            "dt = 0.1 s (the median interval) ± 50% = [0.05, 0.15] s",
            "1 of 59 intervals",
        ] {
            assert!(text.contains(part), "{part:?} not in {text}");
        }
        // Given dt, the same; relaxed, the rows are read (across the pause: the caller's call).
        let o = opts().with_dt(0.1);
        assert!(matches!(
            read(&path, &o),
            Err(McapDatasetError::NonUniform { dt_given: true, .. })
        ));
        let relaxed = McapOptions {
            max_dt_deviation: f64::INFINITY,
            ..opts()
        };
        assert_eq!(read(&path, &relaxed).unwrap().dataset.len(), 60);
    }

    #[test]
    fn a_log_at_another_rate_than_the_given_dt_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fast.mcap");
        let cmds: Vec<(u64, f64)> = (0..50).map(|k| (k * 20 * MS, k as f64)).collect();
        let poss: Vec<u64> = cmds.iter().map(|c| c.0).collect();
        write_events(&path, &cmds, &poss);
        assert!((read(&path, &opts()).unwrap().dt_s.unwrap() - 0.02).abs() < 1e-12);
        let (e, text) = read_err(&path, &opts().with_dt(0.1));
        assert!(
            matches!(
                e,
                McapDatasetError::NonUniform {
                    outside: 49,
                    intervals: 49,
                    ..
                }
            ),
            "{text}"
        );
        assert!(
            text.contains("dt = 0.1 s (given)") && text.contains("median 0.02 s"),
            "{text}"
        );
    }

    #[test]
    fn a_tracker_that_stops_while_commands_go_on_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stale.mcap");
        // Babbling for 6 s; the tracker logs nothing from 2 s to 3 s, then comes back.
        let (cmds, mut poss) = babbling(0, 60);
        poss.retain(|&t| !(2000 * MS..3000 * MS).contains(&t));
        write_events(&path, &cmds, &poss);
        let (e, text) = read_err(&path, &opts());
        let McapDatasetError::StalePosition {
            log_time_ns,
            position_ns,
            driven_since_ns,
            max_age_s,
            stale_rows,
            ..
        } = e
        else {
            panic!("{text}")
        };
        // The last position is at 1905 ms; the arm is driven from the command at 2000 ms on,
        // and the first row more than 3 periods (0.3 s) after that is the one at 2400 ms.
        assert_eq!((position_ns, driven_since_ns), (1905 * MS, 2000 * MS));
        assert_eq!(log_time_ns, 2400 * MS);
        assert!((max_age_s - 0.3).abs() < 1e-12);
        assert_eq!(stale_rows, 7, "{text}");
        for part in [
            "stale.mcap",
            "/pcm/command message at log time 2400000000 ns",
            "stale /pcm/position",
            "from log time 1905000000 ns",
            "0.4 s without a new position",
            "at most 0.3",
        ] {
            assert!(text.contains(part), "{part:?} not in {text}");
        }
        // The bound is the caller's to relax.
        let relaxed = McapOptions {
            max_position_age_s: Some(1.5),
            ..opts()
        };
        assert_eq!(read(&path, &relaxed).unwrap().dataset.len(), 60);
    }

    #[test]
    fn stale_rows_at_the_end_are_dropped_with_a_warning() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tail.mcap");
        // The tracker stops at 4 s and the run goes on for 2 s (no window can cross that gap).
        let (cmds, mut poss) = babbling(0, 60);
        poss.retain(|&t| t < 4000 * MS);
        write_events(&path, &cmds, &poss);
        let r = read(&path, &opts()).unwrap();
        // Rows up to 4.3 s have a position at most 0.3 s old (driven from 4.0 s on).
        assert_eq!(r.dropped_stale, 16);
        assert_eq!(r.dataset.len(), 44);
        assert_eq!(*r.dataset.t.last().unwrap(), 4.3);
        let w = &r.notices()[0];
        assert!(
            w.contains("tail.mcap") && w.contains("dropped the last 16 /pcm/command"),
            "{w}"
        );
    }

    #[test]
    fn an_arm_at_rest_under_a_held_command_is_not_stale() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rest.mcap");
        // The hardware logs a position only when it changed: a command held for 2 s (the arm
        // at rest, nothing logged), then babbling again.
        let (mut cmds, mut poss) = babbling(0, 20);
        let held = cmds[19].1;
        let last = cmds[19].0;
        cmds.extend((1..=20).map(|k| (last + k * 100 * MS, held)));
        poss.push(last + 5 * MS);
        poss.dedup();
        let (c2, p2) = babbling(last + 2100 * MS, 20);
        cmds.extend(c2);
        poss.extend(p2);
        write_events(&path, &cmds, &poss);
        let r = read(&path, &opts()).unwrap();
        assert_eq!(r.dataset.len(), 60);
        assert!(r.notices().is_empty(), "{:?}", r.notices());
        // Rows of the hold pair with the position measured after the hold began.
        assert_eq!(r.dataset.x[39][0], (last + 5 * MS) as f64 / 1e6);
    }

    #[test]
    fn a_jittered_but_uniform_hardware_log_passes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("jitter.mcap");
        // Commands every 100 ms ± up to 20 ms (a fixed schedule that catches up after a late
        // cycle), each position 2 to 9 ms after its command, and now and then two cycles in a
        // row in which the tracker's frame did not advance (nothing logged).
        let mut state = 12345u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64
        };
        let mut cmds = Vec::new();
        let mut poss = vec![0];
        for k in 0..500u64 {
            let t = ((k * 100 + 25) as f64 + (rnd() - 0.5) * 40.0) * MS as f64;
            let t = t as u64;
            cmds.push((t, k as f64));
            let missed = k % 37 == 5 || k % 37 == 6;
            if !missed {
                poss.push(t + 2 * MS + (rnd() * 7.0 * MS as f64) as u64);
            }
        }
        write_events(&path, &cmds, &poss);
        let r = read(&path, &opts().with_dt(0.1)).unwrap();
        assert_eq!(r.dataset.len(), 500);
        assert!(r.notices().is_empty(), "{:?}", r.notices());
        let r = read(&path, &opts()).unwrap();
        assert!((r.dt_s.unwrap() - 0.1).abs() < 0.01, "{:?}", r.dt_s);
        assert!(r.summary().contains("500 rows"), "{}", r.summary());
    }

    #[test]
    fn errors_are_variants_a_caller_can_match() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("text.mcap"), "t,u11\n1,2\n").unwrap();
        let e = read(&d.join("text.mcap"), &opts()).unwrap_err();
        assert!(matches!(
            &e,
            McapDatasetError::Log {
                source: ReadError::NotMcap { .. },
                ..
            }
        ));
        // The reader's error is the source, not repeated.
        let source = std::error::Error::source(&e).unwrap().to_string();
        assert!(source.contains("text.mcap is not an MCAP file"), "{source}");
        assert_eq!(chain(&e).matches("not an MCAP file").count(), 1);

        write_log(&d.join("few.mcap"), &[1, 2, 3, 4, 5, 6], &[3]);
        assert!(matches!(
            read(&d.join("few.mcap"), &opts()),
            Err(McapDatasetError::TooFewRows {
                rows: 4,
                min_rows: 5,
                ..
            })
        ));
        assert_eq!(
            read(&d.join("few.mcap"), &McapOptions::default())
                .unwrap()
                .dataset
                .len(),
            4
        );
        write_log(&d.join("nopos.mcap"), &[1, 2, 3], &[]);
        assert!(matches!(
            read(&d.join("nopos.mcap"), &opts()),
            Err(McapDatasetError::MissingChannel {
                topic: "/pcm/position",
                ..
            })
        ));
        for bad in [
            McapOptions {
                dt_s: Some(0.0),
                ..opts()
            },
            McapOptions {
                max_dt_deviation: f64::NAN,
                ..opts()
            },
            McapOptions {
                max_position_age_s: Some(-1.0),
                ..opts()
            },
            McapOptions {
                min_rows: 0,
                ..opts()
            },
        ] {
            let e = chain(&read(&d.join("few.mcap"), &bad).unwrap_err());
            assert!(e.contains("few.mcap: invalid option"), "{e}");
        }
    }
}
