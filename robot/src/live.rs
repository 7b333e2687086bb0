//! Messages as they arrive: images placed on a pose stream that is still growing, by the rule the recording
//! readers apply to a whole recording ([`crate::trajectory`]).
//!
//! ```text
//! pose samples arrive in stamp order (a sample older than the newest is refused: stamps going backwards);
//! an image stamped s is placed once a sample stamped > s has arrived, between the samples around s, by
//! Trajectory::interpolate: the result a recording reader gives once every pose is known, because no later
//! sample can come between them. At the end of the stream (Placer::finish) the images still waiting are placed
//! on the poses as they are, as a reader places images after the last pose.
//! /tf: a sample of the chain parent -> child is made at each stamp t of each moving edge of the chain once
//! every moving edge of the chain has a sample stamped > t (then none of them can change at t), composed as
//! the readers compose the whole tree.
//! an image whose pose has not come `max_pose_wait` after the image arrived (receive time) is dropped.
//! ```
//!
//! Memory is bounded: samples older than the one before the last image's stamp are forgotten (images arrive in
//! stamp order, an image older than the one before it is refused), and so are samples more than
//! [`PlaceOptions::pose_history`] seconds older than the newest.

use std::collections::{HashMap, VecDeque};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use image::RgbImage;

use crate::bag::{open_bag, TopicStats};
use crate::error::{DecodeError, RobotError};
use crate::msgs::{self, Kind, Transform};
use crate::select::{self, choose_image_topic, choose_pose_source, named_sources};
use crate::trajectory::{Pose, PoseSample, SkipReason, Trajectory};
use crate::wire::{Reader, Wire};
use crate::Options;

/// One serialized message as it arrived: from a recording (its log time as the receive time) or off the
/// network.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    /// The topic, e.g. `/camera/image_raw`.
    pub topic: String,
    /// The message type, spelled `pkg/msg/Name` (ROS 2) or `pkg/Name` (ROS 1).
    pub ros_type: String,
    /// How `data` is serialized.
    pub wire: Wire,
    /// The serialized message; for CDR with its 4-byte encapsulation header, as a ROS 2 bag stores it.
    pub data: Vec<u8>,
    /// When it arrived, in nanoseconds of any clock that does not go backwards.
    pub received_ns: u64,
}

impl Message {
    /// A ROS 2 message in CDR (with its encapsulation header), as a ROS 2 participant receives it.
    pub fn cdr(topic: &str, ros_type: &str, data: Vec<u8>, received_ns: u64) -> Message {
        Message {
            topic: topic.to_string(),
            ros_type: ros_type.to_string(),
            wire: Wire::Cdr,
            data,
            received_ns,
        }
    }
}

/// Where the robot's pose comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PoseSource {
    /// A topic of Odometry, PoseStamped or PoseWithCovarianceStamped messages.
    Topic(String),
    /// `/tf` and `/tf_static`: the pose of frame `child` in frame `parent`.
    Tf {
        /// The fixed frame, e.g. `odom` or `map`.
        parent: String,
        /// The robot's frame, e.g. `base_link`.
        child: String,
    },
}

/// The topics a [`Placer`] reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sources {
    /// The image topic (`sensor_msgs` Image or CompressedImage).
    pub image_topic: String,
    /// The pose source.
    pub pose: PoseSource,
}

impl Sources {
    /// The sources chosen among `topics` (name and type of each) by the recording readers' rules and `opts`:
    /// the topics named, else the one topic of an image type and of a pose type (`/tf` when there is none).
    /// `what` names the stream in errors.
    pub fn choose(
        what: &Path,
        topics: &[(String, String)],
        opts: &Options,
    ) -> Result<Sources, RobotError> {
        let stats: Vec<TopicStats> = topics
            .iter()
            .map(|(name, type_name)| TopicStats {
                name: name.clone(),
                type_name: type_name.clone(),
                count: 0,
                log_range: None,
                // A stream's topics are CDR; whether an image topic is a camera's shows only in its messages.
                foreign: None,
                non_camera: None,
            })
            .collect();
        let (image_topic, _) = choose_image_topic(what, &stats, opts)?;
        let pose = choose_pose_source(what, &stats, opts)?;
        Ok(Sources {
            image_topic,
            pose: pose_source(pose, opts),
        })
    }

