//! A map built while the camera streams: raw messages in, one at a time, as a robot's middleware or a
//! recording's replay delivers them; map updates (or localizations) out, with bounded latency and memory.
//!
//! ```text
//! Intake::push(message)    images placed on the pose stream (topomap_io::robot::live::Placer), then queued:
//!                          Queue::Newest holds one frame, a newer one replaces it (counted as superseded);
//!                          Queue::All keeps every frame (a replay as fast as possible: nothing dropped)
//! Worker::step()           the queued frame decoded, its features extracted, mapped (Pipeline, Eqs. 1-6) or
//!                          localized (Eqs. 7-10); checkpoints written every `checkpoint_every`. While nothing
//!                          is queued, the image the queue would take next (the newest waiting for its pose,
//!                          or the oldest with Queue::All) is decoded and extracted ahead: its pose is needed
//!                          only by the map's step, so the wait for it overlaps the network
//! latency                  from Intake::push to the end of the step that mapped the frame, over the last
//!                          LATENCY_WINDOW frames
//! ```
//!
//! The two halves share one lock and may run on two threads ([`start`](crate::live::start) gives both): the intake never waits for
//! the network, the worker waits for frames. Memory does not grow with the frames but for the map itself.
//!
//! A replayed recording is recorded in the map file as `topomap map` records it (its name and image count, and
//! how far the run got), so a replay that drops nothing writes the same file as `topomap map`, and each can
//! continue the other's checkpoint.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Result;
use topomap_classifier::PlaceModel;
use topomap_io::bad_input;
use topomap_io::error::bad;
use topomap_io::mapfile::{self, Checkpoint, CheckpointInput, Extras};
use topomap_io::provenance::Provenance;
use topomap_io::robot::live::{
    Counts, Dropped, Encoded, Malformed, Message, PlaceOptions, Placed, Placer, Sources, Warning,
};
use topomap_mapper::{Map, Step};
use topomap_model::Extractor;

use crate::run::{MapOptions, MapRun, ParamOverrides};
use crate::Pipeline;

/// Latencies kept for the percentiles: the last this many frames.
pub const LATENCY_WINDOW: usize = 1024;

/// How the frames placed wait for the worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Queue {
    /// A queue of depth one: the newest frame wins, every frame it replaces is dropped and counted.
    #[default]
    Newest,
    /// Every frame waits its turn: for a replay as fast as the worker goes (its reader waits for the worker).
    All,
}

/// What the worker does with each frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    /// Grow the map (Eqs. 1–6).
    Map,
    /// Localize each frame on the map it was started with, without changing it: the best `top` nodes by
    /// Eqs. 7–10.
    Localize {
        /// How many nodes to list.
        top: usize,
    },
}

/// What an online run is asked to do.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Where the map is written (atomically), checkpoints too; unused when localizing.
    pub output: PathBuf,
    /// A map to continue (a checkpoint continues after its last frame, given the same recording), or the map
    /// to localize on.
    pub resume: Option<PathBuf>,
    /// Parameters asked for (a resumed map keeps its own).
    pub params: ParamOverrides,
    /// Position dimensions mapped: 2 (x, y) or 3 (x, y, z).
    pub dims: usize,
    /// The topics read.
    pub sources: Sources,
    /// How images are placed on the poses.
    pub place: PlaceOptions,
    /// How frames wait for the worker.
    pub queue: Queue,
    /// Write the map this often while mapping (after the step that passes it).
    pub checkpoint_every: Option<Duration>,
    /// The recording replayed, recorded in the map file as `topomap map` records its input (its name as given
    /// and its image messages); `None` for a live stream.
    pub recording: Option<CheckpointInput>,
    /// Map or localize.
    pub task: Task,
    /// A place model: the current node's place in the status, every node's in the graph.
    pub places: Option<PlaceModel>,
}

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            output: PathBuf::new(),
            resume: None,
            params: ParamOverrides::default(),
            dims: 2,
            sources: Sources {
                image_topic: String::new(),
                pose: topomap_io::robot::live::PoseSource::Topic(String::new()),
            },
            place: PlaceOptions::default(),
            queue: Queue::Newest,
            checkpoint_every: None,
            recording: None,
            task: Task::Map,
            places: None,
        }
    }
}

