//! Inputs as streams: the frames of a feature file, a feature table, an image dataset or robot data, a chunk
//! at a time, so that `map` steps through an hour of camera frames holding one chunk of images, and `extract`
//! and `map` can stop and continue where they were.
//!
//! An input is a list of *items*: the rows of a feature table or file, the images of a dataset, the image
//! messages or files of robot data. A [`Source`](crate::source::Source) yields frames in [`Chunk`](crate::source::Chunk)s, each frame tagged with its item.
//! An item that gives no frame (an unreadable image under `--skip-bad`, an image without a pose) is passed
//! over all the same, so "after item k" names the same place in every run: checkpoints and `--resume` count
//! items, and [`Source::skip_to`](crate::source::Source::skip_to) passes over items without extracting them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap_model::preprocess::TENSOR_LEN;

use crate::dataset::Dataset;
use crate::error::bad;
use crate::features::{image_name, robot_error, ExtractOptions, Extractor};
use crate::frames::Frames;
use crate::labels::Labels;
use crate::provenance::Provenance;
use crate::robot::{self, FrameImage};
use crate::{bad_input, status};

/// Frames of consecutive items of one input.
#[derive(Debug, Clone, PartialEq)]
pub struct Chunk {
    /// The frames.
    pub frames: Frames,
    /// Each frame's item, ascending.
    pub items: Vec<usize>,
    /// The items passed once this chunk is: its frames' and those left out before the next chunk's first.
    pub end: usize,
}

/// One input, read a chunk at a time; see the module docs.
pub struct Source<'a> {
    inner: Inner<'a>,
    source: PathBuf,
    items: usize,
    /// Items passed so far.
    position: usize,
    /// Frames yielded so far.
    yielded: usize,
}

enum Inner<'a> {
    /// Frames already in memory (feature tables and files), yielded whole.
    Loaded(Option<Frames>),
    /// An image dataset, extracted `chunk_len` images at a time.
    Dataset {
        net: &'a Extractor,
        dataset: Dataset,
        opts: ExtractOptions,
        /// Unreadable images passed over under `--skip-bad`.
        skipped: Vec<String>,
    },
    /// Robot data, extracted as its stream gives frames.
    Robot {
        net: &'a Extractor,
        stream: Box<robot::Frames>,
        robot_opts: robot::Options,
        opts: ExtractOptions,
        dims: usize,
        /// Image files that did not decode, passed over under `--skip-bad`.
        undecodable: u64,
        /// The label columns each frame gets by its time, with `--labels`.
        labels: Option<Labels>,
    },
}

/// Images per chunk: one batch, as [`Extractor::extract_files`] cuts them, so that each image runs in the
/// same company (which the reference network's bits depend on), however the input is read.
fn chunk_len(opts: &ExtractOptions) -> usize {
    opts.batch.max(1)
}

