//! The presets as data: one TOML file per preset and env in `learner/presets/`, embedded
//! in the binary (like rl-baselines3-zoo's hyperparameter files). A file holds every
//! hyperparameter and the env-step budget; the other budgets and the multi-process part
//! start from their defaults.

use super::file::{ConfigFileError, toml_to_json};
use super::types::{Budgets, IpcConfig, Preset, TrainConfig};
use dqn_env::EnvId;

/// One embedded preset file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PresetFile {
    /// Its name: `<preset>-<env>`, or `paper` (the same for every env).
    pub name: &'static str,
    /// Its text.
    pub text: &'static str,
}

/// The embedded file `learner/presets/<name>.toml`.
macro_rules! preset_file {
    ($name:literal) => {
        PresetFile {
            name: $name,
            text: include_str!(concat!("../../presets/", $name, ".toml")),
        }
    };
}

/// Every preset file, in the order `learner presets` lists them.
pub const PRESET_FILES: [PresetFile; 8] = [
    preset_file!("default-cartpole"),
    preset_file!("default-acrobot"),
    preset_file!("default-mountaincar"),
    preset_file!("default-external"),
    preset_file!("paper"),
    preset_file!("zoo-cartpole"),
    preset_file!("zoo-acrobot"),
    preset_file!("zoo-mountaincar"),
];

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Default, Preset::Paper, Preset::Zoo];

    /// The file that holds this preset's values for `env`: the zoo has no settings for an
    /// external or synthetic env, which start from the default preset's for an external
    /// env.
    pub fn file(self, env: EnvId) -> PresetFile {
        let name = match (self, env) {
            (Self::Paper, _) => "paper",
            (Self::Default, EnvId::CartPole) => "default-cartpole",
            (Self::Default, EnvId::Acrobot) => "default-acrobot",
            (Self::Default, EnvId::MountainCar) => "default-mountaincar",
            (Self::Default | Self::Zoo, EnvId::External { .. } | EnvId::Synthetic { .. }) => {
                "default-external"
            }
            (Self::Zoo, EnvId::CartPole) => "zoo-cartpole",
            (Self::Zoo, EnvId::Acrobot) => "zoo-acrobot",
            (Self::Zoo, EnvId::MountainCar) => "zoo-mountaincar",
        };
        PRESET_FILES
            .into_iter()
            .find(|f| f.name == name)
            .expect("every preset and env has a file")
    }

    /// The preset's values for `env`.
    pub fn config(self, env: EnvId) -> TrainConfig {
        self.parse(env)
            .expect("the embedded preset files parse (tested)")
    }

    /// The preset's file for `env`, read into a config.
    fn parse(self, env: EnvId) -> Result<TrainConfig, ConfigFileError> {
        let file = self.file(env);
        let origin = format!("preset {}", file.name);
        let serde_json::Value::Object(mut table) = toml_to_json(&origin, file.text)? else {
            unreachable!("a TOML document is a table");
        };
        let budgets = Budgets {
            max_env_steps: 0,
            max_episodes: None,
            max_seconds: None,
            until_solved: false,
            checkpoint_every: None,
            learner_threads: 1,
        };
        let ipc = IpcConfig {
            // No actor of ours can step an external env: its actors join by hand.
            actors: if env.is_external() {
                0
            } else {
                IpcConfig::default().actors
            },
            ..IpcConfig::default()
        };
        let mut whole = match to_json(&budgets) {
            serde_json::Value::Object(m) => m,
            _ => unreachable!("budgets are a table"),
        };
        whole.insert("ipc".into(), to_json(&ipc));
        whole.insert("env".into(), to_json(&env));
        whole.insert("preset".into(), to_json(&self));
        whole.append(&mut table);
        serde_json::from_value(serde_json::Value::Object(whole)).map_err(|e| {
            ConfigFileError::Value {
                origin,
                key: String::new(),
                message: e.to_string(),
            }
        })
    }
}

/// A config value as JSON.
fn to_json(v: &impl serde::Serialize) -> serde_json::Value {
    serde_json::to_value(v).expect("config types serialise")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trainer::Loss;

    #[test]
    fn presets_are_valid_and_zoo_matches_the_zoo() {
        for p in [Preset::Default, Preset::Paper, Preset::Zoo] {
            for env in EnvId::ALL {
                let c = p.config(env);
                c.validate().expect("preset validates");
                assert_eq!(c.hyper.env, env);
            }
        }
        let mountaincar = Preset::Zoo.config(EnvId::MountainCar);
        assert_eq!(
            (mountaincar.hyper.gamma, mountaincar.hyper.target_update),
            (0.98, 600)
        );
        let zoo = Preset::Zoo.config(EnvId::CartPole).hyper;
        assert_eq!(zoo.hidden, vec![256, 256]);
        assert_eq!((zoo.train_frequency, zoo.gradient_steps), (256, 128));
        assert!((zoo.schedule.epsilon(8000) - 0.04).abs() < 1e-12);
        assert!((zoo.schedule.epsilon(0) - 1.0).abs() < 1e-12);
        let paper = Preset::Paper.config(EnvId::CartPole).hyper;
        assert_eq!((paper.hidden.clone(), paper.loss), (vec![8, 8], Loss::Mse));
        for h in [zoo, paper] {
            assert_eq!(
                (h.terminal_reserve, h.solved_lr_scale),
                (0.0, 1.0),
                "as published"
            );
        }
    }

    #[test]
    fn config_json_is_one_flat_table_with_the_ipc_part_nested() {
        let c = Preset::Default.config(EnvId::CartPole);
        let v = serde_json::to_value(&c).expect("serialises");
        assert_eq!(v["replay"], "uniform");
        assert_eq!(v["schedule"], "linear:4000,end=0.02");
        assert_eq!(v["max_env_steps"], 50_000);
        assert_eq!(v["ipc"]["actors"], 2);
        let back: TrainConfig = serde_json::from_value(v).expect("parses back");
        assert_eq!(back, c);
    }

    #[test]
    fn every_preset_file_gives_every_hyperparameter() {
        let keys = |v: &serde_json::Value| -> Vec<String> {
            v.as_object().expect("a table").keys().cloned().collect()
        };
        let all = keys(&to_json(&Preset::Default.config(EnvId::CartPole).hyper));
        for f in PRESET_FILES {
            let given = keys(&toml_to_json(f.name, f.text).expect("parses"));
            for key in &all {
                let optional = key == "max_grad_norm" || key == "env" || key == "preset";
                assert!(optional || given.contains(key), "{}: no {key}", f.name);
            }
            for key in &given {
                assert!(
                    all.contains(key) || key == "max_env_steps",
                    "{}: unknown key {key}",
                    f.name
                );
            }
        }
        assert_eq!(
            Preset::Paper.config(EnvId::Acrobot).hyper.max_grad_norm,
            None
        );
    }
}
