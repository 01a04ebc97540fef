//! `learner bench pipeline`: the multi-process engine for a fixed time at several actor
//! sets, ingest-only and with training, so users see how cost grows with actors, and
//! what a remote actor (Zenoh over loopback) delivers next to a local one (iceoryx2), in
//! the same run.

use super::Error;
use crate::config::TrainConfig;
use crate::engine::ipc::ledger::Transport;
use crate::engine::{self, RunOptions};
use crate::progress::Progress;
use crate::rundir::RunDir;
use dqn_env::EnvId;
use std::path::Path;

/// Flags of `learner bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Debug, clap::Subcommand)]
enum BenchWhat {
    /// Actors -> learner throughput and latency over iceoryx2, and over Zenoh with
    /// --remote-actors.
    #[command(allow_negative_numbers = true)]
    Pipeline(PipelineArgs),
    /// The learner's kernels in isolation: this CPU's FMA peak, train steps (64x64,
    /// 128x128, 256x256) with their share of it, PER sample + update and uniform sample
    /// at full 1e4/1e5/1e6 buffers; wall and thread-CPU time.
    #[command(allow_negative_numbers = true)]
    Kernels(super::kernels::KernelsArgs),
}

/// Which learner loads to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Load {
    /// The learner only ingests into replay (measures the transport and the actors).
    Ingest,
    /// The learner trains at the default preset's sample-to-insert ratio.
    Train,
    /// Both, one after the other.
    Both,
}

#[derive(Debug, clap::Args)]
struct PipelineArgs {
    /// Actor counts to measure, e.g. 1,2,4.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    actors: Vec<usize>,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Learner load.
    #[arg(long, value_enum, default_value_t = Load::Both)]
    load: Load,
    /// Transitions per shared-memory batch.
    #[arg(long, default_value_t = 64)]
    actor_batch: usize,
    /// Environments each actor steps together (one batched forward pass acts for all).
    #[arg(long, default_value_t = 1)]
    envs_per_actor: usize,
    /// Environment the actors step (cartpole, acrobot, mountaincar, or synthetic:D: D
    /// observation values, cheap dynamics), with its default preset.
    #[arg(long, value_name = "ENV", default_value_t = EnvId::CartPole, value_parser = super::actor_env)]
    env: EnvId,
    /// Draws the scaling figures (updates/s and env steps/s, transit p99, against
    /// actors; median and range over repeated counts) into this directory.
    #[arg(long)]
    plot: Option<std::path::PathBuf>,
    /// Remote actor counts to measure as well, e.g. 1,2: each R gives a row of R remote
    /// actors alone and one of 1 local + R remote. The bench starts them on this host,
    /// connected over Zenoh to the learner's --listen endpoint.
    #[arg(long, value_delimiter = ',')]
    remote_actors: Vec<usize>,
    /// Where the learner listens for the remote actors (default: a free port of
    /// 127.0.0.1); each remote row is measured over plain TCP and over TLS there,
    /// whichever scheme is given.
    #[arg(long, value_name = "tcp/HOST:PORT")]
    listen: Option<String>,
    /// Measures what a transition's width costs instead, e.g. 4,64,512,4096: one
    /// ingest-only row per width D and actor count, the actors stepping synthetic:D and
    /// exploring only, with transitions/s and bytes/s into replay beside this machine's
    /// memory-copy rate measured in the same run.
    #[arg(long, value_delimiter = ',', value_name = "D,...", conflicts_with_all = ["remote_actors", "listen", "plot"])]
    obs_dims: Vec<u64>,
}

/// The figures of one measured row that the summary and the figures use.
#[derive(Debug, Clone, Copy)]
struct Row {
    train: bool,
    set: Set,
    env_steps_per_s: f64,
    updates_per_s: f64,
    transit_p99_us: f64,
    /// Env steps per second per local actor, and per remote actor.
    per_local: f64,
    per_remote: f64,
}

/// One actor set: local actors (iceoryx2) and remote ones (Zenoh over plain TCP, or
/// over QUIC with TLS).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Set {
    local: usize,
    remote: usize,
    tls: bool,
}

impl Set {
    fn local(local: usize) -> Self {
        Self {
            local,
            remote: 0,
            tls: false,
        }
    }
}

impl std::fmt::Display for Set {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.local, self.remote) {
            (l, 0) => write!(f, "{l}"),
            (0, r) => write!(f, "{r}R"),
            (l, r) => write!(f, "{l}+{r}R"),
        }?;
        if self.tls {
            write!(f, "-tls")?;
        }
        Ok(())
    }
}

