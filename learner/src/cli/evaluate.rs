//! `learner evaluate`: greedy episodes of a saved policy (SB3's `evaluate_policy`, the
//! zoo's `enjoy.py`), from a run directory or a safetensors file.

use super::Error;
use crate::config::TrainConfig;
use crate::engine::checkpoint::{self, CheckpointError};
use crate::engine::eval::{self, FINAL_EVAL_INDEX, Played};
use dqn_env::EnvId;
use dqn_nn::QNetwork;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Most episodes one evaluation plays.
const MAX_EPISODES: u64 = 100_000;

/// Which of a run directory's networks to play.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Which {
    /// best.safetensors: the network of the best periodic evaluation.
    Best,
    /// checkpoint.safetensors: the online network when the run last checkpointed (at
    /// its end with --checkpoint-every).
    Last,
}

/// Flags of `learner evaluate`.
#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// A run directory, or a .safetensors file: a policy (best.safetensors) or a
    /// checkpoint.
    #[arg(value_name = "RUN_DIR|FILE")]
    target: PathBuf,
    /// In a run directory, which network to play.
    #[arg(long, value_enum, default_value = "best")]
    policy: Which,
    /// Greedy episodes to play (1 to 100000).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    episodes: u64,
    /// Root seed of the episodes' start states (default: the run's seed, so the last
    /// network of a run plays that run's final evaluation again; 0 without a run).
    #[arg(long)]
    seed: Option<u64>,
    /// Environment (default: the run's; for a lone policy file, the built-in env of its
    /// input and output sizes).
    #[arg(long, value_name = "ENV", value_parser = super::builtin_env)]
    env: Option<EnvId>,
    /// Write each episode's return and length to this CSV file.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Replace the --csv file if it exists.
    #[arg(long, requires = "csv")]
    overwrite: bool,
}

/// The network to play and what is known of the run it came from.
struct Loaded {
    net: QNetwork,
    file: PathBuf,
    /// The run's config, where one was found.
    config: Option<TrainConfig>,
    /// Words on where the network came from.
    origin: String,
}

fn usage(e: CheckpointError) -> Error {
    Error::Usage(e.to_string())
}

/// The config.json of the run directory `dir`, if there is a readable one.
fn run_config(dir: &Path) -> Option<TrainConfig> {
    let text = std::fs::read_to_string(dir.join("config.json")).ok()?;
    serde_json::from_str(&text).ok()
}

fn load_file(file: &Path) -> Result<Loaded, Error> {
    let format = checkpoint::file_format(file).map_err(usage)?;
    if format == checkpoint::FORMAT {
        let ck = checkpoint::load(file).map_err(usage)?;
        let shape = ck
            .config
            .hyper
            .net_shape()
            .map_err(|e| Error::Usage(format!("{}: {e}", file.display())))?;
        let net = QNetwork::from_params(shape, ck.agent.online.clone())
            .map_err(|e| Error::Usage(format!("{}: {e}", file.display())))?;
        return Ok(Loaded {
            net,
            file: file.to_path_buf(),
            origin: format!("the checkpoint at env step {}", ck.agent.inserted),
            config: Some(ck.config),
        });
    }
    if format != checkpoint::POLICY_FORMAT {
        return Err(Error::Usage(format!(
            "{} is a safetensors file of format {format:?}, neither a policy ({}) nor a checkpoint ({})",
            file.display(),
            checkpoint::POLICY_FORMAT,
            checkpoint::FORMAT
        )));
    }
    let p = checkpoint::load_policy(file).map_err(usage)?;
    let origin = match (p.eval_mean_return, p.env_step) {
        (Some(ret), Some(step)) => {
            format!("the best periodic evaluation, {ret:.1} at env step {step}")
        }
        _ => "a policy file".to_string(),
    };
    Ok(Loaded {
        net: p.net,
        file: file.to_path_buf(),
        config: file.parent().and_then(run_config),
        origin,
    })
}

fn load(target: &Path, which: Which) -> Result<Loaded, Error> {
    if !target.is_dir() {
        return load_file(target);
    }
    let name = match which {
        Which::Best => checkpoint::BEST_FILE_NAME,
        Which::Last => checkpoint::FILE_NAME,
    };
    let file = target.join(name);
    if !file.is_file() {
        let why = match which {
            Which::Best => "no periodic evaluation was recorded yet; try --policy last",
            Which::Last => {
                "the run wrote no checkpoint (give it --checkpoint-every); try --policy best"
            }
        };
        return Err(Error::Usage(format!(
            "{} has no {name}: {why}",
            target.display()
        )));
    }
    let mut loaded = load_file(&file)?;
    if loaded.config.is_none() {
        loaded.config = run_config(target);
    }
    Ok(loaded)
}

