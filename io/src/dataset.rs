//! Image datasets: what `extract` (and every command given `--weights`) reads images from.
//!
//! Two layouts:
//! - a **COLD sequence folder**: `std_cam/*.jpeg` named `t<unix time>_x<m>_y<m>_a<rad>.jpeg` (the name carries
//!   the capture position), in time order, and optionally `localization/places.lst` with lines
//!   `<file name> <room code>` giving room labels (and from them place categories);
//! - a **CSV manifest** `image,x,y[,z][,label…]`: image paths relative to the manifest (or absolute), any of the
//!   label columns `room`, `place`, `label`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::bad_input;
use crate::frames::{Frames, LABEL_COLUMNS};

/// The images of a dataset with their positions and labels, in capture order.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The folder or manifest it was read from.
    pub source: PathBuf,
    /// Image files, in order.
    pub images: Vec<PathBuf>,
    /// Position dimensions (2 or 3).
    pub position_dims: usize,
    /// Row-major `len × position_dims` positions.
    pub positions: Vec<f64>,
    /// Label columns, one entry per image.
    pub labels: BTreeMap<String, Vec<String>>,
}

/// COLD room codes (without the part suffix) and the place category each belongs to.
pub const COLD_PLACES: [(&str, &str); 13] = [
    ("CR", "corridor"),
    ("PA", "printer_area"),
    ("1PO", "one_person_office"),
    ("2PO", "two_person_office"),
    ("2PO1", "two_person_office"),
    ("2PO2", "two_person_office"),
    ("TL", "bathroom"),
    ("ST", "stairs"),
    ("LO", "large_office"),
    ("KT", "kitchen"),
    ("TR", "terminal_room"),
    ("CNR", "conference_room"),
    ("RL", "robotics_lab"),
];

/// What an input path is: the one place the command line decides how to read an `--input`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// A CSV with feature columns (`x`, `y`[, `z`], metadata, labels, features).
    FeatureTable,
    /// A feature file written by `topomap extract` (`.safetensors`).
    FeatureFile,
    /// A COLD sequence folder (`std_cam/`).
    ColdFolder,
    /// A CSV manifest of images (an `image` column and no feature columns).
    Manifest,
    /// A ROS 1 bag (`.bag`).
    Ros1Bag,
    /// A ROS 2 bag: a folder with `metadata.yaml` or of split files `NAME_0.mcap`, `NAME_1.mcap`…, or one
    /// `.mcap` or `.db3` file.
    Ros2Bag,
    /// A TUM RGB-D folder (`rgb.txt`).
    Tum,
    /// A KITTI odometry sequence (`image_2/` or `image_0/`, `times.txt`).
    Kitti,
    /// An EuRoC / ASL sequence (`mav0/cam0/data.csv`).
    Euroc,
    /// A folder of timestamp-named images, placed on a `--trajectory` file.
    ImageFolder,
}

impl InputKind {
    /// Whether the input holds images, whose features need GoogLeNet weights.
    pub fn has_images(self) -> bool {
        !matches!(self, InputKind::FeatureTable | InputKind::FeatureFile)
    }

    /// Whether the input is robot data read by [`crate::robot`] (a bag or a posed image folder).
    pub fn is_robot(self) -> bool {
        matches!(
            self,
            InputKind::Ros1Bag
                | InputKind::Ros2Bag
                | InputKind::Tum
                | InputKind::Kitti
                | InputKind::Euroc
                | InputKind::ImageFolder
        )
    }

    /// How messages and `topomap info` name the kind.
    pub fn name(self) -> &'static str {
        match self {
            InputKind::FeatureTable => "feature table",
            InputKind::FeatureFile => "feature file",
            InputKind::ColdFolder => "COLD sequence folder",
            InputKind::Manifest => "image manifest",
            InputKind::Ros1Bag => "ROS 1 bag",
            InputKind::Ros2Bag => "ROS 2 bag",
            InputKind::Tum => "TUM RGB-D folder",
            InputKind::Kitti => "KITTI sequence",
            InputKind::Euroc => "EuRoC / ASL sequence",
            InputKind::ImageFolder => "image folder",
        }
    }
}

