//! ROS 1 bags, format 2.0, read by a linear scan of their records.
//!
//! ```text
//! file    = "#ROSBAG V2.0\n" record*
//! record  = header_len u32, header, data_len u32, data
//! header  = (field_len u32, name "=" value)*          op (u8) says the record kind:
//!   0x03 bag header   index_pos u64, conn_count u32, chunk_count u32; data is padding
//!   0x05 chunk        compression ("none" | "bz2" | "lz4"), size u32 (uncompressed); data = records
//!   0x07 connection   conn u32, topic; data = a header with type, md5sum, message_definition
//!   0x02 message data conn u32, time (secs u32, nsecs u32); data = the ROS 1 serialized message
//!   0x04 index data, 0x06 chunk info: only the index, which a linear scan does not need
//! ```
//!
//! Messages live in chunks; each connection record comes before its first message (inside the
//! chunk) and again in the index section after the chunks. A chunk is decompressed whole (rosbag's
//! chunks are about 768 KiB); lengths read from the file are bounded by the bytes that remain.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use super::bag::{damaged, MessageIter, RawMessage};
use super::chunk;
use super::error::{DamageLog, RobotError};
use super::wire::Wire;

const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

const OP_MSG_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_CHUNK: u8 = 0x05;
const OP_CONNECTION: u8 = 0x07;

/// The fields of a record header.
struct Fields<'a>(Vec<(&'a [u8], &'a [u8])>);

impl<'a> Fields<'a> {
    fn parse(mut h: &'a [u8]) -> Result<Self, String> {
        let mut out = Vec::new();
        while !h.is_empty() {
            let (len, rest) = split_u32(h).ok_or("header field length cut short")?;
            let field = rest
                .get(..len as usize)
                .ok_or_else(|| format!("header field of {len} bytes exceeds the header"))?;
            let eq = field
                .iter()
                .position(|&b| b == b'=')
                .ok_or("header field without '='")?;
            out.push((&field[..eq], &field[eq + 1..]));
            h = &rest[len as usize..];
        }
        Ok(Fields(out))
    }

    fn get(&self, name: &str) -> Option<&'a [u8]> {
        self.0
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
    }

    fn need(&self, name: &str) -> Result<&'a [u8], String> {
        self.get(name)
            .ok_or_else(|| format!("record header has no {name:?} field"))
    }

    fn u32(&self, name: &str) -> Result<u32, String> {
        let v = self.need(name)?;
        let b: [u8; 4] = v
            .try_into()
            .map_err(|_| format!("field {name:?} is {} bytes, not 4", v.len()))?;
        Ok(u32::from_le_bytes(b))
    }

    fn u64(&self, name: &str) -> Result<u64, String> {
        let v = self.need(name)?;
        let b: [u8; 8] = v
            .try_into()
            .map_err(|_| format!("field {name:?} is {} bytes, not 8", v.len()))?;
        Ok(u64::from_le_bytes(b))
    }

    fn string(&self, name: &str) -> Result<String, String> {
        String::from_utf8(self.need(name)?.to_vec())
            .map_err(|_| format!("field {name:?} is not UTF-8"))
    }

    fn op(&self) -> Result<u8, String> {
        match self.need("op")? {
            [op] => Ok(*op),
            v => Err(format!("op field of {} bytes", v.len())),
        }
    }
}

fn split_u32(b: &[u8]) -> Option<(u32, &[u8])> {
    let (n, rest) = b.split_first_chunk::<4>()?;
    Some((u32::from_le_bytes(*n), rest))
}

/// A record's header and data, borrowed from a chunk.
type RecordRef<'a> = (&'a [u8], &'a [u8]);

