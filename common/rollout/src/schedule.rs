//! Epsilon-greedy exploration schedules: pure functions of the global step, parsed from a
//! short spec string so that every process and every CLI flag names them the same way.
//!
//! Spec grammar: `NAME[:P1[:P2]][,min=F][,end=F]`, for example `exp:0.9999`,
//! `linear:25000`, `sin:0.9999:0.5`, `exp:0.9999,min=0.01`, `linear:8000,end=0.04`.
//! Parameters may be left out to get the study's defaults (`exp` is `exp:0.9999`).

use std::fmt;
use std::str::FromStr;

/// The study's exponential base.
pub const DEFAULT_EXP_BASE: f64 = 0.9999;
/// The study's linear horizon, in steps.
pub const DEFAULT_LINEAR_STEPS: f64 = 25_000.0;
/// The study's logarithmic divisor.
pub const DEFAULT_LOG_K: f64 = 10.0;
/// The study's inverse-decay rate.
pub const DEFAULT_INVERSE_C: f64 = 0.003;
/// The study's sinusoidal envelope base.
pub const DEFAULT_SIN_BASE: f64 = 0.9999;
/// The study's sinusoidal angular frequency (radians per step).
pub const DEFAULT_SIN_FREQ: f64 = 0.5;
/// Ape-X's base epsilon for the per-actor spread.
pub const APEX_EPSILON: f64 = 0.4;
/// Ape-X's exponent range for the per-actor spread.
pub const APEX_ALPHA: f64 = 7.0;

/// The shape of the decay, before the optional floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decay {
    /// `base^t`.
    Exp {
        /// Per-step multiplier, in (0, 1].
        base: f64,
    },
    /// `max(end, 1 - (1 - end) t / steps)`: from 1 down to `end` over `steps` steps.
    Linear {
        /// Steps until `end` is reached, > 0.
        steps: f64,
        /// Value held after `steps`, in [0, 1); 0 gives the study's `max(0, 1 - t/T)`.
        end: f64,
    },
    /// `max(0, 1 - ln(t + 1) / k)`.
    Log {
        /// Divisor, > 0.
        k: f64,
    },
    /// `1 / (1 + c t)`.
    Inverse {
        /// Rate, >= 0.
        c: f64,
    },
    /// `base^t |sin(freq t)|`.
    Sin {
        /// Envelope multiplier, in (0, 1].
        base: f64,
        /// Angular frequency in radians per step, finite.
        freq: f64,
    },
    /// A constant epsilon.
    Const {
        /// The value, in [0, 1].
        epsilon: f64,
    },
}

/// An epsilon schedule: a decay with an optional floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// The decay curve.
    pub decay: Decay,
    /// Lower bound applied after the decay, in [0, 1].
    pub min: f64,
}

/// Why a schedule spec was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    /// The spec was empty.
    #[error(
        "empty schedule spec; expected e.g. exp:0.9999, linear:25000, log:10, inverse:0.003, sin:0.9999:0.5, const:0.1"
    )]
    Empty,
    /// An option was given twice (`end=0.02,end=0.1`): which one was meant is unknown.
    #[error("option '{0}' is given twice")]
    DuplicateOption(String),
    /// The name is not one of the known schedules.
    #[error("unknown schedule '{0}'; expected one of exp, linear, log, inverse, sin, const")]
    UnknownName(String),
    /// A parameter the schedule needs has no default and was not given.
    #[error("schedule '{schedule}' needs parameter {param}")]
    MissingParam {
        /// Schedule name.
        schedule: &'static str,
        /// Parameter name.
        param: &'static str,
    },
    /// More positional parameters than the schedule takes.
    #[error("schedule '{schedule}' takes at most {max} parameter(s), got {got}")]
    TooManyParams {
        /// Schedule name.
        schedule: &'static str,
        /// How many it takes.
        max: usize,
        /// How many were given.
        got: usize,
    },
    /// A parameter is not a number.
    #[error("parameter {param} = '{value}' is not a number")]
    NotANumber {
        /// Parameter name.
        param: &'static str,
        /// The text given.
        value: String,
    },
    /// A parameter is outside its allowed range.
    #[error("parameter {param} = {value} is out of range: must be {range}")]
    OutOfRange {
        /// Parameter name.
        param: &'static str,
        /// The value given.
        value: f64,
        /// The allowed range, in words.
        range: &'static str,
    },
    /// An option after a comma is not `min=` or `end=`, or `end=` on a non-linear schedule.
    #[error("unknown option '{0}'; allowed: min=F (any schedule), end=F (linear only)")]
    UnknownOption(String),
}

impl Schedule {
    /// A schedule without a floor.
    pub const fn new(decay: Decay) -> Self {
        Self { decay, min: 0.0 }
    }

