//! Recordings of pipeline messages as MCAP files.
//!
//! Every message is stored as CDR (little endian, the ROS 2 encoding) on a channel named after
//! its topic, with the message type's `ros2msg` definition as the channel's schema
//! ([`swarm_schemas::describe`]), so that MCAP tools in any language decode it. The log time of a
//! message is its fleet stamp (the scan's first beam for sensor messages, fleet time of receipt
//! for status messages); the publish time is the host clock when the recorder received it.
//!
//! - [`encode`] / [`decode`]: one message to and from CDR (a decoding error is an error, never a
//!   panic; a sequence longer than the type's capacity is refused, not cut).
//! - [`RecordingWriter`]: channels created on first use, chunks flushed at least every
//!   [`WriterOptions::flush_interval_ns`] so that a recorder killed with SIGKILL leaves every
//!   flushed chunk readable; rotation to a new file by size or time.
//! - [`Recording`]: reads a file, also one cut short (it keeps the messages up to the last whole
//!   record and says where it stopped).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Serialize};
use swarm_schemas::describe;
use swarm_schemas::topics::MessageKind;

/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "cdr";
/// The schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// CDR encapsulation header: plain CDR, little endian.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// What can go wrong with a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file could not be opened, written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP library refused a record.
    #[error("{path}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: mcap::McapError,
    },
    /// A message could not be encoded or decoded.
    #[error("CDR: {0}")]
    Cdr(String),
    /// A topic the pipeline does not use (its type is unknown).
    #[error("topic {0:?} carries no known message type")]
    UnknownTopic(String),
}

/// Encodes `value` as CDR (with its encapsulation header) into `out`, replacing its contents.
/// `out` keeps its capacity, so a reused buffer allocates nothing once it has grown.
pub fn encode<T: Serialize>(value: &T, out: &mut Vec<u8>) -> Result<(), RecordError> {
    out.clear();
    out.extend_from_slice(&CDR_LE);
    cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut *out, value).map_err(|e| RecordError::Cdr(e.to_string()))
}

/// Decodes a CDR message (either byte order, as its encapsulation header says).
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, RecordError> {
    let (header, body) = bytes.split_at_checked(4).ok_or_else(|| RecordError::Cdr("shorter than its header".into()))?;
    let decoded = match [header[0], header[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        other => return Err(RecordError::Cdr(format!("encapsulation {other:02x?} is not plain CDR"))),
    };
    let (value, used) = decoded.map_err(|e| RecordError::Cdr(e.to_string()))?;
    // Trailing bytes beyond alignment padding mean the sender wrote another type.
    if body.len() - used > 3 {
        return Err(RecordError::Cdr(format!("{} bytes left after the message", body.len() - used)));
    }
    Ok(value)
}

/// How a [`RecordingWriter`] writes.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Start a new file when the current one reaches this size (bytes); `None`: never.
    pub max_file_bytes: Option<u64>,
    /// Start a new file when the current one spans this much log time (ns); `None`: never.
    pub max_file_ns: Option<u64>,
    /// Close a chunk when it holds this many bytes.
    pub chunk_bytes: u64,
    /// Close the open chunk at least this often (ns of publish time), so a killed recorder loses
    /// at most this much.
    pub flush_interval_ns: u64,
    /// Metadata written into every file (record name `swarm`).
    pub metadata: BTreeMap<String, String>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            max_file_bytes: None,
            max_file_ns: None,
            chunk_bytes: 512 * 1024,
            flush_interval_ns: 1_000_000_000,
            metadata: BTreeMap::new(),
        }
    }
}

/// Per-topic counts of a recording session.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicCounts {
    /// Messages written.
    pub written: u64,
    /// Bytes of message data written.
    pub bytes: u64,
}

/// Writes messages into MCAP files, rotating by size or time.
pub struct RecordingWriter {
    base: PathBuf,
    options: WriterOptions,
    rotating: bool,
    file_index: u32,
    current: Option<OpenFile>,
    files: Vec<PathBuf>,
    counts: BTreeMap<String, TopicCounts>,
}

struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    schemas: BTreeMap<MessageKind, u16>,
    first_log_ns: Option<u64>,
    last_flush_ns: u64,
    bytes: u64,
    sequence: u32,
}

