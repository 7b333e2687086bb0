//! Inputs that demand memory or block, made in the test, and a run of the binary that measures what it took: its
//! peak resident memory and whether it ended in time.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use super::Run;

/// A run of `topomap` and the most memory it held at once.
pub struct Measured {
    pub run: Run,
    /// Peak resident set size in MiB (`ru_maxrss` of the child alone, from `wait4`).
    pub peak_mib: u64,
}

/// The environment variable under which a test binary's `measure_launcher` test runs one measured child: it
/// names a folder holding the arguments, where the launcher writes the child's output and peak memory.
pub const LAUNCH: &str = "TOPOMAP_TEST_MEASURE";

/// Runs `topomap args`, killing it after `limit` (a hang fails the test instead of stalling it).
///
/// `ru_maxrss` outlives `exec`: a child spawned from this test process (`vfork`, or `fork`, then `exec`) starts
/// with this process's peak, which the other tests' work makes hundreds of MiB. So the binary is run from a fresh
/// copy of the test binary (the calling binary's `measure_launcher` test, a few MiB), which reports the child's
/// own `ru_maxrss` from `wait4`.
pub fn run_measured(args: &[&str], limit: Duration) -> Measured {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut spec = format!("{}\n", limit.as_millis());
    for arg in args {
        assert!(!arg.contains('\n'), "an argument with a newline: {arg:?}");
        spec.push_str(arg);
        spec.push('\n');
    }
    std::fs::write(dir.path().join("args"), spec).expect("writing the arguments");
    let launcher = Command::new(std::env::current_exe().expect("the test binary"))
        .args(["measure_launcher", "--exact", "--test-threads=1", "--quiet"])
        .env(LAUNCH, dir.path())
        .stdin(Stdio::null())
        .output()
        .expect("run the launcher");
    let read = |name: &str| std::fs::read_to_string(dir.path().join(name)).unwrap_or_default();
    let result = read("result");
    let mut words = result.split_whitespace();
    let (Some(code), Some(peak_kib)) = (words.next(), words.next()) else {
        panic!(
            "the launcher of topomap {args:?} reported nothing: {}{}",
            String::from_utf8_lossy(&launcher.stdout),
            String::from_utf8_lossy(&launcher.stderr)
        );
    };
    if code == "hang" {
        panic!("topomap {args:?} still ran after {limit:?}");
    }
    Measured {
        run: Run {
            code: code.parse().expect("an exit code"),
            stdout: read("stdout"),
            stderr: read("stderr"),
        },
        // Linux reports kilobytes.
        peak_mib: peak_kib.parse::<u64>().expect("a size") / 1024,
    }
}

/// The launcher's work, when [`LAUNCH`] is set (else nothing): runs `topomap` on the arguments its folder holds,
/// its output to files, and writes `CODE PEAK_KIB` (or `hang` after the time limit) to the folder's `result`.
// The child is reaped by `wait4` (for its resource usage), which clippy does not see.
#[allow(clippy::zombie_processes)]
pub fn launch_if_asked() {
    let Some(dir) = std::env::var_os(LAUNCH) else {
        return;
    };
    let dir = Path::new(&dir);
    let spec = std::fs::read_to_string(dir.join("args")).expect("the arguments");
    let mut lines = spec.lines();
    let limit = Duration::from_millis(
        lines
            .next()
            .expect("a limit")
            .parse()
            .expect("milliseconds"),
    );
    let file = |name: &str| std::fs::File::create(dir.join(name)).expect("an output file");
    let child = Command::new(env!("CARGO_BIN_EXE_topomap"))
        .args(lines)
        .stdin(Stdio::null())
        .stdout(file("stdout"))
        .stderr(file("stderr"))
        .spawn()
        .expect("run topomap");
    let pid = child.id() as libc::pid_t;
    let start = Instant::now();
    let mut status = 0;
    // SAFETY: an all-zero `rusage` is a valid value of the plain C struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let result = loop {
        // SAFETY: `pid` is our own child, not yet reaped (std's `Child` is never waited on); `status` and
        // `usage` are valid for writes.
        let done = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        assert!(done >= 0, "wait4: {}", std::io::Error::last_os_error());
        if done == pid {
            let code = if libc::WIFEXITED(status) {
                libc::WEXITSTATUS(status)
            } else {
                -1
            };
            break format!("{code} {}", usage.ru_maxrss);
        }
        if start.elapsed() > limit {
            // SAFETY: signalling our own unreaped child.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            // SAFETY: as above; blocks until the killed child is reaped.
            unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
            break "hang".to_string();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    std::fs::write(dir.join("result"), result).expect("writing the result");
}

/// The MCAP file magic.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

fn mcap_record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.extend((body.len() as u64).to_le_bytes());
    out.extend(body);
}

