//! Map files: the whole state of a [`Map`](topomap_mapper::Map) in one safetensors file.
//!
//! Vectors are tensors — `positions` (f64, n × d), `c` and `delta` (f32, n × m), `last` (f32, n × m) with
//! `has_last` (u8, n) marking which rows hold a last consolidated vector, `edges` (i64, e × 2). The metadata
//! header holds JSON strings: `format` = `topomap-map`, `version`, `params`, `last_visited`, `steps`, and where
//! known `provenance`, what made the features the map consolidated ([`crate::provenance`]; a file without it
//! combines with any features).
//! Files are written atomically, so a crash never leaves a half-written map.
//!
//! A *checkpoint* — the map of a run that has not fed all its inputs yet (`map --checkpoint-every`, Ctrl-C, a
//! failed final write) — also has the key `checkpoint`: the run's inputs (file name and frame count) and the
//! position it reached ([`Checkpoint`](crate::mapfile::Checkpoint)). A finished run of `topomap map` keeps the key, with the position past
//! its last input, so that `--resume` with the same inputs is refused instead of feeding them twice. Version 2 is version 1 plus that key; a file is
//! written with the lowest version that can read it, so maps without the key stay version 1 and a version-1
//! reader refuses a checkpoint rather than continuing it from the wrong place.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use topomap_mapper::{Map, MapParts, Params};

use crate::atomic::write_bytes_atomic;
use crate::bad_input;
use crate::provenance::Provenance;
use topomap_weights::safetensors_io::{self, Entry};

/// The `format` value that marks a topomap map file.
const FORMAT: &str = "topomap-map";
/// The newest version this build reads (and writes, for checkpoints).
pub const VERSION: u32 = 2;
/// The version of a finished map, which has no `checkpoint` key.
const VERSION_WITHOUT_CHECKPOINT: u32 = 1;

/// Where a run stopped: inputs `0..input` were fed whole, and the first `frame` frames of input `input`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Checkpoint {
    /// The run's inputs in order.
    pub inputs: Vec<CheckpointInput>,
    /// The input the run reached (`inputs.len()` once every input was fed).
    pub input: usize,
    /// Items of that input already passed (rows, images or image messages: see [`crate::source`]).
    pub frame: usize,
}

/// One input of a checkpointed run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointInput {
    /// The path as given on the command line.
    pub file: String,
    /// Its number of items (rows, images or image messages: see [`crate::source`]).
    pub frames: usize,
}

impl Checkpoint {
    /// Checks that the position lies within the inputs.
    fn validate(&self) -> Result<()> {
        let fits = match self.inputs.get(self.input) {
            Some(i) => self.frame < i.frames,
            None => self.input == self.inputs.len() && self.frame == 0,
        };
        if !fits {
            anyhow::bail!(
                "metadata key `checkpoint`: frame {} of input {} is outside its {} inputs",
                self.frame,
                self.input,
                self.inputs.len()
            );
        }
        Ok(())
    }
}

/// What a map file holds besides the map.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Extras {
    /// What made the features the map consolidated (metadata key `provenance`), where known.
    pub provenance: Option<Provenance>,
    /// Where its run stopped, for a checkpoint.
    pub checkpoint: Option<Checkpoint>,
}

/// Writes `map` to `path` atomically.
pub fn save(map: &Map, path: &Path) -> Result<()> {
    save_with(map, &Extras::default(), path)
}

/// Writes `map` to `path` atomically, as a checkpoint when `checkpoint` is given.
pub fn save_checkpoint(map: &Map, checkpoint: Option<&Checkpoint>, path: &Path) -> Result<()> {
    let extras = Extras {
        provenance: None,
        checkpoint: checkpoint.cloned(),
    };
    save_with(map, &extras, path)
}

/// Writes `map` with `extras` to `path` atomically.
pub fn save_with(map: &Map, extras: &Extras, path: &Path) -> Result<()> {
    write_bytes_atomic(path, &to_bytes_with(map, extras)?)
}

/// The bytes of a map file.
pub fn to_bytes(map: &Map) -> Result<Vec<u8>> {
    to_bytes_with(map, &Extras::default())
}

/// The bytes of a map file, a checkpoint when `checkpoint` is given.
pub fn to_bytes_checkpoint(map: &Map, checkpoint: Option<&Checkpoint>) -> Result<Vec<u8>> {
    let extras = Extras {
        provenance: None,
        checkpoint: checkpoint.cloned(),
    };
    to_bytes_with(map, &extras)
}

