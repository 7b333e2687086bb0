//! Robot data as a stream of posed camera frames.
//!
//! [`open`] reads any of these and yields [`Frame`]s (stamp, position, yaw, name, image) one at a time:
//! - a ROS 2 bag: a folder with `metadata.yaml` and its `.mcap` or `.db3` files (split bags in order), a
//!   folder of split files `NAME_0.mcap`, `NAME_1.mcap`, … without it (in the order of their numbers), or a
//!   single `.mcap` / `.db3` file; messages in CDR, MCAP chunks zstd- or lz4-compressed;
//! - a ROS 1 bag (`.bag`, format 2.0; chunks uncompressed, bz2 or lz4);
//! - a TUM RGB-D folder (`rgb.txt` + `groundtruth.txt`, or an explicit trajectory file);
//! - a KITTI odometry sequence (`image_2/` or `image_0/`, `times.txt`, `poses.txt`);
//! - an EuRoC / ASL sequence (`mav0/cam0/data.csv`, `mav0/cam0/data/<ns>.png`, its ground truth CSV);
//! - a folder of images named by their timestamp (seconds, or nanoseconds), with a trajectory file (TUM or
//!   ASL CSV).
//!
//! Images are placed on the poses by the rule of [`trajectory`]: each image's `header.stamp` (not the
//! log time) is interpolated between the two pose samples around it; images outside the poses or in a
//! gap wider than [`Options::max_pose_gap`] are skipped and counted in [`Skipped`].
//!
//! A bag is read in passes, none holding it in memory: the topics and their counts (SQL for `.db3`),
//! then the poses of the chosen pose source (small), then the image topic, one message at a time.
//! Frames come in file order, which is stamp order for bags as recorders write them.
//!
//! A damaged bag (cut off, a corrupt chunk, a torn SQLite write) is read for what is intact under
//! [`Options::skip_bad`], and always by [`describe`]; the damage is listed by [`Frames::damage`] and
//! [`Info::damage`], one entry for each kind of damage of a file.

#![deny(missing_docs)]

mod bag;
mod bag_frames;
mod chunk;
mod datasets;
mod error;
pub mod live;
mod mcap_file;
mod msgs;
mod pixels;
mod ros1;
mod ros2;
mod select;
mod tf;
pub mod trajectory;
mod wire;

use std::path::{Path, PathBuf};

use image::RgbImage;

pub use bag::is_split_bag_folder;
pub use chunk::CHUNK_LIMIT;
pub use datasets::stamp_of_file_name;
pub use error::{Damage, MessageAt, RobotError, TopicInfo, TopicList};
pub use pixels::raw_to_rgb;
pub use trajectory::{
    read_asl_trajectory, read_kitti_poses, read_trajectory, read_tum_trajectory, Pose, PoseSample,
    SkipReason, Trajectory,
};
pub use wire::Wire;

use bag::{Bag, Storage};
use bag_frames::BagFrames;
use datasets::ImageFiles;
use select::{choose_image_topic, choose_pose_source, describe_pose, topic_list};

/// How to read robot data.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The image topic of a bag; when `None`, the one topic of an image type.
    pub image_topic: Option<String>,
    /// The pose topic of a bag (`/tf` to use the transforms); when `None`, the one topic of a pose
    /// type (Odometry, PoseStamped, PoseWithCovarianceStamped), else `/tf` if the bag has it.
    pub pose_topic: Option<String>,
    /// With `/tf`: the pose of `tf_frames.1` (child) in `tf_frames.0` (parent).
    pub tf_frames: (String, String),
    /// Images whose two bracketing pose samples are further apart than this (seconds) are skipped.
    pub max_pose_gap: f64,
    /// Skip and count messages that do not decode, instead of failing on the first; and read a damaged recording
    /// (a file cut off, a corrupt chunk, a torn SQLite write) for what is intact, the damage listed by
    /// [`Frames::damage`], instead of failing with [`RobotError::Damaged`].
    pub skip_bad: bool,
    /// Which images to keep: every N-th, within a window of recording time.
    pub subsample: Subsample,
    /// The trajectory file (TUM or ASL CSV, or KITTI poses for a KITTI sequence) when it is not the
    /// dataset's own (`groundtruth.txt`, `poses.txt`); needed for a folder of timestamp-named images.
    pub trajectory: Option<PathBuf>,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            image_topic: None,
            pose_topic: None,
            tf_frames: ("odom".into(), "base_link".into()),
            max_pose_gap: 0.5,
            skip_bad: false,
            trajectory: None,
            subsample: Subsample::default(),
        }
    }
}

