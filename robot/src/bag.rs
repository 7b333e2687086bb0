//! A bag of any kind as one sequence of raw messages, over its files in order.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use super::error::{DamageLog, RobotError};
use super::wire::Wire;
use super::{mcap_file, ros1, ros2};

/// The largest message read, 256 MiB: well above any camera image (a 4K bgra8 frame is 33 MB), and a bound
/// on what a corrupt length or blob can make a reader allocate.
pub(crate) const MESSAGE_LIMIT: u64 = 256 << 20;

/// One serialized message, with its topic resolved.
pub(crate) struct RawMessage {
    pub topic: Rc<str>,
    pub type_name: Rc<str>,
    pub wire: Wire,
    /// The time the recorder logged it, in nanoseconds (not the header stamp).
    pub log_time: u64,
    pub data: Vec<u8>,
    /// The file it came from (one of a split bag's).
    pub file: Rc<Path>,
    /// The message encoding, when it is not one the readers decode (`json`, `protobuf`…; `wire` then means
    /// nothing): such messages are counted, never decoded.
    pub foreign: Option<Rc<str>>,
}

pub(crate) type MessageIter = Box<dyn Iterator<Item = Result<RawMessage, RobotError>>>;

/// The messages `next` yields, up to its end or its first error, which is yielded and ends the iteration: a
/// storage reader cannot go on past a record it could not read.
pub(crate) fn until_first_error(
    mut next: impl FnMut() -> Option<Result<RawMessage, RobotError>> + 'static,
) -> MessageIter {
    let mut done = false;
    Box::new(std::iter::from_fn(move || {
        if done {
            return None;
        }
        let item = next();
        done = !matches!(item, Some(Ok(_)));
        item
    }))
}

/// A topic's message count and log-time range (nanoseconds).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct TopicStats {
    pub name: String,
    pub type_name: String,
    pub count: u64,
    pub log_range: Option<(u64, u64)>,
    /// The message encoding, when the readers do not decode it (see [`RawMessage::foreign`]).
    pub foreign: Option<String>,
    /// For an image topic whose first image is not a camera's (depth: `16UC1`, `32FC1`), its encoding.
    pub non_camera: Option<String>,
}

/// The storage of one file of a bag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Storage {
    Ros1,
    Mcap,
    Sqlite,
}

/// A bag: its files in order.
pub(crate) struct Bag {
    pub files: Vec<(Storage, PathBuf)>,
    /// Whether damage (a file cut off, a corrupt chunk) is noted in `damage` and read past, instead of failing.
    pub recover: bool,
    pub damage: DamageLog,
}

/// The error for damage at `offset` of `path` when it is not read past, or `None` after noting it in `log`.
pub(crate) fn damaged(
    log: Option<&DamageLog>,
    path: &Path,
    offset: impl Into<Option<u64>>,
    what: String,
    ends_file: bool,
) -> Option<RobotError> {
    let offset = offset.into();
    match log {
        Some(log) => {
            log.note(path, offset, what, ends_file);
            None
        }
        None => Some(RobotError::Damaged {
            path: path.to_path_buf(),
            offset,
            what,
        }),
    }
}

impl Bag {
    /// The bag of `files`, failing at damage.
    pub(crate) fn new(files: Vec<(Storage, PathBuf)>) -> Bag {
        Bag {
            files,
            recover: false,
            damage: DamageLog::default(),
        }
    }

    /// The damage read past so far.
    pub(crate) fn damage(&self) -> Vec<super::Damage> {
        self.damage.list()
    }

    /// All messages of the `want` topics (all topics if `None`), file after file.
    pub(crate) fn messages(&self, want: Option<HashSet<String>>) -> MessageIter {
        let files = self.files.clone();
        let log = self.recover.then(|| self.damage.clone());
        Box::new(files.into_iter().flat_map(move |(storage, path)| {
            let log = log.clone();
            let opened = match storage {
                Storage::Ros1 => ros1::messages(&path, want.clone(), log),
                Storage::Mcap => mcap_file::messages(&path, want.clone(), log),
                Storage::Sqlite => ros2::db3_messages(&path, want.clone(), log),
            };
            match opened {
                Ok(it) => it,
                Err(e) => Box::new(std::iter::once(Err(e))),
            }
        }))
    }

