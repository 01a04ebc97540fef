//! What a run will take in memory, estimated from its config before anything is
//! allocated or written, so that a run too large for the machine is refused with the
//! estimate instead of aborting or being killed part way.

use super::{Engine, Field, TrainConfig};
use crate::replay::ReplayKind;
use dqn_nn::NetShape;
use dqn_wire::{RecordLayout, Records, Transition};

/// One consumer of memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// What it is, in words.
    pub what: &'static str,
    /// The field that sizes it most.
    pub field: Field,
    /// That field's value, as text.
    pub value: String,
    /// Bytes it needs.
    pub bytes: u64,
}

/// Bytes of one transition on the wire.
const TRANSITION: u64 = std::mem::size_of::<Transition>() as u64;
/// Bytes per transition of a checkpoint of replay beside its snapshot (a copy of the
/// ring's records): its tensors and the serialised file in memory, both at once while it
/// is written, of 10 bytes of fields and the two observations each.
fn checkpoint_tensors_per_transition(dim: u64) -> u64 {
    2u64.saturating_mul(10u64.saturating_add(dim.saturating_mul(8)))
}
/// Bytes per leaf of PER's sum and min trees (f64, 16-ary, sharing the leaves:
/// 8 + 2 * 8 / 15, with padding).
const PER_TREE_PER_LEAF: u64 = 10;
/// A process's own code, stacks and small allocations.
const PROCESS_BASE: u64 = 16 << 20;

/// The consumers of memory of a run of `cfg`, whose network shape is `shape`; all
/// arithmetic saturates, so a size beyond any machine stays beyond it.
pub fn estimate(cfg: &TrainConfig, shape: &NetShape) -> Vec<Part> {
    let (h, ipc) = (&cfg.hyper, &cfg.ipc);
    let widths: u64 = shape.sizes().iter().map(|&w| w as u64).sum();
    let per = h.replay == ReplayKind::Per;
    let buffer = h.buffer_size as u64;
    // The ring's records at the run's width (a width no record carries is refused
    // before this is read; the largest stands in).
    let dim = shape.input();
    let layout = RecordLayout::new(dim)
        .or_else(|_| RecordLayout::new(dqn_wire::MAX_OBS_WIDTH))
        .unwrap_or_default();
    let record = Records::bytes_for(layout, 1);
    let mut parts = vec![
        Part {
            what: "replay",
            field: Field::BufferSize,
            value: h.buffer_size.to_string(),
            bytes: buffer.saturating_mul(record + if per { PER_TREE_PER_LEAF } else { 0 }),
        },
        Part {
            what: "networks, optimiser and their checkpoint copies",
            field: Field::Hidden,
            value: format!("{:?}", h.hidden),
            bytes: shape.param_bytes(13),
        },
        Part {
            what: "training batches",
            field: Field::BatchSize,
            value: h.batch_size.to_string(),
            bytes: (h.batch_size as u64).saturating_mul(widths.saturating_mul(16)),
        },
        Part {
            what: "evaluation episodes",
            field: Field::FinalEvalEpisodes,
            value: h.eval_episodes.max(h.final_eval_episodes).to_string(),
            bytes: (h.eval_episodes.max(h.final_eval_episodes) as u64)
                .saturating_mul(widths.saturating_mul(4).saturating_add(96)),
        },
    ];
    if h.checkpoint_replay {
        parts.push(Part {
            what: "a checkpoint of replay",
            field: Field::BufferSize,
            value: h.buffer_size.to_string(),
            bytes: buffer.saturating_mul(
                record
                    .saturating_add(checkpoint_tensors_per_transition(dim as u64))
                    .saturating_add(if per { 16 } else { 0 }),
            ),
        });
    }
    if h.engine == Engine::Ipc {
        let slots = cfg.actor_slots() as u64;
        let batch = (ipc.actor_batch as u64).saturating_mul(TRANSITION);
        parts.push(Part {
            what: "shared-memory queues of the actors' batches",
            field: Field::QueueDepth,
            value: ipc.queue_depth.to_string(),
            bytes: slots.saturating_mul((ipc.queue_depth as u64 + 4).saturating_mul(batch)),
        });
        parts.push(Part {
            what: "actor processes",
            field: Field::Actors,
            value: ipc.actors.to_string(),
            bytes: (ipc.actors as u64)
                .saturating_mul(shape.param_bytes(5).saturating_add(PROCESS_BASE)),
        });
        parts.push(Part {
            what: "shared-memory weights",
            field: Field::Hidden,
            value: format!("{:?}", h.hidden),
            bytes: shape.param_bytes(slots.saturating_add(4)),
        });
    }
    parts.push(Part {
        what: "the learner process",
        field: Field::Engine,
        value: h.engine.name().into(),
        bytes: PROCESS_BASE,
    });
    parts
}

/// The sum of the parts.
pub fn total(parts: &[Part]) -> u64 {
    parts.iter().fold(0u64, |a, p| a.saturating_add(p.bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    #[test]
    fn the_default_run_is_small_and_a_huge_buffer_dominates() {
        let c = Preset::Default.config(dqn_env::EnvId::CartPole);
        let shape = c.hyper.net_shape().expect("shape");
        let parts = estimate(&c, &shape);
        assert!(total(&parts) < 200 << 20, "{parts:?}");
        let mut big = c.clone();
        big.hyper.buffer_size = 1_000_000_000;
        let parts = estimate(&big, &shape);
        let top = parts.iter().max_by_key(|p| p.bytes).expect("parts");
        assert_eq!(top.field, Field::BufferSize);
        assert!(total(&parts) > 48_000_000_000);
        big.hyper.buffer_size = usize::MAX;
        assert_eq!(total(&estimate(&big, &shape)), u64::MAX);
    }

    #[test]
    fn replay_is_counted_at_the_run_width() {
        let mut c = Preset::Default.config(dqn_env::EnvId::CartPole);
        c.hyper.buffer_size = 100_000;
        let replay = |dim: usize| {
            let shape = NetShape::new(dim, &[64], 2).expect("shape");
            estimate(&c, &shape)
                .into_iter()
                .find(|p| p.what == "replay")
                .expect("replay part")
                .bytes
        };
        // 64 bytes a record at CartPole's 4 values, 32,832 at 4096 (whole lines).
        assert_eq!(replay(4), 100_000 * 64);
        assert_eq!(replay(4096), 100_000 * 32_832);
    }
}
