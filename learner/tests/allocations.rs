//! Allocation counts of the hot paths, under a counting global allocator.
//!
//! The single-observation forward pass and replay sampling allocate nothing. A training
//! step's only allocations are matrixmultiply's packing buffers, one per GEMM call
//! (nalgebra's GEMM backend allocates them internally), all freed before it returns.
//! Only the measuring thread's allocations are counted: the test harness's other threads
//! allocate when they please.

use dqn_nn::{Activations, NetShape, QNetwork};
use dqn_rollout::seed::{self, Stream};
use dqn_wire::Transition;
use learner::bench::fixtures::cartpole_layout;
use learner::replay::{Batch, PerParams, ReplayBuffer, ReplayKind};
use learner::trainer::Trainer;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Const-initialised, so reading them never allocates.
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static LIVE_BYTES: Cell<i64> = const { Cell::new(0) };
}

// SAFETY: forwards every call to the system allocator unchanged, only counting (in
// thread-local cells, which need no allocation).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        let _ = LIVE_BYTES.try_with(|b| b.set(b.get() + layout.size() as i64));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let _ = LIVE_BYTES.try_with(|b| b.set(b.get() - layout.size() as i64));
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// (allocations, net live bytes) this thread made in `f`.
fn count<R>(f: impl FnOnce() -> R) -> (u64, i64, R) {
    let (a0, b0) = (ALLOCS.with(Cell::get), LIVE_BYTES.with(Cell::get));
    let r = f();
    let (a1, b1) = (ALLOCS.with(Cell::get), LIVE_BYTES.with(Cell::get));
    (a1 - a0, b1 - b0, r)
}

fn transition(i: usize) -> Transition {
    let x = i as f32 * 0.01;
    Transition {
        obs: [x, -x, 0.5 * x, 0.1, 0.0, 0.0],
        next_obs: [x + 0.01, -x, 0.5 * x, 0.2, 0.0, 0.0],
        action: (i % 2) as u32,
        reward: 1.0,
        terminated: u8::from(i.is_multiple_of(17)),
        ..Transition::default()
    }
}

// One test function, so that nothing else runs on its thread while it measures.
#[test]
fn hot_paths_do_not_allocate() {
    let (allocs, live, v) = count(|| std::hint::black_box(vec![0u8; 16]));
    assert_eq!(
        (allocs, live),
        (1, 16),
        "the counter sees this thread's allocations"
    );
    drop(v);
    let shape = NetShape::cartpole(&[64, 64]).expect("shape");
    let net = QNetwork::init(shape.clone(), &mut seed::rng(0, Stream::NetInit, 0));

    let mut acts = Activations::new(&shape, 1);
    let obs = [0.01, 0.02, -0.03, 0.04];
    let (allocs, _, _) = count(|| {
        for _ in 0..100 {
            std::hint::black_box(net.greedy_action(&obs, &mut acts));
        }
    });
    assert_eq!(allocs, 0, "single-observation forward allocated");

    for kind in [ReplayKind::None, ReplayKind::Uniform, ReplayKind::Per] {
        let mut buf = ReplayBuffer::new(kind, 1000, cartpole_layout(), 64, PerParams::default())
            .expect("buffer");
        for i in 0..1000 {
            buf.push(&transition(i));
        }
        let mut rng = seed::rng(0, Stream::Replay, 0);
        let mut batch = Batch::with_capacity(cartpole_layout(), 64);
        let td = vec![0.5f32; 64];
        buf.sample(64, &mut rng, &mut batch);
        let (allocs, _, _) = count(|| {
            for i in 0..100 {
                buf.push(&transition(i));
                assert!(buf.sample(64, &mut rng, &mut batch));
                buf.update_priorities(&batch.indices, &td).expect("finite");
            }
        });
        assert_eq!(allocs, 0, "{kind:?}: push/sample/update allocated");
    }

    let cfg = learner::bench::fixtures::trainer_config();
    let mut trainer = Trainer::new(net, cfg, 64);
    let mut batch = Batch::with_capacity(cartpole_layout(), 64);
    for i in 0..64 {
        batch.transitions.push_transition(&transition(i));
        batch.indices.push(i);
        batch.weights.push(1.0);
    }
    trainer.train_step(&batch);
    // GEMM calls per step: only the hidden x hidden layer (64 x 64) is on the packing
    // GEMM, once in each of 3 forward passes (online, target, online on next states for
    // Double DQN) and twice backward (its deltas below, its weight gradient); the narrow
    // layers run on kernels that allocate nothing.
    let wide_layers = 1;
    let gemm_calls = 3 * wide_layers + 2 * wide_layers;
    let mut per_step = Vec::new();
    for _ in 0..50 {
        let (allocs, live, _) = count(|| trainer.train_step(&batch));
        assert_eq!(live, 0, "a train step kept memory allocated");
        per_step.push(allocs);
    }
    assert!(
        per_step.iter().all(|&a| a == per_step[0]),
        "allocations vary: {per_step:?}"
    );
    assert!(
        per_step[0] <= gemm_calls,
        "{} allocations per step, more than the {gemm_calls} GEMM packing buffers",
        per_step[0]
    );
    println!(
        "train step: {} allocations (matrixmultiply packing buffers), 0 bytes retained",
        per_step[0]
    );
}