/// One record from a slice, and what follows it.
fn record_in(buf: &[u8]) -> Result<(RecordRef<'_>, &[u8]), String> {
    let (hlen, rest) = split_u32(buf).ok_or("record header length cut short")?;
    let header = rest
        .get(..hlen as usize)
        .ok_or_else(|| format!("record header of {hlen} bytes exceeds the chunk"))?;
    let rest = &rest[hlen as usize..];
    let (dlen, rest) = split_u32(rest).ok_or("record data length cut short")?;
    let data = rest
        .get(..dlen as usize)
        .ok_or_else(|| format!("record data of {dlen} bytes exceeds the chunk"))?;
    Ok(((header, data), &rest[dlen as usize..]))
}

type Conn = (Rc<str>, Rc<str>);

/// A pass over a bag's messages, chunk by chunk.
struct Scan {
    path: PathBuf,
    file_rc: Rc<Path>,
    file: BufReader<File>,
    /// Bytes of the file not read yet.
    remaining: u64,
    offset: u64,
    want: Option<HashSet<String>>,
    conns: HashMap<u32, Conn>,
    /// The current chunk's decompressed records, and the position in them.
    chunk: Vec<u8>,
    chunk_pos: usize,
    chunk_offset: u64,
    /// From the bag header: where the index starts (0 if the bag was not closed) and the chunk count.
    index_pos: u64,
    chunks_expected: u32,
    chunks_seen: u32,
    /// Where damage is noted and read past; `None`: damage is an error.
    log: Option<DamageLog>,
    /// Set at damage that ends the file: what is left of the current chunk is read, then nothing.
    ended: bool,
}

/// A read of the file that found it shorter than a record says.
struct Truncated;

/// All messages of the bag at `path` (those of the `want` topics only, if given), in file order.
/// With `log`, damage is noted there and read past: a bag cut off is read up to the cut (the complete records of
/// a chunk cut off included), a chunk that does not decompress or parse is passed over.
pub(crate) fn messages(
    path: &Path,
    want: Option<HashSet<String>>,
    log: Option<DamageLog>,
) -> Result<MessageIter, RobotError> {
    let file = super::open_regular(path)?;
    let len = file.metadata().map_err(|e| RobotError::io(path, e))?.len();
    let mut scan = Scan {
        path: path.to_path_buf(),
        file_rc: path.into(),
        file: BufReader::with_capacity(1 << 16, file),
        remaining: len,
        offset: 0,
        want,
        conns: HashMap::new(),
        chunk: Vec::new(),
        chunk_pos: 0,
        chunk_offset: 0,
        index_pos: 0,
        chunks_expected: 0,
        chunks_seen: 0,
        log,
        ended: false,
    };
    let magic = scan
        .read_exact(MAGIC.len() as u64)
        .ok()
        .and_then(Result::ok);
    if magic.as_deref() != Some(MAGIC) {
        return Err(RobotError::bad_file(
            path,
            "not a ROS 1 bag of format 2.0 (no \"#ROSBAG V2.0\" line)",
        ));
    }
    Ok(crate::bag::until_first_error(move || scan.next_message()))
}

impl Scan {
    fn bad(&self, what: impl std::fmt::Display) -> RobotError {
        RobotError::bad_file(&self.path, what.to_string())
    }

    /// Damage at `offset`: the error to yield, or `None` once it is noted (then the scan reads on, or, when
    /// `ends_file`, stops after the current chunk).
    fn damage(&mut self, offset: u64, what: String, ends_file: bool) -> Option<RobotError> {
        self.ended |= ends_file;
        damaged(self.log.as_ref(), &self.path, offset, what, ends_file)
    }

    /// `n` bytes from the file, refused before allocating when the file has fewer left.
    fn read_exact(&mut self, n: u64) -> Result<Result<Vec<u8>, RobotError>, Truncated> {
        if n > self.remaining {
            return Err(Truncated);
        }
        let mut buf = vec![0; n as usize];
        if let Err(e) = self.file.read_exact(&mut buf) {
            return Ok(Err(RobotError::io(&self.path, e)));
        }
        self.remaining -= n;
        self.offset += n;
        Ok(Ok(buf))
    }

