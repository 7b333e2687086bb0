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
use crate::frames::LABEL_COLUMNS;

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

/// Whether `path` looks like an image dataset rather than a feature file.
pub fn is_dataset(path: &Path) -> bool {
    path.is_dir()
        || has_extension(path, "csv")
            && path.is_file()
            && manifest_header(path).is_some_and(|h| h.contains(&"image".into()))
}

fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// The header of a CSV manifest, if it is one: it has an `image` column and no feature columns.
fn manifest_header(path: &Path) -> Option<Vec<String>> {
    let file = std::fs::File::open(path).ok()?;
    let limited = crate::input::LineLimit::new(file, crate::input::MAX_LINE_BYTES);
    let mut reader = csv::ReaderBuilder::new().from_reader(limited);
    let header: Vec<String> = reader
        .headers()
        .ok()?
        .iter()
        .map(|h| h.trim().to_string())
        .collect();
    let known = |h: &String| {
        ["image", "x", "y", "z", "frame", "t"].contains(&h.as_str())
            || LABEL_COLUMNS.contains(&h.as_str())
    };
    header.iter().all(known).then_some(header)
}

/// Reads a dataset: a COLD sequence folder or a CSV manifest.
pub fn read(path: &Path) -> Result<Dataset> {
    if path.is_dir() {
        read_cold(path)
    } else {
        read_manifest(path)
    }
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
        frames.push((t, name, path, x, y));
    }
    if frames.is_empty() {
        return Err(bad_input!("{}: no .jpeg images", cam.display()));
    }
    frames.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));

    let mut labels = BTreeMap::new();
    let places = dir.join("localization/places.lst");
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
                rooms.insert(name.to_string(), room.to_string());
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
    let base = path.parent().unwrap_or(Path::new("."));
    let mut reader = csv::ReaderBuilder::new()
        .flexible(true)
        .from_path(path)
        .map_err(|e| bad_input!("{}: cannot open: {e}", path.display()))?;
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| bad_input!("{}:1: cannot read the header: {e}", path.display()))?
        .iter()
        .map(|h| h.trim().to_string())
        .collect();
    let col = |name: &str| header.iter().position(|h| h == name);
    let image =
        col("image").ok_or_else(|| bad_input!("{}:1: no `image` column", path.display()))?;
    let (x, y) = match (col("x"), col("y")) {
        (Some(x), Some(y)) => (x, y),
        _ => {
            return Err(bad_input!(
                "{}:1: no `x` and `y` columns (position)",
                path.display()
            ))
        }
    };
    let pos: Vec<usize> = [Some(x), Some(y), col("z")].into_iter().flatten().collect();
    let label_cols: Vec<(String, usize)> = LABEL_COLUMNS
        .iter()
        .filter_map(|&n| col(n).map(|i| (n.to_string(), i)))
        .collect();
    let mut data = Dataset {
        source: path.to_path_buf(),
        images: Vec::new(),
        position_dims: pos.len(),
        positions: Vec::new(),
        labels: label_cols
            .iter()
            .map(|(n, _)| (n.clone(), Vec::new()))
            .collect(),
    };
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
        let file = record[image].trim();
        if file.is_empty() {
            return Err(bad_input!("{at}: empty `image`"));
        }
        data.images.push(base.join(file));
        for &i in &pos {
            let v: f64 = record[i]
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
                })?;
            data.positions.push(v);
        }
        for (name, i) in &label_cols {
            data.labels
                .get_mut(name)
                .expect("registered")
                .push(record[*i].trim().to_string());
        }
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

    #[test]
    fn room_codes_lose_their_part_suffix() {
        assert_eq!(room_code("CR-A"), "CR");
        assert_eq!(room_code("2PO1-B"), "2PO1");
        assert_eq!(room_code("KT"), "KT");
    }
}
