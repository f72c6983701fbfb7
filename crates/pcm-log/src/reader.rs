//! Reading pcm MCAP logs, complete or cut off, without trusting a single length field.
//!
//! [`LogFile::open`] checks the magic and the header record and looks for the footer. A file
//! with a valid footer is *complete*: its summary section (schemas, channels, statistics) is
//! parsed and CRC-checked, and everything inside it must be consistent, otherwise the read fails
//! with a typed [`ReadError`]. A file without footer is *cut off* (a crash, a full disk, a copy
//! in progress): [`LogFile::messages`] then scans the records linearly and yields every message
//! of every complete record, and the scan ends at the first record that runs past the end of the
//! file — "cut off at byte N" ([`FileStatus::CutOff`]).
//!
//! The record walker is our own: every length is checked against the bytes that are actually
//! there before it is used, chunks are decompressed into buffers bounded by
//! [`ReadOptions::max_chunk_bytes`], chunk CRCs are checked, and record bodies are parsed by
//! bounds-checked parsers of our own (`wire`; the mcap crate's `parse_record` allocates whatever a
//! corrupt string length declares, up to 4 GiB — found by fuzzing). Attachments, indexes and
//! unknown records are skipped unparsed.

use crate::channels::MESSAGE_ENCODING;
use crate::wire;
use mcap::records::op;
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;
use std::sync::Arc;

/// Size of a record's opcode and length prefix.
const RECORD_PREFIX: usize = 1 + 8;
/// Size of the footer record including its prefix: opcode, length, summary_start,
/// summary_offset_start, summary_crc.
const FOOTER_RECORD: usize = RECORD_PREFIX + 8 + 8 + 4;

/// Errors of the reader. Each names the file and, where there is one, the byte offset.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {file}: {cause}")]
    Io {
        /// The file.
        file: String,
        /// The OS error (in the message, not chained, so `{:#}` does not repeat it).
        cause: std::io::Error,
    },
    /// Zero bytes.
    #[error("{file} is empty (0 bytes), not an MCAP file")]
    Empty {
        /// The file.
        file: String,
    },
    /// The first bytes are not the MCAP magic.
    #[error("{file} is not an MCAP file: it starts with {found}, expected the MCAP magic 89 4d 43 41 50 30 0d 0a")]
    NotMcap {
        /// The file.
        file: String,
        /// The first bytes, in hex.
        found: String,
    },
    /// The file ends before its header record is complete.
    #[error("{file} has a truncated MCAP header: the file is only {len} bytes long ({reason})")]
    TruncatedHeader {
        /// The file.
        file: String,
        /// File length.
        len: u64,
        /// What is missing.
        reason: String,
    },
    /// The file ends with the MCAP magic but its footer is unusable.
    #[error("{file}: bad footer: {reason}")]
    BadFooter {
        /// The file.
        file: String,
        /// What is wrong.
        reason: String,
    },
    /// The summary section of a complete file is corrupt.
    #[error("{file}: corrupt summary section at byte {offset}: {reason}")]
    BadSummary {
        /// The file.
        file: String,
        /// Byte offset.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A record that cannot be parsed, or whose length does not fit where it is.
    #[error("{file}: corrupt record (opcode {opcode:#04x}) at byte {offset}: {reason}")]
    BadRecord {
        /// The file.
        file: String,
        /// Byte offset of the record.
        offset: u64,
        /// Its opcode.
        opcode: u8,
        /// What is wrong.
        reason: String,
    },
    /// A chunk whose content is inconsistent (sizes, inner records, decompression).
    #[error("{file}: corrupt chunk at byte {offset}: {reason}")]
    BadChunk {
        /// The file.
        file: String,
        /// Byte offset of the chunk record.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A chunk whose CRC does not match its content.
    #[error("{file}: corrupt chunk at byte {offset}: CRC mismatch (stored {stored:08x}, computed {computed:08x})")]
    BadChunkCrc {
        /// The file.
        file: String,
        /// Byte offset of the chunk record.
        offset: u64,
        /// CRC in the chunk header.
        stored: u32,
        /// CRC of the decompressed content.
        computed: u32,
    },
    /// A chunk larger than [`ReadOptions::max_chunk_bytes`].
    #[error("{file}: chunk at byte {offset} claims {size} uncompressed bytes, more than the limit of {limit} (corrupt, or raise ReadOptions::max_chunk_bytes)")]
    ChunkTooLarge {
        /// The file.
        file: String,
        /// Byte offset of the chunk record.
        offset: u64,
        /// Claimed uncompressed size.
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// A chunk compression other than none, zstd, lz4.
    #[error("{file}: chunk at byte {offset} uses unsupported compression {name:?} (supported: none, zstd, lz4)")]
    UnsupportedCompression {
        /// The file.
        file: String,
        /// Byte offset of the chunk record.
        offset: u64,
        /// The compression name.
        name: String,
    },
    /// A message on a channel that was never defined.
    #[error("{file}: message at byte {offset} refers to channel {channel}, which is not defined before it")]
    UnknownChannel {
        /// The file.
        file: String,
        /// Byte offset of the message (or its chunk).
        offset: u64,
        /// The channel id.
        channel: u16,
    },
    /// The data disagrees with the summary of a complete file.
    #[error("{file}: data and summary disagree: {reason}")]
    SummaryMismatch {
        /// The file.
        file: String,
        /// What differs.
        reason: String,
    },
    /// A message that is not the JSON its channel says.
    #[error(
        "{file}: message on {topic} (log time {log_time} ns) is not valid {expected}: {reason}"
    )]
    BadMessage {
        /// The file.
        file: String,
        /// Its topic.
        topic: String,
        /// Its log time.
        log_time: u64,
        /// What was expected.
        expected: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Reader limits.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Largest uncompressed chunk accepted (bytes); bounds the memory a corrupt size can claim.
    pub max_chunk_bytes: u64,
    /// Check chunk and summary CRCs (where the writer stored them).
    pub check_crcs: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            max_chunk_bytes: 256 * 1024 * 1024,
            check_crcs: true,
        }
    }
}

