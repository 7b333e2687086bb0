//! Datasets of image files with a trajectory: TUM RGB-D, KITTI odometry, timestamp-named images.
//!
//! ```text
//! TUM RGB-D      rgb.txt ("timestamp filename" a line, # comments) + groundtruth.txt (TUM trajectory)
//! KITTI odometry image_2/ (or image_0/) 000000.png..., times.txt (seconds a line), poses.txt (3x4 a line)
//! EuRoC / ASL   mav0/cam0/data.csv ("t_ns,filename" a line) + mav0/cam0/data/<t_ns>.png, ground truth
//!                mav0/state_groundtruth_estimate0/data.csv (EuRoC) or mav0/mocap0/data.csv (TUM-VI), ASL CSV
//! image folder   <seconds>.png|jpg|jpeg, e.g. 1305031102.175304.png, or <nanoseconds>.png (a stem of 19
//!                digits), + a trajectory file (TUM or ASL CSV)
//! ```
//!
//! An EuRoC folder's poses are the body's (the IMU's frame, as its ground truth gives them), not the camera's.

use std::path::{Path, PathBuf};

use super::error::RobotError;
use super::trajectory::{
    data_lines, ns_to_seconds, parse_numbers, read_kitti_poses, read_trajectory, Trajectory,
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
    let trajectory = read_trajectory(&traj)?;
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

/// The stamp an image file's name gives, in seconds: `1305031102.175304.png` -> 1305031102.175304, and a stem of
/// 19 digits is nanoseconds (EuRoC's, TUM-VI's): `1403715273262142976.png` -> 1403715273.262142976.
pub fn stamp_of_file_name(path: &Path) -> Option<f64> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    if !matches!(ext.as_str(), "png" | "jpg" | "jpeg") {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    if stem.len() == 19 && stem.bytes().all(|b| b.is_ascii_digit()) {
        return stem.parse().ok().map(ns_to_seconds);
    }
    stem.parse::<f64>().ok().filter(|v| v.is_finite())
}

/// The `mav0` folder of an EuRoC / ASL sequence at `dir` (the sequence folder or `mav0` itself), if it has
/// `cam0/data.csv`.
pub(crate) fn euroc_root(dir: &Path) -> Option<PathBuf> {
    [dir.join("mav0"), dir.to_path_buf()]
        .into_iter()
        .find(|m| m.join("cam0").join("data.csv").is_file())
}

/// The ground truth files an ASL sequence may have, in the order looked for.
const ASL_GROUND_TRUTH: [&str; 2] = ["state_groundtruth_estimate0", "mocap0"];

/// An EuRoC / ASL sequence: `cam0`'s images placed on `trajectory` if given, else on the ground truth.
pub(crate) fn euroc(dir: &Path, trajectory: Option<&Path>) -> Result<ImageFiles, RobotError> {
    let root = euroc_root(dir).ok_or_else(|| RobotError::UnknownLayout {
        path: dir.to_path_buf(),
        what: "an EuRoC / ASL sequence needs mav0/cam0/data.csv".into(),
    })?;
    let list = root.join("cam0").join("data.csv");
    let text = read_text(&list)?;
    let mut images = Vec::new();
    for (line, l) in data_lines(&text) {
        let bad = |what: String| RobotError::BadLine {
            path: list.clone(),
            line,
            what,
        };
        let Some((t, name)) = l.split_once(',') else {
            return Err(bad("expected \"timestamp [ns],filename\"".into()));
        };
        let (t, name) = (t.trim(), name.trim());
        let ns: u64 = t
            .parse()
            .map_err(|_| bad(format!("{t:?} is not a timestamp in nanoseconds")))?;
        if name.is_empty() || name.contains(',') {
            return Err(bad(format!("{name:?} is not one file name")));
        }
        let file = root.join("cam0").join("data").join(name);
        images.push((ns_to_seconds(ns), name.to_string(), file));
    }
    let traj = match trajectory {
        Some(t) => t.to_path_buf(),
        None => ASL_GROUND_TRUTH
            .iter()
            .map(|d| root.join(d).join("data.csv"))
            .find(|p| p.is_file())
            .ok_or_else(|| RobotError::UnknownLayout {
                path: dir.to_path_buf(),
                what: format!(
                    "an EuRoC / ASL sequence without ground truth ({}/data.csv): give a trajectory file",
                    ASL_GROUND_TRUTH.join("/data.csv or ")
                ),
            })?,
    };
    let trajectory = read_trajectory(&traj)?;
    Ok(sorted(images, trajectory, traj))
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
    let traj = read_trajectory(trajectory)?;
    Ok(sorted(images, traj, trajectory.to_path_buf()))
}
