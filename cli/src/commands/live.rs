//! `topomap live`: the online pipeline fed by a ROS 2 network (a participant of its own, no ROS installation) or,
//! with `--play`, by a recording replayed in real time, drops and latency included, as a robot's camera would
//! stream it; on the network the map is published as markers, a node-link graph, a status line and, when
//! localizing, the best node's pose.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use topomap::io::features::{load_extractor, robot_error};
use topomap::io::mapfile::CheckpointInput;
use topomap::io::robot::live::{recording_messages, Message, PlaceOptions, PoseSource, Sources};
use topomap::io::{bad_input, robot, signals, status};
use topomap::live::{self, Intake, LiveOptions, Outcome, Queue, Task, Worker};
use topomap::ros2::{msgs, Participant, Publisher, Qos, Subscription};

use crate::flags::ParamArgs;
use crate::inputs::InputArgs;

/// Map while the camera streams: join a ROS 2 network and map what its camera and pose topics publish, or replay
/// a recording (ROS 1 bag, ROS 2 bag, MCAP) message by message in real time (--play), through the online pipeline,
/// which takes the newest frame whenever the network is free and drops the others.
///
/// On the network (domain --domain-id, else ROS_DOMAIN_ID, else 0) the image and pose topics are chosen among the
/// topics discovered by the rules of the bag readers (or named by --image-topic, --pose-topic), and the node
/// publishes /topomap/markers (visualization_msgs/MarkerArray: a sphere per node, coloured by place with --model,
/// and the edges; at most once a second), /topomap/graph (std_msgs/String, latched: the JSON of
/// `export --format json`, when the map changes), /topomap/status (std_msgs/String) and, when localizing,
/// /topomap/pose (geometry_msgs/PoseStamped of the best node), all in the frame --pose-frames names first.
///
/// Images are placed on the poses by their header stamp as `map` places them, as soon as a pose after the stamp
/// has arrived. With --rate 0 every message is fed as fast as the network takes it and nothing is dropped: the
/// map file is the one `topomap map` writes of the recording. Ctrl-C (or SIGTERM) writes the map and exits 0;
/// `--resume` continues it.
///
/// Example: topomap live --output office.map --checkpoint-every 30    (beside the robot's camera driver)
///
/// Example: topomap live --play run.mcap --output run.map --status-every 2
///
/// Example: topomap live --play run.bag --rate 0 --output run.map    (the map `topomap map -i run.bag` writes)
///
/// Example: topomap live --play run2.bag --map run.map --localize --top 3 > where.jsonl
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording to replay: a ROS 1 bag, a ROS 2 bag (folder, .db3 or .mcap) or an MCAP file [default: the
    /// ROS 2 network].
    #[arg(long, value_name = "RECORDING")]
    pub play: Option<PathBuf>,
    /// The ROS 2 domain to join, 0 to 232 [default: ROS_DOMAIN_ID, else 0].
    #[arg(long, value_name = "ID", conflicts_with = "play")]
    pub domain_id: Option<u16>,
    /// How long to wait for the image and pose topics to appear on the network.
    #[arg(long, value_name = "SECONDS", default_value_t = 10.0)]
    pub discovery_timeout: f64,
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
    args.sources.refuse_labels("topomap live")?;
    if !(args.rate.is_finite() && (0.0..=1e6).contains(&args.rate)) {
        return Err(bad_input!(
            "--rate must be 0 (as fast as possible) or a positive speed, not {}",
            args.rate
        ));
    }
    let wait = seconds("--max-pose-wait", args.max_pose_wait)?;
    let status_every = seconds("--status-every", args.status_every)?;
    let discovery = seconds("--discovery-timeout", args.discovery_timeout)?;
    let checkpoint_every = args
        .checkpoint_every
        .map(|s| seconds("--checkpoint-every", s))
        .transpose()?;
    if let Some(t) = args.sources.threads {
        topomap::limits::check("--threads", t, topomap::limits::THREADS)?;
    }
    let robot_opts = args.sources.robot_options()?;
    let (feed, sources, recording) = match &args.play {
        Some(play) => {
            let sources = Sources::of_recording(play, &robot_opts).map_err(robot_error)?;
            // The image messages the recording holds, counted as `map` counts them (its poses read the same way).
            let items = robot::open(play, &robot_opts).map_err(robot_error)?.items() as usize;
            let recording = CheckpointInput {
                file: play.display().to_string(),
                frames: items,
            };
            (Feed::Play(play.clone()), sources, Some(recording))
        }
        None => {
            let network = Network::join(args.domain_id)?;
            let sources = network.discover(&robot_opts, discovery)?;
            status!(
                "ROS 2 domain {}: images from {}, poses from {}",
                network.participant.domain_id(),
                sources.image_topic,
                match &sources.pose {
                    PoseSource::Topic(t) => t.clone(),
                    PoseSource::Tf { parent, child } => format!("/tf ({child} in {parent})"),
                }
            );
            (Feed::Network(Box::new(network)), sources, None)
        }
    };
    let dataset = args
        .play
        .clone()
        .unwrap_or_else(|| "the ROS 2 network".into());
    let (weights, _) = args.sources.options()?.extract_options(&dataset)?;
    let mut net = load_extractor(&weights, args.sources.reference_cnn, args.sources.precision)?;
    if let Some(threads) = args.sources.threads {
        net = net.with_threads(threads).map_err(anyhow::Error::new)?;
    }
    let places = args
        .model
        .as_deref()
        .map(|m| {
            topomap::classifier::PlaceModel::load(m)
                .map_err(topomap::io::error::bad)
                .with_context(|| format!("--model {}", m.display()))
        })
        .transpose()?;
    let task = if args.localize {
        Task::Localize { top: args.top }
    } else {
        Task::Map
    };
    let fast = args.play.is_some() && args.rate == 0.0;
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
        recording,
        task,
        places,
    };
    let (intake, mut worker) = live::start(net, opts)?;
    let intake = Arc::new(intake);
    let mut outputs = match &feed {
        Feed::Network(network) => Some(Outputs::new(
            &network.participant,
            robot_opts.tf_frames.0.trim_start_matches('/'),
        )?),
        Feed::Play(_) => None,
    };

    // SIGINT and SIGTERM ask the run to stop: the map is written and the program exits 0.
    signals::catch_ctrl_c()?;
    let term = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&term))
        .context("installing the SIGTERM handler")?;
    let stop_asked = || signals::interrupted() || term.load(Ordering::Relaxed);

    let topics = sources.topics();
    let rate = args.rate;
    let feeder_intake = Arc::clone(&intake);
    let receiving = AtomicBool::new(true);
    let mut finished = false;
    let mut last_status = Instant::now();
    let stdout = std::io::stdout();
    let result: Result<()> = std::thread::scope(|scope| {
        let receiving = &receiving;
        let feeder = match &feed {
            Feed::Play(play) => scope.spawn(move || replay(play, &topics, rate, &feeder_intake)),
            // The participant outlives the scope: the final map is published after it.
            Feed::Network(network) => {
                scope.spawn(move || network.receive(&sources, &feeder_intake, receiving))
            }
        };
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
                        if let Some(out) = &outputs {
                            out.pose(u.stamp, position)?;
                        }
                    }
                }
                Ok(_) => {}
                Err(e) => break Err(e),
            }
            if let Some(out) = &mut outputs {
                out.map(&worker)?;
            }
            for w in worker.take_warnings() {
                status!("warning: {} (further ones are counted)", w.what);
            }
            if last_status.elapsed() >= status_every {
                let line = worker.status().to_string();
                status!("{line}");
                if let Some(out) = &outputs {
                    out.status(&line)?;
                }
                last_status = Instant::now();
            }
        };
        // A stream off the network has no end: once it is stopped, the images it sent are mapped as those of a
        // recording at its end are (those waiting for a pose placed on the poses there are), within a second.
        if outputs.is_some() && outcome.is_ok() && !finished {
            receiving.store(false, Ordering::Relaxed);
            intake.finish();
            let deadline = Instant::now() + Duration::from_secs(1);
            while Instant::now() < deadline {
                match worker.step(Duration::from_millis(20)) {
                    Ok(Outcome::Closed) => {
                        finished = true;
                        break;
                    }
                    Ok(_) => {}
                    Err(e) => return Err(e),
                }
            }
        }
        intake.stop();
        let fed = feeder
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the feeding thread panicked")));
        outcome.and(fed)
    });
    for w in worker.take_warnings() {
        status!("warning: {} (further ones are counted)", w.what);
    }
    let status = worker.status();
    // The map is written whatever stopped the run, so that none of its work is lost.
    let saved = worker.save(finished && result.is_ok());
    if let Some(mut out) = outputs {
        // The final map, for whoever listens last, delivered before the participant leaves.
        let _ = out.flush(&worker);
        out.close(DELIVERY_WAIT);
    }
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