    /// The sources the recording readers use for the recording at `path` (see [`crate::open`]).
    pub fn of_recording(path: &Path, opts: &Options) -> Result<Sources, RobotError> {
        let bag = recording(path)?;
        let (image_topic, pose) = if let (Some(t), Some(p)) = (&opts.image_topic, &opts.pose_topic)
        {
            let (t, _, p) = named_sources(path, &bag, t.clone(), p.clone())?;
            (t, p)
        } else {
            let stats = bag.stats()?;
            let (t, _) = choose_image_topic(path, &stats, opts)?;
            (t, choose_pose_source(path, &stats, opts)?)
        };
        Ok(Sources {
            image_topic,
            pose: pose_source(pose, opts),
        })
    }

    /// The topics to read: the image topic, then the pose topic or `/tf` and `/tf_static`.
    pub fn topics(&self) -> Vec<String> {
        let mut t = vec![self.image_topic.clone()];
        match &self.pose {
            PoseSource::Topic(p) => t.push(p.clone()),
            PoseSource::Tf { .. } => t.extend(["/tf".to_string(), "/tf_static".to_string()]),
        }
        t
    }
}

fn pose_source(source: select::PoseSource, opts: &Options) -> PoseSource {
    match source {
        select::PoseSource::Topic(t, _) => PoseSource::Topic(t),
        // tf2 ignores a leading '/', as the transforms' frame ids have lost theirs.
        select::PoseSource::Tf => PoseSource::Tf {
            parent: opts.tf_frames.0.trim_start_matches('/').to_string(),
            child: opts.tf_frames.1.trim_start_matches('/').to_string(),
        },
    }
}

fn recording(path: &Path) -> Result<crate::bag::Bag, RobotError> {
    open_bag(path)?.ok_or_else(|| RobotError::UnknownLayout {
        path: path.to_path_buf(),
        what:
            "not a ROS 1 bag, ROS 2 bag or MCAP file: only recordings of messages can be replayed"
                .into(),
    })
}

/// The messages of the `topics` of the recording at `path` (a ROS 1 bag, a ROS 2 bag, an MCAP file), in file
/// order, each with its log time as its receive time; the first error ends the stream.
pub fn recording_messages(
    path: &Path,
    topics: &[String],
) -> Result<impl Iterator<Item = Result<Message, RobotError>>, RobotError> {
    let bag = recording(path)?;
    let want = topics.iter().cloned().collect();
    Ok(bag.messages(Some(want)).map(|m| {
        m.map(|m| Message {
            topic: m.topic.to_string(),
            ros_type: m.type_name.to_string(),
            wire: m.wire,
            data: m.data,
            received_ns: m.log_time,
        })
    }))
}

/// How images are placed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaceOptions {
    /// Images whose two bracketing pose samples are further apart than this (seconds) are dropped.
    pub max_pose_gap: f64,
    /// An image whose pose has not arrived this many nanoseconds (receive time) after it is dropped; `None`
    /// waits to the end of the stream, as a recording reader does.
    pub max_pose_wait_ns: Option<u64>,
    /// Pose samples more than this many seconds older than the newest are forgotten.
    pub pose_history: f64,
}

impl Default for PlaceOptions {
    fn default() -> Self {
        PlaceOptions {
            max_pose_gap: 0.5,
            max_pose_wait_ns: Some(1_000_000_000),
            pose_history: 60.0,
        }
    }
}

/// Why an image was dropped before it was mapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Dropped {
    /// A newer frame replaced it in the queue before the worker took it.
    Superseded,
    /// No pose after its stamp arrived within the wait.
    PoseWait,
    /// Stamped before the first pose sample.
    BeforeFirst,
    /// Stamped after the last pose sample, at the end of the stream.
    AfterLast,
    /// Its two bracketing pose samples are too far apart.
    Gap,
    /// Stamped before the pose samples still kept ([`PlaceOptions::pose_history`]).
    Stale,
}

