//! `write_safetensors` refuses inconsistent tensors and writes what the safetensors crate reads back;
//! `read_safetensors_info` reads only the header and checks it against the file.

use std::path::Path;

use topomap_weights::{
    inspect, read_safetensors_info, write_safetensors, Dtype, Error, TensorData,
};

fn tensor(name: &str, dtype: Dtype, shape: &[usize], data: Vec<u8>) -> TensorData {
    TensorData {
        name: name.into(),
        dtype,
        shape: shape.to_vec(),
        data,
    }
}

fn header_file(dir: &Path, header: &str, data_len: usize) -> std::path::PathBuf {
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend(header.as_bytes());
    bytes.extend(vec![0u8; data_len]);
    let p = dir.join("h.safetensors");
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn round_trip_through_the_safetensors_crate() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.safetensors");
    let tensors = vec![
        tensor("b.int", Dtype::I64, &[], 42i64.to_le_bytes().to_vec()),
        tensor("a.half", Dtype::F16, &[2], vec![0x00, 0x3c, 0x00, 0xc0]), // 1.0, -2.0
        tensor("c.empty", Dtype::F32, &[0, 3], vec![]),
    ];
    write_safetensors(&tensors, &out).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    for t in &tensors {
        let v = st.tensor(&t.name).unwrap();
        assert_eq!(
            (v.dtype(), v.shape(), v.data()),
            (t.dtype.to_safetensors(), &t.shape[..], &t.data[..])
        );
    }
    let mut infos = read_safetensors_info(&out).unwrap();
    infos.sort_by(|a, b| a.name.cmp(&b.name));
    let mut want: Vec<_> = tensors.iter().map(TensorData::info).collect();
    want.sort_by(|a, b| a.name.cmp(&b.name));
    assert_eq!(infos, want);
    assert_eq!(inspect(&out).unwrap().len(), 3);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&out).unwrap().permissions().mode();
        assert_ne!(
            mode & 0o044,
            0,
            "mode {mode:o}: the output is as readable as a normal new file"
        );
    }
}

#[test]
fn inconsistent_tensors_are_not_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.safetensors");
    let short = [tensor("w", Dtype::F32, &[2], vec![0; 4])];
    let err = write_safetensors(&short, &out).unwrap_err().to_string();
    assert!(
        err.contains("\"w\": 4 bytes for shape [2] of float32 (8 expected)"),
        "{err}"
    );
    let twice = [
        tensor("w", Dtype::U8, &[1], vec![1]),
        tensor("w", Dtype::U8, &[1], vec![2]),
    ];
    let err = write_safetensors(&twice, &out).unwrap_err().to_string();
    assert!(err.contains("appears twice"), "{err}");
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );
}

#[test]
fn a_reserved_key_is_not_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.safetensors");
    let reserved = [tensor("__metadata__", Dtype::U8, &[1], vec![1])];
    let err = write_safetensors(&reserved, &out).unwrap_err();
    assert!(
        matches!(&err, Error::ReservedKey { key, .. } if key == "__metadata__"),
        "{err}"
    );
    assert!(err.is_bad_input());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn output_failures_are_io_errors_not_bad_input() {
    // A folder that is a regular file fails like a read-only or missing one would, even for root.
    let dir = tempfile::tempdir().unwrap();
    let not_a_folder = dir.path().join("file");
    std::fs::write(&not_a_folder, b"").unwrap();
    let out = not_a_folder.join("t.safetensors");
    let err = write_safetensors(&[tensor("w", Dtype::U8, &[1], vec![1])], &out).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
    assert!(!err.is_bad_input(), "{err}");
    // A file that is not safetensors is bad input.
    let bad = header_file(dir.path(), "[]", 0);
    let err = read_safetensors_info(&bad).unwrap_err();
    assert!(err.is_bad_input(), "{err}");
}

#[test]
fn malformed_headers_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let f32_entry = |offsets: &str| {
        format!(r#"{{"w":{{"dtype":"F32","shape":[2],"data_offsets":{offsets}}}}}"#)
    };
    for (header, data_len, needle) in [
        ("not json", 0, "not JSON"),
        ("[1]", 0, "not a JSON object"),
        (&f32_entry("[0,8]")[..], 4, "do not hold shape"),
        (&f32_entry("[0,4]"), 8, "do not hold shape"),
        (&f32_entry("[8,0]"), 8, "do not hold shape"),
        (&f32_entry("[0]"), 8, "is not [begin, end]"),
        (
            r#"{"w":{"dtype":"F32","shape":[-1],"data_offsets":[0,0]}}"#,
            0,
            "not a list of non-negative",
        ),
        (
            r#"{"w":{"dtype":"C64","shape":[1],"data_offsets":[0,8]}}"#,
            8,
            "\"C64\" is not supported",
        ),
        (
            r#"{"w":{"shape":[1],"data_offsets":[0,8]}}"#,
            8,
            "has no dtype",
        ),
    ] {
        let p = header_file(dir.path(), header, data_len);
        let err = read_safetensors_info(&p).unwrap_err();
        assert!(matches!(err, Error::Safetensors { .. }), "{header}: {err}");
        assert!(err.to_string().contains(needle), "{header}: {err}");
    }
    // A header length larger than the file.
    let p = dir.path().join("long.safetensors");
    std::fs::write(&p, [0xff, 0xff, 0xff, 0xff, 0, 0, 0, 0, b'{']).unwrap();
    let err = read_safetensors_info(&p).unwrap_err().to_string();
    assert!(err.contains("does not fit"), "{err}");
    std::fs::write(&p, [1, 2, 3]).unwrap();
    let err = read_safetensors_info(&p).unwrap_err().to_string();
    assert!(err.contains("too short"), "{err}");
}