/// The bytes of a map file with `extras`.
pub fn to_bytes_with(map: &Map, extras: &Extras) -> Result<Vec<u8>> {
    let checkpoint = extras.checkpoint.as_ref();
    // A checkpoint that `load` would refuse is never written: the run's work would be lost in it.
    if let Some(c) = checkpoint {
        c.validate()?;
    }
    let parts = map.to_parts();
    let (n, d, m) = (
        parts.positions.len() / parts.position_dims.max(1),
        parts.position_dims,
        parts.feature_dims,
    );
    let mut last = vec![0f32; n * m];
    let mut has_last = vec![0u8; n];
    for (j, u) in parts.last.iter().enumerate() {
        if let Some(u) = u {
            last[j * m..(j + 1) * m].copy_from_slice(u);
            has_last[j] = 1;
        }
    }
    let edges: Vec<i64> = parts
        .edges
        .iter()
        .flat_map(|&(a, b)| [a as i64, b as i64])
        .collect();

    let positions = le_bytes(&parts.positions, f64::to_le_bytes);
    let c = le_bytes(&parts.c, f32::to_le_bytes);
    let delta = le_bytes(&parts.delta, f32::to_le_bytes);
    let last = le_bytes(&last, f32::to_le_bytes);
    let edges_bytes = le_bytes(&edges, i64::to_le_bytes);
    let entry = |name, dtype, shape, data| Entry {
        name,
        dtype,
        shape,
        data,
    };
    let tensors = [
        entry("positions", Dtype::F64, vec![n, d], &positions),
        entry("c", Dtype::F32, vec![n, m], &c),
        entry("delta", Dtype::F32, vec![n, m], &delta),
        entry("last", Dtype::F32, vec![n, m], &last),
        entry("has_last", Dtype::U8, vec![n], &has_last),
        entry(
            "edges",
            Dtype::I64,
            vec![parts.edges.len(), 2],
            &edges_bytes,
        ),
    ];
    let version = match checkpoint {
        Some(_) => VERSION,
        None => VERSION_WITHOUT_CHECKPOINT,
    };
    let mut metadata = BTreeMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("version".to_string(), version.to_string()),
        ("params".to_string(), serde_json::to_string(&parts.params)?),
        (
            "last_visited".to_string(),
            serde_json::to_string(&parts.last_visited)?,
        ),
        ("steps".to_string(), parts.steps.to_string()),
    ]);
    if let Some(checkpoint) = checkpoint {
        metadata.insert("checkpoint".into(), serde_json::to_string(checkpoint)?);
    }
    if let Some(p) = &extras.provenance {
        metadata.insert("provenance".into(), p.to_json());
    }
    Ok(safetensors_io::serialize(&tensors, &metadata))
}

/// Reads a map file; every problem is bad input naming the file.
pub fn load(path: &Path) -> Result<Map> {
    Ok(load_checkpoint(path)?.0)
}

/// Reads a map file and, if it is a checkpoint, where its run stopped.
pub fn load_checkpoint(path: &Path) -> Result<(Map, Option<Checkpoint>)> {
    let (map, extras) = load_with(path)?;
    Ok((map, extras.checkpoint))
}

/// Reads a map file with what it holds besides the map.
pub fn load_with(path: &Path) -> Result<(Map, Extras)> {
    crate::input::check_regular_file(path, "map")?;
    let bytes = std::fs::read(path)
        .map_err(|e| bad_input!("{}: cannot read the map: {e}", path.display()))?;
    from_bytes_with(&bytes).map_err(|e| bad_input!("{}: {e:#}", path.display()))
}

/// Parses the bytes of a map file.
pub fn from_bytes(bytes: &[u8]) -> Result<Map> {
    Ok(from_bytes_checkpoint(bytes)?.0)
}

/// Parses the bytes of a map file, with its checkpoint if it has one.
pub fn from_bytes_checkpoint(bytes: &[u8]) -> Result<(Map, Option<Checkpoint>)> {
    let (map, extras) = from_bytes_with(bytes)?;
    Ok((map, extras.checkpoint))
}

