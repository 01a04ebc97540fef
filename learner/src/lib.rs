//! The learner: the training core (configuration, replay buffers, the DQN trainer and
//! Adam, the engines, metrics and run directories) and, with the default `app` feature,
//! the application on it (the command line, the study's sweep and figures, the tabular
//! baseline, benchmarks, certificates). A program that embeds the core builds with
//! `default-features = false` and links neither clap, plotters nor rcgen.

pub mod adam;
pub mod config;
pub mod engine;
pub mod metrics;
pub mod progress;
pub mod replay;
pub mod rundir;
pub mod tensorboard;
pub mod trainer;
pub mod workers;

#[cfg(feature = "app")]
pub mod bench;
#[cfg(feature = "app")]
pub mod certs;
#[cfg(feature = "app")]
pub mod cli;
#[cfg(feature = "app")]
pub mod study;
#[cfg(feature = "app")]
pub mod tabular;
