//! `MapRun`, the one orchestration of a map over recorded inputs: a run stopped between two steps writes a
//! checkpoint that continues, with the same inputs, to exactly the file an unstopped run writes; a finished run
//! refuses its inputs again; the progress it reports adds up to its inputs.

use std::path::{Path, PathBuf};

use topomap::io::frames::read_table;
use topomap::io::mapfile;
use topomap::io::source::Source;
use topomap::run::Progress;
use topomap::{MapOptions, MapRun, Mapped, ParamOverrides};

const WALK: &str = "frame,x,y,f0,f1\n\
0,0.0,0,1,0\n1,0.1,0,1,0.5\n2,1.0,0,0,1\n3,1.2,0,0.2,1\n4,2.0,0,0,0\n5,2.1,0,0.5,0.5\n";
const BACK: &str = "frame,x,y,f0,f1\n0,1.1,0,1,1\n1,0.2,0,0,0\n2,3.5,0,2,2\n";

/// A progress that records what it is told and asks to stop after `stop_after` steps.
#[derive(Default)]
struct Recorder {
    total: Option<u64>,
    advanced: u64,
    steps: usize,
    stop_after: Option<usize>,
    finished: bool,
}

impl Progress for Recorder {
    fn start(&mut self, items: u64) {
        self.total = Some(items);
    }
    fn advance(&mut self, items: u64) {
        self.advanced += items;
    }
    fn finish(&mut self) {
        self.finished = true;
    }
    fn stop_requested(&mut self) -> bool {
        self.steps += 1;
        self.stop_after == Some(self.steps)
    }
}

fn inputs(dir: &Path) -> Vec<PathBuf> {
    [("walk.csv", WALK), ("back.csv", BACK)]
        .into_iter()
        .map(|(name, text)| {
            let path = dir.join(name);
            std::fs::write(&path, text).unwrap();
            path
        })
        .collect()
}

fn run(
    inputs: &[PathBuf],
    output: &Path,
    resume: Option<&Path>,
    progress: &mut Recorder,
) -> anyhow::Result<Mapped> {
    let opts = MapOptions {
        output: output.to_owned(),
        resume: resume.map(Path::to_owned),
        params: ParamOverrides {
            tau: Some(0.1),
            ..ParamOverrides::default()
        },
        checkpoint_every: None,
    };
    let run = MapRun::new(inputs.to_vec(), &[], opts)?;
    let sources = inputs
        .iter()
        .map(|p| Ok(Source::loaded(read_table(p)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    run.run(sources, progress)
}

#[test]
fn a_stopped_run_resumes_to_the_file_an_unstopped_run_writes() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = inputs(dir.path());
    let whole = dir.path().join("whole.map");
    let mut progress = Recorder::default();
    let mapped = run(&inputs, &whole, None, &mut progress).unwrap();
    assert_eq!(mapped.fed, 9);
    assert_eq!((progress.total, progress.advanced), (Some(9), 9));
    assert!(progress.finished);
    // The last step ends the run: it is not asked to stop after it.
    assert_eq!(progress.steps, 8);

    for stop_after in 1..=8 {
        let out = dir.path().join(format!("stopped{stop_after}.map"));
        let mut progress = Recorder {
            stop_after: Some(stop_after),
            ..Recorder::default()
        };
        let err = run(&inputs, &out, None, &mut progress).unwrap_err();
        assert!(
            err.downcast_ref::<topomap::io::signals::Interrupted>()
                .is_some(),
            "{err:#}"
        );
        assert!(err.to_string().contains("--resume"), "{err}");
        let (map, extras) = mapfile::load_with(&out).unwrap();
        assert_eq!(map.steps(), stop_after as u64);
        let checkpoint = extras.checkpoint.unwrap();
        assert_eq!(
            (checkpoint.input, checkpoint.frame),
            if stop_after < 6 {
                (0, stop_after)
            } else {
                (1, stop_after - 6)
            }
        );

        let mut progress = Recorder::default();
        let mapped = run(&inputs, &out, Some(&out), &mut progress).unwrap();
        assert_eq!(mapped.fed, 9 - stop_after);
        assert_eq!(progress.total, Some((9 - stop_after) as u64));
        assert!(
            std::fs::read(&out).unwrap() == std::fs::read(&whole).unwrap(),
            "stopped after {stop_after}: the resumed map differs"
        );
    }
}

#[test]
fn a_finished_run_refuses_its_inputs_again_and_keeps_its_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = inputs(dir.path());
    let out = dir.path().join("m.map");
    run(&inputs[..1], &out, None, &mut Recorder::default()).unwrap();
    let before = std::fs::read(&out).unwrap();

    let err = run(&inputs[..1], &out, Some(&out), &mut Recorder::default()).unwrap_err();
    assert!(topomap::io::is_bad_input(&err), "{err:#}");
    assert!(err.to_string().contains("map them twice"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), before);

    // New inputs continue it; other parameters than the map's are refused before anything is read.
    run(&inputs[1..], &out, Some(&out), &mut Recorder::default()).unwrap();
    let opts = MapOptions {
        output: out.clone(),
        resume: Some(out.clone()),
        params: ParamOverrides {
            lambda: Some(2.0),
            ..ParamOverrides::default()
        },
        checkpoint_every: None,
    };
    let err = MapRun::new(inputs[1..].to_vec(), &[], opts).unwrap_err();
    assert!(topomap::io::is_bad_input(&err), "{err:#}");
    assert!(
        err.to_string().contains("keeps its own parameters"),
        "{err}"
    );
}

#[test]
fn parameter_overrides_apply_over_a_base_and_are_validated() {
    let base = topomap::Params::default();
    assert!(!ParamOverrides::default().any());
    assert_eq!(ParamOverrides::default().apply(base).unwrap(), base);
    let o = ParamOverrides {
        alpha: Some(0.5),
        no_habituation: true,
        ..ParamOverrides::default()
    };
    assert!(o.any());
    let p = o.apply(base).unwrap();
    assert_eq!(
        (p.alpha, p.habituation, p.lambda),
        (0.5, false, base.lambda)
    );
    let bad = ParamOverrides {
        alpha: Some(1.5),
        ..ParamOverrides::default()
    };
    assert!(topomap::io::is_bad_input(&bad.apply(base).unwrap_err()));
}
