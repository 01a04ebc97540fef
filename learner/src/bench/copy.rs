//! This machine's memory-copy rate: the limit of a path that must copy each transition
//! once (from shared memory into the replay ring), whatever its transport.

use std::time::Instant;

/// Bytes copied per trial: far beyond the last-level cache, so that the copy streams
/// from and to memory as replay's does once the ring outgrows the cache.
pub const COPY_BYTES: usize = 256 << 20;

/// Bytes per second that one thread copies from one buffer of [`COPY_BYTES`] to another
/// (bytes copied, not read plus written), in each of `trials` trials after a first that
/// touches the pages; None if the buffers cannot be had.
pub fn copy_rates(trials: usize) -> Option<Vec<f64>> {
    let words = COPY_BYTES / 8;
    let mut src: Vec<u64> = Vec::new();
    let mut dst: Vec<u64> = Vec::new();
    src.try_reserve_exact(words).ok()?;
    dst.try_reserve_exact(words).ok()?;
    src.extend((0..words as u64).map(|i| i.wrapping_mul(0x9e37_79b9_7f4a_7c15)));
    dst.resize(words, 0);
    let mut rates = Vec::with_capacity(trials);
    for trial in 0..=trials {
        let start = Instant::now();
        dst.copy_from_slice(std::hint::black_box(&src));
        let secs = start.elapsed().as_secs_f64();
        std::hint::black_box(&dst);
        if trial > 0 {
            rates.push(COPY_BYTES as f64 / secs.max(1e-9));
        }
    }
    Some(rates)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_trial_copies_and_has_a_rate() {
        let rates = copy_rates(2).expect("two buffers of 256 MiB");
        assert_eq!(rates.len(), 2);
        assert!(rates.iter().all(|r| r.is_finite() && *r > 0.0), "{rates:?}");
    }
}
