//! The pose of one frame in another from `/tf` and `/tf_static`: the chain of transforms composed.
//!
//! ```text
//! frames form a tree, each child with one parent; for (parent P, child C) walk up from C:
//!   C -> F1 -> ... -> P, then  T_P_C(t) = T_P_Fk(t) * ... * T_F1_C(t)
//! static edges (/tf_static) hold at every time; dynamic edges (/tf) are sampled.
//! samples of T_P_C are taken at every stamp of every dynamic edge of the chain, each other dynamic
//! edge interpolated there (lerp + slerp) between its bracketing samples, if they are at most
//! max_pose_gap apart; stamps outside an edge's samples give no sample.
//! ```

use std::collections::HashMap;

use super::msgs::Transform;
use super::trajectory::{Pose, PoseSample, Trajectory};

/// The transforms seen so far, by child frame.
#[derive(Debug, Default)]
pub(crate) struct TfTree {
    statics: HashMap<String, (String, Pose)>,
    dynamic: HashMap<String, (String, Vec<(f64, Pose)>)>,
}

enum Edge<'a> {
    Static(&'a Pose),
    Dynamic(&'a [(f64, Pose)]),
}

impl TfTree {
    pub(crate) fn add(&mut self, t: Transform, is_static: bool) {
        if is_static {
            self.statics.insert(t.child, (t.parent, t.pose));
            return;
        }
        let e = self
            .dynamic
            .entry(t.child)
            .or_insert_with(|| (t.parent.clone(), Vec::new()));
        e.0 = t.parent;
        e.1.push((t.stamp, t.pose));
    }

    fn parent_of(&self, child: &str) -> Option<(&str, Edge<'_>)> {
        if let Some((p, samples)) = self.dynamic.get(child) {
            return Some((p, Edge::Dynamic(samples)));
        }
        self.statics
            .get(child)
            .map(|(p, pose)| (p.as_str(), Edge::Static(pose)))
    }

    /// The trajectory of `child` in `parent`, or what is missing.
    pub(crate) fn trajectory(
        &mut self,
        parent: &str,
        child: &str,
        max_pose_gap: f64,
    ) -> Result<Trajectory, String> {
        for (_, samples) in self.dynamic.values_mut() {
            samples.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        // The chain from child up to parent, child's edge first.
        let mut chain = Vec::new();
        let mut frame = child.to_string();
        while frame != parent {
            let Some((p, edge)) = self.parent_of(&frame) else {
                let mut known: Vec<_> = self
                    .dynamic
                    .keys()
                    .chain(self.statics.keys())
                    .cloned()
                    .collect();
                known.sort();
                return Err(format!(
                    "no chain of transforms from {parent:?} to {child:?}: {frame:?} has no parent (child frames seen: {})",
                    known.join(", ")
                ));
            };
            chain.push(edge);
            frame = p.to_string();
            if chain.len() > 256 {
                return Err(format!("the transforms above {child:?} form a loop"));
            }
        }
        let mut stamps: Vec<f64> = chain
            .iter()
            .filter_map(|e| match e {
                Edge::Dynamic(s) => Some(s.iter().map(|(t, _)| *t)),
                Edge::Static(_) => None,
            })
            .flatten()
            .collect();
        if chain.iter().all(|e| matches!(e, Edge::Static(_))) {
            return Err(format!(
                "the transforms from {parent:?} to {child:?} are all static: no motion to follow"
            ));
        }
        stamps.sort_by(f64::total_cmp);
        stamps.dedup();
        let samples = stamps
            .into_iter()
            .filter_map(|t| {
                let mut pose = Pose::IDENTITY;
                for e in chain.iter().rev() {
                    let edge = match e {
                        Edge::Static(p) => **p,
                        Edge::Dynamic(s) => at(s, t, max_pose_gap)?,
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
        Ok(Trajectory::new(samples))
    }
}

/// A dynamic edge at time `t`, interpolated between the samples around it.
pub(crate) fn at(samples: &[(f64, Pose)], t: f64, max_pose_gap: f64) -> Option<Pose> {
    let j = samples.partition_point(|(s, _)| *s <= t);
    if j == 0 {
        return None;
    }
    let (t0, p0) = samples[j - 1];
    if t0 == t {
        return Some(p0);
    }
    let (t1, p1) = *samples.get(j)?;
    if t1 - t0 > max_pose_gap {
        return None;
    }
    Some(p0.lerp(&p1, (t - t0) / (t1 - t0)))
}
