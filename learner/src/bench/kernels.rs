//! `learner bench kernels`: the learner's inner loops timed in isolation — the train step
//! at three widths, PER's sample + priority update and uniform sampling at full buffers of
//! three sizes — as the median over blocks of wall and thread-CPU time, so that a figure
//! taken on a busy machine can be told from one taken on a quiet one.

use super::fixtures::{
    BATCH, FixtureError, TdErrors, filled_buffer, random_batch, sample_and_update, trainer_config,
};
use crate::replay::{Batch, ReplayError, ReplayKind};
use crate::trainer::Trainer;
use crate::trainer::{Workers, WorkersError};
use dqn_nn::{NetError, NetShape, QNetwork};
use dqn_os::clock::{process_cpu_ns, thread_cpu_ns};
use dqn_os::signal::termination_requested;
use dqn_rollout::seed::{self, Stream};
use dqn_wire::{RecordLayout, Records};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Hidden widths of the timed train steps (two hidden layers each; 128 is the default
/// preset's).
pub const WIDTHS: [usize; 3] = [64, 128, 256];

/// Replay capacities of the timed sample (+ update) calls.
pub const CAPACITIES: [usize; 3] = [10_000, 100_000, 1_000_000];

/// Capacity of the buffers timed at each observation width.
pub const WIDTH_CAPACITY: usize = 100_000;

/// Observation widths `learner bench kernels` times replay at by default: CartPole's, an
/// Atari RAM's half, MinAtar's order, the largest a run may have.
pub const OBS_DIMS: [usize; 4] = [4, 64, 512, 4096];

/// How long to measure, and at which observation widths.
#[derive(Debug, Clone)]
pub struct KernelOptions {
    /// Timed blocks per kernel; the figures are over blocks.
    pub blocks: usize,
    /// Target duration of one block (its call count is calibrated once, in a warm-up of
    /// the same length).
    pub block: Duration,
    /// Seed of the networks, batches and buffers.
    pub seed: u64,
    /// Threads of the train steps timed beside the single-threaded ones (1: none).
    pub learner_threads: usize,
    /// Observation widths of the replay rows at [`WIDTH_CAPACITY`] (sizes `D<width>`).
    pub obs_dims: Vec<usize>,
}

/// Median, lowest and highest of per-call times over the blocks, in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Spread {
    /// Median over blocks.
    pub median: f64,
    /// Fastest block.
    pub min: f64,
    /// Slowest block.
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (not empty).
    pub fn of(mut values: Vec<f64>) -> Self {
        values.sort_by(f64::total_cmp);
        let n = values.len();
        let median = if n % 2 == 1 {
            values[n / 2]
        } else {
            (values[n / 2 - 1] + values[n / 2]) / 2.0
        };
        Self {
            median,
            min: values[0],
            max: values[n - 1],
        }
    }
}

/// What one kernel costs per call.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Timing {
    /// Wall-clock microseconds per call.
    pub wall_us: Spread,
    /// Microseconds of CPU time per call (of this thread, or of the whole process for a
    /// train step on several threads): what the work cost when other processes took the
    /// cores away for part of the wall time.
    pub cpu_us: Spread,
    /// Calls per block.
    pub calls_per_block: u64,
}

/// One timed kernel.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Measured {
    /// `train_step`, `train_step_threads` (on [`KernelOptions::learner_threads`]),
    /// `per_sample_update` or `uniform_sample`.
    pub kernel: &'static str,
    /// `64x64`, `128x128` and `256x256` for the train step, the capacity for replay.
    pub size: String,
    /// Its cost.
    pub timing: Timing,
}