/// Which of an input's images to keep: the image of item `i` stamped `t` is kept when `i` is a multiple of
/// `every`, `start <= t - t0 <= end` (`t0` the recording's first stamp: a bag's earliest log time, a dataset's
/// first image), and, once placed on the poses, it lies at least `min_distance` from the last image kept so far.
/// The others are left out before they are decoded, and counted in [`Skipped::subsampled`]. A stream continued
/// from an item ([`Frames::skip_to`]) places the images it passes over to keep the same ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subsample {
    /// Keep every `every`-th image (1: all).
    pub every: u64,
    /// Seconds of recording time before which images are left out.
    pub start: Option<f64>,
    /// Seconds of recording time after which images are left out.
    pub end: Option<f64>,
    /// Metres an image must lie from the last one kept (0: no minimum).
    pub min_distance: f64,
}

impl Default for Subsample {
    fn default() -> Self {
        Subsample {
            every: 1,
            start: None,
            end: None,
            min_distance: 0.0,
        }
    }
}

impl Subsample {
    /// Whether the image of item `item`, `since_start` seconds into the recording, is kept.
    pub fn keeps(&self, item: u64, since_start: f64) -> bool {
        item.is_multiple_of(self.every.max(1))
            && self.start.is_none_or(|s| since_start >= s)
            && self.end.is_none_or(|e| since_start <= e)
    }

    /// Whether an image placed at `position` lies far enough from `last`, the last image kept; if so it becomes
    /// the last one kept.
    pub(crate) fn far_enough(&self, last: &mut Option<[f64; 3]>, position: [f64; 3]) -> bool {
        let far = self.min_distance <= 0.0
            || last.is_none_or(|l| {
                let d2: f64 = (0..3).map(|k| (position[k] - l[k]).powi(2)).sum();
                d2.sqrt() >= self.min_distance
            });
        if far {
            *last = Some(position);
        }
        far
    }

    /// What passing over the image of `item` stamped `stamp` without reading it does to `last`, the last image
    /// kept: the same as reading it would.
    pub(crate) fn pass_over(
        &self,
        item: u64,
        since_start: f64,
        placed: impl FnOnce() -> Option<[f64; 3]>,
        last: &mut Option<[f64; 3]>,
    ) {
        if self.min_distance > 0.0 && self.keeps(item, since_start) {
            if let Some(p) = placed() {
                self.far_enough(last, p);
            }
        }
    }
}

/// A frame's image: decoded from a bag, or a file to be decoded later by the extraction pipeline.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameImage {
    /// Pixels decoded from a bag message.
    Decoded(RgbImage),
    /// An image file of a dataset.
    File(PathBuf),
    /// A bag's image, left undecoded: the stream was asked for poses only ([`Frames::without_images`]).
    NotRead,
}

/// A camera image with the robot's pose at its stamp.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The image's stamp in seconds (`header.stamp`, or the dataset's timestamp).
    pub stamp: f64,
    /// Position `[x, y, z]` in metres, interpolated at `stamp`.
    pub position: [f64; 3],
    /// Rotation about z in radians, interpolated at `stamp` on the shortest arc.
    pub yaw: f64,
    /// `<topic>#<index>` for a bag message (index among the topic's messages, from 0), the file
    /// name as the dataset lists it otherwise.
    pub name: String,
    /// The image.
    pub image: FrameImage,
    /// The frame's place among the input's images (image messages of the topic, or listed files), from 0,
    /// counting those left out: where a resumed run continues.
    pub item: u64,
}