/// The env to play: `--env`, else the run's, else the built-in env of the net's sizes;
/// it must fit the network.
fn env_for(given: Option<EnvId>, loaded: &Loaded) -> Result<EnvId, Error> {
    let (input, output) = (loaded.net.shape().input(), loaded.net.shape().output());
    let fits = |e: EnvId| e.spec().obs_dim == input && e.spec().num_actions == output;
    let env = match (given, &loaded.config) {
        (Some(e), _) => e,
        (None, Some(c)) if !c.hyper.env.is_builtin() => {
            return Err(Error::Usage(format!(
                "{} comes from a run of --env {}, which the learner cannot step; give --env if it is a built-in one of {input} observations and {output} actions",
                loaded.file.display(),
                c.hyper.env
            )));
        }
        (None, Some(c)) => c.hyper.env,
        (None, None) => EnvId::ALL.into_iter().find(|&e| fits(e)).ok_or_else(|| {
            Error::Usage(format!(
                "no built-in env has {input} observations and {output} actions, the sizes of {}",
                loaded.file.display()
            ))
        })?,
    };
    if !fits(env) {
        return Err(Error::Usage(format!(
            "{} takes {input} observations and gives {output} actions; {} has {} and {}",
            loaded.file.display(),
            env.spec().gym_id,
            env.spec().obs_dim,
            env.spec().num_actions
        )));
    }
    Ok(env)
}

/// Writes each episode of `played` as a row of `path`; an existing file is refused
/// unless `overwrite`.
fn write_csv(path: &Path, overwrite: bool, played: &Played) -> Result<(), Error> {
    let mut open = std::fs::OpenOptions::new();
    open.write(true);
    if overwrite {
        open.create(true).truncate(true);
    } else {
        open.create_new(true);
    }
    let file = open.open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            Error::Usage(format!(
                "--csv {} exists; give --overwrite to replace it",
                path.display()
            ))
        } else {
            Error::Io(crate::rundir::IoError::new("creating", path, e))
        }
    })?;
    let mut w = std::io::BufWriter::new(file);
    let rows = (|| {
        writeln!(w, "episode,return,length")?;
        for (k, (ret, len)) in played.returns.iter().zip(&played.lengths).enumerate() {
            writeln!(w, "{k},{ret},{len}")?;
        }
        w.flush()
    })();
    rows.map_err(|e| Error::Io(crate::rundir::IoError::new("writing", path, e)))
}

/// Runs `learner evaluate`; returns whether a termination signal cut it short.
pub(super) fn run(args: EvaluateArgs) -> Result<bool, Error> {
    let loaded = load(&args.target, args.policy)?;
    let env = env_for(args.env, &loaded)?;
    let seed = args
        .seed
        .or(loaded.config.as_ref().map(|c| c.hyper.seed))
        .unwrap_or(0);
    let episodes = usize::try_from(args.episodes)
        .map_err(|_| Error::Usage(format!("--episodes {} is too many", args.episodes)))?;
    let played = eval::play(
        env,
        &loaded.net,
        episodes,
        seed,
        FINAL_EVAL_INDEX,
        &dqn_os::signal::termination_requested,
    )
    .map_err(|e| Error::Run(e.into()))?;
    if let Some(path) = &args.csv {
        write_csv(path, args.overwrite, &played)?;
    }
    let r = played.summary();
    let n = r.episodes.max(1) as f64;
    let sd = (played
        .returns
        .iter()
        .map(|x| (x - r.mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let mean_length = played.lengths.iter().map(|&l| f64::from(l)).sum::<f64>() / n;
    dqn_os::outln!(
        "{} ({}) on {}, seed {seed}",
        loaded.file.display(),
        loaded.origin,
        env.spec().gym_id
    );
    dqn_os::outln!(
        "  episodes               {} greedy{}",
        r.episodes,
        if r.interrupted {
            format!(" (of {episodes}: a stop signal cut the evaluation short)")
        } else {
            String::new()
        }
    );
    if r.episodes > 0 {
        dqn_os::outln!(
            "  mean return            {:.2} +- {sd:.2} (population sd)",
            r.mean
        );
        dqn_os::outln!("  min / max return       {:.1} / {:.1}", r.min, r.max);
        dqn_os::outln!("  mean length            {mean_length:.1} env steps");
        let threshold = env.spec().reward_threshold;
        dqn_os::outln!(
            "  solved                 {} (mean return {} the env's threshold {threshold})",
            if r.mean >= threshold { "yes" } else { "no" },
            if r.mean >= threshold {
                "at least"
            } else {
                "below"
            }
        );
    }
    if let Some(path) = &args.csv {
        dqn_os::outln!("  csv                    {}", path.display());
    }
    Ok(r.interrupted)
}