/// What `path` is, from its extension, its header (CSV) or the files it holds (folder); `has_trajectory`:
/// whether a `--trajectory` file was given, which makes any other folder a folder of timestamp-named images.
///
/// A CSV with an `image` column is a manifest when all its columns are manifest columns, or when it has a
/// column only a manifest has (`yaw`, `qx`…`qw`) — then any other column is an error naming it. With other
/// columns and none of those it is a feature table that names its images (as the COLD feature tables do).
pub fn detect(path: &Path, has_trajectory: bool) -> Result<InputKind> {
    if path.is_dir() {
        let has = |name: &str| path.join(name).is_file();
        let kind = if has("metadata.yaml") || crate::robot::is_split_bag_folder(path) {
            InputKind::Ros2Bag
        } else if has("rgb.txt") {
            InputKind::Tum
        } else if (path.join("image_2").is_dir() || path.join("image_0").is_dir())
            && has("times.txt")
        {
            InputKind::Kitti
        } else if path.join("mav0/cam0/data.csv").is_file() || path.join("cam0/data.csv").is_file()
        {
            InputKind::Euroc
        } else if path.join("std_cam").is_dir() {
            InputKind::ColdFolder
        } else if has_trajectory {
            InputKind::ImageFolder
        } else {
            return Err(bad_input!(
                "{}: not a COLD sequence folder (no std_cam/), a ROS 2 bag (metadata.yaml, or NAME_0.mcap…), a TUM RGB-D folder \
                 (rgb.txt), a KITTI sequence (image_2/ or image_0/ and times.txt) or an EuRoC / ASL sequence \
                 (mav0/cam0/data.csv); a folder of timestamp-named \
                 images needs --trajectory FILE",
                path.display()
            ));
        };
        return Ok(kind);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("bag") => Ok(InputKind::Ros1Bag),
        Some("mcap" | "db3") => Ok(InputKind::Ros2Bag),
        Some("safetensors") => Ok(InputKind::FeatureFile),
        // An unreadable CSV is left to the table reader, whose message names the problem.
        Some("csv") => match csv_header(path) {
            Some(header) if header.iter().any(|h| h == "image") => {
                let unknown = unknown_manifest_columns(&header);
                if unknown.is_empty() || header.iter().any(|h| MANIFEST_ONLY.contains(&h.as_str())) {
                    Ok(InputKind::Manifest)
                } else {
                    Ok(InputKind::FeatureTable)
                }
            }
            _ => Ok(InputKind::FeatureTable),
        },
        _ => Err(bad_input!(
            "{}: unknown input kind, expected a feature table (.csv), a feature file (.safetensors), an image \
             dataset (a COLD folder or a CSV manifest) or robot data (.bag, .mcap, .db3, a ROS 2 bag, TUM or KITTI \
             folder, or a folder of images with --trajectory)",
            path.display()
        )),
    }
}

/// Whether `path` holds images (an image dataset or robot data) rather than features.
pub fn is_dataset(path: &Path) -> bool {
    detect(path, false).is_ok_and(InputKind::has_images)
}

/// Columns a manifest may have besides the label columns.
const MANIFEST_COLUMNS: [&str; 11] = [
    "image", "frame", "x", "y", "z", "t", "yaw", "qx", "qy", "qz", "qw",
];
/// Columns only a manifest has: in a feature table they would be read as features.
const MANIFEST_ONLY: [&str; 5] = ["yaw", "qx", "qy", "qz", "qw"];

fn unknown_manifest_columns(header: &[String]) -> Vec<&str> {
    header
        .iter()
        .map(String::as_str)
        .filter(|h| !MANIFEST_COLUMNS.contains(h) && !LABEL_COLUMNS.contains(h))
        .collect()
}

/// The trimmed header of a CSV file, if it is a regular file whose header can be read (a device such as
/// `/dev/zero` is left to the table reader, which refuses it unread; a line is read only up to
/// [`crate::input::MAX_LINE_BYTES`]).
fn csv_header(path: &Path) -> Option<Vec<String>> {
    if !path.is_file() {
        return None;
    }
    let file = std::fs::File::open(path).ok()?;
    let limited = crate::input::LineLimit::new(file, crate::input::MAX_LINE_BYTES);
    let mut reader = csv::ReaderBuilder::new().from_reader(limited);
    Some(
        reader
            .headers()
            .ok()?
            .iter()
            .map(|h| h.trim().to_string())
            .collect(),
    )
}