/// Images left out, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Skipped {
    /// Stamped before the first pose sample.
    pub before_first: u64,
    /// Stamped after the last pose sample.
    pub after_last: u64,
    /// In a gap between pose samples wider than `max_pose_gap`.
    pub gap: u64,
    /// Messages that did not decode, skipped under `skip_bad` (image and pose messages).
    pub bad: u64,
    /// Left out by [`Options::subsample`].
    pub subsampled: u64,
}

impl Skipped {
    /// Counts one image left out for `reason`.
    pub fn count(&mut self, reason: SkipReason) {
        match reason {
            SkipReason::BeforeFirst => self.before_first += 1,
            SkipReason::AfterLast => self.after_last += 1,
            SkipReason::Gap => self.gap += 1,
        }
    }

    /// All images left out.
    pub fn total(&self) -> u64 {
        self.before_first + self.after_last + self.gap + self.bad + self.subsampled
    }

    /// One line for a status message: `skipped N frames: a before the first pose, b after the last, c in
    /// gaps over 0.5 s, d undecodable` (and `, e subsampled` when some were).
    pub fn summary(&self, max_pose_gap: f64) -> String {
        let subsampled = if self.subsampled > 0 {
            format!(", {} subsampled", self.subsampled)
        } else {
            String::new()
        };
        format!(
            "skipped {} frames: {} before the first pose, {} after the last, {} in gaps over {max_pose_gap} s, {} undecodable{subsampled}",
            self.total(),
            self.before_first,
            self.after_last,
            self.gap,
            self.bad
        )
    }
}

/// What a path holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    /// A ROS 1 `.bag`.
    Ros1Bag,
    /// A ROS 2 bag (folder or single file) in MCAP storage.
    Ros2Mcap,
    /// A ROS 2 bag (folder or single file) in SQLite storage.
    Ros2Sqlite,
    /// A TUM RGB-D folder.
    Tum,
    /// A KITTI odometry sequence.
    Kitti,
    /// An EuRoC / ASL sequence (EuRoC, TUM-VI).
    Euroc,
    /// A folder of timestamp-named images with a trajectory file.
    ImageFolder,
}

/// What `ros2 bag info` shows, and what [`open`] would use.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    /// The kind of data.
    pub kind: SourceKind,
    /// The files read, in order.
    pub files: Vec<PathBuf>,
    /// For a bag: every topic with its type and message count. For a dataset: `images` and `poses`.
    pub topics: Vec<TopicInfo>,
    /// First and last time in seconds: log times of a bag, image stamps of a dataset.
    pub time_range: Option<(f64, f64)>,
    /// The image topic [`open`] would read (`None` for datasets, or when it cannot choose).
    pub image_topic: Option<String>,
    /// The pose source [`open`] would use: a topic, or `/tf odom -> base_link`.
    pub pose_source: Option<String>,
    /// Why a topic could not be chosen, if it could not.
    pub problems: Vec<String>,
    /// Damage read past: a description always reads what is intact.
    pub damage: Vec<Damage>,
    /// What was left out and why, a line each (topics in encodings the readers do not decode).
    pub notes: Vec<String>,
}

/// The file at `path` opened for reading, if it is a regular file (links followed): every file the readers
/// open, the bags' own files and those a `metadata.yaml` names included, comes through here. The file is
/// opened without waiting and then looked at, so a FIFO (whose `open` would wait for a writer), a device
/// (`/dev/zero` never ends) or a folder is refused, naming the path.
pub(crate) fn open_regular(path: &Path) -> Result<std::fs::File, RobotError> {
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)
        .map_err(|e| RobotError::io(path, e))?;
    let kind = file
        .metadata()
        .map_err(|e| RobotError::io(path, e))?
        .file_type();
    let what = if kind.is_file() {
        return Ok(file);
    } else if kind.is_dir() {
        "a folder"
    } else if kind.is_fifo() {
        "a FIFO"
    } else if kind.is_socket() {
        "a socket"
    } else {
        "a device"
    };
    Err(RobotError::bad_file(
        path,
        format!("is {what}, not a regular file"),
    ))
}

