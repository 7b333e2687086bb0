//! MCAP files (rosbag2's default storage since Iron), streamed record by record.
//!
//! ```text
//! file   = magic record* magic;  record = opcode u8, length u64, body
//! Chunk  = start u64, end u64, uncompressed_size u64, crc u32, compression string, records (u64 + bytes)
//! inside a chunk: the same records (Schema, Channel, Message) one after another
//! ```
//!
//! The `mcap` crate's sans-io reader splits the file into records, fed in reads this module bounds
//! by the bytes the file has left. It yields chunks whole (its own chunk decompression loops
//! forever on some corrupt lz4 chunks): [`super::chunk`] decompresses them, and `mcap::parse_record`
//! parses the records inside. One chunk (rosbag2 writes about 1 MiB) is held at a time.
//!
//! The topics and counts come from the summary section (its Channel and Statistics records, found
//! through the footer) when the file has one, so describing a bag does not read its messages.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use mcap::records::{op, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::bag::{damaged, MessageIter, RawMessage, TopicStats};
use super::chunk;
use super::error::{DamageLog, RobotError};
use super::wire::Wire;

/// The largest record accepted (a message, or a chunk as stored): a bound on what a corrupt length can make
/// the reader reserve.
const RECORD_LIMIT: usize = super::bag::MESSAGE_LIMIT as usize;

/// Reads from the file in pieces of at least this size.
const READ_SIZE: usize = 1 << 16;

struct Channel {
    topic: Rc<str>,
    type_name: Rc<str>,
    wire: Option<Wire>,
    encoding: String,
}

/// What the records so far declared, and which topics are wanted.
struct Tables {
    path: PathBuf,
    file_rc: Rc<Path>,
    want: Option<HashSet<String>>,
    schemas: HashMap<u16, Rc<str>>,
    channels: HashMap<u16, Channel>,
}

struct Scan {
    tables: Tables,
    file: File,
    /// The file's length, and the bytes of it not read yet.
    len: u64,
    remaining: u64,
    reader: LinearReader,
    /// Where the next record starts in the file (the reader emits every record after the magic).
    offset: u64,
    /// The current chunk's decompressed records, and the position in them, and where the chunk starts in the file.
    chunk: Vec<u8>,
    chunk_pos: usize,
    chunk_at: u64,
    /// Where damage is noted and read past; `None`: damage is an error.
    log: Option<DamageLog>,
    /// Set at damage that ends the file: what is left of the current chunk is read, then nothing.
    ended: bool,
}

/// All messages of the MCAP file at `path` (those of the `want` topics only, if given), in file order.
/// With `log`, damage is noted there and read past: a file cut off is read up to the cut (the complete records
/// of a chunk cut off included), a chunk that does not decompress or parse is passed over.
pub(crate) fn messages(
    path: &Path,
    want: Option<HashSet<String>>,
    log: Option<DamageLog>,
) -> Result<MessageIter, RobotError> {
    let file = super::open_regular(path)?;
    let remaining = file.metadata().map_err(|e| RobotError::io(path, e))?.len();
    let options = LinearReaderOptions::default()
        .with_record_length_limit(RECORD_LIMIT)
        .with_emit_chunks(true);
    let mut scan = Scan {
        tables: Tables {
            path: path.to_path_buf(),
            file_rc: path.into(),
            want,
            schemas: HashMap::new(),
            channels: HashMap::new(),
        },
        file,
        len: remaining,
        remaining,
        reader: LinearReader::new_with_options(options),
        offset: mcap::MAGIC.len() as u64,
        chunk: Vec::new(),
        chunk_pos: 0,
        chunk_at: 0,
        log,
        ended: false,
    };
    Ok(crate::bag::until_first_error(move || scan.next_message()))
}

impl Tables {
    fn bad(&self, what: impl std::fmt::Display) -> RobotError {
        RobotError::bad_file(&self.path, format!("not a readable MCAP file: {what}"))
    }
}

