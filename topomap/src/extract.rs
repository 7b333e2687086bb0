//! Features of every image of one input, written to a feature file, as `topomap extract` writes it: the input's
//! images extracted a chunk at a time, a stop asked for between two chunks (the features so far are then written
//! as an unfinished file that a later run continues), and `--resume` of such a file without extracting its
//! images again. Front ends supply the input, opened ([`Source`](topomap_io::source::Source)), and a
//! [`Progress`](crate::run::Progress).
//!
//! ```
//! use topomap::io::{frames::read_table, source::Source};
//! use topomap::ExtractRun;
//! # fn main() -> anyhow::Result<()> {
//! # let dir = tempfile::tempdir()?;
//! # let walk = dir.path().join("walk.csv");
//! # std::fs::write(&walk, "x,y,f0,f1\n0,0,1,0\n0.5,0,1,1\n2,0,0,1\n")?;
//! let output = dir.path().join("walk.safetensors");
//! let run = ExtractRun::new(walk.clone(), output, None, &[])?; // checks the output, reads a file to resume
//! let source = Source::loaded(read_table(&walk)?);            // usually images: Source::dataset, Source::robot
//! let done = run.run(source, &mut ())?;                       // (): no progress shown, never stopped
//! assert_eq!(done.frames, 3);
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

use anyhow::Result;
use topomap_io::error::shell_quote;
use topomap_io::features::{self, Partial};
use topomap_io::frames::Frames;
use topomap_io::source::Source;
use topomap_io::{atomic, bad_input, signals};

use crate::run::Progress;

/// An extraction of one input to one feature file, new or continuing an unfinished one.
#[derive(Debug)]
pub struct ExtractRun {
    input: PathBuf,
    output: PathBuf,
    resume: Option<Resumed>,
}

/// The unfinished extraction a run continues, as read from its file.
#[derive(Debug)]
struct Resumed {
    path: PathBuf,
    frames: Frames,
    partial: Partial,
}

/// What a finished run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Extracted {
    /// Frames extracted in this run (a resumed run's earlier frames not counted).
    pub frames: usize,
}

impl ExtractRun {
    /// A run over `input` writing `output`, before the input is opened: the output is checked to be writable
    /// and to be none of `input` and `also_read` (the other files the run reads, such as the network's weights),
    /// and the unfinished feature file `resume` (it may be `output`) is read whole and checked to be one of
    /// `input`.
    pub fn new(
        input: PathBuf,
        output: PathBuf,
        resume: Option<PathBuf>,
        also_read: &[&Path],
    ) -> Result<Self> {
        let mut read: Vec<&Path> = vec![&input];
        read.extend(also_read);
        atomic::check_not_an_input(&output, "--output", &read)?;
        atomic::check_writable(&output)?;
        let resume = match resume {
            Some(path) => Some(resumed(path, &input)?),
            None => None,
        };
        Ok(ExtractRun {
            input,
            output,
            resume,
        })
    }

    /// Extracts `source` (the input opened) to the output. When `progress` asks to stop before the last image,
    /// the features so far are written as an unfinished file and the error is [`signals::Interrupted`], which
    /// says how to continue.
    pub fn run(self, mut source: Source<'_>, progress: &mut dyn Progress) -> Result<Extracted> {
        let (mut frames, first) = match self.resume {
            Some(Resumed {
                path,
                frames,
                partial,
            }) => {
                if partial.items != source.items() {
                    return Err(bad_input!(
                        "--resume {}: an extraction of {} images of {}, but {} has {}",
                        path.display(),
                        partial.items,
                        partial.input,
                        self.input.display(),
                        source.items()
                    ));
                }
                let columns = |f: &Frames| f.labels.keys().cloned().collect::<Vec<_>>().join(", ");
                let (had, has) = (columns(&frames), columns(&source.empty_frames()));
                if had != has {
                    return Err(bad_input!(
                        "--resume {}: its frames have the label columns {had}, but this run gives {has}: continue with the labels files it started with",
                        path.display()
                    ));
                }
                source.skip_to(partial.reached)?;
                (frames, partial.reached)
            }
            None => (source.empty_frames(), 0),
        };
        progress.start(source.items() as u64);
        progress.advance(first as u64);
        let earlier = frames.len();
        let mut reached = first;
        while let Some(chunk) = source.next_chunk()? {
            frames.append(chunk.frames);
            progress.advance((source.position() - reached) as u64);
            reached = source.position();
            if reached < source.items() && progress.stop_requested() {
                progress.finish();
                let partial = Partial {
                    input: self.input.display().to_string(),
                    items: source.items(),
                    reached,
                };
                features::save_partial(&frames, Some(&partial), &self.output)?;
                return Err(anyhow::Error::new(signals::Interrupted(format!(
                    "interrupted after {} of {} images: the features so far are in {}; continue with the same command and --resume {}",
                    partial.reached,
                    partial.items,
                    self.output.display(),
                    shell_quote(&self.output.display().to_string())
                ))));
            }
        }
        progress.finish();
        source.finish(first)?;
        features::save(&frames, &self.output)?;
        Ok(Extracted {
            frames: frames.len() - earlier,
        })
    }

    /// The feature file the run writes.
    pub fn output(&self) -> &Path {
        &self.output
    }
}

/// The unfinished extraction at `path`, which must be one of `input`.
fn resumed(path: PathBuf, input: &Path) -> Result<Resumed> {
    let (frames, partial) = features::load_partial(&path)?;
    let Some(partial) = partial else {
        return Err(bad_input!(
            "--resume {}: a finished feature file; there is nothing to continue",
            path.display()
        ));
    };
    let name = |p: &Path| p.file_name().map(|n| n.to_os_string());
    if name(Path::new(&partial.input)) != name(input) {
        return Err(bad_input!(
            "--resume {}: an extraction of {}, not of {}",
            path.display(),
            partial.input,
            input.display()
        ));
    }
    Ok(Resumed {
        path,
        frames,
        partial,
    })
}