    /// Epsilon at global step `t`.
    #[inline]
    pub fn epsilon(&self, t: u64) -> f64 {
        let t = t as f64;
        let raw = match self.decay {
            Decay::Exp { base } => base.powf(t),
            Decay::Linear { steps, end } => (1.0 - (1.0 - end) * t / steps).max(end),
            Decay::Log { k } => (1.0 - (t + 1.0).ln() / k).max(0.0),
            Decay::Inverse { c } => 1.0 / (1.0 + c * t),
            Decay::Sin { base, freq } => base.powf(t) * (freq * t).sin().abs(),
            Decay::Const { epsilon } => epsilon,
        };
        raw.max(self.min)
    }

    /// Ape-X's per-actor constant epsilon: actor `index` of `count` gets
    /// `epsilon^(1 + alpha * index / (count - 1))` (a single actor gets `epsilon`).
    pub fn apex(index: usize, count: usize, epsilon: f64, alpha: f64) -> Self {
        let exponent = if count <= 1 {
            1.0
        } else {
            1.0 + alpha * index as f64 / (count - 1) as f64
        };
        Self::new(Decay::Const {
            epsilon: epsilon.powf(exponent),
        })
    }
}

/// The schedule names a spec may start with.
const KNOWN: [&str; 6] = ["exp", "linear", "log", "inverse", "sin", "const"];

impl FromStr for Schedule {
    type Err = ScheduleError;

    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        let spec = spec.trim();
        if spec.is_empty() {
            return Err(ScheduleError::Empty);
        }
        let mut parts = spec.split(',');
        let head = parts.next().unwrap_or_default();
        let mut fields = head.split(':');
        let name = fields.next().unwrap_or_default().trim();
        let params: Vec<&str> = fields.collect();
        if !KNOWN.contains(&name) {
            return Err(if name.is_empty() {
                ScheduleError::Empty
            } else {
                ScheduleError::UnknownName(name.to_string())
            });
        }
        let mut min = 0.0;
        let mut end = None;
        let mut seen: Vec<&str> = Vec::new();
        for option in parts {
            let (key, value) = option
                .split_once('=')
                .ok_or_else(|| ScheduleError::UnknownOption(option.to_string()))?;
            let key = key.trim();
            if seen.contains(&key) {
                return Err(ScheduleError::DuplicateOption(key.to_string()));
            }
            seen.push(key);
            match key {
                "min" => min = in_range("min", number("min", value)?, 0.0, 1.0)?,
                "end" if name == "linear" => {
                    let v = number("end", value)?;
                    if !(0.0..1.0).contains(&v) {
                        return Err(out_of_range("end", v, "in [0, 1)"));
                    }
                    end = Some(v);
                }
                _ => return Err(ScheduleError::UnknownOption(option.to_string())),
            }
        }
        let decay = match name {
            "exp" => {
                let [base] = positional("exp", &params, [Some(DEFAULT_EXP_BASE)], ["B"])?;
                Decay::Exp {
                    base: unit_base("B", base)?,
                }
            }
            "linear" => {
                let [steps] = positional("linear", &params, [Some(DEFAULT_LINEAR_STEPS)], ["T"])?;
                Decay::Linear {
                    steps: positive("T", steps)?,
                    end: end.unwrap_or(0.0),
                }
            }
            "log" => {
                let [k] = positional("log", &params, [Some(DEFAULT_LOG_K)], ["K"])?;
                Decay::Log {
                    k: positive("K", k)?,
                }
            }
            "inverse" => {
                let [c] = positional("inverse", &params, [Some(DEFAULT_INVERSE_C)], ["C"])?;
                if !(c.is_finite() && c >= 0.0) {
                    return Err(out_of_range("C", c, "finite and >= 0"));
                }
                Decay::Inverse { c }
            }
            "sin" => {
                let [base, freq] = positional(
                    "sin",
                    &params,
                    [Some(DEFAULT_SIN_BASE), Some(DEFAULT_SIN_FREQ)],
                    ["B", "W"],
                )?;
                if !freq.is_finite() {
                    return Err(out_of_range("W", freq, "finite"));
                }
                Decay::Sin {
                    base: unit_base("B", base)?,
                    freq,
                }
            }
            "const" => {
                let [epsilon] = positional("const", &params, [None], ["E"])?;
                Decay::Const {
                    epsilon: in_range("E", epsilon, 0.0, 1.0)?,
                }
            }
            "" => return Err(ScheduleError::Empty),
            other => return Err(ScheduleError::UnknownName(other.to_string())),
        };
        Ok(Self { decay, min })
    }
}

