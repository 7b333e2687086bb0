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

use super::bag::{MessageIter, RawMessage};
use super::chunk;
use super::error::RobotError;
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
}

/// All messages of the bag at `path` (those of the `want` topics only, if given), in file order.
pub(crate) fn messages(
    path: &Path,
    want: Option<HashSet<String>>,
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
    };
    let magic = scan.read_exact(MAGIC.len() as u64)?;
    if magic != MAGIC {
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

    /// `n` bytes from the file, refused before allocating when the file has fewer left.
    fn read_exact(&mut self, n: u64) -> Result<Vec<u8>, RobotError> {
        if n > self.remaining {
            return Err(self.bad(format!(
                "truncated: a record at offset {} needs {n} bytes, {} remain",
                self.offset, self.remaining
            )));
        }
        let mut buf = vec![0; n as usize];
        self.file
            .read_exact(&mut buf)
            .map_err(|e| RobotError::io(&self.path, e))?;
        self.remaining -= n;
        self.offset += n;
        Ok(buf)
    }

    fn read_u32(&mut self) -> Result<u32, RobotError> {
        let b = self.read_exact(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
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
            if self.remaining == 0 {
                return self.check_complete().err().map(Err);
            }
            if let Err(e) = self.next_file_record() {
                return Some(Err(e));
            }
        }
    }

    /// At the end of the file: a bag whose header promised more than the file holds was cut short.
    fn check_complete(&self) -> Result<(), RobotError> {
        if self.index_pos > self.offset {
            return Err(self.bad(format!(
                "truncated: the index should start at offset {}, the file ends at {}",
                self.index_pos, self.offset
            )));
        }
        if self.index_pos != 0 && self.chunks_seen < self.chunks_expected {
            return Err(self.bad(format!(
                "truncated: {} of {} chunks",
                self.chunks_seen, self.chunks_expected
            )));
        }
        Ok(())
    }

    /// Reads one top-level record; a chunk is decompressed into `self.chunk`.
    fn next_file_record(&mut self) -> Result<(), RobotError> {
        let at = self.offset;
        let hlen = self.read_u32()?;
        let header = self.read_exact(u64::from(hlen))?;
        let dlen = self.read_u32()?;
        let data = self.read_exact(u64::from(dlen))?;
        let fields =
            Fields::parse(&header).map_err(|e| self.bad(format!("record at offset {at}: {e}")))?;
        let op = fields
            .op()
            .map_err(|e| self.bad(format!("record at offset {at}: {e}")))?;
        match op {
            OP_BAG_HEADER => {
                self.index_pos = fields.u64("index_pos").map_err(|e| self.bad(e))?;
                self.chunks_expected = fields.u32("chunk_count").map_err(|e| self.bad(e))?;
            }
            OP_CHUNK => {
                self.chunks_seen += 1;
                let compression = fields.string("compression").map_err(|e| self.bad(e))?;
                let size = fields.u32("size").map_err(|e| self.bad(e))?;
                self.chunk = chunk::decompress(&compression, &data, u64::from(size))
                    .map_err(|e| self.bad(format!("chunk at offset {at}: {e}")))?;
                self.chunk_pos = 0;
                self.chunk_offset = at;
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
        if result.is_err() {
            self.chunk_pos = self.chunk.len();
        }
        result
    }

    fn chunk_record(&mut self, chunk: &[u8]) -> Result<Option<RawMessage>, RobotError> {
        let at = self.chunk_pos;
        let (path, chunk_offset) = (self.path.clone(), self.chunk_offset);
        let where_ = |e: String| {
            RobotError::bad_file(
                &path,
                format!("chunk at offset {chunk_offset}, record at {at} of its data: {e}"),
            )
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
                }))
            }
            _ => Ok(None),
        }
    }
}
