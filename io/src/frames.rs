//! Frames: what every input of the command line becomes — per-image positions, feature vectors, labels and
//! names, in capture order.
//!
//! Readers: feature tables (CSV, this module) and extracted feature files (safetensors, [`crate::features`]).
//! A feature table has a header; `x`, `y` (and `z`) are the position, `frame`, `image`, `t` are metadata,
//! `room`, `place`, `label` are labels, and every other column is a numeric feature, in order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::bad_input;
use crate::error::quote;
use crate::provenance::Provenance;

/// Columns that hold metadata rather than features.
const META_COLUMNS: [&str; 3] = ["frame", "image", "t"];
/// Columns that hold labels rather than features.
pub const LABEL_COLUMNS: [&str; 3] = ["room", "place", "label"];

/// A sequence of frames read from one input.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    /// Where the frames came from (for messages).
    pub source: PathBuf,
    /// Position dimensions (2 or 3).
    pub position_dims: usize,
    /// Row-major `len × position_dims` capture positions in metres.
    pub positions: Vec<f64>,
    /// Feature dimensions.
    pub feature_dims: usize,
    /// Row-major `len × feature_dims` feature vectors.
    pub features: Vec<f32>,
    /// Names of the feature columns (empty for unnamed features such as GoogLeNet's).
    pub feature_names: Vec<String>,
    /// Label columns by name (`room`, `place`, `label`), one entry per frame.
    pub labels: BTreeMap<String, Vec<String>>,
    /// Image file name per frame, where known (may be empty strings).
    pub images: Vec<String>,
    /// What made the features, where known.
    pub provenance: Option<Provenance>,
}

impl Frames {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Position of frame `k`.
    pub fn position(&self, k: usize) -> &[f64] {
        &self.positions[k * self.position_dims..(k + 1) * self.position_dims]
    }

    /// How many frames share the commonest feature vector (bit for bit), e.g. all-zero object scores.
    pub fn identical_features(&self) -> usize {
        use std::hash::{Hash, Hasher};
        let mut counts = std::collections::HashMap::new();
        for k in 0..self.len() {
            let mut h = std::collections::hash_map::DefaultHasher::new();
            for v in self.feature(k) {
                v.to_bits().hash(&mut h);
            }
            *counts.entry(h.finish()).or_insert(0usize) += 1;
        }
        counts.into_values().max().unwrap_or(0)
    }

    /// A warning line on stderr when most frames have identical features: localizing or classifying among
    /// identical vectors is chance, and the user should know why results look so.
    pub fn warn_if_degenerate(&self) {
        let same = self.identical_features();
        if self.len() >= 10 && 2 * same > self.len() {
            crate::status!(
                "warning: {same} of {} frames of {} ({:.0} %) have identical features; among them localization and classification are chance",
                self.len(),
                self.source.display(),
                100.0 * same as f64 / self.len() as f64
            );
        }
    }

    /// The frames `rows`, as frames of the same source.
    pub fn rows(&self, rows: std::ops::Range<usize>) -> Frames {
        let (d, m) = (self.position_dims, self.feature_dims);
        Frames {
            source: self.source.clone(),
            position_dims: d,
            positions: self.positions[rows.start * d..rows.end * d].to_vec(),
            feature_dims: m,
            features: self.features[rows.start * m..rows.end * m].to_vec(),
            feature_names: self.feature_names.clone(),
            labels: self
                .labels
                .iter()
                .map(|(name, col)| (name.clone(), col[rows.clone()].to_vec()))
                .collect(),
            images: self.images[rows].to_vec(),
            provenance: self.provenance.clone(),
        }
    }

    /// The frames whose `label` is not empty, as frames of the same source, and how many were left out: what
    /// learns and scores labels when some frames are unlabelled (robot data outside every interval of its
    /// labels file). Frames without the column are returned whole.
    pub fn labelled(&self, label: &str) -> (Frames, usize) {
        let Some(column) = self.labels.get(label) else {
            return (self.clone(), 0);
        };
        let keep: Vec<usize> = (0..self.len()).filter(|&k| !column[k].is_empty()).collect();
        if keep.len() == self.len() {
            return (self.clone(), 0);
        }
        let (d, m) = (self.position_dims, self.feature_dims);
        let frames = Frames {
            source: self.source.clone(),
            position_dims: d,
            positions: keep
                .iter()
                .flat_map(|&k| self.position(k).iter().copied())
                .collect(),
            feature_dims: m,
            features: keep
                .iter()
                .flat_map(|&k| self.feature(k).iter().copied())
                .collect(),
            feature_names: self.feature_names.clone(),
            labels: self
                .labels
                .iter()
                .map(|(name, col)| (name.clone(), keep.iter().map(|&k| col[k].clone()).collect()))
                .collect(),
            images: keep.iter().map(|&k| self.images[k].clone()).collect(),
            provenance: self.provenance.clone(),
        };
        (frames, self.len() - keep.len())
    }

