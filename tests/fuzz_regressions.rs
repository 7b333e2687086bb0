//! The fuzz corpus on the stable toolchain: every committed seed (`fuzz/seeds/T`) and crasher
//! (`fuzz/regressions/T`) goes through the same reader, invariants and heap bound as the fuzz target `T`
//! (`fuzz/src/readers.rs`, included here), and each crasher the fuzzer found has a test saying what the reader
//! now answers instead.

#[path = "../fuzz/src/readers.rs"]
mod readers;

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

#[global_allocator]
static HEAP: readers::Counting = readers::Counting;

/// The heap is measured process-wide, so the tests of this binary read one input at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

/// The files of `fuzz/KIND/TARGET`, sorted.
fn inputs(kind: &str, target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = fuzz_dir().join(kind).join(target);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries.map(|e| e.unwrap().path()).collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect()
}

#[test]
fn the_heap_counter_sees_allocations() {
    let _one = one_at_a_time();
    // The counter is process-wide: a free on another thread during the measurement (the test harness's) can
    // hide a few KiB, so the best of three tries is the measurement.
    let peak = (0..3)
        .map(|_| {
            let (v, peak) = readers::peak_heap(|| vec![7u8; 1 << 20]);
            assert_eq!(v.len(), 1 << 20);
            peak
        })
        .max()
        .unwrap();
    assert!(peak >= 1 << 20, "a 1 MiB vector counted as {peak} bytes");
}

#[test]
fn every_target_has_seeds_and_they_replay_cleanly() {
    let _one = one_at_a_time();
    for target in readers::TARGETS {
        let seeds = inputs("seeds", target);
        assert!(!seeds.is_empty(), "no seeds for fuzz target {target}");
        for (path, bytes) in seeds.iter().chain(&inputs("regressions", target)) {
            eprintln!("{target}: {}", path.display());
            readers::run(target, bytes);
        }
    }
}

/// A legacy (pre-1.6) `torch.save` file: the magic number, protocol 1001, an empty sys_info, `main` (a pickle
/// whose persistent ids name storages), the list of storage keys and each storage's element count and bytes.
fn legacy_pth(main: &[u8], storages: &[(&str, &[f32])]) -> Vec<u8> {
    // LONG1 of torch's magic number 0x1950a86a20f9469cfc6c, little-endian.
    let mut out = vec![0x80, 2, 0x8a, 10];
    out.extend([
        0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19, b'.',
    ]);
    out.extend([0x80, 2, b'M', 0xe9, 0x03, b'.']); // BININT2 1001
    out.extend([0x80, 2, b'}', b'.']);
    out.extend(main);
    out.extend([0x80, 2, b']', b'(']);
    for (key, _) in storages {
        out.extend(short_str(key));
    }
    out.extend([b'e', b'.']);
    for (_, values) in storages {
        out.extend((values.len() as u64).to_le_bytes());
        out.extend(values.iter().flat_map(|v| v.to_le_bytes()));
    }
    out
}

/// SHORT_BINUNICODE `s`.
fn short_str(s: &str) -> Vec<u8> {
    let mut out = vec![0x8c, u8::try_from(s.len()).unwrap()];
    out.extend(s.as_bytes());
    out
}

/// `_rebuild_tensor_v2(<storage "0" of one f32>, 0, size, size)` where `size` is a tuple of `rank` ones, the
/// tensor left on the stack. Memo: 1 the size tuple, 2 the tensor, 3 the rebuild function, 4 the storage.
fn one_element_tensor(rank: usize) -> Vec<u8> {
    let mut p = b"ctorch._utils\n_rebuild_tensor_v2\nq\x03(".to_vec();
    p.push(b'(');
    p.extend(short_str("storage"));
    p.extend(b"ctorch\nFloatStorage\n");
    p.extend(short_str("0"));
    p.extend(short_str("cpu"));
    p.extend([b'K', 1, b'N', b't', b'Q', b'q', 4, b'K', 0]);
    p.extend([b'(', b'K', 1]);
    p.extend(std::iter::repeat_n(b'2', rank - 1)); // DUP
    p.extend([b't', b'q', 1, b'h', 1, b't', b'R', b'q', 2]);
    p
}

/// Found by review while writing the fuzz targets, then reproduced here: one memoized tensor of rank 1000
/// stored under 2000 keys. Each entry costs 9 bytes of pickle, but the reader copied the tensor's size and
/// stride per entry and its shape per output tensor, and only element bytes counted against its budget: this
/// 21 KB file was read successfully with a 32.5 MB heap. Names and shapes now count against the budget (the
/// file is refused with a 0.15 MB heap).
#[test]
fn a_tensor_repeated_under_many_keys_is_refused_within_the_heap_bound() {
    let mut main = vec![0x80, 2, b'}', b'('];
    main.extend(short_str("k00000"));
    main.extend(one_element_tensor(1000));
    for i in 1..2000 {
        main.extend(short_str(&format!("k{i:05}")));
        main.extend([b'h', 2]);
    }
    main.extend([b'u', b'.']);
    let file = legacy_pth(&main, &[("0", &[1.5])]);
    let _one = one_at_a_time();
    let (result, peak) = readers::peak_heap(|| {
        topomap_weights::read_pth_bytes(Path::new("many.pth"), &file).map(|_| ())
    });
    let err = result.unwrap_err().to_string();
    assert!(
        err.contains("only") && err.contains("are allowed for this file"),
        "{err}"
    );
    let allowed = readers::allowed_bytes("pth", file.len());
    assert!(
        peak <= allowed,
        "{} byte file: heap grew by {peak}, allowed {allowed}",
        file.len()
    );
}

