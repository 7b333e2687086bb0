//! Labels of robot data by recording time (`--labels FILE`): a CSV of time intervals, each naming the place (and
//! room) the robot was in, so that the frames of a bag or a posed dataset carry the label columns a COLD table
//! has, and `train-places`, `classify` and the experiments read them as they read COLD's.
//!
//! ```text
//! start,end,place,room          seconds into the recording, as --start and --end count them
//! 0,12.5,corridor,CR-A          (after a bag's earliest log time, a dataset's first image)
//! 12.5,31,office,1PO-B
//!
//! start_ns,end_ns,place         or the images' own stamps (header.stamp), in integer nanoseconds
//! 1700000000000000000,1700000012500000000,corridor
//! ```
//!
//! An interval is half-open, `start <= t < end`, so one interval may end where the next starts; a frame whose
//! time falls in no interval is *unlabelled*: its label is the empty string, which `train-places` and the
//! experiments leave out of what they learn and score. The label columns are any of `place`, `room`, `label`
//! (at least one); every cell holds a label. Intervals that overlap, an interval whose start is not before its
//! end, a cell that is no number or an unknown column is bad input naming the file and line.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;

use crate::bad_input;
use crate::error::quote;
use crate::frames::LABEL_COLUMNS;

/// The clock a labels file's times are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clock {
    /// `start,end`: seconds into the recording (the image's stamp less the recording's start).
    Recording,
    /// `start_ns,end_ns`: the image's stamp itself, written in integer nanoseconds.
    Stamp,
}

/// One interval of a labels file.
#[derive(Debug, Clone, PartialEq)]
struct Interval {
    /// Seconds, on the file's clock.
    start: f64,
    end: f64,
    /// The file's line, for messages.
    line: u64,
    /// One label per column of [`Labels::columns`].
    labels: Vec<String>,
}

/// The intervals of a labels file, sorted by start and disjoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    path: PathBuf,
    clock: Clock,
    columns: Vec<String>,
    intervals: Vec<Interval>,
}

impl Labels {
    /// Reads the labels file at `path`; see the module docs.
    pub fn read(path: &Path) -> Result<Labels> {
        crate::input::check_regular_file(path, "labels file")?;
        let file = std::fs::File::open(path)
            .map_err(|e| bad_input!("{}: cannot open: {e}", path.display()))?;
        Labels::read_from(
            path,
            crate::input::LineLimit::new(file, crate::input::MAX_LINE_BYTES),
        )
    }

