//! Hostile and broken inputs: forbidden globals, truncation at every byte, flipped bytes, huge counts, out of
//! bounds strides, expansion bombs, self-referencing dicts, empty and random files. Each must be a clear error
//! (or, for a flipped data byte, a successful read), never a panic, a hang or a large allocation.

use std::io::Write;
use std::path::{Path, PathBuf};

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use topomap_weights::{convert, read_pth, read_pth_bytes, Error};

/// Records the largest single allocation of this test binary, so the tests can show that no count read from a
/// hostile file turned into an allocation.
struct Watch;

static LARGEST_ALLOCATION: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only records sizes.
unsafe impl GlobalAlloc for Watch {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST_ALLOCATION.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: same contract as this function.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as this function.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST_ALLOCATION.fetch_max(new_size, Ordering::Relaxed);
        // SAFETY: same contract as this function.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static WATCH: Watch = Watch;

/// Every input here is under 1 MB; the 200 000-tuple pickle needs a few MB of values.
const MAX_ALLOCATION: usize = 64 << 20;

fn assert_no_large_allocation() {
    let largest = LARGEST_ALLOCATION.load(Ordering::Relaxed);
    assert!(
        largest <= MAX_ALLOCATION,
        "an allocation of {largest} bytes"
    );
}

/// Hand-assembled pickle opcodes, for files torch would never write.
#[derive(Default)]
struct Pickle(Vec<u8>);

impl Pickle {
    fn new() -> Self {
        Pickle(vec![0x80, 2])
    }
    fn op(mut self, bytes: &[u8]) -> Self {
        self.0.extend_from_slice(bytes);
        self
    }
    fn global(self, module: &str, name: &str) -> Self {
        self.op(format!("c{module}\n{name}\n").as_bytes())
    }
    fn str(mut self, s: &str) -> Self {
        self.0.push(b'X');
        self.0.extend((s.len() as u32).to_le_bytes());
        self.0.extend(s.as_bytes());
        self
    }
    /// Any non-negative integer, as LONG1 (what pickle uses past 2³¹).
    fn int(mut self, v: u64) -> Self {
        self.0.extend([0x8a, 9]);
        self.0.extend(v.to_le_bytes());
        self.0.push(0);
        self
    }
    fn ints(self, vs: &[u64]) -> Self {
        vs.iter().fold(self.op(b"("), |p, &v| p.int(v)).op(b"t")
    }
    fn stop(self) -> Vec<u8> {
        self.op(b".").0
    }
}

/// `OrderedDict({key: _rebuild_tensor_v2(storage, offset, size, stride, False, OrderedDict())})` whose storage
/// `"0"` of `numel` FloatStorage elements comes from a persistent id.
fn state_dict_pickle(key: &str, numel: u64, offset: u64, size: &[u64], stride: &[u64]) -> Vec<u8> {
    view_pickle(key, numel, None, offset, size, stride)
}

/// [`state_dict_pickle`] whose storage is, if `view` is `(offset, numel)`, a legacy storage view of `"0"`.
fn view_pickle(
    key: &str,
    numel: u64,
    view: Option<(u64, u64)>,
    offset: u64,
    size: &[u64],
    stride: &[u64],
) -> Vec<u8> {
    let p = Pickle::new()
        .global("collections", "OrderedDict")
        .op(b")R(")
        .str(key)
        .global("torch._utils", "_rebuild_tensor_v2")
        .op(b"((")
        .str("storage")
        .global("torch", "FloatStorage")
        .str("0")
        .str("cpu")
        .int(numel);
    let p = match view {
        None => p.op(b"N"),
        Some((o, n)) => p.op(b"(").str("view").int(o).int(n).op(b"t"),
    };
    p.op(b"tQ")
        .int(offset)
        .ints(size)
        .ints(stride)
        .op(b"\x89")
        .global("collections", "OrderedDict")
        .op(b")Rt")
        .op(b"Ru")
        .stop()
}

/// A legacy-format file: magic, protocol version, sys_info, `main`, the key list `["0"]`, then storage "0"
/// announced as `count` elements followed by `data`.
fn legacy(main: &[u8], count: u64, data: &[u8]) -> Vec<u8> {
    let mut f = Pickle::new()
        .op(&[0x8a, 10])
        .op(&0x1950A86A20F9469CFC6Cu128.to_le_bytes()[..10])
        .stop();
    f.extend(Pickle::new().op(&[b'M', 0xe9, 0x03]).stop());
    f.extend(Pickle::new().op(b"}").stop());
    f.extend(main);
    f.extend(Pickle::new().op(b"(").str("0").op(b"l").stop());
    f.extend(count.to_le_bytes());
    f.extend(data);
    f
}

/// A zip-format file with `data.pkl` and the given storage records, stored uncompressed as torch does.
fn zip(pkl: &[u8], records: &[(&str, &[u8])]) -> Vec<u8> {
    zip_with(pkl, records, &[], zip::CompressionMethod::Stored)
}

/// [`zip`] with extra entries under `archive/` and any compression.
fn zip_with(
    pkl: &[u8],
    records: &[(&str, &[u8])],
    extra: &[(&str, &[u8])],
    method: zip::CompressionMethod,
) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    w.start_file("archive/data.pkl", opts).unwrap();
    w.write_all(pkl).unwrap();
    let records = records
        .iter()
        .map(|(k, d)| (format!("archive/data/{k}"), d));
    let extra = extra.iter().map(|(k, d)| (format!("archive/{k}"), d));
    for (name, data) in records.chain(extra) {
        w.start_file(name, opts).unwrap();
        w.write_all(data).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn floats(vs: &[f32]) -> Vec<u8> {
    vs.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[test]
fn the_hand_built_files_are_valid() {
    // Guards the builders: without this, every "error" below could come from a broken builder.
    let dir = tempfile::tempdir().unwrap();
    let main = state_dict_pickle("w", 4, 1, &[2], &[2]);
    for (name, bytes) in [
        ("l.pth", legacy(&main, 4, &floats(&[1.0, 2.0, 3.0, 4.0]))),
        (
            "z.pth",
            zip(&main, &[("0", &floats(&[1.0, 2.0, 3.0, 4.0]))]),
        ),
    ] {
        let t = read_pth(&write(dir.path(), name, &bytes)).unwrap();
        assert_eq!(t.len(), 1);
        assert_eq!((t[0].name.as_str(), t[0].shape.as_slice()), ("w", &[2][..]));
        // offset 1, stride 2 over [1, 2, 3, 4] → [2, 4]
        assert_eq!(t[0].data, floats(&[2.0, 4.0]), "{name}");
    }
    assert_no_large_allocation();
}

#[test]
fn a_reserved_safetensors_key_is_refused() {
    // `__metadata__` is the safetensors header's metadata entry: written as a tensor name, it makes a file
    // that Python's safetensors refuses to open.
    let dir = tempfile::tempdir().unwrap();
    let main = state_dict_pickle("__metadata__", 2, 0, &[2], &[1]);
    let data = floats(&[1.0, 2.0]);
    for (name, bytes) in [
        ("l.pth", legacy(&main, 2, &data)),
        ("z.pth", zip(&main, &[("0", &data)])),
    ] {
        let input = write(dir.path(), name, &bytes);
        let output = dir.path().join(format!("{name}.safetensors"));
        let err = convert(&input, &output, &[]).unwrap_err();
        assert!(
            matches!(&err, Error::ReservedKey { path, key } if path == &input && key == "__metadata__"),
            "{name}: {err}"
        );
        assert!(err.is_bad_input(), "{err}");
        let text = err.to_string();
        assert!(
            text.contains(name) && text.contains("\"__metadata__\" is reserved"),
            "{text}"
        );
        assert!(!output.exists(), "{name}: nothing written");
        // Dropping the key converts the rest (here: nothing).
        let summary = convert(&input, &output, &["__metadata__".to_string()]).unwrap();
        assert_eq!((summary.written, summary.dropped.len()), (0, 1));
    }
}

#[test]
fn forbidden_globals_are_named_and_never_run() {
    let dir = tempfile::tempdir().unwrap();
    let marker = dir.path().join("pwned");
    let cmd = format!("touch {}", marker.display());
    let system = Pickle::new()
        .global("posix", "system")
        .op(b"(")
        .str(&cmd)
        .op(b"tR")
        .stop();
    let eval = Pickle::new()
        .op(&[0x8c, 8])
        .op(b"builtins")
        .op(&[0x8c, 4])
        .op(b"eval")
        .op(&[0x93])
        .stop();
    for (name, bytes, want) in [
        (
            "legacy_system.pth",
            legacy(&system, 0, &[]),
            ("posix", "system"),
        ),
        ("zip_system.pth", zip(&system, &[]), ("posix", "system")),
        ("zip_eval.pth", zip(&eval, &[]), ("builtins", "eval")),
        ("bare_eval.pth", eval.clone(), ("builtins", "eval")),
    ] {
        let path = write(dir.path(), name, &bytes);
        match read_pth(&path) {
            Err(e @ Error::ForbiddenGlobal { .. }) => {
                let Error::ForbiddenGlobal {
                    module, name: n, ..
                } = &e
                else {
                    unreachable!()
                };
                assert_eq!((module.as_str(), n.as_str()), want, "{name}");
                let msg = e.to_string();
                assert!(
                    msg.contains(name) && msg.contains(&format!("{}.{}", want.0, want.1)),
                    "{msg}"
                );
            }
            other => panic!("{name}: expected ForbiddenGlobal, got {other:?}"),
        }
    }
    assert!(!marker.exists(), "the pickle's command ran");
    assert_no_large_allocation();
}

#[test]
fn huge_legacy_element_count_is_refused_without_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let huge = 1u64 << 60;
    let main = state_dict_pickle("w", huge, 0, &[4], &[1]);
    let path = write(
        dir.path(),
        "huge.pth",
        &legacy(&main, huge, &floats(&[1.0; 4])),
    );
    let err = read_pth(&path).unwrap_err();
    assert!(matches!(err, Error::Storage { .. }), "{err}");
    assert!(err.to_string().contains("only 16 bytes remain"), "{err}");

    // The count in the data section must agree with the pickle.
    let main = state_dict_pickle("w", 4, 0, &[4], &[1]);
    let path = write(
        dir.path(),
        "mismatch.pth",
        &legacy(&main, 1 << 40, &floats(&[1.0; 4])),
    );
    let err = read_pth(&path).unwrap_err().to_string();
    assert!(
        err.contains("differs from the 4 the pickle declares"),
        "{err}"
    );
    assert_no_large_allocation();
}

#[test]
fn huge_zip_storage_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let main = state_dict_pickle("w", 1 << 60, 0, &[4], &[1]);
    let path = write(
        dir.path(),
        "huge.pth",
        &zip(&main, &[("0", &floats(&[1.0; 4]))]),
    );
    let err = read_pth(&path).unwrap_err().to_string();
    assert!(err.contains("holds 16 bytes"), "{err}");
    let main = state_dict_pickle("w", 4, 0, &[4], &[1]);
    let path = write(dir.path(), "missing.pth", &zip(&main, &[]));
    let err = read_pth(&path).unwrap_err().to_string();
    assert!(err.contains("archive/data/0 is missing"), "{err}");
    assert_no_large_allocation();
}

#[test]
fn out_of_bounds_views_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for (size, stride, offset) in [
        (&[5u64][..], &[1u64][..], 0u64), // one element too many
        (&[2], &[1], 3),                  // offset pushes the last element out
        (&[2, 2], &[3, 1], 0),            // stride reaches element 4
        (&[1 << 62, 1 << 62], &[1, 1], 0),
    ] {
        let main = state_dict_pickle("w", 4, offset, size, stride);
        let path = write(dir.path(), "oob.pth", &legacy(&main, 4, &floats(&[1.0; 4])));
        let err = read_pth(&path).unwrap_err();
        assert!(
            matches!(&err, Error::Structure { key, .. } if key == "w"),
            "{size:?} {stride:?}: {err}"
        );
    }
    assert_no_large_allocation();
}