/// Parses the bytes of a map file, with what it holds besides the map.
pub fn from_bytes_with(bytes: &[u8]) -> Result<(Map, Extras)> {
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| anyhow::anyhow!("not a topomap map file (safetensors header: {e})"))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let get = |key: &str| {
        meta.get(key)
            .with_context(|| format!("metadata key `{key}` is missing"))
    };
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        anyhow::bail!("not a topomap map file (no `format: {FORMAT}` in its metadata)");
    }
    let version: u32 = get("version")?
        .parse()
        .context("metadata key `version` is not a number")?;
    if version > VERSION {
        anyhow::bail!("map format version {version} is newer than this topomap reads ({VERSION}); upgrade topomap");
    }
    let params: Params = serde_json::from_str(get("params")?).context("metadata key `params`")?;
    let last_visited: Option<usize> =
        serde_json::from_str(get("last_visited")?).context("metadata key `last_visited`")?;
    let steps: u64 = get("steps")?
        .parse()
        .context("metadata key `steps` is not a number")?;
    let checkpoint: Option<Checkpoint> = meta
        .get("checkpoint")
        .map(|c| serde_json::from_str(c).context("metadata key `checkpoint`"))
        .transpose()?;
    if let Some(c) = &checkpoint {
        c.validate()?;
    }
    let provenance = meta
        .get("provenance")
        .map(|p| Provenance::from_json(p))
        .transpose()?;

    let tensors =
        SafeTensors::deserialize(bytes).map_err(|e| anyhow::anyhow!("corrupt map file: {e}"))?;
    let positions = tensor(&tensors, "positions", Dtype::F64, 2)?;
    let (n, d) = (positions.shape()[0], positions.shape()[1]);
    let c = tensor(&tensors, "c", Dtype::F32, 2)?;
    let m = c.shape()[1];
    let expect_shape = |name: &str, t: &TensorView, shape: &[usize]| {
        if t.shape() != shape {
            anyhow::bail!(
                "tensor `{name}` has shape {:?}, expected {shape:?}",
                t.shape()
            );
        }
        Ok(())
    };
    expect_shape("c", &c, &[n, m])?;
    let delta = tensor(&tensors, "delta", Dtype::F32, 2)?;
    expect_shape("delta", &delta, &[n, m])?;
    let last = tensor(&tensors, "last", Dtype::F32, 2)?;
    expect_shape("last", &last, &[n, m])?;
    let has_last = tensor(&tensors, "has_last", Dtype::U8, 1)?;
    expect_shape("has_last", &has_last, &[n])?;
    let edges = tensor(&tensors, "edges", Dtype::I64, 2)?;
    expect_shape("edges", &edges, &[edges.shape()[0], 2])?;

    let last_rows: Vec<f32> = from_le(last.data(), f32::from_le_bytes);
    let last = has_last
        .data()
        .iter()
        .enumerate()
        .map(|(j, &h)| match h {
            0 => Ok(None),
            1 => Ok(Some(last_rows[j * m..(j + 1) * m].to_vec())),
            _ => anyhow::bail!("tensor `has_last`: value {h} at row {j} is not 0 or 1"),
        })
        .collect::<Result<Vec<_>>>()?;
    let edges = from_le(edges.data(), i64::from_le_bytes)
        .chunks_exact(2)
        .map(|e| match (usize::try_from(e[0]), usize::try_from(e[1])) {
            (Ok(a), Ok(b)) => Ok((a, b)),
            _ => anyhow::bail!("tensor `edges`: negative node index in edge {e:?}"),
        })
        .collect::<Result<Vec<_>>>()?;
    let parts = MapParts {
        params,
        position_dims: d,
        feature_dims: m,
        positions: from_le(positions.data(), f64::from_le_bytes),
        c: from_le(c.data(), f32::from_le_bytes),
        delta: from_le(delta.data(), f32::from_le_bytes),
        last,
        edges,
        last_visited,
        steps,
    };
    let map = Map::from_parts(parts)?;
    if let Some(p) = provenance.as_ref().filter(|p| p.dims != map.feature_dims()) {
        anyhow::bail!(
            "metadata key `provenance` says {}, but the map holds {}-d features",
            p.describe(),
            map.feature_dims()
        );
    }
    Ok((
        map,
        Extras {
            provenance,
            checkpoint,
        },
    ))
}

/// The tensor `name`, checked for dtype and rank.
fn tensor<'a>(
    tensors: &'a SafeTensors,
    name: &str,
    dtype: Dtype,
    rank: usize,
) -> Result<TensorView<'a>> {
    let t = tensors
        .tensor(name)
        .with_context(|| format!("tensor `{name}` is missing"))?;
    if t.dtype() != dtype || t.shape().len() != rank {
        anyhow::bail!(
            "tensor `{name}` is {:?} with shape {:?}, expected {dtype:?} of rank {rank}",
            t.dtype(),
            t.shape()
        );
    }
    Ok(t)
}

