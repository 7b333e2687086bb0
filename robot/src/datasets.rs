//! Datasets of image files with a trajectory: TUM RGB-D, KITTI odometry, timestamp-named images.
//!
//! ```text
//! TUM RGB-D      rgb.txt ("timestamp filename" a line, # comments) + groundtruth.txt (TUM trajectory)
//! KITTI odometry image_2/ (or image_0/) 000000.png..., times.txt (seconds a line), poses.txt (3x4 a line)
//! image folder   <seconds>.png|jpg|jpeg, e.g. 1305031102.175304.png, + a TUM trajectory file
//! ```

use std::path::{Path, PathBuf};

use super::error::RobotError;
use super::trajectory::{
    data_lines, parse_numbers, read_kitti_poses, read_tum_trajectory, Trajectory,
};

/// The images of a dataset (stamp, name, file), by stamp, and its trajectory.
pub(crate) struct ImageFiles {
    pub images: Vec<(f64, String, PathBuf)>,
    pub trajectory: Trajectory,
    /// The file the trajectory was read from.
    pub trajectory_file: PathBuf,
}

fn read_text(path: &Path) -> Result<String, RobotError> {
    let bytes = super::read_regular(path)?;
    String::from_utf8(bytes).map_err(|_| RobotError::bad_file(path, "not UTF-8 text"))
}

fn sorted(
    mut images: Vec<(f64, String, PathBuf)>,
    trajectory: Trajectory,
    trajectory_file: PathBuf,
) -> ImageFiles {
    images.sort_by(|a, b| a.0.total_cmp(&b.0));
    ImageFiles {
        images,
        trajectory,
        trajectory_file,
    }
}

/// A TUM RGB-D folder; the trajectory is `trajectory` if given, else the folder's `groundtruth.txt`.
pub(crate) fn tum(dir: &Path, trajectory: Option<&Path>) -> Result<ImageFiles, RobotError> {
    let list = dir.join("rgb.txt");
    let text = read_text(&list)?;
    let mut images = Vec::new();
    for (line, l) in data_lines(&text) {
        let bad = |what: &str| RobotError::BadLine {
            path: list.clone(),
            line,
            what: what.to_string(),
        };
        let mut f = l.split_whitespace();
        let (Some(t), Some(name), None) = (f.next(), f.next(), f.next()) else {
            return Err(bad("expected \"timestamp filename\""));
        };
        let stamp = t
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| bad("the timestamp is not a number"))?;
        images.push((stamp, name.to_string(), dir.join(name)));
    }
    let traj = trajectory.map_or_else(|| dir.join("groundtruth.txt"), Path::to_path_buf);
    let trajectory = read_tum_trajectory(&traj)?;
    Ok(sorted(images, trajectory, traj))
}

/// The image folder of a KITTI odometry sequence, if `dir` is one.
pub(crate) fn kitti_image_dir(dir: &Path) -> Option<PathBuf> {
    if !dir.join("times.txt").is_file() {
        return None;
    }
    ["image_2", "image_0"]
        .iter()
        .map(|d| dir.join(d))
        .find(|d| d.is_dir())
}

/// A KITTI odometry sequence; the poses are `trajectory` if given, else the folder's `poses.txt`.
pub(crate) fn kitti(dir: &Path, trajectory: Option<&Path>) -> Result<ImageFiles, RobotError> {
    let image_dir = kitti_image_dir(dir).ok_or_else(|| RobotError::UnknownLayout {
        path: dir.to_path_buf(),
        what: "a KITTI sequence needs times.txt and image_2/ or image_0/".into(),
    })?;
    let times_path = dir.join("times.txt");
    let text = read_text(&times_path)?;
    let mut times = Vec::new();
    let mut images = Vec::new();
    for (line, l) in data_lines(&text) {
        let [t] = parse_numbers::<1>(&times_path, line, l)?;
        let name = format!("{:06}.png", times.len());
        let file = image_dir.join(&name);
        if !file.is_file() {
            return Err(RobotError::BadLine {
                path: times_path.clone(),
                line,
                what: format!("frame {} has no image {file:?}", times.len()),
            });
        }
        times.push(t);
        images.push((t, name, file));
    }
    let poses = trajectory.map_or_else(|| dir.join("poses.txt"), Path::to_path_buf);
    let trajectory = read_kitti_poses(&poses, &times)?;
    Ok(sorted(images, trajectory, poses))
}

/// The stamp an image file's name gives, e.g. `1305031102.175304.png` -> 1305031102.175304.
pub fn stamp_of_file_name(path: &Path) -> Option<f64> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    if !matches!(ext.as_str(), "png" | "jpg" | "jpeg") {
        return None;
    }
    path.file_stem()?
        .to_str()?
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
}

/// The timestamp-named images of a folder (other files ignored), placed on a TUM trajectory.
pub(crate) fn stamped_folder(dir: &Path, trajectory: &Path) -> Result<ImageFiles, RobotError> {
    let entries = std::fs::read_dir(dir).map_err(|e| RobotError::io(dir, e))?;
    let mut images = Vec::new();
    for e in entries {
        let path = e.map_err(|e| RobotError::io(dir, e))?.path();
        if let Some(stamp) = stamp_of_file_name(&path) {
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            images.push((stamp, name, path));
        }
    }
    if images.is_empty() {
        return Err(RobotError::UnknownLayout {
            path: dir.to_path_buf(),
            what: "no images named by their timestamp (e.g. 1305031102.175304.png)".into(),
        });
    }
    let traj = read_tum_trajectory(trajectory)?;
    Ok(sorted(images, traj, trajectory.to_path_buf()))
}
