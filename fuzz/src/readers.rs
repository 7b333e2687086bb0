//! The readers the fuzz targets drive, each with the invariants its result must satisfy and the memory it may
//! use. The stable test `tests/fuzz_regressions.rs` includes this same file, so CI replays the committed corpus
//! through exactly what the fuzzer ran, without nightly.
//!
//! Memory is measured by [`Counting`], a global allocator that tracks the live heap; a reader may at no point
//! hold more than [`allowed_bytes`] for its input.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Every fuzz target, by the name of its binary in `fuzz/fuzz_targets/` and its corpus folder.
pub const TARGETS: [&str; 14] = [
    "pth",
    "mapfile",
    "features",
    "table",
    "cold_name",
    "places_lst",
    "ros1_bag",
    "mcap",
    "tum_trajectory",
    "kitti_poses",
    "asl_csv",
    "euroc_list",
    "mcap_prefix",
    "raw_image",
];

/// Bytes the heap may grow by while `target` reads an input of `len` bytes: 64 × the input plus a constant.
///
/// The factor is what parsing costs where the text is densest: a pickle opcode byte can become a 32-byte
/// arena value, a three-byte CSV column name about 130 bytes of parsed header. A `.pth` may also expand (a
/// storage shared by two tensors is copied into each) within the reader's own budget of 8 × the file + 1 MiB,
/// hence its larger constant.
///
/// A bag's chunks are decompressed whole, and a compressed chunk can be far smaller than what it holds: the bag
/// targets may grow by 1024 × the input plus 4 MiB, plus twice the reader's chunk limit (a chunk, and a message
/// copied out of it). The fuzz build's chunk limit is 1 MiB (see `topomap_robot::CHUNK_LIMIT`).
pub fn allowed_bytes(target: &str, len: usize) -> usize {
    let chunk = usize::try_from(topomap_robot::CHUNK_LIMIT).unwrap_or(usize::MAX);
    let (factor, slack) = match target {
        "pth" => (64, 2 << 20),
        "ros1_bag" | "mcap" | "mcap_prefix" => (1024, (4 << 20) + 2 * chunk),
        _ => (64, 256 << 10),
    };
    len.saturating_mul(factor).saturating_add(slack)
}

/// Writes `data` to a file named `name` (a path, its folders made) in a folder of this process's own, for the
/// readers that take a path.
fn as_file(name: &str, data: &[u8]) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("topomap-fuzz-{}", std::process::id()));
    let path = dir.join(name);
    std::fs::create_dir_all(path.parent().unwrap_or(&dir)).expect("a temporary folder");
    std::fs::write(&path, data).expect("a temporary file");
    path
}

/// Reads every frame of a recording, checking what each one holds.
fn read_recording(path: &Path) {
    let opts = topomap_robot::Options {
        skip_bad: true,
        ..Default::default()
    };
    let _ = topomap_robot::describe(path, &opts);
    if let Ok(frames) = topomap_robot::open(path, &opts) {
        for frame in frames.flatten() {
            assert!(
                frame.stamp.is_finite() && frame.yaw.is_finite(),
                "{}",
                frame.name
            );
            assert!(
                frame.position.iter().all(|v| v.is_finite()),
                "{}",
                frame.name
            );
        }
    }
}

/// Runs `target`'s reader on `data`, panicking if a result breaks the reader's invariants or the heap grows
/// beyond [`allowed_bytes`]. Errors are fine (most inputs are bad); panics, hangs and memory are not.
pub fn run(target: &str, data: &[u8]) {
    let ((), peak) = peak_heap(|| read(target, data));
    let allowed = allowed_bytes(target, data.len());
    assert!(
        peak <= allowed,
        "{target}: reading {} bytes grew the heap by {peak} bytes, more than the {allowed} allowed",
        data.len()
    );
}

