//! The one error type of the robot-data readers.

use std::fmt;
use std::path::PathBuf;

/// A topic of a bag as errors list it: name, message type and message count.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// The topic's name, e.g. `/camera/rgb/image_raw`.
    pub name: String,
    /// The message type as the bag spells it, e.g. `sensor_msgs/msg/Image` or `sensor_msgs/Image`.
    pub type_name: String,
    /// How many messages the bag holds on the topic.
    pub count: u64,
}

impl fmt::Display for TopicInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ({}, {} messages)",
            self.name, self.type_name, self.count
        )
    }
}

/// A list of topics, shown as `a (type, n messages), b (...)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicList(pub Vec<TopicInfo>);

impl fmt::Display for TopicList {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_empty() {
            return f.write_str("no topics");
        }
        for (i, t) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{t}")?;
        }
        Ok(())
    }
}

/// Where in a bag a message sits: its topic and index on that topic, and its stamp once known.
#[derive(Debug, Clone, PartialEq)]
pub struct MessageAt {
    /// The topic.
    pub topic: String,
    /// The message's index among the topic's messages, from 0 in file order.
    pub index: u64,
    /// The message's `header.stamp` in seconds, when it could be read.
    pub stamp: Option<f64>,
}

impl fmt::Display for MessageAt {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "topic {} message #{}", self.topic, self.index)?;
        if let Some(s) = self.stamp {
            write!(f, " (stamp {s:.9})")?;
        }
        Ok(())
    }
}

/// Everything that can go wrong reading robot data.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The operating system failed to read a file (not a fault of the data). The message names the file; what
    /// the system said is the error's source (shown after it by `{:#}`, once).
    #[error("reading {path:?}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The file's structure is broken: truncated, a corrupt record or chunk, an unknown compression.
    #[error("{path:?}: bad input: {what}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong, and where (offset, record) when known.
        what: String,
    },
    /// One message does not decode, or holds an image the readers refuse.
    #[error("{path:?}: bad input: {at}: {what}")]
    BadMessage {
        /// The bag file holding the message.
        path: PathBuf,
        /// The message's topic, index and stamp.
        at: MessageAt,
        /// What is wrong.
        what: String,
    },
    /// A line of a text file (rgb.txt, a trajectory, times.txt) does not parse.
    #[error("{path:?}: bad input: line {line}: {what}")]
    BadLine {
        /// The file.
        path: PathBuf,
        /// The line, from 1.
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// No topic of the needed kind; the bag's topics are listed.
    #[error("{path:?}: bad input: no {kind} topic; the bag has {topics}")]
    NoTopic {
        /// The bag.
        path: PathBuf,
        /// `image` or `pose`.
        kind: &'static str,
        /// All the bag's topics.
        topics: TopicList,
    },
    /// Several topics of the needed kind and none named; the candidates are listed.
    #[error("{path:?}: several {kind} topics, name one: {candidates}")]
    AmbiguousTopic {
        /// The bag.
        path: PathBuf,
        /// `image` or `pose`.
        kind: &'static str,
        /// The topics that would fit.
        candidates: TopicList,
    },
    /// The named topic is not in the bag, or is not of a type that can serve as `kind`.
    #[error("{path:?}: bad input: topic {topic} cannot be the {kind} topic; the bag has {topics}")]
    UnusableTopic {
        /// The bag.
        path: PathBuf,
        /// The topic asked for.
        topic: String,
        /// `image` or `pose`.
        kind: &'static str,
        /// All the bag's topics.
        topics: TopicList,
    },
    /// A recording is damaged from `offset` on (cut off, a torn write, a corrupt chunk): what comes before is
    /// intact, and is read with `skip_bad` (see [`Damage`]).
    #[error("{path:?}: bad input: damaged{}: {what}", at_byte(*offset))]
    Damaged {
        /// The file.
        path: PathBuf,
        /// Where the damage starts, in bytes from the start of the file, when known.
        offset: Option<u64>,
        /// What is wrong there.
        what: String,
    },
    /// The path is none of the layouts the readers know.
    #[error("{path:?}: bad input: {what}")]
    UnknownLayout {
        /// The path given.
        path: PathBuf,
        /// What was looked for.
        what: String,
    },
}