/// How to read a manifest whose positions are not in it, and which position dimensions to keep.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// A TUM trajectory placing the rows of a manifest with a `t` column and no `x`, `y`.
    pub trajectory: Option<PathBuf>,
    /// Rows whose two bracketing pose samples are further apart than this (seconds) are skipped.
    pub max_pose_gap: f64,
    /// Position dimensions, 2 or 3; `None`: a manifest's own columns decide (`z` makes 3), 2 otherwise.
    pub dims: Option<usize>,
}

impl Default for ReadOptions {
    fn default() -> Self {
        ReadOptions {
            trajectory: None,
            max_pose_gap: 0.5,
            dims: None,
        }
    }
}

/// Reads a dataset: a COLD sequence folder or a CSV manifest.
pub fn read(path: &Path) -> Result<Dataset> {
    read_with(path, &ReadOptions::default())
}

/// Reads a dataset with options: a COLD sequence folder, or a CSV manifest (placed on `opts.trajectory` when
/// it has `t` and no positions).
pub fn read_with(path: &Path, opts: &ReadOptions) -> Result<Dataset> {
    let kind = detect(path, opts.trajectory.is_some())?;
    if kind.is_robot() {
        return Err(bad_input!(
            "{}: is a {}, read frame by frame with its features (`topomap extract` it first)",
            path.display(),
            kind.name()
        ));
    }
    let data = if path.is_dir() {
        read_cold(path)?
    } else {
        read_manifest_with(path, opts)?
    };
    match (opts.dims, data.position_dims) {
        (None, _) | (Some(2), 2) | (Some(3), 3) => Ok(data),
        (Some(2), 3) => Ok(Dataset {
            positions: data
                .positions
                .chunks(3)
                .flat_map(|p| [p[0], p[1]])
                .collect(),
            position_dims: 2,
            ..data
        }),
        (Some(d), have) => Err(bad_input!(
            "{}: --dims {d}, but its positions have {have} dimensions (a `z` column makes 3)",
            path.display()
        )),
    }
}

/// The positions, labels and image names of any input that has them without the network: a feature table or
/// feature file as read, an image dataset with no features (`feature_dims` 0) and its image files as paths
/// (so that they can be opened). What `plot` and `view` draw trajectories from.
pub fn trajectory(path: &Path) -> Result<Frames> {
    trajectory_with(path, &crate::robot::Options::default(), None)
}

/// [`trajectory`] of any input, robot data included: a bag's or posed folder's frames placed on their poses
/// by `robot` (as [`crate::source::Source::robot`] places them, positions of `dims` coordinates (default 2),
/// stamps and yaws as the columns `t` and `yaw`), its images left undecoded; image files are named by their
/// paths. A manifest is placed on `robot.trajectory` when it has no positions of its own.
pub fn trajectory_with(
    path: &Path,
    robot: &crate::robot::Options,
    dims: Option<usize>,
) -> Result<Frames> {
    trajectory_labelled(path, robot, dims, None)
}

/// [`trajectory_with`], robot data labelled by `labels` (see [`crate::labels`]) when given.
pub fn trajectory_labelled(
    path: &Path,
    robot: &crate::robot::Options,
    dims: Option<usize>,
    labels: Option<&crate::labels::Labels>,
) -> Result<Frames> {
    match detect(path, robot.trajectory.is_some())? {
        InputKind::FeatureFile => crate::features::load(path),
        InputKind::FeatureTable => crate::frames::read_table(path),
        kind if kind.is_robot() => robot_trajectory(path, robot, dims.unwrap_or(2), labels),
        _ => {
            let opts = ReadOptions {
                trajectory: robot.trajectory.clone(),
                max_pose_gap: robot.max_pose_gap,
                dims,
            };
            let data = read_with(path, &opts)?;
            Ok(Frames {
                source: data.source,
                position_dims: data.position_dims,
                positions: data.positions,
                feature_dims: 0,
                features: Vec::new(),
                feature_names: Vec::new(),
                labels: data.labels,
                images: data
                    .images
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect(),
                provenance: None,
            })
        }
    }
}

