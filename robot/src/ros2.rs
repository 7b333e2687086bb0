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

use super::bag::{MessageIter, RawMessage, TopicStats, MESSAGE_LIMIT};
use super::error::RobotError;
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
/// never needs.
fn open_db(path: &Path) -> Result<Connection, RobotError> {
    drop(super::open_regular(path)?);
    let db = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| sql_error(path, e))?;
    db.execute_batch(&format!(
        "PRAGMA hard_heap_limit = {SQLITE_HEAP_LIMIT}; PRAGMA cache_size = -{SQLITE_CACHE_KIB}; \
         PRAGMA temp_store = MEMORY;"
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

fn sql_error(path: &Path, e: rusqlite::Error) -> RobotError {
    RobotError::bad_file(path, format!("not a readable rosbag2 SQLite file: {e}"))
}

struct Topic {
    name: Rc<str>,
    type_name: Rc<str>,
    wire: Option<Wire>,
    format: String,
}

fn topics(path: &Path, db: &Connection) -> Result<HashMap<i64, Topic>, RobotError> {
    let mut st = db
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(|e| sql_error(path, e))?;
    let rows = st
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
            ))
        })
        .map_err(|e| sql_error(path, e))?;
    let mut out = HashMap::new();
    for row in rows {
        let (id, name, type_name, format) = row.map_err(|e| sql_error(path, e))?;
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

/// Topics, counts and log-time range of a `.db3` file, from SQL alone.
pub(crate) fn db3_stats(path: &Path) -> Result<Vec<TopicStats>, RobotError> {
    let db = open_db(path)?;
    let topics = topics(path, &db)?;
    let mut st = db
        .prepare("SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages GROUP BY topic_id")
        .map_err(|e| sql_error(path, e))?;
    let rows = st
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
            ))
        })
        .map_err(|e| sql_error(path, e))?;
    let mut counts = HashMap::new();
    for row in rows {
        let (id, n, lo, hi) = row.map_err(|e| sql_error(path, e))?;
        counts.insert(id, (n, lo, hi));
    }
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
            }
        })
        .collect())
}

/// The messages of the `want` topics (all, if `None`) of a `.db3` file, by timestamp: the ids
/// first (8 bytes a message), then one row at a time, so only one message is held at once.
pub(crate) fn db3_messages(
    path: &Path,
    want: Option<HashSet<String>>,
) -> Result<MessageIter, RobotError> {
    let db = open_db(path)?;
    let topics = topics(path, &db)?;
    let keep: HashSet<i64> = topics
        .iter()
        .filter(|(_, t)| want.as_ref().is_none_or(|w| w.contains(&*t.name)))
        .map(|(id, _)| *id)
        .collect();
    let mut ids = Vec::new();
    {
        let mut st = db
            .prepare("SELECT id, topic_id FROM messages ORDER BY timestamp, id")
            .map_err(|e| sql_error(path, e))?;
        let rows = st
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))
            .map_err(|e| sql_error(path, e))?;
        for row in rows {
            let (id, topic) = row.map_err(|e| sql_error(path, e))?;
            if keep.contains(&topic) {
                ids.push(id);
            }
        }
    }
    let path = path.to_path_buf();
    let file: Rc<Path> = path.as_path().into();
    let mut next = 0;
    Ok(crate::bag::until_first_error(move || {
        if next >= ids.len() {
            return None;
        }
        let id = ids[next];
        next += 1;
        let msg = read_message(&db, &path, id, MESSAGE_LIMIT).and_then(|(topic_id, ts, data)| {
            let t = topics.get(&topic_id).ok_or_else(|| {
                RobotError::bad_file(
                    &path,
                    format!("message {id} of topic id {topic_id}, not in topics"),
                )
            })?;
            let wire = t.wire.ok_or_else(|| {
                RobotError::bad_file(
                    &path,
                    format!(
                        "topic {} has serialization format {:?} (cdr and ros1 are known)",
                        t.name, t.format
                    ),
                )
            })?;
            Ok(RawMessage {
                topic: t.name.clone(),
                type_name: t.type_name.clone(),
                wire,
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
        let Err(err) = db3_stats(&path) else {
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
        let db = open_db(&path).unwrap();
        assert_eq!(read_message(&db, &path, 7, 2000).unwrap().2.len(), 2000);
        let err = read_message(&db, &path, 7, 1999).unwrap_err();
        assert!(
            err.to_string()
                .contains("message 7 holds 2000 bytes, more than the 1999"),
            "{err}"
        );
    }
}
