//! Throughput of GoogLeNet feature extraction (1024-d pooled output, 224×224 input) on the CPU, and of
//! EfficientNet-Lite0's (1280-d), printed in the format of `shared/bench/peers.py`, which measures
//! PyTorch and ONNX Runtime (on GoogLeNet):
//!
//! ```text
//! peer=topomap-candle threads=<t> batch=<b> img_per_s=<median>          reference, BatchNorm separate
//! peer=topomap-candle-folded threads=<t> batch=<b> img_per_s=<median>   reference, BatchNorm folded
//! peer=topomap-fast threads=<t> batch=<b> img_per_s=<median>            the fast path (what `topomap extract` runs)
//! peer=topomap-fast-bf16 threads=<t> batch=<b> img_per_s=<median>       the fast path, weights in bf16 (`--precision bf16`)
//! peer=topomap-efficientnet-lite0 threads=<t> batch=<b> img_per_s=<median>  EfficientNet-Lite0's fast path (what `extract` runs with its weights)
//! peer=topomap-efficientnet-lite0-bf16 threads=<t> batch=<b> img_per_s=<median>  the same, pointwise weights in bf16 (`--precision bf16`)
//! peer=topomap-efficientnet-lite0-candle threads=<t> batch=<b> img_per_s=<median>  EfficientNet-Lite0 in candle, the reference
//! ```
//!
//! `cargo bench -p topomap-model --bench extract [-- --threads 1,2 --batch 1,8 --seconds 5
//! --nets candle,candle-folded,fast,fast-bf16,efficientnet-lite0,efficientnet-lite0-bf16,efficientnet-lite0-candle
//! --peers ort --rounds 1]` (default
//! nets: candle, candle-folded, fast)
//!
//! With `--peers LIST` (or `TOPOMAP_BENCH_PEERS=LIST`; LIST as peers.py's `--peers`, e.g.
//! `ort` or `torch,torch_cl,ort`) the same run also runs peers.py for every thread count and
//! batch, right after measuring ours on that configuration, and ends with the ratios
//! `ratio=fast/ort threads=<t> batch=<b> value=<v>` (and `ratio=fast-bf16/ort …` when that net
//! ran). When `--nets` names `efficientnet-lite0`, the same turns run `benches/efficientnet_peers.py`
//! (override with `TOPOMAP_EFFICIENTNET_PEERS_SCRIPT`; its environment also needs
//! `efficientnet-lite-pytorch==0.1.0`), which measures the peers on EfficientNet-Lite0
//! (`peer=ort-efficientnet-lite0 …`), and the run ends with
//! `ratio=efficientnet-lite0/ort-efficientnet-lite0 …` too. With `--rounds R` ours and the peers take R turns on each
//! configuration, and ours one more after the peers' last (a shared machine's speed drifts by tens
//! of percent within minutes); each peer's turn is set against the mean of ours just before and
//! just after it, the run prints each one's median rate, and each ratio is the median of the R
//! rounds' ratios. peers.py is found at `../shared/bench/peers.py` beside the
//! workspace and run by `~/.cache/topomap-peers/bin/python` (override with `TOPOMAP_PEERS_SCRIPT`
//! and `TOPOMAP_PEERS_PYTHON`).
//!
//! With `--profile`, the fast path is also timed stage by stage (`FastGoogLeNet::profile`,
//! `FastEfficientNetLite0::profile`) over
//! as many passes as its rate was measured with, and each stage's median printed as
//! `stage=<layer>.<part> threads=<t> batch=<b> ms_per_image=<m> share=<percent of the pass>`,
//! largest first, after the rate lines, then the stages summed by kind
//! (`kind=<1x1|3x3|7x7|depthwise|fused|pool|other> … share=…`; EfficientNet-Lite0's stem counts
//! as 3x3, and its early blocks, whose expansion, depthwise and projection run fused, band by
//! band, as `fused`: one stage each, `_blocks.<i>.fused`).
//!
//! Timing follows peers.py: 3 warm-up runs, then runs until at least 5 were timed and `--seconds`
//! have passed; the rate is batch / median run time. Weights are the seeded random ones (the same
//! compute as the pretrained network). candle's CPU backend, the fast path and gemm size their
//! thread pools from `RAYON_NUM_THREADS` when first used, so each configuration runs in a child
//! process of this binary with that variable set.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use topomap_model::fast::StageTime;
use topomap_model::googlenet::BatchNormMode;
use topomap_model::random_weights::{efficientnet_lite0_weights, googlenet_weights, input_batch};
use topomap_model::{
    EfficientNetLite0, FastEfficientNetLite0, FastGoogLeNet, GoogLeNet, Precision,
};