impl Dropped {
    /// Every reason, in order.
    pub const ALL: [Dropped; 6] = [
        Dropped::Superseded,
        Dropped::PoseWait,
        Dropped::BeforeFirst,
        Dropped::AfterLast,
        Dropped::Gap,
        Dropped::Stale,
    ];

    /// A short name for status lines.
    pub fn name(self) -> &'static str {
        match self {
            Dropped::Superseded => "superseded",
            Dropped::PoseWait => "pose-wait",
            Dropped::BeforeFirst => "before-first-pose",
            Dropped::AfterLast => "after-last-pose",
            Dropped::Gap => "pose-gap",
            Dropped::Stale => "stale",
        }
    }

    fn of(reason: SkipReason) -> Dropped {
        match reason {
            SkipReason::BeforeFirst => Dropped::BeforeFirst,
            SkipReason::AfterLast => Dropped::AfterLast,
            SkipReason::Gap => Dropped::Gap,
        }
    }
}

/// What was wrong with a message that was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Malformed {
    /// Its bytes do not parse as its type (truncated, a length beyond the message, a bad CDR header).
    Unparsable,
    /// An image encoding or compressed format the readers do not take.
    Encoding,
    /// A raw image whose `step` is smaller than a row, or whose data is not `step × height` bytes.
    Layout,
    /// A compressed image that does not decode (a truncated JPEG, say).
    ImageData,
    /// A rotation that is not a unit quaternion (or not finite).
    Quaternion,
    /// A position that is not finite.
    Position,
    /// A stamp older than the one before it on its topic (or transform).
    StampBackwards,
    /// A message of a type that cannot serve its topic.
    WrongType,
}

impl Malformed {
    /// Every kind, in order.
    pub const ALL: [Malformed; 8] = [
        Malformed::Unparsable,
        Malformed::Encoding,
        Malformed::Layout,
        Malformed::ImageData,
        Malformed::Quaternion,
        Malformed::Position,
        Malformed::StampBackwards,
        Malformed::WrongType,
    ];

    /// A short name for status lines.
    pub fn name(self) -> &'static str {
        match self {
            Malformed::Unparsable => "unparsable",
            Malformed::Encoding => "encoding",
            Malformed::Layout => "layout",
            Malformed::ImageData => "image-data",
            Malformed::Quaternion => "quaternion",
            Malformed::Position => "position",
            Malformed::StampBackwards => "stamp-backwards",
            Malformed::WrongType => "wrong-type",
        }
    }
}

/// A message skipped as malformed: its kind and one line saying what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Warning {
    /// The kind.
    pub kind: Malformed,
    /// `topic /camera message #12: ...`.
    pub what: String,
}

/// What a [`Placer`] has seen.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts {
    /// Image messages received (on the image topic).
    pub images: u64,
    /// Pose messages received (the pose topic, `/tf`, `/tf_static`).
    pub poses: u64,
    /// Images dropped, by reason (indexed as [`Dropped::ALL`]).
    pub dropped: [u64; 6],
    /// Messages skipped as malformed, by kind (indexed as [`Malformed::ALL`]).
    pub malformed: [u64; 8],
}

impl Counts {
    /// Images dropped for `reason`.
    pub fn dropped(&self, reason: Dropped) -> u64 {
        self.dropped[reason as usize]
    }

    /// Messages skipped as `kind`.
    pub fn malformed(&self, kind: Malformed) -> u64 {
        self.malformed[kind as usize]
    }

    /// Counts one image dropped for `reason`.
    pub fn drop_one(&mut self, reason: Dropped) {
        self.dropped[reason as usize] += 1;
    }
}

/// An image message with its pose, not decoded yet.
#[derive(Debug, Clone)]
pub struct Placed {
    /// The image's place among the image topic's messages, from 0.
    pub item: u64,
    /// `header.stamp`, seconds.
    pub stamp: f64,
    /// Position `[x, y, z]` in metres at `stamp`.
    pub position: [f64; 3],
    /// Rotation about z, radians.
    pub yaw: f64,
    /// When the message arrived (its receive time).
    pub received_ns: u64,
    /// When the message was pushed, on this machine's monotonic clock: where latency is measured from.
    pub arrived: Instant,
    /// The message.
    pub image: Encoded,
}