fn le_bytes<T: Copy, const N: usize>(values: &[T], f: fn(T) -> [u8; N]) -> Vec<u8> {
    values.iter().flat_map(|&v| f(v)).collect()
}

fn from_le<T, const N: usize>(bytes: &[u8], f: fn([u8; N]) -> T) -> Vec<T> {
    bytes
        .chunks_exact(N)
        .map(|c| f(c.try_into().expect("chunk of N bytes")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_map() -> Map {
        let mut map = Map::new(Params::default(), 2, 2).unwrap();
        for (k, x) in [0.0, 0.5, 2.0].iter().enumerate() {
            map.step(&[*x, 0.0], &[k as f32, 1.0]).unwrap();
        }
        map
    }

    fn version_and_keys(bytes: &[u8]) -> (String, Vec<String>) {
        let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        let mut keys: Vec<String> = meta.keys().cloned().collect();
        keys.sort();
        (meta["version"].clone(), keys)
    }

    fn checkpoint(input: usize, frame: usize) -> Checkpoint {
        Checkpoint {
            inputs: vec![
                CheckpointInput {
                    file: "a.csv".into(),
                    frames: 3,
                },
                CheckpointInput {
                    file: "b.csv".into(),
                    frames: 2,
                },
            ],
            input,
            frame,
        }
    }

    #[test]
    fn a_finished_map_is_version_1_without_a_checkpoint_key() {
        let bytes = to_bytes(&small_map()).unwrap();
        let (version, keys) = version_and_keys(&bytes);
        assert_eq!(version, "1");
        assert_eq!(
            keys,
            ["format", "last_visited", "params", "steps", "version"]
        );
        assert_eq!(from_bytes_checkpoint(&bytes).unwrap().1, None);
    }

    #[test]
    fn a_checkpoint_is_version_2_and_round_trips() {
        let map = small_map();
        let c = checkpoint(1, 1);
        let bytes = to_bytes_checkpoint(&map, Some(&c)).unwrap();
        assert_eq!(version_and_keys(&bytes).0, "2");
        let (back, back_c) = from_bytes_checkpoint(&bytes).unwrap();
        assert_eq!(back_c, Some(c));
        // The map itself is unchanged: its finished file is byte-identical to the original's.
        assert_eq!(to_bytes(&back).unwrap(), to_bytes(&map).unwrap());
    }

    /// `bytes` with the one occurrence of `from` replaced by `to`, of the same length.
    fn replace(bytes: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
        assert_eq!(from.len(), to.len());
        let at = bytes
            .windows(from.len())
            .position(|w| w == from)
            .expect("the text to replace is in the file");
        let mut out = bytes.to_vec();
        out[at..at + to.len()].copy_from_slice(to);
        out
    }

    #[test]
    fn positions_outside_the_inputs_are_refused() {
        // Input 0 has 3 frames: frame 3 is past its end (that position is spelled (1, 0)); input 2 is the end
        // of the run, where only frame 0 makes sense.
        for (input, frame, ok) in [
            (0, 2, true),
            (0, 3, false),
            (1, 1, true),
            (2, 0, true),
            (2, 1, false),
            (3, 0, false),
        ] {
            // Never written: a checkpoint that cannot be read back would lose the run's work.
            let written = to_bytes_checkpoint(&small_map(), Some(&checkpoint(input, frame)));
            assert_eq!(
                written.is_ok(),
                ok,
                "({input}, {frame}): {:?}",
                written.err()
            );
            // Nor read, from a file whose position was changed after it was written (same digit count).
            let valid = to_bytes_checkpoint(&small_map(), Some(&checkpoint(0, 0))).unwrap();
            let bytes = replace(
                &valid,
                br#"\"input\":0,\"frame\":0"#,
                format!(r#"\"input\":{input},\"frame\":{frame}"#).as_bytes(),
            );
            let result = from_bytes_checkpoint(&bytes);
            assert_eq!(result.is_ok(), ok, "({input}, {frame}): {:?}", result.err());
        }
    }

    #[test]
    fn a_newer_version_is_refused_with_the_versions() {
        let mut bytes = to_bytes_checkpoint(&small_map(), Some(&checkpoint(0, 0))).unwrap();
        let at = bytes
            .windows(13)
            .position(|w| w == b"\"version\":\"2\"")
            .unwrap();
        bytes[at + 11] = b'3';
        let err = from_bytes(&bytes).unwrap_err();
        assert_eq!(
            err.to_string(),
            "map format version 3 is newer than this topomap reads (2); upgrade topomap"
        );
    }
}
