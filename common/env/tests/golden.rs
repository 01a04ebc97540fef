//! Replays every row of Gymnasium 1.4.0's recorded trajectories of CartPole-v1,
//! Acrobot-v1 and MountainCar-v0, and requires bit-for-bit equality of the f64 state, the
//! f32 observation, the reward, terminated and truncated.
//!
//! The CSV paths come from `CARTPOLE_GOLDEN`, `ACROBOT_GOLDEN` and `MOUNTAINCAR_GOLDEN`
//! when set, else `tests/data/<env>_golden.csv` in this repository. A missing, unparsable
//! or empty file fails the test; it never skips. `tests/data/record_golden.py` records the
//! files from Gymnasium, and `tests/tests/golden_record.rs` runs it to check they are what
//! Gymnasium gives. This test needs nothing but this crate: `cargo test -p dqn-env`.

use dqn_env::{AnyEnv, Env, EnvId};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The repository root (this crate lives in `common/env`).
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn golden_path(var: &str, file: &str) -> PathBuf {
    match std::env::var_os(var) {
        Some(p) => PathBuf::from(p),
        None => repo().join("tests/data").join(file),
    }
}

/// How one env's CSV names its columns.
struct Columns {
    state: Vec<String>,
    obs: Vec<String>,
}

impl Columns {
    fn cartpole() -> Self {
        Self {
            state: ["x", "x_dot", "theta", "theta_dot"]
                .map(String::from)
                .to_vec(),
            obs: ["obs_x", "obs_x_dot", "obs_theta", "obs_theta_dot"]
                .map(String::from)
                .to_vec(),
        }
    }

    fn numbered(states: usize, obs: usize) -> Self {
        Self {
            state: (0..states).map(|i| format!("s{i}")).collect(),
            obs: (0..obs).map(|i| format!("obs_{i}")).collect(),
        }
    }
}

struct Row<'a> {
    line: usize,
    fields: Vec<&'a str>,
    index: &'a HashMap<&'a str, usize>,
}

impl Row<'_> {
    fn raw(&self, name: &str) -> &str {
        let i = *self
            .index
            .get(name)
            .unwrap_or_else(|| panic!("golden CSV has no column '{name}'"));
        self.fields
            .get(i)
            .unwrap_or_else(|| panic!("line {}: missing column '{name}'", self.line))
    }

    fn parse<T: std::str::FromStr>(&self, name: &str) -> T {
        let raw = self.raw(name);
        raw.parse().unwrap_or_else(|_| {
            panic!(
                "line {}: column '{name}' = '{raw}' does not parse",
                self.line
            )
        })
    }

    fn flag(&self, name: &str) -> bool {
        match self.raw(name) {
            "0" => false,
            "1" => true,
            other => panic!("line {}: column '{name}' = '{other}' is not 0/1", self.line),
        }
    }

    fn state(&self, cols: &Columns, suffix: &str) -> Vec<u64> {
        cols.state
            .iter()
            .map(|c| self.parse::<f64>(&format!("{c}_{suffix}")).to_bits())
            .collect()
    }
}

/// Replays `var`'s (or the default) CSV for `id`; returns (rows, episodes, truncations).
fn replay(id: EnvId, var: &str, file: &str, cols: &Columns) -> (usize, usize, usize) {
    let path = golden_path(var, file);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read golden CSV {}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or_else(|| panic!("golden CSV {} is empty", path.display()));
    let index: HashMap<&str, usize> = header.split(',').enumerate().map(|(i, c)| (c, i)).collect();
    let spec = id.spec();
    assert_eq!(cols.obs.len(), spec.obs_dim, "{file}: observation columns");

    let mut env = AnyEnv::new(id).expect("a built-in env");
    let (mut rows, mut episodes, mut truncations) = (0usize, 0usize, 0usize);
    for (n, line) in lines.enumerate() {
        let row = Row {
            line: n + 2,
            fields: line.split(',').collect(),
            index: &index,
        };
        let before = row.state(cols, "before");
        if row.parse::<u32>("step") == 0 {
            let state: Vec<f64> = before.iter().map(|&b| f64::from_bits(b)).collect();
            env.reset_to(&state)
                .unwrap_or_else(|e| panic!("line {}: {e}", row.line));
            episodes += 1;
        }
        let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(env.state()),
            before,
            "{file} line {}: state before",
            row.line
        );

        let out = env
            .step(row.parse("action"))
            .unwrap_or_else(|e| panic!("{file} line {}: {e}", row.line));
        assert_eq!(
            bits(env.state()),
            row.state(cols, "after"),
            "{file} line {}: state after",
            row.line
        );
        let obs: Vec<u32> = cols
            .obs
            .iter()
            .map(|c| row.parse::<f32>(c).to_bits())
            .collect();
        assert_eq!(
            out.obs[..spec.obs_dim]
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>(),
            obs,
            "{file} line {}: observation",
            row.line
        );
        assert!(out.obs[spec.obs_dim..].iter().all(|&v| v == 0.0));
        assert_eq!(
            out.reward.to_bits(),
            row.parse::<f32>("reward").to_bits(),
            "{file} line {}: reward",
            row.line
        );
        assert_eq!(
            out.terminated,
            row.flag("terminated"),
            "{file} line {}: terminated",
            row.line
        );
        assert_eq!(
            out.truncated,
            row.flag("truncated"),
            "{file} line {}: truncated",
            row.line
        );
        truncations += usize::from(out.truncated);
        rows += 1;
    }
    assert!(rows > 0, "golden CSV {} has no rows", path.display());
    println!(
        "checked {rows} golden rows bit for bit ({episodes} episodes, {truncations} truncated) from {}",
        path.display()
    );
    (rows, episodes, truncations)
}

#[test]
fn cartpole_matches_gymnasium_bit_for_bit() {
    replay(
        EnvId::CartPole,
        "CARTPOLE_GOLDEN",
        "cartpole_golden.csv",
        &Columns::cartpole(),
    );
}

#[test]
fn acrobot_matches_gymnasium_bit_for_bit() {
    replay(
        EnvId::Acrobot,
        "ACROBOT_GOLDEN",
        "acrobot_golden.csv",
        &Columns::numbered(4, 6),
    );
}

#[test]
fn mountaincar_matches_gymnasium_bit_for_bit() {
    replay(
        EnvId::MountainCar,
        "MOUNTAINCAR_GOLDEN",
        "mountaincar_golden.csv",
        &Columns::numbered(2, 2),
    );
}