fn robot_trajectory(
    path: &Path,
    opts: &crate::robot::Options,
    dims: usize,
    labels: Option<&crate::labels::Labels>,
) -> Result<Frames> {
    use crate::features::robot_error;
    use crate::robot::{self, FrameImage};
    if !(2..=3).contains(&dims) {
        return Err(bad_input!("--dims must be 2 or 3, not {dims}"));
    }
    let stream = robot::open(path, opts)
        .map_err(robot_error)?
        .without_images();
    crate::source::warn_damage(&stream.damage());
    let start = stream.recording_start();
    let (mut positions, mut images, mut stamps, mut yaws) = (vec![], vec![], vec![], vec![]);
    let mut times = Vec::new();
    for frame in stream {
        let frame = frame.map_err(robot_error)?;
        times.push(frame.stamp);
        positions.extend_from_slice(&frame.position[..dims]);
        images.push(match &frame.image {
            FrameImage::File(file) => file.display().to_string(),
            _ => frame.name.clone(),
        });
        stamps.push(frame.stamp.to_string());
        yaws.push(frame.yaw.to_string());
    }
    if images.is_empty() {
        return Err(bad_input!("{}: no frame has a pose", path.display()));
    }
    let mut columns = BTreeMap::from([("t".to_string(), stamps), ("yaw".to_string(), yaws)]);
    if let Some(labels) = labels {
        columns.extend(labels.columns_for(times.into_iter(), start));
    }
    Ok(Frames {
        source: path.to_path_buf(),
        position_dims: dims,
        positions,
        feature_dims: 0,
        features: Vec::new(),
        feature_names: Vec::new(),
        labels: columns,
        images,
        provenance: None,
    })
}

/// Parses a COLD image name `t<time>_x<m>_y<m>_a<rad>.jpeg` into (time, x, y, heading).
pub fn parse_cold_name(name: &str) -> Option<(f64, f64, f64, f64)> {
    let stem = name
        .strip_suffix(".jpeg")
        .or_else(|| name.strip_suffix(".jpg"))?;
    let mut parts = stem.split('_');
    let mut field = |prefix: char| -> Option<f64> {
        let v: f64 = parts.next()?.strip_prefix(prefix)?.parse().ok()?;
        v.is_finite().then_some(v)
    };
    let parsed = (field('t')?, field('x')?, field('y')?, field('a')?);
    parts.next().is_none().then_some(parsed)
}

/// Reads a COLD sequence folder.
pub fn read_cold(dir: &Path) -> Result<Dataset> {
    let cam = dir.join("std_cam");
    let entries = std::fs::read_dir(&cam).map_err(|e| {
        bad_input!(
            "{}: not a COLD sequence folder (cannot list std_cam/: {e}) and not a feature file",
            dir.display()
        )
    })?;
    let mut frames = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| bad_input!("{}: cannot list: {e}", cam.display()))?
            .path();
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        if !(name.ends_with(".jpeg") || name.ends_with(".jpg")) {
            continue;
        }
        let (t, x, y, _) = parse_cold_name(&name).ok_or_else(|| {
            bad_input!(
                "{}: not a COLD image name t<time>_x<m>_y<m>_a<rad>.jpeg",
                path.display()
            )
        })?;
        crate::frames::check_position(&[x, y], || path.display().to_string())?;
        frames.push((t, name, path, x, y));
    }
    if frames.is_empty() {
        return Err(bad_input!("{}: no .jpeg images", cam.display()));
    }
    frames.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));

    let mut labels = BTreeMap::new();
    let places = dir.join("localization/places.lst");
    if places.exists() && !places.is_file() {
        return Err(bad_input!(
            "{}: is not a file; expected lines `<file name> <room code>`",
            places.display()
        ));
    }
    if places.is_file() {
        let rooms = read_places_lst(&places)?;
        let mut room_col = Vec::with_capacity(frames.len());
        let mut place_col = Vec::with_capacity(frames.len());
        for (_, name, ..) in &frames {
            let room = rooms
                .get(name)
                .ok_or_else(|| bad_input!("{}: no label for {name}", places.display()))?;
            let code = room_code(room);
            room_col.push(code.to_string());
            let place = COLD_PLACES
                .iter()
                .find(|(c, _)| *c == code)
                .map_or(code, |(_, p)| *p);
            place_col.push(place.to_string());
        }
        labels.insert("room".to_string(), room_col);
        labels.insert("place".to_string(), place_col);
    }
    Ok(Dataset {
        source: dir.to_path_buf(),
        position_dims: 2,
        positions: frames.iter().flat_map(|f| [f.3, f.4]).collect(),
        images: frames.into_iter().map(|f| f.2).collect(),
        labels,
    })
}

