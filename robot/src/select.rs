//! Which topics of a bag give the images and the poses: the named ones, else the only one of a
//! suitable type; several or none is an error listing the candidates or the bag's topics.
//!
//! Pose topics are Odometry, PoseStamped and PoseWithCovarianceStamped; `/tf` is used when none
//! exists (a bag with odometry nearly always has `/tf` too, which would make every choice ambiguous).

use std::path::Path;

use super::bag::{Bag, TopicStats};
use super::error::{RobotError, TopicInfo, TopicList};
use super::msgs::Kind;
use super::Options;

/// The pose source chosen for a bag.
pub(super) enum PoseSource {
    /// A pose topic and its kind.
    Topic(String, Kind),
    /// `/tf` and `/tf_static`, composed between `Options::tf_frames`.
    Tf,
}

pub(super) fn topic_list(stats: &[TopicStats], keep: impl Fn(&TopicStats) -> bool) -> TopicList {
    TopicList(
        stats
            .iter()
            .filter(|s| keep(s))
            .map(|s| TopicInfo {
                name: s.name.clone(),
                type_name: s.type_name.clone(),
                count: s.count,
            })
            .collect(),
    )
}

/// What a topic can serve as: nothing if its messages are in an encoding the readers do not decode.
pub(super) fn kind_of(s: &TopicStats) -> Option<Kind> {
    if s.foreign.is_some() || s.non_camera.is_some() {
        return None;
    }
    Kind::of(&s.type_name)
}

/// The error for a topic named as the `kind` topic whose messages are in `encoding`, which is not decoded.
pub(super) fn foreign_topic(path: &Path, topic: &str, encoding: &str, kind: &str) -> RobotError {
    RobotError::bad_file(
        path,
        format!(
            "topic {topic} has message encoding {encoding:?}, which topomap does not decode (cdr and ros1 it \
             does): it cannot be the {kind} topic"
        ),
    )
}

/// One line naming the topics of encodings the readers do not decode, which are left out, if there are any.
pub(super) fn foreign_note(stats: &[TopicStats]) -> Option<String> {
    let foreign: Vec<String> = stats
        .iter()
        .filter_map(|s| Some(format!("{} ({})", s.name, s.foreign.as_deref()?)))
        .collect();
    (!foreign.is_empty()).then(|| {
        format!(
            "left out: topics in encodings topomap does not decode: {}",
            foreign.join(", ")
        )
    })
}

/// Marks the raw image topics whose first message is not a camera's picture (depth, `16UC1` or `32FC1`), which
/// are then never chosen: one pass over the bag up to the first message of each (a message that does not decode
/// leaves its topic a candidate, to fail where it is read).
pub(super) fn mark_non_camera(bag: &Bag, stats: &mut [TopicStats]) -> Result<(), RobotError> {
    let mut left: std::collections::HashSet<String> = stats
        .iter()
        .filter(|s| s.count > 0 && kind_of(s) == Some(Kind::Image))
        .map(|s| s.name.clone())
        .collect();
    if left.is_empty() {
        return Ok(());
    }
    let mut found = Vec::new();
    for m in bag.messages(Some(left.clone())) {
        let m = m?;
        if !left.remove(&*m.topic) {
            continue;
        }
        if let Ok(encoding) = super::msgs::image_encoding(&m.data, m.wire) {
            if !super::pixels::is_camera(&encoding) {
                found.push((m.topic.to_string(), encoding));
            }
        }
        if left.is_empty() {
            break;
        }
    }
    for (topic, encoding) in found {
        if let Some(s) = stats.iter_mut().find(|s| s.name == topic) {
            s.non_camera = Some(encoding);
        }
    }
    Ok(())
}

/// The named topic's encoding, if it is one the readers do not decode.
fn foreign_of<'a>(stats: &'a [TopicStats], topic: &str) -> Option<&'a str> {
    stats
        .iter()
        .find(|s| s.name == topic)
        .and_then(|s| s.foreign.as_deref())
}