impl RecordingWriter {
    /// A writer to `path`. Without rotation the file is `path` itself; with rotation the files
    /// are `<stem>_000.mcap`, `<stem>_001.mcap`, … beside it.
    pub fn create(path: &Path, options: WriterOptions) -> Result<Self, RecordError> {
        let rotating = options.max_file_bytes.is_some() || options.max_file_ns.is_some();
        let mut w = Self {
            base: path.to_path_buf(),
            options,
            rotating,
            file_index: 0,
            current: None,
            files: Vec::new(),
            counts: BTreeMap::new(),
        };
        w.open_next()?;
        Ok(w)
    }

    fn next_path(&self) -> PathBuf {
        if !self.rotating {
            return self.base.clone();
        }
        let stem = self.base.file_stem().map_or("recording".into(), |s| s.to_string_lossy().into_owned());
        self.base.with_file_name(format!("{stem}_{:03}.mcap", self.file_index))
    }

    fn open_next(&mut self) -> Result<(), RecordError> {
        let path = self.next_path();
        self.file_index += 1;
        let file = File::create(&path).map_err(|source| RecordError::Io { path: path.clone(), source })?;
        let mcap_error = |path: &Path| {
            let path = path.to_path_buf();
            move |source| RecordError::Mcap { path, source }
        };
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(self.options.chunk_bytes))
            .profile("")
            .library(concat!("swarm-record ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 16, file))
            .map_err(mcap_error(&path))?;
        if !self.options.metadata.is_empty() {
            writer
                .write_metadata(&mcap::records::Metadata { name: "swarm".into(), metadata: self.options.metadata.clone() })
                .map_err(mcap_error(&path))?;
        }
        self.files.push(path.clone());
        self.current = Some(OpenFile {
            path,
            writer,
            channels: BTreeMap::new(),
            schemas: BTreeMap::new(),
            first_log_ns: None,
            last_flush_ns: 0,
            bytes: 0,
            sequence: 0,
        });
        Ok(())
    }

    /// Writes one encoded message of `topic` (`data` from [`encode`]).
    pub fn write(&mut self, topic: &str, log_time_ns: u64, publish_time_ns: u64, data: &[u8]) -> Result<(), RecordError> {
        let kind = MessageKind::of_topic(topic).ok_or_else(|| RecordError::UnknownTopic(topic.to_string()))?;
        if self.due_for_rotation(log_time_ns) {
            self.finish_current()?;
            self.open_next()?;
        }
        let file = self.current.as_mut().expect("a file is open between calls");
        let error = |source| RecordError::Mcap { path: file.path.clone(), source };
        let channel = match file.channels.get(topic) {
            Some(&id) => id,
            None => {
                let schema = match file.schemas.get(&kind) {
                    Some(&id) => id,
                    None => {
                        let id = file
                            .writer
                            .add_schema(&describe::schema_name(kind), SCHEMA_ENCODING, describe::ros2msg(kind).as_bytes())
                            .map_err(|e| RecordError::Mcap { path: file.path.clone(), source: e })?;
                        file.schemas.insert(kind, id);
                        id
                    }
                };
                let id = file
                    .writer
                    .add_channel(schema, topic, MESSAGE_ENCODING, &BTreeMap::new())
                    .map_err(|e| RecordError::Mcap { path: file.path.clone(), source: e })?;
                file.channels.insert(topic.to_string(), id);
                id
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: file.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        file.writer.write_to_known_channel(&header, data).map_err(error)?;
        file.sequence = file.sequence.wrapping_add(1);
        file.first_log_ns.get_or_insert(log_time_ns);
        file.bytes += data.len() as u64 + 31; // the message record's own fields
        let counts = match self.counts.get_mut(topic) {
            Some(c) => c,
            None => self.counts.entry(topic.to_string()).or_default(),
        };
        counts.written += 1;
        counts.bytes += data.len() as u64;
        if file.last_flush_ns == 0 {
            file.last_flush_ns = publish_time_ns; // the interval counts from the file's first message
        }
        if publish_time_ns.saturating_sub(file.last_flush_ns) >= self.options.flush_interval_ns {
            file.last_flush_ns = publish_time_ns;
            file.writer.flush().map_err(|e| RecordError::Mcap { path: file.path.clone(), source: e })?;
        }
        Ok(())
    }

    fn due_for_rotation(&self, log_time_ns: u64) -> bool {
        let Some(file) = &self.current else { return false };
        let by_size = self.options.max_file_bytes.is_some_and(|max| file.bytes >= max);
        let by_time = match (self.options.max_file_ns, file.first_log_ns) {
            (Some(max), Some(first)) => log_time_ns.saturating_sub(first) >= max,
            _ => false,
        };
        by_size || by_time
    }

    /// Closes the open chunk and writes it out (also done by [`write`](Self::write) every
    /// `flush_interval_ns`).
    pub fn flush(&mut self) -> Result<(), RecordError> {
        match &mut self.current {
            Some(f) => f.writer.flush().map_err(|source| RecordError::Mcap { path: f.path.clone(), source }),
            None => Ok(()),
        }
    }

    fn finish_current(&mut self) -> Result<(), RecordError> {
        if let Some(mut f) = self.current.take() {
            f.writer.finish().map_err(|source| RecordError::Mcap { path: f.path.clone(), source })?;
            use std::io::Write;
            f.writer.into_inner().flush().map_err(|source| RecordError::Io { path: f.path.clone(), source })?;
        }
        Ok(())
    }

    /// Writes the summary (index, statistics) and closes the file; returns the files written.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, RecordError> {
        self.finish_current()?;
        Ok(std::mem::take(&mut self.files))
    }

    /// Messages and bytes written per topic so far.
    pub fn counts(&self) -> &BTreeMap<String, TopicCounts> {
        &self.counts
    }

    /// The files opened so far (the last one is being written).
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }
}

/// One message of a recording.
#[derive(Debug, Clone)]
pub struct RecordedMessage {
    /// Its topic.
    pub topic: String,
    /// Its log time (fleet stamp, ns).
    pub log_time_ns: u64,
    /// When the recorder received it (host clock, ns).
    pub publish_time_ns: u64,
    /// CDR bytes ([`decode`]).
    pub data: Vec<u8>,
}

/// The messages of one MCAP file, read in file order.
#[derive(Debug, Default)]
pub struct Recording {
    /// The messages up to the end, or up to where the file was cut.
    pub messages: Vec<RecordedMessage>,
    /// Why reading stopped before the file's end (a recorder killed mid-write), if it did.
    pub cut: Option<String>,
    /// The `swarm` metadata record, if the file has one.
    pub metadata: BTreeMap<String, String>,
}

impl Recording {
    /// Reads `path`. A file that is not MCAP is an error; a file cut short is not: its messages
    /// up to the last whole record are returned, with [`cut`](Self::cut) saying where it ended.
    pub fn read(path: &Path) -> Result<Self, RecordError> {
        let bytes = std::fs::read(path).map_err(|source| RecordError::Io { path: path.to_path_buf(), source })?;
        Self::parse(&bytes).map_err(|source| RecordError::Mcap { path: path.to_path_buf(), source })
    }