/// A COLD room code without its part suffix: `CR-A` → `CR`, `1PO-B` → `1PO`.
fn room_code(room: &str) -> &str {
    room.split('-').next().unwrap_or(room)
}

/// Reads `places.lst`: lines `<file name> <room code>`.
pub fn read_places_lst(path: &Path) -> Result<BTreeMap<String, String>> {
    crate::input::check_regular_file(path, "places.lst")?;
    let text = std::fs::read_to_string(path)
        .map_err(|e| bad_input!("{}: cannot read: {e}", path.display()))?;
    parse_places_lst(path, &text)
}

/// Parses the text of a `places.lst`; `path` is used in messages.
pub fn parse_places_lst(path: &Path, text: &str) -> Result<BTreeMap<String, String>> {
    let mut rooms = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let mut fields = line.split_whitespace();
        match (fields.next(), fields.next(), fields.next()) {
            (Some(name), Some(room), None) => {
                if let Some(earlier) = rooms.insert(name.to_string(), room.to_string()) {
                    if earlier != room {
                        return Err(bad_input!(
                            "{}:{}: {} is labelled {} here and {earlier} on an earlier line",
                            path.display(),
                            i + 1,
                            crate::error::quote(name),
                            crate::error::quote(room)
                        ));
                    }
                }
            }
            _ => {
                return Err(bad_input!(
                    "{}:{}: expected `<file name> <room code>`",
                    path.display(),
                    i + 1
                ))
            }
        }
    }
    Ok(rooms)
}

/// Reads a CSV manifest `image,x,y[,z][,labels]`.
pub fn read_manifest(path: &Path) -> Result<Dataset> {
    read_manifest_with(path, &ReadOptions::default())
}