    /// Reads a labels file from `reader`; `path` names it in messages.
    pub fn read_from(path: &Path, reader: impl std::io::Read) -> Result<Labels> {
        let at = |line: u64| format!("{}:{line}", path.display());
        let mut csv = csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .from_reader(reader);
        let header = csv
            .headers()
            .map_err(|e| bad_input!("{}: cannot read the header: {e}", at(1)))?
            .clone();
        let names: Vec<&str> = header.iter().map(str::trim).collect();
        let find = |name: &str| names.iter().position(|&n| n == name);
        let (clock, start_col, end_col) = match (find("start"), find("end"), find("start_ns"), find("end_ns")) {
            (Some(s), Some(e), None, None) => (Clock::Recording, s, e),
            (None, None, Some(s), Some(e)) => (Clock::Stamp, s, e),
            _ => {
                return Err(bad_input!(
                    "{}: expected the header start,end,place[,room] (seconds into the recording) or start_ns,end_ns,place[,room] (stamps in nanoseconds), not {}",
                    at(1),
                    quote(&names.join(","))
                ))
            }
        };
        let mut columns: Vec<(String, usize)> = Vec::new();
        for (i, &name) in names.iter().enumerate() {
            if i == start_col || i == end_col {
                continue;
            }
            if !LABEL_COLUMNS.contains(&name) {
                return Err(bad_input!(
                    "{}: unknown column `{}` (label columns are place, room, label)",
                    at(1),
                    quote(name)
                ));
            }
            if columns.iter().any(|(n, _)| n == name) {
                return Err(bad_input!("{}: duplicate column `{name}`", at(1)));
            }
            columns.push((name.to_string(), i));
        }
        if columns.is_empty() {
            return Err(bad_input!(
                "{}: no label column (place, room or label)",
                at(1)
            ));
        }
        let mut intervals = Vec::new();
        let mut record = csv::StringRecord::new();
        while let Some(line) = crate::input::next_record(&mut csv, &mut record, header.len(), at)? {
            let time = |i: usize| parse_time(record[i].trim(), names[i], clock, || at(line));
            let (start, end) = (time(start_col)?, time(end_col)?);
            if start >= end {
                return Err(bad_input!(
                    "{}: the interval starts at {} and ends at {}: its start must be before its end",
                    at(line),
                    record[start_col].trim(),
                    record[end_col].trim()
                ));
            }
            let mut labels = Vec::with_capacity(columns.len());
            for (name, i) in &columns {
                let value = record[*i].trim();
                if value.is_empty() {
                    return Err(bad_input!("{}: empty `{name}` label", at(line)));
                }
                labels.push(value.to_string());
            }
            intervals.push(Interval {
                start,
                end,
                line,
                labels,
            });
        }
        if intervals.is_empty() {
            return Err(bad_input!("{}: no intervals after the header", at(1)));
        }
        intervals.sort_by(|a, b| a.start.total_cmp(&b.start).then(a.line.cmp(&b.line)));
        for pair in intervals.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            if b.start < a.end {
                let (first, second) = if a.line < b.line { (a, b) } else { (b, a) };
                return Err(bad_input!(
                    "{}: the interval [{}, {}) overlaps the one of line {}, [{}, {})",
                    at(second.line),
                    second.start,
                    second.end,
                    first.line,
                    first.start,
                    first.end
                ));
            }
        }
        Ok(Labels {
            path: path.to_path_buf(),
            clock,
            columns: columns.into_iter().map(|(n, _)| n).collect(),
            intervals,
        })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The label columns, in the file's order.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// The clock of the file's times.
    pub fn clock(&self) -> Clock {
        self.clock
    }

    /// The labels (one per [`Labels::columns`]) of an image stamped `stamp` seconds, in a recording that starts at
    /// `recording_start` seconds; `None` when its time is in no interval.
    pub fn at(&self, stamp: f64, recording_start: f64) -> Option<&[String]> {
        let t = match self.clock {
            Clock::Recording => stamp - recording_start,
            Clock::Stamp => stamp,
        };
        // The last interval starting at or before t, if t is before its end.
        let k = self.intervals.partition_point(|i| i.start <= t);
        let i = self.intervals.get(k.checked_sub(1)?)?;
        (t < i.end).then_some(i.labels.as_slice())
    }

    /// Label columns for `stamps` (of a recording starting at `recording_start`), the empty string for an
    /// unlabelled frame.
    pub fn columns_for(
        &self,
        stamps: impl Iterator<Item = f64>,
        recording_start: f64,
    ) -> BTreeMap<String, Vec<String>> {
        let mut out: Vec<Vec<String>> = vec![Vec::new(); self.columns.len()];
        for stamp in stamps {
            match self.at(stamp, recording_start) {
                Some(labels) => {
                    for (col, label) in out.iter_mut().zip(labels) {
                        col.push(label.clone());
                    }
                }
                None => out.iter_mut().for_each(|col| col.push(String::new())),
            }
        }
        self.columns.iter().cloned().zip(out).collect()
    }
}

