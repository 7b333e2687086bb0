//! End-to-end extraction against the network alone: the target is that `topomap extract` on
//! JPEGs (decode + resize + crop + normalize + CNN) sustain ≥ 90 % of the CNN-only rate.
//!
//! In one process, with deterministic random weights and a dataset of N JPEGs (a handful of
//! distinct seeded pictures, repeated), each round times
//!
//! - `cnn`: the network alone on the same N images, already preprocessed, in batches of `--batch`;
//! - `end-to-end`: `features::extract` on the dataset, as `topomap extract` runs it;
//! - `decode`: decode + preprocess alone, one image after another on one thread.
//!
//! The three take turns on slices of `--slice` images, so that all see the same spells of this
//! shared machine, whose speed drifts by tens of percent within minutes; the ratio is the median
//! of the rounds' ratios. Each slice is one `features::extract` call, whose threads meet at its
//! end (a whole dataset in `topomap extract`), so small slices understate end to end.
//!
//! With every core busy there is no spare one to hide decoding on: were the network to run as in
//! `cnn`, end to end could reach `cnn / (cnn + decode)` in CPU time per image, printed as
//! `bound`. (It can pass it: `cnn` runs batch after batch, its threads meeting at the end of
//! each; the threads of an extraction meet only at its end.)
//!
//!     cargo bench -p topomap-cli --bench extract_pipeline -- [--images 400] [--batch 8]
//!         [--size 640x480] [--rounds 5] [--noise 8] [--slice 200] [--precision fp32|bf16]
//!         [--backbone googlenet|efficientnet-lite0]
//!
//! `--noise` is the seeded pictures' sensor noise in levels (see `common::write_image`): the more,
//! the bigger the JPEGs and the dearer their decoding.
//!
//! The thread count is the machine's (set `RAYON_NUM_THREADS` to change it).

use std::path::PathBuf;
use std::time::Instant;

use candle_core::{Device, Tensor};
use topomap_io::dataset::Dataset;
use topomap_io::features::{self, ExtractOptions, Precision};
use topomap_model::preprocess::{load_rgb, preprocess, preprocess_into, TENSOR_LEN};
use topomap_model::random_weights::{write_efficientnet_lite0_weights, write_googlenet_weights};
use topomap_model::Backbone;

mod common;

use common::{write_image, DISTINCT_IMAGES, NOISE};

struct Options {
    images: usize,
    batch: usize,
    size: (u32, u32),
    rounds: usize,
    noise: u32,
    slice: usize,
    precision: Precision,
    backbone: Backbone,
}

fn parse_options() -> Options {
    let mut opts = Options {
        images: 400,
        batch: 8,
        size: (640, 480),
        rounds: 5,
        noise: NOISE,
        slice: 200,
        precision: Precision::F32,
        backbone: Backbone::GoogLeNet,
    };
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = || args.next().unwrap_or_else(|| panic!("{arg} needs a value"));
        match arg.as_str() {
            "--images" => opts.images = value().parse().expect("--images takes a number"),
            "--batch" => opts.batch = value().parse().expect("--batch takes a number"),
            "--rounds" => opts.rounds = value().parse().expect("--rounds takes a number"),
            "--noise" => opts.noise = value().parse().expect("--noise takes a number"),
            "--slice" => opts.slice = value().parse().expect("--slice takes a number"),
            "--precision" => opts.precision = value().parse().expect("--precision fp32|bf16"),
            "--backbone" => {
                opts.backbone = value()
                    .parse()
                    .expect("--backbone googlenet|efficientnet-lite0")
            }
            "--size" => {
                let v = value();
                let parse = |s: &str| s.parse().expect("--size takes WIDTHxHEIGHT");
                let (w, h) = v.split_once('x').expect("--size takes WIDTHxHEIGHT");
                opts.size = (parse(w), parse(h));
            }
            "--bench" => {}
            other => panic!("unknown argument {other}"),
        }
    }
    assert!(
        opts.images > 0 && opts.batch > 0 && opts.rounds > 0 && opts.slice > 0,
        "counts must be positive"
    );
    opts
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

