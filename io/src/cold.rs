//! COLD sequence names and the area of the paper each belongs to.
//!
//! A sequence file is named `<lab>_seq<N>_<condition><k>` (`freiburg_seq2_cloudy1.csv`). Paths 1 and 2 cover one
//! area of a lab, paths 3 and 4 another (path 1 is a sub-part of path 2, path 3 of path 4), so the area of path N
//! is `(N + 1) / 2`.

/// A parsed COLD sequence name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SequenceName {
    /// The laboratory (`freiburg`, `saarbrucken`, …).
    pub lab: String,
    /// The path number N of `seq<N>`.
    pub path: u32,
    /// The illumination condition and run (`cloudy1`).
    pub condition: String,
}

impl SequenceName {
    /// Parses `<lab>_seq<N>_<condition><k>`; `None` for other names.
    pub fn parse(stem: &str) -> Option<SequenceName> {
        let mut parts = stem.split('_');
        let (lab, seq, condition) = (parts.next()?, parts.next()?, parts.next()?);
        if parts.next().is_some() || lab.is_empty() || condition.is_empty() {
            return None;
        }
        let path: u32 = seq.strip_prefix("seq")?.parse().ok()?;
        (path > 0).then(|| SequenceName {
            lab: lab.to_string(),
            path,
            condition: condition.to_string(),
        })
    }

    /// The area this path belongs to, named by lab and its two paths: `freiburg-paths1-2`.
    pub fn area(&self) -> String {
        let first = 2 * self.path.div_ceil(2) - 1;
        format!("{}-paths{}-{}", self.lab, first, first + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cold_names_and_groups_paths_into_areas() {
        let s = SequenceName::parse("saarbrucken_seq3_cloudy2").unwrap();
        assert_eq!(
            (s.lab.as_str(), s.path, s.condition.as_str()),
            ("saarbrucken", 3, "cloudy2")
        );
        assert_eq!(s.area(), "saarbrucken-paths3-4");
        assert_eq!(
            SequenceName::parse("freiburg_seq2_night1").unwrap().area(),
            "freiburg-paths1-2"
        );
        assert_eq!(
            SequenceName::parse("freiburg_seq1_night3").unwrap().area(),
            "freiburg-paths1-2"
        );
        for bad in [
            "freiburg",
            "freiburg_seqx_cloudy1",
            "freiburg_seq0_cloudy1",
            "a_seq1_b_c",
            "_seq1_x",
        ] {
            assert_eq!(SequenceName::parse(bad), None, "{bad}");
        }
    }
}
