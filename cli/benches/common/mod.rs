//! What the extraction benches share: the seeded JPEGs they run on, and a child's peak memory.

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Command, ExitStatus};

use image::{Rgb, RgbImage};

/// Distinct pictures a bench dataset repeats.
pub const DISTINCT_IMAGES: usize = 16;

/// Default amplitude of [`write_image`]'s noise, in levels either side.
pub const NOISE: u32 = 8;

/// A seeded stand-in for a camera frame, so that JPEG decoding costs what a real frame costs: a
/// shaded room (a gradient), a dozen flat-coloured boxes with hard edges, and sensor noise of up
/// to `noise` levels either side (a power of two), saved at the `image` crate's default quality
/// (75). Decoding cost grows with the noise: a 640×480 frame is a JPEG of about 20 KiB with 4
/// levels, 29 KiB with 8 and 53 KiB with 16.
pub fn write_image(path: &Path, seed: u32, (width, height): (u32, u32), noise: u32) {
    assert!(
        noise.is_power_of_two() && noise <= 64,
        "noise is a power of two up to 64"
    );
    let mut state = u64::from(seed).wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        // xorshift64*
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 32
    };
    let boxes: Vec<([u32; 4], [i32; 3])> = (0..12)
        .map(|_| {
            let (x, y) = (next() as u32 % width, next() as u32 % height);
            let (w, h) = (
                next() as u32 % (width / 3) + 4,
                next() as u32 % (height / 3) + 4,
            );
            let colour = [
                next() as i32 % 256,
                next() as i32 % 256,
                next() as i32 % 256,
            ];
            ([x, y, x + w, y + h], colour)
        })
        .collect();
    let img = RgbImage::from_fn(width, height, |x, y| {
        let shade = (60 + 120 * x / width + 60 * y / height) as i32;
        let mut px = [shade, shade - 10, shade - 25];
        if let Some((_, colour)) = boxes
            .iter()
            .rev()
            .find(|([x0, y0, x1, y1], _)| (*x0..*x1).contains(&x) && (*y0..*y1).contains(&y))
        {
            px = *colour;
        }
        let jitter = |k: u32| {
            let h = (x.wrapping_mul(73_856_093)
                ^ y.wrapping_mul(19_349_663)
                ^ (seed + k).wrapping_mul(83_492_791))
            .wrapping_mul(2_654_435_761);
            (h >> (32 - 1 - noise.trailing_zeros())) as i32 - noise as i32
        };
        Rgb([0, 1, 2].map(|c| (px[c as usize] + jitter(c)).clamp(0, 255) as u8))
    });
    img.save(path).expect("write a benchmark image");
}

/// Deterministic random GoogLeNet weights (`topomap weights random --seed 0`) in `dir`.
#[allow(dead_code)]
pub fn random_weights(exe: &str, dir: &Path) -> std::path::PathBuf {
    let weights = dir.join("weights.safetensors");
    let status = Command::new(exe)
        .args(["--quiet", "weights", "random", "--seed", "0", "-o"])
        .arg(&weights)
        .status()
        .expect("run topomap weights random");
    assert!(status.success(), "topomap weights random failed");
    weights
}

/// `topomap COMMAND --input INPUT --weights W --output OUTPUT --batch B --threads T`, run to completion: its
/// exit status and peak resident set size in MiB ([`run_measured`]).
#[allow(dead_code)]
pub fn run_topomap_measured(
    exe: &str,
    command: &str,
    [input, weights, output]: [&Path; 3],
    batch: usize,
    threads: usize,
) -> (ExitStatus, f64) {
    run_measured(
        Command::new(exe)
            .args(["--quiet", command, "--input"])
            .arg(input)
            .arg("--weights")
            .arg(weights)
            .arg("--output")
            .arg(output)
            .args(["--batch", &batch.to_string()])
            .args(["--threads", &threads.to_string()]),
    )
}

/// Runs `cmd` to completion and returns its exit status and peak resident set size in MiB.
// wait4 reaps the child itself (std's wait does not report rusage), which clippy cannot see. Not every bench
// that shares this module measures memory.
#[allow(clippy::zombie_processes, dead_code)]
pub fn run_measured(cmd: &mut Command) -> (ExitStatus, f64) {
    let child = cmd.spawn().expect("start topomap");
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value for wait4 to overwrite.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `child` is our own unwaited child; status and usage are valid for writes.
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as libc::pid_t, "wait4 failed");
    // Linux reports ru_maxrss in KiB.
    (
        ExitStatus::from_raw(status),
        usage.ru_maxrss as f64 / 1024.0,
    )
}
