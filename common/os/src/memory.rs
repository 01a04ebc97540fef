//! How much memory a process may still take, so that a run too large for the machine is
//! refused with an estimate before anything is allocated.

/// A plan that needs more memory than the machine can give.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("needs about {} but {} is available{}", human(*needs), human(*available), limit_note(*limited))]
pub struct MemoryError {
    /// Bytes the plan needs.
    pub needs: u64,
    /// Bytes available.
    pub available: u64,
    /// True when an address-space limit (ulimit -v), not the machine, set `available`.
    pub limited: bool,
}

fn limit_note(limited: bool) -> &'static str {
    if limited {
        " under this process's address-space limit"
    } else {
        ""
    }
}

/// Bytes in words: `512 B`, `3.2 MB`, `48.0 GB`.
pub fn human(bytes: u64) -> String {
    const UNITS: [&str; 6] = ["B", "kB", "MB", "GB", "TB", "PB"];
    let mut v = bytes as f64;
    let mut unit = 0;
    while v >= 1000.0 && unit + 1 < UNITS.len() {
        v /= 1000.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {}", UNITS[unit])
    }
}

/// `MemAvailable` of `/proc/meminfo`, in bytes.
fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// The soft address-space limit, if one is set.
fn address_space_limit() -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the valid rlimit struct it is given.
    let rc = unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut lim) };
    (rc == 0 && lim.rlim_cur != libc::RLIM_INFINITY).then_some(lim.rlim_cur)
}

/// Bytes this process may still allocate, and whether an address-space limit decided it.
pub fn available() -> (u64, bool) {
    let machine = mem_available().unwrap_or(u64::MAX);
    match address_space_limit() {
        Some(limit) if limit < machine => (limit, true),
        _ => (machine, false),
    }
}

/// Refuses a plan of `needs` bytes that is more than is available.
pub fn ensure(needs: u64) -> Result<(), MemoryError> {
    let (available, limited) = available();
    if needs > available {
        return Err(MemoryError {
            needs,
            available,
            limited,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_read_as_words_and_absurd_plans_are_refused() {
        assert_eq!(human(512), "512 B");
        assert_eq!(human(48_000_000_000), "48.0 GB");
        assert!(available().0 > 1 << 20, "this machine has more than 1 MiB");
        assert!(ensure(1 << 10).is_ok());
        let e = ensure(u64::MAX).unwrap_err();
        assert_eq!(e.needs, u64::MAX);
        assert!(e.to_string().contains("available"), "{e}");
    }
}