impl Placed {
    /// The image's pixels, or what is wrong with it.
    pub fn decode(&self) -> Result<RgbImage, (Malformed, String)> {
        self.image.decode()
    }
}

/// An image message as it came, not decoded yet; a clone shares its bytes.
#[derive(Debug, Clone)]
pub struct Encoded {
    kind: Kind,
    wire: Wire,
    data: Arc<Vec<u8>>,
}

impl Encoded {
    /// The image's pixels, or what is wrong with it.
    pub fn decode(&self) -> Result<RgbImage, (Malformed, String)> {
        msgs::decode_image(self.kind, &self.data, self.wire)
            .map(|(_, img)| img)
            .map_err(|e| (classify_image(self.kind, &self.data, self.wire), e.what))
    }
}

/// Why the image readers refused a message: its fields read again to tell an encoding they do not take from a
/// layout that does not add up, or pixels that do not decode.
fn classify_image(kind: Kind, data: &[u8], wire: Wire) -> Malformed {
    let read = || -> Result<Malformed, DecodeError> {
        let mut r = Reader::new(data, wire)?;
        r.header()?;
        if kind == Kind::CompressedImage {
            let format = r.string()?.to_ascii_lowercase();
            r.bytes()?;
            let known = ["jpeg", "jpg", "png"].iter().any(|f| format.contains(f));
            return Ok(if known {
                Malformed::ImageData
            } else {
                Malformed::Encoding
            });
        }
        let (height, width) = (r.u32()? as usize, r.u32()? as usize);
        let encoding = r.string()?;
        r.u8()?;
        let step = r.u32()? as usize;
        let len = r.bytes()?.len();
        let Some(size) = pixel_size(&encoding) else {
            return Ok(Malformed::Encoding);
        };
        let row = width.saturating_mul(size);
        let fits = width > 0 && height > 0 && step >= row && step.checked_mul(height) == Some(len);
        Ok(if fits {
            Malformed::Encoding
        } else {
            Malformed::Layout
        })
    };
    read().unwrap_or(Malformed::Unparsable)
}

/// Bytes per pixel of the `sensor_msgs/Image` encodings ROS defines (`sensor_msgs/image_encodings.hpp`), `None`
/// for an encoding it does not define.
fn pixel_size(encoding: &str) -> Option<usize> {
    Some(match encoding {
        "mono8" | "8UC1" | "8SC1" => 1,
        e if e.starts_with("bayer_") && e.ends_with('8') => 1,
        "mono16" | "16UC1" | "16SC1" | "8UC2" | "yuv422" | "uyvy" | "yuyv" | "yuv422_yuy2" => 2,
        e if e.starts_with("bayer_") && e.ends_with("16") => 2,
        "rgb8" | "bgr8" | "8UC3" | "8SC3" => 3,
        "rgba8" | "bgra8" | "8UC4" | "8SC4" | "32FC1" | "32SC1" | "16UC2" => 4,
        "rgb16" | "bgr16" | "16UC3" => 6,
        "rgba16" | "bgra16" | "16UC4" | "32FC2" | "64FC1" => 8,
        "32FC3" => 12,
        "32FC4" | "64FC2" => 16,
        _ => return None,
    })
}

/// An image waiting for its pose.
#[derive(Debug)]
struct Waiting {
    item: u64,
    stamp: f64,
    received_ns: u64,
    arrived: Instant,
    image: Encoded,
}

impl Waiting {
    fn placed(self, (position, yaw): ([f64; 3], f64)) -> Placed {
        Placed {
            item: self.item,
            stamp: self.stamp,
            position,
            yaw,
            received_ns: self.received_ns,
            arrived: self.arrived,
            image: self.image,
        }
    }
}

/// At most this many images wait for their poses; an older one is dropped for a newer (as [`Dropped::PoseWait`]).
const MAX_WAITING: usize = 1024;

