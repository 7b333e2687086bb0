//! `topomap.Live`: the online pipeline of `topomap live` (`topomap::live`), raw ROS messages in as a robot's
//! middleware delivers them, the map out while they come; and `recording_messages`, a recording's messages as
//! `topomap live --play` replays them.
//!
//! ```text
//! Live(...)           topomap::live::start, its worker on a thread of its own that steps whenever a frame is
//!                     queued or an image waits for its pose (Intake::wait_for_frame, then Worker::step without
//!                     waiting)
//! push(...)           Intake::push; with queue="all" an image first waits for the worker to be idle, as
//!                     `live --play --rate 0` feeds it
//! status(), map, ...  read from the worker between its steps: a reader announces itself (`wanted`) and the
//!                     worker thread lets it in before its next step, so that a busy stream never starves it
//! finish()            Intake::finish, the queue run, the output written as a finished run
//! ```

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use topomap::io::features::robot_error;
use topomap::io::mapfile::CheckpointInput;
use topomap::io::robot::live::{Dropped, Malformed, Message, PlaceOptions, PoseSource, Sources};
use topomap::io::robot::{self, Wire};
use topomap::live::{self, Intake, LiveOptions, Outcome, Queue, Task, Worker};
use topomap::ParamOverrides;

use crate::errors::{from_anyhow, readable, value_error, writable};
use crate::extract::PyExtractor;
use crate::map::PyMap;
use crate::places::PyPlaceModel;

/// How long the worker thread waits for a frame before it looks again whether the run has ended.
const IDLE_WAIT: Duration = Duration::from_millis(50);

/// The worker and what its thread reports.
struct Running {
    worker: Mutex<Worker>,
    /// Readers waiting for the worker: its thread does not take it again until they have had it.
    wanted: AtomicUsize,
    /// The error that ended the worker's thread, until it is raised; then what it said.
    failure: Mutex<Failure>,
    /// The worker ran every frame of a stream that was finished (not stopped).
    closed: Mutex<bool>,
}

/// How the worker's thread ended.
enum Failure {
    /// It has not failed.
    None,
    /// It failed: this error is raised by the next call.
    Pending(anyhow::Error),
    /// Its error was raised, with this message: every later call raises ValueError saying so.
    Raised(String),
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // The worker's thread never panics holding these with anything half-written.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Running {
    /// The worker, between two of its steps.
    fn worker(&self) -> MutexGuard<'_, Worker> {
        self.wanted.fetch_add(1, Ordering::SeqCst);
        let guard = lock(&self.worker);
        self.wanted.fetch_sub(1, Ordering::SeqCst);
        guard
    }

    /// The worker's thread: a step whenever a frame is queued, until the stream ends or a step fails.
    fn run(&self, intake: &Intake) {
        loop {
            intake.wait_for_frame(IDLE_WAIT);
            while self.wanted.load(Ordering::SeqCst) > 0 {
                std::thread::sleep(Duration::from_micros(50));
            }
            let outcome = lock(&self.worker).step(Duration::ZERO);
            match outcome {
                Ok(Outcome::Closed) => {
                    *lock(&self.closed) = !intake.stopped();
                    return;
                }
                Ok(_) => {}
                Err(e) => {
                    *lock(&self.failure) = Failure::Pending(e);
                    intake.stop();
                    return;
                }
            }
        }
    }
}