/// What the intake and the worker share.
struct State {
    placer: Placer,
    queue: VecDeque<Placed>,
    policy: Queue,
    /// The intake has ended its stream.
    closed: bool,
    /// The worker is running a frame.
    busy: bool,
    /// The stream was ended at once ([`Intake::stop`]).
    stopped: bool,
    mapped: u64,
    latencies: VecDeque<Duration>,
    /// The image the worker has decoded and extracted ahead of its pose (or is doing so).
    early: Option<u64>,
}

impl State {
    /// The image waiting for its pose that the worker would take next and has not started: the newest, or
    /// the oldest when every frame is mapped.
    fn early_candidate(&self) -> Option<(u64, Encoded)> {
        let next = self.placer.waiting_image(self.policy == Queue::Newest)?;
        (self.early != Some(next.0)).then_some(next)
    }
}

struct Shared {
    state: Mutex<State>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A worker that panicked holding the lock leaves counters, never a torn frame: carry on.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The receiving half: messages in. Cheap: it places images and queues them, never decodes or extracts.
pub struct Intake {
    shared: Arc<Shared>,
}

impl Intake {
    /// Takes one message (other topics are ignored).
    pub fn push(&self, message: Message) {
        let mut s = self.shared.lock();
        let placed = s.placer.push(message);
        enqueue(&mut s, placed);
        drop(s);
        self.shared.changed.notify_all();
    }

    /// Drops the images whose pose has not come within the wait, `now_ns` on the receive clock: for a stream
    /// that has gone quiet.
    pub fn tick(&self, now_ns: u64) {
        self.shared.lock().placer.tick(now_ns);
    }

    /// The end of the stream: the images still waiting for poses are placed on the poses received (as a
    /// recording reader places them) or dropped, and the worker ends once it has run the queue.
    pub fn finish(&self) {
        let mut s = self.shared.lock();
        let placed = s.placer.finish();
        enqueue(&mut s, placed);
        s.closed = true;
        drop(s);
        self.shared.changed.notify_all();
    }

    /// Ends the stream at once: the frames queued or waiting for poses are left unmapped, and the worker ends
    /// after the frame it runs.
    pub fn stop(&self) {
        let mut s = self.shared.lock();
        s.queue.clear();
        s.closed = true;
        s.stopped = true;
        drop(s);
        self.shared.changed.notify_all();
    }

    /// Whether [`Intake::stop`] was called.
    pub fn stopped(&self) -> bool {
        self.shared.lock().stopped
    }