/// A channel as defined in the file, with its schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Channel id in the file.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding (pcm: `json`).
    pub message_encoding: String,
    /// Schema name (empty when the channel has no schema).
    pub schema_name: String,
    /// Schema encoding (pcm: `jsonschema`).
    pub schema_encoding: String,
    /// Schema bytes.
    pub schema: Vec<u8>,
}

/// One message read from a file.
#[derive(Debug, Clone)]
pub struct RecordedMessage {
    /// Its channel.
    pub channel: Arc<ChannelInfo>,
    /// Per-channel sequence number.
    pub sequence: u32,
    /// Log time (ns).
    pub log_time: u64,
    /// Publish time (ns): the caller's stamp before the non-decreasing guard.
    pub publish_time: u64,
    /// The message bytes.
    pub data: Vec<u8>,
    /// Byte offset of the record that held it (the chunk, for chunked messages).
    pub offset: u64,
    file: Arc<str>,
}

impl RecordedMessage {
    /// Its topic.
    pub fn topic(&self) -> &str {
        &self.channel.topic
    }

    /// The message as UTF-8 text.
    pub fn text(&self) -> Result<&str, ReadError> {
        std::str::from_utf8(&self.data).map_err(|e| self.bad("UTF-8 text", e.to_string()))
    }

    /// The message parsed as JSON (for `json`-encoded channels).
    pub fn json(&self) -> Result<serde_json::Value, ReadError> {
        if self.channel.message_encoding != MESSAGE_ENCODING {
            return Err(self.bad(
                "JSON",
                format!("channel encoding is {:?}", self.channel.message_encoding),
            ));
        }
        serde_json::from_slice(&self.data).map_err(|e| self.bad("JSON", e.to_string()))
    }

    fn bad(&self, expected: &'static str, reason: String) -> ReadError {
        ReadError::BadMessage {
            file: self.file.to_string(),
            topic: self.channel.topic.clone(),
            log_time: self.log_time,
            expected,
            reason,
        }
    }
}

/// Whether a file was finished properly.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum FileStatus {
    /// Footer, summary and data section all present and consistent.
    Complete,
    /// No footer: the data was recovered up to `at_byte`, the first byte not read.
    CutOff {
        /// First byte not recovered (the start of the incomplete record, or the file length).
        at_byte: u64,
        /// File length.
        file_len: u64,
        /// Why the scan stopped there.
        reason: String,
    },
}