/// The records this reader uses (schemas, channels, messages, chunks, statistics), parsed; `None` for any other. The length
/// prefixes of their strings, maps and byte arrays are checked against the record first: the `mcap` crate
/// reserves what a prefix says before reading it, so a corrupt 2 GB string length would be a 2 GB allocation.
fn parse_record(opcode: u8, body: &[u8]) -> Result<Option<Record<'_>>, String> {
    let mut at = Lengths { body, at: 0 };
    match opcode {
        op::SCHEMA => {
            at.skip(2)?;
            at.string()?;
            at.string()?;
            at.prefixed(4)?;
        }
        op::CHANNEL => {
            at.skip(4)?;
            at.string()?;
            at.string()?;
            let map = at.prefixed(4)?;
            let mut entries = Lengths { body: map, at: 0 };
            while entries.at < map.len() {
                entries.string()?;
                entries.string()?;
            }
        }
        op::CHUNK => {
            at.skip(8 + 8 + 8 + 4)?;
            at.string()?;
            at.prefixed(8)?;
        }
        op::STATISTICS => {
            at.skip(8 + 2 + 4 + 4 + 4 + 4 + 8 + 8)?;
            at.prefixed(4)?;
        }
        op::MESSAGE => {}
        _ => return Ok(None),
    }
    mcap::parse_record(opcode, body)
        .map(Some)
        .map_err(|e| e.to_string())
}

/// A walk over a record's fields that checks each length prefix against what is left.
struct Lengths<'a> {
    body: &'a [u8],
    at: usize,
}

impl<'a> Lengths<'a> {
    fn skip(&mut self, n: usize) -> Result<(), String> {
        if self.body.len() - self.at < n {
            return Err(format!("record of {} bytes is cut short", self.body.len()));
        }
        self.at += n;
        Ok(())
    }

    /// A `width`-byte little-endian length and that many bytes.
    fn prefixed(&mut self, width: usize) -> Result<&'a [u8], String> {
        let start = self.at;
        self.skip(width)?;
        let mut len = [0u8; 8];
        len[..width].copy_from_slice(&self.body[start..start + width]);
        let len = u64::from_le_bytes(len);
        let left = (self.body.len() - self.at) as u64;
        if len > left {
            return Err(format!(
                "a length of {len} bytes with {left} left in the record"
            ));
        }
        let bytes = &self.body[self.at..self.at + len as usize];
        self.at += len as usize;
        Ok(bytes)
    }

    fn string(&mut self) -> Result<(), String> {
        self.prefixed(4).map(|_| ())
    }
}

impl Scan {
    /// Damage at `offset`: the error to yield, or `None` once it is noted (then the scan reads on, or, when
    /// `ends_file`, stops after the current chunk).
    fn damage(&mut self, offset: u64, what: String, ends_file: bool) -> Option<RobotError> {
        self.ended |= ends_file;
        damaged(
            self.log.as_ref(),
            &self.tables.path,
            offset,
            what,
            ends_file,
        )
    }