    /// Waits up to `wait` until a frame is queued, an image waits for its pose that the worker has not started
    /// ahead, or the stream has ended: for a worker on a thread of its own that others share between its steps
    /// (it then steps without waiting, so that it holds the worker only while a frame runs). Whether one came.
    pub fn wait_for_frame(&self, wait: Duration) -> bool {
        let deadline = Instant::now() + wait;
        let mut s = self.shared.lock();
        loop {
            if !s.queue.is_empty() || s.closed || s.early_candidate().is_some() {
                return true;
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            s = self
                .shared
                .changed
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Waits until the worker has taken every queued frame and finished the one it runs (or the run stopped).
    pub fn wait_idle(&self) {
        let mut s = self.shared.lock();
        while (!s.queue.is_empty() || s.busy) && !s.stopped {
            s = self
                .shared
                .changed
                .wait(s)
                .unwrap_or_else(|e| e.into_inner());
        }
    }
}

fn enqueue(s: &mut State, placed: Vec<Placed>) {
    for p in placed {
        if s.policy == Queue::Newest && s.queue.pop_front().is_some() {
            s.placer.count_dropped(Dropped::Superseded);
        }
        s.queue.push_back(p);
    }
}

/// One frame the worker ran.
#[derive(Debug, Clone, PartialEq)]
pub struct Update {
    /// The frame's place among the image topic's messages, from 0.
    pub item: u64,
    /// Its `header.stamp`, seconds.
    pub stamp: f64,
    /// Its position (the first `dims` of x, y, z).
    pub position: Vec<f64>,
    /// From its arrival to the end of this step.
    pub latency: Duration,
    /// What the frame did.
    pub event: Event,
}

/// What a frame did to the map, or where it was localized.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// The mapping step (Eqs. 1–6): a node inserted, or a node visited; see [`Event::habituated`].
    Mapped(Step),
    /// The best nodes, as (node, activation), best first (Eqs. 7–10), and the best one's position.
    Localized {
        /// (node, activation), best first.
        top: Vec<(usize, f32)>,
        /// The best node's position.
        position: Vec<f64>,
    },
}

impl Event {
    /// Whether a node was inserted.
    pub fn inserted(&self) -> Option<usize> {
        match self {
            Event::Mapped(s) if s.inserted => Some(s.winner),
            _ => None,
        }
    }

    /// The node visited (the winner of Eq. 2) when none was inserted.
    pub fn visited(&self) -> Option<usize> {
        match self {
            Event::Mapped(s) if !s.inserted => Some(s.winner),
            _ => None,
        }
    }

    /// The nodes that consolidated the frame (Eqs. 4, 6), ascending.
    pub fn consolidated(&self) -> &[usize] {
        match self {
            Event::Mapped(s) => &s.consolidated,
            Event::Localized { .. } => &[],
        }
    }

    /// Whether habituation held the visited node back from consolidating the frame.
    pub fn habituated(&self) -> bool {
        match self {
            Event::Mapped(s) => !s.inserted && !s.consolidated.contains(&s.winner),
            Event::Localized { .. } => false,
        }
    }
}

/// What one call of [`Worker::step`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// A frame was mapped or localized.
    Update(Update),
    /// A frame did not decode (counted as malformed).
    Undecodable,
    /// No frame came within the wait.
    Idle,
    /// The intake has finished and every frame was run.
    Closed,
}

/// The running state of an online run, for a status line or message.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    /// Messages seen, drops and malformations.
    pub counts: Counts,
    /// Frames mapped (or localized).
    pub mapped: u64,
    /// Images waiting for their pose.
    pub waiting: usize,
    /// Frames run whose features were extracted while their pose was still to come.
    pub ahead: u64,
    /// Median latency from arrival to the map's update, over the last [`LATENCY_WINDOW`] frames.
    pub latency_p50: Option<Duration>,
    /// Its 95th percentile.
    pub latency_p95: Option<Duration>,
    /// The map's nodes and edges.
    pub nodes: usize,
    /// The map's edges.
    pub edges: usize,
    /// The node last visited (mapping) or the best node of the last frame (localizing).
    pub node: Option<usize>,
    /// Its place, by the place model, with the model's probability.
    pub place: Option<(String, f32)>,
    /// Its three most probable ImageNet objects, through the network's fc layer.
    pub objects: Vec<(String, f32)>,
    /// The last frame's best nodes when localizing, (node, activation).
    pub top: Vec<(usize, f32)>,
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let c = &self.counts;
        let dropped: u64 = c.dropped.iter().sum();
        let malformed: u64 = c.malformed.iter().sum();
        write!(
            f,
            "frames {} received, {} mapped, {} dropped",
            c.images, self.mapped, dropped
        )?;
        let reasons: Vec<String> = Dropped::ALL
            .iter()
            .filter(|r| c.dropped(**r) > 0)
            .map(|r| format!("{} {}", c.dropped(*r), r.name()))
            .collect();
        if !reasons.is_empty() {
            write!(f, " ({})", reasons.join(", "))?;
        }
        write!(f, ", {malformed} malformed")?;
        let kinds: Vec<String> = Malformed::ALL
            .iter()
            .filter(|k| c.malformed(**k) > 0)
            .map(|k| format!("{} {}", c.malformed(*k), k.name()))
            .collect();
        if !kinds.is_empty() {
            write!(f, " ({})", kinds.join(", "))?;
        }
        write!(f, "; {} poses", c.poses)?;
        if let (Some(p50), Some(p95)) = (self.latency_p50, self.latency_p95) {
            write!(
                f,
                "; latency p50 {:.1} ms, p95 {:.1} ms",
                p50.as_secs_f64() * 1e3,
                p95.as_secs_f64() * 1e3
            )?;
        }
        write!(f, "; {} nodes, {} edges", self.nodes, self.edges)?;
        if let Some(j) = self.node {
            write!(f, "; node {j}")?;
            if let Some((place, p)) = &self.place {
                write!(f, " {place} ({p:.2})")?;
            }
            if !self.objects.is_empty() {
                let objects: Vec<String> = self
                    .objects
                    .iter()
                    .map(|(o, p)| format!("{o} {p:.2}"))
                    .collect();
                write!(f, " [{}]", objects.join(", "))?;
            }
        }
        Ok(())
    }
}