/// Places images on poses as their messages arrive; see the module docs.
#[derive(Debug)]
pub struct Placer {
    sources: Sources,
    opts: PlaceOptions,
    /// Pose samples in stamp order, the oldest forgotten.
    samples: VecDeque<PoseSample>,
    /// Whether samples were forgotten for their age (then an image before them is stale, not before the first).
    forgot: bool,
    tf: Option<TfChain>,
    waiting: VecDeque<Waiting>,
    /// Image messages seen on the topic (the next one's item).
    items: u64,
    /// Images before this item are passed over (a resumed run).
    skip_before: u64,
    last_image_stamp: f64,
    counts: Counts,
    warned: [bool; 8],
    warnings: Vec<Warning>,
}

impl Placer {
    /// A placer of the images of `sources.image_topic` on `sources.pose`.
    pub fn new(sources: Sources, opts: PlaceOptions) -> Placer {
        let tf = match &sources.pose {
            PoseSource::Tf { parent, child } => Some(TfChain::new(parent, child)),
            PoseSource::Topic(_) => None,
        };
        Placer {
            sources,
            opts,
            samples: VecDeque::new(),
            forgot: false,
            tf,
            waiting: VecDeque::new(),
            items: 0,
            skip_before: 0,
            last_image_stamp: f64::NEG_INFINITY,
            counts: Counts::default(),
            warned: [false; 8],
            warnings: Vec::new(),
        }
    }

    /// The sources read.
    pub fn sources(&self) -> &Sources {
        &self.sources
    }

    /// Passes over the image messages before the `item`-th (counted, not placed): where a resumed run goes on.
    pub fn skip_images_before(&mut self, item: u64) {
        self.skip_before = item;
    }

    /// What was seen so far.
    pub fn counts(&self) -> &Counts {
        &self.counts
    }

    /// Counts one image dropped for `reason` after it was placed (by the queue that holds placed images).
    pub fn count_dropped(&mut self, reason: Dropped) {
        self.counts.drop_one(reason);
    }

    /// Counts a malformed message found after it was placed (an image that does not decode), warning of the
    /// first of its kind.
    pub fn count_malformed(&mut self, kind: Malformed, what: String) {
        self.malformed(kind, what);
    }

    /// The warnings not taken yet: one for the first message of each kind of malformation.
    pub fn take_warnings(&mut self) -> Vec<Warning> {
        std::mem::take(&mut self.warnings)
    }

    /// Images waiting for their pose.
    pub fn waiting(&self) -> usize {
        self.waiting.len()
    }

    /// The newest image waiting for its pose (the oldest with `newest` false), with its item: what a worker
    /// may decode and extract while the pose comes.
    pub fn waiting_image(&self, newest: bool) -> Option<(u64, Encoded)> {
        let w = match newest {
            true => self.waiting.back(),
            false => self.waiting.front(),
        }?;
        Some((w.item, w.image.clone()))
    }

    fn malformed(&mut self, kind: Malformed, what: String) {
        self.counts.malformed[kind as usize] += 1;
        if !std::mem::replace(&mut self.warned[kind as usize], true) {
            self.warnings.push(Warning { kind, what });
        }
    }

    /// Takes one message; returns the images it placed (this one, or those that waited for its pose), in
    /// stamp order. Messages of other topics are ignored.
    pub fn push(&mut self, msg: Message) -> Vec<Placed> {
        let now = msg.received_ns;
        let mut placed = Vec::new();
        if msg.topic == self.sources.image_topic {
            self.push_image(msg);
        } else if self.is_pose_topic(&msg.topic) {
            self.counts.poses += 1;
            self.push_pose(msg);
        } else {
            return placed;
        }
        self.place_waiting(&mut placed, false);
        self.expire(now);
        placed
    }

    /// Drops the images whose pose has not come in time, `now_ns` being the receive clock's time.
    pub fn tick(&mut self, now_ns: u64) {
        self.expire(now_ns);
    }

    /// The end of the stream: the images still waiting placed on the poses as they are (as a recording reader
    /// places them), or dropped.
    pub fn finish(&mut self) -> Vec<Placed> {
        if let Some(tf) = &mut self.tf {
            let samples = tf.finish(self.opts.max_pose_gap);
            self.add_samples(samples);
        }
        let mut placed = Vec::new();
        self.place_waiting(&mut placed, true);
        placed
    }

