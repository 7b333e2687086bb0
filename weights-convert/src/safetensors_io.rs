//! safetensors on disk: header-only reading for `inspect`, the project's one writer ([`serialize`]: the
//! same bytes for the same tensors and metadata), and atomic writing of converted weights.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

use crate::pth::read_up_to;
use crate::{Dtype, Error, TensorData, TensorInfo};

/// The safetensors format's own limit on the JSON header.
const MAX_HEADER_BYTES: u64 = 100 << 20;

/// Lists the tensors of a safetensors file in the order of their data, reading only the header; offsets and
/// sizes are checked against the file.
pub fn read_safetensors_info(path: &Path) -> Result<Vec<TensorInfo>, Error> {
    let bad = |reason: String| Error::Safetensors {
        path: path.into(),
        reason,
    };
    let mut file = Error::open_regular(path)?;
    let len = file
        .metadata()
        .map_err(|e| Error::io(path, "reading metadata of", e))?
        .len();
    let mut n = [0u8; 8];
    if read_up_to(&mut file, &mut n).map_err(|e| Error::io(path, "reading", e))? < 8 {
        return Err(bad(format!(
            "{len} bytes, too short for the 8-byte header length"
        )));
    }
    let n = u64::from_le_bytes(n);
    if n > MAX_HEADER_BYTES || n > len - 8 {
        return Err(bad(format!(
            "header length {n} does not fit in the {len}-byte file"
        )));
    }
    let mut header = Vec::new();
    (&mut file)
        .take(n)
        .read_to_end(&mut header)
        .map_err(|e| Error::io(path, "reading", e))?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("header is not JSON: {e}")))?;
    let serde_json::Value::Object(entries) = header else {
        return Err(bad("header is not a JSON object".into()));
    };
    let data_len = len - 8 - n;
    let mut infos = Vec::new();
    for (name, entry) in entries {
        if name == "__metadata__" {
            continue;
        }
        let field = |f: &str| {
            entry
                .get(f)
                .ok_or_else(|| bad(format!("tensor {name:?} has no {f}")))
        };
        let dtype_name = field("dtype")?.as_str().unwrap_or("");
        let dtype = Dtype::from_safetensors_name(dtype_name).ok_or_else(|| {
            bad(format!(
                "tensor {name:?}: dtype {dtype_name:?} is not supported"
            ))
        })?;
        let u64s = |f: &str| -> Result<Vec<u64>, Error> {
            field(f)?
                .as_array()
                .and_then(|a| {
                    a.iter()
                        .map(serde_json::Value::as_u64)
                        .collect::<Option<Vec<_>>>()
                })
                .ok_or_else(|| {
                    bad(format!(
                        "tensor {name:?}: {f} is not a list of non-negative integers"
                    ))
                })
        };
        let shape = u64s("shape")?;
        let offsets = u64s("data_offsets")?;
        let &[begin, end] = &offsets[..] else {
            return Err(bad(format!(
                "tensor {name:?}: data_offsets {offsets:?} is not [begin, end]"
            )));
        };
        let nbytes = shape
            .iter()
            .try_fold(dtype.size() as u64, |a, &d| a.checked_mul(d));
        if begin > end || end > data_len || nbytes != Some(end - begin) {
            return Err(bad(format!(
                "tensor {name:?}: data_offsets [{begin}, {end}] do not hold shape {shape:?} of {dtype} \
                 within the {data_len} data bytes"
            )));
        }
        let shape = shape.into_iter().map(|d| d as usize).collect();
        infos.push((begin, TensorInfo { name, dtype, shape }));
    }
    infos.sort_by_key(|(begin, _)| *begin);
    Ok(infos.into_iter().map(|(_, info)| info).collect())
}

/// The header key of a safetensors file's metadata, which no tensor may be named.
const METADATA_KEY: &str = "__metadata__";

/// Refuses a tensor name that a safetensors header reserves, naming `path`, the file it comes from.
pub(crate) fn check_key(name: &str, path: &Path) -> Result<(), Error> {
    if name == METADATA_KEY {
        return Err(Error::ReservedKey {
            path: path.into(),
            key: name.into(),
        });
    }
    Ok(())
}

/// One tensor to write: name, dtype, shape and little-endian bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry<'a> {
    /// The tensor's key.
    pub name: &'a str,
    /// Its element type.
    pub dtype: safetensors::Dtype,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its elements, little-endian, row-major.
    pub data: &'a [u8],
}

/// The bytes of a safetensors file holding `tensors` and `metadata`, laid out as the `safetensors` crate lays
/// them out (tensors by descending dtype alignment, then by name; each header entry `dtype`, `shape`,
/// `data_offsets`; the header padded with spaces to a multiple of 8), but the same for the same arguments: the
/// crate takes metadata as a `HashMap`, whose order changes from run to run, where this writes its keys sorted
/// (and leaves `__metadata__` out when there is none, as the crate does for `None`). The caller checks that
/// names are unique and that each `data` fits its shape and dtype.
pub fn serialize(tensors: &[Entry], metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut sorted: Vec<&Entry> = tensors.iter().collect();
    sorted.sort_by(|a, b| b.dtype.cmp(&a.dtype).then(a.name.cmp(b.name)));
    let mut fields = Vec::with_capacity(sorted.len() + 1);
    if !metadata.is_empty() {
        fields.push(format!("\"__metadata__\":{}", json(metadata)));
    }
    let mut offset = 0;
    for t in &sorted {
        let end = offset + t.data.len();
        fields.push(format!(
            "{}:{{\"dtype\":{},\"shape\":{},\"data_offsets\":[{offset},{end}]}}",
            json(&t.name),
            json(&t.dtype),
            json(&t.shape),
        ));
        offset = end;
    }
    let mut header = format!("{{{}}}", fields.join(","));
    while !header.len().is_multiple_of(8) {
        header.push(' ');
    }
    let mut bytes = Vec::with_capacity(8 + header.len() + offset);
    bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for t in sorted {
        bytes.extend_from_slice(t.data);
    }
    bytes
}