/// Per-channel figures of a [`LogSummary`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChannelSummary {
    /// Channel id.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Schema name.
    pub schema: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Messages read.
    pub messages: u64,
    /// First log time (ns), if any message.
    pub first_ns: Option<u64>,
    /// Last log time (ns), if any message.
    pub last_ns: Option<u64>,
    /// Mean rate (messages − 1) / (last − first) in Hz, with at least two messages apart in time.
    pub rate_hz: Option<f64>,
}

/// What a file contains.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LogSummary {
    /// The file.
    pub file: String,
    /// File size in bytes.
    pub file_len: u64,
    /// Complete or cut off.
    pub status: FileStatus,
    /// Header profile.
    pub profile: String,
    /// Header library (the writer).
    pub library: String,
    /// Messages read, all channels.
    pub messages: u64,
    /// Chunks read.
    pub chunks: u64,
    /// Earliest log time (ns).
    pub start_ns: Option<u64>,
    /// Latest log time (ns).
    pub end_ns: Option<u64>,
    /// Channels by id.
    pub channels: Vec<ChannelSummary>,
    /// Metadata records (name, key/values), in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
}

impl LogSummary {
    /// The summary of `topic`, if the file defines it.
    pub fn channel(&self, topic: &str) -> Option<&ChannelSummary> {
        self.channels.iter().find(|c| c.topic == topic)
    }
}

/// The parsed footer and summary section of a complete file.
#[derive(Debug, Clone)]
struct SummarySection {
    /// Where the data section ends (the summary start, or the footer when there is no summary).
    data_end: usize,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    message_count: Option<u64>,
}

/// An MCAP file in memory, ready to be summarised or read.
#[derive(Debug)]
pub struct LogFile {
    name: Arc<str>,
    data: Vec<u8>,
    options: ReadOptions,
    profile: String,
    library: String,
    /// Offset of the first record after the header.
    body_start: usize,
    summary: Option<SummarySection>,
}

/// Lowercase hex of at most the first 16 bytes.
fn hex_prefix(data: &[u8]) -> String {
    let head: Vec<String> = data.iter().take(16).map(|b| format!("{b:02x}")).collect();
    let more = if data.len() > 16 { " …" } else { "" };
    format!("{}{more}", head.join(" "))
}

fn read_u64(data: &[u8], at: usize) -> Option<u64> {
    let bytes = data.get(at..at.checked_add(8)?)?;
    let mut b = [0u8; 8];
    b.copy_from_slice(bytes);
    Some(u64::from_le_bytes(b))
}

/// One raw record: opcode, body range, offset.
struct RawRecord<'a> {
    opcode: u8,
    body: &'a [u8],
    offset: usize,
}

/// The outcome of reading one record prefix in `data[pos..end]`.
enum Next<'a> {
    Record(RawRecord<'a>),
    /// Exactly at `end`.
    End,
    /// The record starting at `pos` runs past `end`; the message says how.
    Incomplete(String),
}

fn next_record(data: &[u8], pos: usize, end: usize) -> Next<'_> {
    if pos >= end {
        return Next::End;
    }
    let avail = end - pos;
    if avail < RECORD_PREFIX {
        return Next::Incomplete(format!(
            "{avail} trailing bytes, too few for a record header"
        ));
    }
    let opcode = data[pos];
    let len = read_u64(data, pos + 1).unwrap_or(u64::MAX);
    let room = (avail - RECORD_PREFIX) as u64;
    if len > room {
        let claim = if len == u64::MAX {
            "an unfinished length (the writer had not closed it)".to_owned()
        } else {
            format!("{len} bytes")
        };
        return Next::Incomplete(format!(
            "record (opcode {opcode:#04x}) claims {claim} but only {room} follow"
        ));
    }
    let start = pos + RECORD_PREFIX;
    // len <= room < usize::MAX, so the cast and the addition are exact.
    let body = &data[start..start + len as usize];
    Next::Record(RawRecord {
        opcode,
        body,
        offset: pos,
    })
}