/// The online pipeline of `topomap live`: raw ROS messages in, one at a time, as a robot's middleware (or a
/// recording's replay) delivers them; the map grown on a thread of its own while they come (Eqs. 1–6).
///
/// Images are placed on the pose stream by their header stamp as `topomap map` places them, once a pose after
/// the stamp has arrived. `queue="newest"` keeps one frame waiting: a newer one replaces it and the older is
/// counted as dropped ("superseded"), so that the map follows a camera faster than the network. `queue="all"`
/// maps every frame: pushing an image waits until the worker has run the frames before it. With
/// `queue="all"` and `max_pose_wait=None`, a recording's messages fed in order give the map file
/// `topomap live --play REC --rate 0` and `topomap map -i REC` write (give `recording=REC`, so that the file
/// records it as they do).
///
/// The topics: `recording` takes them from the recording by the rules of `topomap map` (or `image_topic`,
/// `pose_topic`); without it, `image_topic` and `pose_topic` name them (`pose_topic="/tf"`: the pose of
/// `tf_frames[1]` in `tf_frames[0]` from /tf and /tf_static). The map parameters are those of `Map` (None: the
/// defaults of `topomap map`, or the resumed map's own). Messages that do not decode are counted by kind in
/// `status()`, never raised. A `Live` is a context manager: leaving the block finishes the stream (after an
/// exception: stops it), and writes the output.
#[pyclass(module = "topomap", name = "Live")]
pub struct PyLive {
    intake: Arc<Intake>,
    running: Arc<Running>,
    thread: Option<JoinHandle<()>>,
    sources: Sources,
    queue: Queue,
    output: Option<PathBuf>,
    /// The clock of receive times not given.
    start: Instant,
}