    /// Appends `more`, frames of the same kind (dimensions and label columns).
    pub fn append(&mut self, more: Frames) {
        debug_assert_eq!(self.position_dims, more.position_dims);
        debug_assert_eq!(self.feature_dims, more.feature_dims);
        self.positions.extend(more.positions);
        self.features.extend(more.features);
        for (name, col) in more.labels {
            self.labels.entry(name).or_default().extend(col);
        }
        self.images.extend(more.images);
    }

    /// Feature vector of frame `k`.
    pub fn feature(&self, k: usize) -> &[f32] {
        &self.features[k * self.feature_dims..(k + 1) * self.feature_dims]
    }

    /// The labels of column `name`, or a clear error naming the file and the columns it has.
    pub fn label_column(&self, name: &str) -> Result<&[String]> {
        self.labels.get(name).map(Vec::as_slice).ok_or_else(|| {
            let have: Vec<&str> = self.labels.keys().map(String::as_str).collect();
            let have = if have.is_empty() {
                "none".to_string()
            } else {
                have.join(", ")
            };
            bad_input!(
                "{}: no `{name}` labels (label columns present: {have})",
                self.source.display()
            )
        })
    }

    /// The sequence name: the file stem (`freiburg_seq1_cloudy1`), or the folder name of a dataset.
    pub fn name(&self) -> String {
        sequence_name(&self.source)
    }
}

/// The sequence name of an input path: its file stem, or its folder name; a COLD folder kept under its lab
/// (`freiburg/seq1_cloudy1`) is named in full, `freiburg_seq1_cloudy1`, as COLD's tables are.
pub fn sequence_name(path: &Path) -> String {
    let p = if path.is_dir() {
        path.file_name()
    } else {
        path.file_stem()
    };
    let name = p
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    let lab = path
        .parent()
        .and_then(Path::file_name)
        .map(|l| l.to_string_lossy());
    match lab {
        Some(lab) if crate::cold::SequenceName::parse(&name).is_none() => {
            let full = format!("{lab}_{name}");
            if crate::cold::SequenceName::parse(&full).is_some() {
                full
            } else {
                name
            }
        }
        _ => name,
    }
}

/// Reads a feature table (CSV with a header).
pub fn read_table(path: &Path) -> Result<Frames> {
    crate::input::check_regular_file(path, "feature table")?;
    let file = std::fs::File::open(path)
        .map_err(|e| bad_input!("{}: cannot open: {e}", path.display()))?;
    let len = file.metadata().map_or(0, |m| m.len());
    let file = crate::input::LineLimit::new(file, crate::input::MAX_LINE_BYTES);
    read_table_from(path, crate::progress::reading(file, len, "reading"))
}