fn read(target: &str, data: &[u8]) {
    match target {
        "pth" => {
            if let Ok((tensors, _)) = topomap_weights::read_pth_bytes(Path::new("fuzz.pth"), data) {
                for t in &tensors {
                    let numel: usize = t.shape.iter().product();
                    assert_eq!(t.data.len(), numel * t.dtype.size(), "tensor {}", t.name);
                }
            }
        }
        "mapfile" => {
            if let Ok(map) = topomap_io::mapfile::from_bytes(data) {
                // What was read writes back to a file that reads back to the same bytes.
                let bytes = topomap_io::mapfile::to_bytes(&map).expect("a map read serializes");
                let again = topomap_io::mapfile::from_bytes(&bytes).expect("a written map reads");
                let again = topomap_io::mapfile::to_bytes(&again).expect("serializes");
                assert!(bytes == again, "map file round trip changed the bytes");
            }
        }
        "features" => {
            if let Ok(f) = topomap_io::features::from_bytes(Path::new("fuzz.safetensors"), data) {
                check_frames(&f);
            }
        }
        "table" => {
            if let Ok(f) = topomap_io::frames::read_table_from(Path::new("fuzz.csv"), data) {
                check_frames(&f);
            }
        }
        "cold_name" => {
            if let Ok(name) = std::str::from_utf8(data) {
                if let Some((t, x, y, a)) = topomap_io::dataset::parse_cold_name(name) {
                    assert!([t, x, y, a].iter().all(|v| v.is_finite()), "{name:?}");
                }
            }
        }
        "places_lst" => {
            if let Ok(text) = std::str::from_utf8(data) {
                let path = Path::new("places.lst");
                if let Ok(rooms) = topomap_io::dataset::parse_places_lst(path, text) {
                    for (name, room) in &rooms {
                        for field in [name, room] {
                            assert!(!field.is_empty() && !field.contains(char::is_whitespace));
                        }
                    }
                }
            }
        }
        "ros1_bag" => read_recording(&as_file("fuzz.bag", data)),
        "mcap" => read_recording(&as_file("fuzz.mcap", data)),
        "tum_trajectory" => {
            if let Ok(t) = topomap_robot::read_tum_trajectory(&as_file("fuzz.txt", data)) {
                check_trajectory(&t);
            }
        }
        "kitti_poses" => {
            let times: Vec<f64> = (0..64).map(|k| 0.1 * f64::from(k)).collect();
            if let Ok(t) = topomap_robot::read_kitti_poses(&as_file("poses.txt", data), &times) {
                check_trajectory(&t);
            }
        }
        "asl_csv" => {
            if let Ok(t) = topomap_robot::read_trajectory(&as_file("data.csv", data)) {
                check_trajectory(&t);
            }
        }
        "euroc_list" => {
            // `data` as an EuRoC sequence's cam0/data.csv, beside a ground truth of two samples.
            let list = as_file("euroc/mav0/cam0/data.csv", data);
            let gt = as_file(
                "euroc/mav0/state_groundtruth_estimate0/data.csv",
                b"#t\n0,0,0,0,1,0,0,0\n4000000000000000000,1,2,3,0,0,0,1\n",
            );
            let root = list.ancestors().nth(3).expect("the sequence folder");
            read_recording(root);
            let _ = std::fs::remove_file(gt);
        }
        "mcap_prefix" => mcap_prefix(data),
        "raw_image" => raw_image(data),
        other => panic!("no fuzz target {other:?}; the targets are {TARGETS:?}"),
    }
}

