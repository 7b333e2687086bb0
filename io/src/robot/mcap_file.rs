//! MCAP files (rosbag2's default storage since Iron), streamed by the `mcap` crate's sans-io reader.
//!
//! The reader decompresses chunks (zstd, lz4) as it goes and yields schema, channel and message
//! records in file order; this module feeds it the file in bounded reads and keeps the channel table.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use super::bag::{MessageIter, RawMessage};
use super::error::RobotError;
use super::wire::Wire;

/// The largest record accepted, compressed or not: well above any camera image (a 4K bgra8 frame is
/// 33 MB) and a bound on what a corrupt length can make the reader reserve.
const RECORD_LIMIT: usize = 256 << 20;

/// Reads from the file in pieces of at least this size.
const READ_SIZE: usize = 1 << 16;

struct Channel {
    topic: Rc<str>,
    type_name: Rc<str>,
    wire: Option<Wire>,
    encoding: String,
}

struct Scan {
    path: PathBuf,
    file_rc: Rc<Path>,
    file: File,
    remaining: u64,
    reader: LinearReader,
    want: Option<HashSet<String>>,
    schemas: HashMap<u16, Rc<str>>,
    channels: HashMap<u16, Channel>,
    done: bool,
}

/// All messages of the MCAP file at `path` (those of the `want` topics only, if given), in file order.
pub(crate) fn messages(
    path: &Path,
    want: Option<HashSet<String>>,
) -> Result<MessageIter, RobotError> {
    let file = File::open(path).map_err(|e| RobotError::io(path, e))?;
    let remaining = file.metadata().map_err(|e| RobotError::io(path, e))?.len();
    let options = LinearReaderOptions::default()
        .with_record_length_limit(RECORD_LIMIT)
        .with_validate_chunk_crcs(true);
    let mut scan = Scan {
        path: path.to_path_buf(),
        file_rc: path.into(),
        file,
        remaining,
        reader: LinearReader::new_with_options(options),
        want,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        done: false,
    };
    Ok(Box::new(std::iter::from_fn(move || {
        if scan.done {
            return None;
        }
        let next = scan.next_message();
        if !matches!(next, Some(Ok(_))) {
            scan.done = true;
        }
        next
    })))
}

impl Scan {
    fn bad(&self, what: impl std::fmt::Display) -> RobotError {
        RobotError::bad_file(&self.path, format!("not a readable MCAP file: {what}"))
    }

    fn next_message(&mut self) -> Option<Result<RawMessage, RobotError>> {
        loop {
            let event = match self.reader.next_event()? {
                Ok(e) => e,
                Err(e) => return Some(Err(self.bad(e))),
            };
            let (opcode, data) = match event {
                LinearReadEvent::ReadRequest(need) => {
                    // The hint comes from lengths in the file: never reserve more than it has left.
                    let left = usize::try_from(self.remaining).unwrap_or(usize::MAX);
                    let n = need.max(READ_SIZE).min(left);
                    let buf = self.reader.insert(n);
                    let read = match self.file.read(buf) {
                        Ok(r) => r,
                        Err(e) => return Some(Err(RobotError::io(&self.path, e))),
                    };
                    self.remaining = self.remaining.saturating_sub(read as u64);
                    self.reader.notify_read(read);
                    continue;
                }
                LinearReadEvent::Record { opcode, data } => (opcode, data),
            };
            let record = match mcap::parse_record(opcode, data) {
                Ok(r) => r,
                Err(e) => return Some(Err(self.bad(e))),
            };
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
                    let wire = match c.message_encoding.as_str() {
                        "cdr" => Some(Wire::Cdr),
                        "ros1" => Some(Wire::Ros1),
                        _ => None,
                    };
                    self.channels.insert(
                        c.id,
                        Channel {
                            topic: c.topic.into(),
                            type_name,
                            wire,
                            encoding: c.message_encoding,
                        },
                    );
                }
                Record::Message { header, data } => {
                    let Some(ch) = self.channels.get(&header.channel_id) else {
                        return Some(Err(self.bad(format!(
                            "message on channel {}, never declared",
                            header.channel_id
                        ))));
                    };
                    if self.want.as_ref().is_some_and(|w| !w.contains(&*ch.topic)) {
                        continue;
                    }
                    let Some(wire) = ch.wire else {
                        return Some(Err(RobotError::bad_file(
                            &self.path,
                            format!(
                                "topic {} has message encoding {:?} (cdr and ros1 are known)",
                                ch.topic, ch.encoding
                            ),
                        )));
                    };
                    return Some(Ok(RawMessage {
                        topic: ch.topic.clone(),
                        type_name: ch.type_name.clone(),
                        wire,
                        log_time: header.log_time,
                        data: data.into_owned(),
                        file: self.file_rc.clone(),
                    }));
                }
                _ => {}
            }
        }
    }
}