/// The nets `--nets` may name.
const NETS: [&str; 7] = [
    "candle",
    "candle-folded",
    "fast",
    "fast-bf16",
    "efficientnet-lite0",
    "efficientnet-lite0-bf16",
    "efficientnet-lite0-candle",
];

/// Set in a child process: the thread count it measures.
const CHILD_ENV: &str = "TOPOMAP_BENCH_THREADS";

struct Args {
    threads: Vec<usize>,
    batches: Vec<usize>,
    seconds: f64,
    nets: Vec<String>,
    peers: Option<String>,
    rounds: usize,
    profile: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        threads: vec![1, 2],
        batches: vec![1, 8],
        seconds: 5.0,
        nets: ["candle", "candle-folded", "fast"]
            .map(String::from)
            .to_vec(),
        peers: std::env::var("TOPOMAP_BENCH_PEERS").ok(),
        rounds: 1,
        profile: false,
    };
    let list = |v: Option<String>| -> Result<Vec<usize>, String> {
        let v = v.ok_or("missing value")?;
        v.split(',')
            .map(|n| n.parse().map_err(|e| format!("{n:?}: {e}")))
            .collect()
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--threads" => args.threads = list(it.next())?,
            "--batch" => args.batches = list(it.next())?,
            "--seconds" => {
                let v = it.next().ok_or("--seconds needs a value")?;
                args.seconds = v.parse().map_err(|e| format!("--seconds {v:?}: {e}"))?;
            }
            "--nets" => {
                let v = it.next().ok_or("--nets needs a value")?;
                args.nets = v.split(',').map(String::from).collect();
                if let Some(bad) = args.nets.iter().find(|n| !NETS.contains(&n.as_str())) {
                    return Err(format!("--nets: unknown net {bad:?}"));
                }
            }
            "--peers" => args.peers = Some(it.next().ok_or("--peers needs a value")?),
            "--rounds" => {
                let v = it.next().ok_or("--rounds needs a value")?;
                args.rounds = v.parse().map_err(|e| format!("--rounds {v:?}: {e}"))?;
                if args.rounds == 0 {
                    return Err("--rounds must be at least 1".into());
                }
            }
            "--profile" => args.profile = true,
            "--bench" => {} // passed by `cargo bench`
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    Ok(args)
}

/// The median of `values` (not empty), sorting them.
fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

/// Images per second: batch / median duration of `run`, timed as peers.py times its peers.
fn rate(batch: usize, seconds: f64, mut run: impl FnMut()) -> f64 {
    for _ in 0..3 {
        run();
    }
    let mut times = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    while times.len() < 5 || Instant::now() < end {
        let t = Instant::now();
        run();
        times.push(t.elapsed().as_secs_f64());
    }
    batch as f64 / median(&mut times)
}