    fn next_message(&mut self) -> Option<Result<RawMessage, RobotError>> {
        loop {
            if self.chunk_pos < self.chunk.len() {
                let chunk = std::mem::take(&mut self.chunk);
                let next = self.chunk_record(&chunk);
                self.chunk = chunk;
                match next {
                    Ok(Some(m)) => return Some(Ok(m)),
                    Ok(None) => continue,
                    Err(e) => return Some(Err(e)),
                }
            }
            if self.ended {
                return None;
            }
            let event = match self.reader.next_event()? {
                Ok(e) => e,
                Err(mcap::McapError::BadMagic) if self.offset == mcap::MAGIC.len() as u64 => {
                    return Some(Err(self
                        .tables
                        .bad("it does not start with the MCAP magic")))
                }
                Err(mcap::McapError::UnexpectedEof) => {
                    // A file cut inside its magic is cut before its first record.
                    let at = self.offset.min(self.len);
                    let salvaged = self.salvage_tail(at);
                    let what = match &salvaged {
                        Some((n, _)) => format!(
                            "the file ends inside a chunk, {n} bytes of whose records were read"
                        ),
                        None => "the file ends inside a record".to_string(),
                    };
                    if let Some(e) = self.damage(at, what, true) {
                        return Some(Err(e));
                    }
                    if let Some((_, records)) = salvaged {
                        self.chunk = records;
                        self.chunk_pos = 0;
                        self.chunk_at = at;
                    }
                    continue;
                }
                Err(e) => {
                    let at = self.offset;
                    return self
                        .damage(at, format!("not a readable MCAP record: {e}"), true)
                        .map(Err);
                }
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    // The hint comes from lengths in the file: never reserve more than it has left.
                    let left = usize::try_from(self.remaining).unwrap_or(usize::MAX);
                    let buf = self.reader.insert(need.max(READ_SIZE).min(left));
                    let read = match self.file.read(buf) {
                        Ok(r) => r,
                        Err(e) => return Some(Err(RobotError::io(&self.tables.path, e))),
                    };
                    self.remaining = self.remaining.saturating_sub(read as u64);
                    self.reader.notify_read(read);
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            let at = self.offset;
            self.offset += 9 + data.len() as u64;
            let record = match parse_record(opcode, data) {
                Ok(Some(r)) => r,
                Ok(None) => continue,
                Err(e) => {
                    let what = format!("not a readable MCAP record: {e}");
                    return self.damage(at, what, true).map(Err);
                }
            };
            if let Record::Chunk { header, data } = record {
                match chunk::decompress(&header.compression, &data, header.uncompressed_size) {
                    Ok(records) => {
                        self.chunk = records;
                        self.chunk_pos = 0;
                        self.chunk_at = at;
                    }
                    Err(e) if e.starts_with("unknown compression") => {
                        return Some(Err(self.tables.bad(format!("chunk at offset {at}: {e}"))))
                    }
                    Err(e) => {
                        // A chunk within the limit is decompressed as far as it goes (its data may be cut by
                        // zeros where a power loss left the file's size written before its data), and the
                        // whole records that far are read; one over the limit is refused before decompressing.
                        let size = header.uncompressed_size;
                        let salvaged = (size <= chunk::CHUNK_LIMIT)
                            .then(|| whole_records(&header.compression, &data, size))
                            .filter(|(n, _)| *n > 0);
                        let what = match &salvaged {
                            Some((n, _)) => format!(
                                "a chunk that does not decompress: {e}; its data decompresses to {n} bytes of whole records, which were read"
                            ),
                            None => format!("a chunk that does not decompress: {e}"),
                        };
                        if let Some(e) = self.damage(at, what, false) {
                            return Some(Err(e));
                        }
                        if let Some((_, records)) = salvaged {
                            self.chunk = records;
                            self.chunk_pos = 0;
                            self.chunk_at = at;
                        }
                    }
                }
                continue;
            }
            match table_record(&mut self.tables, self.log.as_ref(), record, at) {
                Ok(Some(m)) => return Some(Ok(m)),
                Ok(None) => {}
                Err(e) => return Some(Err(e)),
            }
        }
    }

    /// The complete records of a chunk cut off by the end of the file at `at` (its records decompressed as far as
    /// its data goes), with the bytes they take; `None` if the record at `at` is not a chunk, or holds no complete
    /// record.
    fn salvage_tail(&mut self, at: u64) -> Option<(usize, Vec<u8>)> {
        // opcode, length, start, end, uncompressed size, crc, compression string, records length
        let mut head = [0u8; 9 + 8 + 8 + 8 + 4 + 4];
        self.file.seek(SeekFrom::Start(at)).ok()?;
        self.file.read_exact(&mut head).ok()?;
        if head[0] != op::CHUNK {
            return None;
        }
        let size = u64::from_le_bytes(head[25..33].try_into().ok()?);
        let name_len = u32::from_le_bytes(head[37..41].try_into().ok()?);
        if name_len > 64 {
            return None;
        }
        let mut name = vec![0u8; name_len as usize + 8];
        self.file.read_exact(&mut name).ok()?;
        let compression = std::str::from_utf8(&name[..name_len as usize])
            .ok()?
            .to_string();
        let mut data = Vec::new();
        // What is left of the file, at most what the chunk's records may take compressed.
        (&mut self.file)
            .take(chunk::CHUNK_LIMIT)
            .read_to_end(&mut data)
            .ok()?;
        let (complete, records) = whole_records(&compression, &data, size);
        (complete > 0).then_some((complete, records))
    }

    /// The next record of the current chunk: a message (if its topic is wanted) or nothing.
    fn chunk_record(&mut self, chunk: &[u8]) -> Result<Option<RawMessage>, RobotError> {
        let at = self.chunk_pos;
        let rest = &chunk[at..];
        let parsed = rest.split_first().and_then(|(&opcode, rest)| {
            let (len, rest) = rest.split_first_chunk::<8>()?;
            let len = usize::try_from(u64::from_le_bytes(*len)).ok()?;
            Some((opcode, rest.get(..len)?))
        });
        let chunk_at = self.chunk_at;
        let bad_chunk = |scan: &mut Scan, what: String| {
            scan.chunk_pos = chunk.len();
            let what = format!("a chunk whose records do not parse: {what}");
            match scan.damage(chunk_at, what, false) {
                Some(e) => Err(e),
                None => Ok(None),
            }
        };
        let Some((opcode, body)) = parsed else {
            return bad_chunk(self, format!("record at {at} of its data is cut short"));
        };
        self.chunk_pos = at + 9 + body.len();
        if opcode == op::CHUNK {
            return bad_chunk(self, "chunk inside a chunk".into());
        }
        match parse_record(opcode, body) {
            Ok(Some(record)) => table_record(&mut self.tables, self.log.as_ref(), record, chunk_at),
            Ok(None) => Ok(None),
            Err(e) => bad_chunk(self, e),
        }
    }
}

/// [`Tables::record`], but a message on a channel never declared (its declaration lost with a corrupt chunk, say)
/// is damage at `at`, where the record or its chunk starts.
fn table_record(
    tables: &mut Tables,
    log: Option<&DamageLog>,
    record: Record,
    at: u64,
) -> Result<Option<RawMessage>, RobotError> {
    if let Record::Message { header, .. } = &record {
        if !tables.channels.contains_key(&header.channel_id) {
            let what = format!("a message on channel {}, never declared", header.channel_id);
            return match damaged(log, &tables.path, at, what, false) {
                Some(e) => Err(e),
                None => Ok(None),
            };
        }
    }
    tables.record(record)
}

impl Tables {
    /// Keeps schemas and channels; a message of a wanted topic is returned.
    fn record(&mut self, record: Record) -> Result<Option<RawMessage>, RobotError> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.into());
            }
            Record::Channel(c) => {
                let type_name = self
                    .schemas
                    .get(&c.schema_id)
                    .cloned()
                    .unwrap_or_else(|| "".into());
                let wire = known_wire(&c.message_encoding);
                let channel = Channel {
                    topic: c.topic.into(),
                    type_name,
                    wire,
                    encoding: c.message_encoding,
                };
                self.channels.insert(c.id, channel);
            }
            Record::Message { header, data } => {
                let Some(ch) = self.channels.get(&header.channel_id) else {
                    return Err(self.bad(format!(
                        "message on channel {}, never declared",
                        header.channel_id
                    )));
                };
                if self.want.as_ref().is_some_and(|w| !w.contains(&*ch.topic)) {
                    return Ok(None);
                }
                return Ok(Some(RawMessage {
                    foreign: ch.wire.is_none().then(|| ch.encoding.as_str().into()),
                    topic: ch.topic.clone(),
                    type_name: ch.type_name.clone(),
                    wire: ch.wire.unwrap_or(Wire::Cdr),
                    log_time: header.log_time,
                    data: data.into_owned(),
                    file: self.file_rc.clone(),
                }));
            }
            _ => {}
        }
        Ok(None)
    }
}

