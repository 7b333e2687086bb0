//! `topomap eval …`: the paper's experiments (Section IV) on any dataset the project reads.

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub mod localization;
pub mod objects;
pub mod places;
pub mod places_over_time;
pub mod render;
pub mod report;
pub mod rooms;
pub mod topology;
pub mod tune;

/// Run one of the paper's experiments.
///
/// Example: topomap eval topology --data ../shared/data/cold --runs 10 --seed 0
#[derive(Debug, clap::Subcommand)]
pub enum Eval {
    Topology(topology::Args),
    Places(places::Args),
    PlacesOverTime(places_over_time::Args),
    Rooms(rooms::Args),
    Objects(objects::Args),
    Localization(localization::Args),
    Tune(tune::Args),
    Render(render::Args),
}

pub fn run(eval: Eval) -> Result<()> {
    match eval {
        Eval::Topology(args) => topology::run(args),
        Eval::Places(args) => places::run(args),
        Eval::PlacesOverTime(args) => places_over_time::run(args),
        Eval::Rooms(args) => rooms::run(args),
        Eval::Objects(args) => objects::run(args),
        Eval::Localization(args) => localization::run(args),
        Eval::Tune(args) => tune::run(args),
        Eval::Render(args) => render::run(args),
    }
}

/// The random generator of run `run` of an experiment seeded with `seed`: independent streams per run, so a
/// run's numbers do not depend on how many runs come before it.
pub fn run_rng(seed: u64, run: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(run);
    rng
}

/// Mean and sample standard deviation (0 for fewer than two values).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_is_the_sample_standard_deviation() {
        // mean = 2; squared deviations 1, 0, 1 → var = 2 / (3 − 1) = 1.
        assert_eq!(mean_std(&[1.0, 2.0, 3.0]), (2.0, 1.0));
        assert_eq!(mean_std(&[5.0]), (5.0, 0.0));
    }
}
