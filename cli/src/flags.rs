//! Flags that several commands share: the mapper's parameters, the thread count, and what says what each node
//! is (runs, label column, place model).

use anyhow::Result;
use topomap::io::error::bad;
use topomap::mapper::Params;

/// The method's parameters as flags; unset flags keep the defaults (the paper's values).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ParamArgs {
    /// λ: spatial threshold in metres, 1e-6 to 1e9 (a new node is inserted farther than this from every
    /// node) [default: 0.9].
    #[arg(long)]
    pub lambda: Option<f64>,
    /// α: learning rate of the consolidated features, in ]0, 1[ [default: 0.01].
    #[arg(long)]
    pub alpha: Option<f32>,
    /// τ: habituation threshold on the squared distance to the last consolidated vector, ≥ 0 [default: 1].
    #[arg(long)]
    pub tau: Option<f32>,
    /// γ: persistence of the last visited node's features in a new node, in [0, 1] [default: 0.5].
    #[arg(long)]
    pub gamma: Option<f32>,
    /// β: relative rate of the average distance vector δ, in ]0, 1[ [default: 0.1].
    #[arg(long)]
    pub beta: Option<f32>,
    /// Ablation PM−VP: a new node starts from the input's features alone.
    #[arg(long)]
    pub no_persistence: bool,
    /// Ablation PM−VH: no habituation, every input within λ is consolidated.
    #[arg(long)]
    pub no_habituation: bool,
}

impl ParamArgs {
    /// The parameters the flags ask for.
    pub fn overrides(&self) -> topomap::ParamOverrides {
        let ParamArgs {
            lambda,
            alpha,
            tau,
            gamma,
            beta,
            no_persistence,
            no_habituation,
        } = *self;
        topomap::ParamOverrides {
            lambda,
            alpha,
            tau,
            gamma,
            beta,
            no_persistence,
            no_habituation,
        }
    }

    /// `base` with the given flags applied, validated.
    pub fn apply(&self, base: Params) -> Result<Params> {
        self.overrides().apply(base)
    }
}

/// What says what each node is, for `view`, `export` and `plot`: runs whose frames the nodes win, the label
/// column counted over them, and a place model.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct NodeArgs {
    /// Runs whose frames the nodes win (how many, and their majority label); `view` and `plot` also draw
    /// them. Feature tables, feature files, image datasets or robot data: only positions and labels are read,
    /// no network runs (a bag's images are not even decoded). Repeat for several.
    #[arg(long = "input", short, value_name = "FILE")]
    pub inputs: Vec<std::path::PathBuf>,
    /// The label column whose majority over the frames a node wins is its true class [default: place, when
    /// the inputs have it].
    #[arg(long, value_name = "COLUMN")]
    pub label: Option<String>,
    /// A place model from `train-places`: every node's predicted place and its probabilities.
    #[arg(long, value_name = "MODEL")]
    pub model: Option<std::path::PathBuf>,
}

/// The label column counted when `--label` is not given.
const DEFAULT_LABEL: &str = "place";

/// The runs and the place model `NodeArgs` name, read.
pub struct NodeSources {
    /// Every `--input`'s frames (positions, labels, image paths for datasets).
    pub runs: Vec<topomap::io::Frames>,
    /// The `--model`.
    pub model: Option<topomap::classifier::PlaceModel>,
}

impl NodeArgs {
    /// The files these flags read, to keep an output from replacing one.
    pub fn files(&self) -> Vec<&std::path::Path> {
        let inputs = self.inputs.iter().map(std::path::PathBuf::as_path);
        inputs.chain(self.model.as_deref()).collect()
    }

    /// The label column to count.
    pub fn label(&self) -> &str {
        self.label.as_deref().unwrap_or(DEFAULT_LABEL)
    }

    /// Reads the inputs (robot data as `robot` says; a `--label` given must be in every one) and the model.
    pub fn read(&self, robot: &crate::inputs::RobotArgs) -> Result<NodeSources> {
        let opts = robot.robot_options(false)?;
        let dims = robot.dims.map(usize::from);
        let labels =
            topomap::inputs::labels_for(&self.inputs, &robot.labels, robot.trajectory.is_some())?;
        let runs = self
            .inputs
            .iter()
            .zip(&labels)
            .map(|(p, l)| topomap::io::dataset::trajectory_labelled(p, &opts, dims, l.as_ref()))
            .collect::<Result<Vec<_>>>()?;
        if let Some(label) = &self.label {
            for run in &runs {
                run.label_column(label)?;
            }
        }
        let model = self
            .model
            .as_deref()
            .map(|m| topomap::classifier::PlaceModel::load(m).map_err(bad))
            .transpose()?;
        Ok(NodeSources { runs, model })
    }
}
