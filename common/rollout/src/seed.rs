//! One user-given `--seed` fans out into independent, named random streams, so that
//! adding a consumer of randomness never shifts the numbers another consumer sees.

use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

/// The generator used everywhere: fast, and portable across platforms and rand releases.
pub type Rng = Xoshiro256PlusPlus;

/// The consumers of randomness, each with its own stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Initial network weights.
    NetInit = 1,
    /// Environment resets of a training env (combined with the actor index).
    EnvReset = 2,
    /// Exploration decisions (combined with the actor index).
    Explore = 3,
    /// Replay sampling.
    Replay = 4,
    /// Environment resets of evaluation episodes.
    Eval = 5,
}

/// SplitMix64's finaliser: a bijective mix with good avalanche.
const fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of `stream` number `index` (e.g. an actor index) under the run seed `root`.
pub const fn derive(root: u64, stream: Stream, index: u64) -> u64 {
    let golden = 0x9e37_79b9_7f4a_7c15u64;
    mix(mix(mix(root).wrapping_add(golden.wrapping_mul(stream as u64))).wrapping_add(index))
}

/// A generator for `stream` number `index` under the run seed `root`.
pub fn rng(root: u64, stream: Stream, index: u64) -> Rng {
    Rng::seed_from_u64(derive(root, stream, index))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_distinct_and_reproducible() {
        let mut seen = std::collections::HashSet::new();
        for root in 0..4 {
            for stream in [
                Stream::NetInit,
                Stream::EnvReset,
                Stream::Explore,
                Stream::Replay,
            ] {
                for index in 0..8 {
                    assert!(seen.insert(derive(root, stream, index)));
                }
            }
        }
        let a: u64 = rng(7, Stream::Replay, 0).random();
        let b: u64 = rng(7, Stream::Replay, 0).random();
        assert_eq!(a, b);
    }
}