#[pymethods]
impl PyLive {
    /// Starts the run: the map to resume read and checked as `topomap live --resume` checks it, the output
    /// checked writable. Bad arguments raise ValueError with the command line's message.
    #[new]
    #[pyo3(signature = (
        extractor, output = None, *, recording = None, image_topic = None, pose_topic = None,
        tf_frames = (String::from("odom"), String::from("base_link")), queue = "newest",
        max_pose_wait = Some(1.0), max_pose_gap = 0.5, dims = 2, lambda_ = None, alpha = None, tau = None,
        gamma = None, beta = None, persistence = true, habituation = true, resume = None,
        checkpoint_every = None, model = None, threads = None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        extractor: &PyExtractor,
        output: Option<PathBuf>,
        recording: Option<PathBuf>,
        image_topic: Option<String>,
        pose_topic: Option<String>,
        tf_frames: (String, String),
        queue: &str,
        max_pose_wait: Option<f64>,
        max_pose_gap: f64,
        dims: usize,
        lambda_: Option<f64>,
        alpha: Option<f32>,
        tau: Option<f32>,
        gamma: Option<f32>,
        beta: Option<f32>,
        persistence: bool,
        habituation: bool,
        resume: Option<PathBuf>,
        checkpoint_every: Option<f64>,
        model: Option<&PyPlaceModel>,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        let queue = match queue {
            "newest" => Queue::Newest,
            "all" => Queue::All,
            other => {
                return Err(value_error(format!(
                    "queue must be \"newest\" or \"all\", not {other:?}"
                )))
            }
        };
        let max_pose_wait_ns = max_pose_wait
            .map(|s| seconds("max_pose_wait", s).map(|d| d.as_nanos() as u64))
            .transpose()?;
        let checkpoint_every = checkpoint_every
            .map(|s| seconds("checkpoint_every", s))
            .transpose()?;
        if !(max_pose_gap.is_finite() && max_pose_gap > 0.0) {
            return Err(value_error(format!(
                "max_pose_gap must be a positive number of seconds, not {max_pose_gap}"
            )));
        }
        if !(2..=3).contains(&dims) {
            return Err(value_error(format!("dims must be 2 or 3, not {dims}")));
        }
        if output.is_none() && checkpoint_every.is_some() {
            return Err(value_error("checkpoint_every needs an output to write"));
        }
        let output = output.map(|o| writable(&o)).transpose()?;
        if let Some(path) = resume.as_ref().or(recording.as_ref()) {
            readable(path)?;
        }
        let mut net = extractor.net().clone();
        if let Some(t) = threads {
            crate::errors::limit("threads", t, topomap::limits::THREADS)?;
            net = net.with_threads(t).map_err(crate::errors::from_error)?;
        }
        let opts = robot::Options {
            image_topic: image_topic.clone(),
            pose_topic: pose_topic.clone(),
            tf_frames: tf_frames.clone(),
            max_pose_gap,
            ..robot::Options::default()
        };
        let places = model.map(|m| m.model().clone());
        let start = py.detach(move || {
            let (sources, recording) = match &recording {
                Some(path) => {
                    let sources = Sources::of_recording(path, &opts).map_err(robot_error)?;
                    let frames = robot::open(path, &opts).map_err(robot_error)?.items() as usize;
                    let record = CheckpointInput {
                        file: path.display().to_string(),
                        frames,
                    };
                    (sources, Some(record))
                }
                None => (named_sources(&opts)?, None),
            };
            let options = LiveOptions {
                // Without an output nothing is written; the run maps all the same.
                output: output.clone().unwrap_or_default(),
                resume,
                params: ParamOverrides {
                    lambda: lambda_,
                    alpha,
                    tau,
                    gamma,
                    beta,
                    no_persistence: !persistence,
                    no_habituation: !habituation,
                },
                dims,
                sources: sources.clone(),
                place: PlaceOptions {
                    max_pose_gap,
                    max_pose_wait_ns,
                    ..PlaceOptions::default()
                },
                queue,
                checkpoint_every,
                recording,
                task: Task::Map,
                places,
            };
            let (intake, worker) = start_without_output(net, options)?;
            Ok::<_, anyhow::Error>((sources, output, intake, worker))
        });
        let (sources, output, intake, worker) = start.map_err(from_anyhow)?;
        let intake = Arc::new(intake);
        let running = Arc::new(Running {
            worker: Mutex::new(worker),
            wanted: AtomicUsize::new(0),
            failure: Mutex::new(Failure::None),
            closed: Mutex::new(false),
        });
        let thread = {
            let (intake, running) = (Arc::clone(&intake), Arc::clone(&running));
            std::thread::Builder::new()
                .name("topomap-live".into())
                .spawn(move || running.run(&intake))
                .map_err(|e| value_error(format!("starting the worker's thread: {e}")))?
        };
        Ok(Self {
            intake,
            running,
            thread: Some(thread),
            sources,
            queue,
            output,
            start: Instant::now(),
        })
    }

    /// Takes one raw message: its topic, its ROS type name (`sensor_msgs/msg/CompressedImage`,
    /// `nav_msgs/msg/Odometry`, ...), its serialized bytes (CDR with its 4-byte encapsulation header, as a ROS 2
    /// subscription or bag gives them; `wire="ros1"` for a ROS 1 bag's) and when it arrived, in nanoseconds of
    /// any clock that does not go backwards (None: the time since the run started). Messages of other topics
    /// are ignored. With queue="all" an image waits here until the worker is idle. Releases the GIL.
    #[pyo3(signature = (topic, ros_type, data, received_ns = None, wire = "cdr"))]
    fn push(
        &self,
        py: Python<'_>,
        topic: String,
        ros_type: String,
        data: &Bound<'_, PyBytes>,
        received_ns: Option<u64>,
        wire: &str,
    ) -> PyResult<()> {
        self.check()?;
        if self.thread.is_none() {
            return Err(value_error(
                "the stream has ended (finish or stop was called): start another Live",
            ));
        }
        let wire = match wire {
            "cdr" => Wire::Cdr,
            "ros1" => Wire::Ros1,
            other => {
                return Err(value_error(format!(
                    "wire must be \"cdr\" or \"ros1\", not {other:?}"
                )))
            }
        };
        let message = Message {
            received_ns: received_ns.unwrap_or_else(|| self.now_ns()),
            topic,
            ros_type,
            wire,
            data: data.as_bytes().to_vec(),
        };
        let (intake, all) = (&self.intake, self.queue == Queue::All);
        let image = message.topic == self.sources.image_topic;
        py.detach(|| {
            if all && image {
                intake.wait_idle();
            }
            intake.push(message);
        });
        self.check()
    }

    /// One camera frame on the image topic, stamped `stamp` (seconds): the bytes of a JPEG or PNG file (sent as
    /// a `sensor_msgs/msg/CompressedImage`) or an H×W×3 uint8 RGB array (a `sensor_msgs/msg/Image`, rgb8), as a
    /// camera driver publishes it; `received_ns` as for `push`. Releases the GIL.
    #[pyo3(signature = (image, stamp, received_ns = None))]
    fn push_image(
        &self,
        py: Python<'_>,
        image: &Bound<'_, PyAny>,
        stamp: f64,
        received_ns: Option<u64>,
    ) -> PyResult<()> {
        let stamp = Stamp::of(stamp)?;
        let (ros_type, data) = if let Ok(bytes) = image.cast::<PyBytes>() {
            let bytes = bytes.as_bytes();
            let format = if bytes.starts_with(&[0xff, 0xd8]) {
                "jpeg"
            } else if bytes.starts_with(b"\x89PNG") {
                "png"
            } else {
                return Err(value_error(
                    "image: bytes that are neither a JPEG nor a PNG file",
                ));
            };
            (
                "sensor_msgs/msg/CompressedImage",
                cdr::compressed_image(stamp, format, bytes),
            )
        } else {
            let pixels = crate::extract::pixels(image, 0)?;
            ("sensor_msgs/msg/Image", cdr::rgb8_image(stamp, &pixels))
        };
        let topic = self.sources.image_topic.clone();
        let data = PyBytes::new(py, &data);
        self.push(py, topic, ros_type.into(), &data, received_ns, "cdr")
    }

    /// The robot's pose at `stamp` (seconds) on the pose topic, as a `geometry_msgs/msg/PoseStamped`: its
    /// position (x, y, z) in metres and its orientation as a quaternion (x, y, z, w); `received_ns` as for
    /// `push`. A run that reads /tf takes its poses as raw messages (`push`).
    #[pyo3(signature = (position, stamp, orientation = (0.0, 0.0, 0.0, 1.0), received_ns = None))]
    fn push_pose(
        &self,
        py: Python<'_>,
        position: (f64, f64, f64),
        stamp: f64,
        orientation: (f64, f64, f64, f64),
        received_ns: Option<u64>,
    ) -> PyResult<()> {
        let PoseSource::Topic(topic) = &self.sources.pose else {
            return Err(value_error(
                "push_pose needs a pose topic; this run reads /tf (push its TFMessages)",
            ));
        };
        let data = cdr::pose_stamped(Stamp::of(stamp)?, position, orientation);
        let data = PyBytes::new(py, &data);
        let ros_type = "geometry_msgs/msg/PoseStamped".to_string();
        self.push(py, topic.clone(), ros_type, &data, received_ns, "cdr")
    }

    /// Drops the images whose pose has not come within `max_pose_wait`, `now_ns` on the clock of the receive
    /// times (None: the time since the run started): for a stream that has gone quiet.
    #[pyo3(signature = (now_ns = None))]
    fn tick(&self, now_ns: Option<u64>) {
        self.intake.tick(now_ns.unwrap_or_else(|| self.now_ns()));
    }

    /// The topics read: the image topic, then the pose topic (or /tf and /tf_static).
    #[getter]
    fn topics(&self) -> Vec<String> {
        self.sources.topics()
    }

    /// The state of the run: a dict of `received` (image messages), `poses`, `mapped`, `waiting` (images
    /// waiting for their pose), `ahead` (frames whose features were extracted while their pose was still to
    /// come), `dropped` and `malformed` (counts by reason and by kind, every one listed),
    /// `latency_p50` and `latency_p95` (seconds from push to the map's update over the last 1024 frames, None
    /// before the first), `nodes`, `edges`, `node` (the node last visited), `place` ((name, probability) by
    /// `model`, or None), `objects` (its three most probable ImageNet objects) and `line`, the status line
    /// `topomap live` prints. Releases the GIL while the worker finishes the frame it runs.
    fn status<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let running = &self.running;
        let status = py.detach(|| running.worker().status());
        let c = &status.counts;
        let d = PyDict::new(py);
        d.set_item("received", c.images)?;
        d.set_item("poses", c.poses)?;
        d.set_item("mapped", status.mapped)?;
        d.set_item("waiting", status.waiting)?;
        d.set_item("ahead", status.ahead)?;
        let dropped = PyDict::new(py);
        for r in Dropped::ALL {
            dropped.set_item(r.name(), c.dropped(r))?;
        }
        d.set_item("dropped", dropped)?;
        let malformed = PyDict::new(py);
        for k in Malformed::ALL {
            malformed.set_item(k.name(), c.malformed(k))?;
        }
        d.set_item("malformed", malformed)?;
        d.set_item("latency_p50", status.latency_p50.map(|l| l.as_secs_f64()))?;
        d.set_item("latency_p95", status.latency_p95.map(|l| l.as_secs_f64()))?;
        d.set_item("nodes", status.nodes)?;
        d.set_item("edges", status.edges)?;
        d.set_item("node", status.node)?;
        d.set_item("place", status.place.clone())?;
        d.set_item("objects", status.objects.clone())?;
        d.set_item("line", status.to_string())?;
        Ok(d)
    }

    /// The lines not taken yet that say what was wrong with the first malformed message of each kind (the
    /// others are counted in `status()`).
    fn warnings(&self, py: Python<'_>) -> Vec<String> {
        let running = &self.running;
        py.detach(|| running.worker().take_warnings())
            .into_iter()
            .map(|w| w.what)
            .collect()
    }

    /// The map now as `topomap export --format json` writes it (with each node's place by `model`), one line.
    fn graph_json(&self, py: Python<'_>) -> PyResult<String> {
        let running = &self.running;
        py.detach(|| running.worker().graph_json())
            .map_err(from_anyhow)
    }

    /// A copy of the map now, as a `Map` (with what made its features).
    #[getter]
    fn map(&self, py: Python<'_>) -> PyMap {
        let running = &self.running;
        let (map, provenance) = py.detach(|| {
            let w = running.worker();
            (w.map().clone(), w.provenance().cloned())
        });
        PyMap::wrap(map, provenance)
    }

    /// Every node's place by `model`, as (class index, name, probability); None without a model.
    fn places(&self, py: Python<'_>) -> Option<Vec<(usize, String, f32)>> {
        let running = &self.running;
        py.detach(|| running.worker().places())
    }

    /// Writes the map file: to `path`, else to the output. Before `finish` it is a checkpoint that
    /// `topomap live --resume` (or `Live(resume=...)`) continues after the last frame mapped; after it, the
    /// finished run's file. Nothing mapped yet raises ValueError. Releases the GIL.
    #[pyo3(signature = (path = None))]
    fn save(&self, py: Python<'_>, path: Option<PathBuf>) -> PyResult<()> {
        let path = match path.or_else(|| self.output.clone()) {
            Some(p) => writable(&p)?,
            None => return Err(value_error("save needs a path: the run has no output")),
        };
        let running = &self.running;
        let finished = *lock(&running.closed);
        py.detach(|| running.worker().save_to(&path, finished))
            .map_err(from_anyhow)
    }

    /// Ends the stream: the images still waiting for a pose are placed on the poses received (as `topomap map`
    /// places those after a recording's last pose) or dropped, every queued frame is mapped, and the output (if
    /// any) is written as a finished run. Releases the GIL while it waits; Ctrl-C raises KeyboardInterrupt
    /// (the worker goes on).
    fn finish(&mut self, py: Python<'_>) -> PyResult<()> {
        self.intake.finish();
        self.join(py)?;
        self.check()?;
        self.write_output(py)
    }

    /// Ends the stream at once: the frames queued or waiting for a pose are left unmapped; the output (if any)
    /// is written as a checkpoint when a frame was mapped. Releases the GIL while the frame running ends.
    fn stop(&mut self, py: Python<'_>) -> PyResult<()> {
        self.intake.stop();
        self.join(py)?;
        self.check()?;
        let running = &self.running;
        if py.detach(|| running.worker().map().is_empty()) {
            return Ok(());
        }
        self.write_output(py)
    }

    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    /// Finishes the stream, or stops it when the block raised.
    fn __exit__(
        &mut self,
        py: Python<'_>,
        kind: Option<&Bound<'_, PyAny>>,
        _value: Option<&Bound<'_, PyAny>>,
        _traceback: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<bool> {
        if self.thread.is_none() {
            return Ok(false);
        }
        match kind {
            None => self.finish(py)?,
            // The block's own exception is the one to see.
            Some(_) => drop(self.stop(py)),
        }
        Ok(false)
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        let running = &self.running;
        let line = py.detach(|| running.worker().status().to_string());
        format!("Live({line})")
    }
}