/// The working half: frames in from the intake, the map out.
pub struct Worker {
    shared: Arc<Shared>,
    pipeline: Pipeline,
    task: Task,
    dims: usize,
    output: PathBuf,
    provenance: Option<Provenance>,
    recording: Option<CheckpointInput>,
    /// The position reached in the recording: (input, item), as a checkpoint records it.
    reached: (usize, usize),
    checkpoint_every: Option<Duration>,
    last_write: Instant,
    /// The map changed since it was last written.
    dirty: bool,
    places: Option<PlaceModel>,
    last_top: Vec<(usize, f32)>,
    /// The features of an image extracted before its pose came.
    early: Option<Early>,
    /// Frames run on features extracted ahead.
    ahead: u64,
}

/// An image's features (or why it did not decode), extracted before the image was placed.
struct Early {
    item: u64,
    features: Result<Vec<f32>, (Malformed, String)>,
}

/// An online run over `options.sources` with `extractor`: the map to continue (or localize on) read and checked
/// as `topomap map --resume` checks it, the output checked writable; the halves to feed and to run.
pub fn start(extractor: Extractor, options: LiveOptions) -> Result<(Intake, Worker)> {
    let LiveOptions {
        output,
        resume,
        params,
        dims,
        sources,
        place,
        queue,
        checkpoint_every,
        recording,
        task,
        places,
    } = options;
    if !(2..=3).contains(&dims) {
        return Err(bad_input!("--dims must be 2 or 3, not {dims}"));
    }
    if checkpoint_every.is_some_and(|d| d.is_zero()) {
        return Err(bad_input!("--checkpoint-every must be more than 0 seconds"));
    }
    let mut placer = Placer::new(sources, place);
    let (pipeline, provenance, reached) = match task {
        Task::Localize { top } => {
            crate::limits::check("--top", top, crate::limits::TOP)?;
            let Some(path) = resume else {
                return Err(bad_input!("localizing needs a map (--map)"));
            };
            let pipeline = Pipeline::load(&path, extractor).map_err(|e| {
                if e.is_bad_input() {
                    bad(e)
                } else {
                    anyhow::Error::new(e)
                }
            })?;
            if pipeline.map().is_empty() {
                return Err(bad_input!("{}: the map has no nodes", path.display()));
            }
            (pipeline, None, (0, 0))
        }
        Task::Map => {
            let inputs: Vec<PathBuf> = recording.iter().map(|r| PathBuf::from(&r.file)).collect();
            let run = MapRun::new(
                inputs,
                &[],
                MapOptions {
                    output: output.clone(),
                    resume,
                    params,
                    checkpoint_every: None,
                },
            )?;
            let record: Vec<CheckpointInput> = recording.iter().cloned().collect();
            let start = run.online(&record, Some(Provenance::of_extractor(&extractor)))?;
            let c = start.continued;
            let map = match c.map {
                Some(map) => {
                    if map.feature_dims() != extractor.dim() || map.position_dims() != dims {
                        return Err(bad_input!(
                            "--resume: the map holds {}-d positions and {}-d features; this run gives {dims}-d positions and {}-d features",
                            map.position_dims(),
                            map.feature_dims(),
                            extractor.dim()
                        ));
                    }
                    map
                }
                None => Map::new(start.params, dims, extractor.dim()).map_err(bad)?,
            };
            placer.skip_images_before(c.start.1 as u64);
            let pipeline = Pipeline::from_map(extractor, map).map_err(anyhow::Error::new)?;
            (pipeline, c.provenance, c.start)
        }
    };
    if let Some(model) = &places {
        let dim = pipeline.extractor().dim();
        if model.input_dim() != dim {
            return Err(bad_input!(
                "--model: the place model takes {}-d features, the network gives {dim}-d",
                model.input_dim()
            ));
        }
    }
    // What the network sets up on its first image (its buffers, each of its threads' scratch space) is set up
    // here, on a frame of the camera's usual size, before the stream starts: the first frames then take as long
    // as the others instead of adding their set-up to the latency.
    pipeline
        .extractor()
        .features_of_image(&image::RgbImage::new(640, 480))
        .map_err(anyhow::Error::new)?;
    let shared = Arc::new(Shared {
        state: Mutex::new(State {
            placer,
            queue: VecDeque::new(),
            policy: queue,
            closed: false,
            busy: false,
            stopped: false,
            mapped: 0,
            latencies: VecDeque::with_capacity(LATENCY_WINDOW),
            early: None,
        }),
        changed: Condvar::new(),
    });
    let worker = Worker {
        shared: Arc::clone(&shared),
        pipeline,
        task,
        dims,
        output,
        provenance,
        recording,
        reached,
        checkpoint_every,
        last_write: Instant::now(),
        dirty: false,
        places,
        last_top: Vec::new(),
        early: None,
        ahead: 0,
    };
    Ok((Intake { shared }, worker))
}

