//! ROS 2 bags: the folder's `metadata.yaml`, and the SQLite (`.db3`) storage.
//!
//! ```text
//! metadata.yaml (the part read here):
//!   rosbag2_bagfile_information:
//!     storage_identifier: sqlite3 | mcap
//!     relative_file_paths: [- file]*        the split files, in order
//!     compression_mode: '' | file | message (only '' is read: MCAP chunk compression is inside the file)
//! .db3: topics(id, name, type, serialization_format), messages(id, topic_id, timestamp, data)
//! ```

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use rusqlite::{Connection, OpenFlags, OptionalExtension};

use super::bag::{damaged, MessageIter, RawMessage, TopicStats, MESSAGE_LIMIT};
use super::error::{DamageLog, RobotError};
use super::wire::Wire;

/// What `metadata.yaml` says about the bag's files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Metadata {
    pub storage: String,
    pub files: Vec<PathBuf>,
}

/// Reads the few keys needed from a bag folder's `metadata.yaml` (a line-based subset of YAML:
/// `key: value` and `- item` lines, which is all rosbag2 writes for these keys).
pub(crate) fn read_metadata(dir: &Path) -> Result<Metadata, RobotError> {
    let path = dir.join("metadata.yaml");
    let bytes = super::read_regular(&path)?;
    let text = String::from_utf8(bytes).map_err(|_| RobotError::bad_file(&path, "not UTF-8"))?;
    let mut storage = None;
    let mut files = Vec::new();
    let mut in_files: Option<usize> = None;
    for line in text.lines() {
        let indent = line.len() - line.trim_start().len();
        let t = line.trim();
        if let Some(ind) = in_files {
            if let Some(item) = t.strip_prefix("- ") {
                if indent >= ind {
                    files.push(dir.join(unquote(item)));
                    continue;
                }
            }
            in_files = None;
        }
        let Some((key, value)) = t.split_once(':') else {
            continue;
        };
        let value = unquote(value.trim());
        match key {
            "storage_identifier" => storage = Some(value.to_string()),
            "relative_file_paths" => in_files = Some(indent),
            "compression_mode" if !value.is_empty() => {
                return Err(RobotError::bad_file(
                    &path,
                    format!("compression mode {value:?} is not supported (record with storage compression instead)"),
                ));
            }
            _ => {}
        }
    }
    let storage = storage.ok_or_else(|| RobotError::bad_file(&path, "no storage_identifier"))?;
    if files.is_empty() {
        return Err(RobotError::bad_file(&path, "no relative_file_paths"));
    }
    Ok(Metadata { storage, files })
}

fn unquote(s: &str) -> &str {
    let s = s.trim();
    s.strip_prefix('\'')
        .and_then(|s| s.strip_suffix('\''))
        .or_else(|| s.strip_prefix('"').and_then(|s| s.strip_suffix('"')))
        .unwrap_or(s)
}

/// How much memory SQLite may take in all (its page cache, sorts and temporary tables, which are kept in memory,
/// and the message being read): beyond it a query fails, naming the file, instead of growing without end.
const SQLITE_HEAP_LIMIT: i64 = (super::bag::MESSAGE_LIMIT as i64) + (256 << 20);

/// The page cache of an open `.db3`, in KiB (SQLite's unit for a negative `cache_size`).
const SQLITE_CACHE_KIB: i64 = 16 << 10;