fn channel_info(
    ch: wire::Channel,
    schemas: &HashMap<u16, (String, String, Vec<u8>)>,
) -> Result<ChannelInfo, String> {
    let (schema_name, schema_encoding, schema) = if ch.schema_id == 0 {
        (String::new(), String::new(), Vec::new())
    } else {
        schemas.get(&ch.schema_id).cloned().ok_or_else(|| {
            format!(
                "channel {} refers to undefined schema {}",
                ch.topic, ch.schema_id
            )
        })?
    };
    Ok(ChannelInfo {
        id: ch.id,
        topic: ch.topic,
        message_encoding: ch.message_encoding,
        schema_name,
        schema_encoding,
        schema,
    })
}

impl LogFile {
    /// Read and check the file at `path` (see the module docs).
    pub fn open(path: impl AsRef<Path>) -> Result<LogFile, ReadError> {
        LogFile::open_with(path, ReadOptions::default())
    }

    /// [`LogFile::open`] with explicit limits.
    pub fn open_with(path: impl AsRef<Path>, options: ReadOptions) -> Result<LogFile, ReadError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let data = std::fs::read(path).map_err(|cause| ReadError::Io {
            file: name.clone(),
            cause,
        })?;
        LogFile::from_bytes(&name, data, options)
    }

    /// Check the bytes `data` of a file called `name` (used in errors).
    pub fn from_bytes(
        name: &str,
        data: Vec<u8>,
        options: ReadOptions,
    ) -> Result<LogFile, ReadError> {
        let file = name.to_owned();
        let magic = mcap::MAGIC;
        if data.is_empty() {
            return Err(ReadError::Empty { file });
        }
        if data.len() < magic.len() {
            return Err(if magic.starts_with(&data) {
                ReadError::TruncatedHeader {
                    file,
                    len: data.len() as u64,
                    reason: "it ends inside the magic".into(),
                }
            } else {
                ReadError::NotMcap {
                    file,
                    found: hex_prefix(&data),
                }
            });
        }
        if &data[..magic.len()] != magic {
            return Err(ReadError::NotMcap {
                file,
                found: hex_prefix(&data),
            });
        }
        if let Some(&opcode) = data.get(magic.len()) {
            if opcode != op::HEADER {
                return Err(ReadError::BadRecord {
                    file,
                    offset: magic.len() as u64,
                    opcode,
                    reason: "the first record must be the header (opcode 0x01)".into(),
                });
            }
        }
        let header = match next_record(&data, magic.len(), data.len()) {
            Next::Record(r) => r,
            Next::End => {
                return Err(ReadError::TruncatedHeader {
                    file,
                    len: data.len() as u64,
                    reason: "nothing after the magic".into(),
                })
            }
            Next::Incomplete(reason) => {
                return Err(ReadError::TruncatedHeader {
                    file,
                    len: data.len() as u64,
                    reason,
                })
            }
        };
        let (profile, library) = match wire::header(header.body) {
            Ok(h) => (h.profile, h.library),
            Err(reason) => {
                return Err(ReadError::BadRecord {
                    file,
                    offset: header.offset as u64,
                    opcode: op::HEADER,
                    reason,
                })
            }
        };
        let body_start = header.offset + RECORD_PREFIX + header.body.len();
        let mut log = LogFile {
            name: Arc::from(name),
            data,
            options,
            profile,
            library,
            body_start,
            summary: None,
        };
        log.summary = log.read_footer()?;
        Ok(log)
    }

    /// The footer and summary, if the file ends with a footer and the magic.
    fn read_footer(&self) -> Result<Option<SummarySection>, ReadError> {
        let data = &self.data;
        let magic = mcap::MAGIC;
        if data.len() < self.body_start + FOOTER_RECORD + magic.len()
            || &data[data.len() - magic.len()..] != magic
        {
            return Ok(None);
        }
        let bad = |reason: String| ReadError::BadFooter {
            file: self.name.to_string(),
            reason,
        };
        let footer_pos = data.len() - magic.len() - FOOTER_RECORD;
        let opcode = data[footer_pos];
        let len = read_u64(data, footer_pos + 1).unwrap_or(0);
        if opcode != op::FOOTER || len != (FOOTER_RECORD - RECORD_PREFIX) as u64 {
            return Err(bad(format!(
                "the file ends with the MCAP magic, but the {FOOTER_RECORD} bytes before it are not a footer record (opcode {opcode:#04x}, length {len})"
            )));
        }
        let body = &data[footer_pos + RECORD_PREFIX..footer_pos + FOOTER_RECORD];
        let footer = wire::footer(body).map_err(bad)?;
        let summary_start = footer.summary_start;
        if summary_start == 0 {
            return Ok(Some(SummarySection {
                data_end: footer_pos,
                channels: HashMap::new(),
                message_count: None,
            }));
        }
        if summary_start < self.body_start as u64 || summary_start > footer_pos as u64 {
            return Err(bad(format!(
                "summary start {summary_start} lies outside the file body ({}..{footer_pos})",
                self.body_start
            )));
        }
        let start = summary_start as usize;
        if self.options.check_crcs && footer.summary_crc != 0 {
            // CRC of the summary section and the footer up to (excluding) the CRC field.
            let computed = crc32fast::hash(&data[start..footer_pos + FOOTER_RECORD - 4]);
            if computed != footer.summary_crc {
                return Err(ReadError::BadSummary {
                    file: self.name.to_string(),
                    offset: summary_start,
                    reason: format!(
                        "summary CRC mismatch (stored {:08x}, computed {computed:08x})",
                        footer.summary_crc
                    ),
                });
            }
        }
        let bad_summary = |offset: usize, reason: String| ReadError::BadSummary {
            file: self.name.to_string(),
            offset: offset as u64,
            reason,
        };
        let mut schemas = HashMap::new();
        let mut channels = HashMap::new();
        let mut message_count = None;
        let mut pos = start;
        loop {
            let rec = match next_record(data, pos, footer_pos) {
                Next::End => break,
                Next::Incomplete(reason) => return Err(bad_summary(pos, reason)),
                Next::Record(r) => r,
            };
            pos = rec.offset + RECORD_PREFIX + rec.body.len();
            match rec.opcode {
                op::SCHEMA => {
                    let sc = wire::schema(rec.body).map_err(|r| bad_summary(rec.offset, r))?;
                    schemas.insert(sc.id, (sc.name, sc.encoding, sc.data));
                }
                op::CHANNEL => {
                    let ch = wire::channel(rec.body).map_err(|r| bad_summary(rec.offset, r))?;
                    let info =
                        channel_info(ch, &schemas).map_err(|r| bad_summary(rec.offset, r))?;
                    channels.insert(info.id, Arc::new(info));
                }
                op::STATISTICS => {
                    message_count = Some(
                        wire::statistics_message_count(rec.body)
                            .map_err(|r| bad_summary(rec.offset, r))?,
                    );
                }
                _ => {}
            }
        }
        Ok(Some(SummarySection {
            data_end: start,
            channels,
            message_count,
        }))
    }

    /// The file name used in messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// File size in bytes.
    pub fn len(&self) -> u64 {
        self.data.len() as u64
    }

    /// Whether the file has no bytes (never true for an opened file).
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Whether the file has a valid footer (it may still turn out corrupt while reading).
    pub fn has_footer(&self) -> bool {
        self.summary.is_some()
    }

    /// Iterate over every message in file order. On a complete file any inconsistency is an
    /// error; on a cut-off file the iteration ends at the first incomplete record and
    /// [`Messages::status`] says where. The iterator ends after the first error.
    pub fn messages(&self) -> Messages<'_> {
        let (end, channels) = match &self.summary {
            Some(s) => (s.data_end, s.channels.clone()),
            None => (self.data.len(), HashMap::new()),
        };
        Messages {
            file: self,
            pos: self.body_start,
            end,
            chunk: None,
            schemas: HashMap::new(),
            channels,
            finished: false,
            status: None,
            chunks: 0,
            metadata: Vec::new(),
        }
    }

    /// Read everything once and summarise it: channels, counts, rates, time range, status.
    pub fn summary(&self) -> Result<LogSummary, ReadError> {
        #[derive(Default)]
        struct Acc {
            count: u64,
            first: Option<u64>,
            last: Option<u64>,
        }
        let mut acc: BTreeMap<u16, Acc> = BTreeMap::new();
        let mut it = self.messages();
        let mut total = 0u64;
        let (mut start, mut end) = (None::<u64>, None::<u64>);
        for msg in it.by_ref() {
            let msg = msg?;
            total += 1;
            let a = acc.entry(msg.channel.id).or_default();
            a.count += 1;
            a.first = Some(a.first.map_or(msg.log_time, |f| f.min(msg.log_time)));
            a.last = Some(a.last.map_or(msg.log_time, |l| l.max(msg.log_time)));
            start = Some(start.map_or(msg.log_time, |s| s.min(msg.log_time)));
            end = Some(end.map_or(msg.log_time, |e| e.max(msg.log_time)));
        }
        let status = it.status().unwrap_or(FileStatus::Complete);
        if let (FileStatus::Complete, Some(expected)) =
            (&status, self.summary.as_ref().and_then(|s| s.message_count))
        {
            if expected != total {
                return Err(ReadError::SummaryMismatch {
                    file: self.name.to_string(),
                    reason: format!(
                        "statistics say {expected} messages, the data section holds {total}"
                    ),
                });
            }
        }
        let mut channels: Vec<ChannelSummary> = it
            .channels
            .values()
            .map(|c| {
                let a = acc.remove(&c.id).unwrap_or_default();
                let rate_hz = match (a.first, a.last) {
                    (Some(f), Some(l)) if a.count >= 2 && l > f => {
                        Some((a.count - 1) as f64 / ((l - f) as f64 * 1e-9))
                    }
                    _ => None,
                };
                ChannelSummary {
                    id: c.id,
                    topic: c.topic.clone(),
                    schema: c.schema_name.clone(),
                    message_encoding: c.message_encoding.clone(),
                    messages: a.count,
                    first_ns: a.first,
                    last_ns: a.last,
                    rate_hz,
                }
            })
            .collect();
        channels.sort_by_key(|c| c.id);
        Ok(LogSummary {
            file: self.name.to_string(),
            file_len: self.len(),
            status,
            profile: self.profile.clone(),
            library: self.library.clone(),
            messages: total,
            chunks: it.chunks,
            start_ns: start,
            end_ns: end,
            channels,
            metadata: it.metadata,
        })
    }
}