    /// Reads an MCAP file's bytes (see [`read`](Self::read)).
    ///
    /// The records are walked here, not by `mcap`'s linear reader: of the records this project
    /// writes, only header, metadata, schema, channel, message and (uncompressed) chunk records
    /// are parsed (with `mcap::read::parse_record`), each after its length was checked against
    /// what is left. The fuzz target `mcap_recording` found `mcap` 0.26 indexing out of bounds
    /// on a short attachment record and on a chunk whose inner record overruns it; such records
    /// are skipped or end the reading, as a cut file does.
    pub fn parse(bytes: &[u8]) -> Result<Self, mcap::McapError> {
        use mcap::records::{op, Record};
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(mcap::McapError::BadMagic);
        }
        let mut out = Recording::default();
        let mut channels: BTreeMap<u16, String> = BTreeMap::new();
        let mut rest = &bytes[mcap::MAGIC.len()..];
        let mut records = 0u64;
        while !rest.is_empty() {
            if rest.starts_with(mcap::MAGIC) && rest.len() == mcap::MAGIC.len() {
                break; // the closing magic
            }
            let Some((opcode, body, after)) = next_record(rest) else {
                out.cut = Some(format!("after {records} records: the next one is cut short"));
                break;
            };
            rest = after;
            records += 1;
            let parsed = match opcode {
                op::HEADER | op::METADATA | op::SCHEMA | op::CHANNEL | op::MESSAGE | op::CHUNK => {
                    mcap::read::parse_record(opcode, body)
                }
                op::FOOTER => break,
                _ => continue, // indexes, statistics, attachments: not needed to read messages
            };
            match parsed {
                Ok(Record::Channel(c)) => {
                    channels.insert(c.id, c.topic.clone());
                }
                Ok(Record::Metadata(m)) if m.name == "swarm" => out.metadata = m.metadata,
                Ok(Record::Message { header, data }) => out.push(&channels, header, &data),
                Ok(Record::Chunk { header, data }) => {
                    if !header.compression.is_empty() {
                        out.cut = Some(format!("chunk at record {records}: compressed ({}), not read", header.compression));
                        break;
                    }
                    let mut inner = &data[..];
                    while !inner.is_empty() {
                        let Some((opcode, body, after)) = next_record(inner) else {
                            out.cut = Some(format!("chunk at record {records}: its records overrun it"));
                            return Ok(out);
                        };
                        inner = after;
                        if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                            continue;
                        }
                        match mcap::read::parse_record(opcode, body) {
                            Ok(Record::Channel(c)) => {
                                channels.insert(c.id, c.topic.clone());
                            }
                            Ok(Record::Message { header, data }) => out.push(&channels, header, &data),
                            Ok(_) => {}
                            Err(e) => {
                                out.cut = Some(format!("inside chunk {records}: {e}"));
                                return Ok(out);
                            }
                        }
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    out.cut = Some(format!("record {records}: {e}"));
                    break;
                }
            }
        }
        Ok(out)
    }