/// Where the messages come from.
enum Feed {
    /// A recording, replayed.
    Play(PathBuf),
    /// A ROS 2 network (a participant is large).
    Network(Box<Network>),
}

/// The node on a ROS 2 network.
struct Network {
    participant: Participant,
}

/// The name the node has on the network.
const NODE_NAME: &str = "topomap";

impl Network {
    /// Joins domain `domain_id`, else the one ROS_DOMAIN_ID names, else 0.
    fn join(domain_id: Option<u16>) -> Result<Network> {
        let domain = match domain_id {
            Some(d) => d,
            None => match std::env::var("ROS_DOMAIN_ID") {
                Ok(v) if !v.trim().is_empty() => v
                    .trim()
                    .parse()
                    .map_err(|_| bad_input!("ROS_DOMAIN_ID={v:?} is not a domain id (0 to 232)"))?,
                _ => 0,
            },
        };
        let participant =
            Participant::new(domain, NODE_NAME).map_err(|e| bad_input!("--domain-id: {e}"))?;
        Ok(Network { participant })
    }

    /// The image and pose topics, chosen among those discovered by the recording readers' rules, waiting up to
    /// `timeout` for them to appear.
    fn discover(&self, opts: &robot::Options, timeout: Duration) -> Result<Sources> {
        let what = PathBuf::from(format!("ROS 2 domain {}", self.participant.domain_id()));
        let deadline = Instant::now() + timeout;
        loop {
            let topics: Vec<(String, String)> = self
                .participant
                .topics()
                .into_iter()
                .map(|t| (t.topic, t.ros_type))
                .collect();
            match Sources::choose(&what, &topics, opts) {
                Ok(sources) if has_pose_topic(&sources, &topics) => return Ok(sources),
                Ok(_) if Instant::now() < deadline => {}
                Err(_) if Instant::now() < deadline => {}
                Ok(_) => {
                    return Err(bad_input!(
                        "{}: no pose topic appeared within --discovery-timeout",
                        what.display()
                    ))
                }
                Err(e) => return Err(robot_error(e)),
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Pushes every message of the chosen topics to `intake` as it arrives, timed on one clock from now, until
    /// `receiving` turns false or the intake stops.
    fn receive(&self, sources: &Sources, intake: &Intake, receiving: &AtomicBool) -> Result<()> {
        let start = Instant::now();
        let mut subscriptions = Vec::new();
        for topic in sources.topics() {
            let Some(info) = self
                .participant
                .topics()
                .into_iter()
                .find(|t| t.topic == topic)
            else {
                // /tf_static beside /tf is optional.
                continue;
            };
            let qos = if topic == "/tf_static" {
                Qos::Latched
            } else {
                Qos::SensorData
            };
            let sub = self
                .participant
                .subscribe(&topic, &info.ros_type, qos)
                .map_err(|e| anyhow::anyhow!("subscribing to {topic}: {e}"))?;
            subscriptions.push((sub, info.ros_type));
        }
        let running = || receiving.load(Ordering::Relaxed) && !intake.stopped();
        std::thread::scope(|scope| {
            for (mut sub, ros_type) in subscriptions {
                scope.spawn(move || receive_one(&mut sub, &ros_type, intake, start, &running));
            }
        });
        Ok(())
    }
}

/// The one topic's messages to `intake` while `running`.
fn receive_one(
    sub: &mut Subscription,
    ros_type: &str,
    intake: &Intake,
    start: Instant,
    running: &dyn Fn() -> bool,
) {
    let topic = sub.topic().to_string();
    while running() {
        let now = || start.elapsed().as_nanos() as u64;
        match sub.recv_timeout(Duration::from_millis(50)) {
            Some(Ok(m)) => intake.push(Message::cdr(&topic, ros_type, m.data, now())),
            // A sample the DDS layer could not hand on is left out, as a malformed message would be.
            Some(Err(e)) => status!("warning: {topic}: {e}"),
            None => intake.tick(now()),
        }
    }
}

/// Whether the pose source's topic (or /tf) has been discovered, not only named.
fn has_pose_topic(sources: &Sources, topics: &[(String, String)]) -> bool {
    let seen = |name: &str| topics.iter().any(|(t, _)| t == name);
    seen(&sources.image_topic)
        && match &sources.pose {
            PoseSource::Topic(t) => seen(t),
            PoseSource::Tf { .. } => seen("/tf"),
        }
}

/// What the node publishes: the map as markers, its graph, a status line, the pose of the best node.
struct Outputs {
    markers: Publisher,
    graph: GraphPublisher,
    status: Publisher,
    pose: Publisher,
    frame: String,
    /// When markers were last published, and the map's (nodes, edges, steps) then.
    shown: Option<(Instant, (usize, usize, u64))>,
}

/// Markers go out at most this often.
const MARKER_PERIOD: Duration = Duration::from_secs(1);

/// How long a stopped node waits for its subscribers to acknowledge the final map: a stop takes at most a
/// second of mapping what was received, and this on top.
const DELIVERY_WAIT: Duration = Duration::from_millis(500);

impl Outputs {
    fn new(participant: &Participant, frame: &str) -> Result<Outputs> {
        let publisher = |topic: &str, ros_type: &str, qos| {
            participant
                .publisher(topic, ros_type, qos)
                .map_err(|e| anyhow::anyhow!("publishing {topic}: {e}"))
        };
        Ok(Outputs {
            markers: publisher(
                "/topomap/markers",
                "visualization_msgs/msg/MarkerArray",
                Qos::Reliable,
            )?,
            graph: GraphPublisher::start(publisher(
                "/topomap/graph",
                "std_msgs/msg/String",
                Qos::Latched,
            )?),
            status: publisher("/topomap/status", "std_msgs/msg/String", Qos::Reliable)?,
            pose: publisher(
                "/topomap/pose",
                "geometry_msgs/msg/PoseStamped",
                Qos::Reliable,
            )?,
            frame: frame.to_string(),
            shown: None,
        })
    }

    /// Publishes the map when it has changed and a period has passed since it last went out.
    fn map(&mut self, worker: &Worker) -> Result<()> {
        let map = worker.map();
        let state = (map.len(), map.edge_count(), map.steps());
        if let Some((at, shown)) = self.shown {
            if shown == state || at.elapsed() < MARKER_PERIOD {
                return Ok(());
            }
        }
        self.shown = Some((Instant::now(), state));
        self.flush(worker)
    }

    /// Publishes the map now: its markers, and its graph if that changed.
    fn flush(&mut self, worker: &Worker) -> Result<()> {
        let map = worker.map();
        let d = map.position_dims();
        let point = |j: usize| -> [f64; 3] {
            let p = &map.positions()[j * d..(j + 1) * d];
            [p[0], p[1], p.get(2).copied().unwrap_or(0.0)]
        };
        let places = worker.places();
        let nodes: Vec<msgs::NodeMarker> = (0..map.len())
            .map(|j| {
                let place = places.as_ref().and_then(|p| p.get(j));
                let rgba = match place {
                    Some((class, _, _)) => {
                        let c = topomap::eval::figure::class_colour(*class);
                        [
                            c.0 as f32 / 255.0,
                            c.1 as f32 / 255.0,
                            c.2 as f32 / 255.0,
                            1.0,
                        ]
                    }
                    None => [0.2, 0.5, 0.9, 1.0],
                };
                msgs::NodeMarker {
                    id: j as i32,
                    position: point(j),
                    rgba,
                    label: place.map(|(_, name, _)| name.as_str()),
                }
            })
            .collect();
        let edges: Vec<[[f64; 3]; 2]> = map.edges().map(|(a, b)| [point(a), point(b)]).collect();
        let stamp = msgs::Stamp::from_nanos(unix_nanos());
        self.markers
            .publish(&msgs::markers(&self.frame, stamp, &nodes, &edges))
            .map_err(|e| anyhow::anyhow!("/topomap/markers: {e}"))?;
        self.graph.offer(map.clone(), places)
    }

    /// Publishes what is left of the graph and waits up to `within`, for all the topics together, until their
    /// reliable subscribers have every message; a subscriber that does not answer is told nothing more.
    fn close(self, within: Duration) {
        let deadline = Instant::now() + within;
        let graph = self.graph.close();
        for publisher in [&self.markers, &self.status, &self.pose]
            .into_iter()
            .chain(&graph)
        {
            publisher.delivered(deadline.saturating_duration_since(Instant::now()));
        }
    }

    fn status(&self, line: &str) -> Result<()> {
        self.status
            .publish(&msgs::string(line))
            .map_err(|e| anyhow::anyhow!("/topomap/status: {e}"))
    }

    /// The best node's position for the frame stamped `stamp` (seconds).
    fn pose(&self, stamp: f64, position: &[f64]) -> Result<()> {
        let p = [
            position[0],
            position.get(1).copied().unwrap_or(0.0),
            position.get(2).copied().unwrap_or(0.0),
        ];
        let stamp = msgs::Stamp::from_nanos((stamp.max(0.0) * 1e9) as u64);
        self.pose
            .publish(&msgs::pose_stamped(
                &self.frame,
                stamp,
                p,
                [0.0, 0.0, 0.0, 1.0],
            ))
            .map_err(|e| anyhow::anyhow!("/topomap/pose: {e}"))
    }
}

/// The graph on `/topomap/graph`, written and published on a thread of its own: its JSON holds every node's c
/// and δ, which for a map of thousands of nodes takes longer than a frame, so the mapping thread hands over a
/// copy of the map and goes on. A copy not yet taken up is replaced by a newer one; the graph is published
/// when it changed. Closing (or dropping) it publishes the last copy handed over, then ends the thread.
struct GraphPublisher {
    shared: Arc<GraphShared>,
    thread: Option<std::thread::JoinHandle<Publisher>>,
}

type Places = Option<Vec<(usize, String, f32)>>;

#[derive(Default)]
struct GraphState {
    /// The newest copy not yet taken up.
    next: Option<(topomap::Map, Places)>,
    closed: bool,
    /// The first failure to write or publish the graph.
    failed: Option<String>,
}

#[derive(Default)]
struct GraphShared {
    state: std::sync::Mutex<GraphState>,
    wake: std::sync::Condvar,
}

impl GraphPublisher {
    fn start(publisher: Publisher) -> GraphPublisher {
        let shared = Arc::new(GraphShared::default());
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::spawn(move || publish_graphs(&shared, publisher))
        };
        GraphPublisher {
            shared,
            thread: Some(thread),
        }
    }

    /// Hands over a copy of the map (and its nodes' places) to publish; an error if an earlier one failed.
    fn offer(&self, map: topomap::Map, places: Places) -> Result<()> {
        let mut state = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = &state.failed {
            return Err(anyhow::anyhow!("/topomap/graph: {e}"));
        }
        state.next = Some((map, places));
        self.shared.wake.notify_one();
        Ok(())
    }

    /// Publishes the last copy handed over and ends the thread; its publisher, unless the thread panicked.
    fn close(mut self) -> Option<Publisher> {
        self.end()
    }

    fn end(&mut self) -> Option<Publisher> {
        self.shared
            .state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .closed = true;
        self.shared.wake.notify_one();
        self.thread.take().and_then(|thread| thread.join().ok())
    }
}

impl Drop for GraphPublisher {
    fn drop(&mut self) {
        self.end();
    }
}

/// The graph thread: each copy handed over, written and published if it changed, until closed with none left;
/// then gives its publisher back.
fn publish_graphs(shared: &GraphShared, publisher: Publisher) -> Publisher {
    let mut last = String::new();
    loop {
        let (map, places) = {
            let mut state = shared.state.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                if let Some(next) = state.next.take() {
                    break next;
                }
                if state.closed {
                    return publisher;
                }
                state = shared.wake.wait(state).unwrap_or_else(|e| e.into_inner());
            }
        };
        let published = live::graph_json(&map, places.as_deref()).and_then(|graph| {
            if graph != last {
                publisher
                    .publish(&msgs::string(&graph))
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                last = graph;
            }
            Ok(())
        });
        if let Err(e) = published {
            let mut state = shared.state.lock().unwrap_or_else(|e| e.into_inner());
            state.failed.get_or_insert_with(|| format!("{e:#}"));
        }
    }
}

/// Now, in nanoseconds since the Unix epoch.
fn unix_nanos() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Feeds the recording's messages to `intake` in file order, paced by their log times at `rate` (0: as fast as
/// the worker takes the images), until its end or until the run stops. A recording that cannot be read further
/// stops the run (its map is written as a checkpoint).
fn replay(path: &Path, topics: &[String], rate: f64, intake: &Intake) -> Result<()> {
    let fed = feed(path, topics, rate, intake);
    if fed.is_err() {
        intake.stop();
    }
    fed
}

fn feed(path: &Path, topics: &[String], rate: f64, intake: &Intake) -> Result<()> {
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