/// In a child process: every net of `args` at every batch, on `threads` threads.
fn measure(threads: usize, args: &Args) -> Result<(), String> {
    let actual = candle_core::utils::get_num_threads();
    if actual != threads || rayon::current_num_threads() != threads {
        return Err(format!(
            "candle uses {actual} threads, rayon {}, expected {threads}",
            rayon::current_num_threads()
        ));
    }
    let device = Device::Cpu;
    let weights: Vec<(String, Tensor)> = googlenet_weights(0).map_err(|e| e.to_string())?;
    let vb = || VarBuilder::from_tensors(weights.iter().cloned().collect(), DType::F32, &device);
    let err = |e: topomap_model::Error| e.to_string();
    for name in &args.nets {
        let features: Box<dyn Fn(&Tensor)> = match name.as_str() {
            "candle" | "candle-folded" => {
                let mode = if name == "candle" {
                    BatchNormMode::Separate
                } else {
                    BatchNormMode::Folded
                };
                let net = GoogLeNet::new_with(vb(), mode).map_err(err)?;
                Box::new(move |x| drop(net.features(x).expect("the bench input fits")))
            }
            "efficientnet-lite0-candle" => {
                let weights = efficientnet_lite0_weights(0).map_err(err)?;
                let vb =
                    VarBuilder::from_tensors(weights.into_iter().collect(), DType::F32, &device);
                let net = EfficientNetLite0::new(vb).map_err(err)?;
                Box::new(move |x| drop(net.features(x).expect("the bench input fits")))
            }
            "efficientnet-lite0" | "efficientnet-lite0-bf16" => {
                let weights = efficientnet_lite0_weights(0).map_err(err)?;
                let vb =
                    VarBuilder::from_tensors(weights.into_iter().collect(), DType::F32, &device);
                let precision = match name.as_str() {
                    "efficientnet-lite0-bf16" => Precision::Bf16,
                    _ => Precision::F32,
                };
                let net = FastEfficientNetLite0::new_in(vb, precision).map_err(err)?;
                for &batch in &args.batches {
                    let x = input_batch(0, batch, &device).map_err(err)?;
                    let pixels = x.flatten_all().and_then(|x| x.to_vec1::<f32>());
                    let pixels = pixels.map_err(|e| e.to_string())?;
                    let size = (batch, 224, 224);
                    let mut passes = 0;
                    let r = rate(batch, args.seconds, || {
                        passes += 1;
                        drop(
                            net.features_nchw_on(&pixels, size, threads)
                                .expect("input fits"),
                        )
                    });
                    println!(
                        "peer=topomap-{name} threads={threads} batch={batch} img_per_s={r:.1}"
                    );
                    if args.profile {
                        let profile = (0..passes.max(5))
                            .map(|_| net.profile(&pixels, size, threads).map(|(_, s)| s))
                            .collect::<Result<Vec<_>, _>>()
                            .map_err(err)?;
                        print_profile(&profile, threads, batch);
                    }
                }
                continue;
            }
            _ => {
                let precision = match name.as_str() {
                    "fast-bf16" => Precision::Bf16,
                    _ => Precision::F32,
                };
                let net = FastGoogLeNet::new_in(vb(), precision).map_err(err)?;
                for &batch in &args.batches {
                    let x = input_batch(0, batch, &device).map_err(err)?;
                    let pixels = x.flatten_all().and_then(|x| x.to_vec1::<f32>());
                    let pixels = pixels.map_err(|e| e.to_string())?;
                    let size = (batch, 224, 224);
                    let mut passes = 0;
                    let run = || drop(net.features_nchw(&pixels, size).expect("input fits"));
                    let r = rate(batch, args.seconds, || {
                        passes += 1;
                        run()
                    });
                    println!(
                        "peer=topomap-{name} threads={threads} batch={batch} img_per_s={r:.1}"
                    );
                    if args.profile {
                        let profile = (0..passes.max(5))
                            .map(|_| net.profile(&pixels, size, threads).map(|(_, s)| s))
                            .collect::<Result<Vec<_>, _>>()
                            .map_err(err)?;
                        print_profile(&profile, threads, batch);
                    }
                }
                continue;
            }
        };
        for &batch in &args.batches {
            let x = input_batch(0, batch, &device).map_err(err)?;
            let r = rate(batch, args.seconds, || features(&x));
            println!("peer=topomap-{name} threads={threads} batch={batch} img_per_s={r:.1}");
        }
    }
    Ok(())
}

/// Prints each stage's median time over the passes of `profile`, largest first, then the
/// stages summed by the kind of work they do.
fn print_profile(profile: &[Vec<StageTime>], threads: usize, batch: usize) {
    let stages: Vec<(String, f64)> = profile[0]
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let mut times: Vec<f64> = profile.iter().map(|p| p[i].seconds).collect();
            (format!("{}.{}", s.layer, s.part), median(&mut times))
        })
        .collect();
    let total: f64 = stages.iter().map(|(_, t)| t).sum();
    let mut sorted = stages.clone();
    sorted.sort_by(|a, b| b.1.total_cmp(&a.1));
    let per_image = |t: f64| t * 1e3 / batch as f64;
    let line = |what: &str, t: f64| {
        let (ms, share) = (per_image(t), 100.0 * t / total);
        println!("{what} threads={threads} batch={batch} ms_per_image={ms:.3} share={share:.1}");
    };
    for (name, t) in &sorted {
        line(&format!("stage={name}"), *t);
    }
    let mut kinds: BTreeMap<&str, f64> = BTreeMap::new();
    for (name, t) in &stages {
        *kinds.entry(stage_kind(name)).or_default() += t;
    }
    for (kind, t) in kinds {
        line(&format!("kind={kind}"), t);
    }
    line("kind=total", total);
}