/// The wire format of an MCAP message encoding, if the readers decode it.
fn known_wire(encoding: &str) -> Option<Wire> {
    match encoding {
        "cdr" => Some(Wire::Cdr),
        "ros1" => Some(Wire::Ros1),
        _ => None,
    }
}

/// The chunk data `data`, damaged or cut off, decompressed by `compression` as far as it goes (at most `size`
/// bytes and [`chunk::CHUNK_LIMIT`]), up to the end of its last whole record; with the length of those records.
fn whole_records(compression: &str, data: &[u8], size: u64) -> (usize, Vec<u8>) {
    let mut records = chunk::decompress_prefix(compression, data, size);
    let complete: usize = mcap_records(&records).map(|(_, body)| 9 + body.len()).sum();
    records.truncate(complete);
    (complete, records)
}

/// The records of `buf` (opcode, body), until the first one that does not fit.
fn mcap_records(mut buf: &[u8]) -> impl Iterator<Item = (u8, &[u8])> {
    std::iter::from_fn(move || {
        let (&opcode, rest) = buf.split_first()?;
        let (len, rest) = rest.split_first_chunk::<8>()?;
        let len = usize::try_from(u64::from_le_bytes(*len)).ok()?;
        let body = rest.get(..len)?;
        buf = &rest[len..];
        Some((opcode, body))
    })
}