impl RobotError {
    /// Whether the input is at fault (exit code 2 in the CLI), rather than the system.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, RobotError::Io { .. })
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        RobotError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn bad_file(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        RobotError::BadFile {
            path: path.into(),
            what: what.into(),
        }
    }
}

/// Damage found in a recording and read past: the intact part before it (and after a corrupt chunk, the chunks
/// that follow) was read. The same damage found by several passes over a file is one entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// The damaged file.
    pub path: PathBuf,
    /// Where the damage starts, in bytes from the start of the file (the first such place for `count` > 1), when
    /// known (SQLite does not say where a page it cannot read is).
    pub offset: Option<u64>,
    /// What is wrong there.
    pub what: String,
    /// Whether the file is read no further (it is cut off or unreadable from `offset`); else only a chunk, or a
    /// few messages, were passed over.
    pub ends_file: bool,
    /// How many places had this kind of damage (corrupt chunks, say), 1 for a file cut off.
    pub count: u64,
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:?}: damaged{}: {}",
            self.path,
            at_byte(self.offset),
            self.what
        )?;
        if self.count > 1 {
            write!(f, " (and {} more places like it)", self.count - 1)?;
        }
        if self.ends_file {
            f.write_str("; read what comes before it")
        } else {
            f.write_str("; passed over, the rest read")
        }
    }
}

/// ` from byte N`, or nothing when where is not known.
fn at_byte(offset: Option<u64>) -> String {
    offset
        .map(|o| format!(" from byte {o}"))
        .unwrap_or_default()
}

/// The damage the passes over a bag found, shared by them: each kind of damage of a file is kept once.
#[derive(Debug, Clone, Default)]
pub(crate) struct DamageLog(std::rc::Rc<std::cell::RefCell<Vec<Noted>>>);

/// One kind of damage, and the places found with it.
type Noted = (Damage, Vec<Option<u64>>);

impl DamageLog {
    /// Notes damage at `offset` of `path`; the first of its kind (file and whether it ends the file) keeps its
    /// words, later places of the same kind are counted.
    pub(crate) fn note(
        &self,
        path: &std::path::Path,
        offset: Option<u64>,
        what: String,
        ends_file: bool,
    ) {
        let mut log = self.0.borrow_mut();
        let kind = log
            .iter_mut()
            .find(|(d, _)| d.path == path && d.ends_file == ends_file);
        match kind {
            Some((d, offsets)) => {
                if !offsets.contains(&offset) {
                    offsets.push(offset);
                    d.count += 1;
                }
            }
            None => log.push((
                Damage {
                    path: path.to_path_buf(),
                    offset,
                    what,
                    ends_file,
                    count: 1,
                },
                vec![offset],
            )),
        }
    }

    /// The damage noted, in the order found.
    pub(crate) fn list(&self) -> Vec<Damage> {
        self.0.borrow().iter().map(|(d, _)| d.clone()).collect()
    }
}

/// A message that does not decode: what went wrong (and the stamp, if the header was read), before
/// it is placed in a file and topic.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct DecodeError {
    pub what: String,
    pub stamp: Option<f64>,
}

impl DecodeError {
    pub(crate) fn new(what: impl Into<String>) -> Self {
        DecodeError {
            what: what.into(),
            stamp: None,
        }
    }

    /// The same error, knowing the message's stamp.
    pub(crate) fn at(mut self, stamp: f64) -> Self {
        self.stamp = Some(stamp);
        self
    }

    /// The error placed in its file and topic.
    pub(crate) fn locate(self, path: &std::path::Path, topic: &str, index: u64) -> RobotError {
        RobotError::BadMessage {
            path: path.to_path_buf(),
            at: MessageAt {
                topic: topic.to_string(),
                index,
                stamp: self.stamp,
            },
            what: self.what,
        }
    }
}