    fn is_pose_topic(&self, topic: &str) -> bool {
        match &self.sources.pose {
            PoseSource::Topic(t) => t == topic,
            PoseSource::Tf { .. } => topic == "/tf" || topic == "/tf_static",
        }
    }

    fn push_image(&mut self, msg: Message) {
        let item = self.items;
        self.items += 1;
        if item < self.skip_before {
            return;
        }
        self.counts.images += 1;
        let at = format!("topic {} message #{item}", msg.topic);
        let kind = match Kind::of(&msg.ros_type) {
            Some(k) if k.is_image() => k,
            _ => {
                let what = format!("{at}: type {} is not an image", msg.ros_type);
                return self.malformed(Malformed::WrongType, what);
            }
        };
        let stamp = match msgs::image_stamp(&msg.data, msg.wire) {
            Ok(s) => s,
            Err(e) => return self.malformed(Malformed::Unparsable, format!("{at}: {}", e.what)),
        };
        if stamp < self.last_image_stamp {
            let what = format!(
                "{at}: stamp {stamp:.9} is older than the image before it ({:.9})",
                self.last_image_stamp
            );
            return self.malformed(Malformed::StampBackwards, what);
        }
        self.last_image_stamp = stamp;
        if self.waiting.len() == MAX_WAITING {
            self.waiting.pop_front();
            self.counts.drop_one(Dropped::PoseWait);
        }
        self.waiting.push_back(Waiting {
            item,
            stamp,
            received_ns: msg.received_ns,
            arrived: Instant::now(),
            image: Encoded {
                kind,
                wire: msg.wire,
                data: Arc::new(msg.data),
            },
        });
    }

    fn push_pose(&mut self, msg: Message) {
        let index = self.counts.poses - 1;
        let at = format!("topic {} message #{index}", msg.topic);
        let kind = Kind::of(&msg.ros_type);
        if self.tf.is_some() {
            if kind != Some(Kind::Tf) {
                let what = format!("{at}: type {} is not tf2_msgs/TFMessage", msg.ros_type);
                return self.malformed(Malformed::WrongType, what);
            }
            let transforms = match msgs::decode_tf(&msg.data, msg.wire) {
                Ok(t) => t,
                Err(e) => {
                    return self.malformed(Malformed::Unparsable, format!("{at}: {}", e.what))
                }
            };
            let bad = transforms
                .iter()
                .find_map(|t| check_pose(&t.pose).map(|c| (t, c)));
            if let Some((t, (kind, what))) = bad {
                let what = format!("{at}: transform {} -> {}: {what}", t.parent, t.child);
                return self.malformed(kind, what);
            }
            let is_static = msg.topic == "/tf_static";
            let gap = self.opts.max_pose_gap;
            let history = self.opts.pose_history;
            let tf = self.tf.as_mut().expect("checked above");
            let mut backwards = None;
            for t in transforms {
                if let Err(last) = tf.add(t, is_static, history) {
                    backwards = Some(last);
                }
            }
            let samples = tf.samples(gap);
            if let Some((child, stamp, last)) = backwards {
                let what = format!(
                    "{at}: transform to {child:?} stamped {stamp:.9}, older than the one before it ({last:.9})"
                );
                self.malformed(Malformed::StampBackwards, what);
            }
            self.add_samples(samples);
            return;
        }
        let kind = match kind {
            Some(k) if k.is_pose() => k,
            _ => {
                let what = format!("{at}: type {} is not a pose", msg.ros_type);
                return self.malformed(Malformed::WrongType, what);
            }
        };
        let (stamp, pose) = match msgs::decode_pose(kind, &msg.data, msg.wire) {
            Ok(p) => p,
            Err(e) => return self.malformed(Malformed::Unparsable, format!("{at}: {}", e.what)),
        };
        if let Some((kind, what)) = check_pose(&pose) {
            return self.malformed(kind, format!("{at}: {what}"));
        }
        if let Some(last) = self.samples.back().filter(|s| stamp < s.stamp) {
            let what = format!(
                "{at}: stamp {stamp:.9} is older than the pose before it ({:.9})",
                last.stamp
            );
            return self.malformed(Malformed::StampBackwards, what);
        }
        self.add_samples(vec![PoseSample {
            stamp,
            position: pose.translation,
            yaw: pose.yaw(),
        }]);
    }