/// A decompressed chunk being walked.
struct ChunkCursor {
    records: Vec<u8>,
    pos: usize,
    offset: u64,
}

/// Iterator over the messages of a [`LogFile`] (see [`LogFile::messages`]).
pub struct Messages<'a> {
    file: &'a LogFile,
    pos: usize,
    end: usize,
    chunk: Option<ChunkCursor>,
    schemas: HashMap<u16, (String, String, Vec<u8>)>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    finished: bool,
    status: Option<FileStatus>,
    chunks: u64,
    metadata: Vec<(String, BTreeMap<String, String>)>,
}

impl Messages<'_> {
    /// After the iteration ended without error: whether the file was complete or where it was
    /// cut off. `None` while iterating or after an error.
    pub fn status(&self) -> Option<FileStatus> {
        self.status.clone()
    }

    /// Chunks read so far.
    pub fn chunks(&self) -> u64 {
        self.chunks
    }

    /// Channels defined so far, by id.
    pub fn channels(&self) -> impl Iterator<Item = &Arc<ChannelInfo>> {
        self.channels.values()
    }

    fn file_name(&self) -> String {
        self.file.name.to_string()
    }

    fn cut_off(&mut self, at: usize, reason: String) {
        self.status = Some(FileStatus::CutOff {
            at_byte: at as u64,
            file_len: self.file.len(),
            reason,
        });
        self.finished = true;
    }

    /// Handle a schema or channel record (top level or in a chunk).
    fn define(&mut self, opcode: u8, body: &[u8], offset: u64) -> Result<(), ReadError> {
        let bad = |reason: String| ReadError::BadRecord {
            file: self.file_name(),
            offset,
            opcode,
            reason,
        };
        if opcode == op::SCHEMA {
            let sc = wire::schema(body).map_err(bad)?;
            self.schemas.insert(sc.id, (sc.name, sc.encoding, sc.data));
        } else {
            let ch = wire::channel(body).map_err(bad)?;
            let info = channel_info(ch, &self.schemas).map_err(bad)?;
            self.channels.insert(info.id, Arc::new(info));
        }
        Ok(())
    }

    fn message(&self, body: &[u8], offset: u64, opcode: u8) -> Result<RecordedMessage, ReadError> {
        let header = wire::message(body).map_err(|reason| ReadError::BadRecord {
            file: self.file_name(),
            offset,
            opcode,
            reason,
        })?;
        let channel = self
            .channels
            .get(&header.channel_id)
            .cloned()
            .ok_or_else(|| ReadError::UnknownChannel {
                file: self.file_name(),
                offset,
                channel: header.channel_id,
            })?;
        Ok(RecordedMessage {
            channel,
            sequence: header.sequence,
            log_time: header.log_time,
            publish_time: header.publish_time,
            data: header.data.to_vec(),
            offset,
            file: self.file.name.clone(),
        })
    }

    /// Decompress and check one chunk record.
    fn open_chunk(&self, body: &[u8], offset: u64) -> Result<ChunkCursor, ReadError> {
        let file = self.file_name();
        let header = match wire::chunk(body) {
            Ok(h) => h,
            Err(reason) => {
                return Err(ReadError::BadChunk {
                    file,
                    offset,
                    reason,
                })
            }
        };
        let size = header.uncompressed_size;
        let limit = self.file.options.max_chunk_bytes;
        if size > limit {
            return Err(ReadError::ChunkTooLarge {
                file,
                offset,
                size,
                limit,
            });
        }
        let bad = |reason: String| ReadError::BadChunk {
            file: file.clone(),
            offset,
            reason,
        };
        let records =
            decompress(&header.compression, header.records, size).map_err(|e| match e {
                Decompress::Unsupported => ReadError::UnsupportedCompression {
                    file: file.clone(),
                    offset,
                    name: header.compression.clone(),
                },
                Decompress::Failed(reason) => bad(reason),
            })?;
        if records.len() as u64 != size {
            return Err(bad(format!(
                "header says {size} uncompressed bytes, the {} data holds {}",
                if header.compression.is_empty() {
                    "uncompressed"
                } else {
                    &header.compression
                },
                records.len()
            )));
        }
        if self.file.options.check_crcs && header.uncompressed_crc != 0 {
            let computed = crc32fast::hash(&records);
            if computed != header.uncompressed_crc {
                return Err(ReadError::BadChunkCrc {
                    file,
                    offset,
                    stored: header.uncompressed_crc,
                    computed,
                });
            }
        }
        Ok(ChunkCursor {
            records,
            pos: 0,
            offset,
        })
    }

    /// The next message from the open chunk, if any (closing it when walked through).
    fn next_in_chunk(&mut self) -> Option<Result<RecordedMessage, ReadError>> {
        loop {
            let chunk = self.chunk.as_mut()?;
            let offset = chunk.offset;
            let (opcode, body_range) =
                match next_record(&chunk.records, chunk.pos, chunk.records.len()) {
                    Next::End => {
                        self.chunk = None;
                        return None;
                    }
                    Next::Incomplete(reason) => {
                        let at = chunk.pos;
                        return Some(Err(ReadError::BadChunk {
                            file: self.file_name(),
                            offset,
                            reason: format!("inner record at chunk byte {at}: {reason}"),
                        }));
                    }
                    Next::Record(r) => {
                        let start = r.offset + RECORD_PREFIX;
                        (r.opcode, start..start + r.body.len())
                    }
                };
            chunk.pos = body_range.end;
            // Take the buffer out while the record is handled, to borrow self freely.
            let records = std::mem::take(&mut chunk.records);
            let body = &records[body_range];
            let result = match opcode {
                op::SCHEMA | op::CHANNEL => self.define(opcode, body, offset).map(|()| None),
                op::MESSAGE => self.message(body, offset, opcode).map(Some),
                _ => Ok(None),
            };
            if let Some(chunk) = self.chunk.as_mut() {
                chunk.records = records;
            }
            match result {
                Ok(Some(m)) => return Some(Ok(m)),
                Ok(None) => {}
                Err(e) => return Some(Err(e)),
            }
        }
    }

    fn advance(&mut self) -> Option<Result<RecordedMessage, ReadError>> {
        loop {
            if let Some(m) = self.next_in_chunk() {
                return Some(m);
            }
            if self.finished {
                return None;
            }
            let complete = self.file.summary.is_some();
            let data = &self.file.data;
            let rec = match next_record(data, self.pos, self.end) {
                Next::End => {
                    if complete {
                        self.status = Some(FileStatus::Complete);
                        self.finished = true;
                    } else {
                        let at = self.pos;
                        self.cut_off(
                            at,
                            "the file ends after a complete record, without data end or footer"
                                .into(),
                        );
                    }
                    return None;
                }
                Next::Incomplete(reason) => {
                    if complete {
                        self.finished = true;
                        return Some(Err(ReadError::BadRecord {
                            file: self.file_name(),
                            offset: self.pos as u64,
                            opcode: data[self.pos],
                            reason: format!("{reason} before the summary section"),
                        }));
                    }
                    let at = self.pos;
                    self.cut_off(at, reason);
                    return None;
                }
                Next::Record(r) => r,
            };
            let offset = rec.offset as u64;
            self.pos = rec.offset + RECORD_PREFIX + rec.body.len();
            let result = match rec.opcode {
                op::SCHEMA | op::CHANNEL => {
                    self.define(rec.opcode, rec.body, offset).map(|()| None)
                }
                op::MESSAGE => self.message(rec.body, offset, rec.opcode).map(Some),
                op::CHUNK => self.open_chunk(rec.body, offset).map(|c| {
                    self.chunks += 1;
                    self.chunk = Some(c);
                    None
                }),
                op::METADATA => match wire::metadata(rec.body) {
                    Ok(m) => {
                        self.metadata.push(m);
                        Ok(None)
                    }
                    Err(reason) => Err(ReadError::BadRecord {
                        file: self.file_name(),
                        offset,
                        opcode: rec.opcode,
                        reason,
                    }),
                },
                op::DATA_END if !complete => {
                    let at = self.file.data.len();
                    self.cut_off(
                        at,
                        "the data section is complete, but the summary and footer are missing"
                            .into(),
                    );
                    Ok(None)
                }
                // Headers again, indexes, attachments (not parsed, see the module docs),
                // unknown opcodes: skipped.
                _ => Ok(None),
            };
            match result {
                Ok(Some(m)) => return Some(Ok(m)),
                Ok(None) => {}
                Err(e) => {
                    self.finished = true;
                    self.chunk = None;
                    return Some(Err(e));
                }
            }
        }
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RecordedMessage, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        let item = self.advance();
        if matches!(item, Some(Err(_))) {
            self.finished = true;
            self.chunk = None;
            self.status = None;
        }
        item
    }
}

