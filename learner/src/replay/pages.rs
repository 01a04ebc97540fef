//! Transparent huge pages for the replay's large arrays. Sampling reads a few random
//! cache lines in buffers of tens of megabytes; with 4 KiB pages nearly every one of those
//! reads also misses the TLB and walks the page tables, with 2 MiB pages the whole ring
//! and its trees fit in the TLB's reach.

/// Size of a transparent huge page on x86-64 Linux (and on aarch64 with 4 KiB base pages).
const HUGE_PAGE: usize = 2 << 20;

/// Asks the kernel to back the whole 2 MiB pages inside `v`'s allocation with huge pages
/// (`madvise(MADV_HUGEPAGE)`); pages touched later are faulted in as huge pages. Called
/// before the memory is first written. Best effort: where the kernel has transparent huge
/// pages off, or on other systems, nothing changes but speed.
pub(super) fn advise_huge<T>(v: &Vec<T>) {
    advise_region(
        v.as_ptr() as usize,
        v.capacity().saturating_mul(size_of::<T>()),
    );
}

/// [`advise_huge`] for an allocation of `bytes` at `start`, e.g. a
/// [`dqn_wire::Records`]'s storage ([`dqn_wire::Records::storage`]).
pub(super) fn advise_region(start: usize, bytes: usize) {
    let first = start.next_multiple_of(HUGE_PAGE);
    let end = start.saturating_add(bytes) / HUGE_PAGE * HUGE_PAGE;
    if end > first {
        advise(first, end - first);
    }
}

#[cfg(target_os = "linux")]
fn advise(addr: usize, len: usize) {
    // SAFETY: [addr, addr + len) lies inside one live allocation owned by the caller's
    // Vec; MADV_HUGEPAGE changes how its pages are backed, never their contents. A
    // refusal (THP disabled) is harmless and ignored.
    unsafe {
        libc::madvise(addr as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
    }
}

#[cfg(not(target_os = "linux"))]
fn advise(_addr: usize, _len: usize) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advising_keeps_the_contents_and_any_size_is_accepted() {
        for n in [0usize, 1, 1000, 3 << 20] {
            let mut v: Vec<u8> = Vec::with_capacity(n);
            advise_huge(&v);
            v.resize(n, 7);
            advise_huge(&v);
            assert!(v.iter().all(|&b| b == 7));
        }
    }
}
