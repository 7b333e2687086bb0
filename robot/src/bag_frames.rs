//! The frames of a bag: the poses read first, then the image topic streamed message by message.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use super::bag::{Bag, MessageIter};
use super::error::{DamageLog, RobotError};
use super::msgs::{self, Kind};
use super::select::{choose_image_topic, choose_pose_source, named_sources, PoseSource};
use super::tf::TfTree;
use super::trajectory::{PoseSample, Trajectory};
use super::{Frame, FrameImage, Options, Skipped, Subsample};

/// The trajectory a bag's pose source gives, and the number of messages the image topic `images` really
/// holds, counted in the same pass (a summary's count may be wrong); bad messages skipped and counted under
/// `skip_bad`.
fn read_poses(
    bag_path: &Path,
    bag: &Bag,
    source: &PoseSource,
    images: &str,
    opts: &Options,
    skipped: &mut Skipped,
) -> Result<(Trajectory, u64), RobotError> {
    let mut topics: HashSet<String> = match source {
        PoseSource::Topic(t, _) => [t.clone()].into(),
        PoseSource::Tf => ["/tf".to_string(), "/tf_static".to_string()].into(),
    };
    topics.insert(images.to_string());
    let mut samples = Vec::new();
    let mut tree = TfTree::default();
    let mut index: HashMap<String, u64> = HashMap::new();
    let mut image_count = 0;
    for m in bag.messages(Some(topics)) {
        let m = m?;
        if m.foreign.is_some() {
            continue;
        }
        if &*m.topic == images {
            image_count += 1;
            continue;
        }
        let i = index.entry(m.topic.to_string()).or_default();
        let idx = *i;
        *i += 1;
        let decoded = match (source, Kind::of(&m.type_name)) {
            (PoseSource::Topic(_, kind), _) => {
                msgs::decode_pose(*kind, &m.data, m.wire).map(|(stamp, pose)| {
                    samples.push(PoseSample {
                        stamp,
                        position: pose.translation,
                        yaw: pose.yaw(),
                    });
                })
            }
            (PoseSource::Tf, Some(Kind::Tf)) => msgs::decode_tf(&m.data, m.wire).map(|ts| {
                let is_static = &*m.topic == "/tf_static";
                ts.into_iter().for_each(|t| tree.add(t, is_static));
            }),
            (PoseSource::Tf, _) => Ok(()),
        };
        if let Err(e) = decoded {
            if !opts.skip_bad {
                return Err(e.locate(&m.file, &m.topic, idx));
            }
            skipped.bad += 1;
        }
    }
    let trajectory = match source {
        PoseSource::Topic(..) => Trajectory::new(samples),
        PoseSource::Tf => {
            // tf2 ignores a leading '/', as the transforms' frame ids have lost theirs.
            let parent = opts.tf_frames.0.trim_start_matches('/');
            let child = opts.tf_frames.1.trim_start_matches('/');
            tree.trajectory(parent, child, opts.max_pose_gap)
                .map_err(|what| RobotError::bad_file(bag_path, what))?
        }
    };
    Ok((trajectory, image_count))
}

pub(super) struct BagFrames {
    topic: String,
    kind: Kind,
    messages: MessageIter,
    pub(super) trajectory: Trajectory,
    skip_bad: bool,
    index: u64,
    /// Set once the stream has ended or failed.
    pub(super) done: bool,
    /// Bad pose messages skipped while reading the poses.
    pub(super) skipped_poses: u64,
    /// The image topic's message count, as counted in the file.
    pub(super) items: u64,
    /// The image topic's message count as the bag's summary or index declares it.
    pub(super) declared: u64,
    /// Which images are decoded (the others come as `FrameImage::NotRead`).
    pub(super) decode: Decode,
    /// The damage the passes over the bag read past.
    pub(super) damage: DamageLog,
    /// The topics left out as their encoding is not decoded, in a line.
    pub(super) foreign: Option<String>,
    /// Where recording time starts: the earliest log time, seconds.
    pub(super) start: f64,
}