impl Worker {
    /// Runs the next frame, waiting up to `wait` for one; while none is queued, decodes and extracts ahead the
    /// image that waits for its pose.
    pub fn step(&mut self, wait: Duration) -> Result<Outcome> {
        let deadline = Instant::now() + wait;
        let placed = {
            let mut s = self.shared.lock();
            loop {
                if let Some(p) = s.queue.pop_front() {
                    s.busy = true;
                    break p;
                }
                if s.closed {
                    return Ok(Outcome::Closed);
                }
                if let Some((item, image)) = s.early_candidate() {
                    s.early = Some(item);
                    drop(s);
                    let features = self.features_of(&image)?;
                    self.early = Some(Early { item, features });
                    s = self.shared.lock();
                    continue;
                }
                let now = Instant::now();
                if now >= deadline {
                    return Ok(Outcome::Idle);
                }
                s = self
                    .shared
                    .changed
                    .wait_timeout(s, deadline - now)
                    .unwrap_or_else(|e| e.into_inner())
                    .0;
            }
        };
        let outcome = self.run(&placed);
        let mut s = self.shared.lock();
        s.busy = false;
        if let Ok(Outcome::Update(u)) = &outcome {
            s.mapped += 1;
            if s.latencies.len() == LATENCY_WINDOW {
                s.latencies.pop_front();
            }
            s.latencies.push_back(u.latency);
        }
        drop(s);
        self.shared.changed.notify_all();
        let outcome = outcome?;
        if self.checkpoint_due() {
            self.write(self.reached)?;
        }
        Ok(outcome)
    }

    /// The features of an image, or why it does not decode (an error only if the network failed).
    fn features_of(&self, image: &Encoded) -> Result<Result<Vec<f32>, (Malformed, String)>> {
        Ok(match image.decode() {
            Ok(img) => Ok(self
                .pipeline
                .extractor()
                .features_of_image(&img)
                .map_err(anyhow::Error::new)?),
            Err(e) => Err(e),
        })
    }