    fn read_u32(&mut self) -> Result<Result<u32, RobotError>, Truncated> {
        Ok(self
            .read_exact(4)?
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])))
    }

    fn next_message(&mut self) -> Option<Result<RawMessage, RobotError>> {
        loop {
            if self.chunk_pos < self.chunk.len() {
                match self.next_in_chunk() {
                    Ok(Some(m)) => return Some(Ok(m)),
                    Ok(None) => continue,
                    Err(e) => return Some(Err(e)),
                }
            }
            if self.ended {
                return None;
            }
            if self.remaining == 0 {
                self.ended = true;
                return self.check_complete().map(Err);
            }
            if let Err(e) = self.next_file_record() {
                return Some(Err(e));
            }
        }
    }

    /// At the end of the file: a bag whose header promised more than the file holds was cut short.
    fn check_complete(&mut self) -> Option<RobotError> {
        let what = if self.index_pos > self.offset {
            format!(
                "truncated: the index should start at offset {}, the file ends",
                self.index_pos
            )
        } else if self.index_pos != 0 && self.chunks_seen < self.chunks_expected {
            format!(
                "truncated: {} of {} chunks",
                self.chunks_seen, self.chunks_expected
            )
        } else {
            return None;
        };
        let at = self.offset;
        self.damage(at, what, true)
    }

    /// Reads one top-level record; a chunk is decompressed into `self.chunk`.
    fn next_file_record(&mut self) -> Result<(), RobotError> {
        let at = self.offset;
        let (header, dlen) = match self.record_head() {
            Ok(head) => head?,
            Err(Truncated) => return self.truncated(at, None),
        };
        let fields =
            Fields::parse(&header).map_err(|e| self.bad(format!("record at offset {at}: {e}")))?;
        let op = fields
            .op()
            .map_err(|e| self.bad(format!("record at offset {at}: {e}")))?;
        let data = match self.read_exact(u64::from(dlen)) {
            Ok(data) => data?,
            Err(Truncated) => return self.truncated(at, (op == OP_CHUNK).then_some(&fields)),
        };
        match op {
            OP_BAG_HEADER => {
                self.index_pos = fields.u64("index_pos").map_err(|e| self.bad(e))?;
                self.chunks_expected = fields.u32("chunk_count").map_err(|e| self.bad(e))?;
            }
            OP_CHUNK => {
                self.chunks_seen += 1;
                let compression = fields.string("compression").map_err(|e| self.bad(e))?;
                let size = fields.u32("size").map_err(|e| self.bad(e))?;
                match chunk::decompress(&compression, &data, u64::from(size)) {
                    Ok(records) => {
                        self.chunk = records;
                        self.chunk_pos = 0;
                        self.chunk_offset = at;
                    }
                    Err(e) if e.starts_with("unknown compression") => {
                        return Err(self.bad(format!("chunk at offset {at}: {e}")))
                    }
                    Err(e) => {
                        let what = format!("a chunk that does not decompress: {e}");
                        if let Some(e) = self.damage(at, what, false) {
                            return Err(e);
                        }
                    }
                }
            }
            OP_CONNECTION => {
                self.connection(&fields, &data)
                    .map_err(|e| self.bad(format!("connection record at offset {at}: {e}")))?;
            }
            OP_MSG_DATA => {
                return Err(self.bad(format!("message record at offset {at} outside a chunk")));
            }
            _ => {} // index data, chunk info, or records of later formats
        }
        Ok(())
    }

    /// A record's header and data length.
    fn record_head(&mut self) -> Result<Result<(Vec<u8>, u32), RobotError>, Truncated> {
        let hlen = match self.read_u32()? {
            Ok(n) => n,
            Err(e) => return Ok(Err(e)),
        };
        let header = match self.read_exact(u64::from(hlen))? {
            Ok(h) => h,
            Err(e) => return Ok(Err(e)),
        };
        Ok(self.read_u32()?.map(|dlen| (header, dlen)))
    }

    /// The file ends inside the record at `at`; for a chunk (`chunk` its header's fields), the complete records of
    /// what is left of its data are read.
    fn truncated(&mut self, at: u64, chunk: Option<&Fields>) -> Result<(), RobotError> {
        let mut what = "truncated: the file ends inside a record".to_string();
        if let Some(fields) = chunk {
            let compression = fields.string("compression").unwrap_or_default();
            let size = fields.u32("size").unwrap_or(0);
            let mut data = Vec::new();
            if let Err(e) = (&mut self.file)
                .take(self.remaining.min(chunk::CHUNK_LIMIT))
                .read_to_end(&mut data)
            {
                return Err(RobotError::io(&self.path, e));
            }
            let mut records = chunk::decompress_prefix(&compression, &data, u64::from(size));
            let (mut rest, mut complete) = (&records[..], 0);
            while let Ok((_, next)) = record_in(rest) {
                complete = records.len() - next.len();
                rest = next;
            }
            records.truncate(complete);
            if complete > 0 {
                what = format!("truncated: the file ends inside a chunk, {complete} bytes of whose records were read");
                self.chunk = records;
                self.chunk_pos = 0;
                self.chunk_offset = at;
            }
        }
        match self.damage(at, what, true) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn connection(&mut self, fields: &Fields, data: &[u8]) -> Result<(), String> {
        let conn = fields.u32("conn")?;
        let topic = fields.string("topic")?;
        let info = Fields::parse(data)?;
        let type_name = info.string("type")?;
        self.conns
            .entry(conn)
            .or_insert_with(|| (topic.into(), type_name.into()));
        Ok(())
    }

    /// The next record of the current chunk: a message (if its topic is wanted) or nothing.
    fn next_in_chunk(&mut self) -> Result<Option<RawMessage>, RobotError> {
        let chunk = std::mem::take(&mut self.chunk);
        let result = self.chunk_record(&chunk);
        self.chunk = chunk;
        match result {
            Err(Some(e)) => {
                self.chunk_pos = self.chunk.len();
                Err(e)
            }
            Err(None) => {
                self.chunk_pos = self.chunk.len();
                Ok(None)
            }
            Ok(m) => Ok(m),
        }
    }

    /// The next record of `chunk`; `Err(None)` once damage in it is noted (the rest of the chunk is passed over).
    fn chunk_record(&mut self, chunk: &[u8]) -> Result<Option<RawMessage>, Option<RobotError>> {
        let at = self.chunk_pos;
        let chunk_offset = self.chunk_offset;
        let log = self.log.clone();
        let path = self.path.clone();
        let where_ = |e: String| {
            let what =
                format!("a chunk whose records do not parse: record at {at} of its data: {e}");
            damaged(log.as_ref(), &path, chunk_offset, what, false)
        };
        let ((header, data), rest) = record_in(&chunk[at..]).map_err(where_)?;
        self.chunk_pos = chunk.len() - rest.len();
        let fields = Fields::parse(header).map_err(where_)?;
        match fields.op().map_err(where_)? {
            OP_CONNECTION => {
                self.connection(&fields, data).map_err(where_)?;
                Ok(None)
            }
            OP_MSG_DATA => {
                let conn = fields.u32("conn").map_err(where_)?;
                let time = fields.u64("time").map_err(where_)?;
                let (topic, type_name) = self.conns.get(&conn).cloned().ok_or_else(|| {
                    where_(format!("message of connection {conn}, never declared"))
                })?;
                if self.want.as_ref().is_some_and(|w| !w.contains(&*topic)) {
                    return Ok(None);
                }
                // ROS 1 time: secs in the low 32 bits, nsecs in the high.
                let log_time = (time & 0xffff_ffff) * 1_000_000_000 + (time >> 32);
                Ok(Some(RawMessage {
                    topic,
                    type_name,
                    wire: Wire::Ros1,
                    log_time,
                    data: data.to_vec(),
                    file: self.file_rc.clone(),
                    foreign: None,
                }))
            }
            _ => Ok(None),
        }
    }
}
