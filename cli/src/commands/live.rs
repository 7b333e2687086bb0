//! `topomap live --play`: a recording replayed in real time through the online pipeline, drops and latency
//! included, as a robot's camera would stream it.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use topomap::live::{self, Intake, LiveOptions, Outcome, Queue, Task};
use topomap_io::features::{load_extractor, robot_error};
use topomap_io::mapfile::CheckpointInput;
use topomap_io::robot::live::{recording_messages, PlaceOptions, Sources};
use topomap_io::{bad_input, robot, signals, status};

use crate::flags::ParamArgs;
use crate::inputs::InputArgs;

/// Map while the camera streams: replay a recording (ROS 1 bag, ROS 2 bag, MCAP) message by message in real time
/// through the online pipeline, which takes the newest frame whenever the network is free and drops the others.
///
/// Images are placed on the poses by their header stamp as `map` places them, as soon as a pose after the stamp
/// has arrived. With --rate 0 every message is fed as fast as the network takes it and nothing is dropped: the
/// map file is the one `topomap map` writes of the recording. Ctrl-C (or SIGTERM) writes the map and exits 0;
/// `--resume` continues it.
///
/// Example: topomap live --play run.mcap --output run.map --status-every 2
///
/// Example: topomap live --play run.bag --rate 0 --output run.map    (the map `topomap map -i run.bag` writes)
///
/// Example: topomap live --play run2.bag --map run.map --localize --top 3 > where.jsonl
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording to replay: a ROS 1 bag, a ROS 2 bag (folder, .db3 or .mcap) or an MCAP file.
    #[arg(long, value_name = "RECORDING")]
    pub play: PathBuf,
    /// Replay speed: 1 is real time, 2 twice as fast; 0 as fast as the network maps, nothing dropped.
    #[arg(long, value_name = "R", default_value_t = 1.0)]
    pub rate: f64,
    /// Where to write the map (atomically), when mapping.
    #[arg(long, short, value_name = "MAP", required_unless_present = "localize")]
    pub output: Option<PathBuf>,
    /// Continue this saved map (its parameters are kept); a checkpoint of the same recording continues after
    /// its last frame mapped. It may be --output.
    #[arg(long, value_name = "MAP", conflicts_with = "localize")]
    pub resume: Option<PathBuf>,
    /// Also write the map to --output every this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub checkpoint_every: Option<f64>,
    /// Drop an image whose pose has not arrived this many seconds after it (not applied with --rate 0).
    #[arg(long, value_name = "SECONDS", default_value_t = 1.0)]
    pub max_pose_wait: f64,
    /// Localize each frame on --map instead of mapping: one JSON line per frame on stdout with its best nodes
    /// (Eqs. 7-10) and the best one's position.
    #[arg(long, requires = "map")]
    pub localize: bool,
    /// The map to localize on.
    #[arg(long, value_name = "MAP", requires = "localize")]
    pub map: Option<PathBuf>,
    /// Nodes listed per frame when localizing.
    #[arg(long, value_name = "K", default_value_t = 5)]
    pub top: usize,
    /// A status line on stderr every this many seconds: frames received, mapped, dropped and why, latency
    /// p50/p95, the current node with its place (--model) and top objects.
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    pub status_every: f64,
    /// A place model from `train-places`: the current node's place in the status line.
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
    #[command(flatten)]
    pub params: ParamArgs,
    #[command(flatten)]
    pub sources: InputArgs,
}

/// A number of seconds `flag` takes: finite and positive.
fn seconds(flag: &str, value: f64) -> Result<Duration> {
    if !(value.is_finite() && value > 0.0 && value < 1e9) {
        return Err(bad_input!(
            "{flag} must be a positive number of seconds, not {value}"
        ));
    }
    Ok(Duration::from_secs_f64(value))
}

