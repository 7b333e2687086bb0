//! Flags that several commands share: the mapper's parameters and the thread count.

use anyhow::Result;
use topomap_io::error::bad;
use topomap_mapper::Params;

/// The method's parameters as flags; unset flags keep the defaults (the paper's values).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ParamArgs {
    /// λ: spatial threshold in metres (a new node is inserted farther than this from every node)
    /// [default: 0.9].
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
    /// Whether any parameter was given on the command line.
    pub fn any(&self) -> bool {
        let ParamArgs {
            lambda,
            alpha,
            tau,
            gamma,
            beta,
            no_persistence,
            no_habituation,
        } = self;
        lambda.is_some()
            || alpha.is_some()
            || tau.is_some()
            || gamma.is_some()
            || beta.is_some()
            || *no_persistence
            || *no_habituation
    }

    /// `base` with the given flags applied, validated.
    pub fn apply(&self, base: Params) -> Result<Params> {
        let p = Params {
            lambda: self.lambda.unwrap_or(base.lambda),
            alpha: self.alpha.unwrap_or(base.alpha),
            tau: self.tau.unwrap_or(base.tau),
            gamma: self.gamma.unwrap_or(base.gamma),
            beta: self.beta.unwrap_or(base.beta),
            persistence: base.persistence && !self.no_persistence,
            habituation: base.habituation && !self.no_habituation,
        };
        p.validate().map_err(bad)?;
        Ok(p)
    }
}

/// Sets the network's thread count; candle's CPU kernels read `RAYON_NUM_THREADS`.
pub fn set_threads(threads: usize) -> Result<()> {
    crate::limits::check("--threads", threads, crate::limits::THREADS)?;
    // Set before any of our threads starts; candle reads it whenever it splits work.
    std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    Ok(())
}
