//! Peak memory of `topomap extract` as the dataset grows: the target is ≤ 1 GiB for 10 000 images.
//!
//! Runs the real binary on CSV manifests of N images (a handful of distinct 640×480 JPEGs, the size of COLD's
//! frames, repeated), with deterministic random weights, and reads each child's peak resident set size from
//! `wait4`. The pixels of one batch are held at a time, so the peak should grow only by the
//! 4 KiB of features (plus the image name) per image.
//!
//!     cargo bench -p topomap-cli --bench extract_memory -- [--images 1000,10000] [--batch 8] [--threads 2]
//!         [--size 640x480]

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod common;

use common::{random_weights, run_topomap_measured, write_image, DISTINCT_IMAGES, NOISE};
const LIMIT_MIB: f64 = 1024.0;

struct Options {
    images: Vec<usize>,
    batch: usize,
    threads: usize,
    /// Width and height of the JPEGs.
    size: (u32, u32),
}

fn parse_options() -> Options {
    let mut opts = Options {
        images: vec![1000, 10_000],
        batch: 8,
        threads: 2,
        size: (640, 480),
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{arg} needs a value"));
        match arg.as_str() {
            "--images" => {
                opts.images = value()
                    .split(',')
                    .map(|n| {
                        n.parse()
                            .expect("--images takes a comma-separated list of counts")
                    })
                    .collect()
            }
            "--batch" => opts.batch = value().parse().expect("--batch takes a number"),
            "--threads" => opts.threads = value().parse().expect("--threads takes a number"),
            "--size" => {
                let v = value();
                let (w, h) = v.split_once('x').expect("--size takes WIDTHxHEIGHT");
                opts.size = (
                    w.parse().expect("--size takes WIDTHxHEIGHT"),
                    h.parse().expect("--size takes WIDTHxHEIGHT"),
                );
            }
            // `cargo bench` passes --bench; anything else is a mistake worth stopping on.
            "--bench" => {}
            other => panic!("unknown argument {other}"),
        }
    }
    opts
}

fn write_manifest(dir: &Path, images: usize) -> PathBuf {
    let path = dir.join(format!("manifest-{images}.csv"));
    let mut csv = String::from("image,x,y\n");
    for k in 0..images {
        csv += &format!(
            "img{}.jpeg,{},{}\n",
            k % DISTINCT_IMAGES,
            k as f64 * 0.1,
            0.0
        );
    }
    fs::write(&path, csv).expect("write the manifest");
    path
}

fn main() {
    let opts = parse_options();
    let exe = env!("CARGO_BIN_EXE_topomap");
    let dir = tempfile::tempdir().expect("temporary directory");
    for k in 0..DISTINCT_IMAGES {
        write_image(
            &dir.path().join(format!("img{k}.jpeg")),
            k as u32,
            opts.size,
            NOISE,
        );
    }
    let weights = random_weights(exe, dir.path());

    let mut measured = Vec::new();
    for &images in &opts.images {
        let manifest = write_manifest(dir.path(), images);
        let output = dir.path().join("features.safetensors");
        let start = Instant::now();
        let (status, peak_mib) = run_topomap_measured(
            exe,
            "extract",
            [&manifest, &weights, &output],
            opts.batch,
            opts.threads,
        );
        let seconds = start.elapsed().as_secs_f64();
        assert!(
            status.success(),
            "topomap extract failed on {images} images"
        );
        let output_mib =
            fs::metadata(&output).expect("the feature file").len() as f64 / (1024.0 * 1024.0);
        println!(
            "extract memory: images={images} batch={} threads={} peak_rss_mib={peak_mib:.1} \
             output_mib={output_mib:.1} seconds={seconds:.1} images_per_s={:.1} within_1gib={}",
            opts.batch,
            opts.threads,
            images as f64 / seconds,
            peak_mib <= LIMIT_MIB,
        );
        measured.push((images, peak_mib));
    }
    if let (Some(&(n0, m0)), Some(&(n1, m1))) = (measured.first(), measured.last()) {
        if n1 > n0 {
            let kib_per_image = (m1 - m0) * 1024.0 / (n1 - n0) as f64;
            println!("extract memory: growth={kib_per_image:.2} KiB per image between {n0} and {n1} images");
        }
    }
}