/// Median, low and high of `values` (not empty).
fn spread(values: Vec<f64>) -> (f64, f64, f64) {
    let s = crate::bench::kernels::Spread::of(values);
    (s.median, s.min, s.max)
}

/// The rows of each (load, actor set), in the order they were first measured.
fn groups(rows: &[Row]) -> Vec<(bool, Set, Vec<Row>)> {
    let mut out: Vec<(bool, Set, Vec<Row>)> = Vec::new();
    for r in rows {
        match out
            .iter_mut()
            .find(|(t, a, _)| *t == r.train && *a == r.set)
        {
            Some((_, _, v)) => v.push(*r),
            None => out.push((r.train, r.set, vec![*r])),
        }
    }
    out
}

fn load_name(train: bool) -> &'static str {
    if train { "train" } else { "ingest" }
}

/// Prints median [low-high] per (load, actors) when any count was measured twice.
fn print_summary(rows: &[Row]) {
    let groups = groups(rows);
    if groups.iter().all(|(_, _, v)| v.len() < 2) {
        return;
    }
    dqn_os::outln!("median [low-high] over the rows of each load and actor set:");
    for (train, actors, v) in &groups {
        let f = |get: fn(&Row) -> f64| {
            let (m, lo, hi) = spread(v.iter().map(get).collect());
            format!("{m:.0} [{lo:.0}-{hi:.0}]")
        };
        dqn_os::outln!(
            "{:<7} {:>6} runs {:>2}  env steps/s {}  updates/s {}  transit99 us {}",
            load_name(*train),
            actors,
            v.len(),
            f(|r| r.env_steps_per_s),
            f(|r| r.updates_per_s),
            f(|r| r.transit_p99_us),
        );
    }
}

/// Prints what a remote actor delivers against a local one, from rows of this run and
/// load: in a mixed row, per remote actor over per local actor of the same row; in a
/// remote-only row, over the local-only row with as many actors.
fn print_remote_ratios(rows: &[Row]) {
    let median_local = |train: bool, local: usize| {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.train == train && r.set == Set::local(local))
            .map(|r| r.per_local)
            .collect();
        (!v.is_empty()).then(|| spread(v).0)
    };
    for r in rows.iter().filter(|r| r.set.remote > 0) {
        let (base, against) = if r.set.local > 0 {
            (
                Some(r.per_local),
                "a local actor of the same row".to_string(),
            )
        } else {
            (
                median_local(r.train, r.set.remote),
                format!("a local actor of row {}", r.set.remote),
            )
        };
        let Some(base) = base else {
            continue;
        };
        dqn_os::outln!(
            "{:<7} {:>6}  env steps/s per remote actor / {against}: {:.2} ({:.0} / {base:.0})",
            load_name(r.train),
            r.set.to_string(),
            r.per_remote / base.max(1e-9),
            r.per_remote
        );
    }
}

/// Prints what TLS costs: per remote actor and in total, each TLS row's env steps/s
/// over the median of the same actor set's plain TCP rows of this run.
fn print_tls_ratios(rows: &[Row]) {
    for (train, set, v) in groups(rows).iter().filter(|(_, s, _)| s.tls) {
        let plain = Set { tls: false, ..*set };
        let tcp: Vec<&Row> = rows
            .iter()
            .filter(|r| r.train == *train && r.set == plain)
            .collect();
        if tcp.is_empty() {
            continue;
        }
        let median =
            |rows: &[&Row], get: fn(&Row) -> f64| spread(rows.iter().map(|r| get(r)).collect()).0;
        let tls: Vec<&Row> = v.iter().collect();
        let (per_tls, per_tcp) = (
            median(&tls, |r| r.per_remote),
            median(&tcp, |r| r.per_remote),
        );
        let (all_tls, all_tcp) = (
            median(&tls, |r| r.env_steps_per_s),
            median(&tcp, |r| r.env_steps_per_s),
        );
        dqn_os::outln!(
            "{:<7} {:>6}  TLS / plain TCP: env steps/s per remote actor {:.2} ({per_tls:.0} / {per_tcp:.0}), all actors {:.2} ({all_tls:.0} / {all_tcp:.0})",
            load_name(*train),
            set.to_string(),
            per_tls / per_tcp.max(1e-9),
            all_tls / all_tcp.max(1e-9),
        );
    }
}