/// Reads a feature table from any reader; `path` is used in messages.
pub fn read_table_from(path: &Path, reader: impl std::io::Read) -> Result<Frames> {
    let at = |line: u64| format!("{}:{line}", path.display());
    let mut csv = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(reader);
    let header = csv
        .headers()
        .map_err(|e| bad_input!("{}: cannot read the header: {e}", at(1)))?
        .clone();
    if header.is_empty() || (header.len() == 1 && header[0].trim().is_empty()) {
        return Err(bad_input!(
            "{}: empty file, expected a CSV header",
            path.display()
        ));
    }

    // Keys borrow from the header: a header is the one part of a table whose parsed size is not proportional
    // to its text (a column of a two-letter name costs three bytes).
    let mut column: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, name) in header.iter().enumerate() {
        let name = name.trim();
        if name.is_empty() {
            return Err(bad_input!("{}: column {} has an empty name", at(1), i + 1));
        }
        if column.insert(name, i).is_some() {
            return Err(bad_input!("{}: duplicate column `{}`", at(1), quote(name)));
        }
    }
    let x = *column
        .get("x")
        .ok_or_else(|| bad_input!("{}: no `x` column (position)", at(1)))?;
    let y = *column
        .get("y")
        .ok_or_else(|| bad_input!("{}: no `y` column (position)", at(1)))?;
    let pos_cols: Vec<usize> = [Some(x), Some(y), column.get("z").copied()]
        .into_iter()
        .flatten()
        .collect();
    let label_cols: Vec<(String, usize)> = LABEL_COLUMNS
        .iter()
        .filter_map(|&n| column.get(n).map(|&i| (n.to_string(), i)))
        .collect();
    let image_col = column.get("image").copied();
    let is_feature = |name: &str| {
        !matches!(name, "x" | "y" | "z")
            && !META_COLUMNS.contains(&name)
            && !LABEL_COLUMNS.contains(&name)
    };
    let feature_cols: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, n)| is_feature(n.trim()))
        .map(|(i, _)| i)
        .collect();
    let feature_names: Vec<String> = feature_cols
        .iter()
        .map(|&i| header[i].trim().to_string())
        .collect();

    let mut frames = Frames {
        source: path.to_path_buf(),
        position_dims: pos_cols.len(),
        positions: Vec::new(),
        feature_dims: feature_cols.len(),
        features: Vec::new(),
        labels: label_cols
            .iter()
            .map(|(n, _)| (n.clone(), Vec::new()))
            .collect(),
        images: Vec::new(),
        provenance: Some(Provenance::of_table(&feature_names)),
        feature_names,
    };
    let mut record = csv::StringRecord::new();
    while let Some(line) = crate::input::next_record(&mut csv, &mut record, header.len(), at)? {
        for &i in &pos_cols {
            frames
                .positions
                .push(parse_coordinate(&record[i], &header[i], || at(line))?);
        }
        for &i in &feature_cols {
            frames
                .features
                .push(parse_cell::<f32>(&record[i], &header[i], || at(line))?);
        }
        for (name, i) in &label_cols {
            let value = record[*i].trim();
            if value.is_empty() {
                return Err(bad_input!("{}: empty `{name}` label", at(line)));
            }
            frames
                .labels
                .get_mut(name)
                .expect("label column registered")
                .push(value.to_string());
        }
        frames.images.push(
            image_col
                .map(|i| record[i].trim().to_string())
                .unwrap_or_default(),
        );
    }
    if frames.is_empty() {
        return Err(bad_input!("{}: no rows after the header", path.display()));
    }
    Ok(frames)
}

/// Parses one position cell: a number the mapper supports (within ±1e9 m).
fn parse_coordinate(cell: &str, column: &str, at: impl Fn() -> String) -> Result<f64> {
    let value: f64 = parse_cell(cell, column, &at)?;
    if !topomap_mapper::is_supported_coordinate(value) {
        return Err(bad_input!(
            "{}: column `{}`: `{}` is {}",
            at(),
            quote(column),
            quote(cell.trim()),
            topomap_mapper::params::COORDINATE_RANGE
        ));
    }
    Ok(value)
}

/// A clear error (bad input, `{at}: position … is outside …`) unless every coordinate of `position` is one the
/// mapper supports (within ±1e9 m, see [`topomap_mapper::MAX_COORDINATE`]); `at` names the file and row.
pub fn check_position(position: &[f64], at: impl Fn() -> String) -> Result<()> {
    match position
        .iter()
        .find(|&&x| !topomap_mapper::is_supported_coordinate(x))
    {
        Some(x) => Err(bad_input!(
            "{}: position {x:e} is {}",
            at(),
            topomap_mapper::params::COORDINATE_RANGE
        )),
        None => Ok(()),
    }
}

/// Parses one numeric cell; NaN and infinities are refused.
fn parse_cell<T: std::str::FromStr + Into<f64> + Copy>(
    cell: &str,
    column: &str,
    at: impl Fn() -> String,
) -> Result<T> {
    let cell = cell.trim();
    let value: T = cell.parse().map_err(|_| {
        bad_input!(
            "{}: column `{}`: `{}` is not a number",
            at(),
            quote(column),
            quote(cell)
        )
    })?;
    if !value.into().is_finite() {
        return Err(bad_input!(
            "{}: column `{}`: `{}` is not a finite number",
            at(),
            quote(column),
            quote(cell)
        ));
    }
    Ok(value)
}

