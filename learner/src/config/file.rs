//! A user's config file (`learner train --config FILE.toml`): config.json's keys in TOML,
//! every one optional, laid over the preset for the env; flags then override it. A key
//! the config does not have is an error naming it, so a typo never goes unnoticed.

use super::types::{Preset, TrainConfig};
use dqn_env::EnvId;
use serde_json::{Map, Value};
use std::path::Path;

/// Why a config file cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigFileError {
    /// The file cannot be read.
    #[error("{origin}: {message}")]
    Read {
        /// The file.
        origin: String,
        /// The OS error.
        message: String,
    },
    /// The text is not TOML.
    #[error("{origin}: not TOML: {message}")]
    Syntax {
        /// The file.
        origin: String,
        /// The parser's words.
        message: String,
    },
    /// A key the configuration does not have.
    #[error(
        "{origin}: unknown key '{key}' (the keys are config.json's: `learner train --print-config` prints them all)"
    )]
    UnknownKey {
        /// The file.
        origin: String,
        /// The key, with its table (`ipc.actors`).
        key: String,
    },
    /// A value of the wrong kind.
    #[error("{origin}: {}{message}", if key.is_empty() { String::new() } else { format!("{key}: ") })]
    Value {
        /// The file.
        origin: String,
        /// The key at fault (empty when not known).
        key: String,
        /// What is wrong with it.
        message: String,
    },
}

/// A TOML text as a JSON value (the form the config's types are read from).
pub(super) fn toml_to_json(origin: &str, text: &str) -> Result<Value, ConfigFileError> {
    let table: toml::Table = toml::from_str(text).map_err(|e| ConfigFileError::Syntax {
        origin: origin.to_string(),
        message: e.message().to_string(),
    })?;
    serde_json::to_value(table).map_err(|e| ConfigFileError::Value {
        origin: origin.to_string(),
        key: String::new(),
        message: e.to_string(),
    })
}

/// A user's config file, read and parsed, not yet applied.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigFile {
    origin: String,
    table: Map<String, Value>,
}

impl ConfigFile {
    /// Reads and parses `path`.
    pub fn read(path: &Path) -> Result<Self, ConfigFileError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigFileError::Read {
            origin: origin.clone(),
            message: e.to_string(),
        })?;
        Self::parse(&origin, &text)
    }

    /// Parses `text`, which came from `origin`.
    pub fn parse(origin: &str, text: &str) -> Result<Self, ConfigFileError> {
        match toml_to_json(origin, text)? {
            Value::Object(table) => Ok(Self {
                origin: origin.to_string(),
                table,
            }),
            _ => unreachable!("a TOML document is a table"),
        }
    }

    /// The preset the file names (`preset = "zoo"`), if it names one.
    pub fn preset(&self) -> Result<Option<Preset>, ConfigFileError> {
        self.key("preset")
    }

    /// The env the file names (`env = "acrobot"`, or an `[env.external]` table with
    /// `obs_dim` and `num_actions`), if it names one.
    pub fn env(&self) -> Result<Option<EnvId>, ConfigFileError> {
        let env: Option<EnvId> = self.key("env")?;
        match env {
            Some(EnvId::External {
                obs_dim,
                num_actions,
            }) => EnvId::external(obs_dim, num_actions)
                .map(Some)
                .map_err(|e| self.wrong("env", e.to_string())),
            other => Ok(other),
        }
    }

    /// `base` (the preset for the env) with the file's values laid over it; the file's
    /// `preset` and `env` chose the base and are not laid again.
    pub fn apply(&self, base: &TrainConfig) -> Result<TrainConfig, ConfigFileError> {
        let Value::Object(mut whole) = to_json(base) else {
            unreachable!("a config is a table");
        };
        for (key, value) in &self.table {
            if key == "preset" || key == "env" {
                continue;
            }
            self.lay(&mut whole, key, key, value)?;
        }
        let config: Result<TrainConfig, _> = serde_json::from_value(Value::Object(whole));
        config.map_err(|e| self.blame(base, e.to_string()))
    }

    /// Lays `value` over `into[key]`, tables key by key; `path` names it for errors.
    fn lay(
        &self,
        into: &mut Map<String, Value>,
        key: &str,
        path: &str,
        value: &Value,
    ) -> Result<(), ConfigFileError> {
        let Some(slot) = into.get_mut(key) else {
            return Err(ConfigFileError::UnknownKey {
                origin: self.origin.clone(),
                key: path.to_string(),
            });
        };
        match (slot, value) {
            (Value::Object(table), Value::Object(values)) => {
                for (k, v) in values {
                    self.lay(table, k, &format!("{path}.{k}"), v)?;
                }
                Ok(())
            }
            (slot, value) => {
                *slot = value.clone();
                Ok(())
            }
        }
    }

    /// The error of a file whose values do not make a config, naming the first key
    /// that fails on its own.
    fn blame(&self, base: &TrainConfig, message: String) -> ConfigFileError {
        let culprit = self.table.iter().find(|(key, value)| {
            let Value::Object(mut whole) = to_json(base) else {
                return false;
            };
            self.lay(&mut whole, key, key, value).is_ok()
                && serde_json::from_value::<TrainConfig>(Value::Object(whole)).is_err()
        });
        match culprit {
            Some((key, _)) => self.wrong(key, message),
            None => self.wrong("", message),
        }
    }

    /// The value of a top-level `key`, read as a `T`.
    fn key<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<Option<T>, ConfigFileError> {
        self.table
            .get(key)
            .map(|v| serde_json::from_value(v.clone()).map_err(|e| self.wrong(key, e.to_string())))
            .transpose()
    }

    /// A value error at `key`.
    fn wrong(&self, key: &str, message: String) -> ConfigFileError {
        ConfigFileError::Value {
            origin: self.origin.clone(),
            key: key.to_string(),
            message,
        }
    }
}