impl fmt::Display for Schedule {
    /// Writes the spec that parses back to this schedule.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.decay {
            Decay::Exp { base } => write!(f, "exp:{base}")?,
            Decay::Linear { steps, end } => {
                write!(f, "linear:{steps}")?;
                if end != 0.0 {
                    write!(f, ",end={end}")?;
                }
            }
            Decay::Log { k } => write!(f, "log:{k}")?,
            Decay::Inverse { c } => write!(f, "inverse:{c}")?,
            Decay::Sin { base, freq } => write!(f, "sin:{base}:{freq}")?,
            Decay::Const { epsilon } => write!(f, "const:{epsilon}")?,
        }
        if self.min != 0.0 {
            write!(f, ",min={}", self.min)?;
        }
        Ok(())
    }
}

/// A schedule is stored (config.json, checkpoints) as its spec string.
impl serde::Serialize for Schedule {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for Schedule {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let spec = <String as serde::Deserialize>::deserialize(d)?;
        spec.parse().map_err(serde::de::Error::custom)
    }
}

fn positional<const N: usize>(
    schedule: &'static str,
    given: &[&str],
    defaults: [Option<f64>; N],
    names: [&'static str; N],
) -> Result<[f64; N], ScheduleError> {
    if given.len() > N {
        return Err(ScheduleError::TooManyParams {
            schedule,
            max: N,
            got: given.len(),
        });
    }
    let mut out = [0.0; N];
    for i in 0..N {
        out[i] = match given.get(i).map(|s| s.trim()) {
            // `exp:` names a parameter and gives it no value: not a silent default.
            Some("") => {
                return Err(ScheduleError::MissingParam {
                    schedule,
                    param: names[i],
                });
            }
            Some(text) => number(names[i], text)?,
            None => defaults[i].ok_or(ScheduleError::MissingParam {
                schedule,
                param: names[i],
            })?,
        };
    }
    Ok(out)
}

fn number(param: &'static str, text: &str) -> Result<f64, ScheduleError> {
    let value: f64 = text.trim().parse().map_err(|_| ScheduleError::NotANumber {
        param,
        value: text.to_string(),
    })?;
    if value.is_nan() {
        return Err(ScheduleError::NotANumber {
            param,
            value: text.to_string(),
        });
    }
    Ok(value)
}

fn out_of_range(param: &'static str, value: f64, range: &'static str) -> ScheduleError {
    ScheduleError::OutOfRange {
        param,
        value,
        range,
    }
}

fn in_range(param: &'static str, v: f64, lo: f64, hi: f64) -> Result<f64, ScheduleError> {
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(out_of_range(param, v, "in [0, 1]"))
    }
}

fn unit_base(param: &'static str, v: f64) -> Result<f64, ScheduleError> {
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(out_of_range(param, v, "in (0, 1]"))
    }
}