/// Reads a CSV manifest: `image`, the position `x`, `y`[, `z`] (or `t` and `opts.trajectory`), optionally
/// `t`, `yaw` or the orientation `qx`, `qy`, `qz`, `qw`, `frame`, and labels. `t` and `yaw` (from the
/// quaternion or the trajectory if not given) become label-like columns, so that they reach feature files.
pub fn read_manifest_with(path: &Path, opts: &ReadOptions) -> Result<Dataset> {
    let base = path.parent().unwrap_or(Path::new("."));
    crate::input::check_regular_file(path, "manifest")?;
    let file = std::fs::File::open(path)
        .map_err(|e| bad_input!("{}: cannot open: {e}", path.display()))?;
    let mut reader =
        csv::ReaderBuilder::new()
            .flexible(true)
            .from_reader(crate::input::LineLimit::new(
                file,
                crate::input::MAX_LINE_BYTES,
            ));
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| bad_input!("{}:1: cannot read the header: {e}", path.display()))?
        .iter()
        .map(|h| h.trim().to_string())
        .collect();
    if let Some(c) = unknown_manifest_columns(&header).first() {
        return Err(bad_input!(
            "{}:1: unknown column `{c}` in an image manifest (a CSV with an `image` column); its columns are \
             image, x, y, z, t, yaw, qx, qy, qz, qw, frame and the labels room, place, label",
            path.display()
        ));
    }
    let col = |name: &str| header.iter().position(|h| h == name);
    let image =
        col("image").ok_or_else(|| bad_input!("{}:1: no `image` column", path.display()))?;
    let stamp = col("t");
    let quaternion = match (col("qx"), col("qy"), col("qz"), col("qw")) {
        (Some(x), Some(y), Some(z), Some(w)) => Some([x, y, z, w]),
        (None, None, None, None) => None,
        _ => {
            return Err(bad_input!(
                "{}:1: an orientation needs all of `qx`, `qy`, `qz`, `qw`",
                path.display()
            ))
        }
    };
    let trajectory = match (col("x"), col("y"), stamp, &opts.trajectory) {
        (Some(_), Some(_), ..) => None,
        (_, _, Some(_), Some(file)) => Some(
            crate::robot::read_trajectory(file).map_err(crate::error::bad)?,
        ),
        _ => {
            return Err(bad_input!(
                "{}:1: no `x` and `y` columns (position); a manifest with a `t` column can take them from \
                 --trajectory FILE",
                path.display()
            ))
        }
    };
    let pos: Vec<usize> = match trajectory {
        Some(_) => Vec::new(),
        None => [col("x"), col("y"), col("z")]
            .into_iter()
            .flatten()
            .collect(),
    };
    let label_cols: Vec<(String, usize)> = LABEL_COLUMNS
        .iter()
        .filter_map(|&n| col(n).map(|i| (n.to_string(), i)))
        .collect();
    let position_dims = match &trajectory {
        Some(_) => opts.dims.unwrap_or(2),
        None => pos.len(),
    };
    let mut labels: BTreeMap<String, Vec<String>> = label_cols
        .iter()
        .map(|(n, _)| (n.clone(), Vec::new()))
        .collect();
    let yaw_col = col("yaw");
    let has_yaw = yaw_col.is_some() || quaternion.is_some() || trajectory.is_some();
    if stamp.is_some() {
        labels.insert("t".into(), Vec::new());
    }
    if has_yaw {
        labels.insert("yaw".into(), Vec::new());
    }
    let mut data = Dataset {
        source: path.to_path_buf(),
        images: Vec::new(),
        position_dims,
        positions: Vec::new(),
        labels,
    };
    let mut skipped = crate::robot::Skipped::default();
    for record in reader.records() {
        let record = record.map_err(|e| bad_input!("{}: {e}", path.display()))?;
        let line = record.position().map_or(0, |p| p.line());
        let at = format!("{}:{line}", path.display());
        if record.len() != header.len() {
            return Err(bad_input!(
                "{at}: {} fields, but the header has {} columns",
                record.len(),
                header.len()
            ));
        }
        let number = |i: usize| -> Result<f64> {
            record[i]
                .trim()
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| {
                    bad_input!(
                        "{at}: column `{}`: `{}` is not a finite number",
                        header[i],
                        &record[i]
                    )
                })
        };
        let file = record[image].trim();
        if file.is_empty() {
            return Err(bad_input!("{at}: empty `image`"));
        }
        let t = stamp.map(number).transpose()?;
        let mut yaw = yaw_col.map(number).transpose()?;
        if let (None, Some(q)) = (yaw, quaternion) {
            let rotation = [number(q[0])?, number(q[1])?, number(q[2])?, number(q[3])?];
            yaw = Some(
                crate::robot::Pose {
                    translation: [0.0; 3],
                    rotation,
                }
                .yaw(),
            );
        }
        match &trajectory {
            Some(traj) => {
                let t = t.expect("a trajectory needs `t`");
                match traj.interpolate(t, opts.max_pose_gap) {
                    Ok((p, y)) => {
                        crate::frames::check_position(&p[..position_dims], || {
                            format!("{at}: at t = {t} the trajectory")
                        })?;
                        data.positions.extend_from_slice(&p[..position_dims]);
                        yaw = yaw.or(Some(y));
                    }
                    Err(reason) => {
                        skipped.count(reason);
                        continue;
                    }
                }
            }
            None => {
                for &i in &pos {
                    data.positions.push(number(i)?);
                }
                let start = data.positions.len() - pos.len();
                crate::frames::check_position(&data.positions[start..], || at.clone())?;
            }
        }
        data.images.push(base.join(file));
        if let Some(t) = t {
            data.labels
                .get_mut("t")
                .expect("registered")
                .push(t.to_string());
        }
        if let Some(yaw) = yaw {
            data.labels
                .get_mut("yaw")
                .expect("registered")
                .push(yaw.to_string());
        }
        for (name, i) in &label_cols {
            data.labels
                .get_mut(name)
                .expect("registered")
                .push(record[*i].trim().to_string());
        }
    }
    if skipped.total() > 0 {
        crate::status!("{}: {}", path.display(), skipped.summary(opts.max_pose_gap));
    }
    if data.images.is_empty() {
        return Err(bad_input!("{}: no rows after the header", path.display()));
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cold_image_names() {
        let (t, x, y, a) =
            parse_cold_name("t1152886489.631946_x0.200554_y-0.000158_a0.000639.jpeg").unwrap();
        assert_eq!(
            (t, x, y, a),
            (1152886489.631946, 0.200554, -0.000158, 0.000639)
        );
        for bad in [
            "t1_x2_y3.jpeg",
            "t1_x2_y3_a4.png",
            "tq_x2_y3_a4.jpeg",
            "t1_x2_y3_a4_b5.jpeg",
            "t1_xnan_y3_a4.jpeg",
        ] {
            assert_eq!(parse_cold_name(bad), None, "{bad}");
        }
    }

    /// The header decides: an `image` column with only manifest columns, or with a column only a manifest
    /// has, is a manifest; with other columns alone it is a feature table that names its images.
    #[test]
    fn csv_kinds_follow_the_manifest_rule() {
        let dir = tempfile::tempdir().unwrap();
        let kind = |header: &str| {
            let path = dir.path().join("t.csv");
            std::fs::write(&path, format!("{header}\n")).unwrap();
            detect(&path, false).unwrap()
        };
        assert_eq!(kind("image,x,y"), InputKind::Manifest);
        assert_eq!(kind("image,x,y,yaw"), InputKind::Manifest);
        assert_eq!(kind("image,t,room"), InputKind::Manifest);
        assert_eq!(kind("image,x,y,yaw,heading"), InputKind::Manifest);
        assert_eq!(
            kind("frame,image,x,y,room,place,desk,monitor"),
            InputKind::FeatureTable
        );
        assert_eq!(kind("x,y,yaw"), InputKind::FeatureTable);
        assert_eq!(
            detect(Path::new("a.BAG"), false).unwrap(),
            InputKind::Ros1Bag
        );
        assert_eq!(
            detect(Path::new("a.db3"), false).unwrap(),
            InputKind::Ros2Bag
        );
    }

    #[test]
    fn manifests_refuse_unknown_columns_and_half_quaternions() {
        let dir = tempfile::tempdir().unwrap();
        let read = |text: &str| {
            let path = dir.path().join("m.csv");
            std::fs::write(&path, text).unwrap();
            read_manifest(&path).map_err(|e| format!("{e:#}"))
        };
        let err = read("image,x,y,yaw,heading\na.png,0,0,0,1\n").unwrap_err();
        assert!(err.contains("m.csv:1: unknown column `heading`"), "{err}");
        let err = read("image,x,y,qz,qw\na.png,0,0,0,1\n").unwrap_err();
        assert!(err.contains("needs all of `qx`"), "{err}");
        let err = read("image,t\na.png,1\n").unwrap_err();
        assert!(err.contains("--trajectory"), "{err}");
        // A quarter turn about z: yaw = atan2(2 w z, 1 - 2 z^2) = atan2(1, 0) = pi / 2.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let data = read(&format!("image,x,y,qx,qy,qz,qw\na.png,1,2,0,0,{h},{h}\n")).unwrap();
        let yaw: f64 = data.labels["yaw"][0].parse().unwrap();
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12, "{yaw}");
        assert_eq!(data.positions, [1.0, 2.0]);
    }

    #[test]
    fn room_codes_lose_their_part_suffix() {
        assert_eq!(room_code("CR-A"), "CR");
        assert_eq!(room_code("2PO1-B"), "2PO1");
        assert_eq!(room_code("KT"), "KT");
    }
}