    /// Every topic with its type, count and log-time range: by SQL for .db3, from the summary for
    /// .mcap when it has one, else by a pass over the messages.
    pub(crate) fn stats(&self) -> Result<Vec<TopicStats>, RobotError> {
        let mut by_topic: BTreeMap<String, TopicStats> = BTreeMap::new();
        let mut add = |s: TopicStats| {
            let e = by_topic
                .entry(s.name.clone())
                .or_insert_with(|| TopicStats {
                    name: s.name.clone(),
                    type_name: s.type_name.clone(),
                    count: 0,
                    log_range: None,
                    foreign: s.foreign.clone(),
                    non_camera: None,
                });
            e.count = e.count.saturating_add(s.count);
            e.log_range = match (e.log_range, s.log_range) {
                (Some((a, b)), Some((c, d))) => Some((a.min(c), b.max(d))),
                (x, y) => x.or(y),
            };
        };
        for (storage, path) in &self.files {
            if *storage == Storage::Sqlite {
                let log = self.recover.then_some(&self.damage);
                match ros2::db3_stats(path, log) {
                    Ok(stats) => {
                        stats.into_iter().for_each(&mut add);
                        continue;
                    }
                    Err(e) if !self.recover => return Err(e),
                    // Counted in a pass below, which notes where the damage is.
                    Err(_) => {}
                }
            }
            if *storage == Storage::Mcap {
                if let Some(stats) = mcap_file::summary_stats(path)? {
                    stats.into_iter().for_each(&mut add);
                    continue;
                }
            }
            let one = Bag {
                files: vec![(*storage, path.clone())],
                recover: self.recover,
                damage: self.damage.clone(),
            };
            for m in one.messages(None) {
                let m = m?;
                add(TopicStats {
                    name: m.topic.to_string(),
                    type_name: m.type_name.to_string(),
                    count: 1,
                    log_range: Some((m.log_time, m.log_time)),
                    foreign: m.foreign.as_deref().map(str::to_string),
                    non_camera: None,
                });
            }
        }
        Ok(by_topic.into_values().collect())
    }
}

/// The files of a split bag in a folder without `metadata.yaml` (rosbag2 writes `NAME_0.mcap`, `NAME_1.mcap`, …;
/// a crash or a copy can lose the metadata): in the order of their numbers, which must run from 0 without a gap.
/// `None` if the folder holds no `.mcap` or `.db3` file of that form, or files of another layout besides.
pub(crate) fn split_files(dir: &Path) -> Result<Option<Vec<(Storage, PathBuf)>>, RobotError> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(None);
    };
    let mut found: BTreeMap<(String, String), BTreeMap<u64, PathBuf>> = BTreeMap::new();
    for e in entries.flatten() {
        let path = e.path();
        let (Some(stem), Some(ext)) = (
            path.file_stem().and_then(|s| s.to_str()),
            path.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        if !matches!(ext, "mcap" | "db3") || !path.is_file() {
            continue;
        }
        let Some((name, n)) = stem.rsplit_once('_') else {
            continue;
        };
        if let Ok(n) = n.parse::<u64>() {
            found
                .entry((name.to_string(), ext.to_string()))
                .or_default()
                .insert(n, path);
        }
    }
    let mut bags = found.into_iter();
    let (Some(((name, ext), files)), None) = (bags.next(), bags.next()) else {
        return Ok(None);
    };
    if let Some(missing) = (0..)
        .zip(files.keys())
        .find(|(i, n)| i != *n)
        .map(|(i, _)| i)
    {
        let have: Vec<String> = files.keys().map(|n| format!("{name}_{n}.{ext}")).collect();
        return Err(RobotError::UnknownLayout {
            path: dir.to_path_buf(),
            what: format!(
                "a split bag without metadata.yaml, its files numbered from 0 without a gap, but \
                 {name}_{missing}.{ext} is missing ({} found)",
                have.join(", ")
            ),
        });
    }
    let storage = if ext == "mcap" {
        Storage::Mcap
    } else {
        Storage::Sqlite
    };
    Ok(Some(files.into_values().map(|f| (storage, f)).collect()))
}

/// Whether `dir` is a folder of a split ROS 2 bag without `metadata.yaml` (`NAME_0.mcap`, `NAME_1.mcap`, …), or looks like
/// one with a file missing.
pub fn is_split_bag_folder(dir: &Path) -> bool {
    dir.is_dir() && !matches!(split_files(dir), Ok(None))
}

/// The bag at `path`: a `.bag`, `.mcap` or `.db3` file, or a ROS 2 bag folder; `None` if it is neither.
pub(crate) fn open_bag(path: &Path) -> Result<Option<Bag>, RobotError> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if path.is_file() {
        let storage = match ext {
            "bag" => Storage::Ros1,
            "mcap" => Storage::Mcap,
            "db3" => Storage::Sqlite,
            _ if path.file_name().is_some_and(|n| n == "metadata.yaml") => {
                return open_bag(path.parent().unwrap_or(Path::new(".")));
            }
            _ => return Ok(None),
        };
        return Ok(Some(Bag::new(vec![(storage, path.to_path_buf())])));
    }
    if !path.join("metadata.yaml").is_file() {
        return Ok(split_files(path)?.map(Bag::new));
    }
    let meta = ros2::read_metadata(path)?;
    let storage = match meta.storage.as_str() {
        "mcap" => Storage::Mcap,
        "sqlite3" => Storage::Sqlite,
        other => {
            return Err(RobotError::bad_file(
                path.join("metadata.yaml"),
                format!("storage {other:?} is not supported (sqlite3 and mcap are)"),
            ))
        }
    };
    Ok(Some(Bag::new(
        meta.files.into_iter().map(|f| (storage, f)).collect(),
    )))
}