impl<'a> Source<'a> {
    /// Frames already read (a feature table or feature file): one item per frame.
    pub fn loaded(frames: Frames) -> Source<'a> {
        Source {
            source: frames.source.clone(),
            items: frames.len(),
            inner: Inner::Loaded(Some(frames)),
            position: 0,
            yielded: 0,
        }
    }

    /// The images of `dataset` through `net`: one item per image.
    pub fn dataset(net: &'a Extractor, dataset: Dataset, opts: ExtractOptions) -> Source<'a> {
        Source {
            source: dataset.source.clone(),
            items: dataset.images.len(),
            inner: Inner::Dataset {
                net,
                dataset,
                opts,
                skipped: Vec::new(),
            },
            position: 0,
            yielded: 0,
        }
    }

    /// The frames of robot data at `path` (see [`robot::open`]) through `net`, with positions of `dims` (2 or
    /// 3) of x, y, z, and stamps and yaws as the label-like columns `t` and `yaw`: one item per image.
    pub fn robot(
        net: &'a Extractor,
        path: &Path,
        robot_opts: &robot::Options,
        opts: ExtractOptions,
        dims: usize,
    ) -> Result<Source<'a>> {
        if !(2..=3).contains(&dims) {
            return Err(bad_input!("--dims must be 2 or 3, not {dims}"));
        }
        let stream = robot::open(path, robot_opts).map_err(robot_error)?;
        warn_damage(&stream.damage());
        for note in stream.notes() {
            status!("{}: {note}", path.display());
        }
        if let Some(declared) = stream.misdeclared_items() {
            status!(
                "{}: holds {} image messages where its summary declares {declared}; reading what it holds",
                path.display(),
                stream.items()
            );
        }
        Ok(Source {
            source: path.to_path_buf(),
            items: stream.items() as usize,
            inner: Inner::Robot {
                net,
                stream: Box::new(stream),
                robot_opts: robot_opts.clone(),
                opts,
                dims,
                undecodable: 0,
                labels: None,
            },
            position: 0,
            yielded: 0,
        })
    }

    /// Robot data labelled by `labels`: each frame gets its label columns by its time, the empty string for one
    /// in no interval. Other inputs carry labels of their own, and are refused naming the labels file.
    pub fn with_labels(mut self, labels: Labels) -> Result<Self> {
        match &mut self.inner {
            Inner::Robot { labels: l, .. } => {
                *l = Some(labels);
                Ok(self)
            }
            _ => Err(bad_input!(
                "--labels {}: labels by recording time are for robot data, and {} is none (feature tables, feature files and image datasets carry labels of their own)",
                labels.path().display(),
                self.source.display()
            )),
        }
    }

    /// The input's path.
    pub fn path(&self) -> &Path {
        &self.source
    }

    /// The input's items, those that give no frame included.
    pub fn items(&self) -> usize {
        self.items
    }

    /// The items passed so far: where a run that stops now continues.
    pub fn position(&self) -> usize {
        self.position
    }

    /// The frames, when they were read whole (feature tables and files).
    pub fn loaded_frames(&self) -> Option<&Frames> {
        match &self.inner {
            Inner::Loaded(frames) => frames.as_ref(),
            _ => None,
        }
    }

    /// What made the frames' features, where known.
    pub fn provenance(&self) -> Option<Provenance> {
        match &self.inner {
            Inner::Loaded(frames) => frames.as_ref().and_then(|f| f.provenance.clone()),
            Inner::Dataset { net, .. } | Inner::Robot { net, .. } => {
                Some(Provenance::of_extractor(net))
            }
        }
    }

    /// Whether the frames come out of the network (their features are extracted as they are read).
    pub fn extracts(&self) -> bool {
        !matches!(self.inner, Inner::Loaded(_))
    }

    /// Passes over the items before `item` without extracting them: the next chunk starts there.
    pub fn skip_to(&mut self, item: usize) -> Result<()> {
        if item < self.position || item > self.items {
            return Err(bad_input!(
                "{}: cannot continue at item {item}: it has {} items and {} were read",
                self.source.display(),
                self.items,
                self.position
            ));
        }
        if let Inner::Robot { stream, .. } = &mut self.inner {
            stream.skip_to(item as u64).map_err(robot_error)?;
        }
        if let Inner::Loaded(Some(frames)) = &mut self.inner {
            *frames = frames.rows(item..frames.len());
        }
        self.position = item;
        Ok(())
    }

    /// The next chunk of frames, `None` once every item was passed. A chunk may hold no frame (every image
    /// of it was left out).
    pub fn next_chunk(&mut self) -> Result<Option<Chunk>> {
        if self.position >= self.items && !matches!(self.inner, Inner::Robot { .. }) {
            return Ok(None);
        }
        let first = self.position;
        let chunk = match &mut self.inner {
            Inner::Loaded(frames) => frames.take().map(|frames| Chunk {
                items: (first..first + frames.len()).collect(),
                end: first + frames.len(),
                frames,
            }),
            Inner::Dataset {
                net,
                dataset,
                opts,
                skipped,
            } => {
                let end = (first + chunk_len(opts)).min(dataset.images.len());
                let done = net
                    .extract_files(&dataset.images[first..end], opts, &|_| {})
                    .map_err(bad)?;
                skipped.extend(done.skipped);
                let items: Vec<usize> = done.rows.iter().map(|r| first + r).collect();
                let frames = dataset_frames(net, dataset, &items, done.features);
                Some(Chunk { frames, items, end })
            }
            Inner::Robot {
                net,
                stream,
                opts,
                dims,
                undecodable,
                labels,
                ..
            } => robot_chunk(
                net,
                stream,
                opts,
                *dims,
                undecodable,
                labels.as_ref(),
                &self.source,
            )?,
        };
        match &chunk {
            Some(c) => {
                self.yielded += c.frames.len();
                self.position = c.end;
            }
            None => self.position = self.items,
        }
        Ok(chunk)
    }

    /// Ends the input: what was left out, in one status line; an input that gave no frame at all (read from
    /// its start) is bad input.
    pub fn finish(self, started_at: usize) -> Result<()> {
        let path = self.source.display();
        match &self.inner {
            Inner::Loaded(_) => Ok(()),
            Inner::Dataset { skipped, .. } => {
                if !skipped.is_empty() {
                    status!(
                        "skipped {} unreadable images, the first: {}",
                        skipped.len(),
                        skipped[0]
                    );
                }
                if self.yielded == 0 && started_at == 0 {
                    return Err(bad_input!("{path}: no image could be read"));
                }
                Ok(())
            }
            Inner::Robot {
                stream,
                robot_opts,
                undecodable,
                ..
            } => {
                let mut skipped = stream.skipped();
                skipped.bad += undecodable;
                let nothing = self.yielded == 0 && started_at == 0;
                if skipped.total() > 0 && !nothing {
                    status!("{path}: {}", skipped.summary(robot_opts.max_pose_gap));
                }
                if nothing {
                    let unplaced = skipped.before_first + skipped.after_last + skipped.gap;
                    let what = match (unplaced, skipped.bad) {
                        _ if skipped.subsampled == skipped.total() => {
                            "no image is kept by --every, --start and --end"
                        }
                        (0, 1..) => "no image could be decoded",
                        (_, 0) => "no frame has a pose",
                        _ => "no frame has both a pose and an image that decodes",
                    };
                    return Err(bad_input!(
                        "{path}: {what} ({})",
                        skipped.summary(robot_opts.max_pose_gap)
                    ));
                }
                Ok(())
            }
        }
    }

    /// Every remaining frame, in one [`Frames`]; `progress` is told of the items passed.
    pub fn collect(mut self, progress: &dyn Fn(usize)) -> Result<Frames> {
        let started_at = self.position;
        let mut all = self.empty_frames();
        while let Some(chunk) = self.next_chunk()? {
            all.append(chunk.frames);
            progress(self.position);
        }
        self.finish(started_at)?;
        Ok(all)
    }

    /// No frames, with this input's source, dimensions and label columns: what chunks are appended to.
    pub fn empty_frames(&self) -> Frames {
        let (dims, feature_dims, labels, names) = match &self.inner {
            Inner::Loaded(Some(f)) => (
                f.position_dims,
                f.feature_dims,
                f.labels.keys().cloned().collect(),
                f.feature_names.clone(),
            ),
            Inner::Loaded(None) => (2, 0, Vec::new(), Vec::new()),
            Inner::Dataset { net, dataset, .. } => (
                dataset.position_dims,
                net.dim(),
                dataset.labels.keys().cloned().collect(),
                Vec::new(),
            ),
            Inner::Robot {
                net, dims, labels, ..
            } => (
                *dims,
                net.dim(),
                robot_label_columns(labels.as_ref()),
                Vec::new(),
            ),
        };
        Frames {
            source: self.source.clone(),
            position_dims: dims,
            positions: Vec::new(),
            feature_dims,
            features: Vec::new(),
            feature_names: names,
            labels: labels.into_iter().map(|l| (l, Vec::new())).collect(),
            images: Vec::new(),
            provenance: self.provenance(),
        }
    }
}

