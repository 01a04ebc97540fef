//! `learner bench kernels`: prints the kernel timings of [`crate::bench::kernels`] as a
//! table with ratios, or as JSON.

use super::Error;
use crate::bench::kernels::{self, KernelOptions, Measured, Spread};
use crate::bench::peak::{self, Op, Peak};
use std::collections::BTreeMap;
use std::time::Duration;

/// Flags of `learner bench kernels`.
#[derive(Debug, clap::Args)]
pub(super) struct KernelsArgs {
    /// Print one JSON object on stdout instead of the table (progress goes to stderr).
    #[arg(long)]
    json: bool,
    /// Timed blocks per kernel (1-10000); figures are the median and range over blocks.
    #[arg(long, default_value_t = 21)]
    blocks: u64,
    /// Target milliseconds per block (1-60000).
    #[arg(long, default_value_t = 50)]
    block_ms: u64,
    /// Seed of the benchmark networks, batches and buffers.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also time the train steps on this many threads (as `learner train
    /// --learner-threads`), beside the single-threaded ones.
    #[arg(long, default_value_t = 1)]
    learner_threads: usize,
    /// Observation widths to time replay at, at a full buffer of 100,000 (1-4096 each;
    /// 4 is CartPole's).
    #[arg(long, value_delimiter = ',', default_value = "4,64,512,4096")]
    obs_dims: Vec<u64>,
    /// Draw `kernels_per_over_uniform.png` (PER sample+update / uniform sample against
    /// the transition's size, at each `--obs-dims` width) into this directory.
    #[arg(long, value_name = "DIR")]
    plot: Option<std::path::PathBuf>,
}

/// The machine a figure was taken on, printed with it.
#[derive(Debug, serde::Serialize)]
struct Machine {
    cpu: String,
    simd: &'static str,
    cores: usize,
    load_average_1min: Option<f64>,
}

impl Machine {
    fn here() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("model name"))
                    .map(|l| l.trim_start_matches([' ', '\t', ':']).to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let load_average_1min = std::fs::read_to_string("/proc/loadavg")
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse().ok());
        Self {
            cpu,
            simd: dqn_nn::simd::level().name(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            load_average_1min,
        }
    }
}

/// The JSON report: per-call wall medians in microseconds under the keys users check,
/// with the full spreads (wall and thread CPU) under `detail`.
#[derive(Debug, serde::Serialize)]
struct Report<'a> {
    machine: Machine,
    blocks: u64,
    block_ms: u64,
    learner_threads: usize,
    train_step_us: BTreeMap<&'a str, f64>,
    /// Empty unless `learner_threads` > 1.
    train_step_threads_us: BTreeMap<&'a str, f64>,
    per_sample_update_us: BTreeMap<&'a str, f64>,
    uniform_sample_us: BTreeMap<&'a str, f64>,
    per_over_uniform: BTreeMap<&'a str, f64>,
    /// This CPU's measured peaks, GFLOP/s of one thread, by `<level>_<op>`.
    peak_gflops: BTreeMap<String, f64>,
    /// FLOPs of each train step (its products).
    train_step_flops: BTreeMap<&'a str, f64>,
    /// Each train step's time over its FLOP time at the best FMA peak (1: at the peak).
    train_step_over_fma_peak: BTreeMap<&'a str, f64>,
    /// Each train step's time over its FLOP time at the best multiply-and-add peak (the
    /// bound of kernels that never fuse).
    train_step_over_mul_add_peak: BTreeMap<&'a str, f64>,
    detail: &'a [Measured],
}

/// Width of a train step's size (`128x128` -> 128).
fn width_of(size: &str) -> Option<usize> {
    size.split('x').next()?.parse().ok()
}

/// Each train step's wall median over its FLOP time at `peak` (GFLOP/s).
fn over_peak<'a>(train: &BTreeMap<&'a str, f64>, peak: Option<&Peak>) -> BTreeMap<&'a str, f64> {
    let Some(peak) = peak else {
        return BTreeMap::new();
    };
    train
        .iter()
        .filter_map(|(size, us)| {
            let flops = peak::train_step_flops(width_of(size)?, crate::bench::fixtures::BATCH);
            let at_peak_us = flops / peak.gflops / 1e3;
            Some((*size, us / at_peak_us.max(1e-12)))
        })
        .collect()
}

fn medians<'a>(measured: &'a [Measured], kernel: &str) -> BTreeMap<&'a str, f64> {
    measured
        .iter()
        .filter(|m| m.kernel == kernel)
        .map(|m| (m.size.as_str(), m.timing.wall_us.median))
        .collect()
}

