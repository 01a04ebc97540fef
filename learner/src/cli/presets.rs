//! `learner presets`: the embedded preset files, listed or printed whole.

use super::Error;
use crate::config::Preset;
use dqn_env::EnvId;

/// Flags of `learner presets`.
#[derive(Debug, clap::Args)]
pub struct PresetsArgs {
    #[command(subcommand)]
    show: Option<Show>,
}

#[derive(Debug, clap::Subcommand)]
enum Show {
    /// Print one preset's file for an env (a starting point for `train --config`).
    Show {
        /// The preset: default, paper or zoo.
        #[arg(value_enum)]
        preset: Preset,
        /// The env whose values to print: cartpole, acrobot, mountaincar or external.
        #[arg(long, default_value = "cartpole")]
        env: EnvId,
    },
}

/// Lists the presets (or prints one).
pub fn run(args: PresetsArgs) -> Result<(), Error> {
    match args.show {
        Some(Show::Show { preset, env }) => {
            dqn_os::outln!("# learner presets show {} --env {env}", preset.name());
            dqn_os::outln!("{}", preset.file(env).text.trim_end());
        }
        None => {
            dqn_os::outln!("{:<10} {:<12} {:<24} about", "preset", "env", "file");
            for preset in Preset::ALL {
                for env in EnvId::ALL.into_iter().chain([EnvId::External {
                    obs_dim: 0,
                    num_actions: 0,
                }]) {
                    let file = preset.file(env);
                    let about = file
                        .text
                        .lines()
                        .next()
                        .unwrap_or("")
                        .trim_start_matches("# ");
                    dqn_os::outln!(
                        "{:<10} {:<12} {:<24} {about}",
                        preset.name(),
                        env.name(),
                        format!("{}.toml", file.name)
                    );
                }
            }
            dqn_os::outln!(
                "\n`learner presets show PRESET --env ENV` prints one; `learner train --config FILE.toml` runs your own."
            );
        }
    }
    Ok(())
}