enum Decompress {
    Unsupported,
    Failed(String),
}

/// Decompress `data` into at most `size + 1` bytes (so an overlong stream is detected without
/// inflating it all).
fn decompress(compression: &str, data: &[u8], size: u64) -> Result<Vec<u8>, Decompress> {
    let cap = usize::try_from(size.min(data.len() as u64 * 8 + 4096)).unwrap_or(4096);
    let limit = size.saturating_add(1);
    let mut out = Vec::with_capacity(cap);
    let read = |r: &mut dyn Read, out: &mut Vec<u8>| {
        r.take(limit)
            .read_to_end(out)
            .map(|_| ())
            .map_err(|e| Decompress::Failed(format!("{compression} decompression failed: {e}")))
    };
    match compression {
        "" => out.extend_from_slice(data),
        "zstd" => {
            let mut d = zstd::stream::read::Decoder::with_buffer(data)
                .map_err(|e| Decompress::Failed(format!("zstd decoder: {e}")))?;
            read(&mut d, &mut out)?;
        }
        "lz4" => {
            let mut d = lz4::Decoder::new(data)
                .map_err(|e| Decompress::Failed(format!("lz4 decoder: {e}")))?;
            read(&mut d, &mut out)?;
        }
        _ => return Err(Decompress::Unsupported),
    }
    Ok(out)
}