    fn run(&mut self, placed: &Placed) -> Result<Outcome> {
        // Features extracted ahead are this frame's, or a later one's (kept for it), or those of an earlier one
        // that the queue passed over.
        self.early.take_if(|e| e.item < placed.item);
        let features = match self.early.take_if(|e| e.item == placed.item) {
            Some(e) => {
                self.ahead += 1;
                e.features
            }
            None => self.features_of(&placed.image)?,
        };
        let v = match features {
            Ok(v) => v,
            Err((kind, what)) => {
                let mut s = self.shared.lock();
                let what = format!(
                    "topic {} message #{}: {what}",
                    s.placer.sources().image_topic,
                    placed.item
                );
                s.placer.count_malformed(kind, what);
                return Ok(Outcome::Undecodable);
            }
        };
        let position = placed.position[..self.dims].to_vec();
        let event = match self.task {
            Task::Map => {
                let step = self
                    .pipeline
                    .push_features(&v, &position)
                    .map_err(anyhow::Error::new)?;
                self.dirty = true;
                let item = placed.item as usize + 1;
                self.reached = match &self.recording {
                    Some(r) if item >= r.frames => (1, 0),
                    _ => (0, item),
                };
                Event::Mapped(step)
            }
            Task::Localize { top } => {
                let top = self
                    .pipeline
                    .localize_features(&v, top)
                    .map_err(anyhow::Error::new)?;
                let best = top.first().map_or(0, |t| t.0);
                self.last_top = top.clone();
                Event::Localized {
                    top,
                    position: self.pipeline.map().node(best).position.to_vec(),
                }
            }
        };
        Ok(Outcome::Update(Update {
            item: placed.item,
            stamp: placed.stamp,
            position,
            latency: placed.arrived.elapsed(),
            event,
        }))
    }

    fn checkpoint_due(&self) -> bool {
        self.dirty
            && self
                .checkpoint_every
                .is_some_and(|every| self.last_write.elapsed() >= every)
    }

    fn write(&mut self, at: (usize, usize)) -> Result<()> {
        mapfile::save_with(self.pipeline.map(), &self.extras(at), &self.output)?;
        self.last_write = Instant::now();
        self.dirty = false;
        Ok(())
    }

    /// What the map file holds besides the map, the recording reached at (input, item).
    fn extras(&self, (input, frame): (usize, usize)) -> Extras {
        Extras {
            provenance: self.provenance.clone(),
            checkpoint: self.recording.as_ref().map(|r| Checkpoint {
                inputs: vec![r.clone()],
                input,
                frame,
            }),
        }
    }

    /// Writes the map file [`Worker::save`] writes to `path` instead of the output (the output's checkpoints
    /// go on as before); as bad input when nothing was mapped or when localizing.
    pub fn save_to(&self, path: &std::path::Path, finished: bool) -> Result<()> {
        if self.task != Task::Map {
            return Err(bad_input!(
                "a run that localizes does not change its map: nothing to save"
            ));
        }
        if self.pipeline.map().is_empty() {
            return Err(bad_input!(
                "no frame was mapped (nothing to write): {}",
                self.status()
            ));
        }
        let at = if finished { (1, 0) } else { self.reached };
        mapfile::save_with(self.pipeline.map(), &self.extras(at), path)
    }

    /// What made the map's features, as its file records it.
    pub fn provenance(&self) -> Option<&Provenance> {
        self.provenance.as_ref()
    }

    /// Writes the map to the output: as a finished run when the whole recording was fed (`finished`), else as a
    /// checkpoint that `--resume` continues after the last frame mapped. A run that mapped nothing is bad
    /// input, as it is for `topomap map`. Nothing is written when localizing.
    pub fn save(&mut self, finished: bool) -> Result<()> {
        if self.task != Task::Map {
            return Ok(());
        }
        if self.pipeline.map().is_empty() {
            return Err(bad_input!(
                "no frame was mapped (nothing to write): {}",
                self.status().to_string()
            ));
        }
        let at = if finished { (1, 0) } else { self.reached };
        self.write(at)
    }

    /// The warnings not taken yet: one line for the first malformed message of each kind.
    pub fn take_warnings(&self) -> Vec<Warning> {
        self.shared.lock().placer.take_warnings()
    }