#[test]
fn expansion_bomb_is_refused() {
    // One float viewed with stride 0 as 2²⁰ × 2²⁰ elements would be 4 TiB.
    let dir = tempfile::tempdir().unwrap();
    let main = state_dict_pickle("w", 1, 0, &[1 << 20, 1 << 20], &[0, 0]);
    let path = write(dir.path(), "bomb.pth", &legacy(&main, 1, &floats(&[1.0])));
    let err = read_pth(&path).unwrap_err().to_string();
    assert!(err.contains("are allowed for this file"), "{err}");
    assert_no_large_allocation();
}

#[test]
fn structures_that_are_not_state_dicts() {
    let dir = tempfile::tempdir().unwrap();
    // d = {}; d["a"] = d — a cycle; and 200 000 nested 1-tuples, which a recursive reader would overflow on.
    let cycle = Pickle::new().op(b"}q\x00").str("a").op(b"h\x00s").stop();
    let deep = Pickle::new().op(b"N").op(&[0x85; 200_000]).stop();
    let list = Pickle::new().op(b"]").stop();
    let int_value = Pickle::new().op(b"}").str("epoch").op(b"K\x03s").stop();
    for (name, main, needle) in [
        ("cycle", cycle, "nested more than"),
        ("deep", deep, "a tuple, expected a dict"),
        ("list", list, "a list, expected a dict"),
        ("int", int_value, "\"epoch\": a int, not a tensor"),
    ] {
        let path = write(dir.path(), "s.pth", &legacy(&main, 0, &[]));
        let err = read_pth(&path).unwrap_err().to_string();
        assert!(err.contains(needle), "{name}: {err}");
    }
    assert_no_large_allocation();
}