/// The bytes of the regular file `path` (see [`open_regular`]).
pub(crate) fn read_regular(path: &Path) -> Result<Vec<u8>, RobotError> {
    use std::io::Read;
    let mut bytes = Vec::new();
    open_regular(path)?
        .read_to_end(&mut bytes)
        .map_err(|e| RobotError::io(path, e))?;
    Ok(bytes)
}

enum Source {
    Bag(SourceKind, Bag),
    Files(SourceKind, PathBuf),
}

fn detect(path: &Path, opts: &Options) -> Result<Source, RobotError> {
    if let Some(bag) = bag::open_bag(path)? {
        let kind = match bag.files.first().map(|f| f.0) {
            Some(Storage::Ros1) => SourceKind::Ros1Bag,
            Some(Storage::Sqlite) => SourceKind::Ros2Sqlite,
            _ => SourceKind::Ros2Mcap,
        };
        return Ok(Source::Bag(kind, bag));
    }
    if !path.exists() {
        let e = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder");
        return Err(RobotError::io(path, e));
    }
    let kind = if !path.is_dir() {
        return Err(RobotError::UnknownLayout {
            path: path.to_path_buf(),
            what: "not a .bag, .mcap or .db3 file".into(),
        });
    } else if path.join("rgb.txt").is_file() {
        SourceKind::Tum
    } else if datasets::kitti_image_dir(path).is_some() {
        SourceKind::Kitti
    } else if datasets::euroc_root(path).is_some() {
        SourceKind::Euroc
    } else if opts.trajectory.is_some() {
        SourceKind::ImageFolder
    } else {
        return Err(RobotError::UnknownLayout {
            path: path.to_path_buf(),
            what: "not a ROS 2 bag (metadata.yaml, or split files NAME_0.mcap…), TUM (rgb.txt) or KITTI (times.txt, image_2/) folder; \
                   a folder of timestamp-named images needs a trajectory file"
                .into(),
        });
    };
    Ok(Source::Files(kind, path.to_path_buf()))
}

fn read_files(kind: SourceKind, dir: &Path, opts: &Options) -> Result<ImageFiles, RobotError> {
    let traj = opts.trajectory.as_deref();
    match (kind, traj) {
        (SourceKind::Tum, _) => datasets::tum(dir, traj),
        (SourceKind::Kitti, _) => datasets::kitti(dir, traj),
        (SourceKind::Euroc, _) => datasets::euroc(dir, traj),
        (_, Some(t)) => datasets::stamped_folder(dir, t),
        (_, None) => Err(RobotError::UnknownLayout {
            path: dir.to_path_buf(),
            what: "a folder of timestamp-named images needs a trajectory file".into(),
        }),
    }
}