    /// The state of the run now.
    pub fn status(&self) -> Status {
        let (counts, mapped, waiting, mut sorted) = {
            let s = self.shared.lock();
            let latencies: Vec<Duration> = s.latencies.iter().copied().collect();
            (
                s.placer.counts().clone(),
                s.mapped,
                s.placer.waiting(),
                latencies,
            )
        };
        sorted.sort();
        let pct = |p: f64| {
            (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * p).round() as usize])
        };
        let map = self.pipeline.map();
        let node = match self.task {
            Task::Map => map.last_visited(),
            Task::Localize { .. } => self.last_top.first().map(|t| t.0),
        };
        let place = node.and_then(|j| self.place_of(j));
        let objects = node
            .and_then(|j| self.pipeline.node_objects(j, 3).ok())
            .unwrap_or_default();
        Status {
            counts,
            mapped,
            waiting,
            ahead: self.ahead,
            latency_p50: pct(0.5),
            latency_p95: pct(0.95),
            nodes: map.len(),
            edges: map.edge_count(),
            node,
            place,
            objects,
            top: self.last_top.clone(),
        }
    }

    fn place_of(&self, j: usize) -> Option<(String, f32)> {
        let model = self.places.as_ref()?;
        let p = model
            .predict(self.pipeline.map().node(j).c, 1)
            .ok()?
            .pop()?;
        Some((model.classes()[p.class].clone(), p.probs[p.class]))
    }

    /// Every node's place by the place model, as (class index, name, probability); `None` without a model.
    pub fn places(&self) -> Option<Vec<(usize, String, f32)>> {
        let model = self.places.as_ref()?;
        let map = self.pipeline.map();
        if map.is_empty() {
            return Some(Vec::new());
        }
        let predictions = model.predict(map.c(), map.len()).ok()?;
        Some(
            predictions
                .into_iter()
                .map(|p| (p.class, model.classes()[p.class].clone(), p.probs[p.class]))
                .collect(),
        )
    }

    /// The map as `topomap export --format json` writes it (with each node's place when a place model is
    /// given), one line: [`graph_json`] of [`Worker::map`] and [`Worker::places`].
    pub fn graph_json(&self) -> Result<String> {
        graph_json(self.pipeline.map(), self.places().as_deref())
    }

    /// The map.
    pub fn map(&self) -> &Map {
        self.pipeline.map()
    }

    /// The pipeline: the map, its localizer and the network.
    pub fn pipeline(&self) -> &Pipeline {
        &self.pipeline
    }
}