#[test]
fn empty_and_unknown_files() {
    let dir = tempfile::tempdir().unwrap();
    let err = read_pth(&write(dir.path(), "empty.pth", b""))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("empty.pth") && err.contains("empty file"),
        "{err}"
    );
    let err = read_pth(&write(dir.path(), "text.pth", b"hello"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("not a torch checkpoint"), "{err}");
    let err = read_pth(&dir.path().join("absent.pth"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("absent.pth") && err.contains("opening"),
        "{err}"
    );
    // A plain pickle of an int is no legacy checkpoint.
    let err = read_pth(&write(
        dir.path(),
        "int.pth",
        &Pickle::new().op(b"K\x07").stop(),
    ))
    .unwrap_err();
    assert!(err.to_string().contains("magic number"), "{err}");
    assert_no_large_allocation();
}

/// Deterministic pseudo-random bytes (64-bit LCG, Knuth's constants).
fn lcg_bytes(seed: u64, n: usize) -> Vec<u8> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 56) as u8
        })
        .collect()
}

#[test]
fn random_bytes_are_errors() {
    for seed in 0..200u64 {
        let mut bytes = lcg_bytes(seed, 64 + (seed as usize * 37) % 2000);
        // Steer a third of them past format detection into each reader.
        match seed % 3 {
            0 => bytes[0] = 0x80,
            1 => bytes[..4].copy_from_slice(b"PK\x03\x04"),
            _ => {}
        }
        assert!(
            read_pth_bytes(Path::new("random.pth"), &bytes).is_err(),
            "seed {seed}"
        );
    }
    assert_no_large_allocation();
}