impl PyLive {
    fn now_ns(&self) -> u64 {
        self.start.elapsed().as_nanos() as u64
    }

    /// Raises the error that ended the worker's thread (then, on later calls, a ValueError that repeats it).
    fn check(&self) -> PyResult<()> {
        let mut failure = lock(&self.running.failure);
        match std::mem::replace(&mut *failure, Failure::None) {
            Failure::None => Ok(()),
            Failure::Pending(e) => {
                *failure = Failure::Raised(topomap::io::error::message(&e));
                Err(from_anyhow(e))
            }
            Failure::Raised(message) => {
                let err = value_error(format!("the run stopped after an error: {message}"));
                *failure = Failure::Raised(message);
                Err(err)
            }
        }
    }

    /// Waits for the worker's thread to end, taking the GIL back now and then for Ctrl-C.
    fn join(&mut self, py: Python<'_>) -> PyResult<()> {
        while let Some(thread) = &self.thread {
            if thread.is_finished() {
                let thread = self.thread.take().expect("checked above");
                if thread.join().is_err() {
                    return Err(value_error("the worker's thread panicked"));
                }
                break;
            }
            py.detach(|| std::thread::sleep(Duration::from_millis(5)));
            py.check_signals()?;
        }
        Ok(())
    }

    fn write_output(&self, py: Python<'_>) -> PyResult<()> {
        match &self.output {
            Some(path) => self.save(py, Some(path.clone())),
            None => Ok(()),
        }
    }
}