fn positive(param: &'static str, v: f64) -> Result<f64, ScheduleError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(out_of_range(param, v, "finite and > 0"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eps(spec: &str, t: u64) -> f64 {
        spec.parse::<Schedule>()
            .unwrap_or_else(|e| panic!("{spec}: {e}"))
            .epsilon(t)
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} != {b}");
    }

    #[test]
    fn exponential_at_known_points() {
        close(eps("exp:0.9999", 0), 1.0);
        close(eps("exp:0.9999", 10_000), 0.9999f64.powi(10_000));
        close(eps("exp", 6931), 0.9999f64.powi(6931));
        close(eps("exp:0.5", 3), 0.125);
    }

    #[test]
    fn linear_at_known_points() {
        close(eps("linear:25000", 0), 1.0);
        close(eps("linear", 12_500), 0.5);
        close(eps("linear:25000", 25_000), 0.0);
        close(eps("linear:25000", 90_000), 0.0);
        close(eps("linear:8000,end=0.04", 4000), 0.52);
        close(eps("linear:8000,end=0.04", 8000), 0.04);
        close(eps("linear:8000,end=0.04", 50_000), 0.04);
    }

    #[test]
    fn logarithmic_at_known_points() {
        close(eps("log:10", 0), 1.0);
        close(eps("log", 99), 1.0 - 100f64.ln() / 10.0);
        close(eps("log:10", 22_026), 0.0); // ln(22027) > 10 > ln(22026)
        assert!(eps("log:10", 22_025) > 0.0);
        close(eps("log:10", 1_000_000), 0.0);
    }

    #[test]
    fn inverse_at_known_points() {
        close(eps("inverse:0.003", 0), 1.0);
        close(eps("inverse", 1000), 0.25);
        close(eps("inverse:0", 1000), 1.0);
    }

    #[test]
    fn sinusoidal_at_known_points() {
        close(eps("sin:0.9999:0.5", 0), 0.0);
        close(eps("sin", 3), 0.9999f64.powi(3) * 1.5f64.sin().abs());
        close(eps("sin:1:0.5", 7), 3.5f64.sin().abs());
    }

    #[test]
    fn constant_and_floor() {
        close(eps("const:0.1", 123), 0.1);
        close(eps("exp:0.9999,min=0.01", 0), 1.0);
        close(eps("exp:0.9999,min=0.01", 1_000_000), 0.01);
        close(eps("linear:100,min=0.05", 99), 0.05);
    }

    #[test]
    fn apex_spread() {
        close(Schedule::apex(0, 4, 0.4, 7.0).epsilon(0), 0.4);
        close(Schedule::apex(3, 4, 0.4, 7.0).epsilon(9), 0.4f64.powi(8));
        close(Schedule::apex(1, 3, 0.4, 7.0).epsilon(0), 0.4f64.powf(4.5));
        close(Schedule::apex(0, 1, 0.4, 7.0).epsilon(0), 0.4);
    }

    #[test]
    fn display_round_trips() {
        for spec in [
            "exp:0.9999",
            "linear:25000",
            "linear:8000,end=0.04",
            "log:10",
            "inverse:0.003",
            "sin:0.9999:0.5",
            "const:0.1",
            "exp:0.999,min=0.01",
        ] {
            let s: Schedule = spec.parse().expect(spec);
            assert_eq!(s.to_string(), spec);
            assert_eq!(s.to_string().parse::<Schedule>(), Ok(s));
        }
    }

    #[test]
    fn serde_uses_the_spec_string() {
        let s: Schedule = "linear:8000,end=0.04".parse().expect("spec");
        let json = serde_json::to_string(&s).expect("serialises");
        assert_eq!(json, "\"linear:8000,end=0.04\"");
        assert_eq!(serde_json::from_str::<Schedule>(&json).expect("parses"), s);
        assert!(serde_json::from_str::<Schedule>("\"cosine\"").is_err());
    }

    fn err(spec: &str) -> ScheduleError {
        spec.parse::<Schedule>()
            .expect_err(&format!("{spec} should be refused"))
    }

    #[test]
    fn parse_errors() {
        assert_eq!(err(""), ScheduleError::Empty);
        assert_eq!(err("  "), ScheduleError::Empty);
        assert_eq!(err("cosine:3"), ScheduleError::UnknownName("cosine".into()));
        assert_eq!(
            err("const"),
            ScheduleError::MissingParam {
                schedule: "const",
                param: "E"
            }
        );
        assert_eq!(
            err("exp:0.9:0.1"),
            ScheduleError::TooManyParams {
                schedule: "exp",
                max: 1,
                got: 2
            }
        );
        assert!(matches!(
            err("exp:abc"),
            ScheduleError::NotANumber { param: "B", .. }
        ));
        assert!(matches!(err("exp:nan"), ScheduleError::NotANumber { .. }));
        assert!(matches!(
            err("exp:1.5"),
            ScheduleError::OutOfRange { param: "B", .. }
        ));
        assert!(matches!(err("exp:0"), ScheduleError::OutOfRange { .. }));
        assert!(matches!(
            err("linear:0"),
            ScheduleError::OutOfRange { param: "T", .. }
        ));
        assert!(matches!(err("linear:-5"), ScheduleError::OutOfRange { .. }));
        assert!(matches!(
            err("log:inf"),
            ScheduleError::OutOfRange { param: "K", .. }
        ));
        assert!(matches!(
            err("inverse:-1"),
            ScheduleError::OutOfRange { param: "C", .. }
        ));
        assert!(matches!(
            err("sin:0.9:inf"),
            ScheduleError::OutOfRange { param: "W", .. }
        ));
        assert!(matches!(
            err("const:1.1"),
            ScheduleError::OutOfRange { param: "E", .. }
        ));
        assert!(matches!(
            err("exp,min=2"),
            ScheduleError::OutOfRange { param: "min", .. }
        ));
        assert!(matches!(
            err("linear,end=1"),
            ScheduleError::OutOfRange { param: "end", .. }
        ));
        assert_eq!(
            err("exp,end=0.1"),
            ScheduleError::UnknownOption("end=0.1".into())
        );
        assert_eq!(
            err("exp,floor"),
            ScheduleError::UnknownOption("floor".into())
        );
        assert_eq!(
            err("linear:100,end=0.02,end=0.1"),
            ScheduleError::DuplicateOption("end".into())
        );
        assert_eq!(
            err("exp,min=0.1,min=0.1"),
            ScheduleError::DuplicateOption("min".into())
        );
        assert_eq!(
            err("piecewise:0:1,100:0.1"),
            ScheduleError::UnknownName("piecewise".into())
        );
        for empty in ["exp:", "sin:0.9999:", "linear: ,end=0.1"] {
            assert!(
                matches!(err(empty), ScheduleError::MissingParam { .. }),
                "{empty}"
            );
        }
    }
}
