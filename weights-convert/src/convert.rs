//! `.pth` → safetensors conversion and `inspect`.

use std::path::Path;

use crate::pth::{looks_like_pth, read_pth_with_format, read_up_to, PthFormat};
use crate::safetensors_io::check_key;
use crate::{read_safetensors_info, write_safetensors, Error, TensorInfo};

/// What [`convert`] did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConvertSummary {
    /// The input's `torch.save` format.
    pub format: PthFormat,
    /// Tensors written.
    pub written: usize,
    /// Keys left out because they matched a drop prefix, in file order.
    pub dropped: Vec<String>,
    /// Drop prefixes that matched no key (probably a typo worth reporting).
    pub unmatched_prefixes: Vec<String>,
    /// Size of the safetensors file.
    pub bytes: u64,
}

/// True if `key` is `prefix` or lies under it: `aux1` matches `aux1.conv.weight` but not `aux10.weight`.
pub fn matches_prefix(key: &str, prefix: &str) -> bool {
    !prefix.is_empty()
        && key
            .strip_prefix(prefix)
            .is_some_and(|rest| rest.is_empty() || rest.starts_with('.'))
}

/// Converts a `.pth` state_dict to safetensors with its keys unchanged, leaving out the keys under any of the
/// `drop` prefixes (see [`matches_prefix`]). The output is written atomically. A kept key that safetensors
/// reserves (`__metadata__`) is refused with [`Error::ReservedKey`] naming `input`; dropping it is allowed.
pub fn convert(input: &Path, output: &Path, drop: &[String]) -> Result<ConvertSummary, Error> {
    let (tensors, format) = read_pth_with_format(input)?;
    let (dropped, kept): (Vec<_>, Vec<_>) = tensors
        .into_iter()
        .partition(|t| drop.iter().any(|p| matches_prefix(&t.name, p)));
    let unmatched_prefixes = drop
        .iter()
        .filter(|p| !dropped.iter().any(|t| matches_prefix(&t.name, p)))
        .cloned()
        .collect();
    // Checked here too so that the error names the checkpoint the key comes from.
    for t in &kept {
        check_key(&t.name, input)?;
    }
    write_safetensors(&kept, output)?;
    let bytes = std::fs::metadata(output)
        .map_err(|e| Error::io(output, "reading metadata of", e))?
        .len();
    Ok(ConvertSummary {
        format,
        written: kept.len(),
        dropped: dropped.into_iter().map(|t| t.name).collect(),
        unmatched_prefixes,
        bytes,
    })
}

/// Name, dtype and shape of every tensor of a `.pth` (either format) or safetensors file, told apart by their
/// first bytes, not their extension. `.pth` tensors come in file order, safetensors ones in data order.
pub fn inspect(path: &Path) -> Result<Vec<TensorInfo>, Error> {
    let mut head = [0u8; 4];
    let mut file = Error::open_regular(path)?;
    let n = read_up_to(&mut file, &mut head).map_err(|e| Error::io(path, "reading", e))?;
    drop(file);
    if n == 0 {
        return Err(Error::Format {
            path: path.into(),
            reason: "empty file".into(),
        });
    }
    if looks_like_pth(&head[..n]) {
        Ok(read_pth_with_format(path)?
            .0
            .iter()
            .map(|t| t.info())
            .collect())
    } else {
        read_safetensors_info(path)
    }
}

#[cfg(test)]
mod tests {
    use super::matches_prefix;

    #[test]
    fn prefixes_match_whole_components() {
        assert!(matches_prefix("aux1.conv.weight", "aux1"));
        assert!(matches_prefix("aux1", "aux1"));
        assert!(matches_prefix("aux1.conv.weight", "aux1.conv"));
        assert!(!matches_prefix("aux10.weight", "aux1"));
        assert!(!matches_prefix("aux1x", "aux1"));
        assert!(!matches_prefix("conv1.weight", "aux1"));
        assert!(!matches_prefix("aux1.conv.weight", ""));
    }
}