/// The label columns of robot data's frames: `t` and `yaw`, and those of its labels file.
fn robot_label_columns(labels: Option<&Labels>) -> Vec<String> {
    let mut columns = vec!["t".to_string(), "yaw".to_string()];
    columns.extend(labels.iter().flat_map(|l| l.columns().iter().cloned()));
    columns
}

/// The frames of the dataset's images `items`, whose features `net` made as `features`.
fn dataset_frames(
    net: &Extractor,
    dataset: &Dataset,
    items: &[usize],
    features: Vec<f32>,
) -> Frames {
    let d = dataset.position_dims;
    Frames {
        source: dataset.source.clone(),
        position_dims: d,
        positions: items
            .iter()
            .flat_map(|&k| dataset.positions[k * d..(k + 1) * d].iter().copied())
            .collect(),
        feature_dims: net.dim(),
        features,
        feature_names: Vec::new(),
        labels: dataset
            .labels
            .iter()
            .map(|(name, col)| {
                (
                    name.clone(),
                    items.iter().map(|&k| col[k].clone()).collect(),
                )
            })
            .collect(),
        images: items
            .iter()
            .map(|&k| image_name(&dataset.images[k]))
            .collect(),
        provenance: Some(Provenance::of_extractor(net)),
    }
}

/// One warning line for each kind of damage read past in a recording (`--skip-bad`).
pub fn warn_damage(damage: &[robot::Damage]) {
    for d in damage {
        status!("warning: {d}");
    }
}

