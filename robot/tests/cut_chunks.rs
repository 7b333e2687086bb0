//! A compressed MCAP chunk cut off (a power loss while the recorder wrote it) gives the messages its intact
//! compression blocks hold: truncated copies of zstd and lz4 files from the `mcap` writer, at every few bytes,
//! read at least the messages Python's own streaming decoders find whole in the chunk's bytes before the cut;
//! and a chunk whose data turns to zeros from some byte on (a file whose size was written before its data) gives
//! the same. The fixtures and the expectation come from robot/tests/fixtures/make_cut_chunks.py.

use std::path::{Path, PathBuf};

use serde_json::Value;
use topomap_robot::{describe, Info, Options};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/cut_chunks")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The messages of `/data` the description of the file at `path` counts, read through.
fn messages(info: &Info) -> u64 {
    info.topics
        .iter()
        .filter(|t| t.name == "/data")
        .map(|t| t.count)
        .sum()
}

/// The cuts tested: every `step`-th byte, and each side of every message's first cut and of every chunk's edges.
fn cuts(entry: &Value, len: usize, step: usize) -> Vec<usize> {
    let mut cuts: std::collections::BTreeSet<usize> = (0..len).step_by(step).collect();
    let first: Vec<usize> = entry["first_cut"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let edges = entry["chunks"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|c| ["start", "data_start", "end"].map(|k| c[k].as_u64().unwrap() as usize));
    for at in first.into_iter().chain(edges) {
        cuts.extend((at.saturating_sub(1)..=at + 1).filter(|&c| c < len));
    }
    cuts.into_iter().collect()
}

/// How many messages must be read of the file cut at `cut`.
fn must_read(entry: &Value, cut: usize) -> u64 {
    entry["first_cut"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f.as_u64().unwrap() as usize <= cut)
        .count() as u64
}

#[test]
fn a_compressed_chunk_cut_off_gives_the_messages_of_its_whole_blocks() {
    let exp = expected();
    let dir = tempfile::tempdir().unwrap();
    for name in ["zstd", "lz4"] {
        let entry = &exp[name];
        let bytes = std::fs::read(fixtures().join(format!("{name}.mcap"))).unwrap();
        assert_eq!(bytes.len() as u64, entry["size"].as_u64().unwrap());
        let total = entry["messages"].as_array().unwrap().len() as u64;
        let whole = describe(
            &fixtures().join(format!("{name}.mcap")),
            &Options::default(),
        )
        .unwrap();
        assert_eq!(messages(&whole), total);
        assert!(whole.damage.is_empty());
        let path = dir.path().join(format!("{name}.mcap"));
        let mut from_cut_chunks = 0;
        for cut in cuts(entry, bytes.len(), 13) {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let info = describe(&path, &Options::default())
                .unwrap_or_else(|e| panic!("{name} cut at {cut}: {e}"));
            let (got, must) = (messages(&info), must_read(entry, cut));
            assert!(
                got >= must,
                "{name} cut at {cut}: {got} messages read, {must} must be"
            );
            assert!(got <= total, "{name} cut at {cut}");
            assert_eq!(
                info.damage.len(),
                1,
                "{name} cut at {cut}: {:?}",
                info.damage
            );
            let d = &info.damage[0];
            assert!(
                d.ends_file && d.offset.unwrap() <= cut as u64,
                "{name} cut at {cut}: {d}"
            );
            // Messages beyond those of the chunks wholly before the cut come from the chunk cut off.
            let before: u64 = entry["chunks"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|c| c["end"].as_u64().unwrap() <= cut as u64)
                .map(|c| c["messages"].as_u64().unwrap())
                .sum();
            if must > before {
                from_cut_chunks += 1;
            }
        }
        // The decoders do give the early messages of a chunk cut off, at many cuts.
        assert!(from_cut_chunks > 50, "{name}: {from_cut_chunks}");
    }
}

#[test]
fn a_chunk_whose_data_turns_to_zeros_gives_the_messages_before_them() {
    let exp = expected();
    let dir = tempfile::tempdir().unwrap();
    for name in ["zstd", "lz4"] {
        let entry = &exp[name];
        let bytes = std::fs::read(fixtures().join(format!("{name}.mcap"))).unwrap();
        let path = dir.path().join(format!("{name}.mcap"));
        // Cuts inside the chunks' compressed records, the rest of the file zeros: the chunk records are whole
        // by their lengths, but their data does not decompress to what they declare.
        for c in entry["chunks"].as_array().unwrap() {
            let (s, e) = (
                c["data_start"].as_u64().unwrap() as usize,
                c["end"].as_u64().unwrap() as usize,
            );
            for cut in (s + 1..e).step_by(97) {
                let mut damaged = bytes.clone();
                damaged[cut..].fill(0);
                std::fs::write(&path, &damaged).unwrap();
                let info = describe(&path, &Options::default())
                    .unwrap_or_else(|e| panic!("{name} zeros from {cut}: {e}"));
                let (got, must) = (messages(&info), must_read(entry, cut));
                assert!(
                    got >= must,
                    "{name} zeros from {cut}: {got} messages read, {must} must be"
                );
                assert!(!info.damage.is_empty(), "{name} zeros from {cut}");
                let first = info.damage.iter().filter_map(|d| d.offset).min().unwrap();
                assert!(
                    first <= cut as u64,
                    "{name} zeros from {cut}: {:?}",
                    info.damage
                );
            }
        }
    }
}
