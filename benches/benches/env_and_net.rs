//! Env step rates (every env, and CartPole both as its own type and behind `AnyEnv`, the
//! type the stepper uses) and Q-network forward cost.
//!
//! `cargo bench -p dqn-benches --bench env_and_net`

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use dqn_env::{AnyEnv, CartPole, Env, EnvId};
use dqn_nn::{Activations, NetShape, QNetwork};
use dqn_rollout::seed::{self, Stream};
use rand::RngExt;
use std::hint::black_box;

/// `STEPS` random-action steps of `env`, resetting at every episode end, as Gymnasium's
/// step-rate reference measures it.
fn random_steps<E: Env>(env: &mut E, rng: &mut seed::Rng, actions: u32) {
    const STEPS: u64 = 10_000;
    for _ in 0..STEPS {
        let action = rng.random_range(0..actions);
        match env.step(action) {
            Ok(out) if !(out.terminated || out.truncated) => {
                black_box(out.obs);
            }
            _ => {
                black_box(env.reset(rng));
            }
        }
    }
}

fn env_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("env_step");
    group.throughput(Throughput::Elements(10_000));
    group.bench_function("cartpole", |b| {
        let mut env = CartPole::new();
        let mut rng = seed::rng(0, Stream::EnvReset, 0);
        env.reset(&mut rng);
        b.iter(|| random_steps(&mut env, &mut rng, 2));
    });
    for id in EnvId::ALL {
        group.bench_function(format!("any_{id}"), |b| {
            let mut env = AnyEnv::new(id).expect("a built-in env");
            let mut rng = seed::rng(0, Stream::EnvReset, 0);
            env.reset(&mut rng);
            b.iter(|| random_steps(&mut env, &mut rng, id.spec().num_actions as u32));
        });
    }
    group.finish();
}

fn qnet_forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("qnet_forward");
    for width in [8usize, 64, 256] {
        let shape = NetShape::cartpole(&[width, width]).expect("shape");
        let net = QNetwork::init(shape.clone(), &mut seed::rng(0, Stream::NetInit, 0));
        let obs = [0.01f32, -0.2, 0.03, 0.1];
        let mut one = Activations::new(&shape, 1);
        group.throughput(Throughput::Elements(1));
        group.bench_with_input(BenchmarkId::new("one", width), &width, |b, _| {
            b.iter(|| black_box(net.greedy_action(black_box(&obs), &mut one)));
        });
        let mut batch = Activations::new(&shape, 64);
        let mut rng = seed::rng(1, Stream::EnvReset, 0);
        for v in batch.input_mut().iter_mut() {
            *v = rng.random_range(-1.0..1.0);
        }
        group.throughput(Throughput::Elements(64));
        group.bench_with_input(BenchmarkId::new("batch64", width), &width, |b, _| {
            b.iter(|| {
                net.forward_batch(&mut batch, 64);
                black_box(batch.output()[(0, 0)])
            });
        });
    }
    group.finish();
}

criterion_group!(benches, env_step, qnet_forward);
criterion_main!(benches);