/// The same file with the tensor under two keys is a valid checkpoint: the refusal above is the budget, not
/// the shape of the pickle.
#[test]
fn a_tensor_under_two_keys_reads() {
    let mut main = vec![0x80, 2, b'}', b'('];
    main.extend(short_str("a"));
    main.extend(one_element_tensor(3));
    main.extend(short_str("b"));
    main.extend([b'h', 2, b'u', b'.']);
    let file = legacy_pth(&main, &[("0", &[1.5])]);
    let (tensors, format) = topomap_weights::read_pth_bytes(Path::new("two.pth"), &file).unwrap();
    assert_eq!(format, topomap_weights::PthFormat::Legacy);
    let names: Vec<&str> = tensors.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["a", "b"]);
    for t in &tensors {
        assert_eq!(t.shape, [1, 1, 1]);
        assert_eq!(t.data, 1.5f32.to_le_bytes());
    }
}

/// Found by review: a tensor's size and stride are copied out of their tuples at every rebuild, so rebuilding
/// from one memoized rank-1000 tuple cost 13 bytes of pickle per 16 KB of heap (66.6 MB for this 53 KB file),
/// while the object limit was a fixed 8 million whatever the input's size. Dimensions now count as objects and
/// the limit is one object per byte of input plus 4096 (refused with a 0.5 MB heap).
#[test]
fn rebuilding_from_one_memoized_high_rank_size_hits_the_object_limit() {
    let mut main = vec![0x80, 2, b']', b'('];
    main.extend(one_element_tensor(1000));
    for _ in 0..4000 {
        main.extend([
            b'h', 3, b'(', b'h', 4, b'K', 0, b'h', 1, b'h', 1, b't', b'R',
        ]);
    }
    main.extend([b'e', b'.']);
    let file = legacy_pth(&main, &[("0", &[1.5])]);
    let _one = one_at_a_time();
    let (result, peak) = readers::peak_heap(|| {
        topomap_weights::read_pth_bytes(Path::new("rebuilds.pth"), &file).map(|_| ())
    });
    let err = result.unwrap_err().to_string();
    assert!(err.contains("limit exceeded: more than"), "{err}");
    let allowed = readers::allowed_bytes("pth", file.len());
    assert!(
        peak <= allowed,
        "{} byte file: heap grew by {peak}, allowed {allowed}",
        file.len()
    );
}

/// The worst case for a table's heap that review found: a wide header of two-letter names, each costing three
/// bytes of text but about 130 bytes of parsed header (csv's records, the column map, the feature names).
/// Measured at 30 × the input, inside the bound but close to it.
#[test]
fn a_wide_header_of_short_names_stays_within_the_table_bound() {
    let letters: Vec<char> = ('a'..='z').chain('A'..='Z').chain('0'..='9').collect();
    let mut names = vec!["x".to_string(), "y".to_string()];
    names.extend((0..3000).map(|i| format!("{}{}", letters[i % 62], letters[i / 62])));
    let text = format!(
        "{}\n{}\n",
        names.join(","),
        vec!["0"; names.len()].join(",")
    );
    let _one = one_at_a_time();
    let (frames, peak) = readers::peak_heap(|| {
        topomap_io::frames::read_table_from(Path::new("wide.csv"), text.as_bytes()).unwrap()
    });
    assert_eq!((frames.len(), frames.feature_dims), (1, 3000));
    assert!(
        peak <= readers::allowed_bytes("table", text.len()),
        "{} bytes: heap grew by {peak}",
        text.len()
    );
    assert!(
        peak > 10 * text.len(),
        "the heap counter missed the table: {peak} bytes"
    );
}

/// Decompression bombs (`fuzz/regressions/make_bombs.py`): one chunk of 400 MiB of zeros, zstd in an MCAP
/// (13 KB) and bzip2 in a ROS 1 bag (0.5 KB), with their true size and with a header that says 1 MiB. Each is
/// read past (or refused, without `skip_bad`) growing the heap by no more than the input's plain bound and what the chunk may honestly take: one
/// over the limit is refused before it is decompressed (nothing), an understated one after at most the size it
/// states and the decompressor's own state (bzip2's is 3.7 MB at its 900 k block size, per its manual).
#[test]
fn decompression_bombs_are_refused_within_the_heap_bound_of_their_size() {
    let _one = one_at_a_time();
    const STATED: usize = 1 << 20;
    const BZIP2_STATE: usize = 3_700_000;
    for (target, name, expect, allowed) in [
        ("mcap", "zstd-chunk-of-400mib.mcap", "more than the", 0),
        (
            "mcap",
            "zstd-chunk-understated.mcap",
            "expands past the 1048576 bytes",
            STATED,
        ),
        ("ros1_bag", "bz2-chunk-of-400mib.bag", "more than the", 0),
        (
            "ros1_bag",
            "bz2-chunk-understated.bag",
            "expands past the 1048576 bytes",
            STATED + BZIP2_STATE,
        ),
    ] {
        let path = fuzz_dir().join("regressions").join(target).join(name);
        let len = std::fs::metadata(&path).unwrap().len() as usize;
        // `describe` reads past a chunk it cannot decompress, naming it; `open` without `skip_bad` refuses it.
        let ((damage, err), peak) = readers::peak_heap(|| {
            let opts = topomap_robot::Options::default();
            let info = topomap_robot::describe(&path, &opts).unwrap();
            let damage: Vec<String> = info.damage.iter().map(|d| d.to_string()).collect();
            (damage, topomap_robot::open(&path, &opts).err().unwrap())
        });
        assert!(
            damage.len() == 1 && damage[0].contains(expect),
            "{name}: {damage:?}"
        );
        assert!(err.to_string().contains(expect), "{name}: {err}");
        let bound = 1024 * len + (4 << 20) + allowed;
        assert!(peak <= bound, "{name}: heap grew by {peak}, bound {bound}");
    }
}