fn mcap_string(out: &mut Vec<u8>, s: &str) {
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

/// An MCAP file of one chunk holding `compressed` (`compression` "zstd" or "lz4") that declares `declared`
/// bytes uncompressed; header, data end and footer as writers make them, no summary.
pub fn mcap_with_chunk(compression: &str, compressed: &[u8], declared: u64) -> Vec<u8> {
    let mut out = MCAP_MAGIC.to_vec();
    let mut header = Vec::new();
    mcap_string(&mut header, "ros2");
    mcap_string(&mut header, "topomap test");
    mcap_record(&mut out, 0x01, &header);
    let mut chunk = Vec::new();
    chunk.extend(0u64.to_le_bytes()); // message start time
    chunk.extend(0u64.to_le_bytes()); // message end time
    chunk.extend(declared.to_le_bytes());
    chunk.extend(0u32.to_le_bytes()); // no CRC
    mcap_string(&mut chunk, compression);
    chunk.extend((compressed.len() as u64).to_le_bytes());
    chunk.extend(compressed);
    mcap_record(&mut out, 0x06, &chunk);
    mcap_record(&mut out, 0x0F, &0u32.to_le_bytes()); // data end, no CRC
    let mut footer = Vec::new();
    footer.extend(0u64.to_le_bytes()); // no summary
    footer.extend(0u64.to_le_bytes());
    footer.extend(0u32.to_le_bytes());
    mcap_record(&mut out, 0x02, &footer);
    out.extend(MCAP_MAGIC);
    out
}

fn ros1_record(out: &mut Vec<u8>, fields: &[(&str, &[u8])], data: &[u8]) {
    let mut header = Vec::new();
    for (name, value) in fields {
        header.extend(((name.len() + 1 + value.len()) as u32).to_le_bytes());
        header.extend(name.as_bytes());
        header.push(b'=');
        header.extend(*value);
    }
    out.extend((header.len() as u32).to_le_bytes());
    out.extend(header);
    out.extend((data.len() as u32).to_le_bytes());
    out.extend(data);
}

/// A ROS 1 bag (format 2.0, not closed: no index) of one chunk holding `compressed` (`compression` "bz2" or
/// "lz4") that declares `declared` bytes uncompressed.
pub fn ros1_with_chunk(compression: &str, compressed: &[u8], declared: u32) -> Vec<u8> {
    let mut out = b"#ROSBAG V2.0\n".to_vec();
    ros1_record(
        &mut out,
        &[
            ("op", &[0x03]),
            ("index_pos", &0u64.to_le_bytes()),
            ("conn_count", &0u32.to_le_bytes()),
            ("chunk_count", &0u32.to_le_bytes()),
        ],
        &[b' '; 16],
    );
    ros1_record(
        &mut out,
        &[
            ("op", &[0x05]),
            ("compression", compression.as_bytes()),
            ("size", &declared.to_le_bytes()),
        ],
        compressed,
    );
    out
}

/// `len` zero bytes compressed by zstd (about 10000 : 1), streamed: the zeros are never held whole.
pub fn zstd_zeros(len: u64) -> Vec<u8> {
    let mut enc = zstd::stream::write::Encoder::new(Vec::new(), 3).expect("zstd encoder");
    enc.set_pledged_src_size(Some(len)).expect("pledged size");
    write_zeros(&mut enc, len);
    enc.finish().expect("zstd")
}

/// `len` zero bytes compressed by bzip2, streamed.
pub fn bz2_zeros(len: u64) -> Vec<u8> {
    let mut enc = bzip2::write::BzEncoder::new(Vec::new(), bzip2::Compression::best());
    write_zeros(&mut enc, len);
    enc.finish().expect("bz2")
}

/// `len` zero bytes as an LZ4 frame, streamed.
pub fn lz4_zeros(len: u64) -> Vec<u8> {
    let mut enc = lz4::EncoderBuilder::new()
        .build(Vec::new())
        .expect("lz4 encoder");
    write_zeros(&mut enc, len);
    let (out, result) = enc.finish();
    result.expect("lz4");
    out
}

fn write_zeros(w: &mut impl std::io::Write, mut len: u64) {
    let zeros = vec![0u8; 1 << 20];
    while len > 0 {
        let n = len.min(zeros.len() as u64) as usize;
        w.write_all(&zeros[..n]).expect("compressing to memory");
        len -= n as u64;
    }
}

/// Makes a FIFO at `path`.
pub fn mkfifo(path: &Path) {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).expect("no NUL in a temp path");
    // SAFETY: `c` is a valid NUL-terminated path.
    let rc = unsafe { libc::mkfifo(c.as_ptr(), 0o644) };
    assert_eq!(rc, 0, "mkfifo: {}", std::io::Error::last_os_error());
}