/// Topics, counts and the log-time range from the summary section; `None` when the file has no
/// usable summary (then the caller counts messages in a pass).
pub(crate) fn summary_stats(path: &Path) -> Result<Option<Vec<TopicStats>>, RobotError> {
    // Footer record (opcode, length 20, summary_start, summary_offset_start, crc) + end magic.
    const TAIL: u64 = 1 + 8 + 20 + 8;
    let mut file = super::open_regular(path)?;
    let len = file.metadata().map_err(|e| RobotError::io(path, e))?.len();
    if len < TAIL + 8 {
        return Ok(None);
    }
    let mut read_at = |from: u64, n: u64| -> Result<Vec<u8>, RobotError> {
        let mut buf = vec![0; n as usize];
        file.seek(SeekFrom::Start(from))
            .and_then(|_| file.read_exact(&mut buf))
            .map_err(|e| RobotError::io(path, e))?;
        Ok(buf)
    };
    let tail = read_at(len - TAIL, TAIL)?;
    if tail[0] != op::FOOTER || tail[1..9] != 20u64.to_le_bytes() || tail[29..] != *mcap::MAGIC {
        return Ok(None);
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().unwrap_or_default());
    if summary_start == 0 || summary_start >= len - TAIL {
        return Ok(None);
    }
    let summary = read_at(summary_start, len - TAIL - summary_start)?;
    let mut schemas = HashMap::new();
    let mut channels = Vec::new();
    let mut stats = None;
    // What the chunks can hold, from their index records (the uncompressed size is a chunk index's last field).
    let mut chunked: u64 = 0;
    for (opcode, body) in mcap_records(&summary) {
        if opcode == op::CHUNK_INDEX {
            if let Some((_, size)) = body.split_last_chunk::<8>() {
                chunked = chunked.saturating_add(u64::from_le_bytes(*size).min(chunk::CHUNK_LIMIT));
            }
            continue;
        }
        match parse_record(opcode, body) {
            Ok(Some(Record::Schema { header, .. })) => {
                schemas.insert(header.id, header.name);
            }
            Ok(Some(Record::Channel(c))) => channels.push(c),
            Ok(Some(Record::Statistics(s))) => stats = Some(s),
            Ok(_) => {}
            Err(_) => return Ok(None),
        }
    }
    let Some(stats) = stats else {
        return Ok(None);
    };
    // A writer may declare its channels only in the chunks (the `mcap` writer without repeated channels): then
    // the messages are counted in a pass, which reads them there.
    if stats
        .channel_message_counts
        .keys()
        .any(|id| !channels.iter().any(|c| c.id == *id))
    {
        return Ok(None);
    }
    // Declared counts that the file cannot hold are not believed: the messages are counted in a pass instead.
    let declared = stats
        .channel_message_counts
        .values()
        .fold(0u64, |sum, &n| sum.saturating_add(n));
    if declared > most_messages(len, chunked) {
        return Ok(None);
    }
    let range = (stats.message_start_time, stats.message_end_time);
    Ok(Some(
        channels
            .into_iter()
            .map(|c| {
                let count = stats
                    .channel_message_counts
                    .get(&c.id)
                    .copied()
                    .unwrap_or(0);
                TopicStats {
                    name: c.topic,
                    type_name: schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                    count,
                    log_range: (count > 0).then_some(range),
                    foreign: known_wire(&c.message_encoding)
                        .is_none()
                        .then(|| c.message_encoding.clone()),
                    non_camera: None,
                }
            })
            .collect(),
    ))
}

/// The most messages a file of `len` bytes can hold, `chunked` bytes of them (uncompressed) in chunks: a
/// message record takes at least 31 bytes (opcode, length, channel, sequence, two times).
fn most_messages(len: u64, chunked: u64) -> u64 {
    const SMALLEST_MESSAGE: u64 = 1 + 8 + 2 + 4 + 8 + 8;
    len.saturating_add(chunked) / SMALLEST_MESSAGE
}
