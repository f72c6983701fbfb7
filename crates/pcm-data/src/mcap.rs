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
//! Checks, each a clear error naming the file, the channel and the problem: both channels
//! present and non-empty, JSON messages of the pcm schemas, finite applied pressures and valid
//! positions, command log times (hence t) strictly increasing and position log times
//! non-decreasing in file order, at least [`MIN_ROWS`] rows. A file cut off by a crash gives
//! the rows recovered up to the cut, with a warning.

use anyhow::{anyhow, bail};
/// Fewest rows of a dataset (one surrogate window of T + 1 = 4 rows plus its target). TEMP
pub const MIN_ROWS: usize = 5;
use crate::{Dataset, Sample};
use pcm_log::channels::{MESSAGE_ENCODING, MUSCLES};
use pcm_log::{ChannelId, CommandMsg, FileStatus, LogFile, PositionMsg, RecordedMessage};
use std::collections::BTreeSet;
use std::io::Read;
use std::path::Path;

/// The first bytes of every MCAP file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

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
    /// Positions flagged invalid (ignored).
    pub invalid_positions: usize,
    /// Where and why the file was cut off, if it has no footer.
    pub cut_off: Option<(u64, String)>,
    /// The file name used in messages.
    pub file: String,
}

impl McapDataset {
    /// One line on what was read: rows and the messages they came from.
    pub fn summary(&self) -> String {
        format!(
            "{}: {} rows from {} {} and {} valid {} messages",
            self.file,
            self.dataset.len(),
            self.commands,
            ChannelId::Command.topic(),
            self.positions,
            ChannelId::Position.topic()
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

/// Read the babbling dataset in the MCAP log at `path` (see the module docs for the rule).
pub fn read(path: &Path) -> anyhow::Result<McapDataset> {
    let file = LogFile::open(path)?;
    from_log(&file)
}

/// A message's log time, as named in errors.
fn at(msg: &RecordedMessage) -> String {
    format!(
        "message at log time {} ns (t = {} s)",
        msg.log_time,
        msg.log_time as f64 / 1e9
    )
}

/// The dataset in an opened log (see the module docs for the rule).
pub fn from_log(file: &LogFile) -> anyhow::Result<McapDataset> {
    let name = file.name().to_owned();
    let cmd_topic = ChannelId::Command.topic();
    let pos_topic = ChannelId::Position.topic();
    let mut commands: Vec<(u64, [f64; 6])> = Vec::new();
    let mut positions: Vec<(u64, [f64; 3])> = Vec::new();
    let mut invalid_positions = 0;
    let mut last_command: Option<u64> = None;
    let mut last_position: Option<u64> = None;
    let mut it = file.messages();
    for msg in &mut it {
        let msg = msg?;
        let topic = msg.topic();
        if topic != cmd_topic && topic != pos_topic {
            continue;
        }
        if msg.channel.message_encoding != MESSAGE_ENCODING {
            bail!(
                "{name}: channel {topic} is encoded as {:?}, expected {MESSAGE_ENCODING:?}",
                msg.channel.message_encoding
            );
        }
        if topic == cmd_topic {
            let c: CommandMsg = serde_json::from_slice(&msg.data).map_err(|e| {
                anyhow!(
                    "{name}: {cmd_topic} {} is not a {} message: {e}",
                    at(&msg),
                    ChannelId::Command.schema_name()
                )
            })?;
            if let Some(i) = c.applied_kpa.iter().position(|v| !v.is_finite()) {
                bail!(
                    "{name}: {cmd_topic} {}: applied_kpa[{i}] ({}) = {} is not finite",
                    at(&msg),
                    MUSCLES[i],
                    c.applied_kpa[i]
                );
            }
            if let Some(prev) = last_command {
                if msg.log_time <= prev {
                    bail!(
                        "{name}: {cmd_topic} {}: t does not increase (previous command at {prev} \
                         ns); one command per log time is needed",
                        at(&msg)
                    );
                }
            }
            last_command = Some(msg.log_time);
            commands.push((msg.log_time, c.applied_kpa));
        } else {
            let p: PositionMsg = serde_json::from_slice(&msg.data).map_err(|e| {
                anyhow!(
                    "{name}: {pos_topic} {} is not a {} message: {e}",
                    at(&msg),
                    ChannelId::Position.schema_name()
                )
            })?;
            if !p.valid {
                invalid_positions += 1;
                continue;
            }
            for (axis, v) in [("x", p.x), ("y", p.y), ("z", p.z)] {
                if !v.is_finite() {
                    bail!(
                        "{name}: {pos_topic} {}: {axis} = {v} is not finite (the message is \
                         flagged valid)",
                        at(&msg)
                    );
                }
            }
            if let Some(prev) = last_position {
                if msg.log_time < prev {
                    bail!(
                        "{name}: {pos_topic} {}: earlier than the previous position ({prev} ns); \
                         the log is not in time order",
                        at(&msg)
                    );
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
    let cut_note = cut_off.as_ref().map_or(String::new(), |(b, _)| {
        format!(" (the file was cut off at byte {b})")
    });
    let topics: BTreeSet<&str> = it.channels().map(|c| c.topic.as_str()).collect();
    for topic in [cmd_topic, pos_topic] {
        if !topics.contains(topic) {
            let has = if topics.is_empty() {
                "no channels".to_owned()
            } else {
                format!(
                    "only {}",
                    topics.iter().copied().collect::<Vec<_>>().join(", ")
                )
            };
            bail!(
                "{name}: no {topic} channel (the log has {has}){cut_note}; a dataset needs the \
                 log of `pcm babble` or `pcm run-hw babble`, with {cmd_topic} and {pos_topic}"
            );
        }
    }
    if commands.is_empty() {
        bail!("{name}: channel {cmd_topic} has no messages{cut_note}");
    }
    if positions.is_empty() {
        let why = if invalid_positions > 0 {
            format!(" flagged valid (all {invalid_positions} are invalid)")
        } else {
            String::new()
        };
        bail!("{name}: channel {pos_topic} has no messages{why}{cut_note}");
    }

    let mut dropped_after_cut = 0;
    if cut_off.is_some() {
        let last = positions[positions.len() - 1].0;
        while commands.last().is_some_and(|c| c.0 > last) {
            commands.pop();
            dropped_after_cut += 1;
        }
    }
    let mut ds = Dataset::default();
    let mut skipped_commands = 0;
    let mut next = 0;
    let mut latest: Option<[f64; 3]> = None;
    for &(t_ns, u) in &commands {
        while next < positions.len() && positions[next].0 <= t_ns {
            latest = Some(positions[next].1);
            next += 1;
        }
        let Some(x) = latest else {
            skipped_commands += 1;
            continue;
        };
        let t = t_ns as f64 / 1e9;
        // Log times increase (checked above), but two of them close together on a device
        // clock far from 0 can round to the same f64 second.
        if let Some(&prev) = ds.t.last() {
            if t <= prev {
                bail!(
                    "{name}: {cmd_topic} message at log time {t_ns} ns: t = {t} s does not \
                     increase (previous {prev} s)"
                );
            }
        }
        ds.push(Sample { t, u, x });
    }
    if ds.is_empty() {
        bail!(
            "{name}: no {cmd_topic} message at or after the first {pos_topic} (log time {} ns{}): \
             no rows{cut_note}",
            positions[0].0,
            match (dropped_after_cut, commands.last()) {
                (0, Some(c)) => format!("; the last command is at {} ns", c.0),
                (n, _) => format!("; {n} command(s) after the last position dropped at the cut"),
            }
        );
    }
    if ds.len() < MIN_ROWS {
        bail!(
            "{name}: {} rows ({cmd_topic} messages paired with {pos_topic}), at least {MIN_ROWS} \
             needed for one window{cut_note}",
            ds.len()
        );
    }
    Ok(McapDataset {
        dataset: ds,
        commands: commands.len() + dropped_after_cut,
        positions: positions.len(),
        skipped_commands,
        dropped_after_cut,
        invalid_positions,
        cut_off,
        file: name,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pcm_log::{Logger, LoggerOptions, PositionSource};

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
        let r = read(&path).unwrap();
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

    fn err_of(path: &Path) -> String {
        format!("{:#}", read(path).unwrap_err())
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
        let r = read(&path).unwrap();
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
        let full = read(&path).unwrap().dataset;
        assert_eq!(full.len(), 200);
        let mut cut_ok = 0;
        let mut dropped = 0;
        for cut in (0..bytes.len()).step_by(97).chain([bytes.len() - 1]) {
            let f = LogFile::from_bytes("cut.mcap", bytes[..cut].to_vec(), Default::default());
            let Ok(f) = f else { continue };
            match from_log(&f) {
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
                    let e = format!("{e:#}");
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
}