/// What the data at `path` holds (kind, topics, counts, time range) and which topics [`open`] would use.
pub fn describe(path: &Path, opts: &Options) -> Result<Info, RobotError> {
    match detect(path, opts)? {
        Source::Bag(kind, mut bag) => {
            bag.recover = true;
            let mut stats = bag.stats()?;
            select::mark_non_camera(&bag, &mut stats)?;
            let mut problems = Vec::new();
            let image_topic = choose_image_topic(path, &stats, opts)
                .map_err(|e| problems.push(e.to_string()))
                .ok()
                .map(|(t, _)| t);
            let pose_source = choose_pose_source(path, &stats, opts)
                .map_err(|e| problems.push(e.to_string()))
                .ok()
                .map(|p| describe_pose(&p, opts));
            let range =
                stats
                    .iter()
                    .filter_map(|s| s.log_range)
                    .fold(None, |acc, (a, b)| match acc {
                        None => Some((a, b)),
                        Some((x, y)) => Some((a.min(x), b.max(y))),
                    });
            Ok(Info {
                kind,
                files: bag.files.iter().map(|f| f.1.clone()).collect(),
                topics: topic_list(&stats, |_| true).0,
                time_range: range.map(|(a, b)| (a as f64 * 1e-9, b as f64 * 1e-9)),
                image_topic,
                pose_source,
                problems,
                damage: bag.damage(),
                notes: select::foreign_note(&stats).into_iter().collect(),
            })
        }
        Source::Files(kind, dir) => {
            let files = read_files(kind, &dir, opts)?;
            let stamps = files.images.iter().map(|i| i.0);
            let range = stamps.clone().reduce(f64::min).zip(stamps.reduce(f64::max));
            Ok(Info {
                kind,
                files: vec![dir],
                topics: vec![
                    TopicInfo {
                        name: "images".into(),
                        type_name: "image files".into(),
                        count: files.images.len() as u64,
                    },
                    TopicInfo {
                        name: "poses".into(),
                        type_name: "trajectory".into(),
                        count: files.trajectory.samples().len() as u64,
                    },
                ],
                time_range: range,
                image_topic: None,
                pose_source: Some(files.trajectory_file.display().to_string()),
                problems: Vec::new(),
                damage: Vec::new(),
                notes: Vec::new(),
            })
        }
    }
}

/// The frames of the data at `path`, as a stream; see the module docs.
pub fn open(path: &Path, opts: &Options) -> Result<Frames, RobotError> {
    let inner = match detect(path, opts)? {
        Source::Bag(_, mut bag) => {
            bag.recover = opts.skip_bad;
            Inner::Bag(BagFrames::new(path, bag, opts)?)
        }
        Source::Files(kind, dir) => {
            let files = read_files(kind, &dir, opts)?;
            Inner::Files {
                items: files.images.len() as u64,
                start: files.images.first().map_or(0.0, |i| i.0),
                images: files.images.into_iter().enumerate(),
                trajectory: files.trajectory,
            }
        }
    };
    Ok(Frames {
        inner,
        max_pose_gap: opts.max_pose_gap,
        skipped: Skipped::default(),
        subsample: opts.subsample,
        last_kept: None,
    })
}

enum Inner {
    Bag(BagFrames),
    Files {
        images: std::iter::Enumerate<std::vec::IntoIter<(f64, String, PathBuf)>>,
        items: u64,
        trajectory: Trajectory,
        /// The first image's stamp, where recording time starts.
        start: f64,
    },
}

/// The stream of frames [`open`] gives, in file order; [`Frames::skipped`] counts what it left out.
pub struct Frames {
    inner: Inner,
    max_pose_gap: f64,
    skipped: Skipped,
    subsample: Subsample,
    /// Where the last image kept was, for `subsample.min_distance`.
    last_kept: Option<[f64; 3]>,
}

impl Frames {
    /// The images left out so far, by reason (complete once the stream has ended).
    pub fn skipped(&self) -> Skipped {
        let mut s = self.skipped;
        if let Inner::Bag(b) = &self.inner {
            s.bad += b.skipped_poses;
        }
        s
    }

    /// The damage read past so far (under [`Options::skip_bad`]), one entry for each kind of damage of a file:
    /// complete once the stream has ended, and all found by [`open`] in practice, whose passes over the poses
    /// read every record of the bag.
    pub fn damage(&self) -> Vec<Damage> {
        match &self.inner {
            Inner::Bag(b) => b.damage.list(),
            Inner::Files { .. } => Vec::new(),
        }
    }

    /// What the stream leaves out and why, a line each (topics in encodings the readers do not decode).
    pub fn notes(&self) -> Vec<String> {
        match &self.inner {
            Inner::Bag(b) => b.foreign.iter().cloned().collect(),
            Inner::Files { .. } => Vec::new(),
        }
    }

    /// The input's images, those to be left out included: [`Frame::item`] runs below it.
    pub fn items(&self) -> u64 {
        match &self.inner {
            Inner::Bag(b) => b.items,
            Inner::Files { items, .. } => *items,
        }
    }