/// Draws the scaling figures into `dir`: throughput (updates/s with training, env
/// steps/s ingest-only) and transit p99, one bar group per actor count.
fn plot(dir: &std::path::Path, rows: &[Row]) -> Result<Vec<std::path::PathBuf>, Error> {
    use crate::study::plot::{BarGroup, bar_chart};
    let groups = groups(rows);
    let mut written = Vec::new();
    for (train, file, title, y, get) in [
        (
            true,
            "pipeline_updates.png",
            "Updates/s with training, against actors (2-core machine)",
            "updates/s",
            (|r: &Row| r.updates_per_s) as fn(&Row) -> f64,
        ),
        (
            false,
            "pipeline_ingest.png",
            "Env steps/s ingest-only, against actors (2-core machine)",
            "env steps/s",
            |r: &Row| r.env_steps_per_s,
        ),
    ] {
        let bars: Vec<BarGroup> = groups
            .iter()
            .filter(|(t, _, _)| *t == train)
            .map(|(_, actors, v)| BarGroup {
                label: format!("{actors} actors"),
                bars: vec![spread(v.iter().map(get).collect())],
            })
            .collect();
        if bars.is_empty() {
            continue;
        }
        let path = dir.join(file);
        bar_chart(&path, title, y, &[load_name(train)], &bars, None)?;
        written.push(path);
    }
    let mut counts: Vec<Set> = Vec::new();
    for (_, a, _) in &groups {
        if !counts.contains(a) {
            counts.push(*a);
        }
    }
    let loads: Vec<bool> = [false, true]
        .into_iter()
        .filter(|&t| groups.iter().any(|(g, _, _)| *g == t))
        .collect();
    let bars: Vec<BarGroup> = counts
        .iter()
        .map(|&actors| BarGroup {
            label: format!("{actors} actors"),
            bars: loads
                .iter()
                .map(|&t| {
                    groups
                        .iter()
                        .find(|(g, a, _)| *g == t && *a == actors)
                        .map_or((0.0, 0.0, 0.0), |(_, _, v)| {
                            spread(v.iter().map(|r| r.transit_p99_us).collect())
                        })
                })
                .collect(),
        })
        .collect();
    let names: Vec<&str> = loads.iter().map(|&t| load_name(t)).collect();
    let path = dir.join("pipeline_transit.png");
    bar_chart(
        &path,
        "Batch transit p99 against actors (2-core machine)",
        "transit p99 (us)",
        &names,
        &bars,
        None,
    )?;
    written.push(path);
    Ok(written)
}