/// Why the kernels could not be measured.
#[derive(Debug, thiserror::Error)]
pub enum KernelBenchError {
    /// The benchmark network could not be built.
    #[error("benchmark network: {0}")]
    Net(#[from] NetError),
    /// The learner's threads could not be started.
    #[error("benchmark learner threads: {0}")]
    Workers(#[from] WorkersError),
    /// A benchmark buffer could not be built or updated.
    #[error("benchmark replay buffer: {0}")]
    Replay(#[from] ReplayError),
    /// A benchmark buffer could not be filled.
    #[error("benchmark replay buffer: {0}")]
    Fixture(#[from] FixtureError),
    /// A benchmark buffer would not fit in memory.
    #[error("benchmark replay buffer of {dim} observation values: {source}")]
    Memory {
        /// Its observation width.
        dim: usize,
        /// What it needs and what there is.
        source: dqn_os::memory::MemoryError,
    },
    /// A termination signal stopped the measurement.
    #[error("interrupted by a termination signal")]
    Interrupted,
}

/// Runs `call` for `opts.blocks` blocks of a calibrated number of calls each, reading
/// CPU time from `cpu_ns`; a termination signal stops it between blocks.
fn time(
    opts: &KernelOptions,
    cpu_ns: fn() -> u64,
    mut call: impl FnMut(),
) -> Result<Timing, KernelBenchError> {
    let warm = Instant::now();
    let mut calls = 0u64;
    while warm.elapsed() < opts.block || calls == 0 {
        call();
        calls += 1;
    }
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    for _ in 0..opts.blocks.max(1) {
        if termination_requested() {
            return Err(KernelBenchError::Interrupted);
        }
        let (w0, c0) = (Instant::now(), cpu_ns());
        for _ in 0..calls {
            call();
        }
        let (c1, w1) = (cpu_ns(), w0.elapsed());
        wall.push(w1.as_secs_f64() * 1e6 / calls as f64);
        cpu.push(c1.saturating_sub(c0) as f64 / 1e3 / calls as f64);
    }
    Ok(Timing {
        wall_us: Spread::of(wall),
        cpu_us: Spread::of(cpu),
        calls_per_block: calls,
    })
}

/// The train step of `learner train`'s default loss and optimiser (Huber, Double DQN,
/// clipping at 10, Adam), batch [`BATCH`], two hidden layers of `width`, on `threads`
/// threads.
fn train_step(
    opts: &KernelOptions,
    width: usize,
    threads: usize,
) -> Result<Timing, KernelBenchError> {
    let shape = NetShape::cartpole(&[width, width])?;
    let online = QNetwork::init(shape, &mut seed::rng(opts.seed, Stream::NetInit, 0));
    let cfg = trainer_config();
    let mut trainer = Trainer::new(online, cfg, BATCH).with_workers(Workers::new(threads)?);
    let batch = random_batch(&mut seed::rng(opts.seed, Stream::Replay, 0));
    let cpu_ns = if threads > 1 {
        process_cpu_ns
    } else {
        thread_cpu_ns
    };
    time(opts, cpu_ns, || {
        black_box(trainer.train_step(black_box(&batch)));
    })
}

/// One replay call per training step at a full buffer of `capacity` transitions of `dim`
/// observation values: sample + priority update for PER, sample for uniform.
fn replay(
    opts: &KernelOptions,
    kind: ReplayKind,
    capacity: usize,
    dim: usize,
) -> Result<Timing, KernelBenchError> {
    let layout = RecordLayout::new(dim).map_err(FixtureError::from)?;
    // The ring and PER's trees (about 3 f64 per slot), before anything is allocated.
    let needs = Records::bytes_for(layout, capacity).saturating_add(24 * capacity as u64);
    dqn_os::memory::ensure(needs).map_err(|source| KernelBenchError::Memory { dim, source })?;
    let rng = &mut seed::rng(opts.seed, Stream::Replay, 1);
    let mut buf = filled_buffer(kind, capacity, dim, rng)?;
    let mut out = Batch::with_capacity(layout, BATCH);
    let mut td = TdErrors::new(rng);
    let mut failed = None;
    let timing = time(opts, thread_cpu_ns, || {
        if let Err(e) = sample_and_update(&mut buf, rng, &mut out, &mut td) {
            failed = Some(e);
        }
        black_box(&out);
    })?;
    match failed {
        Some(e) => Err(e.into()),
        None => Ok(timing),
    }
}

/// Times every kernel, calling `progress` with each result as it is measured.
pub fn measure(
    opts: &KernelOptions,
    mut progress: impl FnMut(&Measured),
) -> Result<Vec<Measured>, KernelBenchError> {
    let mut out = Vec::new();
    let mut keep = |m: Measured| {
        progress(&m);
        out.push(m);
    };
    for width in WIDTHS {
        keep(Measured {
            kernel: "train_step",
            size: format!("{width}x{width}"),
            timing: train_step(opts, width, 1)?,
        });
        if opts.learner_threads > 1 {
            keep(Measured {
                kernel: "train_step_threads",
                size: format!("{width}x{width}"),
                timing: train_step(opts, width, opts.learner_threads)?,
            });
        }
    }
    for capacity in CAPACITIES {
        for (kernel, kind) in [
            ("uniform_sample", ReplayKind::Uniform),
            ("per_sample_update", ReplayKind::Per),
        ] {
            keep(Measured {
                kernel,
                size: capacity.to_string(),
                timing: replay(opts, kind, capacity, 4)?,
            });
        }
    }
    for &dim in &opts.obs_dims {
        for (kernel, kind) in [
            ("uniform_sample", ReplayKind::Uniform),
            ("per_sample_update", ReplayKind::Per),
        ] {
            keep(Measured {
                kernel,
                size: format!("D{dim}"),
                timing: replay(opts, kind, WIDTH_CAPACITY, dim)?,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_median_low_and_high() {
        let s = Spread::of(vec![5.0, 1.0, 3.0, 9.0]);
        assert_eq!((s.median, s.min, s.max), (4.0, 1.0, 9.0));
        assert_eq!(Spread::of(vec![2.0, 7.0, 1.0]).median, 2.0);
    }

    #[test]
    fn timing_counts_every_call_of_every_block() {
        let opts = KernelOptions {
            blocks: 3,
            block: Duration::from_millis(2),
            seed: 0,
            learner_threads: 1,
            obs_dims: Vec::new(),
        };
        let mut calls = 0u64;
        let t = time(&opts, thread_cpu_ns, || {
            calls += 1;
            std::thread::sleep(Duration::from_micros(200));
        })
        .expect("no signal in a test");
        assert_eq!(calls, 4 * t.calls_per_block);
        assert!(t.wall_us.min >= 200.0, "{t:?}");
        assert!(
            t.cpu_us.median < t.wall_us.median,
            "sleeping is not CPU: {t:?}"
        );
    }
}
