//! A DQN run's configuration, in the parts that behave differently: the hyperparameters
//! (what a checkpoint fixes), the budgets (what a resumed run may change), and the
//! multi-process part (actors and transport; of it only the run id and the actor binary
//! may change on resume). Written whole to `config.json`, with the parts flattened so the
//! file reads as one table; presets give every value.

mod file;
mod invalid;
pub mod memory;
mod presets;
mod types;
mod validate;

pub use file::{ConfigFile, ConfigFileError};
pub use invalid::{ConfigError, Field, Rule};
pub use presets::{PRESET_FILES, PresetFile};
pub use types::*;