/// The `.db3` file at `path`, opened read-only: it must be a regular file, and `topics` and `messages` real
/// tables. A view can compute rows without end (`WITH RECURSIVE`) or of any size (`zeroblob`), which a bag
/// never needs. With `recover`, a file shorter than its header says is opened all the same (SQLite refuses it
/// unless its schema may be written, which a read-only connection never does), for the pages it has.
fn open_db(path: &Path, recover: bool) -> Result<Connection, RobotError> {
    drop(super::open_regular(path)?);
    let db = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| sql_error(path, e))?;
    // The schema is read by the first statement that needs it: writable_schema comes first.
    db.execute_batch(&format!(
        "PRAGMA writable_schema = {}; PRAGMA hard_heap_limit = {SQLITE_HEAP_LIMIT}; \
         PRAGMA cache_size = -{SQLITE_CACHE_KIB}; PRAGMA temp_store = MEMORY;",
        if recover { "ON" } else { "OFF" }
    ))
    .map_err(|e| sql_error(path, e))?;
    for table in ["topics", "messages"] {
        let found: Option<(String, String)> = db
            .query_row(
                "SELECT type, coalesce(sql, '') FROM sqlite_master WHERE name = ?1 COLLATE NOCASE",
                [table],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(|e| sql_error(path, e))?;
        let problem = match found {
            None => format!("it has no table `{table}`"),
            Some((kind, _)) if kind != "table" => format!("`{table}` is a {kind}, not a table"),
            Some((_, sql))
                if sql
                    .trim_start()
                    .to_ascii_uppercase()
                    .starts_with("CREATE VIRTUAL") =>
            {
                format!("`{table}` is a virtual table, not a table")
            }
            Some(_) => continue,
        };
        return Err(RobotError::bad_file(
            path,
            format!("not a rosbag2 SQLite file: {problem}"),
        ));
    }
    Ok(db)
}

/// Damage SQLite cannot be asked about: a database file shorter than its header says (cut off while written or
/// copied), a write-ahead log (`-wal`) that ends inside a frame (a transaction torn by a crash, which SQLite leaves
/// out). Noted in `log`, else an error; `Ok(true)` when there is some.
fn check_db(path: &Path, log: Option<&DamageLog>) -> Result<bool, RobotError> {
    use std::io::Read;
    let mut found = false;
    let mut note = |file: &Path, offset: u64, what: String| -> Result<(), RobotError> {
        found = true;
        match damaged(log, file, offset, what, true) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    };
    let len = std::fs::metadata(path)
        .map_err(|e| RobotError::io(path, e))?
        .len();
    let mut header = [0u8; 100];
    let read = super::open_regular(path)?.read(&mut header).unwrap_or(0);
    if read == 100 && header.starts_with(b"SQLite format 3\0") {
        let be32 = |at: usize| {
            u32::from_be_bytes([header[at], header[at + 1], header[at + 2], header[at + 3]])
        };
        let page = match u16::from_be_bytes([header[16], header[17]]) {
            1 => 65536,
            n => u64::from(n),
        };
        // The page count in the header holds when the file was last written by a SQLite of 3.7.0 or later, which
        // the "version valid for" field says.
        let pages = u64::from(be32(28));
        if be32(24) == be32(92) && pages > 0 && len < pages * page {
            let what = format!(
                "the file ends at byte {len}, its header says {pages} pages of {page} bytes ({} bytes);                  the messages on the pages it has are read",
                pages * page
            );
            note(path, len - len % page.max(1), what)?;
        }
    }
    let mut wal_name = path.as_os_str().to_owned();
    wal_name.push("-wal");
    let wal = PathBuf::from(wal_name);
    if let Ok(meta) = std::fs::metadata(&wal) {
        let mut head = [0u8; 32];
        let read = super::open_regular(&wal)?.read(&mut head).unwrap_or(0);
        let page = u64::from(u32::from_be_bytes([head[8], head[9], head[10], head[11]]));
        if read == 32 && matches!(head[..4], [0x37, 0x7f, 0x06, 0x82 | 0x83]) && page > 0 {
            let frame = 24 + page;
            let torn = (meta.len().saturating_sub(32)) % frame;
            if torn != 0 {
                let at = meta.len() - torn;
                let what = format!(
                    "the write-ahead log ends inside a frame of {frame} bytes, the transaction being written \
                     when it was cut is left out"
                );
                note(&wal, at, what)?;
            }
        }
    }
    Ok(found)
}

fn sql_error(path: &Path, e: rusqlite::Error) -> RobotError {
    RobotError::bad_file(path, format!("not a readable rosbag2 SQLite file: {e}"))
}