impl Drop for PyLive {
    fn drop(&mut self) {
        self.intake.stop();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// `topomap::live::start` for a run that may have no output. Without one the map is kept in memory only: the
/// facade is given standard output (`-`), which its checks pass and which is never written, because the
/// worker writes its output only for checkpoints (refused without an output) and for `Worker::save` (this
/// module saves with `Worker::save_to`).
fn start_without_output(
    net: topomap::Extractor,
    mut options: LiveOptions,
) -> anyhow::Result<(Intake, Worker)> {
    if options.output.as_os_str().is_empty() {
        options.output = PathBuf::from("-");
    }
    live::start(net, options)
}

/// The sources named by `opts` for a stream without a recording.
fn named_sources(opts: &robot::Options) -> anyhow::Result<Sources> {
    let Some(image_topic) = opts.image_topic.clone() else {
        return Err(topomap::io::bad_input!(
            "image_topic is needed without a recording"
        ));
    };
    let pose = match opts.pose_topic.as_deref() {
        None => {
            return Err(topomap::io::bad_input!(
                "pose_topic is needed without a recording (\"/tf\" for the transforms)"
            ))
        }
        Some("/tf") => PoseSource::Tf {
            parent: opts.tf_frames.0.trim_start_matches('/').to_string(),
            child: opts.tf_frames.1.trim_start_matches('/').to_string(),
        },
        Some(topic) => PoseSource::Topic(topic.to_string()),
    };
    Ok(Sources { image_topic, pose })
}

/// A number of seconds `name` takes: finite and positive (the command line's rule for its flags).
fn seconds(name: &str, value: f64) -> PyResult<Duration> {
    if !(value.is_finite() && value > 0.0 && value < 1e9) {
        return Err(value_error(format!(
            "{name} must be a positive number of seconds, not {value}"
        )));
    }
    Ok(Duration::from_secs_f64(value))
}

/// The messages of a recording, as `recording_messages` yields them.
type Messages = Box<dyn Iterator<Item = Result<Message, robot::RobotError>>>;

/// The messages of a recording's `topics` (a ROS 1 bag, a ROS 2 bag folder, .db3 or .mcap, an MCAP file), in
/// file order: tuples (topic, ros_type, data, received_ns, wire) that `Live.push(*message)` takes, each with
/// its log time as its receive time, as `topomap live --play` replays them. A damaged recording raises
/// ValueError at the message it cannot read.
#[pyclass(module = "topomap", name = "RecordingMessages", unsendable)]
pub struct PyRecordingMessages {
    messages: Messages,
}

/// A message as Python sees it: (topic, ros_type, data, received_ns, wire).
type MessageTuple<'py> = (String, String, Bound<'py, PyBytes>, u64, &'static str);

#[pymethods]
impl PyRecordingMessages {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&mut self, py: Python<'py>) -> PyResult<Option<MessageTuple<'py>>> {
        match self.messages.next() {
            None => Ok(None),
            Some(Err(e)) => Err(from_anyhow(robot_error(e))),
            Some(Ok(m)) => {
                let wire = match m.wire {
                    Wire::Cdr => "cdr",
                    Wire::Ros1 => "ros1",
                };
                Ok(Some((
                    m.topic,
                    m.ros_type,
                    PyBytes::new(py, &m.data),
                    m.received_ns,
                    wire,
                )))
            }
        }
    }
}

/// The messages of the recording at `path` on `topics` (e.g. `Live.topics`), in file order.
#[pyfunction]
pub fn recording_messages(
    path: PathBuf,
    topics: &Bound<'_, PyList>,
) -> PyResult<PyRecordingMessages> {
    readable(&path)?;
    let topics: Vec<String> = topics.extract()?;
    let messages = topomap::io::robot::live::recording_messages(&path, &topics)
        .map_err(|e| from_anyhow(robot_error(e)))?;
    Ok(PyRecordingMessages {
        messages: Box::new(messages),
    })
}

/// A `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy)]
struct Stamp {
    sec: i32,
    nanosec: u32,
}

impl Stamp {
    /// `seconds` as a ROS time, to the nanosecond; ValueError unless it is finite, at least 0 and within a
    /// ROS time's range.
    fn of(seconds: f64) -> PyResult<Stamp> {
        if !(seconds.is_finite() && (0.0..2_147_483_648.0).contains(&seconds)) {
            return Err(value_error(format!(
                "stamp must be a number of seconds from 0 to 2^31, not {seconds}"
            )));
        }
        let ns = (seconds * 1e9).round() as u64;
        Ok(Stamp {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        })
    }
}

/// The messages `push_image` and `push_pose` make, in little-endian CDR (XCDR1) as a ROS 2 publisher sends
/// them: the encapsulation header, then each primitive aligned to its size from the end of the header.
mod cdr {
    use super::Stamp;

    struct Writer(Vec<u8>);

    impl Writer {
        fn new() -> Writer {
            Writer(vec![0x00, 0x01, 0x00, 0x00])
        }

        fn align(&mut self, size: usize) {
            let pad = (size - (self.0.len() - 4) % size) % size;
            self.0.resize(self.0.len() + pad, 0);
        }

        fn u32(&mut self, v: u32) {
            self.align(4);
            self.0.extend_from_slice(&v.to_le_bytes());
        }

        fn f64(&mut self, v: f64) {
            self.align(8);
            self.0.extend_from_slice(&v.to_le_bytes());
        }

        fn octets(&mut self, data: &[u8]) {
            self.u32(u32::try_from(data.len()).expect("fewer than 2^32 bytes"));
            self.0.extend_from_slice(data);
        }

        fn string(&mut self, s: &str) {
            self.u32(s.len() as u32 + 1);
            self.0.extend_from_slice(s.as_bytes());
            self.0.push(0);
        }

        fn header(&mut self, stamp: Stamp, frame_id: &str) {
            self.u32(stamp.sec as u32);
            self.u32(stamp.nanosec);
            self.string(frame_id);
        }
    }

    /// `sensor_msgs/msg/CompressedImage`.
    pub fn compressed_image(stamp: Stamp, format: &str, data: &[u8]) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(stamp, "camera");
        w.string(format);
        w.octets(data);
        w.0
    }

    /// `sensor_msgs/msg/Image`, rgb8, rows packed.
    pub fn rgb8_image(stamp: Stamp, image: &image::RgbImage) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(stamp, "camera");
        w.u32(image.height());
        w.u32(image.width());
        w.string("rgb8");
        w.0.push(0); // is_bigendian
        w.u32(image.width() * 3);
        w.octets(image.as_raw());
        w.0
    }

    /// `geometry_msgs/msg/PoseStamped`.
    pub fn pose_stamped(stamp: Stamp, p: (f64, f64, f64), q: (f64, f64, f64, f64)) -> Vec<u8> {
        let mut w = Writer::new();
        w.header(stamp, "odom");
        for v in [p.0, p.1, p.2, q.0, q.1, q.2, q.3] {
            w.f64(v);
        }
        w.0
    }
}
