//! Writing safetensors files byte-for-byte deterministically.
//!
//! The `safetensors` crate keeps metadata in a `HashMap`, so the header's key order (and so the file's bytes)
//! changes from run to run. This writer emits the same layout — an 8-byte little-endian header length, a JSON
//! header padded with spaces to a multiple of 8, then the tensors' bytes in order — with sorted keys, so equal
//! maps give equal files. Files are read back with the `safetensors` crate, which validates them.

use std::collections::BTreeMap;

use safetensors::Dtype;
use serde_json::{json, Value};

/// One tensor to write: name, dtype, shape and little-endian bytes.
pub struct Entry<'a> {
    /// The tensor's key.
    pub name: &'a str,
    /// Its element type.
    pub dtype: Dtype,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its elements, little-endian, row-major.
    pub data: &'a [u8],
}

/// The bytes of a safetensors file holding `tensors` (in this order) and `metadata`.
pub fn serialize(tensors: &[Entry], metadata: &BTreeMap<String, String>) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    header.insert("__metadata__".into(), json!(metadata));
    let mut offset = 0;
    for t in tensors {
        let dtype = serde_json::to_value(t.dtype).expect("dtype serializes");
        let end = offset + t.data.len();
        header.insert(
            t.name.into(),
            json!({ "dtype": dtype, "shape": t.shape, "data_offsets": [offset, end] }),
        );
        offset = end;
    }
    let mut text = serde_json::to_string(&Value::Object(header)).expect("header serializes");
    while !text.len().is_multiple_of(8) {
        text.push(' ');
    }
    let mut bytes = Vec::with_capacity(8 + text.len() + offset);
    bytes.extend_from_slice(&(text.len() as u64).to_le_bytes());
    bytes.extend_from_slice(text.as_bytes());
    for t in tensors {
        bytes.extend_from_slice(t.data);
    }
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_safetensors_crate_reads_what_this_writes() {
        let data: Vec<u8> = [1.0f32, 2.0, 3.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let meta = BTreeMap::from([
            ("b".to_string(), "2".to_string()),
            ("a".to_string(), "1".to_string()),
        ]);
        let bytes = serialize(
            &[Entry {
                name: "v",
                dtype: Dtype::F32,
                shape: vec![3],
                data: &data,
            }],
            &meta,
        );
        assert_eq!(
            bytes,
            serialize(
                &[Entry {
                    name: "v",
                    dtype: Dtype::F32,
                    shape: vec![3],
                    data: &data
                }],
                &meta
            )
        );
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let v = st.tensor("v").unwrap();
        assert_eq!(
            (v.dtype(), v.shape(), v.data()),
            (Dtype::F32, &[3][..], &data[..])
        );
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(header.metadata().as_ref().unwrap()["a"], "1");
    }
}