pub fn run(args: Args) -> Result<()> {
    if !(args.rate.is_finite() && (0.0..=1e6).contains(&args.rate)) {
        return Err(bad_input!(
            "--rate must be 0 (as fast as possible) or a positive speed, not {}",
            args.rate
        ));
    }
    let wait = seconds("--max-pose-wait", args.max_pose_wait)?;
    let status_every = seconds("--status-every", args.status_every)?;
    let checkpoint_every = args
        .checkpoint_every
        .map(|s| seconds("--checkpoint-every", s))
        .transpose()?;
    if let Some(t) = args.sources.threads {
        topomap::limits::check("--threads", t, topomap::limits::THREADS)?;
    }
    let robot_opts = args.sources.robot_options()?;
    let sources = Sources::of_recording(&args.play, &robot_opts).map_err(robot_error)?;
    // The image messages the recording holds, counted as `map` counts them (its poses read the same way).
    let items = robot::open(&args.play, &robot_opts)
        .map_err(robot_error)?
        .items() as usize;
    let (weights, _) = args.sources.extract_options(&args.play)?;
    let mut net = load_extractor(&weights, args.sources.reference_cnn, args.sources.precision)?;
    if let Some(threads) = args.sources.threads {
        net = net.with_threads(threads).map_err(anyhow::Error::new)?;
    }
    let places = args
        .model
        .as_deref()
        .map(|m| {
            topomap::classifier::PlaceModel::load(m)
                .map_err(topomap_io::error::bad)
                .with_context(|| format!("--model {}", m.display()))
        })
        .transpose()?;
    let task = if args.localize {
        Task::Localize { top: args.top }
    } else {
        Task::Map
    };
    let fast = args.rate == 0.0;
    let opts = LiveOptions {
        output: args.output.clone().unwrap_or_default(),
        resume: args.resume.clone().or(args.map.clone()),
        params: args.params.overrides(),
        dims: args.sources.robot.dims.map_or(2, usize::from),
        sources: sources.clone(),
        place: PlaceOptions {
            max_pose_gap: robot_opts.max_pose_gap,
            max_pose_wait_ns: (!fast).then_some(wait.as_nanos() as u64),
            ..PlaceOptions::default()
        },
        queue: if fast { Queue::All } else { Queue::Newest },
        checkpoint_every,
        recording: Some(CheckpointInput {
            file: args.play.display().to_string(),
            frames: items,
        }),
        task,
        places,
    };
    let (intake, mut worker) = live::start(net, opts)?;
    let intake = Arc::new(intake);

    // SIGINT and SIGTERM ask the run to stop: the map is written and the program exits 0.
    signals::catch_ctrl_c()?;
    let term = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&term))
        .context("installing the SIGTERM handler")?;
    let stop_asked = || signals::interrupted() || term.load(Ordering::Relaxed);

    let topics = sources.topics();
    let play = args.play.clone();
    let rate = args.rate;
    let player_intake = Arc::clone(&intake);
    let mut finished = false;
    let mut last_status = Instant::now();
    let stdout = std::io::stdout();
    let result: Result<()> = std::thread::scope(|scope| {
        let player = scope.spawn(move || replay(&play, &topics, rate, &player_intake));
        let outcome = loop {
            if stop_asked() {
                break Ok(());
            }
            match worker.step(Duration::from_millis(50)) {
                Ok(Outcome::Closed) => {
                    finished = true;
                    break Ok(());
                }
                Ok(Outcome::Update(u)) => {
                    if let live::Event::Localized { top, position } = &u.event {
                        use std::io::Write;
                        let line = serde_json::json!({
                            "item": u.item, "stamp": u.stamp, "position": u.position,
                            "top": top, "node_position": position,
                        });
                        writeln!(stdout.lock(), "{line}")?;
                    }
                }
                Ok(_) => {}
                Err(e) => break Err(e),
            }
            for w in worker.take_warnings() {
                status!("warning: {} (further ones are counted)", w.what);
            }
            if last_status.elapsed() >= status_every {
                status!("{}", worker.status());
                last_status = Instant::now();
            }
        };
        intake.stop();
        let played = player
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the replay thread panicked")));
        outcome.and(played)
    });
    for w in worker.take_warnings() {
        status!("warning: {} (further ones are counted)", w.what);
    }
    let status = worker.status();
    // The map is written whatever stopped the run, so that none of its work is lost.
    let saved = worker.save(finished && result.is_ok());
    result?;
    saved?;
    status!("{status}");
    if let (Task::Map, Some(output)) = (task, &args.output) {
        status!(
            "{} frames -> {} nodes, {} edges: {}",
            status.mapped,
            status.nodes,
            status.edges,
            output.display()
        );
    }
    Ok(())
}

/// Feeds the recording's messages to `intake` in file order, paced by their log times at `rate` (0: as fast as
/// the worker takes the images), until its end or until the run stops. A recording that cannot be read further
/// stops the run (its map is written as a checkpoint).
fn replay(path: &std::path::Path, topics: &[String], rate: f64, intake: &Intake) -> Result<()> {
    let fed = feed(path, topics, rate, intake);
    if fed.is_err() {
        intake.stop();
    }
    fed
}

fn feed(path: &std::path::Path, topics: &[String], rate: f64, intake: &Intake) -> Result<()> {
    let start = Instant::now();
    let mut first_log: Option<u64> = None;
    for message in recording_messages(path, topics).map_err(robot_error)? {
        let mut message = message.map_err(robot_error)?;
        if intake.stopped() {
            return Ok(());
        }
        if rate == 0.0 {
            // The worker takes every frame: wait for it before the next image, so frames never pile up.
            if message.topic == topics[0] {
                intake.wait_idle();
            }
        } else {
            let log0 = *first_log.get_or_insert(message.received_ns);
            let due = start
                + Duration::from_secs_f64(
                    message.received_ns.saturating_sub(log0) as f64 * 1e-9 / rate,
                );
            loop {
                let now = Instant::now();
                if now >= due || intake.stopped() {
                    break;
                }
                std::thread::sleep((due - now).min(Duration::from_millis(20)));
                intake.tick(start.elapsed().as_nanos() as u64);
            }
            message.received_ns = start.elapsed().as_nanos() as u64;
        }
        intake.push(message);
    }
    intake.finish();
    Ok(())
}