/// Feeds every frame to `map` in capture order (Eqs. (1)–(6) per frame), checking first that the dimensions
/// agree.
///
/// It lives here, beside [`Frames`], because it is the one bridge from what the readers return to the mapper:
/// `topomap map` and the experiments of `topomap-eval` both feed frames, and io is the lowest crate that knows
/// both types.
pub fn feed(map: &mut topomap_mapper::Map, frames: &Frames) -> Result<()> {
    check_dims(map, frames)?;
    for k in 0..frames.len() {
        map.step(frames.position(k), frames.feature(k))
            .map_err(crate::error::bad)?;
    }
    Ok(())
}

/// A clear error (bad input) when the frames' dimensions differ from the map's.
pub fn check_dims(map: &topomap_mapper::Map, frames: &Frames) -> Result<()> {
    if frames.feature_dims != map.feature_dims() {
        return Err(bad_input!(
            "{}: {}-d features, but the map holds {}-d features",
            frames.source.display(),
            frames.feature_dims,
            map.feature_dims()
        ));
    }
    if frames.position_dims != map.position_dims() {
        return Err(bad_input!(
            "{}: {}-d positions, but the map holds {}-d positions",
            frames.source.display(),
            frames.position_dims,
            map.position_dims()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> Result<Frames> {
        read_table_from(Path::new("t.csv"), text.as_bytes())
    }

    #[test]
    fn sequence_names_are_cold_names_in_full_where_the_path_spells_one() {
        let dir = tempfile::tempdir().unwrap();
        let seq = dir.path().join("freiburg/seq1_cloudy1");
        std::fs::create_dir_all(&seq).unwrap();
        assert_eq!(sequence_name(&seq), "freiburg_seq1_cloudy1");
        assert_eq!(
            sequence_name(Path::new("data/freiburg_seq2_night1.csv")),
            "freiburg_seq2_night1"
        );
        assert_eq!(sequence_name(Path::new("runs/walk.safetensors")), "walk");
        assert_eq!(
            sequence_name(dir.path()),
            dir.path().file_name().unwrap().to_string_lossy()
        );
    }

    #[test]
    fn reads_positions_features_and_labels() {
        let f = table("frame,x,y,room,a,b\n0,1.5,2,CR,0.1,0.2\n1,3,4,KT,0.3,0.4\n").unwrap();
        assert_eq!(f.position_dims, 2);
        assert_eq!(f.positions, vec![1.5, 2.0, 3.0, 4.0]);
        assert_eq!(f.feature_dims, 2);
        assert_eq!(f.features, vec![0.1, 0.2, 0.3, 0.4]);
        assert_eq!(f.feature_names, vec!["a", "b"]);
        assert_eq!(f.labels["room"], vec!["CR", "KT"]);
        assert_eq!(f.feature(1), &[0.3, 0.4]);
    }

    #[test]
    fn a_z_column_makes_three_dimensional_positions() {
        let f = table("x,y,z,a\n1,2,3,9\n").unwrap();
        assert_eq!(f.position_dims, 3);
        assert_eq!(f.position(0), &[1.0, 2.0, 3.0]);
    }

    #[test]
    fn bad_tables_name_the_line_and_the_problem() {
        let cases = [
            ("a,y\n1,2\n", "t.csv:1: no `x` column"),
            (
                "x,y,a\n1,2,3\n1,nan,3\n",
                "t.csv:3: column `y`: `nan` is not a finite number",
            ),
            (
                "x,y,a\n1,2,inf\n",
                "t.csv:2: column `a`: `inf` is not a finite number",
            ),
            (
                "x,y,a\n1,2,zz\n",
                "t.csv:2: column `a`: `zz` is not a number",
            ),
            (
                "x,y,a\n1,2,3\n1,2\n",
                "t.csv:3: 2 fields, but the header has 3 columns",
            ),
            ("x,y,a,a\n1,2,3,4\n", "t.csv:1: duplicate column `a`"),
            ("x,y,a\n", "t.csv: no rows after the header"),
            ("", "t.csv: empty file"),
            ("x,y,room\n1,2,\n", "t.csv:2: empty `room` label"),
        ];
        for (text, expected) in cases {
            let err = table(text).unwrap_err();
            assert!(crate::error::is_bad_input(&err), "{text:?}");
            let msg = format!("{err:#}");
            assert!(
                msg.starts_with(expected),
                "{text:?}: got {msg:?}, expected {expected:?}"
            );
        }
    }
}
