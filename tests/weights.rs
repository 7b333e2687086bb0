//! End to end: `topomap weights convert|inspect|download` through the real binary.

mod common;

use std::io::{Read, Write};
use std::net::TcpListener;
use std::path::PathBuf;

use common::{tempdir, topomap, workspace, write};
use sha2::{Digest, Sha256};

fn fixture(name: &str) -> PathBuf {
    workspace().join("weights-convert/fixtures").join(name)
}

#[test]
fn convert_then_inspect_keeps_keys_and_drops_prefixes() {
    let dir = tempdir();
    let out = dir.path().join("small.safetensors");
    let (zip, legacy) = (fixture("small_zip.pth"), fixture("small_legacy.pth"));
    let listing = topomap(["weights", "inspect", zip.to_str().unwrap()]).ok();
    let first_key = listing
        .lines()
        .next()
        .unwrap()
        .split('\t')
        .next()
        .unwrap()
        .to_string();
    let prefix = first_key.split('.').next().unwrap().to_string();
    topomap([
        "weights",
        "convert",
        zip.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--drop",
        &prefix,
    ])
    .ok();
    let converted = topomap(["weights", "inspect", out.to_str().unwrap()]).ok();
    assert!(
        !converted.contains(&format!("{prefix}.")),
        "{prefix} dropped:\n{converted}"
    );
    assert!(converted.lines().count() < listing.lines().count());
    let out2 = dir.path().join("legacy.safetensors");
    topomap([
        "weights",
        "convert",
        legacy.to_str().unwrap(),
        "-o",
        out2.to_str().unwrap(),
        "--drop",
        &prefix,
    ])
    .ok();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(&out2).unwrap(),
        "both formats convert alike"
    );
}

#[test]
fn bad_checkpoints_exit_2_naming_the_file() {
    let dir = tempdir();
    let text = write(dir.path(), "notes.pth", "not a checkpoint");
    topomap(["weights", "inspect", text.to_str().unwrap()]).bad_input(&["notes.pth"]);
    let out = dir.path().join("out.safetensors");
    topomap([
        "weights",
        "convert",
        text.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ])
    .bad_input(&["notes.pth"]);
    assert!(!out.exists());
}

/// Serves `body` once on 127.0.0.1 and returns the URL.
fn serve_once(body: Vec<u8>) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/googlenet.pth", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        if let Ok((mut stream, _)) = listener.accept() {
            let mut request = [0u8; 4096];
            let _ = stream.read(&mut request);
            let head = format!(
                "HTTP/1.1 200 OK\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                body.len()
            );
            let _ = stream.write_all(head.as_bytes());
            let _ = stream.write_all(&body);
        }
    });
    url
}

#[test]
fn download_verifies_the_checksum_and_converts() {
    let body = std::fs::read(fixture("small_zip.pth")).unwrap();
    let sha: String = Sha256::digest(&body)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let dir = tempdir();
    let url = serve_once(body.clone());
    let out = dir.path().join("w");
    topomap([
        "weights",
        "download",
        "--url",
        &url,
        "--sha256",
        &sha[..8],
        "-o",
        out.to_str().unwrap(),
    ])
    .ok();
    assert!(out.join("googlenet.safetensors").is_file());

    let wrong = if sha.starts_with('0') {
        "11111111"
    } else {
        "00000000"
    };
    let url = serve_once(body);
    let out = dir.path().join("mismatch");
    let run = topomap([
        "weights",
        "download",
        "--url",
        &url,
        "--sha256",
        wrong,
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1, "{}", run.stderr);
    assert!(run.stderr.contains(wrong), "{}", run.stderr);
    let left: Vec<_> = std::fs::read_dir(&out)
        .map(|d| d.flatten().collect())
        .unwrap_or_default();
    assert!(left.is_empty(), "nothing left behind: {left:?}");

    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("http://127.0.0.1:{port}/googlenet.pth");
    let run = topomap([
        "weights",
        "download",
        "--url",
        &url,
        "-o",
        dir.path().join("refused").to_str().unwrap(),
    ]);
    assert_eq!(run.code, 1);
    assert!(
        run.stderr.starts_with("topomap: ") && run.stderr.contains("127.0.0.1"),
        "{}",
        run.stderr
    );
}

#[test]
fn random_weights_of_each_backbone_in_its_checkpoints_layout() {
    let dir = tempdir();
    let lite0 = dir.path().join("lite0.safetensors");
    let stderr = topomap([
        "weights",
        "random",
        "--backbone",
        "efficientnet-lite0",
        "--seed",
        "3",
        "-o",
        lite0.to_str().unwrap(),
    ]);
    assert!(
        stderr
            .stderr
            .contains("random efficientnet-lite0 weights (seed 3)"),
        "{}",
        stderr.stderr
    );
    assert_eq!(stderr.code, 0);
    let listing = topomap(["weights", "inspect", lite0.to_str().unwrap()]).ok();
    assert_eq!(listing.lines().count(), 296, "{listing}");
    assert!(
        listing.contains("_conv_stem.weight\tF32\t[32, 3, 3, 3]"),
        "{listing}"
    );
    assert!(
        listing.contains("_fc.weight\tF32\t[1000, 1280]"),
        "{listing}"
    );

    let googlenet = dir.path().join("googlenet.safetensors");
    topomap(["weights", "random", "-o", googlenet.to_str().unwrap()]).ok();
    let listing = topomap(["weights", "inspect", googlenet.to_str().unwrap()]).ok();
    assert_eq!(listing.lines().count(), 364, "{listing}");

    // A usage error, as clap reports it: exit code 2, the value and the backbones there are.
    let unknown = topomap([
        "weights",
        "random",
        "--backbone",
        "resnet50",
        "-o",
        lite0.to_str().unwrap(),
    ]);
    assert_eq!(unknown.code, 2, "{}", unknown.stderr);
    assert!(
        unknown.stderr.contains(
            "unknown backbone \"resnet50\": expected one of googlenet, efficientnet-lite0"
        ),
        "{}",
        unknown.stderr
    );
}