/// `map` as `topomap export --format json` writes it, one line, with each node's place (class index, name,
/// probability) where `places` gives them. Every node's c and δ are written in full, so for a large map this is
/// work to do off the thread that maps: on a copy of the map, as the live node publishes its graph.
pub fn graph_json(map: &Map, places: Option<&[(usize, String, f32)]>) -> Result<String> {
    let facts: Vec<topomap_io::graph::NodeFacts> = places
        .unwrap_or_default()
        .iter()
        .map(|(_, place, p)| topomap_io::graph::NodeFacts {
            place: Some(place.clone()),
            place_probability: Some(*p),
            ..Default::default()
        })
        .collect();
    let mut out = Vec::new();
    topomap_io::graph::write_json(map, &facts, &mut out)?;
    Ok(String::from_utf8(out)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use topomap_io::robot::live::PoseSource;

    const IMAGES: &str = "/camera/image/compressed";
    const POSES: &str = "/pose";

    /// A CDR message (little endian) as ROS 2 writes it, from its `std_msgs/Header` at `t` seconds on.
    struct Cdr(Vec<u8>);

    impl Cdr {
        fn header(t: f64) -> Cdr {
            let mut m = Cdr(vec![0, 1, 0, 0]);
            m.u32(t.floor() as u32);
            m.u32((t.fract() * 1e9).round() as u32);
            m.bytes(b"frame\0");
            m
        }
        fn align(&mut self, n: usize) {
            while !(self.0.len() - 4).is_multiple_of(n) {
                self.0.push(0);
            }
        }
        fn u32(&mut self, v: u32) {
            self.align(4);
            self.0.extend(v.to_le_bytes());
        }
        fn bytes(&mut self, b: &[u8]) {
            self.u32(b.len() as u32);
            self.0.extend(b);
        }
        fn f64s(mut self, values: &[f64]) -> Vec<u8> {
            for v in values {
                self.align(8);
                self.0.extend(v.to_le_bytes());
            }
            self.0
        }
    }

    fn image(t: f64, jpeg: &[u8]) -> Message {
        let mut m = Cdr::header(t);
        m.bytes(b"jpeg\0");
        m.bytes(jpeg);
        Message::cdr(IMAGES, "sensor_msgs/msg/CompressedImage", m.0, 0)
    }

    fn pose(t: f64, x: f64) -> Message {
        let data = Cdr::header(t).f64s(&[x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        Message::cdr(POSES, "geometry_msgs/msg/PoseStamped", data, 0)
    }

    fn jpeg(seed: u8) -> Vec<u8> {
        let img = image::RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([x as u8 * 4, y as u8 * 5, seed.wrapping_mul(37)])
        });
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut out)
            .encode_image(&img)
            .expect("encode a JPEG");
        out
    }

    fn run(dir: &std::path::Path) -> (Intake, Worker) {
        let options = LiveOptions {
            output: dir.join("live.map"),
            sources: Sources {
                image_topic: IMAGES.into(),
                pose: PoseSource::Topic(POSES.into()),
            },
            place: PlaceOptions {
                max_pose_wait_ns: None,
                ..PlaceOptions::default()
            },
            ..LiveOptions::default()
        };
        start(Extractor::random(3).expect("weights"), options).expect("a run")
    }

    /// Feeds frames 1 m apart (an image at t + 0.05 between poses at t and t + 0.1), stepping the worker
    /// `early`: while each image waits for the pose after it, else only once it is placed; the map and the
    /// status after the last.
    fn feed(frames: &[Vec<u8>], early: bool) -> (topomap_mapper::MapParts, Status) {
        let dir = tempfile::tempdir().expect("a temporary directory");
        let (intake, mut worker) = run(dir.path());
        intake.push(pose(10.0, 0.0));
        for (k, jpeg) in frames.iter().enumerate() {
            let t = 10.0 + k as f64 * 0.1;
            intake.push(image(t + 0.05, jpeg));
            if early {
                assert_eq!(worker.step(Duration::ZERO).unwrap(), Outcome::Idle);
            }
            intake.push(pose(t + 0.1, k as f64 + 1.0));
            assert!(matches!(
                worker.step(Duration::ZERO).unwrap(),
                Outcome::Update(_) | Outcome::Undecodable
            ));
        }
        (worker.map().to_parts(), worker.status())
    }

    #[test]
    fn an_image_extracted_while_its_pose_comes_is_mapped_as_one_extracted_after() {
        let frames: Vec<Vec<u8>> = (0..4).map(jpeg).collect();
        let (ahead, status) = feed(&frames, true);
        let (after, later) = feed(&frames, false);
        assert_eq!((status.mapped, status.ahead), (4, 4));
        assert_eq!((later.mapped, later.ahead), (4, 0));
        assert_eq!(ahead.positions.len(), 4 * 2, "a node a frame");
        assert!(ahead == after, "the same map either way");
    }

    #[test]
    fn an_image_that_does_not_decode_ahead_is_counted_once_it_is_placed() {
        let mut frames: Vec<Vec<u8>> = (0..3).map(jpeg).collect();
        let cut = frames[1].len() / 3;
        frames[1].truncate(cut);
        let (map, status) = feed(&frames, true);
        assert_eq!((status.mapped, status.ahead), (2, 3));
        assert_eq!(status.counts.malformed(Malformed::ImageData), 1);
        assert_eq!(map.positions.len(), 2 * 2, "the two frames that decode");
    }
}
