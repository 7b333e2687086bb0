//! Tests against Eclipse Cyclone DDS (its Python binding, driven by ros2/tests/cyclone_peer.py) in a network
//! namespace of their own, whose loopback carries multicast (this machine's `lo` does not): each such test re-runs
//! itself under `unshare --net`. They need `TOPOMAP_CYCLONE_PYTHON`, a Python with `cyclonedds` (`.ci/run` makes
//! one), and root; without either they say `skipped` and pass.

use std::process::Command;

/// Set inside the namespace, so that the re-run test does its work instead of re-running itself.
const INSIDE: &str = "TOPOMAP_ROS2_IN_NETNS";
const NETNS_SETUP: &str =
    "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo";

/// The Python with cyclonedds, when the test runs here at all; re-runs `test` in a fresh network namespace and
/// returns `None` when this is the outer run.
pub fn in_namespace(test: &str) -> Option<String> {
    let Ok(python) = std::env::var("TOPOMAP_CYCLONE_PYTHON") else {
        println!("skipped: TOPOMAP_CYCLONE_PYTHON (a Python with cyclonedds) is not set");
        return None;
    };
    if std::env::var_os(INSIDE).is_some() {
        return Some(python);
    }
    let probe = Command::new("unshare")
        .args(["--net", "sh", "-c", NETNS_SETUP])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        println!("skipped: cannot make a network namespace with multicast on its loopback (needs root and unshare)");
        return None;
    }
    let exe = std::env::current_exe().unwrap();
    let out = Command::new("unshare")
        .args([
            "--net",
            "sh",
            "-c",
            &format!("{NETNS_SETUP} && exec \"$0\" \"$@\""),
        ])
        .arg(exe)
        .args([test, "--exact", "--nocapture", "--test-threads=1"])
        .env(INSIDE, "1")
        .output()
        .unwrap();
    print!("{}", String::from_utf8_lossy(&out.stdout));
    eprint!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "{test} failed in its network namespace"
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("1 passed"),
        "{test} did not run in its namespace"
    );
    None
}
