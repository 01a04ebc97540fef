//! Replays every row of Gymnasium 1.4.0's recorded CartPole-v1 trajectories and requires
//! bit-for-bit equality of state, observation, reward, terminated and truncated.
//!
//! The CSV path comes from `CARTPOLE_GOLDEN` when set, else
//! `../shared/data/cartpole_golden.csv` relative to the repository root. A missing,
//! unparsable or empty file fails the test; it never skips.

use dqn_common::CartPole;
use std::collections::HashMap;
use std::path::PathBuf;

fn golden_path() -> PathBuf {
    match std::env::var_os("CARTPOLE_GOLDEN") {
        Some(p) => PathBuf::from(p),
        None => {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/cartpole_golden.csv")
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

    fn state(&self, suffix: &str) -> [f64; 4] {
        ["x", "x_dot", "theta", "theta_dot"].map(|c| self.parse(&format!("{c}_{suffix}")))
    }
}

#[test]
fn cartpole_matches_gymnasium_bit_for_bit() {
    let path = golden_path();
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read golden CSV {}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or_else(|| panic!("golden CSV {} is empty", path.display()));
    let index: HashMap<&str, usize> = header.split(',').enumerate().map(|(i, c)| (c, i)).collect();

    let mut env = CartPole::new();
    let (mut rows, mut episodes, mut truncations) = (0usize, 0usize, 0usize);
    for (n, line) in lines.enumerate() {
        let row = Row {
            line: n + 2,
            fields: line.split(',').collect(),
            index: &index,
        };
        let before = row.state("before");
        if row.parse::<u32>("step") == 0 {
            env.reset_to(before);
            episodes += 1;
        }
        let bits = |s: [f64; 4]| s.map(f64::to_bits);
        assert_eq!(
            bits(env.state()),
            bits(before),
            "line {}: state before",
            row.line
        );

        let out = env
            .step(row.parse("action"))
            .unwrap_or_else(|e| panic!("line {}: {e}", row.line));
        assert_eq!(
            bits(env.state()),
            bits(row.state("after")),
            "line {}: state after",
            row.line
        );
        let obs: [f32; 4] =
            ["obs_x", "obs_x_dot", "obs_theta", "obs_theta_dot"].map(|c| row.parse(c));
        assert_eq!(
            out.obs.map(f32::to_bits),
            obs.map(f32::to_bits),
            "line {}: observation",
            row.line
        );
        assert_eq!(
            out.reward.to_bits(),
            row.parse::<f32>("reward").to_bits(),
            "line {}: reward",
            row.line
        );
        assert_eq!(
            out.terminated,
            row.flag("terminated"),
            "line {}: terminated",
            row.line
        );
        assert_eq!(
            out.truncated,
            row.flag("truncated"),
            "line {}: truncated",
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
}