/// A time cell in seconds on `clock`: a finite number of seconds, or a non-negative integer of nanoseconds
/// turned into seconds as the readers turn a stamp's nanoseconds into seconds.
fn parse_time(cell: &str, column: &str, clock: Clock, at: impl Fn() -> String) -> Result<f64> {
    match clock {
        Clock::Recording => match cell.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(bad_input!(
                "{}: `{column}` is not a number of seconds: {}",
                at(),
                quote(cell)
            )),
        },
        Clock::Stamp => match cell.parse::<u64>() {
            Ok(ns) => Ok(crate::robot::trajectory::ns_to_seconds(ns)),
            Err(_) => Err(bad_input!(
                "{}: `{column}` is not a stamp in integer nanoseconds: {}",
                at(),
                quote(cell)
            )),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<Labels> {
        Labels::read_from(Path::new("l.csv"), text.as_bytes())
    }

    fn message(text: &str) -> String {
        let err = read(text).unwrap_err();
        assert!(crate::is_bad_input(&err), "{err:#}");
        format!("{err:#}")
    }

    #[test]
    fn intervals_are_half_open_and_times_between_them_unlabelled() {
        let l = read("start,end,place,room\n10,20,office,O1\n0,10,corridor,C\n25,30,kitchen,K\n")
            .unwrap();
        assert_eq!(l.columns(), ["place", "room"]);
        let at = |t: f64| l.at(100.0 + t, 100.0).map(|s| s[0].as_str());
        assert_eq!(at(-0.5), None);
        assert_eq!(at(0.0), Some("corridor"));
        assert_eq!(at(9.999), Some("corridor"));
        assert_eq!(at(10.0), Some("office"));
        assert_eq!(at(20.0), None);
        assert_eq!(at(27.0), Some("kitchen"));
        assert_eq!(at(30.0), None);
        let cols = l.columns_for([100.0, 112.0, 121.0].into_iter(), 100.0);
        assert_eq!(cols["place"], ["corridor", "office", ""]);
        assert_eq!(cols["room"], ["C", "O1", ""]);
    }

    #[test]
    fn nanosecond_stamps_are_compared_with_the_stamps_themselves() {
        let l = read("start_ns,end_ns,label\n1700000000000000000,1700000000500000000,a\n").unwrap();
        assert_eq!(l.clock(), Clock::Stamp);
        // 1700000000.25 s, whatever the recording's start.
        assert_eq!(
            l.at(1_700_000_000.25, 5.0).map(|s| s[0].as_str()),
            Some("a")
        );
        assert_eq!(l.at(1_700_000_000.5, 5.0), None);
    }

    #[test]
    fn each_bad_line_is_one_message_naming_the_file_and_line() {
        let cases = [
            (
                "start,end,place\n5,3,a\n",
                "l.csv:2: the interval starts at 5 and ends at 3",
            ),
            (
                "start,end,place\n4,4,a\n",
                "l.csv:2: the interval starts at 4 and ends at 4",
            ),
            (
                "start,end,place\n0,10,a\n20,30,b\n5,12,c\n",
                "l.csv:4: the interval [5, 12) overlaps the one of line 2, [0, 10)",
            ),
            (
                "start,end,place\n5,12,c\n0,10,a\n",
                "l.csv:3: the interval [0, 10) overlaps the one of line 2, [5, 12)",
            ),
            (
                "start,end,place\nx,10,a\n",
                "l.csv:2: `start` is not a number of seconds: x",
            ),
            (
                "start,end,place\n0,inf,a\n",
                "l.csv:2: `end` is not a number of seconds",
            ),
            (
                "start_ns,end_ns,place\n1.5,2,a\n",
                "l.csv:2: `start_ns` is not a stamp in integer nanoseconds",
            ),
            (
                "start,end,place\n0,1\n",
                "l.csv:2: 2 fields, but the header has 3 columns",
            ),
            ("start,end,place\n0,1, \n", "l.csv:2: empty `place` label"),
            (
                "start,end,colour\n0,1,red\n",
                "l.csv:1: unknown column `colour`",
            ),
            ("start,end\n0,1\n", "l.csv:1: no label column"),
            (
                "t,place\n0,a\n",
                "l.csv:1: expected the header start,end,place[,room]",
            ),
            (
                "start,end_ns,place\n0,1,a\n",
                "l.csv:1: expected the header",
            ),
            ("start,end,place\n", "l.csv:1: no intervals"),
        ];
        for (text, want) in cases {
            let got = message(text);
            assert!(got.starts_with(want), "{text:?}: {got}");
            assert_eq!(got.lines().count(), 1, "{got}");
        }
    }
}