/// Every row `sql` selects, each made by `row`; an SQL error is one naming the file.
fn query<T>(
    path: &Path,
    db: &Connection,
    sql: &str,
    row: impl FnMut(&rusqlite::Row<'_>) -> rusqlite::Result<T>,
) -> Result<Vec<T>, RobotError> {
    let mut st = db.prepare(sql).map_err(|e| sql_error(path, e))?;
    let rows = st.query_map([], row).map_err(|e| sql_error(path, e))?;
    rows.collect::<Result<_, _>>()
        .map_err(|e| sql_error(path, e))
}

struct Topic {
    name: Rc<str>,
    type_name: Rc<str>,
    wire: Option<Wire>,
    format: String,
}

fn topics(path: &Path, db: &Connection) -> Result<HashMap<i64, Topic>, RobotError> {
    let rows = query(
        path,
        db,
        "SELECT id, name, type, serialization_format FROM topics",
        |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
            ))
        },
    )?;
    let mut out = HashMap::new();
    for (id, name, type_name, format) in rows {
        let wire = match format.as_str() {
            "cdr" => Some(Wire::Cdr),
            "ros1" => Some(Wire::Ros1),
            _ => None,
        };
        out.insert(
            id,
            Topic {
                name: name.into(),
                type_name: type_name.into(),
                wire,
                format,
            },
        );
    }
    Ok(out)
}

/// Topics, counts and log-time range of a `.db3` file, from SQL alone; damage is noted in `log` (see
/// [`db3_messages`]), but a query that fails is an error.
pub(crate) fn db3_stats(
    path: &Path,
    log: Option<&DamageLog>,
) -> Result<Vec<TopicStats>, RobotError> {
    check_db(path, log)?;
    let db = open_db(path, log.is_some())?;
    let topics = topics(path, &db)?;
    let counts: HashMap<i64, (i64, i64, i64)> = query(
        path,
        &db,
        "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id",
        |r| Ok((r.get(0)?, (r.get(1)?, r.get(2)?, r.get(3)?))),
    )?
    .into_iter()
    .collect();
    let mut ids: Vec<_> = topics.keys().copied().collect();
    ids.sort_unstable();
    Ok(ids
        .into_iter()
        .map(|id| {
            let t = &topics[&id];
            let (n, lo, hi) = counts.get(&id).copied().unwrap_or((0, 0, 0));
            TopicStats {
                name: t.name.to_string(),
                type_name: t.type_name.to_string(),
                count: n.max(0) as u64,
                log_range: (n > 0).then_some((lo.max(0) as u64, hi.max(0) as u64)),
                foreign: t.wire.is_none().then(|| t.format.clone()),
                non_camera: None,
            }
        })
        .collect())
}

/// The messages of the `want` topics (all, if `None`) of a `.db3` file, by timestamp: the ids
/// first (8 bytes a message), then one row at a time, so only one message is held at once.
///
/// With `log`, damage is noted there and read past: the rows are listed in the table's own order as far as SQLite
/// can read them (then sorted by timestamp), and the messages are read up to the first that cannot be.
pub(crate) fn db3_messages(
    path: &Path,
    want: Option<HashSet<String>>,
    log: Option<DamageLog>,
) -> Result<MessageIter, RobotError> {
    let known_damage = check_db(path, log.as_ref())?;
    let db = open_db(path, log.is_some())?;
    let topics = topics(path, &db)?;
    let keep: HashSet<i64> = topics
        .iter()
        .filter(|(_, t)| want.as_ref().is_none_or(|w| w.contains(&*t.name)))
        .map(|(id, _)| *id)
        .collect();
    let mut ids = Vec::new();
    {
        let query = if log.is_some() {
            "SELECT id, topic_id, timestamp FROM messages"
        } else {
            "SELECT id, topic_id, timestamp FROM messages ORDER BY timestamp, id"
        };
        let mut st = db.prepare(query).map_err(|e| sql_error(path, e))?;
        let rows = st
            .query_map([], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, i64>(2)?,
                ))
            })
            .map_err(|e| sql_error(path, e))?;
        for row in rows {
            let (id, topic, ts) = match (row, &log) {
                (Ok(row), _) => row,
                (Err(e), None) => return Err(sql_error(path, e)),
                (Err(e), Some(log)) => {
                    if !known_damage {
                        let what =
                            format!("SQLite cannot read its rows past the {}th: {e}", ids.len());
                        log.note(path, None, what, true);
                    }
                    break;
                }
            };
            if keep.contains(&topic) {
                ids.push((ts, id));
            }
        }
    }
    if log.is_some() {
        ids.sort_unstable();
    }
    let path = path.to_path_buf();
    let file: Rc<Path> = path.as_path().into();
    let mut next = 0;
    Ok(crate::bag::until_first_error(move || {
        if next >= ids.len() {
            return None;
        }
        let id = ids[next].1;
        next += 1;
        let msg = match (read_message(&db, &path, id, MESSAGE_LIMIT), &log) {
            (Err(RobotError::BadFile { what, .. }), Some(log))
                if what.starts_with("not a readable") =>
            {
                if !known_damage {
                    let what = format!("SQLite cannot read message {id}: {what}");
                    log.note(&path, None, what, true);
                }
                return None;
            }
            (msg, _) => msg,
        };
        let msg = msg.and_then(|(topic_id, ts, data)| {
            let t = topics.get(&topic_id).ok_or_else(|| {
                RobotError::bad_file(
                    &path,
                    format!("message {id} of topic id {topic_id}, not in topics"),
                )
            })?;
            Ok(RawMessage {
                topic: t.name.clone(),
                type_name: t.type_name.clone(),
                wire: t.wire.unwrap_or(Wire::Cdr),
                foreign: t.wire.is_none().then(|| t.format.as_str().into()),
                log_time: ts.max(0) as u64,
                data,
                file: file.clone(),
            })
        });
        Some(msg)
    }))
}

