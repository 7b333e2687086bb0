//! One module per subcommand: its clap `Args` (whose doc comments are the help text) and its `run`.

pub mod demo;
pub mod eval;
pub mod export;
pub mod extract;
pub mod info;
pub mod live;
pub mod localize;
pub mod map;
pub mod objects;
pub mod places;
pub mod plot;
pub mod view;
pub mod weights;
