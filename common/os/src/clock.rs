//! A monotonic clock whose readings are comparable across processes on one machine.

/// Nanoseconds of `CLOCK_MONOTONIC`: the same clock in every process, unlike the opaque
/// `std::time::Instant`, so a send time stamped by one process can be subtracted from a
/// receive time read in another.
pub fn monotonic_ns() -> u64 {
    read(libc::CLOCK_MONOTONIC)
}

/// Nanoseconds of CPU time the calling thread has used (`CLOCK_THREAD_CPUTIME_ID`): what a
/// benchmark's work cost, without the time other processes took the core away.
pub fn thread_cpu_ns() -> u64 {
    read(libc::CLOCK_THREAD_CPUTIME_ID)
}

/// Nanoseconds of CPU time all threads of this process have used
/// (`CLOCK_PROCESS_CPUTIME_ID`): what work shared by several threads cost, their waiting
/// for each other included.
pub fn process_cpu_ns() -> u64 {
    read(libc::CLOCK_PROCESS_CPUTIME_ID)
}

/// Nanoseconds of `clock`, one that always exists on Linux.
fn read(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec and `clock` one of the clocks above.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    debug_assert_eq!(rc, 0);
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    #[test]
    fn thread_cpu_time_counts_work_and_not_sleep() {
        let start = super::thread_cpu_ns();
        let wall = std::time::Instant::now();
        let mut x = 0u64;
        while wall.elapsed() < std::time::Duration::from_millis(5) {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let busy = super::thread_cpu_ns();
        assert!(busy > start && x > 0);
        std::thread::sleep(std::time::Duration::from_millis(30));
        assert!(
            super::thread_cpu_ns() - busy < 20_000_000,
            "sleep counted as CPU"
        );
    }

    #[test]
    fn monotonic_never_goes_back() {
        let a = super::monotonic_ns();
        let b = super::monotonic_ns();
        assert!(b >= a && a > 0);
    }
}