fn main() {
    let opts = parse_options();
    let dir = tempfile::tempdir().expect("temporary directory");
    let distinct: Vec<PathBuf> = (0..DISTINCT_IMAGES)
        .map(|k| {
            let path = dir.path().join(format!("img{k}.jpeg"));
            write_image(&path, k as u32, opts.size, opts.noise);
            path
        })
        .collect();
    let weights = dir.path().join("weights.safetensors");
    match opts.backbone {
        Backbone::GoogLeNet => write_googlenet_weights(&weights, 0),
        Backbone::EfficientNetLite0 => write_efficientnet_lite0_weights(&weights, 0),
    }
    .expect("write random weights");
    let net = features::load_extractor(&weights, false, opts.precision).expect("load the network");
    let images: Vec<PathBuf> = (0..opts.images)
        .map(|k| distinct[k % DISTINCT_IMAGES].clone())
        .collect();
    let dataset = Dataset {
        source: dir.path().to_owned(),
        positions: (0..opts.images)
            .flat_map(|k| [k as f64 * 0.1, 0.0])
            .collect(),
        position_dims: 2,
        images,
        labels: Default::default(),
    };
    let extract_opts = ExtractOptions {
        batch: opts.batch,
        skip_bad: false,
    };
    // The dataset in slices of whole batches; each slice's network input decoded once, outside
    // the timing.
    let slices: Vec<(Dataset, Vec<Tensor>)> = (0..opts.images)
        .step_by(opts.slice)
        .map(|first| {
            let rows = first..(first + opts.slice).min(opts.images);
            let part = Dataset {
                images: dataset.images[rows.clone()].to_vec(),
                positions: dataset.positions[2 * rows.start..2 * rows.end].to_vec(),
                ..dataset.clone()
            };
            let pixels: Vec<f32> = part
                .images
                .iter()
                .flat_map(|p| preprocess(&load_rgb(p).expect("decode a benchmark image")))
                .collect();
            let batches = pixels
                .chunks(opts.batch * TENSOR_LEN)
                .map(|c| {
                    let n = c.len() / TENSOR_LEN;
                    Tensor::from_slice(c, (n, 3, 224, 224), &Device::Cpu).expect("a batch tensor")
                })
                .collect();
            (part, batches)
        })
        .collect();
    let (w, h) = opts.size;
    let threads = rayon::current_num_threads();
    let kib = distinct
        .iter()
        .map(|p| std::fs::metadata(p).expect("a bench image").len() as f64 / 1024.0)
        .sum::<f64>()
        / DISTINCT_IMAGES as f64;
    println!(
        "# {} {w}x{h} JPEGs (noise {}, {kib:.0} KiB on average), {}, batch {}, {threads} threads, {} rounds, {}",
        opts.images,
        opts.noise,
        opts.backbone.name(),
        opts.batch,
        opts.rounds,
        opts.precision
    );
    let (mut cnn, mut e2e, mut ratios, mut bounds) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut slot = vec![0f32; TENSOR_LEN];
    // One untimed pass of each warms the buffers and the page cache.
    features::extract(&net, &dataset, &extract_opts).expect("extract");
    for round in 0..opts.rounds {
        // The three timings take turns slice by slice, so that all see the same spells of the
        // machine's drifting speed.
        let (mut cnn_s, mut e2e_s, mut decode_s) = (0.0, 0.0, 0.0);
        for (part, batches) in &slices {
            let t = Instant::now();
            for x in batches {
                drop(net.features(x).expect("features"));
            }
            cnn_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let frames = features::extract(&net, part, &extract_opts).expect("extract");
            e2e_s += t.elapsed().as_secs_f64();
            assert_eq!(frames.len(), part.images.len());
            let t = Instant::now();
            for path in &part.images {
                preprocess_into(&load_rgb(path).expect("decode"), &mut slot);
            }
            decode_s += t.elapsed().as_secs_f64();
        }
        let (c, e) = (opts.images as f64 / cnn_s, opts.images as f64 / e2e_s);
        let decode_ms = decode_s * 1e3 / opts.images as f64;
        let cnn_ms = threads as f64 * 1e3 / c;
        let bound = cnn_ms / (cnn_ms + decode_ms);
        println!(
            "round={round} cnn_img_per_s={c:.1} end_to_end_img_per_s={e:.1} ratio={:.3} \
             decode_ms={decode_ms:.2} cnn_cpu_ms={cnn_ms:.1} bound={bound:.3}",
            e / c
        );
        cnn.push(c);
        e2e.push(e);
        ratios.push(e / c);
        bounds.push(bound);
    }
    println!(
        "median cnn_img_per_s={:.1} end_to_end_img_per_s={:.1} ratio={:.3} bound={:.3}",
        median(cnn),
        median(e2e),
        median(ratios),
        median(bounds)
    );
}
