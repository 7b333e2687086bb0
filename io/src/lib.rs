//! File formats and dataset readers of topomap.
#![warn(missing_docs)]

/// Robot data as streams of posed camera frames: ROS 1 and ROS 2 bags, TUM RGB-D, KITTI, trajectories.
pub mod robot;