    fn add_samples(&mut self, samples: Vec<PoseSample>) {
        self.samples.extend(samples);
        // Forget samples too old to keep, but never the two newest.
        if let Some(newest) = self.samples.back().map(|s| s.stamp) {
            while self.samples.len() > 2 && self.samples[1].stamp < newest - self.opts.pose_history
            {
                self.samples.pop_front();
                self.forgot = true;
            }
        }
    }

    /// Places (or drops) the waiting images whose pose can no longer change; all of them at the end.
    fn place_waiting(&mut self, placed: &mut Vec<Placed>, end: bool) {
        let Some(newest) = self.samples.back().map(|s| s.stamp) else {
            if end {
                let n = self.waiting.drain(..).count() as u64;
                self.counts.dropped[Dropped::BeforeFirst as usize] += n;
            }
            return;
        };
        let first = self.samples[0].stamp;
        let ready = self
            .waiting
            .iter()
            .take_while(|w| end || w.stamp < newest || w.stamp < first)
            .count();
        if ready == 0 {
            return;
        }
        let trajectory = Trajectory::new(self.samples.iter().copied().collect());
        let mut last_stamp = None;
        for w in self.waiting.drain(..ready) {
            last_stamp = Some(w.stamp);
            match trajectory.interpolate(w.stamp, self.opts.max_pose_gap) {
                Ok(pose) => placed.push(w.placed(pose)),
                Err(SkipReason::BeforeFirst) if self.forgot => self.counts.drop_one(Dropped::Stale),
                Err(reason) => self.counts.drop_one(Dropped::of(reason)),
            }
        }
        // Images come in stamp order: the samples before the one at or before the last image's stamp are not
        // needed again.
        if let Some(s) = last_stamp {
            while self.samples.len() > 1 && self.samples[1].stamp <= s {
                self.samples.pop_front();
            }
        }
    }

    fn expire(&mut self, now_ns: u64) {
        let Some(wait) = self.opts.max_pose_wait_ns else {
            return;
        };
        while let Some(w) = self.waiting.front() {
            if now_ns.saturating_sub(w.received_ns) <= wait {
                break;
            }
            self.waiting.pop_front();
            self.counts.drop_one(Dropped::PoseWait);
        }
    }
}

/// How far a quaternion's norm may be from 1 (tf2's own tolerance).
const UNIT_TOLERANCE: f64 = 1e-2;

/// What is wrong with a pose, if anything: a position that is not finite, a rotation that is no unit
/// quaternion.
fn check_pose(pose: &Pose) -> Option<(Malformed, String)> {
    if !pose.translation.iter().all(|v| v.is_finite()) {
        return Some((
            Malformed::Position,
            format!("position {:?} is not finite", pose.translation),
        ));
    }
    let norm = pose.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm - 1.0).abs().le(&UNIT_TOLERANCE) {
        return Some((
            Malformed::Quaternion,
            format!(
                "rotation {:?} is not a unit quaternion (norm {norm})",
                pose.rotation
            ),
        ));
    }
    None
}

/// One edge of the transform tree: its parent and samples (static edges have one pose).
#[derive(Debug)]
enum Edge {
    Static(Pose),
    Dynamic(VecDeque<(f64, Pose)>),
}

/// The transforms of `/tf` and `/tf_static` as they come, and the samples of the chain `parent -> child` made
/// from them once final (see the module docs).
#[derive(Debug)]
struct TfChain {
    parent: String,
    child: String,
    statics: HashMap<String, (String, Pose)>,
    dynamic: HashMap<String, (String, VecDeque<(f64, Pose)>)>,
    /// Samples of the chain were made for every stamp up to this one.
    done: f64,
}