pub(super) fn choose_image_topic(
    path: &Path,
    stats: &[TopicStats],
    opts: &Options,
) -> Result<(String, Kind), RobotError> {
    if let Some(t) = &opts.image_topic {
        if let Some(encoding) = foreign_of(stats, t) {
            return Err(foreign_topic(path, t, encoding, "image"));
        }
        let non_camera = stats
            .iter()
            .find(|s| &s.name == t)
            .and_then(|s| s.non_camera.as_deref());
        if let Some(encoding) = non_camera {
            return Err(RobotError::bad_file(
                path,
                format!(
                    "topic {t} holds {encoding:?} images, not a camera's (depth, say): it cannot be the image topic"
                ),
            ));
        }
        return match stats.iter().find(|s| &s.name == t).and_then(kind_of) {
            Some(k) if k.is_image() => Ok((t.clone(), k)),
            _ => Err(RobotError::UnusableTopic {
                path: path.to_path_buf(),
                topic: t.clone(),
                kind: "image",
                topics: topic_list(stats, |_| true),
            }),
        };
    }
    let candidates: Vec<_> = stats
        .iter()
        .filter(|s| kind_of(s).is_some_and(Kind::is_image))
        .collect();
    match candidates.as_slice() {
        [one] => Ok((one.name.clone(), kind_of(one).unwrap_or(Kind::Image))),
        [] => Err(RobotError::NoTopic {
            path: path.to_path_buf(),
            kind: "image",
            topics: topic_list(stats, |_| true),
        }),
        _ => Err(RobotError::AmbiguousTopic {
            path: path.to_path_buf(),
            kind: "image",
            candidates: topic_list(stats, |s| kind_of(s).is_some_and(Kind::is_image)),
        }),
    }
}

pub(super) fn choose_pose_source(
    path: &Path,
    stats: &[TopicStats],
    opts: &Options,
) -> Result<PoseSource, RobotError> {
    let has_tf = stats
        .iter()
        .any(|s| s.name == "/tf" && kind_of(s) == Some(Kind::Tf));
    if let Some(t) = &opts.pose_topic {
        if t == "/tf" && has_tf {
            return Ok(PoseSource::Tf);
        }
        if let Some(encoding) = foreign_of(stats, t) {
            return Err(foreign_topic(path, t, encoding, "pose"));
        }
        return match stats.iter().find(|s| &s.name == t).and_then(kind_of) {
            Some(k) if k.is_pose() => Ok(PoseSource::Topic(t.clone(), k)),
            _ => Err(RobotError::UnusableTopic {
                path: path.to_path_buf(),
                topic: t.clone(),
                kind: "pose",
                topics: topic_list(stats, |_| true),
            }),
        };
    }
    let is_pose = |s: &TopicStats| kind_of(s).is_some_and(Kind::is_pose);
    let candidates: Vec<_> = stats.iter().filter(|s| is_pose(s)).collect();
    match candidates.as_slice() {
        [one] => Ok(PoseSource::Topic(
            one.name.clone(),
            kind_of(one).unwrap_or(Kind::Odometry),
        )),
        [] if has_tf => Ok(PoseSource::Tf),
        [] => Err(RobotError::NoTopic {
            path: path.to_path_buf(),
            kind: "pose",
            topics: topic_list(stats, |_| true),
        }),
        _ => Err(RobotError::AmbiguousTopic {
            path: path.to_path_buf(),
            kind: "pose",
            candidates: topic_list(stats, is_pose),
        }),
    }
}

pub(super) fn describe_pose(source: &PoseSource, opts: &Options) -> String {
    match source {
        PoseSource::Topic(t, _) => t.clone(),
        PoseSource::Tf => format!("/tf {} -> {}", opts.tf_frames.0, opts.tf_frames.1),
    }
}

/// The kinds of named topics, from the first message of each (no pass over the whole bag).
pub(super) fn named_sources(
    path: &Path,
    bag: &Bag,
    image: String,
    pose: String,
) -> Result<(String, Kind, PoseSource), RobotError> {
    let type_of = |topic: &str, kind: &str| -> Result<Option<Kind>, RobotError> {
        let mut it = bag.messages(Some([topic.to_string()].into()));
        Ok(match it.next().transpose()? {
            Some(m) => match &m.foreign {
                Some(encoding) => return Err(foreign_topic(path, topic, encoding, kind)),
                None => Kind::of(&m.type_name),
            },
            None => None,
        })
    };
    let unusable = |topic: String, kind| -> Result<_, RobotError> {
        Err(RobotError::UnusableTopic {
            path: path.to_path_buf(),
            topic,
            kind,
            topics: topic_list(&bag.stats()?, |_| true),
        })
    };
    let image_kind = match type_of(&image, "image")? {
        Some(k) if k.is_image() => k,
        _ => return unusable(image, "image"),
    };
    let source = match type_of(&pose, "pose")? {
        Some(Kind::Tf) if pose == "/tf" => PoseSource::Tf,
        Some(k) if k.is_pose() => PoseSource::Topic(pose, k),
        _ => return unusable(pose, "pose"),
    };
    Ok((image, image_kind, source))
}
