//! safetensors on disk: header-only reading for `inspect`, and atomic writing.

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
    let bytes = safetensors::serialize(tensors.iter().map(|t| (t.name.as_str(), t)), None)
        .map_err(|e| Error::Safetensors {
            path: output.into(),
            reason: e.to_string(),
        })?;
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