    fn push(&mut self, channels: &BTreeMap<u16, String>, header: mcap::records::MessageHeader, data: &[u8]) {
        // A message on a channel never announced cannot be placed; MCAP requires the channel first.
        if let Some(topic) = channels.get(&header.channel_id) {
            self.messages.push(RecordedMessage {
                topic: topic.clone(),
                log_time_ns: header.log_time,
                publish_time_ns: header.publish_time,
                data: data.to_vec(),
            });
        }
    }

    /// The messages of `topic`, decoded.
    pub fn decoded<T: DeserializeOwned>(&self, topic: &str) -> impl Iterator<Item = Result<T, RecordError>> + '_ {
        let topic = topic.to_string();
        self.messages.iter().filter(move |m| m.topic == topic).map(|m| decode(&m.data))
    }

    /// The topics in the recording, in first-seen order.
    pub fn topics(&self) -> Vec<String> {
        let mut seen: Vec<String> = Vec::new();
        for m in &self.messages {
            if !seen.iter().any(|t| *t == m.topic) {
                seen.push(m.topic.clone());
            }
        }
        seen
    }
}

/// The record at the start of `data` — opcode, body, and what follows — if it is whole.
fn next_record(data: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let len = usize::try_from(u64::from_le_bytes(data.get(1..9)?.try_into().ok()?)).ok()?;
    let end = len.checked_add(9)?;
    (end <= data.len()).then(|| (data[0], &data[9..end], &data[end..]))
}

/// The raw scans of one or more recordings, per stream, in stamp order.
#[derive(Debug, Default)]
pub struct RecordedScans {
    /// The earliest stamp of any scan (ns); 0 when there is none.
    pub first_stamp_ns: i64,
    /// `(vehicle, sensor)` and its scans, sorted by stream.
    pub streams: Vec<((u32, u32), Vec<swarm_schemas::LaserScan>)>,
    /// Messages on scan topics that did not decode, or whose header names another stream.
    pub refused: u64,
    /// Where a file was cut short, per file.
    pub cuts: Vec<String>,
}

/// Reads the `v*/s*/scan` topics of `paths` (the files of one rotated recording, in order).
pub fn read_scans(paths: &[PathBuf]) -> Result<RecordedScans, RecordError> {
    let mut streams: BTreeMap<(u32, u32), Vec<swarm_schemas::LaserScan>> = BTreeMap::new();
    let mut out = RecordedScans::default();
    for path in paths {
        let recording = Recording::read(path)?;
        if let Some(cut) = &recording.cut {
            out.cuts.push(format!("{}: {cut}", path.display()));
        }
        for m in &recording.messages {
            let Some(stream) = swarm_schemas::topics::parse_scan(&m.topic) else { continue };
            match decode::<swarm_schemas::LaserScan>(&m.data) {
                Ok(scan) if (scan.header.vehicle_id, scan.header.sensor_id) == stream => {
                    streams.entry(stream).or_default().push(scan)
                }
                _ => out.refused += 1,
            }
        }
    }
    for scans in streams.values_mut() {
        // Stable: scans with equal stamps keep their recorded order.
        scans.sort_by_key(|s| s.header.stamp.ns);
    }
    out.first_stamp_ns = streams.values().filter_map(|s| s.first()).map(|s| s.header.stamp.ns).min().unwrap_or(0);
    out.streams = streams.into_iter().collect();
    Ok(out)
}

#[cfg(test)]
mod tests;