/// The scratch directory of a bench, removed when the bench ends however it ends.
struct Scratch(std::path::PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The run config of one row: the actor set, learning or ingest-only; remote actors
/// join at `address` (HOST:PORT) over TCP or TLS, with the run secret and certificates
/// of `creds`.
fn row_config(p: &PipelineArgs, set: Set, address: &str, creds: &Path) -> TrainConfig {
    let mut cfg =
        super::rows::timed_row(p.env, set.local, p.actor_batch, p.envs_per_actor, p.seconds);
    if set.remote > 0 {
        let scheme = if set.tls { "quic" } else { "tcp" };
        cfg.ipc.listen = Some(format!("{scheme}/{address}"));
        cfg.ipc.remote_actors = set.remote;
        cfg.ipc.run_secret_file = Some(creds.join("run-secret"));
    }
    if set.tls {
        cfg.ipc.tls_ca = Some(creds.join("ca.pem"));
        cfg.ipc.tls_cert = Some(creds.join("learner.pem"));
        cfg.ipc.tls_key = Some(creds.join("learner-key.pem"));
    }
    cfg
}

/// The actor sets to measure: each local count, then each remote count alone and
/// beside one local actor.
fn sets(p: &PipelineArgs) -> Vec<Set> {
    let mut sets: Vec<Set> = p.actors.iter().map(|&local| Set::local(local)).collect();
    for &remote in &p.remote_actors {
        for local in [0, 1] {
            for tls in [false, true] {
                sets.push(Set { local, remote, tls });
            }
        }
    }
    sets
}

/// A loopback address (HOST:PORT) on a port that is free now.
fn free_address() -> Result<String, Error> {
    let system = |source| Error::System {
        what: "finding a free port of 127.0.0.1 for the remote actors",
        source,
    };
    let probe = std::net::TcpListener::bind("127.0.0.1:0").map_err(system)?;
    Ok(format!(
        "127.0.0.1:{}",
        probe.local_addr().map_err(system)?.port()
    ))
}

/// The remote actors of one row, started on this host and connected over Zenoh: they
/// try until the learner listens, and stop when it says stop (or are killed when the
/// row ends without them).
struct RemoteActors(Vec<std::process::Child>);

impl RemoteActors {
    fn start(cfg: &TrainConfig, creds: &Path, logs: &Path) -> Result<Self, Error> {
        let endpoint = cfg.ipc.listen.clone().unwrap_or_default();
        let secret = creds.join("run-secret");
        let mut security = vec!["--run-secret-file".into(), secret.into_os_string()];
        if cfg.ipc.tls().is_some() {
            for (flag, file) in [
                ("--tls-ca", "ca.pem"),
                ("--tls-cert", "actor.pem"),
                ("--tls-key", "actor-key.pem"),
            ] {
                security.push(flag.into());
                security.push(creds.join(file).into_os_string());
            }
        }
        let bin = crate::engine::ipc::actor_binary(cfg.ipc.actor_bin.as_deref())
            .map_err(crate::engine::RunError::from)?;
        let run = cfg.ipc.run_id.clone().unwrap_or_default();
        let mut children = Vec::new();
        for index in cfg.ipc.remote_slots() {
            let args = dqn_rollout::launch::ActorArgs {
                run: run.clone(),
                index: index as u32,
                generation: dqn_wire::ASSIGN_GENERATION,
                env: cfg.hyper.env,
                schedule: cfg.hyper.schedule,
                seed: cfg.hyper.seed,
                batch_size: cfg.ipc.actor_batch,
                hidden: cfg.hyper.hidden.clone(),
                envs: cfg.ipc.envs_per_actor,
                dueling: cfg.hyper.dueling,
                scorer: cfg.hyper.scorer(),
            };
            let log = std::fs::File::create(logs.join(format!("remote-{index}.log"))).map_err(
                |source| Error::System {
                    what: "creating a remote actor's log",
                    source,
                },
            )?;
            children.push(
                std::process::Command::new(&bin)
                    .args(args.to_args())
                    .args(["--connect", &endpoint, "--connect-timeout", "30"])
                    .args(&security)
                    .stdout(std::process::Stdio::null())
                    .stderr(log)
                    .spawn()
                    .map_err(|source| Error::System {
                        what: "starting a remote actor",
                        source,
                    })?,
            );
        }
        Ok(Self(children))
    }
}

impl Drop for RemoteActors {
    fn drop(&mut self) {
        let start = std::time::Instant::now();
        for child in &mut self.0 {
            while matches!(child.try_wait(), Ok(None))
                && start.elapsed() < std::time::Duration::from_secs(10)
            {
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

pub(super) fn run(args: BenchArgs) -> Result<(), Error> {
    match args.what {
        BenchWhat::Pipeline(p) => pipeline(p),
        BenchWhat::Kernels(k) => super::kernels::run(k),
    }
}

fn pipeline(p: PipelineArgs) -> Result<(), Error> {
    if p.actors.is_empty() {
        return Err(Error::Usage("--actors needs at least one count".into()));
    }
    if p.actors.contains(&0) || p.remote_actors.contains(&0) {
        return Err(Error::Usage(
            "--actors and --remote-actors must be >= 1: the bench spawns the actors it measures"
                .into(),
        ));
    }
    if p.listen.is_some() && p.remote_actors.is_empty() {
        return Err(Error::Usage(
            "--listen is where remote actors join: give --remote-actors too".into(),
        ));
    }
    let address = match &p.listen {
        Some(e) => {
            dqn_wire::remote::check_endpoint(e, true)
                .map_err(|e| Error::Usage(format!("--listen: {e}")))?;
            e.split_once('/').map_or(e.as_str(), |(_, a)| a).to_string()
        }
        None => free_address()?,
    };
    let scratch =
        Scratch(std::env::temp_dir().join(format!("dqn-bench-pipeline-{}", std::process::id())));
    if !p.obs_dims.is_empty() {
        if p.load != Load::Ingest {
            return Err(Error::Usage(
                "--obs-dims measures ingest only: give --load ingest".into(),
            ));
        }
        let widths = super::widths::Widths {
            dims: &p.obs_dims,
            actors: &p.actors,
            seconds: p.seconds,
            actor_batch: p.actor_batch,
            envs_per_actor: p.envs_per_actor,
        };
        return super::widths::run(&widths, &scratch.0);
    }
    let sets = sets(&p);
    let creds = scratch.0.join("credentials");
    if !p.remote_actors.is_empty() {
        let host = address
            .rsplit_once(':')
            .map_or(address.as_str(), |(h, _)| h)
            .trim_start_matches('[')
            .trim_end_matches(']');
        let mut hosts = vec!["127.0.0.1".to_string(), "localhost".to_string()];
        if !hosts.iter().any(|h| h == host) {
            hosts.push(host.to_string());
        }
        crate::certs::create(&creds, &hosts)?;
    }
    // Every row is checked before the table starts.
    for &set in &sets {
        row_config(&p, set, &address, &creds)
            .validate()
            .map_err(super::rows::row_usage)?;
    }
    // So is the figures' directory: a bad one fails now, not after the measurements.
    if let Some(dir) = &p.plot {
        std::fs::create_dir_all(dir).map_err(|e| {
            Error::Usage(format!("--plot {}: cannot create it: {e}", dir.display()))
        })?;
    }
    let loads: &[bool] = match p.load {
        Load::Ingest => &[false],
        Load::Train => &[true],
        Load::Both => &[false, true],
    };
    dqn_os::outln!(
        "pipeline: {} s per row, batches of {} transitions, {} env(s) per actor, default preset (2-core machine: actors and learner share the cores)",
        p.seconds,
        p.actor_batch,
        p.envs_per_actor
    );
    if !p.remote_actors.is_empty() {
        dqn_os::outln!(
            "actors: N local (iceoryx2), NR remote (Zenoh, loopback {address}, plain TCP; -tls: over QUIC, TLS 1.3 with certificates both ways), N+MR both; rtt = round trip on the learner's clock (credit: grant -> its batch; weights: publish -> first batch acted with them)"
        );
    }
    dqn_os::outln!(
        "{:<7} {:>6} {:>13} {:>12} {:>12} {:>10} {:>10} {:>10} {:>12} {:>12} {:>8} {:>8} {:>8}",
        "load",
        "actors",
        "env steps/s",
        "per local",
        "per remote",
        "updates/s",
        "transit50",
        "transit99",
        "credit rtt99",
        "weights rtt99",
        "lag p50",
        "lag p99",
        "dropped"
    );
    let mut rows = Vec::new();
    for &train in loads {
        for &set in &sets {
            let mut cfg = row_config(&p, set, &address, &creds);
            let name = format!("{}-{set}", load_name(train));
            cfg.ipc.run_id = Some(format!("bench{}-{name}", std::process::id()).replace('+', "p"));
            let dir = RunDir::create(&scratch.0.join(&name))?;
            let opts = RunOptions {
                progress: Progress::Hidden,
                announce: false,
                learn: train,
                tensorboard: false,
            };
            let remote = if set.remote > 0 {
                Some(RemoteActors::start(&cfg, &creds, dir.path())?)
            } else {
                None
            };
            let outcome = engine::run(&cfg, &dir, opts, None)?;
            drop(remote);
            let m = &outcome.metrics;
            let Some(pm) = outcome.pipeline else {
                continue;
            };
            let us = |count: u64, v: f64| {
                if count == 0 {
                    "-".to_string()
                } else {
                    format!("{v:.0}us")
                }
            };
            let of = |t: Transport| pm.transports.iter().find(|x| x.transport == t);
            let per_actor = |t: Transport, n: usize| {
                of(t).map_or(0.0, |x| x.env_steps_per_second / n.max(1) as f64)
            };
            let rtt = |t: Transport, weights: bool| {
                of(t).map_or("-".to_string(), |x| {
                    let q = if weights {
                        &x.weights_round_trip_us
                    } else {
                        &x.credit_round_trip_us
                    };
                    us(q.count, q.p99)
                })
            };
            let remote_or_local = if set.remote > 0 {
                Transport::Zenoh
            } else {
                Transport::Iceoryx2
            };
            let row = Row {
                train,
                set,
                env_steps_per_s: m.env_steps_per_second,
                updates_per_s: m.updates_per_second,
                transit_p99_us: pm.batch_transit_us.p99,
                per_local: per_actor(Transport::Iceoryx2, set.local),
                per_remote: per_actor(Transport::Zenoh, set.remote),
            };
            dqn_os::outln!(
                "{:<7} {:>6} {:>13.0} {:>12.0} {:>12.0} {:>10.0} {:>10} {:>10} {:>12} {:>12} {:>8.0} {:>8.0} {:>8}",
                load_name(train),
                set.to_string(),
                m.env_steps_per_second,
                row.per_local,
                row.per_remote,
                m.updates_per_second,
                us(pm.batch_transit_us.count, pm.batch_transit_us.p50),
                us(pm.batch_transit_us.count, pm.batch_transit_us.p99),
                rtt(remote_or_local, false),
                rtt(remote_or_local, true),
                pm.policy_lag.p50,
                pm.policy_lag.p99,
                pm.transitions_dropped
            );
            rows.push(row);
        }
    }
    drop(scratch);
    print_summary(&rows);
    print_remote_ratios(&rows);
    print_tls_ratios(&rows);
    if let Some(dir) = &p.plot {
        for path in plot(dir, &rows)? {
            dqn_os::outln!("wrote {}", path.display());
        }
    }
    Ok(())
}
