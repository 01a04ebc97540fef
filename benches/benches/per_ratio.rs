//! PER's sample + priority-update cost against uniform sampling, at capacities 1e4, 1e5
//! and 1e6 (batch 64), both timed in this run, printed as a table of ratios.
//!
//! `cargo bench -p dqn-benches --bench per_ratio`

use dqn_benches::{BATCH, filled_buffer, sample_and_update};
use dqn_common::seed::{self, Stream};
use learner::replay::{Batch, ReplayKind};
use std::time::Instant;

fn main() {
    let rng = &mut seed::rng(8, Stream::Replay, 0);
    let out = &mut Batch::with_capacity(BATCH);
    let td = &mut vec![0.0f32; BATCH];
    println!("PER (sample + priority update) vs uniform (sample), batch {BATCH}, same run:");
    println!(
        "{:>10} {:>12} {:>12} {:>8}",
        "capacity", "uniform us", "per us", "ratio"
    );
    for capacity in [10_000usize, 100_000, 1_000_000] {
        let mut time = |kind| {
            let mut buf = filled_buffer(kind, capacity, rng);
            let iters = 20_000;
            for _ in 0..iters / 10 {
                sample_and_update(&mut buf, rng, out, td);
            }
            let start = Instant::now();
            for _ in 0..iters {
                sample_and_update(&mut buf, rng, out, td);
            }
            start.elapsed().as_secs_f64() / f64::from(iters) * 1e6
        };
        let (u, p) = (time(ReplayKind::Uniform), time(ReplayKind::Per));
        println!("{capacity:>10} {u:>12.3} {p:>12.3} {:>7.2}x", p / u);
    }
}