/// The kind of work a stage (`layer.part`) does: 1×1 gemms, 3×3 convs, conv1's 7×7, pools, or
/// the rest (layout changes and copies).
fn stage_kind(stage: &str) -> &'static str {
    let (layer, part) = stage.rsplit_once('.').unwrap_or((stage, ""));
    match (layer, part) {
        // EfficientNet-Lite0's stages (`_blocks.<i>.<part>`, `_conv_stem.conv`, …)
        (_, "expand" | "project") | ("_conv_head", _) => "1x1",
        (_, "depthwise") => "depthwise",
        // An early block, its expansion, depthwise and projection fused.
        (_, "fused") => "fused",
        ("_conv_stem", _) => "3x3",
        ("conv1", _) => "7x7",
        // On several threads the 1×1 convs share a step with branch4's pool, and the 3×3 convs
        // theirs with branch4's 1×1 conv: counted as the bigger work.
        ("conv2", _) | (_, "reduce" | "reduce+pool4" | "branch4") => "1x1",
        ("conv3", _) | (_, "branch2" | "branch3" | "branch2+3 in" | "branch2+3+4") => "3x3",
        (_, "branch2+3 out") => "3x3",
        (_, "pool" | "pool4") => "pool",
        _ => "other",
    }
}

/// Each (peer, threads, batch)'s rate in every round, in order.
type Rates = BTreeMap<(String, usize, usize), Vec<f64>>;

/// Runs `cmd`, echoes its stdout and collects its `peer=… threads=… batch=… img_per_s=…` lines.
fn run_and_collect(mut cmd: Command, what: &str, rates: &mut Rates) -> Result<(), String> {
    let out = cmd
        .stderr(Stdio::inherit())
        .output()
        .map_err(|e| format!("running {what}: {e}"))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    print!("{stdout}");
    if !out.status.success() {
        return Err(format!("{what} failed: {}", out.status));
    }
    for line in stdout.lines() {
        let fields: BTreeMap<&str, &str> = line
            .split_whitespace()
            .filter_map(|f| f.split_once('='))
            .collect();
        if let (Some(p), Some(t), Some(b), Some(r)) = (
            fields.get("peer"),
            fields.get("threads").and_then(|t| t.parse().ok()),
            fields.get("batch").and_then(|b| b.parse().ok()),
            fields.get("img_per_s").and_then(|r| r.parse().ok()),
        ) {
            rates.entry((p.to_string(), t, b)).or_default().push(r);
        }
    }
    Ok(())
}

