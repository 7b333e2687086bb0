//! Reading tensors out of safetensors files with errors that name the file and key (the one writer is
//! `topomap_weights::serialize`).

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use safetensors::SafeTensors;

use crate::error::During;
use crate::Error;

/// The bytes of a file, which must be a regular file: a FIFO would wait for a writer, a device such as
/// `/dev/zero` would be read until memory ran out.
pub(crate) fn read(path: &Path) -> Result<Vec<u8>, Error> {
    let failed = |source| Error::Io {
        action: "reading",
        path: path.to_path_buf(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(failed)?;
    if !meta.is_file() {
        let kind = if meta.is_dir() {
            "a folder"
        } else {
            "a device, FIFO or socket"
        };
        return Err(failed(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("it is {kind}, not a regular file"),
        )));
    }
    std::fs::read(path).map_err(failed)
}

/// The parsed safetensors header and tensors of a file's bytes.
pub(crate) fn parse<'a>(path: &Path, bytes: &'a [u8]) -> Result<SafeTensors<'a>, Error> {
    SafeTensors::deserialize(bytes).map_err(|source| Error::SafeTensors {
        path: path.to_path_buf(),
        source,
    })
}

/// A float tensor of exactly `shape`, as f32 on the CPU.
pub(crate) fn load_float(
    path: &Path,
    file: &SafeTensors,
    key: &str,
    shape: &[usize],
) -> Result<Tensor, Error> {
    use candle_core::safetensors::Load;
    use safetensors::Dtype;
    let view = file.tensor(key).map_err(|_| Error::MissingTensor {
        path: path.to_path_buf(),
        key: key.to_string(),
    })?;
    let is_float = matches!(
        view.dtype(),
        Dtype::F32 | Dtype::F16 | Dtype::BF16 | Dtype::F64
    );
    if !is_float || view.shape() != shape {
        return Err(Error::TensorMismatch {
            path: path.to_path_buf(),
            key: key.to_string(),
            expected: format!("a float tensor {shape:?}"),
            got: format!("{:?} {:?}", view.dtype(), view.shape()),
        });
    }
    let tensor = view
        .load(&Device::Cpu)
        .and_then(|t| t.to_dtype(DType::F32))
        .during("loading a tensor")?;
    let values = tensor
        .flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .during("loading a tensor")?;
    if let Some(index) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFiniteTensor {
            path: path.to_path_buf(),
            key: key.to_string(),
            index,
            value: values[index],
        });
    }
    Ok(tensor)
}