impl TfChain {
    fn new(parent: &str, child: &str) -> TfChain {
        TfChain {
            parent: parent.to_string(),
            child: child.to_string(),
            statics: HashMap::new(),
            dynamic: HashMap::new(),
            done: f64::NEG_INFINITY,
        }
    }

    /// Adds a transform, as the readers' tree does; a moving transform older than its edge's newest is refused
    /// with (child, its stamp, the newest).
    fn add(
        &mut self,
        t: Transform,
        is_static: bool,
        history: f64,
    ) -> Result<(), (String, f64, f64)> {
        if is_static {
            self.statics.insert(t.child, (t.parent, t.pose));
            return Ok(());
        }
        let e = self
            .dynamic
            .entry(t.child.clone())
            .or_insert_with(|| (t.parent.clone(), VecDeque::new()));
        if let Some(&(last, _)) = e.1.back() {
            if t.stamp < last {
                return Err((t.child, t.stamp, last));
            }
        }
        e.0 = t.parent;
        e.1.push_back((t.stamp, t.pose));
        while e.1.len() > 2 && e.1[1].0 < t.stamp - history {
            e.1.pop_front();
        }
        Ok(())
    }

    /// The chain from `child` up to `parent`, child's edge first, if the tree links them.
    fn chain(&mut self) -> Option<Vec<Edge>> {
        let mut chain = Vec::new();
        let mut frame = self.child.clone();
        while frame != self.parent {
            let (p, edge) = if let Some((p, s)) = self.dynamic.get_mut(&frame) {
                s.make_contiguous();
                (p.clone(), Edge::Dynamic(s.clone()))
            } else {
                let (p, pose) = self.statics.get(&frame)?;
                (p.clone(), Edge::Static(*pose))
            };
            chain.push(edge);
            frame = p;
            if chain.len() > 256 {
                return None;
            }
        }
        Some(chain)
    }

    /// The samples of the chain that no transform to come can change: at every stamp of its moving edges
    /// below the oldest of their newest stamps (every stamp at the end).
    fn samples(&mut self, max_pose_gap: f64) -> Vec<PoseSample> {
        self.samples_below(max_pose_gap, false)
    }

    fn finish(&mut self, max_pose_gap: f64) -> Vec<PoseSample> {
        self.samples_below(max_pose_gap, true)
    }

    fn samples_below(&mut self, max_pose_gap: f64, end: bool) -> Vec<PoseSample> {
        let Some(chain) = self.chain() else {
            return Vec::new();
        };
        let moving: Vec<&VecDeque<(f64, Pose)>> = chain
            .iter()
            .filter_map(|e| match e {
                Edge::Dynamic(s) => Some(s),
                Edge::Static(_) => None,
            })
            .collect();
        if moving.is_empty() {
            return Vec::new();
        }
        let below = if end {
            f64::INFINITY
        } else {
            moving
                .iter()
                .map(|s| s.back().map_or(f64::NEG_INFINITY, |x| x.0))
                .fold(f64::INFINITY, f64::min)
        };
        let mut stamps: Vec<f64> = moving
            .iter()
            .flat_map(|s| s.iter().map(|x| x.0))
            .filter(|&t| t > self.done && t < below)
            .collect();
        stamps.sort_by(f64::total_cmp);
        stamps.dedup();
        if let Some(&t) = stamps.last() {
            self.done = t;
        }
        let out: Vec<PoseSample> = stamps
            .into_iter()
            .filter_map(|t| {
                let mut pose = Pose::IDENTITY;
                for e in chain.iter().rev() {
                    let edge = match e {
                        Edge::Static(p) => *p,
                        Edge::Dynamic(s) => crate::tf::at(s.as_slices().0, t, max_pose_gap)?,
                    };
                    pose = pose.then(&edge);
                }
                Some(PoseSample {
                    stamp: t,
                    position: pose.translation,
                    yaw: pose.yaw(),
                })
            })
            .collect();
        // Samples before the one at or before `done` are not needed again.
        let done = self.done;
        for (_, s) in self.dynamic.values_mut() {
            while s.len() > 1 && s[1].0 <= done {
                s.pop_front();
            }
        }
        out
    }
}