impl BagFrames {
    pub(super) fn new(path: &Path, bag: Bag, opts: &Options) -> Result<Self, RobotError> {
        // The stats give the image topic's message count, and the topics when they are not named.
        let mut stats = bag.stats()?;
        super::select::mark_non_camera(&bag, &mut stats)?;
        let foreign = super::select::foreign_note(&stats);
        let (topic, kind, source) = if opts.image_topic.is_some() && opts.pose_topic.is_some() {
            let t = opts.image_topic.clone().unwrap_or_default();
            let p = opts.pose_topic.clone().unwrap_or_default();
            named_sources(path, &bag, t, p)?
        } else {
            let (t, k) = choose_image_topic(path, &stats, opts)?;
            (t, k, choose_pose_source(path, &stats, opts)?)
        };
        let start = stats
            .iter()
            .filter_map(|s| s.log_range)
            .map(|r| r.0)
            .min()
            .map_or(0.0, |ns| ns as f64 * 1e-9);
        let declared: u64 = stats
            .iter()
            .filter(|s| s.name == topic)
            .map(|s| s.count)
            .sum();
        let mut skipped = Skipped::default();
        // What the bag holds, not what its summary declares: checkpoints and `--resume` count these items.
        let (trajectory, items) = read_poses(path, &bag, &source, &topic, opts, &mut skipped)?;

        let messages = bag.messages(Some([topic.clone()].into()));
        Ok(BagFrames {
            topic,
            kind,
            messages,
            trajectory,
            skip_bad: opts.skip_bad,
            index: 0,
            done: false,
            skipped_poses: skipped.bad,
            items,
            declared,
            decode: Decode::All,
            damage: bag.damage.clone(),
            foreign,
            start,
        })
    }
}

impl BagFrames {
    /// Passes over the image messages before the `item`-th without decoding them (reading their stamps only
    /// when `subsample` keeps images by distance, to place them as reading them would).
    pub(super) fn skip_to(
        &mut self,
        item: u64,
        gap: f64,
        subsample: &Subsample,
        last_kept: &mut Option<[f64; 3]>,
    ) -> Result<(), RobotError> {
        while self.index < item {
            match self.messages.next() {
                Some(Ok(m)) => {
                    if let Ok(stamp) = msgs::image_stamp(&m.data, m.wire) {
                        let placed = || self.trajectory.interpolate(stamp, gap).ok().map(|p| p.0);
                        subsample.pass_over(self.index, stamp - self.start, placed, last_kept);
                    }
                    self.index += 1
                }
                Some(Err(e)) => return Err(e),
                None => break,
            }
        }
        Ok(())
    }

    pub(super) fn next_frame(
        &mut self,
        gap: f64,
        subsample: &Subsample,
        last_kept: &mut Option<[f64; 3]>,
        skipped: &mut Skipped,
    ) -> Option<Result<Frame, RobotError>> {
        loop {
            let m = match self.messages.next()? {
                Ok(m) => m,
                Err(e) => return Some(Err(e)),
            };
            let index = self.index;
            self.index += 1;
            // The stamp first: an image without a pose is not decoded at all.
            let placed = msgs::image_stamp(&m.data, m.wire)
                .map(|s| (s, self.trajectory.interpolate(s, gap)));
            let decoded = match placed {
                Ok((stamp, _)) if !subsample.keeps(index, stamp - self.start) => {
                    skipped.subsampled += 1;
                    continue;
                }
                Ok((_, Err(reason))) => {
                    skipped.count(reason);
                    continue;
                }
                Ok((_, Ok((position, _)))) if !subsample.far_enough(last_kept, position) => {
                    skipped.subsampled += 1;
                    continue;
                }
                Ok((stamp, Ok(pose))) if !self.decode.decodes(index) => Ok(((stamp, None), pose)),
                Ok((_, Ok(pose))) => msgs::decode_image(self.kind, &m.data, m.wire)
                    .map(|(stamp, img)| ((stamp, Some(img)), pose)),
                Err(e) => Err(e),
            };
            match decoded {
                Ok(((stamp, img), (position, yaw))) => {
                    return Some(Ok(Frame {
                        stamp,
                        position,
                        yaw,
                        name: format!("{}#{index}", self.topic),
                        item: index,
                        image: img.map_or(FrameImage::NotRead, FrameImage::Decoded),
                    }))
                }
                Err(_) if self.skip_bad => skipped.bad += 1,
                Err(e) => return Some(Err(e.locate(&m.file, &self.topic, index))),
            }
        }
    }
}

/// Which of a bag's images a stream decodes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Decode {
    /// Every image.
    All,
    /// None: the stream is read for its poses.
    None,
    /// Those of these items (image messages of the topic, from 0).
    Only(std::collections::HashSet<u64>),
}

impl Decode {
    fn decodes(&self, item: u64) -> bool {
        match self {
            Decode::All => true,
            Decode::None => false,
            Decode::Only(items) => items.contains(&item),
        }
    }
}