fn row(m: &Measured) -> String {
    let spread = |s: Spread| format!("{:.2} [{:.2}-{:.2}]", s.median, s.min, s.max);
    format!(
        "{:<18} {:>8}  {:>25}  {:>25}  {:>8}",
        m.kernel,
        m.size,
        spread(m.timing.wall_us),
        spread(m.timing.cpu_us),
        m.timing.calls_per_block
    )
}

/// Draws PER sample+update over uniform sample at each width in `dims`: the median of the
/// blocks' ratio, the whisker from the least favourable to the most favourable blocks.
fn plot_width_ratios(
    path: &std::path::Path,
    measured: &[Measured],
    dims: &[usize],
) -> Result<(), Error> {
    use crate::study::plot::{BarGroup, bar_chart};
    let of = |kernel: &str, size: &str| {
        measured
            .iter()
            .find(|m| m.kernel == kernel && m.size == size)
            .map(|m| m.timing.wall_us)
    };
    let groups: Vec<BarGroup> = dims
        .iter()
        .filter_map(|&d| {
            let size = format!("D{d}");
            let (per, uniform) = (
                of("per_sample_update", &size)?,
                of("uniform_sample", &size)?,
            );
            let bytes = dqn_wire::RecordLayout::new(d).ok()?.bytes();
            let ratio = |p: f64, u: f64| p / u.max(1e-9);
            Some(BarGroup {
                label: format!("D={d}, {bytes} B"),
                bars: vec![(
                    ratio(per.median, uniform.median),
                    ratio(per.min, uniform.max),
                    ratio(per.max, uniform.min),
                )],
            })
        })
        .collect();
    bar_chart(
        path,
        &format!(
            "PER sample+update / uniform sample against transition size, full buffer of {} (2-core machine)",
            kernels::WIDTH_CAPACITY
        ),
        "PER / uniform, per update",
        &["PER / uniform"],
        &groups,
        Some(("uniform", 1.0)),
    )?;
    Ok(())
}