    /// The image count that the bag's summary or index declares, where it differs from the messages the bag
    /// holds ([`Frames::items`] counts those).
    pub fn misdeclared_items(&self) -> Option<u64> {
        match &self.inner {
            Inner::Bag(b) => (b.declared != b.items).then_some(b.declared),
            Inner::Files { .. } => None,
        }
    }

    /// Passes over the images before the `item`-th without reading or decoding them, so that the next frame
    /// is the first from `item` on.
    pub fn skip_to(&mut self, item: u64) -> Result<(), RobotError> {
        match &mut self.inner {
            Inner::Bag(b) => b.skip_to(
                item,
                self.max_pose_gap,
                &self.subsample,
                &mut self.last_kept,
            ),
            Inner::Files {
                images,
                items,
                trajectory,
                start,
            } => {
                let at = *items - images.len() as u64;
                for _ in at..item {
                    let Some((i, (stamp, _, _))) = images.next() else {
                        break;
                    };
                    let placed = || {
                        trajectory
                            .interpolate(stamp, self.max_pose_gap)
                            .ok()
                            .map(|p| p.0)
                    };
                    self.subsample
                        .pass_over(i as u64, stamp - *start, placed, &mut self.last_kept);
                }
                Ok(())
            }
        }
    }

    /// The same stream without decoding a bag's images (they come as [`FrameImage::NotRead`]): for what
    /// needs only where and when each frame was taken. Images that would not decode are then not found out.
    pub fn without_images(mut self) -> Frames {
        if let Inner::Bag(b) = &mut self.inner {
            b.decode = bag_frames::Decode::None;
        }
        self
    }

    /// The same stream decoding only the images of `items` ([`Frame::item`]) of a bag, the others coming as
    /// [`FrameImage::NotRead`]: for what needs a few of its images (thumbnails). A dataset's images are files,
    /// never decoded by the stream.
    pub fn with_images_of(mut self, items: std::collections::HashSet<u64>) -> Frames {
        if let Inner::Bag(b) = &mut self.inner {
            b.decode = bag_frames::Decode::Only(items);
        }
        self
    }

    /// Where the recording's time starts, in seconds: a bag's earliest log time, a dataset's first image stamp.
    /// [`Subsample::start`] and [`Subsample::end`] count from it.
    pub fn recording_start(&self) -> f64 {
        match &self.inner {
            Inner::Bag(b) => b.start,
            Inner::Files { start, .. } => *start,
        }
    }

    /// The trajectory the images are placed on.
    pub fn trajectory(&self) -> &Trajectory {
        match &self.inner {
            Inner::Bag(b) => &b.trajectory,
            Inner::Files { trajectory, .. } => trajectory,
        }
    }
}

impl Iterator for Frames {
    type Item = Result<Frame, RobotError>;

    fn next(&mut self) -> Option<Self::Item> {
        let gap = self.max_pose_gap;
        match &mut self.inner {
            Inner::Files {
                images,
                trajectory,
                start,
                ..
            } => {
                for (item, (stamp, name, file)) in images.by_ref() {
                    if !self.subsample.keeps(item as u64, stamp - *start) {
                        self.skipped.subsampled += 1;
                        continue;
                    }
                    match trajectory.interpolate(stamp, gap) {
                        Ok((position, _))
                            if !self.subsample.far_enough(&mut self.last_kept, position) =>
                        {
                            self.skipped.subsampled += 1;
                        }
                        Ok((position, yaw)) => {
                            return Some(Ok(Frame {
                                stamp,
                                position,
                                yaw,
                                name,
                                image: FrameImage::File(file),
                                item: item as u64,
                            }))
                        }
                        Err(reason) => self.skipped.count(reason),
                    }
                }
                None
            }
            Inner::Bag(b) => {
                if b.done {
                    return None;
                }
                let next =
                    b.next_frame(gap, &self.subsample, &mut self.last_kept, &mut self.skipped);
                if !matches!(next, Some(Ok(_))) {
                    b.done = true;
                }
                next
            }
        }
    }
}