#[test]
fn every_truncation_of_the_fixtures_is_an_error() {
    for name in ["small_legacy.pth", "small_zip.pth"] {
        let bytes = std::fs::read(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("fixtures")
                .join(name),
        )
        .unwrap();
        for len in 0..bytes.len() {
            assert!(
                read_pth_bytes(Path::new(name), &bytes[..len]).is_err(),
                "{name} cut at {len}"
            );
        }
    }
    assert_no_large_allocation();
}

#[test]
fn flipped_bytes_never_panic() {
    // Ok is allowed (a flipped data byte is still a valid file); a panic fails the test.
    for name in ["small_legacy.pth", "small_zip.pth"] {
        let bytes = std::fs::read(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("fixtures")
                .join(name),
        )
        .unwrap();
        let mut errors = 0;
        for i in 0..bytes.len() {
            let mut b = bytes.clone();
            b[i] ^= 0xff;
            errors += usize::from(read_pth_bytes(Path::new(name), &b).is_err());
        }
        assert!(errors > 0, "{name}: no flip was detected");
    }
    assert_no_large_allocation();
}

#[test]
fn python2_byte_string_keys_are_read() {
    // SHORT_BINSTRING ('U'), as Python 2 pickled `str` keys, instead of BINUNICODE.
    let main = state_dict_pickle("w", 4, 0, &[4], &[1]);
    let needle = [b'X', 1, 0, 0, 0, b'w'];
    let at = main.windows(6).position(|w| w == needle).unwrap();
    let mut py2 = main[..at].to_vec();
    py2.extend([b'U', 1, b'w']);
    py2.extend(&main[at + 6..]);
    let (t, _) =
        read_pth_bytes(Path::new("py2.pth"), &legacy(&py2, 4, &floats(&[1.0; 4]))).unwrap();
    assert_eq!(t[0].name, "w");
    assert_no_large_allocation();
}