pub(super) fn run(args: KernelsArgs) -> Result<(), Error> {
    if !(1..=10_000).contains(&args.blocks) {
        return Err(Error::Usage(format!(
            "--blocks {} is out of range: give 1 to 10000",
            args.blocks
        )));
    }
    if !(1..=60_000).contains(&args.block_ms) {
        return Err(Error::Usage(format!(
            "--block-ms {} is out of range: give 1 to 60000",
            args.block_ms
        )));
    }
    if !(1..=crate::trainer::MAX_THREADS).contains(&args.learner_threads) {
        return Err(Error::Usage(format!(
            "--learner-threads {} is out of range: give 1 to {}",
            args.learner_threads,
            crate::trainer::MAX_THREADS
        )));
    }
    if let Some(bad) = args
        .obs_dims
        .iter()
        .find(|&&d| !(1..=dqn_wire::MAX_OBS_WIDTH as u64).contains(&d))
    {
        return Err(Error::Usage(format!(
            "--obs-dims {bad} is out of range: give widths of 1 to {}",
            dqn_wire::MAX_OBS_WIDTH
        )));
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir).map_err(|e| {
            Error::Usage(format!("--plot {}: cannot create it: {e}", dir.display()))
        })?;
    }
    let opts = KernelOptions {
        blocks: args.blocks as usize,
        block: Duration::from_millis(args.block_ms),
        seed: args.seed,
        learner_threads: args.learner_threads,
        obs_dims: args.obs_dims.iter().map(|&d| d as usize).collect(),
    };
    let machine = Machine::here();
    let header = format!(
        "{} ({}, {} cores), load average {} at start; {} blocks of ~{} ms per kernel, batch {}",
        machine.cpu,
        machine.simd,
        machine.cores,
        machine
            .load_average_1min
            .map_or("unknown".into(), |l| format!("{l:.2}")),
        args.blocks,
        args.block_ms,
        crate::bench::fixtures::BATCH,
    );
    let columns = format!(
        "{:<18} {:>8}  {:>25}  {:>25}  {:>8}",
        "kernel", "size", "wall us median [min-max]", "cpu us median [min-max]", "calls"
    );
    let say = |line: &str| {
        if args.json {
            dqn_os::errln!("{line}");
        } else {
            dqn_os::outln!("{line}");
        }
    };
    say(&header);
    let peaks = peak::measure(
        opts.blocks.min(11),
        opts.block,
        dqn_os::signal::termination_requested,
    );
    if dqn_os::signal::termination_requested() {
        return Err(kernels::KernelBenchError::Interrupted.into());
    }
    for p in &peaks {
        let op = match p.op {
            Op::Fma => "fused multiply-add",
            Op::MulAdd => "multiply, then add",
        };
        say(&format!(
            "peak {:<8} {op:<19} {:>7.1} GFLOP/s (one thread, registers only)",
            p.level, p.gflops
        ));
    }
    say(&columns);
    let measured = kernels::measure(&opts, |m| say(&row(m)))?;
    let train = medians(&measured, "train_step");
    let (fma, mul_add) = (peak::best(&peaks, Op::Fma), peak::best(&peaks, Op::MulAdd));
    let over_fma = over_peak(&train, fma);
    let over_mul_add = over_peak(&train, mul_add);
    let (per, uniform) = (
        medians(&measured, "per_sample_update"),
        medians(&measured, "uniform_sample"),
    );
    let per_over_uniform: BTreeMap<&str, f64> = per
        .iter()
        .filter_map(|(size, p)| Some((*size, p / uniform.get(size)?.max(1e-9))))
        .collect();
    if let Some(dir) = &args.plot {
        let path = dir.join("kernels_per_over_uniform.png");
        plot_width_ratios(&path, &measured, &opts.obs_dims)?;
        dqn_os::errln!("wrote {}", path.display());
    }
    if args.json {
        let report = Report {
            machine,
            blocks: args.blocks,
            block_ms: args.block_ms,
            learner_threads: args.learner_threads,
            train_step_us: medians(&measured, "train_step"),
            train_step_threads_us: medians(&measured, "train_step_threads"),
            per_sample_update_us: per,
            uniform_sample_us: uniform,
            per_over_uniform,
            peak_gflops: peaks
                .iter()
                .map(|p| {
                    let op = match p.op {
                        Op::Fma => "fma",
                        Op::MulAdd => "mul_add",
                    };
                    (format!("{}_{op}", p.level), p.gflops)
                })
                .collect(),
            train_step_flops: train
                .keys()
                .filter_map(|s| {
                    Some((
                        *s,
                        peak::train_step_flops(width_of(s)?, crate::bench::fixtures::BATCH),
                    ))
                })
                .collect(),
            train_step_over_fma_peak: over_fma,
            train_step_over_mul_add_peak: over_mul_add,
            detail: &measured,
        };
        let json = serde_json::to_string_pretty(&report).map_err(|e| Error::System {
            what: "writing the kernel report as JSON",
            source: std::io::Error::other(e),
        })?;
        dqn_os::outln!("{json}");
        return Ok(());
    }
    for width in kernels::WIDTHS {
        let size = format!("{width}x{width}");
        let Some(us) = train.get(size.as_str()) else {
            continue;
        };
        let flops = peak::train_step_flops(width, crate::bench::fixtures::BATCH);
        let bound = |ratio: Option<&f64>, p: Option<&Peak>| match (ratio, p) {
            (Some(r), Some(p)) => {
                format!("{r:.2}x its time at {} {:.0} GFLOP/s", p.level, p.gflops)
            }
            _ => "no peak measured".into(),
        };
        dqn_os::outln!(
            "train step {size}: {:.2} MFLOP in {us:.1} us = {:.1} GFLOP/s; {} (FMA), {} (multiply, then add)",
            flops / 1e6,
            flops / us / 1e3,
            bound(over_fma.get(size.as_str()), fma),
            bound(over_mul_add.get(size.as_str()), mul_add)
        );
    }
    if let (Some(small), Some(big)) = (train.get("64x64"), train.get("256x256")) {
        dqn_os::outln!(
            "train step 256x256 / 64x64 (wall medians): {:.2}x; 64x64 is {:.0} updates/s",
            big / small.max(1e-9),
            1e6 / small.max(1e-9)
        );
    }
    for (size, threaded) in medians(&measured, "train_step_threads") {
        if let Some(one) = train.get(size) {
            dqn_os::outln!(
                "train step {size} on {} threads / on one (wall medians): {:.2}x",
                args.learner_threads,
                threaded / one.max(1e-9)
            );
        }
    }
    let capacities =
        kernels::CAPACITIES.map(|c| (c.to_string(), format!("{c} CartPole transitions")));
    let widths = opts.obs_dims.iter().map(|&d| {
        let bytes = dqn_wire::RecordLayout::new(d).map_or(0, |l| l.bytes());
        (
            format!("D{d}"),
            format!(
                "{} transitions of {d} observation values ({bytes} bytes each)",
                kernels::WIDTH_CAPACITY
            ),
        )
    });
    for (size, at) in capacities.into_iter().chain(widths) {
        if let Some(ratio) = per_over_uniform.get(size.as_str()) {
            dqn_os::outln!(
                "PER sample+update / uniform sample at {at}: {ratio:.2}x (wall medians)"
            );
        }
    }
    Ok(())
}
