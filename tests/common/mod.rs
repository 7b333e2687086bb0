//! Helpers shared by the end-to-end tests: run the real `topomap` binary, find ../shared, make temp files.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub mod browser;
pub mod hostile;
pub mod netns;
pub mod ros2_bag;

/// The result of one run of the binary.
pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

impl Run {
    /// Asserts success and returns stdout.
    pub fn ok(self) -> String {
        assert_eq!(self.code, 0, "topomap failed:\n{}", self.stderr);
        self.stdout
    }

    /// Asserts exit code 2 (bad input) with a one-line `topomap: …` message containing every part of
    /// `expected`, and returns the message.
    pub fn bad_input(self, expected: &[&str]) -> String {
        assert_eq!(
            self.code, 2,
            "expected exit code 2, stderr:\n{}",
            self.stderr
        );
        let msg = self.stderr.trim_end();
        assert_eq!(msg.lines().count(), 1, "expected one line, got:\n{msg}");
        assert!(msg.starts_with("topomap: "), "{msg}");
        for part in expected {
            assert!(
                msg.contains(part),
                "message {msg:?} does not contain {part:?}"
            );
        }
        msg.to_string()
    }
}

/// Runs `topomap` with `args`.
pub fn topomap<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    topomap_with(&[], args)
}

/// Runs `topomap` with `args` and the environment variables `env` (name, value) set.
pub fn topomap_with<I, S>(env: &[(&str, &str)], args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let Output {
        status,
        stdout,
        stderr,
    } = Command::new(env!("CARGO_BIN_EXE_topomap"))
        .args(args)
        .envs(env.iter().copied())
        .output()
        .expect("run topomap");
    Run {
        code: status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&stdout).into_owned(),
        stderr: String::from_utf8_lossy(&stderr).into_owned(),
    }
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("cli/ has a parent")
        .to_path_buf()
}

/// `../shared` beside the repository (or the folder `TOPOMAP_SHARED_DIR` names, for a checkout elsewhere),
/// when it exists (CI has it).
pub fn shared() -> Option<PathBuf> {
    let dir = std::env::var_os("TOPOMAP_SHARED_DIR")
        .map_or_else(|| workspace().join("../shared"), PathBuf::from);
    dir.is_dir()
        .then(|| dir.canonicalize().expect("canonical ../shared"))
}

/// The COLD data folder, or `None` with a notice (the calling test then returns early).
pub fn cold_data() -> Option<PathBuf> {
    let dir = shared().map(|s| s.join("data/cold")).filter(|d| d.is_dir());
    if dir.is_none() {
        eprintln!("skipped: ../shared/data/cold not found");
    }
    dir
}

/// A fresh temporary folder, removed when dropped.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// Writes `text` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write fixture");
    path
}

/// The bytes of the map file at `path` without its record of the inputs it fed (which names them): what two
/// runs over different files that hold the same frames must agree on, the map and what made its features.
pub fn map_content(path: &Path) -> Vec<u8> {
    use topomap_io::mapfile;
    let (map, extras) = mapfile::load_with(path).unwrap();
    let extras = mapfile::Extras {
        checkpoint: None,
        ..extras
    };
    mapfile::to_bytes_with(&map, &extras).unwrap()
}