/// The topic id, timestamp and data of message `id`, its data's length checked against `limit` before the
/// data is read.
fn read_message(
    db: &Connection,
    path: &Path,
    id: i64,
    limit: u64,
) -> Result<(i64, i64, Vec<u8>), RobotError> {
    let (topic_id, ts, len, data) = db
        .query_row(
            "SELECT topic_id, timestamp, length(data), CASE WHEN length(data) <= ?2 THEN data END \
             FROM messages WHERE id = ?1",
            rusqlite::params![id, limit as i64],
            |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, i64>(1)?,
                    r.get::<_, Option<i64>>(2)?,
                    r.get::<_, Option<Vec<u8>>>(3)?,
                ))
            },
        )
        .map_err(|e| sql_error(path, e))?;
    match data {
        Some(data) => Ok((topic_id, ts, data)),
        None => Err(RobotError::bad_file(
            path,
            format!(
                "message {id} holds {} bytes, more than the {limit} a message may have",
                len.unwrap_or(0)
            ),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn db3(dir: &Path, setup: &str) -> PathBuf {
        let path = dir.join("bag.db3");
        let db = Connection::open(&path).unwrap();
        db.execute_batch(setup).unwrap();
        path
    }

    const TOPICS: &str = "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, \
                          serialization_format TEXT); \
                          INSERT INTO topics VALUES (1, '/camera', 'sensor_msgs/msg/Image', 'cdr');";

    #[test]
    fn views_are_refused_before_any_query_runs() {
        let dir = tempfile::tempdir().unwrap();
        let path = db3(
            dir.path(),
            &format!(
                "{TOPICS} CREATE VIEW messages AS WITH RECURSIVE n(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM n) \
                 SELECT i AS id, 1 AS topic_id, i AS timestamp, zeroblob(900000000) AS data FROM n;"
            ),
        );
        let Err(err) = db3_stats(&path, None) else {
            panic!("a view is refused")
        };
        assert!(err.to_string().contains("`messages` is a view"), "{err}");
    }

    #[test]
    fn a_blob_over_the_limit_is_refused_before_it_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = db3(
            dir.path(),
            &format!(
                "{TOPICS} CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, \
                 data BLOB); INSERT INTO messages VALUES (7, 1, 5, zeroblob(2000));"
            ),
        );
        let db = open_db(&path, false).unwrap();
        assert_eq!(read_message(&db, &path, 7, 2000).unwrap().2.len(), 2000);
        let err = read_message(&db, &path, 7, 1999).unwrap_err();
        assert!(
            err.to_string()
                .contains("message 7 holds 2000 bytes, more than the 1999"),
            "{err}"
        );
    }
}