/// Whether a frame of a robot chunk had a decoded image, now a tensor of the chunk's pixels.
fn is_tensor(frame: &robot::Frame) -> bool {
    matches!(frame.image, FrameImage::NotRead)
}

/// The next chunk of a robot stream's frames through the network, `None` at its end.
fn robot_chunk(
    net: &Extractor,
    stream: &mut robot::Frames,
    opts: &ExtractOptions,
    dims: usize,
    undecodable: &mut u64,
    labels: Option<&Labels>,
    path: &Path,
) -> Result<Option<Chunk>> {
    let len = chunk_len(opts);
    // A decoded image is preprocessed into its slot of `pixels` as it comes and dropped: the chunk holds a
    // batch of 224 × 224 tensors, never a batch of full-size images. Its frame keeps `NotRead`.
    let mut chunk: Vec<robot::Frame> = Vec::with_capacity(len);
    let (mut pixels, mut tensors) = (Vec::new(), 0);
    for frame in stream.by_ref().take(len) {
        let mut frame = frame.map_err(robot_error)?;
        crate::frames::check_position(&frame.position[..dims], || {
            format!(
                "{}: image {} (t = {}): its pose",
                path.display(),
                crate::error::quote(&frame.name),
                frame.stamp
            )
        })?;
        match std::mem::replace(&mut frame.image, FrameImage::NotRead) {
            FrameImage::Decoded(img) => {
                if pixels.is_empty() {
                    pixels = topomap_model::preprocess::batch_buffer(len).map_err(bad)?;
                }
                let out = &mut pixels[tensors * TENSOR_LEN..(tensors + 1) * TENSOR_LEN];
                topomap_model::preprocess::preprocess_into(&img, out);
                tensors += 1;
            }
            other => frame.image = other,
        }
        chunk.push(frame);
    }
    if chunk.is_empty() {
        return Ok(None);
    }
    let mut frames = Frames {
        source: path.to_path_buf(),
        position_dims: dims,
        positions: Vec::new(),
        feature_dims: net.dim(),
        features: Vec::new(),
        feature_names: Vec::new(),
        labels: robot_label_columns(labels)
            .into_iter()
            .map(|c| (c, Vec::new()))
            .collect::<BTreeMap<_, _>>(),
        images: Vec::new(),
        provenance: Some(Provenance::of_extractor(net)),
    };
    let mut items = Vec::new();
    let mut stamps = Vec::new();
    let mut tensors_done = 0;
    let threads = net.threads();
    for run in chunk.chunk_by(|a, b| is_tensor(a) == is_tensor(b)) {
        let (features, kept): (Vec<f32>, Vec<usize>) = match &run[0].image {
            // The same computation as `features_of_decoded` on the run's images: one batch of them.
            FrameImage::NotRead => {
                let n = run.len();
                let batch = &pixels[tensors_done * TENSOR_LEN..(tensors_done + n) * TENSOR_LEN];
                tensors_done += n;
                let features = net.features_nchw(batch, n, threads).map_err(bad)?;
                (features, (0..n).collect())
            }
            FrameImage::Decoded(_) => unreachable!("decoded images are preprocessed as they come"),
            FrameImage::File(_) => {
                let files: Vec<PathBuf> = run
                    .iter()
                    .map(|f| match &f.image {
                        FrameImage::File(file) => file.clone(),
                        _ => unreachable!("runs are of one kind"),
                    })
                    .collect();
                let done = net.extract_files(&files, opts, &|_| {}).map_err(bad)?;
                *undecodable += done.skipped.len() as u64;
                (done.features, done.rows)
            }
        };
        frames.features.extend_from_slice(&features);
        for k in kept {
            let f = &run[k];
            frames.positions.extend_from_slice(&f.position[..dims]);
            frames.images.push(f.name.clone());
            let labels = &mut frames.labels;
            labels
                .get_mut("t")
                .expect("registered")
                .push(f.stamp.to_string());
            labels
                .get_mut("yaw")
                .expect("registered")
                .push(f.yaw.to_string());
            items.push(f.item as usize);
            stamps.push(f.stamp);
        }
    }
    if let Some(labels) = labels {
        let start = stream.recording_start();
        for (name, column) in labels.columns_for(stamps.into_iter(), start) {
            frames.labels.insert(name, column);
        }
    }
    let end = chunk.last().map_or(0, |f| f.item as usize + 1);
    Ok(Some(Chunk { frames, items, end }))
}