fn parent(args: &Args) -> Result<(), String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let script = std::env::var_os("TOPOMAP_PEERS_SCRIPT").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/bench/peers.py"),
        PathBuf::from,
    );
    let python = std::env::var_os("TOPOMAP_PEERS_PYTHON").map_or_else(
        || {
            let home = std::env::var_os("HOME").unwrap_or_default();
            PathBuf::from(home).join(".cache/topomap-peers/bin/python")
        },
        PathBuf::from,
    );
    // peers.py for GoogLeNet's nets, efficientnet_peers.py for EfficientNet-Lite0's.
    let lite0 = |net: &String| net.starts_with("efficientnet-lite0");
    let mut scripts = Vec::new();
    if args.nets.iter().any(|net| !lite0(net)) {
        scripts.push(script);
    }
    if args.nets.iter().any(lite0) {
        scripts.push(
            std::env::var_os("TOPOMAP_EFFICIENTNET_PEERS_SCRIPT").map_or_else(
                || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/efficientnet_peers.py"),
                PathBuf::from,
            ),
        );
    }
    let mut rates = Rates::new();
    for &t in &args.threads {
        for &b in &args.batches {
            // Ours and the peers take turns, so that a slow spell of this shared machine falls
            // on both sides of a ratio.
            let ours = |rates: &mut Rates| {
                let mut ours = Command::new(&exe);
                ours.args(std::env::args().skip(1))
                    .args(["--batch", &b.to_string()])
                    .env("RAYON_NUM_THREADS", t.to_string())
                    .env(CHILD_ENV, t.to_string());
                run_and_collect(ours, &format!("the {t}-thread run"), rates)
            };
            for _ in 0..args.rounds {
                ours(&mut rates)?;
                let Some(peers) = &args.peers else { continue };
                for script in &scripts {
                    let mut theirs = Command::new(&python);
                    theirs
                        .arg(script)
                        .args(["--threads", &t.to_string(), "--batch", &b.to_string()])
                        .args(["--seconds", &args.seconds.to_string(), "--peers", peers])
                        // torch.onnx.export's deprecation notice, once per run
                        .env("PYTHONWARNINGS", "ignore");
                    let what = format!("{} {}", python.display(), script.display());
                    run_and_collect(theirs, &what, &mut rates)?;
                }
            }
            // Ours once more after the peers' last turn, so that each of their turns has one of
            // ours on either side.
            if args.peers.is_some() {
                ours(&mut rates)?;
            }
        }
    }
    if args.rounds > 1 {
        println!("# medians over {} rounds", args.rounds);
        for ((peer, t, b), r) in &rates {
            let m = median(&mut r.clone());
            println!("median peer={peer} threads={t} batch={b} img_per_s={m:.1}");
        }
    }
    // EfficientNet-Lite0 against GoogLeNet's fast path, measured in the same child run: each precision
    // against GoogLeNet's in it, and bf16 against GoogLeNet's default, f32.
    let same_run =
        |l: &[f64], f: &[f64]| -> Vec<f64> { l.iter().zip(f).map(|(l, f)| l / f).collect() };
    print_ratios(
        &rates,
        args,
        &[
            ("topomap-efficientnet-lite0", "topomap-fast"),
            ("topomap-efficientnet-lite0-bf16", "topomap-fast-bf16"),
            ("topomap-efficientnet-lite0-bf16", "topomap-fast"),
        ],
        same_run,
    );
    if args.peers.is_some() {
        println!(
            "# topomap-<net> img/s (the mean of its turns before and after) over ort img/s: \
             the median of the rounds' ratios"
        );
        let around = |ours: &[f64], ort: &[f64]| -> Vec<f64> {
            let around = ours.windows(2).map(|w| (w[0] + w[1]) / 2.0);
            around.zip(ort).map(|(f, o)| f / o).collect()
        };
        print_ratios(
            &rates,
            args,
            &[
                ("topomap-fast", "ort"),
                ("topomap-fast-bf16", "ort"),
                ("topomap-efficientnet-lite0", "ort-efficientnet-lite0"),
                ("topomap-efficientnet-lite0-bf16", "ort-efficientnet-lite0"),
            ],
            around,
        );
    }
    Ok(())
}

/// For each pair of peers that both ran a configuration, `ratio=<a>/<b> threads=<t> batch=<b> value=<v>` (the
/// peers' names without `topomap-`): the median of the ratios `ratios(a's rates, b's rates)` gives.
fn print_ratios(
    rates: &Rates,
    args: &Args,
    pairs: &[(&str, &str)],
    ratios: impl Fn(&[f64], &[f64]) -> Vec<f64>,
) {
    for &(a, b) in pairs {
        for &t in &args.threads {
            for &batch in &args.batches {
                let ra = rates.get(&(a.to_string(), t, batch));
                let rb = rates.get(&(b.to_string(), t, batch));
                if let (Some(ra), Some(rb)) = (ra, rb) {
                    let m = median(&mut ratios(ra, rb));
                    let (na, nb) = (
                        a.trim_start_matches("topomap-"),
                        b.trim_start_matches("topomap-"),
                    );
                    println!("ratio={na}/{nb} threads={t} batch={batch} value={m:.2}");
                }
            }
        }
    }
}

fn main() -> ExitCode {
    let result = parse_args().and_then(|args| match std::env::var(CHILD_ENV) {
        Ok(t) => measure(
            t.parse().map_err(|e| format!("{CHILD_ENV}={t}: {e}"))?,
            &args,
        ),
        Err(_) => parent(&args),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("extract bench: {e}");
            ExitCode::FAILURE
        }
    }
}