#[test]
fn big_endian_and_deflated_zip_archives() {
    let main = state_dict_pickle("w", 2, 0, &[2], &[1]);
    let be: Vec<u8> = [1.5f32, -2.0]
        .iter()
        .flat_map(|v| v.to_be_bytes())
        .collect();
    let big = zip_with(
        &main,
        &[("0", &be)],
        &[("byteorder", b"big")],
        zip::CompressionMethod::Stored,
    );
    let (t, _) = read_pth_bytes(Path::new("big.pth"), &big).unwrap();
    assert_eq!(t[0].data, floats(&[1.5, -2.0]));
    let le = floats(&[1.5, -2.0]);
    let deflated = zip_with(
        &main,
        &[("0", &le)],
        &[("byteorder", b"little")],
        zip::CompressionMethod::Deflated,
    );
    let (t, _) = read_pth_bytes(Path::new("deflated.pth"), &deflated).unwrap();
    assert_eq!(t[0].data, le);
    let odd = zip_with(
        &main,
        &[("0", &le)],
        &[("byteorder", b"middle")],
        zip::CompressionMethod::Stored,
    );
    let err = read_pth_bytes(Path::new("odd.pth"), &odd)
        .unwrap_err()
        .to_string();
    assert!(err.contains("not little or big"), "{err}");
    assert_no_large_allocation();
}

#[test]
fn legacy_storage_views() {
    // Storage "0" holds [1, 2, 3, 4, 5, 6]; the view starts at element 2 and has 3 elements ([3, 4, 5]); the
    // tensor takes 2 elements from offset 1 of the view: [4, 5].
    let data = floats(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    let main = view_pickle("w", 6, Some((2, 3)), 1, &[2], &[1]);
    let (t, _) = read_pth_bytes(Path::new("view.pth"), &legacy(&main, 6, &data)).unwrap();
    assert_eq!(t[0].data, floats(&[4.0, 5.0]));
    // Three elements from offset 1 would leave the view even though the storage has them.
    let main = view_pickle("w", 6, Some((2, 3)), 1, &[3], &[1]);
    let err = read_pth_bytes(Path::new("view.pth"), &legacy(&main, 6, &data)).unwrap_err();
    assert!(matches!(err, Error::Structure { .. }), "{err}");
    // A view that leaves its storage.
    let main = view_pickle("w", 6, Some((5, 3)), 0, &[1], &[1]);
    let err = read_pth_bytes(Path::new("view.pth"), &legacy(&main, 6, &data))
        .unwrap_err()
        .to_string();
    assert!(err.contains("lies outside storage"), "{err}");
    assert_no_large_allocation();
}
