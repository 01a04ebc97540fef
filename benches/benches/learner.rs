//! Train-step rate, and replay push / sample / priority-update cost for uniform and
//! prioritized replay (the PER/uniform ratio table is `--bench per_ratio`).
//!
//! `cargo bench -p dqn-benches --bench learner`

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use dqn_nn::{NetShape, QNetwork};
use dqn_rollout::seed::{self, Stream};
use learner::bench::fixtures::{
    BATCH, TdErrors, cartpole_layout, filled_buffer, random_batch, random_transition,
    sample_and_update, trainer_config,
};
use learner::replay::{Batch, ReplayKind};
use learner::trainer::Trainer;
use std::hint::black_box;

fn train_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("train_step");
    group.throughput(Throughput::Elements(1));
    for width in [64usize, 256] {
        let shape = NetShape::cartpole(&[width, width]).expect("shape");
        let online = QNetwork::init(shape, &mut seed::rng(0, Stream::NetInit, 0));
        let cfg = trainer_config();
        let mut trainer = Trainer::new(online, cfg, BATCH);
        let batch = random_batch(&mut seed::rng(0, Stream::Replay, 0));
        group.bench_with_input(BenchmarkId::new("batch64", width), &width, |b, _| {
            b.iter(|| black_box(trainer.train_step(&batch)));
        });
    }
    group.finish();
}

fn replay(c: &mut Criterion) {
    let mut group = c.benchmark_group("replay");
    let mut rng = seed::rng(7, Stream::Replay, 0);
    let mut out = Batch::with_capacity(cartpole_layout(), BATCH);
    let mut td = TdErrors::new(&mut rng);
    for capacity in [10_000usize, 100_000, 1_000_000] {
        for kind in [ReplayKind::Uniform, ReplayKind::Per] {
            let name = format!("{kind:?}").to_lowercase();
            let mut buf = filled_buffer(kind, capacity, 4, &mut rng).expect("benchmark buffer");
            let t = random_transition(&mut rng);
            group.throughput(Throughput::Elements(1));
            group.bench_function(BenchmarkId::new(format!("{name}/push"), capacity), |b| {
                b.iter(|| buf.push(black_box(&t)));
            });
            group.throughput(Throughput::Elements(BATCH as u64));
            group.bench_function(
                BenchmarkId::new(format!("{name}/sample+update"), capacity),
                |b| {
                    b.iter(|| {
                        sample_and_update(&mut buf, &mut rng, &mut out, &mut td)
                            .expect("finite TD errors")
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(benches, train_step, replay);
criterion_main!(benches);