/// A config as JSON.
fn to_json(c: &TrainConfig) -> Value {
    serde_json::to_value(c).expect("a config serialises")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayKind;

    fn base() -> TrainConfig {
        Preset::Default.config(EnvId::CartPole)
    }

    #[test]
    fn a_file_lays_its_values_over_the_preset_and_keeps_the_rest() {
        let f = ConfigFile::parse(
            "mine.toml",
            "preset = \"zoo\"\nenv = \"acrobot\"\nreplay = \"per\"\nhidden = [64, 64]\nmax_env_steps = 30_000\n\n[ipc]\nactors = 3\n\n[per]\nalpha = 0.7\n",
        )
        .expect("parses");
        assert_eq!(f.preset(), Ok(Some(Preset::Zoo)));
        assert_eq!(f.env(), Ok(Some(EnvId::Acrobot)));
        let base = Preset::Zoo.config(EnvId::Acrobot);
        let c = f.apply(&base).expect("applies");
        assert_eq!(c.hyper.replay, ReplayKind::Per);
        assert_eq!(c.hyper.hidden, vec![64, 64]);
        assert_eq!(c.budget.max_env_steps, 30_000);
        assert_eq!(c.ipc.actors, 3);
        assert_eq!(c.hyper.per.alpha, 0.7);
        assert_eq!(c.hyper.per.beta0, base.hyper.per.beta0);
        assert_eq!(c.hyper.learning_rate, base.hyper.learning_rate);
        assert_eq!(c.hyper.preset, Preset::Zoo);
        let empty = ConfigFile::parse("empty.toml", "").expect("parses");
        assert_eq!(empty.apply(&base), Ok(base));
    }

    #[test]
    fn an_unknown_key_is_an_error_naming_it() {
        for (text, key) in [
            ("learnig_rate = 0.1\n", "learnig_rate"),
            ("[ipc]\nactor = 2\n", "ipc.actor"),
            ("[per]\nalpha = 0.5\nbeta = 0.4\n", "per.beta"),
        ] {
            let f = ConfigFile::parse("mine.toml", text).expect("parses");
            assert_eq!(
                f.apply(&base()),
                Err(ConfigFileError::UnknownKey {
                    origin: "mine.toml".into(),
                    key: key.into()
                }),
                "{text}"
            );
        }
    }

    #[test]
    fn a_value_of_the_wrong_kind_names_its_key() {
        let f =
            ConfigFile::parse("mine.toml", "seed = 0\nbatch_size = \"many\"\n").expect("parses");
        let e = f.apply(&base()).expect_err("refused");
        let ConfigFileError::Value { key, .. } = &e else {
            panic!("{e:?}");
        };
        assert_eq!(key, "batch_size");
        assert!(e.to_string().starts_with("mine.toml: batch_size: "), "{e}");
        let bad_env = ConfigFile::parse(
            "mine.toml",
            "[env.external]\nobs_dim = 0\nnum_actions = 2\n",
        )
        .expect("parses");
        assert!(matches!(bad_env.env(), Err(ConfigFileError::Value { key, .. }) if key == "env"));
        let syntax = ConfigFile::parse("mine.toml", "seed = \n").expect_err("not TOML");
        assert!(matches!(syntax, ConfigFileError::Syntax { .. }));
        let missing = ConfigFile::read(Path::new("/nonexistent/mine.toml")).expect_err("no file");
        assert!(
            missing.to_string().starts_with("/nonexistent/mine.toml: "),
            "{missing}"
        );
    }
}