/// Truncated-file recovery: `data` is a 4-byte cut and an MCAP file. Whatever the file, its prefix reads as a
/// recording does (no panic, bounded memory); and a file read whole without damage, cut short, reads with the
/// damage named, at or before the cut.
fn mcap_prefix(data: &[u8]) {
    let Some((cut, file)) = data.split_first_chunk::<4>() else {
        return;
    };
    let cut = u32::from_le_bytes(*cut) as usize % (file.len() + 1);
    let whole = as_file("whole.mcap", file);
    let opts = topomap_robot::Options::default();
    let intact = topomap_robot::describe(&whole, &opts).is_ok_and(|i| i.damage.is_empty());
    let prefix = as_file("prefix.mcap", &file[..cut]);
    read_recording(&prefix);
    if intact && cut < file.len() {
        let info = topomap_robot::describe(&prefix, &opts)
            .unwrap_or_else(|e| panic!("a prefix of {cut} bytes of a readable file: {e}"));
        let first = info.damage.first().expect("a prefix is damaged");
        assert!(first.offset.is_some_and(|o| o <= cut as u64), "{first}");
    }
}

/// The encodings `raw_image` picks from by its first byte.
const RAW_ENCODINGS: [&str; 16] = [
    "rgb8",
    "mono8",
    "rgb16",
    "bgra16",
    "mono16",
    "bayer_rggb8",
    "bayer_bggr8",
    "bayer_gbrg8",
    "bayer_grbg8",
    "bayer_rggb16",
    "bayer_grbg16",
    "yuv422",
    "yuyv",
    "16UC1",
    "32FC1",
    "bgr8",
];

/// A raw image's pixels (demosaic and YUV included): `data` is an encoding, width, height and byte order (a byte
/// each) and the pixel bytes, rows of equal length. What decodes has its size's pixels.
fn raw_image(data: &[u8]) {
    let Some((head, pixels)) = data.split_first_chunk::<4>() else {
        return;
    };
    let encoding = RAW_ENCODINGS[usize::from(head[0]) % RAW_ENCODINGS.len()];
    let (w, h) = (u32::from(head[1]), u32::from(head[2]));
    let step = (pixels.len() as u32).checked_div(h).unwrap_or(0);
    if let Ok(img) = topomap_robot::raw_to_rgb(encoding, w, h, head[3] & 1 == 1, step, pixels) {
        assert_eq!((img.width(), img.height()), (w, h), "{encoding}");
        assert_eq!(img.as_raw().len(), (w * h * 3) as usize, "{encoding}");
    }
}

fn check_trajectory(t: &topomap_robot::Trajectory) {
    for s in t.samples() {
        assert!(
            s.stamp.is_finite() && s.position.iter().all(|v| v.is_finite()),
            "{s:?}"
        );
    }
    if let (Some(first), Some(last)) = (t.samples().first(), t.samples().last()) {
        if let Ok((p, yaw)) = t.interpolate(0.5 * (first.stamp + last.stamp), f64::INFINITY) {
            assert!(p.iter().all(|v| v.is_finite()) && yaw.is_finite());
        }
    }
}

fn check_frames(f: &topomap_io::frames::Frames) {
    let n = f.len();
    assert!(n > 0, "frames without rows");
    assert!(
        (2..=3).contains(&f.position_dims),
        "{} position dims",
        f.position_dims
    );
    assert_eq!(f.positions.len(), n * f.position_dims);
    assert_eq!(f.features.len(), n * f.feature_dims);
    assert!(f.labels.values().all(|col| col.len() == n));
    assert!(f.positions.iter().all(|v| v.is_finite()));
    assert!(f.features.iter().all(|v| v.is_finite()));
}

/// The global allocator of the fuzz targets and of the replay test: the system allocator, counting live bytes.
pub struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grew(bytes: usize) {
    let live = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
    PEAK.fetch_max(live, Ordering::Relaxed);
}

// SAFETY: every call is forwarded unchanged to `System`; the counters only observe sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc` is passed on.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as for `alloc`.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for `alloc`.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            // Counted as the new block arriving before the old one leaves, as a moving realloc does.
            grew(new_size);
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }
}

/// Runs `f` and returns its result with the most the live heap grew meanwhile. Only meaningful when nothing
/// else allocates at the same time (the fuzzer is single-threaded; the replay test runs one reader at a time).
pub fn peak_heap<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let r = f();
    (r, PEAK.load(Ordering::Relaxed).saturating_sub(base))
}