/// `value` as JSON text.
fn json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).expect("strings, numbers and dtypes serialize")
}

/// Writes the tensors to a safetensors file: to a temporary file in the output's folder, flushed to disk, then
/// renamed over `output`, so that `output` is either absent, its previous content, or complete. A tensor named
/// `__metadata__` is refused ([`Error::ReservedKey`]): the format reserves that key.
pub fn write_safetensors(tensors: &[TensorData], output: &Path) -> Result<(), Error> {
    let mut names = std::collections::HashSet::new();
    for t in tensors {
        check_key(&t.name, output)?;
        if !names.insert(t.name.as_str()) {
            return Err(Error::Safetensors {
                path: output.into(),
                reason: format!("tensor {:?} appears twice", t.name),
            });
        }
        let expected = t.shape.iter().product::<usize>() * t.dtype.size();
        if t.data.len() != expected {
            return Err(Error::Safetensors {
                path: output.into(),
                reason: format!(
                    "tensor {:?}: {} bytes for shape {:?} of {} ({expected} expected)",
                    t.name,
                    t.data.len(),
                    t.shape,
                    t.dtype
                ),
            });
        }
    }
    let dir = match output.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // Serialized in memory rather than with `serialize_to_file`, which replaces the file at its path by one of
    // its own (mode 0600) and so would defeat both the flush below and the file mode.
    let entries: Vec<Entry> = tensors
        .iter()
        .map(|t| Entry {
            name: &t.name,
            dtype: t.dtype.to_safetensors(),
            shape: t.shape.clone(),
            data: &t.data,
        })
        .collect();
    let bytes = serialize(&entries, &BTreeMap::new());
    let mut builder = tempfile::Builder::new();
    builder.prefix(".topomap-weights-").suffix(".tmp");
    // A temporary file is private (0600) by default; the output gets the mode of any new file (umask applies).
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder
        .tempfile_in(dir)
        .map_err(|e| Error::io(dir, "creating a temporary file in", e))?;
    tmp.write_all(&bytes)
        .map_err(|e| Error::io(tmp.path(), "writing", e))?;
    tmp.as_file()
        .sync_all()
        .map_err(|e| Error::io(tmp.path(), "flushing", e))?;
    tmp.persist(output)
        .map_err(|e| Error::io(output, "renaming the temporary file to", e.error))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use safetensors::Dtype as St;

    /// Tensors with distinct names, of several dtypes, as (name, dtype, shape, bytes).
    fn tensors() -> impl Strategy<Value = Vec<(String, St, Vec<usize>, Vec<u8>)>> {
        let dtypes =
            prop::sample::select(vec![St::U8, St::I16, St::F16, St::F32, St::I64, St::F64]);
        let tensor = (dtypes, prop::collection::vec(0usize..4, 0..3));
        prop::collection::btree_map("[a-z_.0-9]{1,8}", tensor, 0..6).prop_map(|m| {
            m.into_iter()
                .enumerate()
                .map(|(i, (name, (dtype, shape)))| {
                    let len = shape.iter().product::<usize>() * dtype.bitsize() / 8;
                    (
                        name,
                        dtype,
                        shape,
                        (0..len).map(|b| (b * 7 + i) as u8).collect(),
                    )
                })
                .collect()
        })
    }

    fn entries(t: &[(String, St, Vec<usize>, Vec<u8>)]) -> Vec<Entry<'_>> {
        t.iter()
            .map(|(name, dtype, shape, data)| Entry {
                name,
                dtype: *dtype,
                shape: shape.clone(),
                data,
            })
            .collect()
    }

    proptest! {
        /// Byte for byte what the `safetensors` crate writes, wherever its output is deterministic: no metadata,
        /// or one key (a `HashMap` of one entry has one order).
        #[test]
        fn the_bytes_are_the_safetensors_crates(t in tensors(), key in prop::option::of("[a-z]{1,5}")) {
            let views: Vec<(&str, safetensors::tensor::TensorView)> = t
                .iter()
                .map(|(n, d, s, b)| (n.as_str(), safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap()))
                .collect();
            let meta: BTreeMap<String, String> = key.iter().map(|k| (k.clone(), "v\"\n".to_string())).collect();
            let theirs = safetensors::serialize(views, (!meta.is_empty()).then(|| meta.clone().into_iter().collect())).unwrap();
            prop_assert_eq!(serialize(&entries(&t), &meta), theirs);
        }
    }

    #[test]
    fn metadata_keys_are_written_sorted_whatever_their_order() {
        let data = [0u8; 4];
        let v = [Entry {
            name: "v",
            dtype: St::F32,
            shape: vec![1],
            data: &data,
        }];
        let meta = BTreeMap::from([
            ("b".to_string(), "2".to_string()),
            ("a".to_string(), "1".to_string()),
        ]);
        let bytes = serialize(&v, &meta);
        // 8-byte length, then the header: {"__metadata__":{"a":"1","b":"2"},"v":{...}} padded to 8.
        let header = std::str::from_utf8(&bytes[8..bytes.len() - 4]).unwrap();
        assert_eq!(
            header.trim_end(),
            r#"{"__metadata__":{"a":"1","b":"2"},"v":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}"#
        );
        assert_eq!(header.len() % 8, 0);
        let (_, read) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(read.metadata().as_ref().unwrap()["b"], "2");
    }
}
